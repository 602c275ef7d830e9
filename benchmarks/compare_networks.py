"""The paper's network beside ours after equal training (a benchmark: prints, never asserts).

    .venv/bin/python benchmarks/compare_networks.py [--samples 5000] [--out runs/compare]
        [--train-images N] [--reference models/reference/experiments/base40]
        [--json OUT] [--png OUT]

Equal training, two ways:
- equal samples: both networks are trained here by train/train.py on configs/train.yaml
  (same data, augmentation, optimiser, batch, schedule), differing only in
  ``model.name`` and the target: the same width in pixels (4 px: 1 cell at stride 4,
  4 cells at stride 1), the fast network's positives the recipe's (the 2 x 2 cells
  around each corner), the paper's its own (the one cell it lies in: it has no offsets
  to read a plateau with), for ``--samples`` samples, then evaluated on the same
  validation images. The runs resume (rerun the same command after an interruption).
- equal CPU time: the training cost per sample of each network is measured here (batch
  8, forward and backward), so the paper network's budget in CPU seconds is known; the
  reference run's own metrics (``--reference``/metrics.csv: by default the first
  reference, trained from scratch on this recipe) give the fast network's accuracy after
  the same CPU time.

``--train-images N`` trains both on the first N images of the recipe's training set
(rendered into data/compare_train on first use, seed 1 as data/train) instead of all
of it, for runs shorter than one pass over it.

Speed: each network's forward pass in eager PyTorch at the working resolution (656 x
496, padded), one image at a time, median over ``--frames``, after warm-up, measured in
the same run. Accuracy is given at the 0.8 threshold and for the top peak of each
heatmap whatever its score (localisation alone: after a short training neither network
is confident yet).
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

from mixline.config import CONFIG_DIR
from models.corner_net import build_model, pad_to
from models.losses import CornerLoss
from train.config import load_train_config
from train.evaluate import TorchRunner, evaluate
from train.train import prepare_data, train

#: Target width per network: 4 px in the image for both.
SIGMA_CELLS = {"fast": 1.0, "paper": 4.0}
#: The paper's network decodes from the Gaussian around one positive.
POSITIVES = {"fast": "around", "paper": "nearest"}


def train_both(
    samples: int, out: Path, per_epoch: int, val_images: int, train_images: int | None = None
) -> dict:
    runs = {}
    for name in ("fast", "paper"):
        data = []
        if train_images:
            data = [
                "data.train=[{path: data/compare_train, weight: 1.0, "
                f"synth: {{n: {train_images}, seed: 1}}}}]"
            ]
        overrides = [
            *data,
            f"model.name={name}",
            f"target.sigma_cells={SIGMA_CELLS[name]}",
            f"target.positives={POSITIVES[name]}",
            f"run.out={out / name}",
            f"data.epoch_samples={per_epoch}",
            f"data.val_samples={val_images}",
            f"optim.epochs={samples // per_epoch}",
        ]
        cfg = load_train_config(CONFIG_DIR / "train.yaml", overrides)
        done = (out / name / "last.pt").exists()
        if done:
            ckpt = torch.load(out / name / "last.pt", weights_only=True)
            done = ckpt["epoch"] + 1 >= cfg.optim.epochs
        if not done:
            print(f"training {name} for {samples} samples in {out / name}", flush=True)
            train(cfg, resume=(out / name / "last.pt").exists())
        runs[name] = cfg
    return runs


def train_seconds_per_sample(name: str, steps: int = 3, batch: int = 8) -> float:
    """Forward + backward + Adam step at the working resolution, per sample."""
    torch.manual_seed(0)
    model = build_model(name, width=16)
    loss_fn = CornerLoss(SIGMA_CELLS[name], positives=POSITIVES[name])
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    x = pad_to(torch.rand(batch, 1, 486, 648))
    kp = torch.tensor(
        [[[100.0, 100.0, 2], [500.0, 100.0, 2], [500.0, 400.0, 2], [100.0, 400.0, 2]]]
    )
    kp = kp.repeat(batch, 1, 1)
    times = []
    for _ in range(steps + 1):
        t0 = time.perf_counter()
        loss = loss_fn(model(x), kp)["total"]
        opt.zero_grad()
        loss.backward()
        opt.step()
        times.append(time.perf_counter() - t0)
    return float(np.median(times[1:])) / batch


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


def reference_rows(metrics_csv: Path) -> tuple[list[dict], int]:
    """The reference run's metrics.csv rows and its samples per epoch (its config.yaml's
    data.epoch_samples; 5,000, the recipe's, where it has none)."""
    with open(metrics_csv) as f:
        rows = list(csv.DictReader(f))
    per_epoch = None
    config = metrics_csv.parent / "config.yaml"
    if config.exists():
        import yaml

        per_epoch = yaml.safe_load(config.read_text())["data"]["epoch_samples"]
    return rows, per_epoch or 5000


