"""Corner peaks from heatmaps: the one decoding that evaluation and inference share.

Per heatmap: 3x3 non-maximum suppression, the highest surviving peak, kept as a corner
if its score exceeds the threshold (0.8, the paper's), then refined below the cell:
with the stride-4 network's offsets, or (without them) from the log of the peak's two
neighbours along each axis. For a Gaussian of known sigma (cells) the shift is exactly
sigma^2 (ln right - ln left) / 2, whatever the centre's value (training forces the
centre to 1, so a parabola through all three would be biased by up to 0.16 cell); with
no sigma given, the parabola through the three (exact for a pure Gaussian).

A network with a visibility head (models.corner_net) also gives, per corner, the head's
value at the peak's cell: how likely that corner is seen rather than hidden. Whether a
corner was found stays the heatmap's call (the corner network's accuracy, train.metrics,
is measured on it); the locate pipeline uses a corner only if it is also called seen
(SEEN, inference.locator).

Pixels follow OpenCV (the centre of the top-left pixel is (0, 0)); a cell (i, j) at
stride s has its centre at pixel ((j + 0.5) s - 0.5, (i + 0.5) s - 0.5).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from models.grid import to_pixels

THRESHOLD = 0.8
#: A found corner is taken as seen when its visibility is at least this. A fitted head's
#: bias puts its chosen operating point here (train/visibility.py).
SEEN = 0.5


def called_hidden(score: np.ndarray, seen: np.ndarray) -> np.ndarray:
    """bool, score's shape: found by the heatmaps (score > THRESHOLD) but called hidden
    by the visibility head (seen < SEEN). The pipeline uses the rest of those found."""
    return (np.asarray(score) > THRESHOLD) & (np.asarray(seen) < SEEN)


@dataclass(frozen=True)
class Peaks:
    """uv_px (B, 4, 2) corner positions in input pixels, score (B, 4) peak heights,
    found (B, 4) score > threshold, seen (B, 4) the visibility head's value at each peak's
    cell (1 for a network without one), cell (B, 4, 2) int that cell as (column, row) of
    the output. Corners in cell.md's order TL, TR, BR, BL."""

    uv_px: np.ndarray
    score: np.ndarray
    found: np.ndarray
    seen: np.ndarray
    cell: np.ndarray


def nms3x3(heatmap: np.ndarray) -> np.ndarray:
    """(h, w) -> the same with every value that is not a 3x3 local maximum set to 0."""
    heatmap = np.asarray(heatmap, np.float32)
    peak = cv2.dilate(
        heatmap, np.ones((3, 3), np.uint8), borderType=cv2.BORDER_CONSTANT, borderValue=0.0
    )
    return np.where(heatmap >= peak, heatmap, 0.0)


def _gaussian_shift(left: float, right: float, sigma: float) -> float:
    """Sub-cell shift of a Gaussian's peak of width sigma (cells) from its two neighbours."""
    lo = np.log(np.clip([left, right], 1e-6, None))
    return float(np.clip(sigma**2 * (lo[1] - lo[0]) / 2, -0.5, 0.5))


def _parabola(left: float, centre: float, right: float) -> float:
    """Sub-cell shift of the peak of a Gaussian through three samples (log domain)."""
    lo = np.log(np.clip([left, centre, right], 1e-6, None))
    denom = lo[0] - 2 * lo[1] + lo[2]
    if denom >= 0:  # not a peak (flat or a valley): stay on the cell
        return 0.0
    return float(np.clip(0.5 * (lo[0] - lo[2]) / denom, -0.5, 0.5))


def _sub_cell(line: np.ndarray, i: int, n: int, sigma: float | None) -> float:
    """Shift of the peak at index i of a line of n cells; line holds i - 1, i, i + 1."""
    if not 0 < i < n - 1:
        return 0.0  # at the border: no neighbour on one side
    if sigma is not None:
        return _gaussian_shift(line[0], line[2], sigma)
    return _parabola(line[0], line[1], line[2])


def decode(
    heatmaps: np.ndarray,
    offsets: np.ndarray | None,
    stride: int,
    threshold: float = THRESHOLD,
    sigma_cells: float | None = None,
    visibility: np.ndarray | None = None,
) -> Peaks:
    """heatmaps (B, 4, h, w) in (0, 1); offsets (B, 8, h, w) (x, y per corner, cells) or
    None; sigma_cells: the targets' Gaussian width, for decoding without offsets;
    visibility (B, 4, h, w) in (0, 1) or None -> Peaks (module docstring)."""
    heatmaps = np.asarray(heatmaps, np.float32)
    if heatmaps.ndim != 4:
        raise ValueError(f"heatmaps must be (B, C, h, w), got {heatmaps.shape}")
    B, C, h, w = heatmaps.shape
    uv = np.zeros((B, C, 2))
    score = np.zeros((B, C))
    seen = np.ones((B, C))
    cell = np.zeros((B, C, 2), int)
    if visibility is not None:
        visibility = np.asarray(visibility)
        if visibility.shape != heatmaps.shape:
            raise ValueError(f"visibility {visibility.shape} must match heatmaps {heatmaps.shape}")
    for b in range(B):
        for k in range(C):
            hm = heatmaps[b, k]
            row, col = np.unravel_index(np.argmax(nms3x3(hm)), hm.shape)
            score[b, k] = hm[row, col]
            cell[b, k] = col, row
            if visibility is not None:
                seen[b, k] = visibility[b, k, row, col]
            if offsets is not None:
                dx, dy = offsets[b, 2 * k, row, col], offsets[b, 2 * k + 1, row, col]
            else:
                dx = _sub_cell(hm[row, col - 1 : col + 2], col, w, sigma_cells)
                dy = _sub_cell(hm[row - 1 : row + 2, col], row, h, sigma_cells)
            uv[b, k] = to_pixels(np.array([col + dx, row + dy]), stride)
    return Peaks(uv_px=uv, score=score, found=score > threshold, seen=seen, cell=cell)
