"""The console without a browser: its config's token rule, the snapshot the feed fills, the HTTP
endpoints, the token check beyond localhost, and the stop control."""

from __future__ import annotations

import json
import threading
import urllib.error
import urllib.request
from collections.abc import Iterator
from pathlib import Path

import pytest

from agent.config import from_mapping
from agent.console.config import ConsoleConfig
from agent.console.console import Console
from agent.console.feed import stop_text
from agent.console.view import snapshot
from agent.errors import ConfigError, DeviceConnectionError
from agent.trials import TrialStore
from tests.console.fakes import TOKEN, console, play_to_reward_window
from tests.trials.factory import MANIFEST, make_record

pytestmark = pytest.mark.unit


def test_a_bind_beyond_localhost_without_a_token_is_refused() -> None:
    with pytest.raises(ConfigError, match=r"console.*token"):
        from_mapping(ConsoleConfig, {"enabled": True, "bind": "0.0.0.0"}, key="console")


def test_a_short_token_is_refused() -> None:
    with pytest.raises(ValueError, match="at least 16"):
        ConsoleConfig(bind="0.0.0.0", token="short")


def test_localhost_needs_no_token_and_the_console_is_off_by_default() -> None:
    config = ConsoleConfig()
    assert (config.enabled, config.bind, config.token) == (False, "127.0.0.1", "")
    ConsoleConfig(bind="::1")
    ConsoleConfig(bind="localhost")


def test_a_port_outside_tcps_range_is_refused() -> None:
    with pytest.raises(ConfigError, match=r"console.port = 70000"):
        from_mapping(ConsoleConfig, {"port": 70000}, key="console")


def test_the_snapshot_shows_the_trial_the_window_and_the_images() -> None:
    c = console(ConsoleConfig(port=0))
    play_to_reward_window(c.feed)
    body = snapshot(c.feed.state)
    assert (body["phase"], body["iteration"], body["rollout"], body["policy_version"]) == ("reward", 1, 1, 0)
    assert body["reward_window"]["window_s"] == 30.0
    assert body["reward_window"]["meaning"][0] == {"keys": "KEY_PAGEDOWN", "means": "opened: reward +1"}
    assert (body["start"]["seq"], body["final"]["seq"]) == (7, 9)
    assert body["start"]["target"]["source"] == "privileged"
    assert body["health"]["arm"]["joints"][1] == {"joint": 2, "amps": 1.0, "threshold_a": 3.0}


def test_a_stop_says_why_and_what_to_do_next() -> None:
    reason, advice = stop_text(DeviceConnectionError("base: CAN link lost"))
    assert "CAN link lost" in reason
    assert "restarts" in advice
    assert stop_text(None)[0] == "the run finished"


@pytest.fixture
def served() -> Iterator[tuple[Console, str, list[int]]]:
    stops: list[int] = []
    c = console(ConsoleConfig(bind="0.0.0.0", port=0, token=TOKEN), stops=stops)
    with c:
        play_to_reward_window(c.feed)
        yield c, f"http://127.0.0.1:{c.server.address[1]}", stops


def _status(request: urllib.request.Request | str) -> int:
    try:
        with urllib.request.urlopen(request, timeout=10) as response:
            return int(response.status)
    except urllib.error.HTTPError as err:
        return err.code


def test_beyond_localhost_a_request_without_the_token_is_refused(
    served: tuple[Console, str, list[int]],
) -> None:
    _, url, _ = served
    for path in ("/", "/state", "/events", "/image/start.png"):
        assert _status(url + path) == 401, path
    assert _status(url + "/state?token=wrong") == 401


def test_with_the_token_the_state_and_the_images_are_served(served: tuple[Console, str, list[int]]) -> None:
    _, url, _ = served
    with urllib.request.urlopen(f"{url}/state?token={TOKEN}", timeout=10) as response:
        assert json.loads(response.read())["phase"] == "reward"
    bearer = urllib.request.Request(f"{url}/image/start.png", headers={"Authorization": f"Bearer {TOKEN}"})
    with urllib.request.urlopen(bearer, timeout=10) as response:
        assert response.read().startswith(b"\x89PNG")


def test_the_stop_control_stops_only_on_an_authorised_post(served: tuple[Console, str, list[int]]) -> None:
    _, url, stops = served
    assert _status(urllib.request.Request(f"{url}/stop", method="POST", data=b"")) == 401
    assert _status(urllib.request.Request(f"{url}/stop?token={TOKEN}", method="POST", data=b"")) == 403
    assert _status(f"{url}/stop?token={TOKEN}") == 404  # a GET never stops
    assert stops == []
    post = urllib.request.Request(
        f"{url}/stop?token={TOKEN}", method="POST", data=b"", headers={"X-Owmm-Console": "stop"}
    )
    assert _status(post) == 202
    assert stops == [1]