def reference_at(metrics_csv: Path, per_sample_s: float, seconds: float) -> dict:
    """The reference run's last validation row within ``seconds`` of training CPU time
    (its samples times the measured cost per sample)."""
    rows, per_epoch = reference_rows(metrics_csv)
    best = {}
    for r in rows:
        samples = int(r["epoch"]) * per_epoch
        if samples * per_sample_s <= seconds:
            best = {"epoch": int(r["epoch"]), "samples": samples} | {
                k: float(r[k]) for k in ("pckm_0.01", "ap_0.01", "ap_0.02", "miss_rate")
            }
    return best


def reference_curve(metrics_csv: Path, per_sample_s: float, seconds: float) -> list:
    """The reference run's validation PCKm(0.01) per epoch, as (training CPU seconds at
    ``per_sample_s``, value), up to ``seconds``."""
    rows, per_epoch = reference_rows(metrics_csv)
    pts = [(int(r["epoch"]) * per_epoch * per_sample_s, float(r["pckm_0.01"])) for r in rows]
    return [(0.0, 0.0)] + [p for p in pts if p[0] <= seconds]


def plot(curves: dict, path: Path) -> None:
    """Validation PCKm(0.01) (at the 0.8 threshold) against training CPU time on this
    machine, one line per run: the two networks trained here, and the reference run."""
    W, H, M = 600, 360, 55
    colours = [(200, 80, 30), (30, 120, 230), (60, 160, 60)]  # BGR
    img = np.full((H, W, 3), 255, np.uint8)
    xmax = max(max(s for s, _ in c) for c in curves.values() if c) or 1.0
    x0, x1, y0, y1 = M, W - 15, H - M, 40
    cv2.rectangle(img, (x0, y1), (x1, y0), (0, 0, 0), 1)
    for f in np.linspace(0, 1, 6):
        y = int(y0 - (y0 - y1) * f)
        cv2.line(img, (x0, y), (x1, y), (225, 225, 225), 1)
        cv2.putText(img, f"{f:.1f}", (18, y + 4), 0, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    for f in np.linspace(0, 1, 5):
        x = int(x0 + (x1 - x0) * f)
        label = f"{xmax * f / 3600:.2f}"
        cv2.putText(img, label, (x - 14, y0 + 16), 0, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    title = "val PCKm(0.01) against training CPU hours (equal recipe)"
    cv2.putText(img, title, (M, 22), 0, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, "CPU hours", (W // 2 - 30, H - 12), 0, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    for i, (name, pts) in enumerate(curves.items()):
        colour = colours[i % len(colours)]
        px = [(int(x0 + (x1 - x0) * s / xmax), int(y0 - (y0 - y1) * v)) for s, v in pts]
        for p, q in itertools.pairwise(px):
            cv2.line(img, p, q, colour, 2, cv2.LINE_AA)
        for p in px:
            cv2.circle(img, p, 3, colour, -1)
        # The legend in the middle band, between a trained network's level and 0.
        at = (x0 + (x1 - x0) // 3, y0 - (y0 - y1) // 2 + 18 * i)
        cv2.putText(img, name, at, 0, 0.45, colour, 1, cv2.LINE_AA)
    cv2.imwrite(str(path), img)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--samples", type=int, default=5000)
    parser.add_argument("--per-epoch", type=int, default=1000, help="samples between evaluations")
    parser.add_argument("--val-images", type=int, default=100)
    parser.add_argument("--out", type=Path, default=Path("runs/compare"))
    parser.add_argument("--train-images", type=int, help="train on the first N images only")
    parser.add_argument(
        "--reference", type=Path, default=Path("models/reference/experiments/base40")
    )
    parser.add_argument("--frames", type=int, default=20)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--json", type=Path)
    parser.add_argument("--png", type=Path)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    cfgs = train_both(args.samples, args.out, args.per_epoch, args.val_images, args.train_images)
    val = prepare_data(cfgs["fast"].data.val)
    report = {"samples": args.samples, "val_images": args.val_images, "networks": {}}
    curves = {}
    for name in ("fast", "paper"):
        runner = TorchRunner.load(args.out / name / "last.pt")
        r = evaluate(runner, val, limit=args.val_images)
        cost = train_seconds_per_sample(name)
        with open(args.out / name / "metrics.csv") as f:
            curves[f"{name}, trained here"] = [(0.0, 0.0)] + [
                (int(row["epoch"]) * args.per_epoch * cost, float(row["pckm_0.01"] or 0))
                for row in csv.DictReader(f)
            ]
        report["networks"][name] = {
            "pckm_0.01": r["pckm"]["0.01"],
            "ap_0.01": r["ap"]["0.01"],
            "miss_rate": r["miss_rate"],
            "top_peak_pckm_0.01": r["top_peak"]["pckm"]["0.01"],
            "top_peak_median_error_px": r["top_peak"]["median_error_px"],
            "forward_ms": forward_ms(runner.model, args.frames),
            "train_s_per_sample": cost,
            "parameters": sum(p.numel() for p in runner.model.parameters()),
        }
    fast, paper = report["networks"]["fast"], report["networks"]["paper"]
    budget_s = args.samples * paper["train_s_per_sample"]
    ref_csv = args.reference / "metrics.csv"
    if ref_csv.exists():
        report["fast_after_equal_cpu_time"] = {
            "cpu_seconds": budget_s,
            **reference_at(ref_csv, fast["train_s_per_sample"], budget_s),
        }
        curves[f"fast, {args.reference.name} (its epochs)"] = reference_curve(
            ref_csv, fast["train_s_per_sample"], 1.5 * budget_s
        )
    report["forward_speedup"] = paper["forward_ms"] / fast["forward_ms"]
    report["training_speedup"] = paper["train_s_per_sample"] / fast["train_s_per_sample"]
    print(f"after {args.samples} samples each, {args.val_images} validation images:")
    print(f"{'':32}{'fast':>12}{'paper':>12}")
    for key in (
        "pckm_0.01",
        "ap_0.01",
        "miss_rate",
        "top_peak_pckm_0.01",
        "top_peak_median_error_px",
        "forward_ms",
        "train_s_per_sample",
        "parameters",
    ):
        a, b = fast[key], paper[key]
        fmt = (lambda v: f"{v:>12.4g}") if key != "parameters" else (lambda v: f"{v:>12d}")
        print(f"{key:32}{fmt(a)}{fmt(b)}")
    print(f"forward pass: paper / fast = {report['forward_speedup']:.1f}")
    print(f"training per sample: paper / fast = {report['training_speedup']:.1f}")
    if "fast_after_equal_cpu_time" in report:
        eq = report["fast_after_equal_cpu_time"]
        print(f"the paper network's {budget_s / 3600:.2f} CPU-hours give the fast one: {eq}")
    if args.json:
        args.json.write_text(json.dumps(report, indent=2) + "\n")
    if args.png:
        plot(curves, args.png)


if __name__ == "__main__":
    main()
