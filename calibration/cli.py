"""`owmm calib ...`: capture calibration views, fit intrinsics and the hand-eye extrinsic, validate.

    owmm calib capture --out views/ (--realsense | --replay PATH) [--poses prompt]
    owmm calib intrinsics --images views/ --board 9x6 --square-m 0.025 --out intrinsics.toml
    owmm calib handeye --views views/ --intrinsics intrinsics.toml --board 9x6 --square-m 0.025 \
        --out camera.toml
    owmm calib validate camera.toml [--views views/ --board 9x6 --square-m 0.025]

A views folder holds colour PNGs and, for hand-eye, `poses.toml` with one `[[view]]` per image:
`image = "..."`, `translation_m = [x, y, z]`, `quaternion_xyzw = [...]` (T_arm_gripper from the arm).
Nothing is saved whose residuals exceed the bounds.
"""

from __future__ import annotations

import argparse
import datetime
import math
import tomllib
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from agent.camera.interface import Camera
from agent.camera.intrinsics_io import intrinsics_from_table, intrinsics_to_toml
from agent.errors import DataError
from agent.perception.calibration_files import (
    CalibrationResiduals,
    CameraCalibration,
    load_camera_calibration,
)
from agent.perception.geometry import (
    Transform,
    make_transform,
    quaternion_to_rotation,
    rotation_to_quaternion,
)
from agent.storage import atomic_write_bytes
from calibration.board import Checkerboard
from calibration.handeye import METHODS, HandEyeView, board_pose, calibrate_eye_to_hand
from calibration.intrinsics import calibrate_intrinsics
from calibration.validate import CalibrationRejectedError, ValidationBounds, save_if_valid, validate

INTRINSICS_FORMAT = "owmm.camera_intrinsics"


def register(sub: Any) -> None:
    parser: argparse.ArgumentParser = sub.add_parser(
        "calib", help="camera calibration: capture, fit, validate"
    )
    commands = parser.add_subparsers(dest="calib_command", metavar="STEP", required=True)

    def board_args(p: argparse.ArgumentParser) -> None:
        p.add_argument("--board", default="9x6", help="inner corners COLSxROWS (default 9x6)")
        p.add_argument("--square-m", type=float, default=0.025, help="square size in m (default 0.025)")

    def bound_args(p: argparse.ArgumentParser) -> None:
        defaults = ValidationBounds()
        p.add_argument("--max-reprojection-px", type=float, default=defaults.max_reprojection_rms_px)
        p.add_argument("--max-handeye-mm", type=float, default=defaults.max_handeye_translation_rms_m * 1e3)
        p.add_argument(
            "--max-handeye-deg", type=float, default=math.degrees(defaults.max_handeye_rotation_rms_rad)
        )

    p = commands.add_parser("capture", help="save camera frames (and arm poses) on Enter")
    p.add_argument("--out", type=Path, required=True)
    source = p.add_mutually_exclusive_group(required=True)
    source.add_argument("--realsense", action="store_true", help="a D435 through pyrealsense2")
    source.add_argument("--replay", type=Path, help="a recorded frame folder or bag")
    p.add_argument(
        "--poses",
        choices=["none", "prompt"],
        default="none",
        help="prompt: type the arm pose the pendant shows (x y z in mm, roll pitch yaw in deg)",
    )
    p.set_defaults(func=run_capture)

    p = commands.add_parser("intrinsics", help="fit intrinsics from checkerboard images")
    p.add_argument("--images", type=Path, required=True)
    p.add_argument("--out", type=Path, required=True)
    board_args(p)
    bound_args(p)
    p.set_defaults(func=run_intrinsics)

    p = commands.add_parser("handeye", help="fit the camera-to-base extrinsic from arm poses and board views")
    p.add_argument("--views", type=Path, required=True)
    p.add_argument("--intrinsics", type=Path, required=True)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--camera", default="d435", help="name stored in the file")
    p.add_argument(
        "--base-arm",
        default="0,0,0,0,0,0",
        help="the arm's mount on the base: x,y,z (m), roll,pitch,yaw (deg)",
    )
    p.add_argument("--method", choices=sorted(METHODS), default="park")
    board_args(p)
    bound_args(p)
    p.set_defaults(func=run_handeye)

    p = commands.add_parser(
        "validate", help="check a calibration file (and optionally fresh views) against bounds"
    )
    p.add_argument("calibration", type=Path)
    p.add_argument("--views", type=Path, default=None)
    p.add_argument("--base-arm", default="0,0,0,0,0,0")
    board_args(p)
    bound_args(p)
    p.set_defaults(func=run_validate)


