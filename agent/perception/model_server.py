"""Client of the segmentation model server (open-vocabulary detector + SAM on a machine beside the robot).

Wire format, JSON over HTTP/1.1:
- `GET /health` -> 200 when the models are loaded.
- `POST /segment` with `{"image_png_b64": <RGB PNG>, "width": W, "height": H,
  "prompts": {"door": <text>, "handle": <text>}}` -> 200 with
  `{"masks": {"door": <PNG>, "handle": <PNG>}, "scores": {"door": s, "handle": s}}`, each mask an 8-bit
  single-channel PNG of the image's size, non-zero inside. A label the server did not find is absent.
The server's address and timeouts come from `ModelServerConfig`; a server that is down is a
`DeviceConnectionError`, one that is too slow a `DeviceTimeoutError`, a garbled reply a `ProtocolError`.
"""

from __future__ import annotations

import base64
import binascii
import http.client
import json
import logging
import math
from dataclasses import dataclass
from typing import Any
from urllib.parse import urlsplit

import cv2
import numpy as np

from agent.camera.interface import RGBDFrame
from agent.errors import DeviceConnectionError, DeviceError, DeviceTimeoutError, ProtocolError
from agent.perception.geometry import Mask, PerceptionError
from agent.perception.segmentation import SegmentationMasks, Segmenter

log = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class ModelServerConfig:
    url: str = "http://127.0.0.1:8765"
    connect_timeout_s: float = 1.0
    request_timeout_s: float = 5.0  # the models take about a second per image on a desktop GPU
    door_prompt: str = "door"
    handle_prompt: str = "door handle"
    min_score: float = 0.0  # masks scored below this count as not found
    check_health_on_open: bool = True

    def __post_init__(self) -> None:
        parts = urlsplit(self.url)
        if parts.scheme != "http" or not parts.hostname:
            raise ValueError(f"url = {self.url!r}: expected http://host[:port][/prefix]")
        for name in ("connect_timeout_s", "request_timeout_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} = {value!r}: expected a positive duration in s")
        if not math.isfinite(self.min_score):
            raise ValueError(f"min_score = {self.min_score!r}: expected a finite number")


def encode_png_b64(image: np.ndarray[Any, Any]) -> str:
    ok, png = cv2.imencode(".png", image)
    if not ok:
        raise ValueError("image could not be encoded as PNG")
    return base64.b64encode(png.tobytes()).decode("ascii")


def decode_mask_b64(text: object, shape: tuple[int, int], label: str) -> Mask:
    """A base64 PNG mask -> bool array of `shape`; `ProtocolError` for anything else."""
    if not isinstance(text, str):
        raise ProtocolError(f"mask {label!r}: expected a base64 string, got {type(text).__name__}")
    try:
        raw = base64.b64decode(text, validate=True)
    except (binascii.Error, ValueError) as err:
        raise ProtocolError(f"mask {label!r} is not base64: {err}") from err
    image = cv2.imdecode(np.frombuffer(raw, np.uint8), cv2.IMREAD_GRAYSCALE)
    if image is None:
        raise ProtocolError(f"mask {label!r} is not a PNG")
    if image.shape != shape:
        raise ProtocolError(f"mask {label!r} is {image.shape}, the image is {shape}")
    mask: Mask = image > 0
    return mask


class ModelServerSegmenter(Segmenter):
    """Asks the model server for the door and handle masks of each frame."""

    def __init__(self, config: ModelServerConfig) -> None:
        self.config = config
        parts = urlsplit(config.url)
        self._host = parts.hostname or ""
        self._port = parts.port or 80
        self._prefix = parts.path.rstrip("/")

    def _open(self) -> None:
        if self.config.check_health_on_open:
            status, body = self._request("GET", "/health", None)
            if status != 200:
                raise DeviceError(
                    f"model server {self.config.url} is not ready: HTTP {status} {body[:200]!r}"
                )

    def _request(self, method: str, path: str, payload: bytes | None) -> tuple[int, bytes]:
        conn = http.client.HTTPConnection(self._host, self._port, timeout=self.config.connect_timeout_s)
        where = f"model server {self.config.url}"
        try:
            try:
                conn.connect()
            except TimeoutError as err:
                raise DeviceTimeoutError(
                    f"{where}: no connection within {self.config.connect_timeout_s} s"
                ) from err
            except OSError as err:
                raise DeviceConnectionError(f"{where} is down or unreachable: {err}") from err
            if conn.sock is not None:
                conn.sock.settimeout(self.config.request_timeout_s)
            headers = {"Content-Type": "application/json", "Accept": "application/json"}
            try:
                conn.request(method, self._prefix + path, body=payload, headers=headers)
                response = conn.getresponse()
                return response.status, response.read()
            except TimeoutError as err:
                raise DeviceTimeoutError(
                    f"{where}: no reply within {self.config.request_timeout_s} s"
                ) from err
            except (OSError, http.client.HTTPException) as err:
                raise DeviceConnectionError(f"{where}: the request failed: {err}") from err
        finally:
            conn.close()

    def _segment(self, frame: RGBDFrame) -> SegmentationMasks:
        shape = (frame.intrinsics.height, frame.intrinsics.width)
        request = {
            "image_png_b64": encode_png_b64(cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2BGR)),
            "width": shape[1],
            "height": shape[0],
            "prompts": {"door": self.config.door_prompt, "handle": self.config.handle_prompt},
        }
        status, body = self._request("POST", "/segment", json.dumps(request).encode())
        if status != 200:
            raise DeviceError(f"model server answered HTTP {status}: {body[:200]!r}")
        try:
            reply = json.loads(body)
        except (json.JSONDecodeError, UnicodeDecodeError) as err:
            raise ProtocolError(f"model server reply is not JSON: {err}") from err
        if not isinstance(reply, dict) or not isinstance(reply.get("masks"), dict):
            raise ProtocolError("model server reply has no 'masks' object")
        scores = reply.get("scores", {})
        if not isinstance(scores, dict):
            raise ProtocolError("model server 'scores' is not an object")
        masks: dict[str, Mask] = {}
        for label in ("door", "handle"):
            score = scores.get(label, 1.0)
            if isinstance(score, bool) or not isinstance(score, int | float) or not math.isfinite(score):
                raise ProtocolError(f"model server score of {label!r} is {score!r}, not a number")
            if label not in reply["masks"] or score < self.config.min_score:
                raise PerceptionError(f"the model server found no {label} ({self.config.url})")
            masks[label] = decode_mask_b64(reply["masks"][label], shape, label)
        log.log(
            5,
            "segmented frame %d: door %d px, handle %d px",
            frame.seq,
            masks["door"].sum(),
            masks["handle"].sum(),
        )
        return SegmentationMasks(
            door=masks["door"], handle=masks["handle"], source="model_server", stamp_ns=frame.stamp_ns
        )


__all__ = ["ModelServerConfig", "ModelServerSegmenter", "decode_mask_b64", "encode_png_b64"]
