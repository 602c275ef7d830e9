"""Calibration boards: a SPEC string, the board's points, and finding them in an image.

SPEC (lengths with their unit, mm or m):

    chessboard:COLSxROWS:SQUARE                 inner corners: chessboard:9x6:23.6mm
    charuco:COLSxROWS:SQUARE:MARKER:DICT        squares: charuco:7x5:30mm:22mm:DICT_5X5_100
    circles:COLSxROWS:SPACING[:asymmetric]      circles:7x6:20mm, circles:4x11:20mm:asymmetric

Board frame (OpenCV's): x along a row (COLS points), y from row to row, z = 0 on the
board, mm; the origin at the first point, but for ChArUco at the board's corner
(its first point one square in along x and y, OpenCV's). A chessboard's first corner is
the one with a white
square diagonally beyond it (OpenCV's detectors mostly agree, not always: detect()
makes sure), so that a board whose counts of inner corners differ in parity (9x6) has
one pose; a symmetric one (9x7, 8x6) cannot. An asymmetric circle grid's rows are offset by
half a column pitch in turn, points (2 j + i mod 2) s, i s.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np

KINDS = ("chessboard", "charuco", "circles")
_LENGTH = re.compile(r"^(\d+(?:\.\d*)?|\.\d+)(mm|m)$")
_SIZE = re.compile(r"^(\d+)x(\d+)$")


class BoardSpecError(ValueError):
    """A board SPEC that cannot be read; the message shows the syntax."""


@dataclass(frozen=True)
class Board:
    """A calibration board (module docstring). cols, rows: points per row and rows for
    a chessboard or circle grid, squares for ChArUco. square_mm: square side or circle
    spacing; marker_mm, dictionary: ChArUco's."""

    kind: Literal["chessboard", "charuco", "circles"]
    cols: int
    rows: int
    square_mm: float
    marker_mm: float | None = None
    dictionary: str | None = None
    asymmetric: bool = False

    @property
    def symmetric(self) -> bool:
        """A chessboard that looks the same turned by 180 degrees (both counts of inner
        corners odd, or both even): which corner is its first is then a guess, and
        its pose ambiguous by that turn. Fine for intrinsics, not for hand-eye."""
        return self.kind == "chessboard" and (self.cols - self.rows) % 2 == 0

    @property
    def spec(self) -> str:
        s = f"{self.kind}:{self.cols}x{self.rows}:{self.square_mm:g}mm"
        if self.kind == "charuco":
            s += f":{self.marker_mm:g}mm:{self.dictionary}"
        if self.asymmetric:
            s += ":asymmetric"
        return s

    def object_points(self) -> np.ndarray:
        """(N, 3) mm, every point of the board in the order detect() returns them (for
        ChArUco: its inner corners, ids 0..N-1)."""
        if self.kind == "charuco":
            return np.asarray(self.charuco().getChessboardCorners(), float).reshape(-1, 3)
        i, j = np.meshgrid(np.arange(self.rows), np.arange(self.cols), indexing="ij")
        i, j = i.ravel().astype(float), j.ravel().astype(float)
        x = (2 * j + i % 2) if self.asymmetric else j
        return np.stack([x * self.square_mm, i * self.square_mm, np.zeros_like(x)], axis=1)

    def charuco(self):
        """The cv2.aruco.CharucoBoard of a ChArUco board (in mm)."""
        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard(
            (self.cols, self.rows), self.square_mm, self.marker_mm, dictionary
        )


SYNTAX = (
    "chessboard:COLSxROWS:SQUARE, charuco:COLSxROWS:SQUARE:MARKER:DICT or "
    "circles:COLSxROWS:SPACING[:asymmetric], lengths in mm or m (chessboard:9x6:23.6mm)"
)


def _length_mm(text: str, spec: str) -> float:
    m = _LENGTH.match(text.strip())
    if not m or float(m.group(1)) <= 0:
        raise BoardSpecError(f"board {spec!r}: {text!r} is not a length like 23.6mm or 0.03m")
    return float(m.group(1)) * (1000.0 if m.group(2) == "m" else 1.0)


def parse_board(spec: str) -> Board:
    """A board from its SPEC (module docstring); BoardSpecError naming what is wrong."""
    parts = [p.strip() for p in str(spec).split(":")]
    kind = parts[0].lower()
    if kind not in KINDS or len(parts) < 3:
        raise BoardSpecError(f"board {spec!r}: expected {SYNTAX}")
    size = _SIZE.match(parts[1].lower())
    if not size:
        raise BoardSpecError(f"board {spec!r}: {parts[1]!r} is not COLSxROWS, e.g. 9x6")
    cols, rows = int(size.group(1)), int(size.group(2))
    least = 3 if kind == "charuco" else 2
    if cols < least or rows < least:
        raise BoardSpecError(f"board {spec!r}: at least {least}x{least} needed")
    square = _length_mm(parts[2], spec)
    if kind == "chessboard":
        if len(parts) != 3:
            raise BoardSpecError(f"board {spec!r}: a chessboard is chessboard:COLSxROWS:SQUARE")
        return Board("chessboard", cols, rows, square)
    if kind == "circles":
        if len(parts) == 4 and parts[3].lower() not in ("asymmetric", "symmetric"):
            raise BoardSpecError(f"board {spec!r}: the last field is 'asymmetric' or nothing")
        if len(parts) > 4:
            raise BoardSpecError(f"board {spec!r}: expected circles:COLSxROWS:SPACING[:asymmetric]")
        return Board("circles", cols, rows, square, asymmetric=parts[-1].lower() == "asymmetric")
    if len(parts) != 5:
        raise BoardSpecError(
            f"board {spec!r}: a ChArUco board is charuco:COLSxROWS:SQUARE:MARKER:DICT"
        )
    marker = _length_mm(parts[3], spec)
    if marker >= square:
        raise BoardSpecError(f"board {spec!r}: the marker must be smaller than the square")
    name = parts[4].upper()
    if not name.startswith("DICT_") or not hasattr(cv2.aruco, name):
        raise BoardSpecError(
            f"board {spec!r}: {parts[4]!r} is not an ArUco dictionary such as DICT_5X5_100"
        )
    return Board("charuco", cols, rows, square, marker, name)


