"""The paper's network beside ours after equal training (not a test: prints, never asserts).

    .venv/bin/python benchmarks/compare_networks.py --runs runs/fast runs/paper \
        [--json OUT] [--png OUT] [--frames 20]

Each run is a train/train.py output folder (metrics.csv, last.pt) trained on the same
data with the same recipe. Equal training is read two ways from the runs' own
validation rows: after the same number of training samples (the largest both reached),
and after the same training time on this machine (the longest both reached). Speed:
each network's forward pass in eager PyTorch at the working resolution (656 x 496,
padded), one image at a time, median over ``--frames``, measured here in one run.
"""

from __future__ import annotations

import argparse
import csv
import itertools
import json
import time
from pathlib import Path

import cv2
import numpy as np
import torch

from models.checkpoint import load_checkpoint

KEYS = ("pckm_0.01", "ap_0.01", "ap_0.02", "median_error_px", "miss_rate", "val_loss")


def read_run(folder: Path) -> dict:
    """metrics.csv rows with cumulative samples and hours; the network from last.pt."""
    model, config = load_checkpoint(folder / "last.pt")
    per_epoch = config["data"]["epoch_samples"]
    rows, hours = [], 0.0
    with open(folder / "metrics.csv") as f:
        for r in csv.DictReader(f):
            hours += float(r["seconds"]) / 3600
            row = {k: float(r[k]) if r[k] not in ("", None) else float("nan") for k in KEYS}
            epoch = int(r["epoch"])
            row |= {"epoch": epoch, "samples": epoch * per_epoch, "hours": hours}
            rows.append(row)
    return {"name": config["model"]["name"], "model": model, "rows": rows}


def at(rows: list[dict], key: str, limit: float) -> dict:
    """The last row with rows[key] <= limit."""
    within = [r for r in rows if r[key] <= limit + 1e-9]
    return within[-1] if within else {}


def forward_ms(model: torch.nn.Module, frames: int) -> float:
    x = torch.rand(1, 1, 496, 656)
    times = []
    with torch.no_grad():
        model(x)  # warm-up
        for _ in range(frames):
            t0 = time.perf_counter()
            model(x)
            times.append(time.perf_counter() - t0)
    return 1000 * float(np.median(times))


def plot(runs: list[dict], path: Path) -> None:
    """PCKm(0.01) against samples (left) and hours (right)."""
    W, H, M = 520, 340, 55
    colours = [(200, 80, 30), (30, 120, 230), (40, 160, 40)]
    panels = []
    for key, label in (("samples", "training samples"), ("hours", "training hours (this CPU)")):
        img = np.full((H, W, 3), 255, np.uint8)
        xmax = max(max(r[key] for r in run["rows"]) for run in runs) or 1.0
        cv2.rectangle(img, (M, 30), (W - 15, H - M), (0, 0, 0), 1)
        for f in np.linspace(0, 1, 6):
            y = int(H - M - (H - M - 30) * f)
            cv2.line(img, (M, y), (W - 15, y), (225, 225, 225), 1)
            cv2.putText(img, f"{f:.1f}", (12, y + 4), 0, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
        cv2.putText(img, f"PCKm(0.01) vs {label}", (M, 20), 0, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
        cv2.putText(img, f"{xmax:.3g}", (W - 60, H - M + 18), 0, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
        for i, run in enumerate(runs):
            pts = [
                (int(M + (W - 15 - M) * r[key] / xmax), int(H - M - (H - M - 30) * r["pckm_0.01"]))
                for r in run["rows"]
                if np.isfinite(r["pckm_0.01"])
            ]
            for p, q in itertools.pairwise(pts):
                cv2.line(img, p, q, colours[i % 3], 2, cv2.LINE_AA)
            for p in pts:
                cv2.circle(img, p, 3, colours[i % 3], -1)
            y = 50 + 18 * i
            cv2.putText(img, run["name"], (M + 10, y), 0, 0.45, colours[i % 3], 1, cv2.LINE_AA)
        panels.append(img)
    cv2.imwrite(str(path), np.hstack(panels))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=Path, nargs="+", required=True)
    parser.add_argument("--json", type=Path)
    parser.add_argument("--png", type=Path)
    parser.add_argument("--frames", type=int, default=20)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    runs = [read_run(f) for f in args.runs]
    samples = min(max(r["samples"] for r in run["rows"]) for run in runs)
    hours = min(max(r["hours"] for r in run["rows"]) for run in runs)
    report = {"equal_samples": samples, "equal_hours": hours, "networks": {}}
    for run in runs:
        ms = forward_ms(run["model"], args.frames)
        report["networks"][run["name"]] = {
            "forward_ms": ms,
            "parameters": sum(p.numel() for p in run["model"].parameters()),
            "at_equal_samples": at(run["rows"], "samples", samples),
            "at_equal_hours": at(run["rows"], "hours", hours),
            "final": run["rows"][-1],
        }
    names = list(report["networks"])
    print(f"equal training: {samples} samples, or {hours:.2f} h on this machine")
    print(f"{'':24}" + "".join(f"{n:>14}" for n in names))
    parts = (("after equal samples", "at_equal_samples"), ("after equal time", "at_equal_hours"))
    for label, part in parts:
        for key in ("pckm_0.01", "ap_0.01", "median_error_px"):
            vals = [report["networks"][n][part].get(key, float("nan")) for n in names]
            print(f"{label + ' ' + key:24}" + "".join(f"{v:>14.3f}" for v in vals))
    ms = [report["networks"][n]["forward_ms"] for n in names]
    print(f"{'forward ms / image':24}" + "".join(f"{v:>14.1f}" for v in ms))
    if len(ms) > 1:
        print(f"speed ratio {names[1]} / {names[0]}: {ms[1] / ms[0]:.1f}")
    if args.json:
        args.json.write_text(json.dumps(report, indent=2, default=float) + "\n")
    if args.png:
        plot(runs, args.png)


if __name__ == "__main__":
    main()
