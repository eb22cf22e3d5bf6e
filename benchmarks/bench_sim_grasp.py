"""Perception grasp targets on the harness: how often `harness/experiments/perception.toml`'s pipeline
gives a target at the test objects' start poses, and its error against the simulator's geometry.

Run: `.venv/bin/python -m benchmarks sim_grasp`. With `OWMM_SIM_GRASP_SET=openworld`, instead: open-world
objects (harness/openworld.py, `OWMM_SIM_GRASP_DRAWS` per category, default 10, drawn from seeds no set
uses) at seeds 0-1, the outcome by handle height; with `[primitives] refusal_look_position` in the
config (`OWMM_SIM_GRASP_CONFIG`), a refused frame is followed by one with the hook aside, as in a trial.
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import numpy.typing as npt

from agent.adapters import PerceptionGraspTargets, make_grasp_targets
from agent.camera.interface import RGBDFrame
from agent.config import AgentConfig, load_config
from agent.perception.geometry import PerceptionError, angle_between
from agent.perception.grasp import perceive_grasp
from agent.perception.segmentation import SegmentationMasks
from agent.perception.service import with_calibrated_intrinsics
from agent.primitives import PrimitiveExecutor
from agent.robot import Robot
from agent.types import GraspTarget
from harness.backend import SimCamera
from harness.catalogue import TEST_OBJECTS
from harness.experiments.simrobot import open_practice_robot
from harness.render import LABELS, CameraModel

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / "harness" / "experiments" / "perception.toml"
SEEDS = tuple(range(6))
# A target this far from the handle's centre is another blob (a frame edge, the arm), not a handle error.
WRONG_BLOB_M = 0.05

Outcome = Literal["found", "wrong", "refused"]


@dataclass(frozen=True, kw_only=True)
class FrameResult:
    object_id: str
    seed: int
    outcome: Outcome
    handle_mm: float = math.nan
    normal_deg: float = math.nan
    true_masks_handle_mm: float = math.nan  # the geometry on the labelled masks: its own error
    wrong_blob_labels: tuple[str, ...] = ()  # what the mask covered when it was another blob
    handle_in_view: bool = True  # False: the labelled handle has too few pixels in the frame for a target
    aside: bool = False  # the start frame was refused and this is the frame with the hook aside
    reason: str = ""


def perception_config(path: Path = CONFIG) -> AgentConfig:
    """The config file with its calibration path taken from the repository root, wherever we run."""
    config = load_config(path)
    calibration = config.grasp.calibration_path
    if calibration is not None and not calibration.is_absolute():
        config = dataclasses.replace(
            config, grasp=dataclasses.replace(config.grasp, calibration_path=REPO / calibration)
        )
    return config


def measure_frame(
    object_id: str, seed: int, config: AgentConfig, *, depth_focal_px: float | None = None
) -> FrameResult:
    """One start frame of `open_practice_robot(object_id, seed)` through the configured grasp targets."""
    with open_practice_robot(object_id, seed) as robot:
        camera = robot.camera
        assert isinstance(camera, SimCamera)
        assert robot.sim is not None
        if depth_focal_px is not None:
            camera.model = dataclasses.replace(camera.model, depth_focal_px=depth_focal_px)
        targets = make_grasp_targets(robot, config)
        assert isinstance(targets, PerceptionGraspTargets)
        PrimitiveExecutor(config.primitives).look(robot)  # as a trial does before I_s
        frame = camera.async_read(config.adapt.frame_timeout_s)
        labels = camera.labels_for(frame)
        truth = robot.sim.privileged_grasp_target()
        p_true = np.asarray(truth.p_base)
        calibrated = with_calibrated_intrinsics(frame, targets.calibration)
        in_view = True
        try:
            reference = perceive_grasp(
                calibrated,
                SegmentationMasks(
                    door=labels == LABELS["leaf"], handle=labels == LABELS["handle"], source="labels"
                ),
                targets.calibration.T_base_cam,
                config.perception.geometry,
            )
            true_masks_mm = float(np.linalg.norm(reference.p_base - p_true)) * 1e3
        except PerceptionError:  # too few labelled handle pixels: the handle is out of the camera's view
            true_masks_mm, in_view = math.nan, False
        context = FrameResult(
            object_id=object_id,
            seed=seed,
            outcome="refused",
            true_masks_handle_mm=true_masks_mm,
            handle_in_view=in_view,
        )
        result = _judge(robot, targets, frame, labels, truth, context=context)
        if result.outcome == "refused" and config.primitives.refusal_look_position is not None:
            # As a trial does when every frame at the start pose is refused: the hook aside, a new frame.
            PrimitiveExecutor(config.primitives).look_aside(robot)
            frame = camera.async_read(config.adapt.frame_timeout_s)
            labels = camera.labels_for(frame)
            aside = dataclasses.replace(context, aside=True)
            result = _judge(robot, targets, frame, labels, truth, context=aside)
        return result


def _judge(
    robot: Robot,
    targets: PerceptionGraspTargets,
    frame: RGBDFrame,
    labels: npt.NDArray[np.int32],
    truth: GraspTarget,
    *,
    context: FrameResult,
) -> FrameResult:
    """The perception target of one frame against the simulator's handle: found, another blob, refused
    (`context` carries the frame's object, seed and labelled-mask figures)."""
    try:
        target = targets.grasp_target(robot, frame)
    except PerceptionError as err:
        return dataclasses.replace(context, outcome="refused", reason=str(err))
    handle_m = float(np.linalg.norm(np.asarray(target.p_base) - np.asarray(truth.p_base)))
    normal_deg = math.degrees(angle_between(np.asarray(target.n_base), np.asarray(truth.n_base)))
    if handle_m <= WRONG_BLOB_M:
        outcome: Outcome = "found"
        covered: tuple[str, ...] = ()
    else:
        outcome = "wrong"
        mask = targets.segmenter.segment(frame).handle  # deterministic: the mask behind that target
        names = {v: k for k, v in LABELS.items()}
        covered = tuple(sorted({names[int(v)] for v in np.unique(labels[mask])}))
    return dataclasses.replace(
        context, outcome=outcome, handle_mm=handle_m * 1e3, normal_deg=normal_deg, wrong_blob_labels=covered
    )


def _stats(values: list[float]) -> str:
    if not values:
        return "(none)"
    a = np.asarray(values)
    return f"median {np.median(a):6.2f}  p95 {np.percentile(a, 95):6.2f}  max {a.max():6.2f}  (n={a.size})"


def _summary(results: list[FrameResult]) -> None:
    counts = Counter(r.outcome for r in results)
    n = len(results)
    print(
        f"  target within {WRONG_BLOB_M * 100:.0f} cm of the handle: {counts['found']} of {n};"
        f" another blob (farther): {counts['wrong']}; refused (PerceptionError): {counts['refused']}"
    )
    found = [r for r in results if r.outcome == "found"]
    print(f"  handle point error (mm), found: {_stats([r.handle_mm for r in found])}")
    print(f"  door normal error (deg), found: {_stats([r.normal_deg for r in found])}")
    for r in results:
        if r.outcome == "wrong":
            print(
                f"    {r.object_id} seed {r.seed}: target {r.handle_mm:.0f} mm off, mask on"
                f" {'+'.join(r.wrong_blob_labels)}"
            )
    refusals = Counter(r.reason for r in results if r.outcome == "refused")
    for reason, count in refusals.most_common():
        print(f"    refused {count} x: {reason}")


HEIGHT_BINS_M = (0.45, 0.6, 0.75, 0.9, 1.05, 1.2)


def openworld_by_height(draws: int) -> None:
    """Found / another blob / refused at the start pose of open-world objects, by handle height, with
    the hook at the config's look pose (`OWMM_SIM_GRASP_CONFIG`, default perception.toml's)."""
    from harness.openworld import draw  # noqa: PLC0415

    path = Path(os.environ.get("OWMM_SIM_GRASP_CONFIG", str(CONFIG)))
    config = perception_config(path)
    aside = config.primitives.refusal_look_position
    print(f"config {path}: hook at {config.primitives.look_position}, aside when refused: {aside}")
    base = 3_000_000  # beyond every held-out and training set's seeds
    print(f"open-world objects, {draws} per category (seeds {base}..{base + draws - 1}), start seeds 0-1")
    rows: dict[int, Counter[str]] = {i: Counter() for i in range(len(HEIGHT_BINS_M) - 1)}
    for category in "ABCD":
        for seed in range(base, base + draws):
            spec = draw(category, seed)  # type: ignore[arg-type]
            index = int(np.searchsorted(HEIGHT_BINS_M, spec.handle_height, side="right")) - 1
            row = rows[min(max(index, 0), len(rows) - 1)]
            for start in (0, 1):
                r = measure_frame(spec.object_id, start, config)
                row[r.outcome] += 1
                row[f"{category}:{r.outcome}"] += 1
                row["hidden"] += not r.handle_in_view
                row["aside"] += r.aside
    print(
        "handle height (m)  frames  found  another blob  refused  handle out of view  seen aside"
        "  refused per category"
    )
    for i, counts in rows.items():
        n = counts["found"] + counts["wrong"] + counts["refused"]
        by_cat = " ".join(f"{c}{counts[f'{c}:refused']}" for c in "ABCD" if counts[f"{c}:refused"])
        print(
            f"{HEIGHT_BINS_M[i]:.2f}-{HEIGHT_BINS_M[i + 1]:.2f}         {n:6d} {counts['found']:6d}"
            f" {counts['wrong']:13d} {counts['refused']:8d} {counts['hidden']:18d} {counts['aside']:11d}"
            f"  {by_cat}"
        )


def main() -> None:
    if os.environ.get("OWMM_SIM_GRASP_SET") == "openworld":
        openworld_by_height(int(os.environ.get("OWMM_SIM_GRASP_DRAWS", "10")))
        return
    config = perception_config()
    model = CameraModel.d435_like(128)
    print(f"config: {CONFIG.relative_to(REPO)} (depth-plane segmenter, low-resolution setting)")
    print(f"test objects {', '.join(TEST_OBJECTS)} x seeds {SEEDS[0]}-{SEEDS[-1]} of open_practice_robot")
    print("(one frame each, at the start pose), against robot.sim.privileged_grasp_target()")
    runs = (
        ("harness noise", None, model.depth_noise_per_m2, model.depth_focal_px),
        (
            "old noise (render fx)",
            model.intrinsics.fx,
            model.subpixel / (model.intrinsics.fx * model.baseline),
            model.intrinsics.fx,
        ),
    )
    for name, focal, k, f_px in runs:
        print(f"{name}: sigma_z = {k:.4f} z^2 (depth focal length {f_px:.1f} px)")
        results = [
            measure_frame(oid, seed, config, depth_focal_px=focal) for oid in TEST_OBJECTS for seed in SEEDS
        ]
        _summary(results)
        if focal is None:
            reference = [r.true_masks_handle_mm for r in results]
            print(f"  same geometry on the labelled masks, handle point error (mm): {_stats(reference)}")


if __name__ == "__main__":
    main()
