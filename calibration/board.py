"""The calibration target: a checkerboard of known inner-corner grid and square size, and its detection."""

from __future__ import annotations

import re
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt


@dataclass(frozen=True, kw_only=True)
class Checkerboard:
    """`cols` x `rows` inner corners, `square_m` apart. The board frame has its origin at the first inner
    corner, x along a row, y down the columns, z into the board (OpenCV's convention)."""

    cols: int = 9
    rows: int = 6
    square_m: float = 0.025

    def __post_init__(self) -> None:
        if self.cols < 3 or self.rows < 3 or self.cols == self.rows:
            raise ValueError(
                f"board {self.cols} x {self.rows}: expected at least 3 x 3, not square (ambiguous)"
            )
        if not self.square_m > 0.0:
            raise ValueError(f"square_m = {self.square_m!r}: expected a positive size in m")

    @classmethod
    def parse(cls, text: str, square_m: float) -> Checkerboard:
        """From "9x6" (inner corners)."""
        match = re.fullmatch(r"(\d+)x(\d+)", text.strip())
        if not match:
            raise ValueError(f"board {text!r}: expected COLSxROWS of inner corners, e.g. 9x6")
        return cls(cols=int(match.group(1)), rows=int(match.group(2)), square_m=square_m)

    def object_points(self) -> npt.NDArray[np.float64]:
        """Inner corners in the board frame, row by row (the order OpenCV detects them in); N x 3."""
        j, i = np.mgrid[0 : self.rows, 0 : self.cols]
        return np.column_stack([i.ravel(), j.ravel(), np.zeros(i.size)]) * self.square_m


def detect_corners(gray: npt.NDArray[np.uint8], board: Checkerboard) -> npt.NDArray[np.float64] | None:
    """Sub-pixel inner corners (N x 2) in the board's order, or None where the board is not found.

    (None here is an answer, not a failure: a capture tool skips views without a board.)
    """
    found, corners = cv2.findChessboardCorners(
        gray, (board.cols, board.rows), flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    )
    if not found:
        return None
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-4)
    refined = cv2.cornerSubPix(gray, corners.astype(np.float32), (5, 5), (-1, -1), criteria)
    points = refined.reshape(-1, 2).astype(np.float64)
    # findChessboardCorners may start from either end; keep the board's x axis pointing right in the image
    if points[-1, 0] < points[0, 0]:
        points = points[::-1].copy()
    return points
