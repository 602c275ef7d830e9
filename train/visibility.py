"""Fit a trained corner network's visibility head: which corners it finds are seen.

    python train/visibility.py --checkpoint runs/ft8/best.pt --fit data/visfit \\
        --calibrate data/occl14 data/occl15 [--recall 0.9 | --visible-called-hidden R] \\
        --out models/reference/model.pt

A network trained with hidden corners spared (``target.hidden: spared``) finds most of
them, a few pixels off where the plate's edge meets what hides the corner, and the
locate pipeline must not take them as seen. Its head features already tell the two
apart, so the head is a 1x1 convolution on them (models.corner_net), fitted with the
rest of the network frozen: a logistic regression of "hidden" on the features at the
peak's cell of each corner found above the threshold (where decoding reads the head),
in the ``--fit`` sets (labelled sets whose visibility says which corners are hidden:
rendered with occluders), the hidden class weighed up to balance the two. ``--shared``
fits one set of weights for the four corners instead of one per corner; by default both
are fitted and the one that tells hidden from visible better on the ``--calibrate``
sets (ROC area) is kept.

The head's bias is then set so that its value 0.5 (inference.decode.SEEN) is the
operating point: the corners it calls hidden are ``--recall`` of the hidden corners
found in the ``--calibrate`` sets, or (``--visible-called-hidden R``) as many hidden
corners as can be called hidden with at most R of the visible ones. Images go through
the locate pipeline's own resize (inference.locator.Locator.corners), so sets at any
resolution serve. The checkpoint written is the input's with the head's weights and a
``visibility`` record of how it was fitted; `mixline export` carries the head into the
ONNX file.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # run as a script

from inference.accuracy import AccuracyError, read_labelled_set
from inference.decode import SEEN, THRESHOLD
from inference.locator import LocateInputError, Locator
from mixline.cell import Cell
from mixline.config import ConfigError, load_catalogue
from mixline.progress import Progress
from models.checkpoint import CheckpointError, load_checkpoint
from models.corner_net import CornerNet, build_model, shape_of, without_visibility_head
from train.train import save_checkpoint


class VisibilityError(ValueError):
    """The head cannot be fitted from what was given; the message says why."""


class KeepFeatures:
    """A CornerNet as the locator's network that keeps the head features of its last
    image: (C, H / stride, W / stride)."""

    def __init__(self, model: CornerNet) -> None:
        self.model = model.eval()
        self.features: np.ndarray | None = None

    def __call__(self, images) -> dict:
        with torch.no_grad():
            f = self.model.forward_features(torch.as_tensor(images))
            self.features = f[0].numpy()
            return self.model.forward_head(f)


def gather(locator: Locator, net: KeepFeatures, roots: list[Path], catalogue, desc: str):
    """The corners found above the threshold in the labelled sets ``roots`` (with
    visibility 1 or 2): X (N, C) their head features, hidden (N,) bool, corner (N,) int."""
    sets = [(root, read_labelled_set(root, catalogue, None)) for root in roots]
    total = sum(len(labelled.units) for _, labelled in sets)
    X, hidden, corner = [], [], []
    with Progress(total, desc, unit="images") as bar:
        for root, (images, units, _) in sets:
            for im in images:
                unit = units.get(im["id"])
                if unit is None:
                    continue
                path = root / im["file_name"]
                image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
                if image is None:
                    raise VisibilityError(f"{path}: not an image")
                try:
                    found = locator.corners(image)
                except LocateInputError as exc:
                    raise VisibilityError(f"{path}: {exc}") from None
                vis = np.asarray(unit["keypoints"], float).reshape(4, 3)[:, 2]
                keep = (found.score > THRESHOLD) & (vis > 0)
                # At each peak's own cell, where inference reads the head (inference.decode).
                col, row = found.cell.T
                X.append(net.features[:, row, col].T[keep])
                hidden.append(vis[keep] == 1)
                corner.append(np.flatnonzero(keep))
                bar.update()
    if not X:
        raise VisibilityError(f"no unit in {', '.join(map(str, roots))}")
    return np.concatenate(X), np.concatenate(hidden), np.concatenate(corner)


def fit_logistic(X: np.ndarray, y: np.ndarray, l2: float = 1e-3) -> tuple[np.ndarray, float]:
    """Logistic regression of y (N,) bool on X (N, C), the positives weighed by
    (negatives / positives), with an L2 penalty l2 on the features centred and divided
    by one common scale (their overall standard deviation); -> (w (C,), b) in X's own
    units: logit = X @ w + b.

    One scale, not one per feature: the head's features share units (one normalised,
    rectified layer), and a feature that hardly varies at corners, scaled up to unit
    variance, took a weight 50 times the others' (ft8: 60), which swings the head
    wherever that feature wakes up away from the corners."""
    n_pos = int(np.sum(y))
    if n_pos == 0 or n_pos == len(y):
        raise VisibilityError(
            f"{n_pos} of {len(y)} corners found are hidden: both kinds are needed "
            "(render the fit sets with occluders: scene.occluder_probability=1.0)"
        )
    mu, sd = X.mean(0), float(X.std()) + 1e-12
    x = torch.tensor((X - mu) / sd, dtype=torch.float64)
    t = torch.tensor(y, dtype=torch.float64)
    w = torch.zeros(X.shape[1], dtype=torch.float64, requires_grad=True)
    b = torch.zeros(1, dtype=torch.float64, requires_grad=True)
    balance = torch.tensor((len(y) - n_pos) / n_pos, dtype=torch.float64)
    opt = torch.optim.LBFGS([w, b], max_iter=500, line_search_fn="strong_wolfe")

    def closure():
        opt.zero_grad()
        bce = torch.nn.functional.binary_cross_entropy_with_logits(x @ w + b, t, pos_weight=balance)
        loss = bce + l2 * (w**2).sum()
        loss.backward()
        return loss

    opt.step(closure)
    w_std, b_std = w.detach().numpy(), float(b.detach())
    return w_std / sd, b_std - float(np.sum(mu * w_std / sd))


def roc_area(z: np.ndarray, y: np.ndarray) -> float:
    """Area under the ROC curve of scores z (N,) for labels y (N,) bool: the chance that
    a positive scores above a negative (ties count half)."""
    z, y = np.asarray(z, float), np.asarray(y, bool)
    pos, neg = z[y], z[~y]
    if not len(pos) or not len(neg):
        raise VisibilityError("the ROC area needs both hidden and visible corners")
    greater = (pos[:, None] > neg[None, :]).mean()
    ties = (pos[:, None] == neg[None, :]).mean()
    return float(greater + 0.5 * ties)


def fit_weights(X, hidden, corner, shared: bool, n_corners: int = 4):
    """(W (n_corners, C), b (n_corners,)): each corner's hidden logit is X @ W[k] + b[k];
    shared: one regression for all corners, else one per corner."""
    if shared:
        w, b = fit_logistic(X, hidden)
        return np.tile(w, (n_corners, 1)), np.full(n_corners, b)
    fits = []
    for k in range(n_corners):
        mine = corner == k
        if not mine.any():
            raise VisibilityError(f"no corner {k} found in the fit sets")
        fits.append(fit_logistic(X[mine], hidden[mine]))
    return np.stack([w for w, _ in fits]), np.array([b for _, b in fits])


def hidden_logits(W, b, X, corner) -> np.ndarray:
    """(N,) each corner's hidden logit."""
    return np.einsum("nc,nc->n", X, W[corner]) + b[corner]


