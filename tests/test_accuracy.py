"""The locate pipeline's accuracy on a labelled folder (inference.accuracy)."""

import json
import shutil

import cv2
import numpy as np
import pytest
from plate_image import render_plate
from test_locator import PeaksAt

from inference.accuracy import AccuracyError, locate_accuracy, pool_reports, pooled_accuracy
from inference.locator import Locator
from mixline import se3
from mixline.camera import scaled_camera
from mixline.cell import Cell, T_belt_object_on_belt
from mixline.cli import main
from mixline.config import load_catalogue
from mixline.fileio import json_safe

CELL = Cell.load()
CATALOGUE = load_catalogue()
LARGE = CATALOGUE.get("large-955")
WORK = scaled_camera(CELL.guidance, 0.25)
T_ETH_BELT = se3.compose(se3.invert(CELL.T_base_eth), CELL.T_base_belt)


class Scripted(PeaksAt):
    """Peaks at the next image's corners, one image per call."""

    def __init__(self, per_image):
        super().__init__(None)
        self.per_image = list(per_image)

    def __call__(self, x):
        self.uv_px = self.per_image.pop(0)
        return super().__call__(x)


def _folder(tmp_path, units, seed=None):
    """A COCO folder: one image per entry of units, (T_eth_object, hidden corner) or None;
    with a seed, the info mixline synth writes (that seed, a fixed config fingerprint)."""
    (tmp_path / "images").mkdir(parents=True)
    images, annotations = [], []
    size = (WORK.width_px, WORK.height_px)
    for i, unit in enumerate(units):
        name = f"images/{i:06d}.png"
        image = np.full(size[::-1], 0.25, np.float32)
        if unit is not None:
            T, hidden = unit
            image = render_plate(LARGE, T, WORK.K, WORK.dist, size)
            uv = WORK.project(se3.transform_points(T, LARGE.top_plate_corners_mm))
            vis = [1 if k == hidden else 2 for k in range(4)]
            annotations.append(
                {
                    "id": i,
                    "image_id": i,
                    "category_id": 1,
                    "product": LARGE.name,
                    "keypoints": [x for k in range(4) for x in (*uv[k], vis[k])],
                    "T_eth_object": T.tolist(),
                }
            )
        cv2.imwrite(str(tmp_path / name), (image * 255).round().astype(np.uint8))
        images.append({"id": i, "file_name": name, "width": size[0], "height": size[1]})
    coco = {"images": images, "annotations": annotations, "categories": [{"id": 1}]}
    if seed is not None:
        coco["info"] = {"seed": seed, "config_fingerprint": "5a713b043834d6c0"}
    (tmp_path / "annotations.json").write_text(json.dumps(coco))
    return tmp_path


def test_poses_are_scored_against_the_truth_by_group(tmp_path):
    T = se3.compose(T_ETH_BELT, T_belt_object_on_belt(LARGE, np.array([20.0, -20.0]), 0.5))
    root = _folder(tmp_path, [(T, None), (T, 2), None])
    uv = WORK.project(se3.transform_points(T, LARGE.top_plate_corners_mm))
    off = np.array([[0.5, -0.4], [-0.5, 0.3], [0.4, 0.5], [-0.3, -0.5]])
    hidden = [uv[0] + off[0], uv[1] + off[1], None, uv[3] + off[3]]
    net = Scripted([uv + off, hidden, [None] * 4])
    out = locate_accuracy(Locator(CELL, net), root, CATALOGUE, progress=False)
    assert out["n_images"] == 3 and net.per_image == []
    full, part = out["all_corners"], out["hidden_corner"]
    assert full["n"] == 1 and full["located"] == 1.0 and full["methods_used"] == {"edges": 1}
    assert full["position_mm"]["median"] < 0.3 and full["angle_deg"]["median"] < 0.02
    assert full["by_method"]["pnp"]["position_mm"]["median"] > 1.0  # the corners alone
    assert part["n"] == 1 and part["located"] == 1.0 and "pnp" not in part["by_method"]
    assert part["position_mm"]["median"] < 0.5
    assert out["no_unit"] == {"n": 1, "located": 0}


