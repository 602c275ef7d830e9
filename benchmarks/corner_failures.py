"""Which corners fail AP(T) with four views: by corner, by product and by where in the
image they lie (a study: prints and draws, never asserts).

    .venv/bin/python benchmarks/corner_failures.py --data data/test data/test43 ... \\
        [--model models/reference/model.onnx] [--t 0.02] [--png OUT.png] [--json OUT.json]

Each set is evaluated once with the four quarter-turned views merged
(inference.rotations), as `mixline eval --views 4` does. A visible corner fails when it
is found T or more of the reference length off, or missed (train.metrics). The table
counts, per corner (TL, TR, BR, BL), the visible corners and those that fail, over the
whole image and per band of image rows (fifths of its height: the guidance camera sees
the belt's rails run through the top and the bottom fifth), and per product. The PNG
crops each failing corner with its surroundings (64 x 64 pixels drawn twice as
large): the label as a green ring, the four-view result as a red cross.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import cv2
import numpy as np
import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "benchmarks"))

from view_failures import crop, failing_corners, relative_errors, study_parser  # noqa: E402

from data_synth.dataset import contact_sheet, write_png  # noqa: E402
from inference.rotations import RotationEnsemble  # noqa: E402
from mixline.config import CORNER_NAMES as CORNERS  # noqa: E402
from train.data import CocoCorners  # noqa: E402
from train.evaluate import evaluate, load_runner  # noqa: E402

BANDS = 5
ZOOM, HALF = 2, 32  # crop: 64 x 64 pixels of the image, drawn twice as large


def failure_table(errors: np.ndarray, v_px: np.ndarray, height_px: int, t: float) -> dict:
    """Counts of scored corners and of those failing: errors (N, 4) relative errors
    (relative_errors: nan where not scored, inf where missed), v_px (N, 4) their labels'
    image rows, height_px the image height.

    Returns {"corners": {name: [scored, failing]}, "bands": {name: [[scored, failing]
    per fifth of the image's rows, top first]}}."""
    scored = ~np.isnan(errors)
    fails = scored & (errors >= t)
    band = np.clip((np.asarray(v_px) * BANDS // height_px).astype(int), 0, BANDS - 1)
    out = {"corners": {}, "bands": {}}
    for k, name in enumerate(CORNERS):
        out["corners"][name] = [int(scored[:, k].sum()), int(fails[:, k].sum())]
        out["bands"][name] = [
            [
                int((scored[:, k] & (band[:, k] == b)).sum()),
                int((fails[:, k] & (band[:, k] == b)).sum()),
            ]
            for b in range(BANDS)
        ]
    return out


def add_tables(a: dict, b: dict) -> dict:
    """Two failure_table results (or {}) summed."""
    if not a:
        return b
    return {
        "corners": {
            n: [x + y for x, y in zip(a["corners"][n], b["corners"][n], strict=True)]
            for n in CORNERS
        },
        "bands": {
            n: [
                [x + y for x, y in zip(p, q, strict=True)]
                for p, q in zip(a["bands"][n], b["bands"][n], strict=True)
            ]
            for n in CORNERS
        },
    }


def drawn_crop(
    image: np.ndarray, label_uv: np.ndarray, pred_uv: np.ndarray | None, text: str
) -> np.ndarray:
    """view_failures.crop's ZOOM-times enlarged 2 HALF square around label_uv, with the
    label, the prediction (None: missed) and text drawn."""
    tile, at = crop(image, label_uv, ZOOM, HALF)
    cv2.circle(tile, at(label_uv), 5, (0, 255, 0), 1)
    if pred_uv is not None:
        cv2.drawMarker(tile, at(pred_uv), (0, 0, 255), cv2.MARKER_CROSS, 12, 1)
    cv2.putText(tile, text, (3, 13), cv2.FONT_HERSHEY_SIMPLEX, 0.3, (0, 255, 255), 1)
    return tile


def main() -> None:
    args = study_parser(__doc__, 6).parse_args()
    torch.set_num_threads(args.threads)
    net = RotationEnsemble(load_runner(args.model, threads=args.threads), 4)
    table, products, rows, tiles = {}, {}, [], []
    for root in args.data:
        n_before = len(rows)
        data = CocoCorners(root)
        result = evaluate(net, data)
        errors = relative_errors(result)
        kp = result["keypoints"]
        table = add_tables(table, failure_table(errors, kp[..., 1], data.image_size[1], args.t))
        names = [data.products.get(i) for i in data.image_ids]
        for i, k in zip(*np.nonzero(~np.isnan(errors)), strict=True):
            counts = products.setdefault(names[i], {n: [0, 0] for n in CORNERS})[CORNERS[k]]
            counts[0] += 1
            counts[1] += int(errors[i, k] >= args.t)
        for i, k in failing_corners(result, errors, args.t):
            row = {
                "data": str(root),
                "image": data.files[i].name,
                "corner": CORNERS[k],
                "product": names[i],
                "error": float(errors[i, k]),
                "score": float(result["score"][i, k]),
                "label_uv_px": [float(x) for x in kp[i, k, :2]],
            }
            rows.append(row)
            if args.png:
                image = cv2.imread(str(data.files[i]), cv2.IMREAD_GRAYSCALE)
                pred = result["pred_uv"][i, k] if result["found"][i, k] else None
                stem = Path(row["image"]).stem
                text = f"{root.name} {stem} {row['corner']} {row['error']:.3f} {names[i]}"
                tiles.append(drawn_crop(image, kp[i, k, :2], pred, text))
        print(f"{root}: {len(rows) - n_before} corners fail", flush=True)
    print(f"corners failing AP({args.t}) with four views, of those scored:")
    for n in CORNERS:
        s, f = table["corners"][n]
        bands = " ".join(f"{bf}/{bs}" for bs, bf in table["bands"][n])
        print(
            f"  {n}: {f}/{s} ({100 * f / max(s, 1):.2f} %); by fifth of the rows, top first: "
            f"{bands}"
        )
    for p, counts in sorted(products.items()):
        print(f"  {p}: " + " ".join(f"{n} {counts[n][1]}/{counts[n][0]}" for n in CORNERS))
    if args.png and tiles:
        write_png(args.png, contact_sheet(tiles, 6))
    if args.json:
        out = {
            "model": str(args.model),
            "data": [str(d) for d in args.data],
            "t": args.t,
            **table,
            "products": products,
            "failing": rows,
        }
        args.json.write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