def operating_threshold(z_hidden: np.ndarray, recall: float) -> float:
    """The logit at or over which about ``recall`` of the hidden corners (their logits
    z_hidden) are called hidden: their (1 - recall) quantile, interpolated, so that
    with few of them fewer may be (3 hidden corners, 0.9 asked: 2 of them).
    ``reached`` gives the shares that come out."""
    if not len(z_hidden):
        raise VisibilityError("no hidden corner was found in the calibration sets")
    return float(np.quantile(z_hidden, 1 - recall))


def reached(z_hidden: np.ndarray, z_visible: np.ndarray, threshold: float) -> dict:
    """The shares of the hidden and of the visible corners (their logits) called hidden
    at ``threshold`` (at or over it): the operating point as it came out."""
    return {
        "recall": float(np.mean(z_hidden >= threshold)),
        "visible_called_hidden": float(np.mean(z_visible >= threshold)),
    }


def false_hidden_threshold(z_visible: np.ndarray, rate: float) -> float:
    """The lowest logit over which at most ``rate`` of the visible corners (their logits
    z_visible) are called hidden (a corner is called hidden at or over it)."""
    if not len(z_visible):
        raise VisibilityError("no visible corner was found in the calibration sets")
    z = np.sort(np.asarray(z_visible, dtype=np.float64))[::-1]
    k = int(np.floor(rate * len(z) + 1e-9))  # as many may be called hidden
    if k >= len(z):
        return float(np.nextafter(z[-1], -np.inf))
    return float(np.nextafter(z[k], np.inf))


def with_head(model: CornerNet, name: str, width: int, W, b, threshold: float) -> CornerNet:
    """A copy of ``model`` with a visibility head: P(seen) = sigmoid(threshold - hidden
    logit), so that SEEN (0.5) is where the hidden logit reaches ``threshold``."""
    if SEEN != 0.5:
        raise VisibilityError("the head's bias puts its operating point at 0.5")
    out = build_model(name, width=width, **shape_of(model), visibility=True)
    state = without_visibility_head(model.state_dict())
    missing, _ = out.load_state_dict(state, strict=False)
    if set(missing) != {"visibility.weight", "visibility.bias"}:
        raise VisibilityError(f"weights missing beyond the head: {sorted(missing)}")
    with torch.no_grad():
        out.visibility.weight.copy_(torch.tensor(-W, dtype=torch.float32)[:, :, None, None])
        out.visibility.bias.copy_(torch.tensor(threshold - b, dtype=torch.float32))
    return out.eval()


