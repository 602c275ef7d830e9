"""evaluate() and the COCO reader on hand-made data and a stand-in network."""

import json

import cv2
import numpy as np
import pytest

from models.grid import to_cells
from train.data import CocoCorners, DataError
from train.evaluate import evaluate, pooled
from train.metrics import pck_ap, reference_lengths

NAMES = ["top_left", "top_right", "bottom_right", "bottom_left"]


def _folder(tmp_path, annotations, n_images=3, names=NAMES, size=(64, 48)):
    (tmp_path / "images").mkdir(parents=True, exist_ok=True)
    images = []
    for i in range(n_images):
        cv2.imwrite(str(tmp_path / f"images/{i}.png"), np.zeros(size[::-1], np.uint8))
        images.append(
            {"id": i, "file_name": f"images/{i}.png", "width": size[0], "height": size[1]}
        )
    coco = {
        "images": images,
        "annotations": [
            {"id": j, "image_id": i, "category_id": 1, "keypoints": np.ravel(kp).tolist()}
            for j, (i, kp) in enumerate(annotations)
        ],
        "categories": [{"id": 1, "name": "unit", "keypoints": names}],
    }
    (tmp_path / "annotations.json").write_text(json.dumps(coco))
    return tmp_path


class Planted:
    """A stride-4 network that finds, for image i, the corners planted[i] (None: none)."""

    def __init__(self, planted, seen=None):
        self.planted = planted
        self.seen = 0
        self.visibility = seen  # per image, (4,) the head's value at each planted peak

    def eval(self):
        return self

    def __call__(self, images):
        b, _, h, w = images.shape
        heat = np.full((b, 4, h // 4, w // 4), 0.01, np.float32)
        off = np.zeros((b, 8, h // 4, w // 4), np.float32)
        vis = np.ones_like(heat) if self.visibility is not None else None
        for j in range(b):
            for k, uv in enumerate(self.planted[self.seen + j]):
                if uv is None:
                    continue
                xy = to_cells(np.asarray(uv[:2], float), 4)
                c = np.floor(xy + 0.5).astype(int)
                heat[j, k, c[1], c[0]] = uv[2] if len(uv) == 3 else 0.95  # (u, v[, score])
                off[j, 2 * k : 2 * k + 2, c[1], c[0]] = xy - c
                if vis is not None:
                    vis[j, k, c[1], c[0]] = self.visibility[self.seen + j][k]
        self.seen += b
        return {"heatmaps": heat, "offsets": off, "visibility": vis, "stride": 4}


KP0 = [[10, 10, 2], [50, 10, 2], [50, 38, 2], [10, 38, 2]]  # ref |BL - TR| = 48.3 px
KP1 = [[12, 8, 2], [52, 8, 1], [52, 36, 2], [12, 36, 2]]  # TR hidden under something


def test_evaluate_counts_misses_false_corners_and_false_positives(tmp_path):
    data = CocoCorners(_folder(tmp_path, [(0, KP0), (1, KP1)]))  # image 2: no unit
    planted = [
        [(10.2, 10.0), (50.0, 10.0), (50.0, 38.0), None],  # BL missed, TL off by 0.2 px
        [(12.0, 8.0), (52.0, 8.0), (52.0, 36.0), (12.0, 36.0)],  # the hidden TR "found"
        [(30.0, 20.0), None, None, None],  # a corner on an image without a unit
    ]
    r = evaluate(Planted(planted), data)
    assert r["n_images"] == 3 and r["n_scored_images"] == 2 and r["n_scored_corners"] == 7
    assert r["miss_rate"] == pytest.approx(1 / 7)
    assert r["false_corner_rate"] == pytest.approx(1.0)  # 1 hidden corner, found
    assert r["false_positive_rate"] == pytest.approx(1.0)  # 1 empty image, a corner found
    # 0.2 px is 0.0041 of 48.3: inside T = 0.005; image 0 fails AP for its missed BL.
    assert r["pckm"]["0.005"] == pytest.approx(6 / 7)
    assert r["ap"]["0.005"] == pytest.approx(0.5)
    assert r["per_corner_pck"]["0.005"] == [1.0, 1.0, 1.0, 0.5]
    assert r["median_error_px"] == pytest.approx(0.0, abs=1e-4)
    assert r["mean_error_px"] == pytest.approx(0.2 / 6, abs=1e-4)
    # Whatever the score, the top peaks: image 0's BL peak sits at the fill's argmax.
    assert r["top_peak"]["pckm"]["0.005"] == pytest.approx(6 / 7)


def test_the_top_peaks_count_a_corner_scored_under_the_threshold(tmp_path):
    data = CocoCorners(_folder(tmp_path, [(0, KP0)], n_images=1))
    planted = [[(10.0, 10.0), (50.0, 10.0), (50.0, 38.0), (10.0, 38.0, 0.6)]]  # BL weak
    r = evaluate(Planted(planted), data)
    assert r["miss_rate"] == pytest.approx(1 / 4)  # 0.6: not found
    assert r["pckm"]["0.005"] == pytest.approx(3 / 4)
    assert r["top_peak"]["pckm"]["0.005"] == 1.0  # but its peak is where BL is


def test_with_the_completion_a_corner_off_the_plates_parallelogram_is_completed(tmp_path):
    from functools import partial

    from inference.parallelogram import complete_corners
    from mixline.camera import Camera

    # KP0 is a rectangle; BR found 2 px low with the lowest score: 2 / 48.3 = 4.1 % off
    # a parallelogram, so BR is put back at TR + BL - TL = (50, 38).
    data = CocoCorners(_folder(tmp_path, [(0, KP0), (1, KP0)], n_images=2))
    planted = [
        [(10.0, 10.0), (50.0, 10.0), (50.0, 40.0, 0.85), (10.0, 38.0)],
        [(10.0, 10.0), (50.0, 10.0), (50.0, 38.4), (10.0, 38.0)],  # 0.8 %: left alone
    ]
    camera = Camera(64, 48, [[60.0, 0, 31.5], [0, 60.0, 23.5], [0, 0, 1]], np.zeros(5))
    plain = evaluate(Planted(planted), data)
    r = evaluate(Planted(planted), data, complete=partial(complete_corners, camera=camera))
    assert plain["images_completed"] == 0 and not plain["completed"].any()
    assert r["images_completed"] == 1
    assert r["completed"].tolist() == [[False, False, True, False], [False] * 4]
    np.testing.assert_allclose(r["pred_uv"][0, 2], [50.0, 38.0], atol=1e-6)
    np.testing.assert_allclose(r["pred_uv"][1], plain["pred_uv"][1])
    assert plain["ap"]["0.02"] == pytest.approx(0.5) and r["ap"]["0.02"] == 1.0
    assert pooled([r, plain])["images_completed"] == 1


def test_a_checkpoint_without_its_targets_width_is_refused_naming_it(tmp_path):
    import torch

    from models.corner_net import build_model
    from train.evaluate import TorchRunner

    path = tmp_path / "foreign.pt"
    config = {"model": {"name": "fast", "width": 8}}
    torch.save({"model": build_model("fast", width=8).state_dict(), "config": config}, path)
    with pytest.raises(ValueError, match=r"foreign\.pt: its config has no target\.sigma_cells"):
        TorchRunner.load(path)


def test_sets_pooled_count_every_image_once(tmp_path):
    # Set A: image 0 all four within 0.2 px; image 1 BL missed. Set B: image 0 TR 3 px
    # off (0.062 of 48.3 px), and an empty image where a corner is found.
    a = CocoCorners(_folder(tmp_path / "a", [(0, KP0), (1, KP0)], n_images=2))
    b = CocoCorners(_folder(tmp_path / "b", [(0, KP0)], n_images=2))
    near = [(10.2, 10.0), (50.0, 10.0), (50.0, 38.0), (10.0, 38.0)]
    missed = [(10.0, 10.0), (50.0, 10.0), (50.0, 38.0), None]
    off = [(10.0, 10.0), (53.0, 10.0), (50.0, 38.0), (10.0, 38.0)]
    ra = evaluate(Planted([near, missed]), a)
    rb = evaluate(Planted([off, [(30.0, 20.0), None, None, None]]), b)
    r = pooled([ra, rb])
    assert r["n_images"] == 4 and r["n_scored_images"] == 3 and r["n_scored_corners"] == 12
    # Within 1 %: 11 of 12 corners less the missed one and the one 3 px off.
    assert r["pckm"]["0.01"] == pytest.approx(10 / 12)
    assert r["ap"]["0.01"] == pytest.approx(1 / 3)
    assert r["ap"]["0.05"] == pytest.approx(1 / 3)  # 3 px is 0.062: only set A's first
    assert r["pckm"]["0.05"] == pytest.approx(10 / 12)
    assert r["miss_rate"] == pytest.approx(1 / 12)
    assert r["false_positive_rate"] == pytest.approx(1.0)  # the one empty image
    assert ra["false_positive_rate"] is None  # set A alone has no empty image
    with pytest.raises(DataError, match="no results"):
        pooled([])


def test_a_visibility_head_is_judged_on_the_corners_found_but_does_not_change_them(tmp_path):
    data = CocoCorners(_folder(tmp_path, [(0, KP0), (1, KP1)]))
    planted = [
        [(10.0, 10.0), (50.0, 10.0), (50.0, 38.0), (10.0, 38.0)],
        [(12.0, 8.0), (52.0, 8.0), (52.0, 36.0), (12.0, 36.0)],  # the hidden TR found
        [None] * 4,
    ]
    seen = [[0.9, 0.9, 0.3, 0.9], [0.9, 0.2, 0.9, 0.9], [1.0] * 4]  # BR of 0 wrongly hidden
    plain = evaluate(Planted(planted), data)
    r = evaluate(Planted(planted, seen), data)
    assert plain["visibility"] is None
    assert r["visibility"] == {
        "hidden_called": 1.0,
        "visible_called": pytest.approx(1 / 7),
        "n_hidden_found": 1,
        "n_visible_found": 7,
    }
    assert r["pckm"] == plain["pckm"] and r["miss_rate"] == plain["miss_rate"] == 0.0


def test_reference_length_falls_back_to_the_other_diagonal():
    kp = np.zeros((2, 4, 3))
    kp[:, :, 2] = 2
    kp[:, :, :2] = [[0, 0], [30, 0], [30, 40], [0, 40]]  # TL, TR, BR, BL
    kp[1, 1, 2] = 0  # image 1's TR is outside the image
    np.testing.assert_allclose(reference_lengths(kp), [50.0, 50.0])
    kp[1, 0, 2] = 0  # and its TL: neither diagonal
    assert np.isnan(reference_lengths(kp)[1])
    m = pck_ap(np.full((1, 4), np.nan), np.array([50.0]))
    assert m["pckm"]["0.01"] is None and m["n_scored_images"] == 0


def test_reader_orders_corners_by_name_and_moves_a_corner_origin(tmp_path):
    order = ["bottom_left", "top_left", "top_right", "bottom_right"]
    kp = [KP0[3], KP0[0], KP0[1], KP0[2]]  # written in that tool's order
    a = CocoCorners(_folder(tmp_path, [(0, kp)], n_images=1, names=order))
    np.testing.assert_allclose(a.keypoints[0], KP0)
    b = CocoCorners(tmp_path, pixel_origin="corner")
    np.testing.assert_allclose(b.keypoints[0, :, :2], np.array(KP0)[:, :2] - 0.5)
    assert a.image_size == (64, 48) and a.has_unit.tolist() == [True]


@pytest.mark.parametrize(
    "names, match",
    [(["a", "b", "c", "d"], "must be named"), (NAMES[:3], "must be named")],
)
def test_reader_refuses_other_keypoints(tmp_path, names, match):
    kp = KP0[: len(names)]
    with pytest.raises(DataError, match=match):
        CocoCorners(_folder(tmp_path, [(0, kp)], n_images=1, names=names))


def test_reader_refuses_broken_annotations(tmp_path):
    folder = _folder(tmp_path, [(0, KP0)], n_images=1)
    good = (folder / "annotations.json").read_bytes()
    (folder / "annotations.json").write_bytes(b"\xff\xfe" + good)  # not UTF-8
    with pytest.raises(DataError, match=r"cannot read .*annotations\.json"):
        CocoCorners(folder)
    coco = json.loads(good)
    coco["categories"][0]["keypoints"] = {n: i for i, n in enumerate(NAMES)}  # not a list
    (folder / "annotations.json").write_text(json.dumps(coco))
    with pytest.raises(DataError, match="must be named"):
        CocoCorners(folder)
    (folder / "annotations.json").write_bytes(good)
    coco = json.loads((folder / "annotations.json").read_text())
    coco["annotations"][0]["keypoints"] = [1, 2, 3]
    (folder / "annotations.json").write_text(json.dumps(coco))
    with pytest.raises(DataError, match="not COCO keypoints"):
        CocoCorners(folder)
    with pytest.raises(DataError, match="no images"):
        evaluate(Planted([]), CocoCorners(_folder(tmp_path / "e", [], n_images=0)))
