"""Does a corner network know which corners it saw? (a benchmark: prints, never asserts).

    .venv/bin/python benchmarks/visibility_probe.py --checkpoint models/reference/wip/ft8/best.pt \\
        --fit data/occl14 data/occl15 --data data/locate data/occl5 ... data/occl13 \\
        [--recall 0.9] [--json OUT]

A network trained with hidden corners spared (issue 4's ``target.hidden: spared``) finds
most of them, and the locate pipeline takes every corner found as seen. This fits a
linear probe, a logistic regression on the network's head features (the input of its
1x1 heatmap convolution) at the output cell of each corner found above the threshold,
on the ``--fit`` sets (full-resolution locate sets whose labels say which corners are
hidden), with the hidden class weighed up to balance the two. Its threshold is the one
that calls ``--recall`` of the fit sets' found hidden corners hidden. Then every unit of
the ``--data`` sets is located (configs/locate.yaml) with the corners the probe calls
hidden treated as not found, and the pose errors are printed as `mixline locate-eval`
groups them (four corners visible, a corner hidden). What a visibility head trained
with the network could do, measured without training one: fit it on sets that are not
the ones it is judged on.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import cv2
import numpy as np
import torch

from inference.accuracy import _read_set
from inference.decode import THRESHOLD
from inference.locator import Found, Locator, load_locate_config
from mixline import se3
from mixline.cell import Cell
from mixline.config import load_catalogue
from train.evaluate import TorchRunner


class HeadFeatures:
    """A PyTorch CornerNet as the locator's network that keeps the head features of
    its last image: (C, H / stride, W / stride)."""

    def __init__(self, model: torch.nn.Module) -> None:
        self.model = model.eval()
        self.features: np.ndarray | None = None

    def __call__(self, images) -> dict:
        with torch.no_grad():
            f = self.model.forward_features(torch.as_tensor(images))
            self.features = f[0].numpy()
            return self.model.forward_head(f)


def corner_features(features: np.ndarray, found: Found, stride: int) -> np.ndarray:
    """(4, C): the head features at the output cell of each corner's position
    (found.uv_px, the image's pixels; found.r, the resize to the working resolution)."""
    _, h, w = features.shape
    work_px = (found.uv_px + 0.5) * found.r - 0.5
    cell = np.clip(np.floor(work_px / stride).astype(int), 0, [w - 1, h - 1])
    return features[:, cell[:, 1], cell[:, 0]].T


def _units(roots: list[Path], catalogue):
    """(root, image record, unit) of every image with a unit."""
    for root in roots:
        images, units = _read_set(root, catalogue, None)
        for im in images:
            if im["id"] in units:
                yield root, im, units[im["id"]]


def _visibility(unit: dict) -> np.ndarray:
    return np.asarray(unit["keypoints"], float).reshape(4, 3)[:, 2]


def fit_probe(X: np.ndarray, hidden: np.ndarray, l2: float = 1e-3):
    """Logistic regression of ``hidden`` (N,) bool on X (N, C), standardised, the
    hidden class weighed by (visible / hidden); -> a function X -> logit (N,)."""
    mu, sd = X.mean(0), X.std(0) + 1e-6
    x = torch.tensor((X - mu) / sd, dtype=torch.float32)
    y = torch.tensor(hidden, dtype=torch.float32)
    w = torch.zeros(X.shape[1], requires_grad=True)
    b = torch.zeros(1, requires_grad=True)
    balance = torch.tensor((1 - hidden.mean()) / hidden.mean())
    opt = torch.optim.LBFGS([w, b], max_iter=500)

    def closure():
        opt.zero_grad()
        bce = torch.nn.functional.binary_cross_entropy_with_logits(x @ w + b, y, pos_weight=balance)
        loss = bce + l2 * (w**2).sum()
        loss.backward()
        return loss

    opt.step(closure)
    W, B = w.detach().numpy(), float(b.detach())
    return lambda X: ((np.asarray(X) - mu) / sd) @ W + B


def _stats(values) -> str:
    v = np.asarray(values, float)
    return f"{np.median(v):.2f} / {np.percentile(v, 99):.2f} / {v.max():.2f}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", type=Path, required=True)
    ap.add_argument("--fit", type=Path, nargs="+", required=True)
    ap.add_argument("--data", type=Path, nargs="+", required=True)
    ap.add_argument("--recall", type=float, default=0.9)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args(argv)
    torch.set_num_threads(2)
    net = HeadFeatures(TorchRunner.load(args.checkpoint).model)
    stride = net.model.stride
    catalogue = load_catalogue()
    config, _ = load_locate_config()
    locator = Locator(Cell.load(), net, config)

    X, hidden = [], []
    for root, im, unit in _units(args.fit, catalogue):
        found = locator.corners(cv2.imread(str(root / im["file_name"]), cv2.IMREAD_UNCHANGED))
        vis = _visibility(unit)
        keep = (found.score > THRESHOLD) & (vis > 0)
        X.append(corner_features(net.features, found, stride)[keep])
        hidden.append(vis[keep] == 1)
    X, hidden = np.concatenate(X), np.concatenate(hidden)
    probe = fit_probe(X, hidden)
    z = probe(X)
    threshold = float(np.quantile(z[hidden], 1 - args.recall))
    print(
        f"fit: {len(X)} corners found, {hidden.sum()} hidden; at recall {args.recall:g} "
        f"the probe calls {np.mean(z[~hidden] >= threshold):.1%} of the visible ones hidden"
    )

    rows = []
    for root, im, unit in _units(args.data, catalogue):
        found = locator.corners(cv2.imread(str(root / im["file_name"]), cv2.IMREAD_UNCHANGED))
        called = (found.score > THRESHOLD) & (
            probe(corner_features(net.features, found, stride)) >= threshold
        )
        if called.any():
            found = dataclasses.replace(found, score=np.where(called, 0.0, found.score))
        loc = locator.from_corners(found, catalogue.get(unit["product"]))
        row = {"set": root.name, "id": im["id"], "visible": _visibility(unit).tolist()}
        row |= {"called_hidden": called.tolist(), "located": loc.located, "reason": loc.reason}
        if loc.located:
            d_mm, a_rad = se3.pose_difference(loc.T_eth_object, np.asarray(unit["T_eth_object"]))
            row |= {"mm": d_mm, "deg": float(np.degrees(a_rad))}
        rows.append(row)
    for name, four in (("four corners visible", True), ("a corner hidden", False)):
        group = [r for r in rows if all(v == 2 for v in r["visible"]) == four]
        placed = [r for r in group if r["located"]]
        print(
            f"{name}: {len(group)} units, {len(placed) / len(group):.1%} located; "
            f"mm median / p99 / max {_stats([r['mm'] for r in placed])}; "
            f"deg {_stats([r['deg'] for r in placed])}"
        )
    if args.json:
        out = {"checkpoint": str(args.checkpoint), "fit": [str(p) for p in args.fit]}
        out |= {"recall": args.recall, "threshold": threshold, "units": rows}
        args.json.write_text(json.dumps(out) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
