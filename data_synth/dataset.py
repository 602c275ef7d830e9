"""Writing a synthetic dataset: ``DIR/images/*.png`` and ``DIR/annotations.json`` (COCO
keypoints), resumable, with nothing half-written.

    DIR/images/000000.png     grey 8-bit guidance-camera images (working resolution)
    DIR/annotations.json      COCO keypoints: images (with camera K, dist, T_base_eth),
                              annotations (keypoints TL, TR, BR, BL, product,
                              T_eth_object), categories
    DIR/preview.png           with --preview: a contact sheet with the labels drawn
    DIR/.synth/               the run's state: manifest (seed, config fingerprint)
                              and one record per finished image

Every file is written to a temporary name and renamed into place. An image counts as
done when its record exists (written after its PNG), so a run started again after an
interruption renders only what is missing, and gives the same files as an
uninterrupted one: image i depends only on (seed, i).
"""

from __future__ import annotations

import json
import os
import signal
import threading
import time
from collections import deque
from collections.abc import Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from contextlib import closing
from multiprocessing import get_context
from pathlib import Path

import cv2
import numpy as np

from data_synth.config import SynthSetup
from data_synth.scene import Synthesizer
from mixline import se3
from mixline.config import KEYPOINTS
from mixline.fileio import atomic_write_bytes, atomic_write_json
from mixline.progress import Progress

FORMAT_VERSION = 1
CATEGORY = {
    "id": 1,
    "name": "outdoor_unit",
    "supercategory": "product",
    "keypoints": KEYPOINTS,
    "skeleton": [[1, 2], [2, 3], [3, 4], [4, 1]],
}
#: BGR colours of TL, TR, BR, BL in pictures (red, green, blue, yellow).
CORNER_BGR = [(40, 40, 230), (40, 200, 40), (230, 90, 30), (20, 210, 230)]


class SynthError(RuntimeError):
    """A dataset that cannot be written: bad output folder, mismatched resume, ..."""


# -- small file helpers ---------------------------------------------------------------------


def write_png(path: Path, image: np.ndarray) -> None:
    ok, buf = cv2.imencode(".png", image)
    if not ok:
        raise SynthError(f"cannot encode {path.name} as PNG")
    atomic_write_bytes(path, buf.tobytes())


def contact_sheet(tiles: list[np.ndarray], columns: int) -> np.ndarray:
    """Tiles of one shape laid out ``columns`` to a row, left to right and top to bottom;
    the last row filled with black tiles."""
    tiles = list(tiles) + [np.zeros_like(tiles[0])] * (-len(tiles) % columns)
    return np.vstack([np.hstack(tiles[i : i + columns]) for i in range(0, len(tiles), columns)])


def _round(a, decimals: int) -> list:
    return np.round(np.asarray(a, float), decimals).tolist()


# -- one image ---------------------------------------------------------------------------------


def image_name(index: int) -> str:
    return f"images/{index:06d}.png"


def make_record(synth: Synthesizer, index: int, out_dir: Path) -> dict:
    """Render image ``index``, write its PNG, return its COCO image and annotation."""
    sample = synth.sample(index)
    image, corners = synth.render(sample)
    write_png(out_dir / image_name(index), image)
    cam = synth.camera
    record = {
        "image": {
            "id": index,
            "file_name": image_name(index),
            "width": cam.width_px,
            "height": cam.height_px,
            "camera": {
                "K": _round(cam.K, 9),
                "dist": _round(cam.dist, 9),
                "T_base_eth": _round(sample.T_base_eth, 9),
            },
        },
        "annotation": None,
    }
    if corners is not None:
        keypoints = []
        for uv, v in zip(corners.uv_px, corners.visibility, strict=True):
            keypoints += [*_round(uv, 4), int(v)] if v > 0 else [0.0, 0.0, 0]
        box_xyz = se3.transform_points(sample.T_eth_object, sample.product.box_corners_mm)
        box_uv = cam.project(box_xyz[box_xyz[:, 2] > 0])
        lo = np.clip(box_uv.min(axis=0), 0, [cam.width_px, cam.height_px])
        hi = np.clip(box_uv.max(axis=0), 0, [cam.width_px, cam.height_px])
        w, h = hi - lo
        record["annotation"] = {
            "id": index,
            "image_id": index,
            "category_id": CATEGORY["id"],
            "product": sample.product.name,
            "keypoints": keypoints,
            "num_keypoints": int(np.count_nonzero(corners.visibility)),
            "bbox": _round([lo[0], lo[1], w, h], 2),
            "area": round(float(w * h), 2),
            "iscrowd": 0,
            "T_eth_object": _round(sample.T_eth_object, 9),
            # Distance to the nearest occluder pixel; null: none within the search
            # radius (or the corner is outside the image).
            "corner_clearance_px": [
                round(float(c), 2) if np.isfinite(c) else None for c in corners.clearance_px
            ],
        }
    return record