def test_a_stream_gets_the_stop_reason_before_the_server_closes() -> None:
    c = console(ConsoleConfig(port=0))
    c.open()
    try:
        response = urllib.request.urlopen(f"http://127.0.0.1:{c.server.address[1]}/events", timeout=10)
        first = json.loads(response.readline().removeprefix(b"data: "))
        assert first["stopped"] is False
        c.feed.finished(DeviceConnectionError("arm: controller error 22"))
    finally:
        c.close()
    lines = [json.loads(line.removeprefix(b"data: ")) for line in response.read().splitlines() if line]
    response.close()
    assert lines[-1]["stopped"] is True
    assert "controller error 22" in lines[-1]["stop_reason"]


def _correct(url: str, body: bytes, *, header: str = "correct") -> tuple[int, dict[str, object] | str]:
    request = urllib.request.Request(
        f"{url}/correct?token={TOKEN}", method="POST", data=body, headers={"X-Owmm-Console": header}
    )
    try:
        with urllib.request.urlopen(request, timeout=10) as response:
            return int(response.status), json.loads(response.read())
    except urllib.error.HTTPError as err:
        text = err.read().decode()
        return err.code, json.loads(text) if text.startswith("{") else text


def test_a_correction_needs_the_token_the_header_and_a_well_formed_body(
    served: tuple[Console, str, list[int]],
) -> None:
    _, url, _ = served
    unauthorised = urllib.request.Request(f"{url}/correct", method="POST", data=b"{}")
    assert _status(unauthorised) == 401
    assert _correct(url, b'{"trial": 1, "reward": 0}', header="stop")[0] == 403
    assert _correct(url, b'{"trial": 1}')[0] == 400
    assert _correct(url, b'{"trial": "one", "reward": 0}')[0] == 400
    assert _correct(url, b'{"trial": 1, "reward": true}')[0] == 400


def test_a_correction_with_no_trial_open_to_it_is_refused_as_a_conflict(
    served: tuple[Console, str, list[int]],
) -> None:
    c, url, _ = served
    status, body = _correct(url, b'{"trial": 1, "reward": 0}')
    assert status == 409
    assert isinstance(body, dict)
    assert body["status"] == "refused"
    assert snapshot(c.feed.state)["correction"]["last"]["status"] == "refused"


def test_a_correction_the_loop_applies_is_answered_and_shown(
    served: tuple[Console, str, list[int]], tmp_path: Path
) -> None:
    c, url, _ = served
    store = TrialStore.create(tmp_path / "run-test", MANIFEST)
    store.write_trial(make_record(0, reward=1))
    c.corrections.offer(0, 1)
    assert snapshot(c.feed.state)["correction"]["open"] == {"trial": 1, "reward": 1, "refusal": ""}
    loop = threading.Thread(target=_drain_until_applied, args=(c, store))  # the loop's thread
    loop.start()
    try:
        status, body = _correct(url, b'{"trial": 1, "reward": 0}')
    finally:
        loop.join(10)
    assert status == 200
    assert isinstance(body, dict)
    assert (body["status"], body["original"], body["corrected"]) == (
        "applied",
        1,
        0,
    )
    assert store.load_trial(0).reward == 0
    assert snapshot(c.feed.state)["correction"]["open"] == {"trial": 1, "reward": 0, "refusal": ""}


def _drain_until_applied(c: Console, store: TrialStore) -> None:
    if c.corrections.wait_for_request(10.0):
        c.corrections.drain(store)


def test_a_press_is_shown_as_received_with_its_acknowledgement() -> None:
    c = console(ConsoleConfig(port=0))
    play_to_reward_window(c.feed)
    answer = {"question": "opened", "value": 1, "source": "button", "acknowledged": "LED_SCROLLL flashed"}
    c.feed.event(10_000, "reward_answer", answer)
    press = snapshot(c.feed.state)["last_press"]
    assert (press["reward"], press["ack"]) == (1, "LED_SCROLLL flashed")


def test_the_sim_oracle_is_no_press() -> None:
    c = console(ConsoleConfig(port=0))
    c.feed.event(
        10_000, "reward_answer", {"question": "opened", "value": 1, "source": "sim", "acknowledged": ""}
    )
    assert snapshot(c.feed.state)["last_press"] is None
