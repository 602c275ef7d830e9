"""The top plate's parallelogram: a corner the network put off, completed from the other three.

A top plate lies parallel to the belt, tilted by a degree at most. Seen through the
guidance camera and taken onto a plane parallel to the belt (the lens's distortion
taken out, each pixel's ray turned into the belt's axes and cut at unit depth: a
central projection between parallel planes, so the plate's shape is kept up to scale),
its four corners (cell.md's order TL, TR, BR, BL) are nearly a parallelogram:
TL + BR = TR + BL. For the cell's camera, which looks straight down, that plane is its
own ideal image plane (to 0.02 deg). On held-out labels the residual
|TL + BR - TR - BL| / |BL - TR| has a median of 0.36 % and a largest value of 1.03 %
(docs/parallelogram/); with the distortion left in, its 99th percentile is 2.2 %; in
the image of a camera tilted 1 deg from the vertical, a flat plate's is 0.7 %. So it is
measured on the plane.

Where all four corners are found and their residual is ``TAU`` or more, one of them
is off, and the network's lowest score is the best guess of which one
(docs/parallelogram/RULE.md: a rule tried on seeds 120-127, measured on 130-137). That
corner is replaced by its completion, its two neighbours' sum minus the opposite corner,
put back into the image through the lens. Nothing else changes: an image with a corner
not found, or whose corners are close to a parallelogram, is left as decoded.

Used by `mixline eval --complete` and by the locate pipeline where locate.yaml says
complete_parallelogram: true (off: on issue 5's sets the pipeline placed fewer units
with it; docs/parallelogram/README.md).
"""

from __future__ import annotations

import numpy as np

from mixline.camera import Camera, distort_pixels, undistort_pixels

#: The residual (a share of |BL - TR|) from which a corner is taken to be off; chosen
#: on seeds 120-127, where the labels' largest residual was 0.0103.
TAU = 0.012


def completions(uv: np.ndarray) -> np.ndarray:
    """Corners (N, 4, 2) TL, TR, BR, BL -> (N, 4, 2): each corner where the parallelogram
    of the other three puts it (its two neighbours' sum minus the opposite corner)."""
    uv = np.asarray(uv, float)
    return np.stack(
        [uv[:, (k + 1) % 4] + uv[:, (k + 3) % 4] - uv[:, (k + 2) % 4] for k in range(4)], 1
    )


def residuals(uv: np.ndarray) -> np.ndarray:
    """Corners (N, 4, 2) TL, TR, BR, BL -> (N,) |TL + BR - TR - BL| / |BL - TR|: 0 for a
    parallelogram; nan where TR and BL coincide (no plate to measure against: such corners
    are never completed)."""
    uv = np.asarray(uv, float)
    gap = np.linalg.norm(uv[:, 0] + uv[:, 2] - uv[:, 1] - uv[:, 3], axis=1)
    diagonal = np.linalg.norm(uv[:, 3] - uv[:, 1], axis=1)
    return gap / np.where(diagonal > 0, diagonal, np.nan)


def to_belt_plane(uv_ideal_px: np.ndarray, K: np.ndarray, R_eth_belt: np.ndarray) -> np.ndarray:
    """Ideal pixels (N, 2) of a camera with K -> (N, 2) where their rays, in the belt's
    axes (R_eth_belt (3, 3): the belt frame's axes in the camera's), cut the plane at
    unit depth below the camera: x, y of the ray over its z (unitless)."""
    uv = np.asarray(uv_ideal_px, float).reshape(-1, 2)
    rays = np.linalg.solve(K, np.c_[uv, np.ones(len(uv))].T)  # (3, N), camera frame
    d = np.asarray(R_eth_belt, float).T @ rays
    return (d[:2] / d[2]).T


def from_belt_plane(xy: np.ndarray, K: np.ndarray, R_eth_belt: np.ndarray) -> np.ndarray:
    """to_belt_plane's inverse: (N, 2) on the plane -> ideal pixels (N, 2)."""
    xy = np.asarray(xy, float).reshape(-1, 2)
    d = np.asarray(R_eth_belt, float) @ np.c_[xy, np.ones(len(xy))].T
    uvw = np.asarray(K, float) @ d
    return (uvw[:2] / uvw[2]).T


def complete_corners(
    uv_px: np.ndarray,
    found: np.ndarray,
    score: np.ndarray,
    camera: Camera,
    R_eth_belt: np.ndarray | None = None,
    tau: float = TAU,
) -> tuple[np.ndarray, np.ndarray]:
    """Decoded corners uv_px (N, 4, 2), distorted pixels of ``camera`` (the guidance camera
    at the images' size); found and score (N, 4); R_eth_belt (3, 3), the belt frame's
    axes in the camera's (None: the camera looks straight down, its image plane
    parallel to the belt) -> (the corners with the off one completed (N, 4, 2), a new
    array; completed (N, 4) bool: the corner replaced, at most one per image).
    ValueError for arrays of other shapes or a tau that is not positive."""
    uv = np.asarray(uv_px, float)
    found = np.asarray(found, bool)
    score = np.asarray(score, float)
    if uv.ndim != 3 or uv.shape[1:] != (4, 2):
        raise ValueError(f"uv_px must be (N, 4, 2), got {uv.shape}")
    if found.shape != uv.shape[:2] or score.shape != uv.shape[:2]:
        raise ValueError(
            f"found {found.shape} and score {score.shape} must be {uv.shape[:2]}, as uv_px's"
        )
    if not tau > 0:
        raise ValueError(f"tau must be positive, got {tau}")
    R = np.eye(3) if R_eth_belt is None else np.asarray(R_eth_belt, float)
    if R.shape != (3, 3):
        raise ValueError(f"R_eth_belt must be (3, 3), got {R.shape}")
    out = uv.copy()
    completed = np.zeros(found.shape, bool)
    candidates = np.flatnonzero(found.all(axis=1))
    if candidates.size == 0:
        return out, completed
    ideal = undistort_pixels(uv[candidates].reshape(-1, 2), camera.K, camera.dist)
    plane = to_belt_plane(ideal, camera.K, R).reshape(-1, 4, 2)
    off = residuals(plane) >= tau
    rows, plane = candidates[off], plane[off]
    if rows.size == 0:
        return out, completed
    k = np.argmin(score[rows], axis=1)
    filled = from_belt_plane(completions(plane)[np.arange(len(rows)), k], camera.K, R)
    out[rows, k] = distort_pixels(filled, camera.K, camera.dist)
    completed[rows, k] = True
    return out, completed
