"""The pybullet harness: articulated objects, the simulated robot and its devices, the expert, pictures.

- `objects` / `catalogue`: procedural objects (A lever door, B knob door, C hinged door, D drawer) and the
  versioned 12 training + 8 test objects;
- `world`: physics (120 Hz), the xArm 6 on a Ranger-Mini-2-sized kinematic base, the hook grasp;
- `backend`: `open_sim_robot` with SimClock, SimBase, SimArm, SimCamera (`sim_backend` is `owmm.robots: sim`);
- `render`: the D435 model; `expert` / `demos`: the scripted expert and its episodes; `pictures`, `cli`;
- `partnet` / `object_sets`: PartNet-Mobility folders as objects, and set files listing objects;
- `record_fixtures` / `record_shims_fixture`: the replay tier's recorded trials; `bag_view`: a picture
  of one from its bag.
"""
