"""The hard images of a labelled set (train.hard_images), on hand-drawn plates."""

import json

import cv2
import numpy as np
import pytest

from train.data import CocoCorners, DataError
from train.hard_images import edge_contrast, hard_corners, hard_subset

# A plate of grey 200 on a ground of 50, its corners TL, TR, BR, BL at pixel centres.
CORNERS = np.array([[16.0, 16.0], [48.0, 16.0], [48.0, 48.0], [16.0, 48.0]])


def plate(rail: bool = False) -> np.ndarray:
    grey = np.full((64, 64), 50.0)
    grey[16:49, 16:49] = 200.0
    if rail:  # a band as bright as the plate along its top edge
        grey[:16, :] = 200.0
    return grey


def test_edge_contrast_is_the_smaller_step_across_the_two_edges():
    assert edge_contrast(plate(), CORNERS).tolist() == [150.0, 150.0, 150.0, 150.0]
    # The rail lies beyond the top edge: TL and TR see no step there; the outline the
    # other way round gives the same.
    assert edge_contrast(plate(rail=True), CORNERS).tolist() == [0.0, 0.0, 150.0, 150.0]
    assert edge_contrast(plate(rail=True), CORNERS[::-1]).tolist() == [150.0, 150.0, 0.0, 0.0]


def test_hard_corners_are_visible_ones_near_an_occluder_or_without_contrast():
    kp = np.column_stack([CORNERS, [2, 2, 2, 1]])
    assert hard_corners(plate(), kp, [None, None, None, None]).tolist() == [False] * 4
    assert hard_corners(plate(), kp, [None, 15.9, 16.0, 2.0]).tolist() == [
        False,
        True,  # 15.9 px from an occluder
        False,  # 16 px is clear
        False,  # hidden: never hard
    ]
    assert hard_corners(plate(rail=True), kp, None).tolist() == [True, True, False, False]


def write_set(root, rails):
    (root / "images").mkdir(parents=True)
    images, annotations = [], []
    for i, rail in enumerate(rails, start=1):
        cv2.imwrite(str(root / "images" / f"{i}.png"), plate(rail).astype(np.uint8))
        images.append({"id": i, "file_name": f"images/{i}.png", "width": 64, "height": 64})
        kp = np.column_stack([CORNERS, [2, 2, 2, 2]]).ravel().tolist()
        annotations.append(
            {"id": i, "image_id": i, "category_id": 1, "keypoints": kp, "num_keypoints": 4}
        )
    images.append({"id": 99, "file_name": "images/1.png", "width": 64, "height": 64})  # no unit
    category = {
        "id": 1,
        "name": "unit",
        "keypoints": ["top_left", "top_right", "bottom_right", "bottom_left"],
    }
    coco = {"images": images, "annotations": annotations, "categories": [category]}
    (root / "annotations.json").write_text(json.dumps(coco))


def test_hard_subset_names_the_hard_images_where_they_lie(tmp_path):
    write_set(tmp_path / "a", [False, True, False])
    write_set(tmp_path / "b", [True])
    summary = hard_subset([tmp_path / "a", tmp_path / "b"], tmp_path / "hard", progress=False)
    assert summary["hard"] == 2 and summary["images"] == 6
    assert [s["hard"] for s in summary["sets"]] == [1, 1]
    coco = json.loads((tmp_path / "hard" / "annotations.json").read_text())
    assert [im["file_name"] for im in coco["images"]] == ["../a/images/2.png", "../b/images/1.png"]
    ds = CocoCorners(tmp_path / "hard")  # a set training reads like any other
    assert len(ds) == 2 and np.allclose(ds[0][1][:, :2].numpy(), CORNERS)
    with pytest.raises(DataError, match="not a labelled set"):
        hard_subset([tmp_path / "none"], tmp_path / "hard2", progress=False)
    assert not (tmp_path / "hard2").exists()
