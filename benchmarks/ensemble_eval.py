"""Two networks as one ensemble, beside each alone, all with four views (a study: it
prints and writes JSON, never asserts; its rule: docs/ensemble/RULE.md).

    .venv/bin/python benchmarks/ensemble_eval.py --data data/test120 ... \\
        [--empty data/empty128] [--models A.pt B.pt] [--json OUT.json]

Each network runs once per image on the four quarter-turned views
(inference.rotations.RotationEnsemble); the pair is then both networks' outputs merged
per cell as the views are (the largest heatmap value, the mean offset and visibility:
each network's merge of four views holds equal counts, so the mean of their means is the
mean of all eight). So the three results cost eight network runs per image, not
sixteen. Each is decoded and scored as `mixline eval` does (train.evaluate), per set
and pooled; the JSON adds, for each, the images that fail AP(0.02) (set, image).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "benchmarks"))

from view_failures import failing_corners, relative_errors  # noqa: E402

from inference.rotations import RotationEnsemble  # noqa: E402
from train.data import CocoCorners  # noqa: E402
from train.evaluate import evaluate, load_runner, pooled  # noqa: E402

DEFAULT_MODELS = (
    ROOT / "models/reference/model.pt",
    ROOT / "models/reference/experiments/ft18/with_head.pt",
)
T_FAIL = 0.02


def merge(outs: list[dict]) -> dict:
    """Several networks' merged outputs (RotationEnsemble's, equal view counts) as one:
    the largest heatmap value per cell, the mean offsets and visibility."""

    def mean(key):
        vals = [o[key] for o in outs]
        return None if any(v is None for v in vals) else torch.stack(vals).mean(dim=0)

    return {
        "heatmaps": torch.stack([o["heatmaps"] for o in outs]).amax(dim=0),
        "offsets": mean("offsets"),
        "visibility": mean("visibility"),
        "stride": outs[0]["stride"],
    }


class Shared:
    """The networks' four-view outputs for a batch, computed once and kept (by the
    batch's bytes) for each of the results read from them."""

    def __init__(self, networks: list) -> None:
        self.views = [RotationEnsemble(n, 4) for n in networks]
        self.sigma_cells = self.views[0].sigma_cells
        self.cache: dict[str, list[dict]] = {}

    def outputs(self, images) -> list[dict]:
        x = torch.as_tensor(np.asarray(images, np.float32))
        key = hashlib.sha1(x.numpy().tobytes()).hexdigest()
        if key not in self.cache:
            self.cache[key] = [v(x) for v in self.views]
        return self.cache[key]


class Reading:
    """One result read from Shared: network ``which`` (an index) or all merged (None)."""

    def __init__(self, shared: Shared, which: int | None) -> None:
        self.shared, self.which = shared, which
        self.sigma_cells = shared.sigma_cells

    def eval(self) -> Reading:
        return self

    def __call__(self, images) -> dict:
        outs = self.shared.outputs(images)
        return merge(outs) if self.which is None else outs[self.which]


def summary(result: dict, **extra) -> dict:
    """evaluate()'s figures as counts beside the shares: corners off PCKm(0.01), images
    failing AP(0.01) and AP(0.02), then ``extra`` (by default the miss and
    false-positive rates)."""
    n, c = result["n_scored_images"], result["n_scored_corners"]
    if not extra:
        extra = {k: result[k] for k in ("miss_rate", "false_positive_rate")}
    return {
        "n_scored_images": n,
        "n_scored_corners": c,
        "pckm_0.01": result["pckm"]["0.01"],
        "corners_off_0.01": round((1 - result["pckm"]["0.01"]) * c),
        "ap_0.01": result["ap"]["0.01"],
        "images_failing_0.01": round((1 - result["ap"]["0.01"]) * n),
        "ap_0.02": result["ap"]["0.02"],
        "images_failing_0.02": round((1 - result["ap"]["0.02"]) * n),
        "median_error_px": result["median_error_px"],
        **extra,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, nargs="+", required=True)
    ap.add_argument("--empty", type=Path, help="a set of images without a unit")
    ap.add_argument("--models", type=Path, nargs=2, default=DEFAULT_MODELS)
    ap.add_argument("--json", type=Path)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    names = [p.stem if p.stem != "with_head" else p.parent.name for p in args.models]
    names = [f"{n}_views4" for n in names] + ["pair_views4"]
    out = {"models": [str(p) for p in args.models], "results": {n: {} for n in names}}
    per_set = {n: [] for n in names}
    fails = {n: [] for n in names}
    networks = [load_runner(p) for p in args.models]
    for path in args.data:
        t0 = time.perf_counter()
        data = CocoCorners(path)
        shared = Shared(networks)  # a cache per set
        for which, name in zip([0, 1, None], names, strict=True):
            r = evaluate(Reading(shared, which), data)
            per_set[name].append(r)
            bad = {i for i, _ in failing_corners(r, relative_errors(r), T_FAIL)}
            fails[name] += [[str(path), data.files[i].name] for i in sorted(bad)]
            s = summary(r)
            out["results"][name].setdefault("sets", []).append({"data": str(path), **s})
            print(
                f"{path} {name}: AP(0.02) {s['ap_0.02']:.5f} ({s['images_failing_0.02']} fail), "
                f"AP(0.01) {s['ap_0.01']:.5f}, PCKm(0.01) {s['pckm_0.01']:.5f}",
                flush=True,
            )
        print(f"{path}: {time.perf_counter() - t0:.0f} s", flush=True)
    for name in names:
        p = summary(pooled(per_set[name]))
        out["results"][name]["pooled"] = p
        out["results"][name]["failing_0.02"] = fails[name]
        print(f"pooled {name}: {json.dumps(p)}", flush=True)
    if args.empty:
        data = CocoCorners(args.empty)
        shared = Shared(networks)
        for which, name in zip([0, 1, None], names, strict=True):
            r = evaluate(Reading(shared, which), data)
            out["results"][name]["empty"] = {
                "data": str(args.empty),
                "n_images": r["n_images"],
                "false_positive_rate": r["false_positive_rate"],
            }
            print(f"{args.empty} {name}: false positives {r['false_positive_rate']}", flush=True)
    if args.json:
        args.json.write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
