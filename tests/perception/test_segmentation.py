"""Segmenters: the model-server client against a local HTTP server, ground truth from labels, and the
depth-plane fallback on rendered scenes."""

from __future__ import annotations

import base64
import json
import math
import socket
import threading
from collections.abc import Callable, Iterator
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import cv2
import numpy as np
import pytest

from agent.camera.interface import CameraIntrinsics, RGBDFrame
from agent.errors import DeviceConnectionError, DeviceTimeoutError, ProtocolError
from agent.perception.depth_plane import DepthPlaneSegmenter
from agent.perception.geometry import PerceptionError, angle_between
from agent.perception.grasp import PerceptionConfig, perceive_grasp
from agent.perception.model_server import ModelServerConfig, ModelServerSegmenter
from agent.perception.segmentation import GroundTruthSegmenter
from tests.perception.scenes import Category, render_scene

pytestmark = pytest.mark.unit

K = CameraIntrinsics(width=16, height=12, fx=15.0, fy=15.0, cx=7.5, cy=5.5)
FRAME = RGBDFrame(
    stamp_ns=7,
    seq=1,
    rgb=np.zeros((12, 16, 3), np.uint8),
    depth_m=np.ones((12, 16), np.float32),
    intrinsics=K,
)


def _png_b64(mask: np.ndarray) -> str:
    ok, png = cv2.imencode(".png", mask.astype(np.uint8) * 255)
    assert ok
    return base64.b64encode(png.tobytes()).decode()


Reply = Callable[[dict[str, object]], tuple[int, bytes]]


def _good_reply(request: dict[str, object]) -> tuple[int, bytes]:
    door = np.zeros((12, 16), bool)
    door[2:10, 2:14] = True
    handle = np.zeros((12, 16), bool)
    handle[5:7, 10:12] = True
    assert request["width"] == 16
    prompts = request["prompts"]
    assert isinstance(prompts, dict)
    assert prompts["handle"] == "door handle"
    return 200, json.dumps({"masks": {"door": _png_b64(door), "handle": _png_b64(handle)}}).encode()


@pytest.fixture
def server() -> Iterator[tuple[ThreadingHTTPServer, list[Reply], threading.Event]]:
    replies: list[Reply] = [_good_reply]
    release = threading.Event()

    class Handler(BaseHTTPRequestHandler):
        def do_GET(self) -> None:
            self.send_response(200 if self.path == "/health" else 404)
            self.end_headers()

        def do_POST(self) -> None:
            body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
            status, payload = replies[0](body)
            if status == 0:  # hold the reply until the test lets go: a server that is too slow
                release.wait(timeout=5.0)
                status = 500
            self.send_response(status)
            self.send_header("Content-Length", str(len(payload)))
            self.end_headers()
            self.wfile.write(payload)

        def log_message(self, format: str, *args: object) -> None:
            pass

    httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    httpd.daemon_threads = True
    thread = threading.Thread(target=httpd.serve_forever, args=(0.02,), name="test-model-server")
    thread.start()
    yield httpd, replies, release
    release.set()
    httpd.shutdown()
    httpd.server_close()
    thread.join()


def _client(httpd: ThreadingHTTPServer, **kwargs: object) -> ModelServerSegmenter:
    host, port = httpd.server_address[:2]
    return ModelServerSegmenter(ModelServerConfig(url=f"http://{host!s}:{port}", **kwargs))  # type: ignore[arg-type]


def test_model_server_masks_come_back_as_bool_arrays(
    server: tuple[ThreadingHTTPServer, list[Reply], threading.Event],
) -> None:
    with _client(server[0]) as segmenter:
        masks = segmenter.segment(FRAME)
    assert masks.door.sum() == 96
    assert masks.handle.sum() == 4
    assert masks.source == "model_server"


def test_model_server_that_is_down_is_a_connection_error() -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # bound but not listening: connections are refused
        segmenter = ModelServerSegmenter(ModelServerConfig(url=f"http://127.0.0.1:{port}"))
        with pytest.raises(DeviceConnectionError, match="down"):
            segmenter.open()


def test_model_server_that_is_too_slow_is_a_timeout(
    server: tuple[ThreadingHTTPServer, list[Reply], threading.Event],
) -> None:
    server[1][0] = lambda request: (0, b"")
    with _client(server[0], request_timeout_s=0.2) as segmenter, pytest.raises(DeviceTimeoutError):
        segmenter.segment(FRAME)


