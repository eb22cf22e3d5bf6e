"""Perception figures: door normal and handle point errors on rendered scenes with D435-like noise,
geometry time per 640 x 480 frame, and intrinsics / hand-eye recovery on synthetic board views.

Run: `.venv/bin/python -m benchmarks perception`.
"""

from __future__ import annotations

import math
import os
import time

import numpy as np

from agent.perception.depth_plane import DepthPlaneSegmenter
from agent.perception.geometry import (
    PerceptionError,
    angle_between,
    invert_transform,
    rotation_angle,
)
from agent.perception.grasp import PerceptionConfig, perceive_grasp
from agent.perception.segmentation import SegmentationMasks
from calibration.handeye import HandEyeView, board_pose, calibrate_eye_to_hand
from calibration.intrinsics import calibrate_intrinsics
from calibration.synthetic import handeye_arm_poses, perturb, random_board_pose, render_board, standard_rig
from tests.perception.scenes import CATEGORIES, render_scene

DISTANCES_M = (0.6, 0.8, 1.0, 1.25, 1.5)
ANGLES_DEG = (-40.0, -20.0, 0.0, 20.0, 40.0)


def _stats(values: list[float]) -> str:
    a = np.asarray(values)
    return f"median {np.median(a):6.2f}  p95 {np.percentile(a, 95):6.2f}  max {a.max():6.2f}  (n={a.size})"


def grasp_geometry() -> None:
    config = PerceptionConfig()
    normal_deg: dict[str, list[float]] = {c: [] for c in CATEGORIES}
    handle_mm: dict[str, list[float]] = {c: [] for c in CATEGORIES}
    handle_mm_1m: list[float] = []
    fallback_ok, fallback_normal, fallback_handle = 0, [], []
    times_ms: list[float] = []
    cpu_ms: list[float] = []
    seed = 0
    for category in CATEGORIES:
        for distance in DISTANCES_M:
            for angle in ANGLES_DEG:
                seed += 1
                scene = render_scene(category, distance_m=distance, angle_rad=math.radians(angle), seed=seed)
                masks = SegmentationMasks(
                    door=scene.door_mask, handle=scene.handle_mask, source="ground_truth"
                )
                start, start_cpu = time.perf_counter(), time.process_time()
                result = perceive_grasp(scene.frame, masks, scene.truth.T_base_cam, config)
                times_ms.append((time.perf_counter() - start) * 1e3)
                cpu_ms.append((time.process_time() - start_cpu) * 1e3)
                normal_deg[category].append(
                    math.degrees(angle_between(result.n_base, scene.truth.n_base_door))
                )
                error_mm = float(np.linalg.norm(result.p_base - scene.truth.p_base_handle)) * 1e3
                handle_mm[category].append(error_mm)
                if distance == 1.0:
                    handle_mm_1m.append(error_mm)
                try:
                    with DepthPlaneSegmenter(scene.truth.T_base_cam) as segmenter:
                        fallback = perceive_grasp(
                            scene.frame, segmenter.segment(scene.frame), scene.truth.T_base_cam, config
                        )
                except PerceptionError:
                    continue
                fallback_error_mm = float(np.linalg.norm(fallback.p_base - scene.truth.p_base_handle)) * 1e3
                if fallback_error_mm < 50.0:  # a blob elsewhere is a miss, not a large error
                    fallback_ok += 1
                    fallback_normal.append(
                        math.degrees(angle_between(fallback.n_base, scene.truth.n_base_door))
                    )
                    fallback_handle.append(fallback_error_mm)
    total = seed
    print(f"rendered scenes: 4 categories x distances {DISTANCES_M} m x angles {ANGLES_DEG} deg = {total}")
    print("640 x 480, D435 noise sigma_z = 0.0042 z^2, 1 mm quantisation, dropouts; ground-truth masks")
    all_normal = [v for vs in normal_deg.values() for v in vs]
    all_handle = [v for vs in handle_mm.values() for v in vs]
    print(f"door normal error (deg)      all: {_stats(all_normal)}")
    for c in CATEGORIES:
        print(f"                              {c}: {_stats(normal_deg[c])}")
    print(f"handle point error (mm)      all: {_stats(all_handle)}")
    print(f"                        at 1.0 m: {_stats(handle_mm_1m)}")
    for c in CATEGORIES:
        print(f"                              {c}: {_stats(handle_mm[c])}")
    print(f"geometry wall time per frame (ms): {_stats(times_ms)}")
    print(f"geometry CPU time per frame (ms):  {_stats(cpu_ms)}")
    load = os.getloadavg()
    print(f"  (this machine: {os.cpu_count()} cores, load average {load[0]:.1f}, wall includes waits)")
    print(f"depth-plane fallback (no model): handle found within 5 cm in {fallback_ok} of {total} scenes")
    if fallback_ok:
        print(f"  fallback normal error (deg):     {_stats(fallback_normal)}")
        print(f"  fallback handle error (mm):      {_stats(fallback_handle)}")


