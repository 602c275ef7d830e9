"""Accuracy of corner predictions (paper eq. 6, 7; cell.md).

ref_i: distance between image i's labelled bottom-left and top-right corners.
PCKm(T): share of all (corner, image) pairs with d / ref < T; AP(T): share of images
whose corners all satisfy it. Only visible corners (COCO visibility 2) are counted: a
visible corner that was not found counts as infinitely far.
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
    """(N,) |BL - TR| in pixels from the labels (any visibility but 0), nan if missing."""
    kp = np.asarray(keypoints, float)
    ok = (kp[:, BL, 2] > 0) & (kp[:, TR, 2] > 0)
    ref = np.linalg.norm(kp[:, BL, :2] - kp[:, TR, :2], axis=-1)
    return np.where(ok, ref, np.nan)


def pck_ap(errors: np.ndarray, ref: np.ndarray, thresholds=THRESHOLDS) -> dict:
    """{"pckm": {T: value}, "ap": {T: value}} over images with a reference length and at
    least one visible corner; T as a string ("0.01")."""
    use = np.isfinite(ref) & np.any(~np.isnan(errors), axis=1)
    e, r = errors[use], ref[use][:, None]
    counted = ~np.isnan(e)
    out = {"pckm": {}, "ap": {}}
    for t in thresholds:
        ok = np.where(counted, e / r < t, True)
        out["pckm"][str(t)] = float((ok & counted).sum() / max(counted.sum(), 1))
        out["ap"][str(t)] = float(np.all(ok, axis=1).mean()) if len(e) else float("nan")
    return out
