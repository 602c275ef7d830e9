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
hidden treated as not found (inference.accuracy.pooled_accuracy, `mixline locate-eval`'s
report: four corners visible, a corner hidden, per set and pooled; ``--json``). What a
visibility head trained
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

from inference.accuracy import _read_set, pooled_accuracy
from inference.decode import THRESHOLD
from inference.locator import Found, Locator, load_locate_config
from mixline.cell import Cell
from mixline.config import load_catalogue
from train.evaluate import TorchRunner


class HeadFeatures:
    """A PyTorch CornerNet as the locator's network that keeps the head features of
    its last image: (C, H / stride, W / stride)."""

    def __init__(self, model: torch.nn.Module) -> None:
        self.model = model.eval()
        self.stride = model.stride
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


class ProbedLocator(Locator):
    """The locate pipeline with the corners the probe calls hidden (its logit at or over
    ``threshold``) treated as not found; the network: a HeadFeatures."""

    def __init__(self, cell, network: HeadFeatures, config, probe, threshold: float) -> None:
        super().__init__(cell, network, config)
        self.probe, self.threshold = probe, threshold

    def corners(self, image) -> Found:
        found = super().corners(image)
        logit = self.probe(corner_features(self.network.features, found, self.network.stride))
        called = (found.score > THRESHOLD) & (logit >= self.threshold)
        return dataclasses.replace(found, score=np.where(called, 0.0, found.score))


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
    catalogue = load_catalogue()
    config, _ = load_locate_config()
    locator = Locator(Cell.load(), net, config)

    X, hidden = [], []
    for root, im, unit in _units(args.fit, catalogue):
        found = locator.corners(cv2.imread(str(root / im["file_name"]), cv2.IMREAD_UNCHANGED))
        vis = _visibility(unit)
        keep = (found.score > THRESHOLD) & (vis > 0)
        X.append(corner_features(net.features, found, net.stride)[keep])
        hidden.append(vis[keep] == 1)
    X, hidden = np.concatenate(X), np.concatenate(hidden)
    probe = fit_probe(X, hidden)
    z = probe(X)
    threshold = float(np.quantile(z[hidden], 1 - args.recall))
    print(
        f"fit: {len(X)} corners found, {hidden.sum()} hidden; at recall {args.recall:g} "
        f"the probe calls {np.mean(z[~hidden] >= threshold):.1%} of the visible ones hidden"
    )

    probed = ProbedLocator(locator.cell, net, config, probe, threshold)
    result = pooled_accuracy(probed, args.data, catalogue)
    for name, group in (
        ("four corners visible", "all_corners"),
        ("a corner hidden", "hidden_corner"),
    ):
        g = result["pooled"][group]
        mm, deg = g["position_mm"], g["angle_deg"]
        print(
            f"{name}: {g['n']} units, {g['located']:.1%} located; mm median / p99 / max "
            f"{mm['median']:.2f} / {mm['p99']:.2f} / {mm['max']:.2f}; deg "
            f"{deg['median']:.2f} / {deg['p99']:.2f} / {deg['max']:.2f}"
        )
    if args.json:
        out = {"checkpoint": str(args.checkpoint), "fit": [str(p) for p in args.fit]}
        out |= {"recall": args.recall, "threshold": threshold, **result}
        args.json.write_text(json.dumps(out) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
