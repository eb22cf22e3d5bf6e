"""`python -m harness.bag_view`: one picture of a recorded trial, drawn from the bag alone."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import pytest
from mcap.reader import make_reader
from PIL import Image

from harness.bag_view import main, render

pytestmark = pytest.mark.sim

FIXTURES = Path(__file__).resolve().parents[2] / "harness/fixtures/recorded"


def _bag(name: str) -> Path:
    (bag,) = (FIXTURES / name / "run/bags").iterdir()
    return bag


def _mcap_counts(bag: Path) -> Counter[str]:
    counts: Counter[str] = Counter()
    (path,) = bag.glob("*.mcap")
    with path.open("rb") as f:
        for _, channel, _ in make_reader(f).iter_messages():
            counts[channel.topic] += 1
    return counts


def test_the_picture_draws_what_the_bag_holds(tmp_path: Path) -> None:
    bag = _bag("safety_trip")
    view = render(bag, tmp_path / "trip.png")
    # The topic table is the independent reader's, message for message.
    assert {t: n for t, (_, n) in view.topics.items()} == dict(_mcap_counts(bag))
    assert view.current_samples == view.topics["/arm/joint_states"][1]
    assert view.base_commands == view.topics["/base/cmd_vel"][1]
    assert "safety_trip" in view.events
    # The perceived handle projects into the frame it was perceived in (128 x 128 in the simulator).
    assert view.target_px is not None
    assert all(0 <= v < 128 for v in view.target_px)
    with Image.open(tmp_path / "trip.png") as png:
        assert png.size == (1120, 720)


def test_the_command_writes_the_picture_of_a_trial_recorded_against_the_shims(tmp_path: Path) -> None:
    out = tmp_path / "shims.png"
    assert main([str(_bag("shims_safety_trip")), "--out", str(out)]) == 0
    with Image.open(out) as png:
        assert png.size == (1120, 720)
