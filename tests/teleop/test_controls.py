"""The operator's controls decode gamepad and keyboard events into commands; a recorded stream replays."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from agent.episodes import Episode, load_episode, save_episode
from agent.errors import DataError
from agent.rewards.button import EV_KEY, InputEvent
from agent.teleop.config import TeleopConfig
from agent.teleop.controls import ABS_HAT0X, ABS_HAT0Y, EV_ABS, Command, TeleopDecoder, events_for
from agent.teleop.input import InputExhaustedError, RecordedEvents, StreamedEvents, write_events
from agent.types import PrimitiveType

pytestmark = pytest.mark.unit


def _decode(events: list[InputEvent]) -> list[Command]:
    decoder = TeleopDecoder()
    return [c for c in (decoder.feed(e) for e in events) if c is not None]


def test_a_gamepad_dpad_hat_decodes_to_directions_once_per_press() -> None:
    events = [
        InputEvent(0, 0, EV_ABS, ABS_HAT0X, -1),
        InputEvent(0, 1, EV_ABS, ABS_HAT0X, 0),  # back to centre: nothing
        InputEvent(0, 2, EV_ABS, ABS_HAT0Y, -1),
        InputEvent(0, 3, EV_ABS, ABS_HAT0Y, 1),
    ]
    assert _decode(events) == [Command.LEFT, Command.UP, Command.DOWN]


def test_keys_decode_on_press_only_and_unbound_keys_are_counted() -> None:
    decoder = TeleopDecoder()
    events = [
        InputEvent(0, 0, EV_KEY, 304, 1),  # BTN_SOUTH pressed: preview
        InputEvent(0, 1, EV_KEY, 304, 2),  # autorepeat
        InputEvent(0, 2, EV_KEY, 304, 0),  # release
        InputEvent(0, 3, EV_KEY, 28, 1),  # KEY_ENTER: accept
        InputEvent(0, 4, EV_KEY, 30, 1),  # KEY_A: unbound
    ]
    assert [c for c in (decoder.feed(e) for e in events) if c] == [Command.PREVIEW, Command.ACCEPT]
    assert (decoder.commands, decoder.unbound) == (2, 1)


def test_a_recorded_gamepad_stream_decodes_to_the_commands_it_was_made_from() -> None:
    commands = [Command.PREVIEW, Command.RIGHT, Command.DEEPER, Command.UP, Command.ACCEPT, Command.OPENED]
    assert _decode(events_for(commands)) == commands


def test_a_stream_file_replays_and_then_says_it_has_ended(tmp_path: Path) -> None:
    path = tmp_path / "events.jsonl"
    write_events(path, events_for([Command.PREVIEW, Command.REDO]))
    got: list[InputEvent] = []
    with StreamedEvents(path) as reader:
        while len(got) < 8:  # each press is 4 events: press, report, release, report
            got += reader.read(0.1)
        with pytest.raises(InputExhaustedError):
            reader.read(0.1)
    assert _decode(got) == [Command.PREVIEW, Command.REDO]


def test_a_stream_file_with_a_bad_line_is_a_data_error_naming_the_line(tmp_path: Path) -> None:
    path = tmp_path / "events.jsonl"
    path.write_text("[1, 2, 3]\n")
    with StreamedEvents(path) as reader, pytest.raises(DataError, match=r"events\.jsonl:1"):
        reader.read(0.1)


def test_a_recorded_stream_ends_with_input_exhausted() -> None:
    with RecordedEvents([InputEvent(0, 0, EV_KEY, 304, 1)]) as reader:
        assert len(reader.read(0.1)) == 1
        with pytest.raises(InputExhaustedError):
            reader.read(0.1)


def test_teleop_config_refuses_a_step_outside_the_normalised_range() -> None:
    with pytest.raises(ValueError, match="grasp_step"):
        TeleopConfig(grasp_step=0.0)
    with pytest.raises(ValueError, match="preview_speed"):
        TeleopConfig(preview_speed=0.1)


def _episode(**more: object) -> Episode:
    return Episode(
        image_rgb=np.zeros((4, 4, 3), np.uint8),
        image_depth_m=None,
        grasp_offset=(0.0, 0.1, -0.1),
        types=(PrimitiveType.OPEN, PrimitiveType.OPEN),
        params=(-0.5, -0.2),
        object_id="A1",
        source="teleop",
        stamp_ns=1,
        success=True,
        **more,  # type: ignore[arg-type]
    )


def test_an_episode_keeps_its_operator_and_calibration(tmp_path: Path) -> None:
    path = save_episode(
        tmp_path / "a", _episode(operator="ana", calibration=(("camera_calibration_sha256", "ab12"),))
    )
    loaded = load_episode(path)
    assert loaded.operator == "ana"
    assert loaded.calibration == (("camera_calibration_sha256", "ab12"),)


def test_an_episode_written_before_operator_and_calibration_existed_still_loads(tmp_path: Path) -> None:
    import io
    import json

    meta = {  # exactly the keys the format had before (format_version 1)
        "format_version": 1,
        "grasp_offset": [0.0, 0.1, -0.1],
        "types": ["OPEN", "OPEN"],
        "params": [-0.5, -0.2],
        "object_id": "A1",
        "source": "sim-expert",
        "stamp_ns": 1,
        "success": True,
        "extra": {"seed": "3"},
    }
    buf = io.BytesIO()
    np.savez_compressed(
        buf, image_rgb=np.zeros((4, 4, 3), np.uint8), meta=np.frombuffer(json.dumps(meta).encode(), np.uint8)
    )
    path = tmp_path / "old.episode.npz"
    path.write_bytes(buf.getvalue())
    loaded = load_episode(path)
    assert (loaded.operator, loaded.calibration, loaded.extra) == ("", (), (("seed", "3"),))


def test_the_guides_control_picture_is_drawn_from_the_bindings() -> None:
    from agent.teleop.diagram import render

    doc = Path(__file__).resolve().parents[2] / "docs" / "teleop" / "controls.svg"
    assert doc.read_text() == render(), (
        "regenerate: python -m agent.teleop.diagram > docs/teleop/controls.svg"
    )


def test_the_preview_slows_every_speed_and_stretches_every_hold_so_each_primitive_goes_as_far() -> None:
    from agent.primitives import PrimitiveConfig
    from agent.teleop.session import slowed

    full = PrimitiveConfig()
    half = slowed(full, 0.5)
    assert half.open_max_speed == full.open_max_speed / 2
    assert half.arm_speed == full.arm_speed / 2
    for speed, hold in (
        ("open_max_speed", "open_duration_s"),
        ("rotate_max_yaw_rate", "rotate_duration_s"),
        ("unlock_max_yaw_rate", "unlock_duration_s"),
    ):
        assert getattr(half, speed) * getattr(half, hold) == pytest.approx(
            getattr(full, speed) * getattr(full, hold)
        )
    assert slowed(full, 1.0) is full
