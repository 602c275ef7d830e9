"""The corners a network places off with four views, and what each view found there (a
study: prints and draws, never asserts).

    .venv/bin/python benchmarks/view_failures.py --data data/test data/test43 \\
        [--model models/reference/model.onnx] [--t 0.02] [--png OUT.png] [--json OUT.json]

For every image whose four-view result fails AP(T) (a visible corner found T or more of
the reference length off, or missed), each such corner: its error with the four views
merged (inference.rotations) and with each quarter-turned view alone, each view's peak
score, and a crop of the image around it, enlarged 6 times: the label as a green ring,
the merged result as a red cross, each view's as a small x (0: blue, 90: magenta,
180: yellow, 270: orange). Errors are fractions of the reference length (cell.md), inf
for a corner not found.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import cv2
import numpy as np
import torch

from data_synth.dataset import contact_sheet, write_png
from inference.rotations import RotationEnsemble
from train.data import CocoCorners
from train.evaluate import evaluate, load_runner
from train.metrics import reference_lengths

ROOT = Path(__file__).resolve().parent.parent
VIEW_BGR = [(255, 0, 0), (255, 0, 255), (0, 255, 255), (0, 128, 255)]
ZOOM, HALF = 6, 24  # crop: 48 x 48 pixels of the image, drawn 6 times as large


def relative_errors(result: dict) -> np.ndarray:
    """(N, 4) corner errors / reference length: inf where a visible corner is not found,
    nan where a corner is not visible or its image has no reference length (neither is
    scored, as in train.metrics.pck_ap)."""
    return result["errors"] / reference_lengths(result["keypoints"])[:, None]


def failing_corners(merged: dict, errors: np.ndarray, t: float) -> list[tuple[int, int]]:
    """(image, corner) of the visible corners of images with a unit that the merged
    result places t or more off; errors: its relative_errors."""
    bad = merged["has_unit"][:, None] & (errors >= t)  # nan (not scored) compares False
    return [(int(i), int(k)) for i, k in zip(*np.nonzero(bad), strict=True)]


def crop(
    image: np.ndarray, centre_uv: np.ndarray, zoom: int = ZOOM, half: int = HALF
) -> tuple[np.ndarray, callable]:
    """A zoom-times enlargement of the 2 half square around centre_uv (BGR), and the map
    from image pixels to its pixels."""
    c = np.round(centre_uv).astype(int)
    padded = cv2.copyMakeBorder(image, half, half, half, half, cv2.BORDER_CONSTANT)
    patch = padded[c[1] : c[1] + 2 * half, c[0] : c[0] + 2 * half]
    big = cv2.resize(patch, None, fx=zoom, fy=zoom, interpolation=cv2.INTER_NEAREST)

    def at(uv):
        return tuple(round((uv[j] - c[j] + half + 0.5) * zoom - 0.5) for j in (0, 1))

    return cv2.cvtColor(big, cv2.COLOR_GRAY2BGR), at


def study_parser(doc: str, columns: int) -> argparse.ArgumentParser:
    """The arguments of a study of the corners that fail AP(T) (this one and
    benchmarks/corner_failures.py): --data, --model, --t, --png, --json, --threads."""
    ap = argparse.ArgumentParser(description=doc.split("\n\n")[0])
    ap.add_argument("--data", type=Path, nargs="+", required=True)
    ap.add_argument("--model", type=Path, default=ROOT / "models" / "reference" / "model.onnx")
    ap.add_argument("--t", type=float, default=0.02, help="AP's threshold (default 0.02)")
    ap.add_argument("--png", type=Path, help=f"the crops, {columns} to a row")
    ap.add_argument("--json", type=Path)
    ap.add_argument("--threads", type=int, default=2)
    return ap


def main() -> None:
    args = study_parser(__doc__, 4).parse_args()
    torch.set_num_threads(args.threads)
    net = load_runner(args.model, threads=args.threads)
    rows, tiles = [], []
    for root in args.data:
        data = CocoCorners(root)
        merged = evaluate(RotationEnsemble(net, 4), data)
        views = [evaluate(RotationEnsemble(net, turns=(k,)), data) for k in range(4)]
        e_views = [relative_errors(v) for v in views]
        e_merged = relative_errors(merged)
        for i, k in failing_corners(merged, e_merged, args.t):
            row = {
                "data": str(root),
                "image": data.files[i].name,
                "corner": k,
                "merged": float(e_merged[i, k]),
                "views": [float(e[i, k]) for e in e_views],
                "view_scores": [float(v["score"][i, k]) for v in views],
            }
            rows.append(row)
            print(
                f"{root.name} {row['image']} corner {k}: merged {row['merged']:.3f}, views "
                + " ".join(f"{x:.3f}" for x in row["views"])
                + ", scores "
                + " ".join(f"{s:.2f}" for s in row["view_scores"])
            )
            if args.png:
                image = cv2.imread(str(data.files[i]), cv2.IMREAD_GRAYSCALE)
                tile, at = crop(image, merged["keypoints"][i, k, :2])
                cv2.circle(tile, at(merged["keypoints"][i, k, :2]), 8, (0, 255, 0), 2)
                for v, bgr in zip(views, VIEW_BGR, strict=True):
                    cv2.drawMarker(
                        tile, at(v["pred_uv"][i, k]), bgr, cv2.MARKER_TILTED_CROSS, 14, 1
                    )
                cv2.drawMarker(
                    tile, at(merged["pred_uv"][i, k]), (0, 0, 255), cv2.MARKER_CROSS, 20, 2
                )
                label = f"{root.name} {Path(row['image']).stem} c{k} {row['merged']:.3f}"
                cv2.putText(tile, label, (4, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 255, 255), 1)
                tiles.append(tile)
    split = sum(1 for r in rows if min(r["views"]) < args.t <= max(r["views"]))
    print(
        f"{len(rows)} corners off by {args.t} or more; some view placed {split} of them within it"
    )
    if args.png and tiles:
        write_png(args.png, contact_sheet(tiles, 4))
    if args.json:
        out = {"data": [str(d) for d in args.data], "t": args.t, "split": split, "corners": rows}
        args.json.write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