def fit_visibility_head(
    checkpoint: Path,
    fit: list[Path],
    calibrate: list[Path],
    recall: float | None,
    shared: bool | None,
    visible_called_hidden: float | None = None,
) -> tuple[CornerNet, dict, dict]:
    """(the network with its head, the checkpoint's config, a record of the fit). The
    operating point is either ``recall`` (the share of the calibration sets' hidden corners
    to call hidden) or ``visible_called_hidden`` (the most of their visible corners that
    may be called hidden); exactly one is given."""
    if (recall is None) == (visible_called_hidden is None):
        raise VisibilityError("give the operating point as recall or visible_called_hidden")
    for key, value in (("recall", recall), ("visible_called_hidden", visible_called_hidden)):
        if value is not None and not 0 < value < 1:
            raise VisibilityError(f"{key} must lie in (0, 1), got {value}")
    model, config = load_checkpoint(checkpoint)
    net = KeepFeatures(model)
    catalogue = load_catalogue()
    locator = Locator(Cell.load(), net)
    Xf, hf, cf = gather(locator, net, fit, catalogue, "visibility: fit")
    Xc, hc, cc = gather(locator, net, calibrate, catalogue, "visibility: calibrate")
    kinds = [shared] if shared is not None else [False, True]
    fits = {s: fit_weights(Xf, hf, cf, s) for s in kinds}
    area = {s: roc_area(hidden_logits(*fits[s], Xc, cc), hc) for s in kinds}
    best = max(kinds, key=lambda s: area[s])
    W, b = fits[best]
    z = hidden_logits(W, b, Xc, cc)
    if recall is not None:
        threshold = operating_threshold(z[hc], recall)
    else:
        threshold = false_hidden_threshold(z[~hc], visible_called_hidden)
    record = {
        "fit": [str(p) for p in fit],
        "calibrate": [str(p) for p in calibrate],
        "weights": "shared" if best else "per corner",
        "roc_area": {("shared" if s else "per corner"): area[s] for s in kinds},
        # What was asked for, and (recall, visible_called_hidden) as they came out.
        "operating_point": "recall" if recall is not None else "visible_called_hidden",
        "asked": recall if recall is not None else visible_called_hidden,
        **reached(z[hc], z[~hc], threshold),
        "n_fit": {"hidden": int(hf.sum()), "visible": int((~hf).sum())},
        "n_calibrate": {"hidden": int(hc.sum()), "visible": int((~hc).sum())},
    }
    name, width = config["model"]["name"], config["model"]["width"]
    return with_head(model, name, width, W, b, threshold), config, record


def write_checkpoint(source: Path, model: CornerNet, record: dict, out: Path) -> None:
    """``source``'s checkpoint (its config, optimizer, epoch) with ``model``'s weights and
    the fit's ``record`` as "visibility", written atomically to ``out`` (folders made)."""
    ckpt = torch.load(source, map_location="cpu", weights_only=True)
    ckpt["model"] = model.state_dict()
    ckpt["visibility"] = record | {"checkpoint": str(source)}
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    save_checkpoint(Path(out), ckpt)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", type=Path, required=True, help="a trained network (.pt)")
    ap.add_argument("--fit", type=Path, nargs="+", required=True, help="labelled sets to fit on")
    ap.add_argument(
        "--calibrate", type=Path, nargs="+", required=True, help="labelled sets for the threshold"
    )
    point = ap.add_mutually_exclusive_group()
    point.add_argument(
        "--recall", type=float, help="the share of hidden corners to call hidden (default 0.9)"
    )
    point.add_argument(
        "--visible-called-hidden",
        type=float,
        help="instead: the most of the visible corners that may be called hidden",
    )
    kind = ap.add_mutually_exclusive_group()
    kind.add_argument("--shared", dest="shared", action="store_true", default=None)
    kind.add_argument("--per-corner", dest="shared", action="store_false")
    ap.add_argument("--out", type=Path, required=True, help="the checkpoint to write")
    args = ap.parse_args(argv)
    torch.set_num_threads(2)
    try:
        recall = args.recall
        if recall is None and args.visible_called_hidden is None:
            recall = 0.9
        model, _, record = fit_visibility_head(
            args.checkpoint,
            args.fit,
            args.calibrate,
            recall,
            args.shared,
            visible_called_hidden=args.visible_called_hidden,
        )
    except (VisibilityError, CheckpointError, AccuracyError, ConfigError) as exc:
        print(f"visibility: {exc}", file=sys.stderr)
        return 2
    try:
        write_checkpoint(args.checkpoint, model, record, args.out)
    except OSError as exc:
        print(f"visibility: cannot write {args.out}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    areas = ", ".join(f"{k} {v:.3f}" for k, v in record["roc_area"].items())
    print(
        f"visibility head ({record['weights']}; ROC area on the calibration sets: {areas}): "
        f"calls {record['recall']:.0%} of the hidden corners found hidden and "
        f"{record['visible_called_hidden']:.1%} of the visible ones; written to {args.out}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
