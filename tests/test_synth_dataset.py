"""Writing datasets: COCO layout, determinism across workers, resume, refusals."""

import json

import cv2
import numpy as np
import pytest

from data_synth import dataset
from data_synth.dataset import SynthError, generate
from mixline import se3
from mixline.cli import main
from mixline.config import CONFIG_DIR
from mixline.yamlio import ConfigError

CONFIG = CONFIG_DIR / "synth.yaml"
N = 4


def _files(root):
    return {
        p.relative_to(root).as_posix(): p.read_bytes()
        for p in sorted(root.rglob("*"))
        if p.is_file() and ".synth" not in p.parts
    }


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("ref") / "ds"
    summary = generate(CONFIG, out, N, seed=21, workers=1, progress=False)
    return out, summary


def test_layout_is_coco_keypoints_with_camera_and_pose(reference, guidance):
    out, summary = reference
    assert summary["n"] == N and summary["rendered"] == N
    coco = json.loads((out / "annotations.json").read_text())
    assert coco["categories"][0]["keypoints"] == [
        "top_left",
        "top_right",
        "bottom_right",
        "bottom_left",
    ]
    assert [im["file_name"] for im in coco["images"]] == [f"images/{i:06d}.png" for i in range(N)]
    for im in coco["images"]:
        image = cv2.imread(str(out / im["file_name"]), cv2.IMREAD_UNCHANGED)
        assert image.shape == (im["height"], im["width"]) == (486, 648)  # grey, working size
        assert image.dtype == np.uint8
        np.testing.assert_allclose(im["camera"]["K"], guidance.K, atol=1e-9)
    assert coco["annotations"], "no unit in any image"
    for ann in coco["annotations"]:
        T = np.array(ann["T_eth_object"])
        np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-8)
        im = coco["images"][ann["image_id"]]
        K, dist = np.array(im["camera"]["K"]), np.array(im["camera"]["dist"])
        rvec, _ = cv2.Rodrigues(T[:3, :3])
        from mixline.config import load_catalogue

        product = load_catalogue().get(ann["product"])
        uv, _ = cv2.projectPoints(product.top_plate_corners_mm, rvec, T[:3, 3], K, dist)
        kp = np.array(ann["keypoints"]).reshape(4, 3)
        shown = kp[:, 2] > 0
        np.testing.assert_allclose(kp[shown, :2], uv.reshape(4, 2)[shown], atol=1e-4)
        assert ann["num_keypoints"] == shown.sum()
        # T_eth_object is the pose in the camera that rendered the image, error included.
        T_base_eth = np.array(im["camera"]["T_base_eth"])
        T_eth_base = se3.invert(T_base_eth)
        assert np.linalg.norm(T_eth_base[:3, 3]) > 1000  # the camera is above the belt


def test_same_seed_same_files_whatever_the_workers(reference, tmp_path):
    out, _ = reference
    again = tmp_path / "ds"
    generate(CONFIG, again, N, seed=21, workers=2, progress=False)
    assert _files(again) == _files(out)


def test_another_seed_gives_other_images(reference, tmp_path):
    out, _ = reference
    other = tmp_path / "ds"
    generate(CONFIG, other, 1, seed=22, progress=False)
    assert (other / "images/000000.png").read_bytes() != (out / "images/000000.png").read_bytes()


def test_interrupted_run_resumes_to_the_same_dataset(reference, tmp_path, monkeypatch):
    out, _ = reference
    resumed = tmp_path / "ds"
    real = dataset.make_record
    calls = []

    def dies_on_the_third(synth, index, out_dir):
        calls.append(index)
        if len(calls) == 3:
            # Killed mid-write: a half-written temporary PNG is left behind.
            (out_dir / "images" / f"{index:06d}.png.tmp-999").write_bytes(b"\x89PNG half")
            raise KeyboardInterrupt
        return real(synth, index, out_dir)

    monkeypatch.setattr(dataset, "make_record", dies_on_the_third)
    with pytest.raises(KeyboardInterrupt):
        generate(CONFIG, resumed, N, seed=21, progress=False)
    assert not (resumed / "annotations.json").exists()
    monkeypatch.setattr(dataset, "make_record", real)
    summary = generate(CONFIG, resumed, N, seed=21, progress=False)
    assert summary["rendered"] == N - 2
    assert _files(resumed) == _files(out)
    # Nothing left to do: a third run renders nothing and changes nothing.
    assert generate(CONFIG, resumed, N, seed=21, progress=False)["rendered"] == 0
    assert _files(resumed) == _files(out)


def test_a_dataset_grows_with_a_larger_n(reference, tmp_path):
    out, _ = reference
    grown = tmp_path / "ds"
    generate(CONFIG, grown, 2, seed=21, progress=False)
    assert generate(CONFIG, grown, N, seed=21, progress=False)["rendered"] == N - 2
    assert _files(grown) == _files(out)


def test_refuses_to_mix_seeds_or_write_into_foreign_folders(reference, tmp_path):
    out, _ = reference
    with pytest.raises(SynthError, match="seed 21"):
        generate(CONFIG, out, N, seed=3, progress=False)
    foreign = tmp_path / "photos"
    foreign.mkdir()
    (foreign / "holiday.jpg").write_bytes(b"x")
    with pytest.raises(SynthError, match="not empty"):
        generate(CONFIG, foreign, 1, seed=1, progress=False)
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(SynthError, match=r"cannot write|not a folder"):
        generate(CONFIG, blocker / "ds", 1, seed=1, progress=False)
    with pytest.raises(SynthError, match="at least 1"):
        generate(CONFIG, tmp_path / "ds", 0, seed=1, progress=False)


@pytest.mark.parametrize(
    ("text", "key"),
    [
        ("scene:\n  lightz: [1, 2]\n", "scene.lightz"),
        ('scene:\n  lights: [1, "4"]\n', "scene.lights[1]"),
        ("sensor:\n  gamma: [1.2, 0.8]\n", "sensor"),
        ("unit:\n  products: [tiny-100]\n", "unit.products[0]"),
        ("camera:\n  scale: 0.3\n", "camera.scale"),
    ],
)
def test_bad_configs_name_the_key(tmp_path, text, key):
    path = tmp_path / "synth.yaml"
    path.write_text(
        f"cell: {CONFIG_DIR / 'cell.yaml'}\nproducts: {CONFIG_DIR / 'products.yaml'}\n" + text
    )
    with pytest.raises(ConfigError) as err:
        generate(path, tmp_path / "ds", 1, seed=1, progress=False)
    assert f": {key}" in str(err.value)
    assert not (tmp_path / "ds").exists()


def test_cli_writes_a_preview_and_reports_errors_on_one_line(tmp_path, capsys):
    out = tmp_path / "ds"
    assert main(["synth", "--out", str(out), "--n", "2", "--seed", "4", "--preview"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["n"] == 2
    sheet = cv2.imread(str(out / "preview.png"))
    assert sheet is not None and sheet.shape[1] == 4 * 648 // 2
    assert main(["synth", "--out", str(out), "--n", "2", "--seed", "5"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("mixline: error:") and "seed 4" in err[0]
    bad = tmp_path / "bad.yaml"
    bad.write_text("sensor: {noise: [0, 1]}\n")
    assert (
        main(
            ["synth", "--config", str(bad), "--out", str(tmp_path / "b"), "--n", "1", "--seed", "1"]
        )
        == 2
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "sensor.noise: unknown key" in err[0]
