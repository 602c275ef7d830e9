"""Evaluating a corner network on a COCO keypoints folder: loss, PCKm/AP, errors, speed.

Decoding is inference.decode's (3x3 NMS, the 0.8 threshold, sub-pixel peak), and, where
asked, the plate's parallelogram after it (inference.parallelogram: a corner put off
completed from the other three), as the locate pipeline decodes.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from inference.decode import THRESHOLD, Peaks, called_hidden, decode
from inference.network import OnnxNetwork
from models.checkpoint import load_checkpoint
from models.corner_net import pad_to
from models.losses import CornerLoss
from train.data import CocoCorners, DataError, collate
from train.metrics import corner_errors, pck_ap, reference_lengths

#: A step after decoding: (uv_px (B, 4, 2), found (B, 4), score (B, 4)) -> (uv_px,
#: completed (B, 4) bool), as inference.parallelogram.complete_corners with its camera
#: bound (functools.partial).
Completion = Callable[[np.ndarray, np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]


@torch.no_grad()
def predict(
    model,
    images: torch.Tensor,
    sigma_cells: float | None = None,
    complete: Completion | None = None,
) -> tuple[dict, Peaks, np.ndarray]:
    """images (B, 1, H, W) -> (raw outputs, their Peaks, completed (B, 4) bool).
    sigma_cells: the training targets' width (decoding without offsets; default: the
    model's ``sigma_cells`` attribute if it has one). complete: the plate's
    parallelogram (Completion; found is the heatmaps' call, as scored), its corners in
    the Peaks and ``completed`` marking them; None: Peaks as decoded, nothing completed."""
    out = model(pad_to(images))
    offsets = np.asarray(out["offsets"]) if out["offsets"] is not None else None
    sigma = sigma_cells if sigma_cells is not None else getattr(model, "sigma_cells", None)
    heat = np.asarray(out["heatmaps"])
    peaks = decode(heat, offsets, out["stride"], THRESHOLD, sigma, out.get("visibility"))
    if complete is None:
        return out, peaks, np.zeros(peaks.found.shape, bool)
    uv, completed = complete(peaks.uv_px, peaks.found, peaks.score)
    return out, replace(peaks, uv_px=uv), completed


@torch.no_grad()
def evaluate(
    model: torch.nn.Module,
    dataset: CocoCorners,
    loss_fn: CornerLoss | None = None,
    batch: int = 8,
    limit: int | None = None,
    timed_images: int = 0,
    sigma_cells: float | None = None,
    complete: Completion | None = None,
) -> dict:
    """Metrics over the first ``limit`` images (all by default), decoded by predict()
    (``complete``: the plate's parallelogram; None, as training's validation: the
    corners as decoded).

    Returns n_images; loss (mean per batch, if loss_fn); pckm, ap, per_corner_pck and
    the counts scored (train.metrics.pck_ap); mean_error_px / median_error_px over the
    visible corners found (miss_rate says how many were not); miss_rate (visible corners
    not found); false_corner_rate (corners not visible, on images with a unit, found
    anyway); false_positive_rate (images without a unit where any corner is found);
    ms_per_image (one image at a time, network and decoding, median over the first
    ``timed_images`` after two warm-up runs; None if 0); top_peak: PCKm and median error
    of each heatmap's top peak whatever its score (localisation alone, for networks
    not yet confident); visibility: what the network's visibility head calls the corners
    found (_visibility_figures; None without a head: found is the heatmaps' call either
    way); has_head; images_completed (how many images had a corner completed); and per
    image pred_uv, found, score, seen, completed, keypoints, has_unit and errors (for
    galleries, and for pooling sets: pooled).
    """
    model.eval()
    n = len(dataset) if limit is None else min(limit, len(dataset))
    if n == 0:
        raise DataError(f"no images to evaluate in {dataset.root}")
    peaks, completed, losses, has_head = [], [], [], False
    for start in range(0, n, batch):
        images, kp = collate([dataset[i] for i in range(start, min(start + batch, n))])
        out, p, c = predict(model, images, sigma_cells, complete)
        if loss_fn is not None:
            losses.append(float(loss_fn(out, kp)["total"]))
        peaks.append(p)
        completed.append(c)
        has_head = out.get("visibility") is not None
    per_image = {
        "pred_uv": np.concatenate([p.uv_px for p in peaks]),
        "found": np.concatenate([p.found for p in peaks]),
        "score": np.concatenate([p.score for p in peaks]),
        "seen": np.concatenate([p.seen for p in peaks]),
        "completed": np.concatenate(completed),
        "keypoints": dataset.keypoints[:n],
        "has_unit": dataset.has_unit[:n],
    }
    timed = min(timed_images, n)
    latency = _latency_ms(model, dataset, timed, sigma_cells, complete) if timed else None
    return {
        "n_images": int(n),
        "loss": float(np.mean(losses)) if losses else None,
        **figures(per_image, has_head),
        "ms_per_image": latency,
        "has_head": has_head,
        **per_image,
    }


def figures(per_image: dict, has_head: bool) -> dict:
    """The metrics of evaluate() (all but n_images, loss and ms_per_image) from its
    per-image arrays: pred_uv (N, 4, 2), found, score, seen (N, 4), keypoints (N, 4, 3),
    has_unit (N,), and completed (N, 4) if there. Also errors (N, 4), corner_errors'
    distances, and images_completed."""
    uv, found, kp, has_unit = (per_image[k] for k in ("pred_uv", "found", "keypoints", "has_unit"))
    hidden_calls = called_hidden(per_image["score"], per_image["seen"])
    err = corner_errors(uv, found, kp)
    metrics = pck_ap(err[has_unit], reference_lengths(kp)[has_unit])
    visible = kp[..., 2] == 2
    hidden = has_unit[:, None] & ~visible
    finite = err[np.isfinite(err)]
    empty = ~has_unit
    # Localisation alone, whatever the peak's score: each heatmap's top peak is taken.
    err_any = corner_errors(uv, np.ones_like(found), kp)[has_unit]
    any_finite = err_any[np.isfinite(err_any)]
    localisation = pck_ap(err_any, reference_lengths(kp)[has_unit])
    return {
        **metrics,
        "mean_error_px": float(finite.mean()) if finite.size else None,
        "median_error_px": float(np.median(finite)) if finite.size else None,
        "miss_rate": float((visible & ~found).sum() / visible.sum()) if visible.any() else None,
        "false_corner_rate": float((hidden & found).sum() / hidden.sum()) if hidden.any() else None,
        "false_positive_rate": float(found[empty].any(axis=1).mean()) if empty.any() else None,
        "top_peak": {
            "pckm": localisation["pckm"],
            "median_error_px": float(np.median(any_finite)) if any_finite.size else None,
        },
        "visibility": _visibility_figures(hidden_calls, found, visible, hidden)
        if has_head
        else None,
        "images_completed": int(per_image["completed"].any(axis=1).sum())
        if "completed" in per_image
        else 0,
        "errors": err,
    }


def pooled(results: list[dict]) -> dict:
    """evaluate()'s results of several sets as one: the metrics over all their images
    together (figures), n_images summed, ms_per_image the median of the sets'."""
    if not results:
        raise DataError("no results to pool")
    keys = ("pred_uv", "found", "score", "seen", "completed", "keypoints", "has_unit")
    per_image = {k: np.concatenate([r[k] for r in results]) for k in keys}
    has_head = all(r["has_head"] for r in results)
    times = [r["ms_per_image"] for r in results if r["ms_per_image"] is not None]
    return {
        "n_images": sum(r["n_images"] for r in results),
        **figures(per_image, has_head),
        "ms_per_image": float(np.median(times)) if times else None,
    }


