"""`owmm demos record`: teleoperated demonstrations on the robot (or the simulated robot), one at a time.

A thin shell over `agent.teleop.session.DemoRecorder`. The operator's device is `[teleop] device`
(`--device`), or a recorded event stream (`--events FILE`, a file or a named pipe). The harness adds
`owmm demos --sim` (the scripted expert's demonstrations) to the same command.
"""

from __future__ import annotations

import argparse
import getpass
import hashlib
import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from agent.config import AgentConfig, load_config
from agent.errors import ConfigError

DEFAULT_OUT = Path("demos") / "teleop"


def register(sub: Any) -> None:
    demos = sub.add_parser("demos", help="demonstrations: record by teleoperation (the harness adds --sim)")
    demos.set_defaults(func=_no_subcommand)
    kinds = demos.add_subparsers(dest="demos_command", metavar="DEMOSCOMMAND")
    record = kinds.add_parser(
        "record", help="give demonstrations by gamepad or keyboard, each step previewed on the robot"
    )
    record.add_argument("--object", required=True, help="the object id (catalogue id in simulation)")
    record.add_argument(
        "--out", type=Path, default=DEFAULT_OUT, help=f"episode folder (default {DEFAULT_OUT})"
    )
    record.add_argument("--count", type=_positive_int, help="stop after this many saved demonstrations")
    record.add_argument("--operator", default=None, help="who gives them (default: the login name)")
    record.add_argument("--device", help="evdev node of the gamepad or keyboard (default: [teleop] device)")
    record.add_argument(
        "--events", type=Path, help="a recorded input stream (JSON lines) instead of a device"
    )
    record.add_argument("--capture", type=Path, help="also append every input event read to this file")
    record.add_argument(
        "--view", type=Path, help="keep a PNG of the live view here (needs [grasp] calibration_path)"
    )
    record.add_argument("--seed", type=int, help="seed of the simulated robot (default: [robot] seed)")
    record.add_argument("--hardware-config", type=Path, help="the hardware backend's TOML file")
    record.set_defaults(func=run_record)


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value}: expected an integer >= 1")
    return value


def _no_subcommand(args: argparse.Namespace) -> int:
    raise ConfigError(
        "owmm demos: name what to do: `record` (teleoperation), or --sim (the harness's expert)"
    )


def _sha256(path: Path) -> str:
    try:
        return hashlib.sha256(path.read_bytes()).hexdigest()
    except OSError as err:
        raise ConfigError(f"{path}: cannot read it: {err}") from err


def calibration_in_force(config: AgentConfig, hardware_config: Path | None) -> list[tuple[str, str]]:
    """What a demonstration's numbers depend on: the camera calibration (file and digest), the hardware
    file, and the primitive geometry that scales g to metres."""
    prim = config.primitives
    pairs = [
        ("robot_backend", config.robot.backend),
        ("grasp_source", config.grasp.source),
        ("grasp_offset_scale_m", json.dumps(list(prim.grasp_offset_scale))),
        ("arm_mount", json.dumps(list(prim.arm_mount))),
        ("standoff_m", f"{prim.standoff:g}"),
    ]
    if config.grasp.calibration_path is not None:
        path = config.grasp.calibration_path
        pairs += [("camera_calibration", str(path)), ("camera_calibration_sha256", _sha256(path))]
    if hardware_config is not None:
        pairs += [
            ("hardware_config", str(hardware_config)),
            ("hardware_config_sha256", _sha256(hardware_config)),
        ]
    return pairs


def _operator(name: str | None) -> str:
    if name:
        return name
    try:
        return getpass.getuser()
    except (KeyError, OSError):
        return os.environ.get("USER", "") or "unknown"


