"""Evaluating a corner network on a COCO keypoints folder: loss, PCKm/AP, errors, speed.

Decoding is inference.decode's (3x3 NMS, the 0.8 threshold, sub-pixel peak).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import torch

from inference.decode import THRESHOLD, decode
from inference.network import OnnxNetwork
from models.checkpoint import load_checkpoint
from models.corner_net import pad_to
from models.losses import CornerLoss
from train.data import CocoCorners, collate
from train.metrics import THRESHOLDS, corner_errors, pck_ap, reference_lengths


@torch.no_grad()
def predict(model: torch.nn.Module, images: torch.Tensor) -> tuple[dict, np.ndarray, np.ndarray]:
    """images (B, 1, H, W) -> (raw outputs, uv_px (B, 4, 2), found (B, 4))."""
    out = model(pad_to(images))
    offsets = np.asarray(out["offsets"]) if out["offsets"] is not None else None
    peaks = decode(np.asarray(out["heatmaps"]), offsets, out["stride"], THRESHOLD)
    return out, peaks.uv_px, peaks.found


@torch.no_grad()
def evaluate(
    model: torch.nn.Module,
    dataset: CocoCorners,
    loss_fn: CornerLoss | None = None,
    batch: int = 8,
    limit: int | None = None,
) -> dict:
    """Metrics over the first ``limit`` images (all by default).

    Returns n_images, loss (mean per batch, if loss_fn), pckm / ap ({T: value}),
    per_corner_pck ({T: [TL, TR, BR, BL]}), mean_error_px / median_error_px (found
    visible corners), miss_rate (visible corners not found), false_positive_rate
    (images without a unit where any corner is found), ms_per_image (network and
    decoding), and per-image errors (for galleries).
    """
    model.eval()
    n = len(dataset) if limit is None else min(limit, len(dataset))
    uv_all, found_all, losses, seconds = [], [], [], 0.0
    for start in range(0, n, batch):
        images, kp = collate([dataset[i] for i in range(start, min(start + batch, n))])
        t0 = time.perf_counter()
        out, uv, found = predict(model, images)
        seconds += time.perf_counter() - t0
        if loss_fn is not None:
            losses.append(float(loss_fn(out, kp)["total"]))
        uv_all.append(uv)
        found_all.append(found)
    uv = np.concatenate(uv_all)
    found = np.concatenate(found_all)
    kp = dataset.keypoints[:n]
    has_unit = np.any(kp[..., 2] > 0, axis=1)
    err = corner_errors(uv, found, kp)
    ref = reference_lengths(kp)
    metrics = pck_ap(err[has_unit], ref[has_unit])
    visible = kp[..., 2] == 2
    finite = err[np.isfinite(err)]
    per_corner = {}
    for t in THRESHOLDS:
        ok = (err / ref[:, None]) < t
        per_corner[str(t)] = [
            float(ok[:, k][visible[:, k]].mean()) if visible[:, k].any() else float("nan")
            for k in range(4)
        ]
    empty = ~has_unit
    return {
        "n_images": int(n),
        "loss": float(np.mean(losses)) if losses else None,
        **metrics,
        "per_corner_pck": per_corner,
        "mean_error_px": float(finite.mean()) if finite.size else None,
        "median_error_px": float(np.median(finite)) if finite.size else None,
        "miss_rate": float((visible & ~found).sum() / max(visible.sum(), 1)),
        "false_positive_rate": float(found[empty].any(axis=1).mean()) if empty.any() else None,
        "ms_per_image": 1000.0 * seconds / max(n, 1),
        "errors": err,
        "pred_uv": uv,
        "found": found,
    }


class TorchRunner:
    """A checkpoint (train/train.py's) as a network: images (B, 1, H, W) -> outputs."""

    def __init__(self, path) -> None:
        self.model, self.config = load_checkpoint(path)

    def __call__(self, images) -> dict:
        """images: (B, 1, H, W) float32, a tensor or a numpy array."""
        with torch.no_grad():
            return self.model(torch.as_tensor(images))

    def eval(self):  # evaluate() calls model.eval()
        return self


def load_runner(path, threads: int = 0):
    """A checkpoint (.pt) or an exported network (.onnx) ready for evaluate();
    ValueError (CheckpointError, ExportError) naming the file if it is neither."""
    if Path(path).suffix.lower() == ".onnx":
        return OnnxNetwork(path, threads=threads)
    return TorchRunner(path)


def draw_gallery(dataset: CocoCorners, result: dict, path, n: int = 12, columns: int = 4) -> None:
    """The n images with the largest corner error: labels as rings, predictions as
    crosses (TL red, TR green, BR blue, BL yellow), error in px written on each."""
    import cv2

    from data_synth.dataset import CORNER_BGR, write_png

    err = np.where(np.isnan(result["errors"]), -1.0, result["errors"])
    worst = np.argsort(-np.max(err, axis=1))[:n]
    tiles = []
    for i in worst:
        image = cv2.imread(str(dataset.files[i]), cv2.IMREAD_GRAYSCALE)
        tile = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
        for k in range(4):
            u, v, vis = dataset.keypoints[i, k]
            if vis > 0:
                cv2.circle(tile, (round(u), round(v)), 7, CORNER_BGR[k], 1, cv2.LINE_AA)
            if result["found"][i, k]:
                pu, pv = np.rint(result["pred_uv"][i, k]).astype(int)
                cv2.drawMarker(tile, (int(pu), int(pv)), CORNER_BGR[k], cv2.MARKER_CROSS, 9, 1)
        worst_px = np.max(err[i])
        text = f"#{dataset.image_ids[i]} max {worst_px:.1f} px" if worst_px >= 0 else "no unit"
        cv2.putText(tile, text, (8, 22), 0, 0.6, (0, 0, 0), 3, cv2.LINE_AA)
        cv2.putText(tile, text, (8, 22), 0, 0.6, (255, 255, 255), 1, cv2.LINE_AA)
        tiles.append(cv2.resize(tile, None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA))
    if not tiles:
        return
    while len(tiles) % columns:
        tiles.append(np.zeros_like(tiles[0]))
    rows = [np.hstack(tiles[j : j + columns]) for j in range(0, len(tiles), columns)]
    write_png(path, np.vstack(rows))
