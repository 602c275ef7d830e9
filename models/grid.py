"""Image pixels and output cells of a network at stride s (no torch: shared by inference).

Image pixels follow OpenCV (the centre of the top-left pixel is (0, 0)). An output cell
(i, j) at stride s covers image pixels u in [j s - 0.5, (j + 1) s - 0.5); its centre is
at u = (j + 0.5) s - 0.5. A corner at u lies in cell j = floor((u + 0.5) / s) with offset
(u + 0.5) / s - j - 0.5 in [-0.5, 0.5) cells from that centre. Works on numpy arrays
and torch tensors alike.
"""

from __future__ import annotations


def to_cells(uv_px, stride: int):
    """Image pixels (..., 2) -> output-cell coordinates (..., 2), cell centres at integers."""
    return (uv_px + 0.5) / stride - 0.5


def to_pixels(xy_cells, stride: int):
    """Output-cell coordinates (..., 2) -> image pixels (..., 2); inverse of to_cells."""
    return (xy_cells + 0.5) * stride - 0.5