def run_record(args: argparse.Namespace) -> int:
    # Imported here: the drivers, perception and torch are not needed for `owmm --help`.
    import dataclasses  # noqa: PLC0415

    from agent.adapters import make_grasp_targets, resetter_for_robot  # noqa: PLC0415
    from agent.cli.learn_cmd import check_hardware_config, open_robot  # noqa: PLC0415
    from agent.rewards.button import EventReader  # noqa: PLC0415
    from agent.teleop.input import CapturingReader, StreamedEvents, open_device  # noqa: PLC0415
    from agent.teleop.session import DemoRecorder  # noqa: PLC0415

    config = load_config(args.config)
    try:
        if args.seed is not None:
            config = dataclasses.replace(config, robot=dataclasses.replace(config.robot, seed=args.seed))
        teleop = (
            config.teleop if args.device is None else dataclasses.replace(config.teleop, device=args.device)
        )
    except ValueError as err:
        raise ConfigError(str(err)) from err
    check_hardware_config(args.hardware_config)
    if args.events is None and not teleop.device:
        raise ConfigError(
            "no input: name the gamepad's event node ([teleop] device or --device), or --events FILE"
        )
    calibration = calibration_in_force(config, args.hardware_config)
    operator = _operator(args.operator)
    reader: EventReader = StreamedEvents(args.events) if args.events is not None else open_device(teleop)
    if args.capture is not None:
        reader = CapturingReader(reader, args.capture)

    def say(text: str) -> None:
        print(text, flush=True)

    show_view = None if args.view is None else _view_writer(args.view, config)

    robot = open_robot(config, object_id=args.object, hardware_config=args.hardware_config)
    with robot, reader:
        recorder = DemoRecorder(
            robot=robot,
            reader=reader,
            grasp_targets=make_grasp_targets(robot, config),
            resetter=resetter_for_robot(robot, config.odometry),
            config=teleop,
            primitives=config.primitives,
            loop=config.adapt,
            num_primitives=config.policy.num_primitives,
            object_id=args.object,
            out=args.out,
            operator=operator,
            calibration=calibration,
            say=say,
            show_view=show_view,
        )
        attempts = recorder.record(args.count)
    print(summary(attempts, clock="simulated" if robot.sim is not None else "wall"))
    return 0


def _view_writer(path: Path, config: AgentConfig) -> Any:
    """The live view's callback: the PNG at `path`, rewritten atomically each time g changes."""
    import numpy as np  # noqa: PLC0415

    from agent.perception.calibration_files import load_camera_calibration  # noqa: PLC0415
    from agent.storage import atomic_write_bytes  # noqa: PLC0415
    from agent.teleop.view import live_view_png  # noqa: PLC0415

    if config.grasp.calibration_path is None:
        raise ConfigError("--view needs the camera's extrinsic: set [grasp] calibration_path")
    T_base_cam = load_camera_calibration(config.grasp.calibration_path).T_base_cam

    def show(frame: Any, target: Any, point: Any, g: Any) -> None:
        atomic_write_bytes(path, live_view_png(frame, target, point, g, np.asarray(T_base_cam)))

    return show


def summary(attempts: Sequence[Any], *, clock: str) -> str:
    """One paragraph of the session's effort: saved, kept out (and why), commands, redo rate, time."""
    saved = [a for a in attempts if a.outcome == "saved"]
    previews = sum(a.previews for a in attempts)
    redos = sum(a.redos for a in attempts)
    outcomes: dict[str, int] = {}
    for a in attempts:
        outcomes[a.outcome] = outcomes.get(a.outcome, 0) + 1
    lines = [
        f"{len(saved)} of {len(attempts)} demonstrations saved ("
        + ", ".join(f"{k} {v}" for k, v in sorted(outcomes.items()))
        + ")"
    ]
    if attempts:
        lines.append(
            f"{sum(a.commands for a in attempts)} commands in all; {previews} previews, {redos} redone"
            f" (redo rate {redos / previews if previews else 0.0:.2f})"
        )
    if saved:
        per = sum(a.duration_s for a in saved) / len(saved)
        lines.append(f"{per:.1f} s ({clock} clock) and {sum(a.commands for a in saved) / len(saved):.1f}"
                     " commands per saved demonstration")  # fmt: skip
    return "\n".join(lines)
