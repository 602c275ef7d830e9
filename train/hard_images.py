"""The hard images of labelled sets, to be drawn more often in training.

    python train/hard_images.py --data data/train data/train2 --out data/hard

A visible corner is hard when something over the plate lies within ``clearance_px`` of
it (``corner_clearance_px`` in mixline synth's annotations; sets without it, such as
real images, are judged on contrast alone) or when the plate meets a ground of its own
grey across one of its two edges (edge_contrast under ``contrast`` grey levels: a plate
over a guide rail as bright as itself). OUT/annotations.json is one COCO keypoints file
that names every image with a hard corner where it lies (paths relative to OUT), so
that training takes it as one more set: ``data.train=[..., {path: OUT, weight: W}]``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # run as a script

from mixline.fileio import ImageFileError, atomic_write_text, read_image
from mixline.progress import Progress
from train.data import DataError

#: Where edge_contrast samples, in pixels: the plate this far inside the corner (along
#: the bisector), the ground this far beyond an edge, this far along it.
INSIDE_PX, BEYOND_PX, ALONG_PX = 6.0, 5.0, 8.0


def _patch_mean(grey: np.ndarray, uv_px: np.ndarray, half: int = 2) -> float:
    """Mean of the (2 half + 1)^2 pixels centred on uv_px (2,) (pixel centres at integer
    coordinates), cut at the image's border; nan if nothing is left."""
    h, w = grey.shape
    u, v = np.floor(uv_px + 0.5).astype(int)
    patch = grey[max(v - half, 0) : min(v + half + 1, h), max(u - half, 0) : min(u + half + 1, w)]
    return float(patch.mean()) if patch.size else float("nan")


def _normal(d: np.ndarray) -> np.ndarray:
    """(2,) the direction d (2,) turned by 90 degrees."""
    return np.array([-d[1], d[0]])


def edge_contrast(grey: np.ndarray, uv_px: np.ndarray) -> np.ndarray:
    """(4,) per corner of a plate, the smaller of the two grey-level steps across its
    edges next to it: |plate - ground| with the plate INSIDE_PX inside the corner and the
    ground BEYOND_PX beyond each edge, ALONG_PX along it from the corner.

    grey: (H, W) the image in grey levels; uv_px: (4, 2) the four corners (TL, TR, BR,
    BL; the plate's outline in that order, either way round)."""
    uv = np.asarray(uv_px, float)
    out = np.empty(4)
    for k in range(4):
        p = uv[k]
        a = (uv[(k + 1) % 4] - p) / np.linalg.norm(uv[(k + 1) % 4] - p)
        b = (uv[(k + 3) % 4] - p) / np.linalg.norm(uv[(k + 3) % 4] - p)
        side = np.sign(a[0] * b[1] - a[1] * b[0])  # which side of each edge is outside
        bisector = (a + b) / np.linalg.norm(a + b)
        plate = _patch_mean(grey, p + INSIDE_PX * bisector)
        ground_a = _patch_mean(grey, p + ALONG_PX * a - BEYOND_PX * side * _normal(a))
        ground_b = _patch_mean(grey, p + ALONG_PX * b + BEYOND_PX * side * _normal(b))
        out[k] = min(abs(plate - ground_a), abs(plate - ground_b))
    return out


def hard_corners(
    grey: np.ndarray,
    keypoints: np.ndarray,
    clearance_px: list | None,
    max_clearance_px: float = 16.0,
    min_contrast: float = 10.0,
) -> np.ndarray:
    """(4,) bool: the visible corners (keypoints (4, 3) u, v, COCO visibility) with an
    occluder within max_clearance_px (clearance_px: the annotation's four values, None
    for nothing near or unknown) or an edge_contrast under min_contrast grey levels."""
    kp = np.asarray(keypoints, float)
    visible = kp[:, 2] == 2
    hard = np.zeros(4, bool)
    if clearance_px is not None:
        near = np.array([c is not None and c < max_clearance_px for c in clearance_px])
        hard |= near
    if kp[:, 2].min() > 0:  # the outline's four corners are all in the image
        hard |= edge_contrast(grey, kp[:, :2]) < min_contrast
    return hard & visible


def hard_subset(
    roots: list[Path | str],
    out: Path | str,
    max_clearance_px: float = 16.0,
    min_contrast: float = 10.0,
    progress: bool = True,
) -> dict:
    """Write OUT/annotations.json naming the images of ``roots`` with a hard corner
    (hard_corners). Returns {"images", "hard", per set {"data", "images", "hard"}}.
    DataError for a set that cannot be read (nothing is written then)."""
    out = Path(out)
    images, annotations, sets, categories = [], [], [], None
    for root in map(Path, roots):
        try:
            coco = json.loads((root / "annotations.json").read_text())
            units = {a["image_id"]: a for a in coco["annotations"]}
            if categories is not None and coco["categories"] != categories:
                raise DataError(f"{root}: another category than the sets before it")
            categories = coco["categories"]
        except (OSError, json.JSONDecodeError, KeyError, TypeError) as exc:
            raise DataError(f"{root}: not a labelled set ({type(exc).__name__}: {exc})") from None
        n_hard = 0
        bar = (
            Progress(len(coco["images"]), f"hard {root.name}", unit="images") if progress else None
        )
        for im in coco["images"]:
            unit = units.get(im["id"])
            if bar:
                bar.update()
            if unit is None:
                continue
            path = root / im["file_name"]
            try:
                grey = read_image(path, grey=True)
            except (ImageFileError, OSError) as exc:
                raise DataError(str(exc)) from None
            kp = np.asarray(unit["keypoints"], float).reshape(4, 3)
            if not hard_corners(
                grey.astype(float),
                kp,
                unit.get("corner_clearance_px"),
                max_clearance_px,
                min_contrast,
            ).any():
                continue
            n_hard += 1
            new_id = len(images) + 1
            name = Path(os.path.relpath(path.resolve(), out.resolve())).as_posix()
            images.append(dict(im, id=new_id, file_name=name))
            annotations.append(dict(unit, id=new_id, image_id=new_id))
        if bar:
            bar.close()
        sets.append({"data": str(root), "images": len(coco["images"]), "hard": n_hard})
    coco_out = {
        "info": {"description": f"hard images of {', '.join(s['data'] for s in sets)}"},
        "images": images,
        "annotations": annotations,
        "categories": categories or [],
    }
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "annotations.json", json.dumps(coco_out))
    return {"images": sum(s["images"] for s in sets), "hard": len(images), "sets": sets}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", nargs="+", required=True, metavar="DIR", help="labelled sets")
    parser.add_argument("--out", required=True, type=Path, help="folder for annotations.json")
    parser.add_argument("--clearance-px", type=float, default=16.0)
    parser.add_argument("--contrast", type=float, default=10.0, help="grey levels")
    args = parser.parse_args(argv)
    try:
        summary = hard_subset(args.data, args.out, args.clearance_px, args.contrast)
    except DataError as exc:
        print(f"hard_images: error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