def _bounds(args: argparse.Namespace) -> ValidationBounds:
    return ValidationBounds(
        max_reprojection_rms_px=args.max_reprojection_px,
        max_handeye_translation_rms_m=args.max_handeye_mm * 1e-3,
        max_handeye_rotation_rms_rad=math.radians(args.max_handeye_deg),
    )


def rpy_transform(x: float, y: float, z: float, *, roll: float, pitch: float, yaw: float) -> Transform:
    """T from a position and roll-pitch-yaw (rad) as the xArm reports it: R = Rz(yaw) Ry(pitch) Rx(roll)."""
    cr, sr, cp, sp, cy, sy = (
        math.cos(roll),
        math.sin(roll),
        math.cos(pitch),
        math.sin(pitch),
        math.cos(yaw),
        math.sin(yaw),
    )
    R = np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )
    return make_transform(R, np.array([x, y, z]))


def _base_arm(text: str) -> Transform:
    try:
        x, y, z, roll, pitch, yaw = (float(v) for v in text.split(","))
    except ValueError as err:
        raise DataError(f"--base-arm {text!r}: expected x,y,z,roll,pitch,yaw") from err
    return rpy_transform(x, y, z, roll=math.radians(roll), pitch=math.radians(pitch), yaw=math.radians(yaw))


def _grey(path: Path) -> npt.NDArray[np.uint8]:
    image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if image is None:
        raise DataError(f"{path} is not a readable image")
    return np.asarray(image, dtype=np.uint8)


def _board(args: argparse.Namespace) -> Checkerboard:
    try:
        return Checkerboard.parse(args.board, args.square_m)
    except ValueError as err:
        raise DataError(str(err)) from err


def _now() -> str:
    return datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")


def run_intrinsics(args: argparse.Namespace) -> int:
    paths = sorted(p for p in args.images.iterdir() if p.suffix.lower() in (".png", ".jpg"))
    result = calibrate_intrinsics([_grey(p) for p in paths], _board(args))
    bound = args.max_reprojection_px
    print(f"board found in {len(result.used_views)} of {len(paths)} images")
    print(f"intrinsics: {result.intrinsics}")
    print(f"reprojection RMS: {result.reprojection_rms_px:.4f} px (bound {bound} px)")
    worst = int(np.argmax(result.per_view_rms_px))
    print(f"worst view: {paths[result.used_views[worst]].name} at {result.per_view_rms_px[worst]:.4f} px")
    if not result.reprojection_rms_px <= bound:  # NaN is not within any bound
        print(f"NOT SAVED: reprojection RMS over {bound} px")
        return 1
    text = (
        f'format = "{INTRINSICS_FORMAT}"\nversion = 1\ncreated = "{_now()}"\n'
        f"reprojection_rms_px = {result.reprojection_rms_px!r}\n\n" + intrinsics_to_toml(result.intrinsics)
    )
    atomic_write_bytes(args.out, text.encode())
    print(f"saved {args.out}")
    return 0


def load_intrinsics_file(path: Path) -> tuple[Any, float]:
    try:
        data = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as err:
        raise DataError(f"{path}: {err}") from err
    if data.get("format") != INTRINSICS_FORMAT or data.get("version") != 1:
        raise DataError(f"{path}: not an {INTRINSICS_FORMAT} version 1 file")
    rms = data.get("reprojection_rms_px")
    if not isinstance(rms, float | int):
        raise DataError(f"{path}: reprojection_rms_px missing")
    return intrinsics_from_table(data.get("intrinsics", {}), where=f"{path}:intrinsics"), float(rms)


def load_views(folder: Path, board: Checkerboard, intrinsics: Any) -> list[HandEyeView]:
    """The views of `poses.toml` whose image shows the board."""
    try:
        entries = tomllib.loads((folder / "poses.toml").read_text()).get("view", [])
    except (OSError, tomllib.TOMLDecodeError) as err:
        raise DataError(f"{folder}/poses.toml: {err}") from err
    views = []
    for k, entry in enumerate(entries):
        try:
            t = [float(v) for v in entry["translation_m"]]
            q = [float(v) for v in entry["quaternion_xyzw"]]
            image = _grey(folder / str(entry["image"]))
        except (KeyError, TypeError, ValueError) as err:
            raise DataError(f"{folder}/poses.toml view {k}: {err}") from err
        seen = board_pose(image, board, intrinsics)
        if seen is None:
            print(f"view {k} ({entry['image']}): no board, skipped")
            continue
        T_arm_gripper = make_transform(quaternion_to_rotation((q[0], q[1], q[2], q[3])), np.array(t))
        views.append(HandEyeView(T_arm_gripper=T_arm_gripper, T_cam_board=seen[0], corners=seen[1]))
    return views