def _visibility_figures(called_hidden, found, visible, hidden) -> dict:
    """What a visibility head calls the corners found (all (N, 4) bool): hidden_called,
    the share of hidden corners found that it calls hidden (the pose is kept from them);
    visible_called, the share of visible corners found that it calls hidden (lost to the
    pose); with the counts."""

    def share(group):
        n = int((found & group).sum())
        return (float((called_hidden & group).sum() / n) if n else None), n

    hidden_called, n_hidden = share(hidden)
    visible_called, n_visible = share(visible)
    return {
        "hidden_called": hidden_called,
        "visible_called": visible_called,
        "n_hidden_found": n_hidden,
        "n_visible_found": n_visible,
    }


def _latency_ms(
    model,
    dataset: CocoCorners,
    n: int,
    sigma_cells: float | None = None,
    complete: Completion | None = None,
) -> float:
    """Median ms per image, batch 1, network and decoding (as evaluate's, sigma_cells
    and the completion included), after two warm-up runs."""
    times = []
    for i in range(n + 2):
        image = dataset[i % n][0][None]
        t0 = time.perf_counter()
        predict(model, image, sigma_cells, complete)
        times.append(time.perf_counter() - t0)
    return 1000.0 * float(np.median(times[2:]))


class TorchRunner:
    """A PyTorch CornerNet as a network like OnnxNetwork: images (B, 1, H, W) ->
    outputs. sigma_cells: its training targets' width (the paper's network decodes
    with it)."""

    def __init__(self, model: torch.nn.Module, sigma_cells: float | None = None) -> None:
        self.model = model.eval()
        self.sigma_cells = sigma_cells

    @classmethod
    def load(cls, path: Path | str) -> TorchRunner:
        """A checkpoint (train/train.py's); its resolved config as .config."""
        model, config = load_checkpoint(path)
        target = config.get("target")
        sigma = target.get("sigma_cells") if isinstance(target, dict) else None
        if sigma is None:
            raise ValueError(f"{path}: its config has no target.sigma_cells (not train.py's?)")
        runner = cls(model, sigma)
        runner.config = config
        return runner

    def __call__(self, images) -> dict:
        """images: (B, 1, H, W) float32, a tensor or a numpy array."""
        with torch.no_grad():
            return self.model(torch.as_tensor(images))

    def eval(self):  # evaluate() calls model.eval()
        return self