def test_model_server_garbled_reply_is_a_protocol_error(
    server: tuple[ThreadingHTTPServer, list[Reply], threading.Event],
) -> None:
    server[1][0] = lambda request: (200, b'{"masks": {"door": "not base64!", "handle": ""}}')
    with _client(server[0]) as segmenter, pytest.raises(ProtocolError):
        segmenter.segment(FRAME)


def test_model_server_without_a_handle_is_a_perception_error(
    server: tuple[ThreadingHTTPServer, list[Reply], threading.Event],
) -> None:
    door = _png_b64(np.ones((12, 16), bool))
    server[1][0] = lambda request: (200, json.dumps({"masks": {"door": door}}).encode())
    with _client(server[0]) as segmenter, pytest.raises(PerceptionError, match="handle"):
        segmenter.segment(FRAME)


def test_model_server_score_below_the_minimum_is_not_found(
    server: tuple[ThreadingHTTPServer, list[Reply], threading.Event],
) -> None:
    mask = _png_b64(np.ones((12, 16), bool))
    reply = {"masks": {"door": mask, "handle": mask}, "scores": {"door": 0.9, "handle": 0.2}}
    server[1][0] = lambda request: (200, json.dumps(reply).encode())
    with _client(server[0], min_score=0.5) as segmenter, pytest.raises(PerceptionError, match="no handle"):
        segmenter.segment(FRAME)


def test_model_server_score_that_is_not_a_number_is_a_protocol_error(
    server: tuple[ThreadingHTTPServer, list[Reply], threading.Event],
) -> None:
    # A string score used to skip the min_score check and pass as found.
    mask = _png_b64(np.ones((12, 16), bool))
    reply = {"masks": {"door": mask, "handle": mask}, "scores": {"door": 0.9, "handle": "low"}}
    server[1][0] = lambda request: (200, json.dumps(reply).encode())
    with _client(server[0], min_score=0.5) as segmenter, pytest.raises(ProtocolError, match="handle"):
        segmenter.segment(FRAME)


def test_ground_truth_segmenter_maps_labels_to_masks() -> None:
    labels = np.zeros((12, 16), np.int32)
    labels[:, 8:] = 3
    labels[4, 4] = 5
    with GroundTruthSegmenter(lambda frame: labels, door_labels={3}, handle_labels={5}) as segmenter:
        masks = segmenter.segment(FRAME)
    assert masks.door.sum() == 96
    assert masks.handle.sum() == 1


def test_ground_truth_segmenter_refuses_an_empty_handle() -> None:
    labels = np.full((12, 16), 3, np.int32)
    with (
        GroundTruthSegmenter(lambda frame: labels, door_labels={3}, handle_labels={5}) as segmenter,
        pytest.raises(PerceptionError),
    ):
        segmenter.segment(FRAME)


@pytest.mark.sim
@pytest.mark.parametrize(("category", "distance_m", "angle_rad"), [("A", 0.8, 0.3), ("C", 1.4, 0.6)])
def test_depth_plane_fallback_finds_door_and_handle(
    category: Category, distance_m: float, angle_rad: float
) -> None:
    scene = render_scene(category, distance_m=distance_m, angle_rad=angle_rad, seed=4)
    with DepthPlaneSegmenter(scene.truth.T_base_cam) as segmenter:
        masks = segmenter.segment(scene.frame)
    truth = scene.handle_mask
    iou = (masks.handle & truth).sum() / (masks.handle | truth).sum()
    assert iou > 0.6
    result = perceive_grasp(scene.frame, masks, scene.truth.T_base_cam, PerceptionConfig())
    assert math.degrees(angle_between(result.n_base, scene.truth.n_base_door)) < 3.0
    assert np.linalg.norm(result.p_base - scene.truth.p_base_handle) < 0.02


@pytest.mark.sim
def test_depth_plane_fallback_refuses_a_bare_wall() -> None:
    scene = render_scene("A", distance_m=1.0, angle_rad=0.0, seed=4)
    flat = scene.frame._replace(
        depth_m=np.where(scene.handle_mask, 0.0, scene.frame.depth_m).astype(np.float32)
    )
    with DepthPlaneSegmenter(scene.truth.T_base_cam) as segmenter, pytest.raises(PerceptionError):
        segmenter.segment(flat)
