"""Accuracy of corner predictions (paper eq. 6, 7; cell.md).

ref_i: distance between image i's labelled bottom-left and top-right corners (the
other diagonal, TL-BR, when one of those lies outside the image).
PCKm(T): share of all (corner, image) pairs with d / ref < T; AP(T): share of images
whose corners all satisfy it.

Which corners count: the visible ones (COCO visibility 2). A visible corner that was
not found counts as infinitely far. A corner hidden under something (visibility 1) has
no evidence in the image: the network is trained not to fire there, and the pose then
comes from the corners seen (inference.locator). So an image's AP is judged on its
visible corners; n_scored_images and n_scored_corners say how many were judged.
"""

from __future__ import annotations

import numpy as np

THRESHOLDS = (0.005, 0.01, 0.02, 0.05)
TL, TR, BR, BL = range(4)


def corner_errors(pred_uv: np.ndarray, found: np.ndarray, keypoints: np.ndarray) -> np.ndarray:
    """(N, 4) pixel distance of each prediction from its label; inf where a visible corner
    was not found, nan where the corner is not visible (not counted)."""
    kp = np.asarray(keypoints, float)
    d = np.linalg.norm(np.asarray(pred_uv, float) - kp[..., :2], axis=-1)
    d = np.where(found, d, np.inf)
    return np.where(kp[..., 2] == 2, d, np.nan)


def reference_lengths(keypoints: np.ndarray) -> np.ndarray:
    """(N,) |BL - TR| in pixels from the labels (any visibility but 0); |TL - BR| when BL
    or TR is not labelled; nan when neither diagonal is."""
    kp = np.asarray(keypoints, float)
    ok = (kp[:, BL, 2] > 0) & (kp[:, TR, 2] > 0)
    ok2 = (kp[:, TL, 2] > 0) & (kp[:, BR, 2] > 0)
    ref = np.linalg.norm(kp[:, BL, :2] - kp[:, TR, :2], axis=-1)
    ref2 = np.linalg.norm(kp[:, TL, :2] - kp[:, BR, :2], axis=-1)
    return np.where(ok, ref, np.where(ok2, ref2, np.nan))


def pck_ap(errors: np.ndarray, ref: np.ndarray, thresholds: tuple[float, ...] = THRESHOLDS) -> dict:
    """PCKm, AP and per-corner PCK over the images with a reference length and at least
    one visible corner. errors (N, 4) from corner_errors, ref (N,).

    Returns {"pckm": {T: value}, "ap": {T: value}, "per_corner_pck": {T: [TL, TR, BR,
    BL]}, "n_scored_images", "n_scored_corners"}, T as a string ("0.01"); values are
    None where nothing was scored.
    """
    use = np.isfinite(ref) & np.any(~np.isnan(errors), axis=1)
    e, r = errors[use], ref[use][:, None]
    counted = ~np.isnan(e)
    out = {"pckm": {}, "ap": {}, "per_corner_pck": {}}
    for t in thresholds:
        within = np.where(counted, e / r < t, False)
        ok = within | ~counted
        n = counted.sum()
        out["pckm"][str(t)] = float(within.sum() / n) if n else None
        out["ap"][str(t)] = float(np.all(ok, axis=1).mean()) if len(e) else None
        out["per_corner_pck"][str(t)] = [
            float(within[:, k].sum() / counted[:, k].sum()) if counted[:, k].any() else None
            for k in range(4)
        ]
    out["n_scored_images"] = len(e)
    out["n_scored_corners"] = int(counted.sum())
    return out
