"""Writing datasets: COCO layout, determinism across workers, resume, refusals."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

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
        # Clearance: none outside the image; an occluded corner's own pixel is covered.
        clearance = ann["corner_clearance_px"]
        assert len(clearance) == 4
        for c, v in zip(clearance, kp[:, 2], strict=True):
            assert (c is None) if v == 0 else (c is None or c >= 0)
            assert v != 1 or c <= 0.71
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
        ("sensor:\n  gamma: [1.2, 0.8]\n", "sensor.gamma"),
        ("sensor:\n  gamma: [0, 1]\n", "sensor.gamma[0]"),
        ("sensor:\n  vignetting: [0, 1.5]\n", "sensor.vignetting[1]"),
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
    assert f": {key}: " in str(err.value)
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


def test_written_labels_sit_on_the_written_image(tmp_path, monkeypatch):
    """Through the whole writer (pose error, tilt, lens, sensor, PNG, record): with every
    part black but the unit's top face, no lights and a neutral sensor, the corners of
    the white face in the written PNG lie within 0.5 px of the written keypoints."""
    from synth_helpers import BLACK, WHITE, edge_corner

    from data_synth.config import SynthSetup
    from data_synth.render import Placed, SceneSpec
    from data_synth.scene import Synthesizer
    from data_synth.sensor import SensorParams

    synth = Synthesizer(SynthSetup(), seed=8)
    draw = synth.sample

    def mask_only(index):
        s = draw(index)
        unit = [p for p in s.scene.placed if np.array_equal(p.T_world_part, s.T_base_object)]
        s.scene = SceneSpec(
            [
                Placed(p.part, p.T_world_part, WHITE if p.part.name == "top" else BLACK)
                for p in (unit if s.product is not None else [])
            ],
            lights=[],
            ambient=1.0,
        )
        s.sensor = SensorParams(auto_exposure=False)
        return s

    monkeypatch.setattr(synth, "sample", mask_only)
    (tmp_path / "images").mkdir()
    checked = 0
    for index in range(12):
        record = dataset.make_record(synth, index, tmp_path)
        if record["annotation"] is None:
            continue
        image = cv2.imread(str(tmp_path / record["image"]["file_name"]), cv2.IMREAD_GRAYSCALE)
        kp = np.array(record["annotation"]["keypoints"]).reshape(4, 3)
        T_base_object = np.array(record["image"]["camera"]["T_base_eth"]) @ np.array(
            record["annotation"]["T_eth_object"]
        )
        np.testing.assert_allclose(T_base_object, synth.sample(index).T_base_object, atol=1e-6)
        for c in np.flatnonzero(kp[:, 2] == 2):
            measured, used = edge_corner(
                image / 255.0, kp[c, :2], [kp[c - 1, :2], kp[(c + 1) % 4, :2]]
            )
            assert used >= 30
            assert np.linalg.norm(measured - kp[c, :2]) < 0.5, (index, c)
            checked += 1
    assert checked >= 30


def test_refuses_a_smaller_n_a_negative_seed_and_a_second_writer(reference, tmp_path):
    out, _ = reference
    with pytest.raises(SynthError, match=f"holds {N} images"):
        generate(CONFIG, out, N - 1, seed=21, progress=False)
    with pytest.raises(SynthError, match="--seed"):
        generate(CONFIG, tmp_path / "neg", 1, seed=-1, progress=False)
    busy = tmp_path / "busy"
    (busy / ".synth").mkdir(parents=True)
    (busy / ".synth" / "lock").write_text(str(os.getpid()))  # a live writer: this process
    with pytest.raises(SynthError, match="another synth run"):
        generate(CONFIG, busy, 1, seed=1, progress=False)
    (busy / ".synth" / "lock").write_text("999999999")  # a writer that died
    assert generate(CONFIG, busy, 1, seed=1, progress=False)["rendered"] == 1
    assert not (busy / ".synth" / "lock").exists()


def test_a_run_that_wrote_no_image_yet_may_be_restarted_with_another_seed(tmp_path):
    out = tmp_path / "ds"
    (out / ".synth" / "records").mkdir(parents=True)
    (out / ".synth" / "manifest.json").write_text('{"format": 1, "seed": 9, "fingerprint": "x"}')
    assert generate(CONFIG, out, 1, seed=2, progress=False)["rendered"] == 1
    assert json.loads((out / ".synth" / "manifest.json").read_text())["seed"] == 2


def test_overrides_change_the_images_and_the_fingerprint(tmp_path):
    from data_synth.config import SynthSetup

    base, half = SynthSetup(CONFIG), SynthSetup(CONFIG, ["camera.scale=0.5", "unit.tilt_max_deg=0"])
    assert (half.guidance.width_px, half.guidance.height_px) == (1296, 972)
    assert half.config.unit.tilt_max_deg == 0 and base.config.unit.tilt_max_deg > 0
    assert half.fingerprint() != base.fingerprint()
    with pytest.raises(ConfigError, match=r"camera\.scal: unknown key"):
        SynthSetup(CONFIG, ["camera.scal=0.5"])
    with pytest.raises(ConfigError, match=r"camera\.scale: '\[1,' is not a YAML value"):
        SynthSetup(CONFIG, ["camera.scale=[1,"])
    with pytest.raises(ConfigError, match=r"section\.key=value"):
        generate(CONFIG, tmp_path / "ds", 1, seed=1, progress=False, overrides=["camera"])
    assert not (tmp_path / "ds").exists()


def test_a_further_guidance_camera_leaves_the_datasets_fingerprint_alone(tmp_path):
    """A dataset holds the first camera's images: the wide cell without its second
    camera renders the same, and is the same dataset; its wider belt is not."""
    from data_synth.config import SynthSetup
    from mixline.config import CONFIG_DIR

    wide = (CONFIG_DIR / "cell_wide.yaml").read_text()
    cell = tmp_path / "cell.yaml"

    def fingerprint(text):
        cell.write_text(text)
        return SynthSetup(CONFIG, [f"cell={cell}"]).fingerprint()

    both = fingerprint(wide)
    assert fingerprint(wide[: wide.index("\nextra_guidance:")] + "\n") == both
    assert fingerprint(wide.replace("y_mm: [-1100, 1100]", "y_mm: [-550, 550]")) != both


def test_a_contact_sheet_lays_tiles_out_by_rows_and_fills_the_last_with_black():
    from data_synth.dataset import contact_sheet

    tiles = [np.full((2, 3, 3), i + 1, np.uint8) for i in range(5)]
    sheet = contact_sheet(tiles, 4)
    assert sheet.shape == (4, 12, 3)  # two rows of four 2 x 3 tiles
    assert [sheet[0, 3 * c, 0] for c in range(4)] == [1, 2, 3, 4]
    assert [sheet[2, 3 * c, 0] for c in range(4)] == [5, 0, 0, 0]
    assert len(tiles) == 5  # the caller's list is left as it was


def _state_and_parent(pid):
    """(state letter, parent pid) of a process, from /proc; None once it is gone."""
    try:
        # "pid (comm) state ppid ...": comm may hold spaces, so split after its ")".
        state, ppid = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[:2]
        return state, int(ppid)
    except (OSError, IndexError, ValueError):
        return None


def _children(pid):
    """Pids of the live (not zombie) processes whose parent is `pid`."""
    found = []
    for entry in Path("/proc").glob("[0-9]*"):
        stat = _state_and_parent(entry.name)
        if stat is not None and stat[0] != "Z" and stat[1] == pid:
            found.append(int(entry.name))
    return found


def _alive(pids):
    """Those of `pids` still running (gone or a zombie: not)."""
    return [p for p in pids if (stat := _state_and_parent(p)) is not None and stat[0] != "Z"]


def _wait(condition, timeout_s=60.0):
    end = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > end:
            return False
        time.sleep(0.1)
    return True


def _synth_with_workers_then(sig, tmp_path):
    """Start `mixline synth --workers 2`, send `sig` once an image is done; the run's
    (process, its worker pids, folder, stderr) after it has ended."""
    out = tmp_path / "ds"
    command = ["synth", "--out", str(out), "--n", "60", "--seed", "5", "--workers", "2"]
    run = subprocess.Popen(
        [sys.executable, "-m", "mixline.cli", *command],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert _wait(lambda: any((out / ".synth" / "records").glob("*.json")), 240)
        workers = [p for p in _children(run.pid) if "spawn_main" in _cmdline(p)]
        assert len(workers) == 2
        run.send_signal(sig)
        err = run.communicate(timeout=60)[1]
    finally:
        run.kill()
    return run, workers, out, err


def _cmdline(pid):
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="replace")
    except OSError:
        return ""


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads processes from /proc")
def test_sigterm_stops_the_run_and_its_workers_and_keeps_the_finished_images(tmp_path):
    run, workers, out, err = _synth_with_workers_then(signal.SIGTERM, tmp_path)
    assert run.returncode == 130
    lines = err.replace("\r", "\n").strip().splitlines()
    assert lines[-1].startswith("mixline: synth stopped;") and "Traceback" not in err
    assert _wait(lambda: not _alive(workers), 30), "a worker outlived the run"
    assert not (out / ".synth" / "lock").exists()
    records = sorted(p.stem for p in (out / ".synth" / "records").glob("*.json"))
    assert records and all((out / "images" / f"{r}.png").is_file() for r in records)
    # The next run goes on from there: it renders only what is missing.
    n = int(records[-1]) + 1
    summary = generate(CONFIG, out, n, seed=5, workers=1, progress=False)
    assert summary["rendered"] == n - len(records)


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads processes from /proc")
def test_workers_end_when_the_run_is_killed_outright(tmp_path):
    run, workers, out, _ = _synth_with_workers_then(signal.SIGKILL, tmp_path)
    assert run.returncode == -signal.SIGKILL
    assert _wait(lambda: not _alive(workers), 30), "a worker outlived the killed run"
    # The lock it left names a dead process: the next run takes it over.
    assert (out / ".synth" / "lock").exists()
    n = 1 + max(int(p.stem) for p in (out / ".synth" / "records").glob("*.json"))
    assert generate(CONFIG, out, n, seed=5, workers=1, progress=False)["n"] == n