def run_handeye(args: argparse.Namespace) -> int:
    board = _board(args)
    intrinsics, reprojection = load_intrinsics_file(args.intrinsics)
    views = load_views(args.views, board, intrinsics)
    result = calibrate_eye_to_hand(
        views, board, intrinsics, T_base_arm=_base_arm(args.base_arm), method=args.method
    )
    calibration = CameraCalibration(
        intrinsics=intrinsics,
        T_base_cam=result.T_base_cam,
        camera=args.camera,
        created=_now(),
        source=f"owmm calib handeye ({args.method}), {result.views} views",
        residuals=CalibrationResiduals(
            reprojection_rms_px=reprojection,
            handeye_translation_rms_m=result.translation_rms_m,
            handeye_rotation_rms_rad=result.rotation_rms_rad,
        ),
    )
    print(f"T_base_cam translation: {np.round(result.T_base_cam[:3, 3], 4)} m")
    print(f"chain reprojection RMS: {result.reprojection_rms_px:.3f} px")
    try:
        report = save_if_valid(args.out, calibration, _bounds(args))
    except CalibrationRejectedError as err:
        for line in validate(calibration, _bounds(args)).lines:
            print(line)
        print(f"NOT SAVED: {err}")
        return 1
    for line in report.lines:
        print(line)
    print(f"saved {args.out}")
    return 0


def run_validate(args: argparse.Namespace) -> int:
    calibration = load_camera_calibration(args.calibration)  # validates the file's layout and values
    print(f"{args.calibration}: {calibration.camera or 'camera'}, {calibration.source}")
    bounds = _bounds(args)
    report = validate(calibration, bounds)
    print("stored residuals:")
    for line in report.lines:
        print(f"  {line}")
    ok = report.ok
    if args.views is not None:
        board = _board(args)
        views = load_views(args.views, board, calibration.intrinsics)
        refit = calibrate_eye_to_hand(
            views, board, calibration.intrinsics, T_base_arm=_base_arm(args.base_arm)
        )
        delta = np.linalg.inv(calibration.T_base_cam) @ refit.T_base_cam
        shift_m = float(np.linalg.norm(refit.T_base_cam[:3, 3] - calibration.T_base_cam[:3, 3]))
        turn_deg = math.degrees(2 * math.acos(min(1.0, abs(rotation_to_quaternion(delta[:3, :3])[3]))))
        print(
            f"fresh views ({refit.views}): stored extrinsic off by {shift_m * 1e3:.2f} mm, {turn_deg:.3f} deg"
        )
        ok = ok and shift_m <= bounds.max_handeye_translation_rms_m
        ok = ok and math.radians(turn_deg) <= bounds.max_handeye_rotation_rms_rad
    print("VALID" if ok else "INVALID: recalibrate")
    return 0 if ok else 1


def _open_camera(args: argparse.Namespace) -> Camera:
    if args.realsense:
        from agent.camera.realsense import RealSenseCamera, RealSenseConfig  # noqa: PLC0415

        return RealSenseCamera(RealSenseConfig())
    from agent.camera.replay import ReplayCamera, ReplayConfig  # noqa: PLC0415

    return ReplayCamera(ReplayConfig(path=args.replay, loop=True))


def run_capture(args: argparse.Namespace) -> int:
    """Interactive: Enter saves the newest frame (and asks for the arm pose); q then Enter finishes."""
    args.out.mkdir(parents=True, exist_ok=True)
    entries: list[str] = []
    with _open_camera(args) as camera:
        while True:
            answer = input(f"[{len(entries)} saved] Enter to capture, q to finish: ").strip().lower()
            if answer == "q":
                break
            frame = camera.read(timeout_s=2.0)
            name = f"view_{len(entries):03d}.png"
            cv2.imwrite(str(args.out / name), cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2BGR))
            entry = f'[[view]]\nimage = "{name}"\n'
            if args.poses == "prompt":
                x, y, z, roll, pitch, yaw = _ask_pose()
                T = rpy_transform(
                    x * 1e-3,
                    y * 1e-3,
                    z * 1e-3,
                    roll=math.radians(roll),
                    pitch=math.radians(pitch),
                    yaw=math.radians(yaw),
                )
                q = rotation_to_quaternion(T[:3, :3])
                entry += f"translation_m = {[float(v) for v in T[:3, 3]]}\nquaternion_xyzw = {list(q)}\n"
            entries.append(entry)
            print(f"saved {name}")
    if args.poses == "prompt" and entries:
        atomic_write_bytes(args.out / "poses.toml", "\n".join(entries).encode())
    print(f"{len(entries)} views in {args.out}")
    return 0


def _ask_pose() -> tuple[float, ...]:
    while True:
        text = input("arm TCP pose 'x y z roll pitch yaw' (mm, deg): ")
        try:
            values = tuple(float(v) for v in text.replace(",", " ").split())
        except ValueError:
            values = ()
        if len(values) == 6:
            return values
        print("expected six numbers")
