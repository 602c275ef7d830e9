"""Is the right label on the unit? The inspection camera's image of it against each
type's label design (the cell's inspection step, after the arm has arrived).

Where the label should be: the camera is at the preset view of the label target, so
the label's corners project to known pixels (``label_corners_px``), to within the
cell's error (a millimetre or so, tens of pixels at 270 mm). Each candidate design is
warped there and compared with the image by normalised cross-correlation, searched over
``search_px`` either way, the sticker's square (at the label's centre) masked out. The
verdict:

- ``missing``: no design correlates as much as ``MIN_NCC``. Every design shares the
  label's layout (its frame, the heading's bar), so any label correlates with all of
  them (0.6-0.7 with another type's on rendered units, 0.9-1.0 with its own); bare
  paint with none (about 0.1);
- ``present``: the unit's own type's design correlates best;
- ``wrong``: another design correlates best.

Pixels: the image's own (distorted), OpenCV's convention; lengths in mm.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

#: The least correlation that counts as a label seen.
MIN_NCC = 0.4


@dataclass(frozen=True)
class LabelVerdict:
    """``verdict`` (present, missing or wrong), the best-matching design's name or None,
    every design's correlation, and the label area's grey standard deviation over the
    image's 1-99 % range (how much it holds)."""

    verdict: str
    best: str | None
    scores: dict[str, float]
    spread: float


def label_corners_px(corners_xyz_mm: np.ndarray, T_cam_object: np.ndarray, camera) -> np.ndarray:
    """The label's four corners (4, 3, object frame, mm) in the image (4, 2) of a camera
    (mixline.camera.Camera) that sees the object at T_cam_object (4, 4)."""
    xyz = np.asarray(corners_xyz_mm, float) @ T_cam_object[:3, :3].T + T_cam_object[:3, 3]
    return camera.project(xyz)


def _warp(texture: np.ndarray, texture_corners: np.ndarray, image_corners: np.ndarray, size):
    H = cv2.getPerspectiveTransform(
        texture_corners.astype(np.float32), image_corners.astype(np.float32)
    )
    return cv2.warpPerspective(texture, H, size, flags=cv2.INTER_AREA)


def check_label(
    image_rgb: np.ndarray,
    image_corners_px: np.ndarray,
    designs: dict[str, np.ndarray],
    expected: str,
    sticker_corners_px: np.ndarray | None = None,
    search_px: int = 40,
) -> LabelVerdict:
    """The verdict on the label in ``image_rgb`` (H, W, 3) uint8 or float in [0, 1].

    image_corners_px (4, 2): where the label's texture corners (its top-left, top-right,
    bottom-right, bottom-left as printed) should be. designs: name -> texture (h, w, 3)
    uint8; expected: the unit's own design's name. sticker_corners_px (4, 2): the
    sticker's square, masked out with a margin of search_px (it covers the label's
    centre, and its edges would correlate with a label's lines wherever the template
    is tried)."""
    if expected not in designs:
        raise ValueError(f"no label design {expected!r} among {sorted(designs)}")
    image = np.asarray(image_rgb, np.float32)
    if image.max() > 1.5:
        image = image / 255.0
    grey = image.mean(axis=2)
    h, w = grey.shape
    quad = np.asarray(image_corners_px, np.float32)
    lo = np.floor(quad.min(axis=0)).astype(int) - search_px
    hi = np.ceil(quad.max(axis=0)).astype(int) + search_px
    if np.any(lo < 0) or hi[0] >= w or hi[1] >= h:
        raise ValueError("the label's expected place is not inside the image")
    # The template: the label's area without the sticker, shrunk a little off its edges.
    mask = np.zeros((h, w), np.uint8)
    cv2.fillConvexPoly(mask, np.round(quad).astype(np.int32), 1)
    mask = cv2.erode(mask, np.ones((5, 5), np.uint8))
    if sticker_corners_px is not None:  # wherever the search puts the template
        sticker = np.zeros_like(mask)
        cv2.fillConvexPoly(sticker, np.round(sticker_corners_px).astype(np.int32), 1)
        grow = np.ones((2 * search_px + 5, 2 * search_px + 5), np.uint8)
        mask &= 1 - cv2.dilate(sticker, grow)
    x0, y0 = lo + search_px
    x1, y1 = hi - search_px
    m = mask[y0:y1, x0:x1].astype(np.float32)
    window = grey[lo[1] : hi[1], lo[0] : hi[0]]
    inside = grey[y0:y1, x0:x1][m > 0]
    scale = np.percentile(grey, 99) - np.percentile(grey, 1)
    spread = float(inside.std() / max(scale, 1e-6))
    scores = {}
    for name, texture in designs.items():
        th, tw = texture.shape[:2]
        corners = np.array([[0, 0], [tw, 0], [tw, th], [0, th]], np.float32) - 0.5
        warped = _warp(texture.astype(np.float32) / 255.0, corners, quad, (w, h)).mean(axis=2)
        template = warped[y0:y1, x0:x1]
        ncc = cv2.matchTemplate(window, template, cv2.TM_CCOEFF_NORMED, mask=m)
        # Over a flat patch the normalisation divides by nearly nothing: no evidence.
        ncc = np.where(np.isfinite(ncc) & (np.abs(ncc) <= 1.0), ncc, 0.0)
        scores[name] = float(ncc.max())
    best = max(scores, key=scores.get)
    if scores[best] < MIN_NCC:
        return LabelVerdict("missing", None, scores, spread)
    return LabelVerdict("present" if best == expected else "wrong", best, scores, spread)