def _dark_beyond_first(grey: np.ndarray, uv: np.ndarray, cols: int) -> bool:
    """Whether the square diagonally beyond the first corner is darker than the one
    beyond the last (corners uv (N, 2) row by row, cols per row)."""

    def beyond(k: int, inner: int) -> float:
        p = uv[k] + 0.5 * (uv[k] - uv[inner])  # the centre of the square past the corner
        x, y = np.clip(np.round(p).astype(int), 0, [grey.shape[1] - 1, grey.shape[0] - 1])
        return float(grey[y, x])

    return beyond(0, cols + 1) < beyond(len(uv) - 1, len(uv) - 2 - cols)


@dataclass
class Detection:
    """The board found in one image: uv_px (N, 2) and the same points on the board
    xyz_mm (N, 3), board frame."""

    uv_px: np.ndarray
    xyz_mm: np.ndarray


def _chessboard_sb(grey: np.ndarray, pattern: tuple[int, int]) -> tuple[bool, np.ndarray]:
    """findChessboardCornersSB's accurate mode, on the board's surroundings (two
    squares' margin) where a quick pass on the half-size image finds the board."""
    accurate = cv2.CALIB_CB_ACCURACY
    h, w = grey.shape
    small = cv2.resize(grey, (w // 2, h // 2), interpolation=cv2.INTER_AREA)
    ok, rough = cv2.findChessboardCornersSB(small, pattern, flags=0)
    if ok:
        uv = (rough.reshape(-1, 2) + 0.5) * 2.0 - 0.5  # half-size pixel -> full-size pixel
        margin = 2.0 * np.ptp(uv, axis=0).max() / (max(pattern) - 1)
        x0, y0 = np.maximum(np.floor(uv.min(axis=0) - margin), 0).astype(int)
        x1, y1 = np.minimum(np.ceil(uv.max(axis=0) + margin), [w, h]).astype(int)
        ok, corners = cv2.findChessboardCornersSB(grey[y0:y1, x0:x1], pattern, flags=accurate)
        if ok:
            return True, corners + np.array([x0, y0], np.float32)
    return cv2.findChessboardCornersSB(grey, pattern, flags=cv2.CALIB_CB_EXHAUSTIVE | accurate)


def detect(image: np.ndarray, board: Board) -> Detection | None:
    """The board's points in ``image`` (grey or BGR, 8 bit), or None where it is not
    found whole (a chessboard or grid) or with fewer than 6 corners (ChArUco).

    Chessboards: OpenCV's sector-based detector (findChessboardCornersSB, accurate to
    a few hundredths of a pixel without a refinement step), the classic detector with
    cornerSubPix where that fails (strong blur or a board at the image's border). The
    sector detector's accurate mode costs seconds on a 5 MP image, so it runs on the
    board's surroundings only, found first in a half-size image (a far board: ten
    times faster); on the whole image where that finds nothing."""
    grey = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    if grey.dtype != np.uint8:
        raise ValueError(f"board images must be 8 bit, got {grey.dtype}")
    pattern = (board.cols, board.rows)
    if board.kind == "chessboard":
        ok, corners = _chessboard_sb(grey, pattern)
        if not ok:
            flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
            ok, corners = cv2.findChessboardCorners(grey, pattern, flags=flags)
            if not ok:
                return None
            criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-3)
            corners = cv2.cornerSubPix(grey, corners, (5, 5), (-1, -1), criteria)
        uv = corners.reshape(-1, 2).astype(float)
        if not board.symmetric and _dark_beyond_first(grey, uv, board.cols):
            uv = uv[::-1].copy()  # the same grid from its other end: turned by 180 deg
        return Detection(uv, board.object_points())
    if board.kind == "circles":
        flags = cv2.CALIB_CB_ASYMMETRIC_GRID if board.asymmetric else cv2.CALIB_CB_SYMMETRIC_GRID
        ok, centres = cv2.findCirclesGrid(grey, pattern, flags=flags)
        if not ok:
            return None
        return Detection(centres.reshape(-1, 2).astype(float), board.object_points())
    corners, ids, _, _ = cv2.aruco.CharucoDetector(board.charuco()).detectBoard(grey)
    if ids is None or len(ids) < 6:
        return None
    ids = ids.ravel()
    return Detection(corners.reshape(-1, 2).astype(float), board.object_points()[ids])