def test_a_folder_without_poses_or_with_unknown_types_is_refused(tmp_path):
    locator = Locator(CELL, PeaksAt([None] * 4))
    with pytest.raises(AccuracyError, match="not a labelled set"):
        locate_accuracy(locator, tmp_path, CATALOGUE, progress=False)
    T = se3.compose(T_ETH_BELT, T_belt_object_on_belt(LARGE, np.array([20.0, -20.0]), 0.5))
    root = _folder(tmp_path / "set", [(T, None)])
    coco = json.loads((root / "annotations.json").read_text())
    coco["annotations"][0]["product"] = "huge-2000"
    (root / "annotations.json").write_text(json.dumps(coco))
    with pytest.raises(AccuracyError, match="'huge-2000', not in the catalogue"):
        locate_accuracy(locator, root, CATALOGUE, progress=False)
    del coco["annotations"][0]["T_eth_object"]
    (root / "annotations.json").write_text(json.dumps(coco))
    with pytest.raises(AccuracyError, match="has no T_eth_object"):
        locate_accuracy(locator, root, CATALOGUE, progress=False)
    coco["annotations"][0]["T_eth_object"] = T.tolist()
    coco["annotations"][0]["product"] = LARGE.name
    (root / "annotations.json").write_text(json.dumps(coco))
    (root / coco["images"][0]["file_name"]).unlink()
    with pytest.raises(AccuracyError, match=r"000000.png: no such image \(1 of 1 missing\)"):
        locate_accuracy(locator, root, CATALOGUE, progress=False)


def test_sets_are_reported_each_and_pooled(tmp_path):
    """Two sets of one unit each (and an empty image in the second): each set's figures
    are its own unit's, the pooled ones are over both: n adds up, the worst is the
    worse set's, the median of two the mean of the two."""
    T = se3.compose(T_ETH_BELT, T_belt_object_on_belt(LARGE, np.array([20.0, -20.0]), 0.5))
    a = _folder(tmp_path / "a", [(T, None)])
    b = _folder(tmp_path / "b", [(T, None), None])
    uv = WORK.project(se3.transform_points(T, LARGE.top_plate_corners_mm))
    off = np.array([[0.5, -0.4], [-0.5, 0.3], [0.4, 0.5], [-0.3, -0.5]])
    net = Scripted([uv, uv + off, [None] * 4])
    out = pooled_accuracy(Locator(CELL, net), [a, b], CATALOGUE, progress=False)
    assert net.per_image == [] and [s["data"] for s in out["sets"]] == [str(a), str(b)]
    one, two = (s["all_corners"]["position_mm"]["max"] for s in out["sets"])
    assert one != two
    pooled = out["pooled"]
    assert pooled["data"] == [str(a), str(b)] and pooled["n_images"] == 3
    assert pooled["all_corners"]["n"] == 2 and pooled["all_corners"]["located"] == 1.0
    assert pooled["all_corners"]["position_mm"]["max"] == max(one, two)
    assert pooled["all_corners"]["position_mm"]["median"] == pytest.approx((one + two) / 2)
    assert pooled["hidden_corner"]["n"] == 0 and pooled["hidden_corner"]["located"] is None
    assert pooled["no_unit"] == {"n": 1, "located": 0}
    assert out["sets"][0]["no_unit"] == {"n": 0, "located": 0}


def test_the_cli_takes_several_folders(capsys, tmp_path):
    """mixline locate-eval --data A B: each set and the two pooled, with the bundled
    model; a folder that is not a set is a one-line error."""
    T = se3.compose(T_ETH_BELT, T_belt_object_on_belt(LARGE, np.array([20.0, -20.0]), 0.5))
    a = _folder(tmp_path / "a", [(T, None)])
    b = _folder(tmp_path / "b", [None])
    out_json = tmp_path / "out.json"
    code = main(["locate-eval", "--data", str(a), str(b), "--json", str(out_json)])
    _, err = capsys.readouterr()
    assert code == 0, err
    out = json.loads(out_json.read_text())
    assert [s["data"] for s in out["sets"]] == [str(a), str(b)]
    assert out["pooled"]["n_images"] == 2 and out["pooled"]["all_corners"]["n"] == 1
    assert out["pooled"]["no_unit"]["n"] == 1 and out["sets"][1]["all_corners"]["n"] == 0
    assert out["views"] == 1  # locate.yaml's
    # Four views from the command line: the unit is still placed, and the JSON says so.
    code = main(["locate-eval", "--data", str(a), "--views", "4", "--json", str(out_json)])
    _, err = capsys.readouterr()
    assert code == 0, err
    four = json.loads(out_json.read_text())
    assert four["views"] == 4 and four["all_corners"]["located"] == 1.0
    # Every folder is checked before any is located: one line, no progress bar before it.
    wrong = _folder(tmp_path / "wrong", [(T, None)])
    coco = json.loads((wrong / "annotations.json").read_text())
    coco["annotations"][0]["product"] = "huge-2000"
    (wrong / "annotations.json").write_text(json.dumps(coco))
    for second, words in (
        (tmp_path / "none", "not a labelled set"),
        (wrong, "'huge-2000', not in the catalogue"),
        (a, "given twice"),
    ):
        code = main(["locate-eval", "--data", str(a), str(second)])
        _, err = capsys.readouterr()
        assert code == 2 and len(err.strip().splitlines()) == 1 and words in err, err


