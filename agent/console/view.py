"""What the page is sent: the snapshot as JSON-ready data, and the images as PNG with the grasp
target drawn on I_s. Runs on the server's threads, never on the loop's or a driver's."""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from agent.base.ranger_codec import RangerCodecError, SystemState, decode_frame, describe_errors
from agent.camera.interface import RGBDFrame
from agent.console.state import ConsoleState, Health, Shot
from agent.loop.corrections import CorrectionResult

LINK_STALE_S = 1.0  # a device whose last report is older than this is shown as silent


def snapshot(state: ConsoleState) -> dict[str, Any]:
    """The page's whole state, copied under the lock (the copy is small: no image data)."""
    run = state.run
    with state.lock:
        f = state.fields
        version = state.version
        index = f.trial_index if f.trial_index is not None else f.trials_done
        body: dict[str, Any] = {
            "version": version,
            "server_time_s": time.time(),
            "object_id": run.object_id,
            "run_id": f.run_id,
            "phase": f.phase,
            "phase_since_s": f.phase_wall_s,
            "trials_done": f.trials_done,
            "total_trials": run.iterations * run.rollouts_per_iteration,
            "iteration": min(index // run.rollouts_per_iteration + 1, run.iterations),
            "iterations": run.iterations,
            "rollout": index % run.rollouts_per_iteration + 1,
            "rollouts": run.rollouts_per_iteration,
            "policy_version": f.policy_version,
            "reward_kind": run.reward_kind,
            "reward_window": _window(state, f.reward_window_wall_s),
            "last_reward": f.last_reward,
            "curve": [dataclasses.asdict(p) for p in f.curve],
            "trips": [dataclasses.asdict(t) for t in f.trips],
            "start": _shot(f.start, "start"),
            "final": _shot(f.final, "final"),
            "stopped": f.stopped,
            "stop_reason": f.stop_reason,
            "stop_advice": f.stop_advice,
            "last_press": None
            if f.last_press is None
            else {"reward": f.last_press[0], "wall_time_s": f.last_press[1], "ack": f.last_press[2]},
        }
        health = dataclasses.replace(f.health)
    body["health"] = _health(health)
    body["correction"] = _correction(state)
    return body


def _correction(state: ConsoleState) -> dict[str, Any]:
    """Which trial "correct the last reward" would change now (None: none), and the last outcome."""
    if state.corrections is None:
        return {"open": None, "last": None}
    now, last = state.corrections.view()
    return {
        "open": None
        if now is None
        else {"trial": now.trial_index + 1, "reward": now.reward, "refusal": now.refusal},
        "last": None if last is None else result_json(last),
    }


def result_json(result: CorrectionResult) -> dict[str, Any]:
    """A correction's outcome as the page and `POST /correct` show it (trial numbers from 1)."""
    return {
        "status": result.status,
        "trial": result.trial_index + 1,
        "original": result.original,
        "corrected": result.corrected,
        "message": result.message,
        "wall_time_s": result.wall_time_ns * 1e-9,
    }


def _window(state: ConsoleState, opened_s: float | None) -> dict[str, Any] | None:
    if opened_s is None:
        return None
    run = state.run
    meaning = [{"keys": keys, "means": means} for keys, means in run.press_meaning]
    return {"opened_s": opened_s, "window_s": run.window_s, "meaning": meaning}


def _shot(shot: Shot | None, name: str) -> dict[str, Any] | None:
    if shot is None:
        return None
    body: dict[str, Any] = {"trial": shot.trial_index + 1, "seq": shot.frame.seq, "url": f"/image/{name}.png"}
    if shot.target is not None:
        p, n = shot.target.p_base, shot.target.n_base
        body["target"] = {"p_base": list(p), "n_base": list(n), "source": shot.target.source}
    return body


def _age_s(ns: int | None, now_ns: int) -> float | None:
    return None if ns is None else (now_ns - ns) * 1e-9


def _health(h: Health) -> dict[str, Any]:
    now = time.monotonic_ns()
    arm_age = _age_s(h.currents_ns, now)
    joints = [
        {"joint": j + 1, "amps": a, "threshold_a": h.thresholds_a[j] if j < len(h.thresholds_a) else None}
        for j, a in enumerate(h.currents_a)
    ]
    base_age = _age_s(h.wheel_ns, now)
    base: dict[str, Any] = {"age_s": base_age, "link": base_age is not None and base_age < LINK_STALE_S}
    if h.base_status is not None:
        try:
            status = decode_frame(0x211, h.base_status)
        except RangerCodecError as err:
            base["status_error"] = str(err)
        else:
            if isinstance(status, SystemState):
                base["battery_v"] = status.battery_voltage
                base["errors"] = describe_errors(status.error_code)
                base["vehicle_state"] = status.vehicle_state.name
                base["control_mode"] = status.control_mode.name
    arm = {"age_s": arm_age, "link": arm_age is not None and arm_age < LINK_STALE_S, "joints": joints}
    return {"arm": arm, "base": base}


def shot_png(shot: Shot, T_base_cam: npt.NDArray[np.float64] | None) -> bytes:
    """I_s or I_f as PNG; the grasp target as a ring with its door normal, where it can be projected
    (a calibrated camera: `T_base_cam`, p_base = T_base_cam p_cam)."""
    bgr = cv2.cvtColor(np.ascontiguousarray(shot.frame.rgb), cv2.COLOR_RGB2BGR)
    if shot.target is not None and T_base_cam is not None:
        p, n = np.asarray(shot.target.p_base), np.asarray(shot.target.n_base)
        tip, head = (
            project_point(shot.frame, T_base_cam, p),
            project_point(shot.frame, T_base_cam, p + 0.1 * n),
        )
        if tip is not None:
            radius = max(3, bgr.shape[1] // 40)
            cv2.circle(bgr, tip, radius, (0, 0, 255), max(1, radius // 3))
            if head is not None:
                cv2.line(bgr, tip, head, (0, 255, 255), max(1, radius // 4))
    ok, data = cv2.imencode(".png", bgr)
    if not ok:
        raise ValueError("cv2 could not encode the image as PNG")
    return bytes(data.tobytes())


def project_point(
    frame: RGBDFrame, T_base_cam: npt.NDArray[np.float64], p_base: npt.NDArray[np.float64]
) -> tuple[int, int] | None:
    """The pixel of base-frame point `p_base` in `frame`'s camera; None behind it or not finite (the
    console's I_s, the teleoperation's live view)."""
    k = frame.intrinsics
    p_cam = np.linalg.inv(T_base_cam) @ np.append(p_base, 1.0)
    if not np.all(np.isfinite(p_cam)) or p_cam[2] <= 1e-3:
        return None
    # the image may be smaller than the intrinsics' size (the sim renders the policy's resolution)
    sx, sy = frame.rgb.shape[1] / k.width, frame.rgb.shape[0] / k.height
    u = (k.fx * p_cam[0] / p_cam[2] + k.cx) * sx
    v = (k.fy * p_cam[1] / p_cam[2] + k.cy) * sy
    if not (np.isfinite(u) and np.isfinite(v)) or abs(u) > 1e5 or abs(v) > 1e5:
        return None
    return round(float(u)), round(float(v))
