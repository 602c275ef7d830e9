"""Training curves from metrics.csv as a PNG (drawn with OpenCV: no plotting library).

Left: train and validation loss per epoch (log scale). Right: validation PCKm(0.01),
AP(0.01) and AP(0.02), as in the paper's training figure, from 0 to 1, or from the
lowest value rounded down to 0.05 where that is higher (a fine-tune's epochs differ by
a few thousandths, flat lines on 0 to 1).
"""

from __future__ import annotations

import csv
import itertools
from pathlib import Path

import cv2
import numpy as np

from mixline.fileio import atomic_write_bytes

W, H, M = 560, 380, 60  # panel size and margin, px
COLOURS = [(200, 80, 30), (30, 120, 230), (40, 160, 40), (160, 40, 160)]


def accuracy_floor(series: dict, step: float = 0.05) -> float:
    """The accuracy panel's lower end: the lowest finite value of the series (each an
    array of values in [0, 1]) rounded down to a multiple of ``step``; 0 where none is
    finite."""
    values = np.concatenate([v[np.isfinite(v)] for v in series.values()] or [np.zeros(0)])
    if values.size == 0:
        return 0.0
    return float(np.clip(np.floor(values.min() / step + 1e-9) * step, 0.0, 1.0 - step))


def line_panel(
    title: str, epochs: np.ndarray, series: dict, log: bool, lo=None, hi=None, xlabel="epoch"
) -> np.ndarray:
    """One panel (H, W, 3): each series (name -> values at ``epochs``) a line, named in
    its colour on the title's line, right-aligned, clear of every line."""
    img = np.full((H, W, 3), 255, np.uint8)
    values = np.concatenate([v[np.isfinite(v)] for v in series.values()] or [np.zeros(1)])
    if log:
        values = values[values > 0]
    if values.size == 0:
        values = np.array([1.0])
    lo = np.min(values) if lo is None else lo
    hi = np.max(values) if hi is None else hi
    if log:
        lo, hi = np.log10(lo), np.log10(hi)
    if hi - lo < 1e-9:
        lo, hi = lo - 0.5, hi + 0.5
    x0, x1 = M, W - 20
    y0, y1 = H - M, 40
    emax = max(float(epochs.max()), 1.0) if epochs.size else 1.0

    def to_px(e, v):
        vv = np.log10(v) if log else v
        return (int(x0 + (x1 - x0) * e / emax), int(y0 + (y1 - y0) * (vv - lo) / (hi - lo)))

    cv2.rectangle(img, (x0, y1), (x1, y0), (0, 0, 0), 1)
    for f in np.linspace(0, 1, 5):
        y = int(y0 + (y1 - y0) * f)
        label = lo + (hi - lo) * f
        text = f"{10**label:.3g}" if log else f"{label:.3g}"
        cv2.line(img, (x0, y), (x1, y), (225, 225, 225), 1)
        cv2.putText(img, text, (4, y + 4), 0, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, title, (x0, 25), 0, 0.6, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, xlabel, (W // 2 - 20, H - 15), 0, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, f"{emax:g}", (x1 - 20, y0 + 18), 0, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    x_name = x1
    for i, name in reversed(list(enumerate(series))):
        x_name -= cv2.getTextSize(name, 0, 0.45, 1)[0][0]
        cv2.putText(img, name, (x_name, 25), 0, 0.45, COLOURS[i % len(COLOURS)], 1, cv2.LINE_AA)
        x_name -= 14
    for i, v in enumerate(series.values()):
        colour = COLOURS[i % len(COLOURS)]
        ok = np.isfinite(v) & ((v > 0) if log else True)
        pts = [to_px(e, val) for e, val in zip(epochs[ok], v[ok], strict=True)]
        for p, q in itertools.pairwise(pts):
            cv2.line(img, p, q, colour, 2, cv2.LINE_AA)
        for p in pts[-1:]:
            cv2.circle(img, p, 3, colour, -1)
    return img


def plot_curves(csv_path: Path | str, png_path: Path | str) -> None:
    """Draw metrics.csv (train/train.py's) into png_path, atomically."""
    with open(csv_path, newline="") as f:
        rows = list(csv.DictReader(f))

    def col(name):
        return np.array(
            [float(r[name]) if r.get(name) not in (None, "", "None") else np.nan for r in rows]
        )

    epochs = col("epoch")
    left = line_panel(
        "loss", epochs, {"train": col("train_loss"), "val": col("val_loss")}, log=True
    )
    accuracy = {
        "PCKm(0.01)": col("pckm_0.01"),
        "AP(0.01)": col("ap_0.01"),
        "AP(0.02)": col("ap_0.02"),
    }
    right = line_panel(
        "validation accuracy", epochs, accuracy, log=False, lo=accuracy_floor(accuracy), hi=1.0
    )
    ok, buf = cv2.imencode(".png", np.hstack([left, right]))
    if not ok:
        raise RuntimeError(f"cannot encode {png_path} as PNG")
    atomic_write_bytes(png_path, buf.tobytes())