def _without_times(report):
    """A report less its timings (which differ from run to run), through JSON as the
    CLI writes it."""
    report = json.loads(json.dumps(json_safe(report)))
    for part in [report, *report.get("sets", []), report.get("pooled", {})]:
        part.pop("ms_per_image", None)
        part.get("rows", {}).pop("ms", None)
    return report


PRINTS = {"model_sha256": "0123456789abcdef", "config_sha256": "fedcba9876543210"}


def test_reports_kept_with_their_rows_pool_as_one_run_over_all_their_sets(tmp_path):
    """Three sets located in one run, and located apart (one, then two) and pooled from
    their reports: the same figures, set by set and pooled, to the last digit kept."""
    T = se3.compose(T_ETH_BELT, T_belt_object_on_belt(LARGE, np.array([20.0, -20.0]), 0.5))
    T2 = se3.compose(T_ETH_BELT, T_belt_object_on_belt(LARGE, np.array([-60.0, 30.0]), 2.0))
    a = _folder(tmp_path / "a", [(T, None)])
    b = _folder(tmp_path / "b", [(T2, None), None])
    c = _folder(tmp_path / "c", [(T, 2), (T2, None)])
    uv, uv2 = (WORK.project(se3.transform_points(t, LARGE.top_plate_corners_mm)) for t in (T, T2))
    off = np.array([[0.5, -0.4], [-0.5, 0.3], [0.4, 0.5], [-0.3, -0.5]])
    peaks = {
        "a": [uv + off],
        "b": [uv2 - off, [None] * 4],
        "c": [[uv[0] + off[0], uv[1], None, uv[3] - off[3]], uv2 + 0.5 * off],
    }

    def locator(*names):
        return Locator(CELL, Scripted([p for n in names for p in peaks[n]]))

    one_run = pooled_accuracy(locator("a", "b", "c"), [a, b, c], CATALOGUE, progress=False)
    first = {**PRINTS, **locate_accuracy(locator("a"), a, CATALOGUE, progress=False, rows=True)}
    rest = {
        **PRINTS,
        **pooled_accuracy(locator("b", "c"), [b, c], CATALOGUE, progress=False, rows=True),
    }
    assert "rows" not in one_run["sets"][0] and len(first["rows"]["all_corners"]) == 1
    reports = [("first.json", json.loads(json.dumps(first))), ("rest.json", rest)]
    pooled = pool_reports(reports)
    kept = json.loads(json.dumps(pooled["sets"][2]["rows"]))
    assert kept == json.loads(json.dumps(rest["sets"][1]["rows"]))
    expected = _without_times(one_run)
    got = _without_times(pooled)
    for s in got["sets"]:
        s.pop("rows")
    assert got["sets"] == expected["sets"] and got["pooled"] == expected["pooled"]
    assert pooled["pooled"]["all_corners"]["n"] == 3 and pooled["pooled"]["hidden_corner"]["n"] == 1
    assert {k: pooled[k] for k in PRINTS} == PRINTS
    # The pooled report pools again, with a fourth set: its sets are all there, in order.
    d = _folder(tmp_path / "d", [None])
    fourth = {
        **PRINTS,
        **locate_accuracy(
            Locator(CELL, Scripted([[None] * 4])), d, CATALOGUE, progress=False, rows=True
        ),
    }
    again = pool_reports([("pooled.json", pooled), ("fourth.json", fourth)])
    assert [s["data"] for s in again["sets"]] == [str(a), str(b), str(c), str(d)]
    assert again["pooled"]["n_images"] == 6 and again["pooled"]["no_unit"] == {"n": 2, "located": 0}
    # The time per image pooled: the median over every image of every report.
    times = [t for r in (first, rest["sets"][0], rest["sets"][1]) for t in r["rows"]["ms"]]
    assert pooled["pooled"]["ms_per_image"] == pytest.approx(float(np.median(times)))


