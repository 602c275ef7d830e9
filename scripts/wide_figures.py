"""The wide belt's pictures in docs/wide/: one rendered unit under both guidance cameras
of configs/cell_wide.yaml (cameras.jpg) and their merged top view at the belt and at the
unit's top plate (topview.jpg, with `mixline topview`'s JSON beside it).

    .venv/bin/python scripts/wide_figures.py [--seed 1] [--unit 3] [--out docs/wide]

The images are rendered at the cameras' full resolution, as `mixline seam-eval` renders
them; the cameras' images are shown at half size, the top views at 3 mm a pixel.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from data_synth.config import SynthSetup  # noqa: E402
from data_synth.scene import Synthesizer  # noqa: E402
from inference.multiview import SEAM_RENDER  # noqa: E402
from mixline.cell import Cell  # noqa: E402
from mixline.cli import main as mixline  # noqa: E402
from mixline.config import CONFIG_DIR  # noqa: E402
from mixline.fileio import atomic_write_bytes, atomic_write_text  # noqa: E402

WIDE = CONFIG_DIR / "cell_wide.yaml"


def _labelled(image: np.ndarray, text: str) -> np.ndarray:
    """A BGR copy of ``image`` with ``text`` in its top-left corner."""
    out = image if image.ndim == 3 else cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    out = out.copy()
    scale = max(0.6, out.shape[1] / 1600)
    cv2.putText(out, text, (12, int(40 * scale)), cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 200, 255), 2)
    return out


def _side_by_side(images: list[np.ndarray], gap_px: int = 16) -> np.ndarray:
    """Images (BGR) next to each other, top-aligned, on black."""
    h = max(im.shape[0] for im in images)
    w = sum(im.shape[1] for im in images) + gap_px * (len(images) - 1)
    out = np.zeros((h, w, 3), np.uint8)
    x = 0
    for im in images:
        out[: im.shape[0], x : x + im.shape[1]] = im
        x += im.shape[1] + gap_px
    return out


def _write_jpeg(path: Path, image: np.ndarray, shrink: int = 1) -> None:
    size = (image.shape[1] // shrink, image.shape[0] // shrink)
    small = cv2.resize(image, size, interpolation=cv2.INTER_AREA)
    ok, buf = cv2.imencode(".jpg", small, [cv2.IMWRITE_JPEG_QUALITY, 85])
    if not ok:
        raise RuntimeError(f"could not encode {path}")
    atomic_write_bytes(path, buf.tobytes())


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--unit", type=int, default=3, help="the unit's index in that seed")
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "wide")
    args = parser.parse_args(argv)
    cell = Cell.load(WIDE)
    synth = Synthesizer(SynthSetup(overrides=[f"cell={WIDE}", *SEAM_RENDER]), args.seed)
    try:
        sample = synth.sample(args.unit)
        rendered = synth.render_views(sample)
    finally:
        synth.close()
    args.out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        images, shown = [], []
        for view, (image, _) in zip(cell.views, rendered, strict=True):
            path = Path(tmp) / f"{view.name}.png"
            cv2.imwrite(str(path), image)
            images += ["--image", f"{view.name}={path}"]
            shown.append(_labelled(image, view.name))
        _write_jpeg(args.out / "cameras.jpg", _side_by_side(shown), shrink=2)
        tops = []
        for name, plane in (("belt", []), ("plate", ["--product", sample.product.name])):
            top = Path(tmp) / f"top_{name}.png"
            text = io.StringIO()
            with contextlib.redirect_stdout(text):
                rc = mixline(["--cell", str(WIDE), "topview", *images, "--out", str(top),
                              "--mm-per-px", "3", *plane])  # fmt: skip
            if rc != 0:
                return rc
            atomic_write_text(args.out / f"topview_{name}.json", text.getvalue())
            label = "belt (z = 0)" if name == "belt" else f"top plate ({sample.product.name})"
            tops.append(_labelled(cv2.imread(str(top)), label))
        _write_jpeg(args.out / "topview.jpg", _side_by_side(tops))
    print(f"{sample.product.name}, unit {args.unit} of seed {args.seed}: written to {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