# -- workers -----------------------------------------------------------------------------------

_WORKER: dict = {}


def _init_worker(setup: SynthSetup, seed: int, out_dir: str, threads: int, stop) -> None:
    # Ctrl-C reaches the whole process group: the main process alone handles it, and
    # tells the workers through `stop`.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    threading.Thread(target=_watch, args=(os.getppid(), stop), daemon=True).start()
    # llvmpipe reads its thread count when the first OpenGL context is made.
    os.environ["LP_NUM_THREADS"] = str(threads)
    # The setup the main process loaded and fingerprinted, not the file read again.
    _WORKER["synth"] = Synthesizer(setup, seed)
    _WORKER["out"] = Path(out_dir)


def _work(index: int) -> tuple[int, dict]:
    return index, make_record(_WORKER["synth"], index, _WORKER["out"])


def _watch(parent_pid: int, stop, period_s: float = 0.5) -> None:
    """End this worker, mid-image if need be, once the main process has stopped the run
    (`stop` set) or is gone (killed: this process is then another's child). An image cut
    short leaves only a temporary file, which the next run clears."""
    while not stop.wait(period_s):
        if os.getppid() != parent_pid:
            break
    os._exit(1)


# -- the dataset -------------------------------------------------------------------------------


def generate(
    config_path: Path | str,
    out_dir: Path | str,
    n: int,
    seed: int,
    workers: int = 1,
    preview: bool = False,
    progress: bool = True,
    overrides: Sequence[str] = (),
) -> dict:
    """Render images 0..n-1 into out_dir (resuming a run there), then write the annotations.
    overrides: ``section.key=value`` changes to the config (``camera.scale=1.0``: the
    full sensor), part of the dataset's fingerprint like the file's own keys.

    Returns a summary: {"n", "rendered", "seconds", "images_per_s", "empty", "out"}.
    Raises SynthError for an unusable output folder or one that holds a dataset of
    another seed or config, ConfigError for a bad config.
    """
    if n < 1:
        raise SynthError(f"--n must be at least 1, got {n}")
    if workers < 1:
        raise SynthError(f"--workers must be at least 1, got {workers}")
    if seed < 0:
        raise SynthError(f"--seed must be a whole number >= 0, got {seed}")
    setup = SynthSetup(config_path, overrides)
    out = Path(out_dir)
    with _Lock(out):
        return _generate(setup, out, n, seed, workers, preview, progress)


def _generate(setup, out, n, seed, workers, preview, progress) -> dict:
    state = _prepare(out, setup, seed)
    records = _load_records(out, state)
    if records and max(records) >= n:
        raise SynthError(
            f"{out} already holds {max(records) + 1} images; --n {n} would leave some out of "
            f"annotations.json: use --n {max(records) + 1} or more, or another --out"
        )
    todo = [i for i in range(n) if i not in records]
    t0 = time.monotonic()
    bar = Progress(n, "synth", unit="images", done=n - len(todo)) if progress else None
    try:
        # Closed here, not when collected: an interrupted run's workers stop before it ends.
        with closing(_render(setup, seed, out, todo, workers)) as rendered:
            for index, record in rendered:
                atomic_write_json(state / "records" / f"{index:06d}.json", record)
                records[index] = record
                if bar:
                    bar.update()
        seconds = time.monotonic() - t0
        _write_annotations(out, setup, seed, [records[i] for i in range(n)])
        if preview:
            write_preview(out, [records[i] for i in range(min(n, 16))])
    except OSError as exc:  # disk full, folder removed under us, ...
        raise SynthError(f"cannot write to {out}: {exc.strerror or exc}") from None
    finally:
        if bar:
            bar.close()
    empty = sum(records[i]["annotation"] is None for i in range(n))
    return {
        "n": n,
        "rendered": len(todo),
        "seconds": round(seconds, 2),
        "images_per_s": round(len(todo) / seconds, 2) if todo and seconds > 0 else None,
        "empty": empty,
        "out": str(out),
    }