def test_reports_that_cannot_pool_are_refused_with_the_reason(tmp_path):
    T = se3.compose(T_ETH_BELT, T_belt_object_on_belt(LARGE, np.array([20.0, -20.0]), 0.5))
    a = _folder(tmp_path / "a", [(T, None)])
    b = _folder(tmp_path / "b", [(T, None)])
    c = _folder(tmp_path / "c", [(T, None)], seed=9)
    uv = WORK.project(se3.transform_points(T, LARGE.top_plate_corners_mm))

    def report(root, rows=True, **prints):
        out = locate_accuracy(
            Locator(CELL, Scripted([uv])), root, CATALOGUE, progress=False, rows=rows
        )
        return {**PRINTS, **prints, **out}

    ra, rb = report(a), report(b)
    with pytest.raises(
        AccuracyError, match=r"b.json: .*b has no rows; run locate-eval on it again with --rows"
    ):
        pool_reports([("a.json", ra), ("b.json", report(b, rows=False))])
    with pytest.raises(AccuracyError, match=r"b.json: model_sha256 1111111111111111, but a.json"):
        pool_reports([("a.json", ra), ("b.json", report(b, model_sha256="1" * 16))])
    with pytest.raises(AccuracyError, match=r"b.json: config_sha256"):
        pool_reports([("a.json", ra), ("b.json", report(b, config_sha256="2" * 16))])
    with pytest.raises(AccuracyError, match=r"in a.json and in again.json \(its units would count"):
        pool_reports([("a.json", ra), ("b.json", rb), ("again.json", ra)])
    # The same set rendered again under another folder: the same seed and config.
    shutil.copytree(c, tmp_path / "c-again")
    rc, rc2 = report(c), report(tmp_path / "c-again")
    assert rc["synth"] == {"seed": 9, "config_fingerprint": "5a713b043834d6c0"}
    with pytest.raises(AccuracyError, match=r"c-again: in c.json and in c2.json \(seed 9, its"):
        pool_reports([("c.json", rc), ("c2.json", rc2)])
    pool_reports([("c.json", rc), ("b.json", rb)])  # another set: no refusal
    with pytest.raises(AccuracyError, match=r"x.json: not a locate-eval report"):
        pool_reports([("x.json", {"n_images": 3})])
    with pytest.raises(AccuracyError, match="no reports"):
        pool_reports([])


def test_the_cli_pools_reports_written_apart(capsys, tmp_path):
    """locate-eval --rows --json on each set, then --pool: each report's figures as its
    set's, and the bundled model's digest carried through; --pool with a network of its
    own, or a report without rows, is a one-line error."""
    T = se3.compose(T_ETH_BELT, T_belt_object_on_belt(LARGE, np.array([20.0, -20.0]), 0.5))
    a = _folder(tmp_path / "a", [(T, None)])
    b = _folder(tmp_path / "b", [(T, 1), None])
    paths = {k: tmp_path / f"{k}.json" for k in ("a", "b", "pooled", "bare")}
    for args in (
        ["--data", str(a), "--rows", "--json", str(paths["a"])],
        ["--data", str(b), "--rows", "--json", str(paths["b"])],
        ["--pool", str(paths["a"]), str(paths["b"]), "--json", str(paths["pooled"])],
    ):
        code = main(["locate-eval", *args])
        printed, err = capsys.readouterr()
        assert code == 0, err
        assert '"rows"' not in printed  # in the file only
    ra, rb, pooled = (json.loads(paths[k].read_text()) for k in ("a", "b", "pooled"))
    assert len(ra["model_sha256"]) == 16 and ra["views"] == 1
    assert {k: pooled[k] for k in ("model", "views", *PRINTS)} == {
        k: ra[k] for k in ("model", "views", *PRINTS)
    }
    for report, kept in zip((ra, rb), pooled["sets"], strict=True):
        assert kept == {k: v for k, v in report.items() if k not in ("model", "views", *PRINTS)}
    assert pooled["pooled"]["n_images"] == 3 and pooled["pooled"]["all_corners"]["n"] == 1
    assert pooled["pooled"]["hidden_corner"]["n"] == 1 and pooled["pooled"]["no_unit"]["n"] == 1
    del rb["rows"]
    paths["bare"].write_text(json.dumps(rb))
    for args, words in (
        (["--pool", str(paths["a"]), "--model", "m.onnx"], "--model does not apply"),
        (["--data", str(a), "--rows"], "give --json"),
        (["--pool", str(paths["a"]), str(paths["bare"])], "again with --rows"),
        (["--pool", str(tmp_path / "none.json")], "cannot read"),
        (["--pool", str(a / "annotations.json")], "not a locate-eval report"),
    ):
        code = main(["locate-eval", *args])
        _, err = capsys.readouterr()
        assert code == 2 and len(err.strip().splitlines()) == 1 and words in err, err
