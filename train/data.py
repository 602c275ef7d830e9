"""COCO-keypoints datasets of guidance images (synthetic from `mixline synth`, or real
ones labelled in a common tool and exported as COCO keypoints), mixed by weight.

Images must be at the guidance camera's working resolution (synth.yaml camera.scale);
keypoints are the unit category's four corners, [u, v, visibility] x 4, named
top_left, top_right, bottom_right, bottom_left (cell.md's physical corners) in any
order: they are put in the order TL, TR, BR, BL by name.

Pixels: mixline uses OpenCV's convention, (0, 0) at the centre of the top-left pixel.
Many labelling tools (CVAT, Label Studio) put (0, 0) at that pixel's top-left corner:
read such exports with pixel_origin="corner" (0.5 px is subtracted), or every label
is off by half a pixel on each axis.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Literal

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset, WeightedRandomSampler

from mixline.config import KEYPOINTS


class DataError(ValueError):
    """A dataset that cannot be read: missing files, not COCO keypoints of four corners."""


class CocoCorners(Dataset):
    """One COCO keypoints folder: DIR/annotations.json and the images it names.

    Item: (image (1, H, W) float32 in [0, 1], keypoints (4, 3) float32). Images without
    an annotation (no unit) have all-zero keypoints.
    """

    def __init__(
        self, root: Path | str, pixel_origin: Literal["centre", "corner"] = "centre"
    ) -> None:
        self.root = Path(root)
        path = self.root / "annotations.json"
        try:
            coco = json.loads(path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise DataError(f"cannot read {path}: {exc}") from None
        try:
            self._read(coco, path, pixel_origin)
        except (KeyError, IndexError, TypeError, ValueError) as exc:
            if isinstance(exc, DataError):
                raise
            raise DataError(
                f"{path} is not COCO keypoints of the four corners ({type(exc).__name__}: {exc})"
            ) from None

    def _read(self, coco: dict, path: Path, pixel_origin: str) -> None:
        if pixel_origin not in ("centre", "corner"):
            raise DataError(f"pixel_origin must be 'centre' or 'corner', got {pixel_origin!r}")
        if len(coco["categories"]) != 1:
            raise DataError(
                f"{path}: expected one category (the unit), got {len(coco['categories'])}"
            )
        category = coco["categories"][0]
        names = category["keypoints"]
        if not isinstance(names, list) or sorted(names) != sorted(KEYPOINTS):
            raise DataError(
                f"{path}: the keypoints must be named {KEYPOINTS} (any order), got {names}"
            )
        order = [names.index(n) for n in KEYPOINTS]  # columns in TL, TR, BR, BL order
        shift = np.array([0.5, 0.5, 0.0], np.float32) if pixel_origin == "corner" else 0.0
        by_image = {}
        for ann in coco["annotations"]:
            if ann["category_id"] != category["id"]:
                raise DataError(f"{path}: annotation {ann.get('id')} has another category")
            if ann["image_id"] in by_image:
                raise DataError(f"{path}: image {ann['image_id']} has more than one unit")
            kp = np.asarray(ann["keypoints"], np.float32).reshape(4, 3)[order]
            by_image[ann["image_id"]] = np.where(kp[:, 2:] > 0, kp - shift, kp)
        images = coco["images"]
        self.files = [self.root / im["file_name"] for im in images]
        self.keypoints = (
            np.stack([by_image.get(im["id"], np.zeros((4, 3), np.float32)) for im in images])
            if images
            else np.zeros((0, 4, 3), np.float32)
        )
        #: (N,) whether image i has a unit annotation (its corners may all lie outside).
        self.has_unit = np.array([im["id"] in by_image for im in images], bool)
        #: (width, height) of the images, if they all have one size, else None.
        sizes = {(int(im["width"]), int(im["height"])) for im in images}
        self.image_size = sizes.pop() if len(sizes) == 1 else None
        if len(sizes) > 0:
            raise DataError(
                f"{path}: images of several sizes; all must be at the working resolution"
            )
        self.products = {ann["image_id"]: ann.get("product") for ann in coco["annotations"]}
        self.image_ids = [im["id"] for im in images]

    def __len__(self) -> int:
        return len(self.files)

    def __getitem__(self, i: int) -> tuple[torch.Tensor, torch.Tensor]:
        image = cv2.imread(str(self.files[i]), cv2.IMREAD_GRAYSCALE)
        if image is None:
            raise DataError(f"cannot read image {self.files[i]}")
        return (
            torch.from_numpy(image).float().div_(255.0)[None],
            torch.from_numpy(self.keypoints[i]),
        )


def collate(batch: list) -> tuple[torch.Tensor, torch.Tensor]:
    """Stack images, zero-padding each to the largest (right and bottom: labels stay)."""
    h = max(im.shape[-2] for im, _ in batch)
    w = max(im.shape[-1] for im, _ in batch)
    images = torch.zeros(len(batch), 1, h, w)
    for i, (im, _) in enumerate(batch):
        images[i, :, : im.shape[-2], : im.shape[-1]] = im
    return images, torch.stack([kp for _, kp in batch])


def mixed_sampler(
    sizes: list[int], weights: list[float], n_samples: int, generator: torch.Generator
) -> WeightedRandomSampler:
    """Draws over datasets concatenated in order, dataset d with probability weights[d]
    (normalised), uniformly within it, n_samples per epoch, with replacement."""
    if len(sizes) != len(weights) or any(w < 0 for w in weights) or sum(weights) <= 0:
        raise DataError(f"need one non-negative weight per dataset, got {weights}")
    per_item = torch.cat(
        [torch.full((n,), w / (n * sum(weights))) for n, w in zip(sizes, weights, strict=True)]
    )
    return WeightedRandomSampler(per_item, n_samples, replacement=True, generator=generator)