def load_runner(path: Path | str, threads: int = 0) -> TorchRunner | OnnxNetwork:
    """A checkpoint (.pt) or an exported network (.onnx) ready for evaluate();
    ValueError (CheckpointError, ExportError) naming the file if it is neither."""
    if Path(path).suffix.lower() == ".onnx":
        return OnnxNetwork(path, threads=threads)
    return TorchRunner.load(path)


def draw_gallery(
    dataset: CocoCorners, result: dict, path: Path | str, n: int = 12, columns: int = 4
) -> None:
    """The n worst images: images without a unit where a corner was found (by its score),
    then those with a missed corner (lowest peak first), then by the largest corner
    error. Labels as rings, predictions as crosses (TL red, TR green, BR blue, BL
    yellow), a missed corner's best peak as a small x with its score."""
    import cv2

    from data_synth.dataset import CORNER_BGR, contact_sheet, write_png

    errors = np.where(np.isnan(result["errors"]), -1.0, result["errors"])
    badness = np.max(errors, axis=1)
    fp = ~dataset.has_unit[: len(errors)] & result["found"].any(axis=1)
    visible = dataset.keypoints[: len(errors), :, 2] == 2
    missed = visible & ~result["found"]
    lowest = np.where(missed, result["score"], 1.0).min(axis=1)
    badness = np.where(np.isinf(badness), 1e6 + (1.0 - lowest), badness)
    badness = np.where(fp, 1e9 + result["score"].max(axis=1), badness)
    worst = [i for i in np.argsort(-badness, kind="stable")[:n] if badness[i] >= 0]
    tiles = []
    for i in worst:
        image = cv2.imread(str(dataset.files[i]), cv2.IMREAD_GRAYSCALE)
        tile = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
        for k in range(4):
            u, v, vis = dataset.keypoints[i, k]
            if vis > 0:
                cv2.circle(tile, (round(u), round(v)), 7, CORNER_BGR[k], 1, cv2.LINE_AA)
            pu, pv = (int(x) for x in np.rint(result["pred_uv"][i, k]))
            if result["found"][i, k]:
                cv2.drawMarker(tile, (pu, pv), CORNER_BGR[k], cv2.MARKER_CROSS, 9, 1)
            elif vis == 2:  # missed: where the best peak was, and its score
                cv2.drawMarker(tile, (pu, pv), CORNER_BGR[k], cv2.MARKER_TILTED_CROSS, 7, 1)
                score = f"{result['score'][i, k]:.2f}"
                cv2.putText(tile, score, (pu + 6, pv - 6), 0, 0.45, CORNER_BGR[k], 1, cv2.LINE_AA)
        if fp[i]:
            text = f"#{dataset.image_ids[i]} no unit, found {result['score'][i].max():.2f}"
        elif badness[i] >= 1e6:
            text = f"#{dataset.image_ids[i]} corner missed"
        else:
            text = f"#{dataset.image_ids[i]} max {badness[i]:.2f} px"
        cv2.putText(tile, text, (8, 22), 0, 0.6, (0, 0, 0), 3, cv2.LINE_AA)
        cv2.putText(tile, text, (8, 22), 0, 0.6, (255, 255, 255), 1, cv2.LINE_AA)
        tiles.append(cv2.resize(tile, None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA))
    if not tiles:
        return
    write_png(Path(path), contact_sheet(tiles, columns))