def harness_resolution() -> None:
    """The same scenes at the harness camera's 128 x 128 (calibration/sim/camera.toml)."""
    from pathlib import Path  # noqa: PLC0415

    from agent.perception.calibration_files import load_camera_calibration  # noqa: PLC0415

    intrinsics = load_camera_calibration(Path("calibration/sim/camera.toml")).intrinsics
    config = PerceptionConfig()
    normal_deg, handle_mm, failures, seed = [], [], 0, 1000
    for category in CATEGORIES:
        for distance in (0.6, 1.0, 1.5):
            for angle in (-40.0, 0.0, 40.0):
                seed += 1
                scene = render_scene(
                    category,
                    distance_m=distance,
                    angle_rad=math.radians(angle),
                    seed=seed,
                    intrinsics=intrinsics,
                )
                masks = SegmentationMasks(
                    door=scene.door_mask, handle=scene.handle_mask, source="ground_truth"
                )
                try:
                    result = perceive_grasp(scene.frame, masks, scene.truth.T_base_cam, config)
                except PerceptionError:
                    failures += 1
                    continue
                normal_deg.append(math.degrees(angle_between(result.n_base, scene.truth.n_base_door)))
                handle_mm.append(float(np.linalg.norm(result.p_base - scene.truth.p_base_handle)) * 1e3)
    print(
        f"at the harness camera's {intrinsics.width} x {intrinsics.height}: "
        f"{failures} of {seed - 1000} scenes refused"
    )
    print(f"  door normal error (deg):         {_stats(normal_deg)}")
    print(f"  handle point error (mm):         {_stats(handle_mm)}")


def calibration_recovery(seeds: int = 3) -> None:
    true_k, board, T_base_arm, T_base_cam, T_gripper_board = standard_rig()
    focal_pct, cx_px, t_mm, r_deg = [], [], [], []
    for seed in range(seeds):
        rng = np.random.default_rng(100 + seed)
        images = [
            render_board(true_k, random_board_pose(true_k, board, rng), board, rng=rng) for _ in range(15)
        ]
        fit = calibrate_intrinsics(images, board)
        focal_pct += [
            100 * abs(fit.intrinsics.fx / true_k.fx - 1),
            100 * abs(fit.intrinsics.fy / true_k.fy - 1),
        ]
        cx_px.append(abs(fit.intrinsics.cx - true_k.cx))
        poses = handeye_arm_poses(
            true_k,
            board=board,
            T_arm_cam=invert_transform(T_base_arm) @ T_base_cam,
            T_gripper_board=T_gripper_board,
            count=15,
            rng=rng,
        )
        views = []
        for T_arm_gripper, T_cam_board in poses:
            seen = board_pose(render_board(true_k, T_cam_board, board, rng=rng), board, fit.intrinsics)
            if seen is not None:
                reported = perturb(
                    T_arm_gripper, rng, translation_sigma_m=0.0002, rotation_sigma_rad=math.radians(0.02)
                )
                views.append(HandEyeView(T_arm_gripper=reported, T_cam_board=seen[0], corners=seen[1]))
        result = calibrate_eye_to_hand(views, board, fit.intrinsics, T_base_arm=T_base_arm)
        t_mm.append(float(np.linalg.norm(result.T_base_cam[:3, 3] - T_base_cam[:3, 3])) * 1e3)
        r_deg.append(math.degrees(rotation_angle(T_base_cam[:3, :3].T @ result.T_base_cam[:3, :3])))
    print(f"synthetic checkerboard 9x6 x 30 mm, 15 views per fit, {seeds} seeds; arm noise 0.2 mm / 0.02 deg")
    print(f"intrinsics focal error (%):        {_stats(focal_pct)}")
    print(f"intrinsics principal point (px):   {_stats(cx_px)}")
    print(f"hand-eye translation error (mm):   {_stats(t_mm)}")
    print(f"hand-eye rotation error (deg):     {_stats(r_deg)}")


def main() -> None:
    grasp_geometry()
    harness_resolution()
    calibration_recovery()


if __name__ == "__main__":
    main()
