"""The operator's live view while g is nudged: I_s with the perceived handle target (red ring and door
normal) and where the grasp G(g) will put the hook (green cross), joined by the offset, as PNG."""

from __future__ import annotations

import cv2
import numpy as np
import numpy.typing as npt

from agent.camera.interface import RGBDFrame
from agent.console.view import project_point
from agent.types import GraspTarget


def live_view_png(
    frame: RGBDFrame,
    target: GraspTarget,
    grasp_point: tuple[float, float, float],
    g: tuple[float, float, float],
    T_base_cam: npt.NDArray[np.float64],
    *,
    min_width_px: int = 512,
) -> bytes:
    """The view, scaled up to at least `min_width_px` wide (the simulator renders 128 x 128)."""
    scale = max(1, -(-min_width_px // frame.rgb.shape[1]))
    bgr = cv2.cvtColor(np.ascontiguousarray(frame.rgb), cv2.COLOR_RGB2BGR)
    bgr = cv2.resize(bgr, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)

    def pixel(p: npt.NDArray[np.float64]) -> tuple[int, int] | None:
        uv = project_point(frame, T_base_cam, p)
        return None if uv is None else (uv[0] * scale + scale // 2, uv[1] * scale + scale // 2)

    p, n = np.asarray(target.p_base, dtype=float), np.asarray(target.n_base, dtype=float)
    handle, normal, hook = pixel(p), pixel(p + 0.1 * n), pixel(np.asarray(grasp_point, dtype=float))
    if handle is not None:
        cv2.circle(bgr, handle, 3 * scale, (0, 0, 255), max(1, scale // 2))
        if normal is not None:
            cv2.line(bgr, handle, normal, (0, 255, 255), max(1, scale // 2))
    if hook is not None:
        if handle is not None:
            cv2.line(bgr, handle, hook, (255, 255, 255), 1)
        cv2.drawMarker(bgr, hook, (0, 220, 0), cv2.MARKER_CROSS, 4 * scale, max(1, scale // 2))
    offset_mm = (np.asarray(grasp_point) - p) * 1000.0
    lines = (
        f"g = ({g[0]:+.2f}, {g[1]:+.2f}, {g[2]:+.2f})",
        f"offset {offset_mm[0]:+.0f} {offset_mm[1]:+.0f} {offset_mm[2]:+.0f} mm (base x y z)",
        f"handle: {target.source}",
    )
    cv2.rectangle(bgr, (0, 0), (bgr.shape[1] - 1, 8 + 22 * len(lines)), (40, 40, 40), cv2.FILLED)
    for k, text in enumerate(lines):
        cv2.putText(
            bgr, text, (8, 22 + 22 * k), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (255, 255, 255), 1, cv2.LINE_AA
        )
    ok, data = cv2.imencode(".png", bgr)
    if not ok:
        raise ValueError("cv2 could not encode the live view as PNG")
    return bytes(data.tobytes())
