"""The plate's parallelogram: a corner placed off, completed from the other three (a
study: it prints and writes JSON, never asserts; its rule: docs/parallelogram/RULE.md).

    .venv/bin/python benchmarks/parallelogram_study.py --data data/test130 ... \\
        [--model models/reference/model.pt] [--cell configs/cell.yaml] [--json OUT.json]

The completion is inference.parallelogram's (`mixline eval --complete`), on the belt's
plane of the cell's guidance camera. The network runs once per view; the results with
one view (the unturned one) and with four (inference.rotations) are each scored as
`mixline eval` scores them (train.evaluate.figures), without and with the completion.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from ensemble_eval import summary  # noqa: E402

from inference.locator import image_camera  # noqa: E402
from inference.parallelogram import TAU, complete_corners  # noqa: E402
from inference.rotations import RotationEnsemble  # noqa: E402
from mixline.cell import Cell  # noqa: E402
from train.data import CocoCorners, collate  # noqa: E402
from train.evaluate import figures, load_runner, predict  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, nargs="+", required=True)
    ap.add_argument("--model", type=Path, default=ROOT / "models/reference/model.pt")
    ap.add_argument("--cell", type=Path, default=ROOT / "configs/cell.yaml")
    ap.add_argument("--json", type=Path)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    net = load_runner(args.model)
    views = {"views1": net, "views4": RotationEnsemble(net, 4)}
    cell = Cell.load(args.cell)
    R_eth_belt = cell.T_eth_belt[:3, :3]
    per = {v: {k: [] for k in ("pred_uv", "found", "score", "seen")} for v in views}
    keypoints, has_unit, sizes = [], [], set()
    for path in args.data:
        t0 = time.perf_counter()
        data = CocoCorners(path)
        sizes.add(data.image_size)
        for start in range(0, len(data), 8):
            images, _ = collate([data[i] for i in range(start, min(start + 8, len(data)))])
            for name, model in views.items():
                _, p, _ = predict(model, images, net.sigma_cells)
                for key, value in (
                    ("pred_uv", p.uv_px),
                    ("found", p.found),
                    ("score", p.score),
                    ("seen", p.seen),
                ):
                    per[name][key].append(value)
        keypoints.append(data.keypoints)
        has_unit.append(data.has_unit)
        print(f"{path}: {time.perf_counter() - t0:.0f} s", flush=True)
    keypoints, has_unit = np.concatenate(keypoints), np.concatenate(has_unit)
    if len(sizes) != 1:
        raise SystemExit(f"the sets have several image sizes: {sorted(sizes)}")
    camera = image_camera(cell.guidance, *sizes.pop())
    out = {"model": str(args.model), "data": [str(d) for d in args.data], "tau": TAU}
    for name in views:
        arrays = {k: np.concatenate(v) for k, v in per[name].items()}
        base = {**arrays, "keypoints": keypoints, "has_unit": has_unit}
        fixed, completed = complete_corners(
            arrays["pred_uv"], arrays["found"], arrays["score"], camera, R_eth_belt
        )
        changed = completed.any(axis=1)
        missed = int(((keypoints[..., 2] == 2) & ~arrays["found"]).sum())
        for label, uv, n_changed in (
            ("as_decoded", arrays["pred_uv"], 0),
            ("completed", fixed, int(changed.sum())),
        ):
            result = figures({**base, "pred_uv": uv}, has_head=False)
            out[f"{name}_{label}"] = summary(
                result,
                missed_corners=missed,
                false_positive_rate=result["false_positive_rate"],
                images_changed=n_changed,
            )
            print(f"{name} {label}: {json.dumps(out[f'{name}_{label}'])}", flush=True)
    if args.json:
        args.json.write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
