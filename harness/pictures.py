"""Pictures of one trial for people: the robot's D435 view and a third-person view at each phase."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import cv2
import numpy as np
import numpy.typing as npt
import pybullet as p
from PIL import Image as PILImage

from agent.primitives import PrimitiveConfig, PrimitiveExecutor
from harness.backend import open_sim_robot, world_of
from harness.catalogue import get_object
from harness.expert import expert_action
from harness.world import SimWorld

Image = npt.NDArray[np.uint8]


def overview(world: SimWorld, width: int = 320, height: int = 240) -> Image:
    """A third-person view from above and behind the robot, to its right."""
    bp = world.base_pose
    eye = [bp.x - 1.2, bp.y - 1.0, 2.4]
    target = [-0.25, bp.y, 0.7]
    view = p.computeViewMatrix(eye, target, [0.0, 0.0, 1.0])
    proj = p.computeProjectionMatrixFOV(55.0, width / height, 0.1, 10.0)
    _, _, rgba, _, _ = p.getCameraImage(
        width, height, view, proj, renderer=p.ER_TINY_RENDERER, physicsClientId=world.cid
    )
    return np.asarray(rgba, dtype=np.uint8).reshape(height, width, 4)[:, :, :3].copy()


def _caption(img: Image, text: str) -> Image:
    out = img.copy()
    cv2.rectangle(out, (0, 0), (out.shape[1], 18), (0, 0, 0), -1)
    cv2.putText(out, text, (4, 13), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (255, 255, 255), 1, cv2.LINE_AA)
    return out


def render_trial(
    object_id: str, *, seed: int, png: Path, gif: Path | None = None, params: tuple[float, ...] | None = None
) -> str:
    """Run the expert's trial (or its types with `params`) and save a picture; returns a one-line summary."""
    spec = get_object(object_id)
    cfg = PrimitiveConfig()
    action = expert_action(spec, cfg, np.random.default_rng(seed))
    if params is not None:
        if len(params) != len(action.types):
            raise ValueError(f"expected {len(action.types)} parameters for {action.types}, got {len(params)}")
        action = dataclasses.replace(action, params=params)
    ex = PrimitiveExecutor(cfg)
    views: list[Image] = []
    frames: list[Image] = []
    with open_sim_robot(object_id=object_id, seed=seed) as robot:
        world = world_of(robot)
        assert robot.sim is not None
        if gif is not None:
            every = round(0.2 * world.config.physics_hz)

            def grab() -> None:
                if world.step_count % every == 0:
                    frames.append(overview(world, 200, 150))

            world.step_hooks.append(grab)
        start_view = robot.camera.read().rgb
        views.append(_caption(overview(world), f"{object_id} start"))
        tripped = None
        try:
            ex.grasp(robot, robot.sim.privileged_grasp_target(), action.grasp_offset)
            views.append(_caption(overview(world), f"grasp g={np.round(action.grasp_offset, 2).tolist()}"))
            for kind, c in zip(action.types, action.params, strict=True):
                ex.run_primitive(robot, kind, c)
                views.append(_caption(overview(world), f"{kind.name} c={c:+.2f}"))
        except Exception as err:  # a safety trip: show where it happened
            tripped = robot.safety.event
            views.append(_caption(overview(world), f"stopped: {type(err).__name__}"))
        robot.stop_all()
        robot.safety.reset()
        ex.release(robot)
        robot.clock.sleep(0.5)
        success = robot.sim.object_success()
        opening = world.opening()
        views.append(_caption(overview(world), f"final: {'OPEN' if success else 'closed'} ({opening:.2f})"))
        end_view = robot.camera.read().rgb
    size = views[0].shape[0]
    d435 = [
        _caption(cv2.resize(start_view, (size, size), interpolation=cv2.INTER_NEAREST), "D435 I_s"),
        _caption(cv2.resize(end_view, (size, size), interpolation=cv2.INTER_NEAREST), "D435 I_f"),
    ]
    row = np.concatenate([*d435, *views], axis=1)
    png.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(png), cv2.cvtColor(row, cv2.COLOR_RGB2BGR))
    if gif is not None and frames:
        pics = [PILImage.fromarray(f) for f in frames]
        pics[0].save(gif, save_all=True, append_images=pics[1:], duration=100, loop=0)
    unit = "m" if spec.prismatic else "rad"
    trip = f", safety trip on joint {tripped.joint} ({tripped.value_a:.1f} A)" if tripped else ""
    types = ", ".join(f"{k.name}({c:+.2f})" for k, c in zip(action.types, action.params, strict=True))
    return (
        f"{object_id}: {types}; opening {opening:.2f} {unit} vs {spec.success_threshold} -> "
        f"{'success' if success else 'failure'}{trip}"
    )


__all__ = ["overview", "render_trial"]
