"""COCO-keypoints datasets of guidance images (synthetic from `mixline synth`, or real
ones labelled in a common tool and exported as COCO keypoints), mixed by weight.

Images must be at the guidance camera's working resolution (synth.yaml camera.scale);
keypoints are category 1's four corners TL, TR, BR, BL as [u, v, visibility] x 4.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset, WeightedRandomSampler


class DataError(ValueError):
    """A dataset that cannot be read: missing files, not COCO keypoints of four corners."""


class CocoCorners(Dataset):
    """One COCO keypoints folder: DIR/annotations.json and the images it names.

    Item: (image (1, H, W) float32 in [0, 1], keypoints (4, 3) float32). Images without
    an annotation (no unit) have all-zero keypoints.
    """

    def __init__(self, root: Path | str) -> None:
        self.root = Path(root)
        path = self.root / "annotations.json"
        try:
            coco = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise DataError(f"cannot read {path}: {exc}") from None
        try:
            names = coco["categories"][0]["keypoints"]
            images = coco["images"]
            annotations = coco["annotations"]
        except (KeyError, IndexError, TypeError):
            raise DataError(
                f"{path} is not COCO keypoints (categories, images, annotations)"
            ) from None
        if len(names) != 4:
            raise DataError(f"{path}: expected 4 keypoints (TL, TR, BR, BL), got {names}")
        by_image = {}
        for ann in annotations:
            if ann["image_id"] in by_image:
                raise DataError(f"{path}: image {ann['image_id']} has more than one unit")
            by_image[ann["image_id"]] = np.asarray(ann["keypoints"], np.float32).reshape(4, 3)
        self.files = [self.root / im["file_name"] for im in images]
        self.keypoints = (
            np.stack([by_image.get(im["id"], np.zeros((4, 3), np.float32)) for im in images])
            if images
            else np.zeros((0, 4, 3), np.float32)
        )
        self.products = {ann["image_id"]: ann.get("product") for ann in annotations}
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