def _render(
    setup: SynthSetup, seed: int, out: Path, todo: list[int], workers: int
) -> Iterable[tuple[int, dict]]:
    if not todo:
        return
    if workers == 1:
        synth = Synthesizer(setup, seed)
        try:
            for index in todo:
                yield index, make_record(synth, index, out)
        finally:
            synth.close()
        return
    threads = max(1, (os.cpu_count() or 1) // workers)
    context = get_context("spawn")
    stop = context.Event()
    with ProcessPoolExecutor(
        max_workers=workers,
        mp_context=context,
        initializer=_init_worker,
        initargs=(setup, seed, str(out), threads, stop),
    ) as pool:
        # Submitted a few ahead of the one awaited, in order. Nothing is cancelled when
        # interrupted: the workers are stopped instead (`stop`), and the pool gives the
        # futures left its BrokenProcessPool.
        queue = deque(pool.submit(_work, index) for index in todo[: 2 * workers])
        waiting = iter(todo[2 * workers :])
        try:
            while queue:
                result = queue.popleft().result()
                index = next(waiting, None)
                if index is not None:
                    queue.append(pool.submit(_work, index))
                yield result
        except BrokenProcessPool as exc:
            raise SynthError(f"a rendering worker died ({exc}); run again to go on") from None
        except BaseException:
            # Interrupted (Ctrl-C, SIGTERM through the CLI, an error here): the workers
            # stop now rather than after their image, and none outlives this process.
            stop.set()
            raise


class _Lock:
    """One run per output folder: out/.synth/lock holds the writer's pid."""

    def __init__(self, out: Path) -> None:
        self.path = out / ".synth" / "lock"

    def __enter__(self) -> _Lock:
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            for _ in range(2):
                try:
                    fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
                except FileExistsError:
                    pid = _read_pid(self.path)
                    if pid is not None and _alive(pid):
                        raise SynthError(
                            f"another synth run (pid {pid}) is writing {self.path.parent.parent}"
                        ) from None
                    self.path.unlink(missing_ok=True)  # left by a run that was killed
                    continue
                with os.fdopen(fd, "w") as f:
                    f.write(str(os.getpid()))
                return self
        except OSError as exc:
            raise SynthError(
                f"cannot write to {self.path.parent.parent}: {exc.strerror or exc}"
            ) from None
        raise SynthError(f"cannot take the lock {self.path}")

    def __exit__(self, *exc) -> None:
        self.path.unlink(missing_ok=True)
        if not any(self.path.parent.iterdir()):
            self.path.parent.rmdir()  # a refused folder keeps no trace of us


def _read_pid(path: Path) -> int | None:
    try:
        return int(path.read_text().strip())
    except (OSError, ValueError):
        return None


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _prepare(out: Path, setup: SynthSetup, seed: int) -> Path:
    """Make out/ ready; check that a dataset already there is this seed's and config's."""
    state = out / ".synth"
    manifest = {"format": FORMAT_VERSION, "seed": int(seed), "fingerprint": setup.fingerprint()}
    try:
        if out.exists() and not out.is_dir():
            raise SynthError(f"output {out} exists and is not a folder")
        if (state / "manifest.json").exists():
            found = json.loads((state / "manifest.json").read_text())
            if found != manifest and any((state / "records").glob("*.json")):
                raise SynthError(
                    f"{out} holds a dataset of seed {found.get('seed')} and config "
                    f"{found.get('fingerprint')}; this run is seed {seed}, config "
                    f"{manifest['fingerprint']}: use another --out (or the same seed and config)"
                )
        elif any(p.name != ".synth" for p in out.iterdir()):
            raise SynthError(f"output folder {out} is not empty and holds no mixline dataset")
        (out / "images").mkdir(parents=True, exist_ok=True)
        (state / "records").mkdir(parents=True, exist_ok=True)
        atomic_write_json(state / "manifest.json", manifest)
        for folder in (out / "images", state / "records", out):
            for tmp in folder.glob("*.tmp-*"):
                tmp.unlink()  # left by a run that was killed mid-write
    except OSError as exc:
        raise SynthError(f"cannot write to {out}: {exc.strerror or exc}") from None
    return state


def _load_records(out: Path, state: Path) -> dict[int, dict]:
    """Records of finished images: written after their PNG, and the PNG still there."""
    records = {}
    for path in (state / "records").glob("*.json"):
        record = json.loads(path.read_text())
        if (out / record["image"]["file_name"]).is_file():
            records[int(record["image"]["id"])] = record
    return records


def _write_annotations(out: Path, setup: SynthSetup, seed: int, records: list[dict]) -> None:
    cam = records[0]["image"]
    coco = {
        "info": {
            "description": "mixline synthetic guidance-camera images",
            "seed": int(seed),
            "config_fingerprint": setup.fingerprint(),
            "image_size": [cam["width"], cam["height"]],
            "pixels": "OpenCV: (0, 0) is the centre of the top-left pixel, u right, v down",
            "units": "mm; T_a_b maps b coordinates to a (p_a = T_a_b @ p_b)",
            "config": setup.resolved(),
        },
        "categories": [CATEGORY],
        "images": [r["image"] for r in records],
        "annotations": [r["annotation"] for r in records if r["annotation"] is not None],
    }
    atomic_write_json(out / "annotations.json", coco)


def draw_labels(image: np.ndarray, annotation: dict | None, text: str | None = None) -> np.ndarray:
    """(H, W) grey -> (H, W, 3) BGR with the labelled corners drawn: filled when visible,
    a ring when occluded; TL red, TR green, BR blue, BL yellow. ``text`` (default: the
    product, or "no unit") goes in the top-left corner."""
    out = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR) if image.ndim == 2 else image.copy()
    if text is None:
        text = annotation["product"] if annotation is not None else "no unit"
    if annotation is not None:
        kp = np.asarray(annotation["keypoints"], float).reshape(4, 3)
        pts = [tuple(int(c) for c in np.rint(p[:2])) for p in kp]
        for k in range(4):
            if kp[k, 2] > 0 and kp[(k + 1) % 4, 2] > 0:
                cv2.line(out, pts[k], pts[(k + 1) % 4], (200, 200, 200), 1, cv2.LINE_AA)
        for k, (p, v) in enumerate(zip(pts, kp[:, 2], strict=True)):
            if v > 0:
                cv2.circle(out, p, 5, CORNER_BGR[k], -1 if v == 2 else 2, cv2.LINE_AA)
    cv2.putText(out, text, (8, 24), 0, 0.7, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(out, text, (8, 24), 0, 0.7, (255, 255, 255), 1, cv2.LINE_AA)
    return out


def write_preview(out: Path, records: list[dict], columns: int = 4, scale: float = 0.5) -> Path:
    """A contact sheet of the given records' images with their labels: out/preview.png."""
    tiles = []
    for r in records:
        image = cv2.imread(str(out / r["image"]["file_name"]), cv2.IMREAD_GRAYSCALE)
        ann = r["annotation"]
        text = f"#{r['image']['id']} " + (ann["product"] if ann is not None else "no unit")
        tile = draw_labels(image, ann, text)
        tiles.append(cv2.resize(tile, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA))
    path = out / "preview.png"
    write_png(path, contact_sheet(tiles, columns))
    return path
