"""``mixline calib ...``: the calibration commands (the argument parsing is
mixline.cli's; this module does the work and raises CalibError for what the user must
fix, which the CLI prints on one line).

Images are matched to robot poses by the number in their file names when the poses are
one file per station (a glob), else in the order of those numbers. A view where the
board is not found is listed and left out, with its pose.
"""

from __future__ import annotations

import glob as globbing
import re
import shutil
import time
from pathlib import Path

import cv2
import numpy as np
import yaml

from calib.boards import Board, BoardSpecError, Detection, detect, parse_board
from calib.handeye import (
    METHODS,
    HandEyeError,
    board_pose,
    eye_in_hand,
    eye_to_hand,
    eye_to_hand_from_eih,
)
from calib.intrinsics import CalibrationError, calibrate_intrinsics, coverage_image
from calib.poses import PoseFileError, read_intrinsics, read_poses, station_number
from mixline.fileio import atomic_write_bytes, atomic_write_text, read_image
from mixline.yamlio import ConfigError


class CalibError(ValueError):
    """What the user must fix (files, counts, a degenerate set); one line."""


def _images(pattern: str) -> list[Path]:
    paths = [Path(p) for p in globbing.glob(pattern)]
    if not paths:
        raise CalibError(f"{pattern}: no image matches")
    try:
        return sorted(paths, key=station_number)
    except PoseFileError:
        return sorted(paths)


def _board(spec: str, for_poses: bool) -> Board:
    try:
        board = parse_board(spec)
    except BoardSpecError as exc:
        raise CalibError(str(exc)) from None
    if for_poses and board.symmetric:
        raise CalibError(
            f"board {spec!r} looks the same turned by 180 deg (both counts odd or both even): "
            "its pose is ambiguous; use one with an odd and an even count (9x6)"
        )
    return board


def _detect_all(paths: list[Path], board: Board) -> tuple[list[Detection | None], tuple[int, int]]:
    found, size = [], None
    for p in paths:
        image = read_image(p, grey=True)
        h, w = image.shape
        if size is not None and size != (w, h):
            raise CalibError(f"{p}: {w} x {h}, the others {size[0]} x {size[1]}")
        size = (w, h)
        found.append(detect(image, board))
    return found, size


def _stations(images: list[Path], poses_arg: str) -> tuple[list[Path], list[np.ndarray]]:
    """Images and robot poses paired (module docstring)."""
    try:
        poses, numbers = read_poses(poses_arg)
    except PoseFileError as exc:
        raise CalibError(str(exc)) from None
    if numbers is None:
        if len(poses) != len(images):
            raise CalibError(f"{len(images)} images but {len(poses)} poses in {poses_arg}")
        return images, poses
    by_number = dict(zip(numbers, poses, strict=True))
    pairs = []
    for p in images:
        n = station_number(p)
        if n not in by_number:
            raise CalibError(f"{p}: no pose file numbered {n} in {poses_arg}")
        pairs.append((p, by_number[n]))
    if len(pairs) != len(poses):
        extra = sorted(set(numbers) - {station_number(p) for p in images})
        raise CalibError(f"poses numbered {extra} have no image")
    return [p for p, _ in pairs], [T for _, T in pairs]


def _intrinsics(path: str) -> tuple[np.ndarray, np.ndarray]:
    try:
        K, dist, _ = read_intrinsics(path)
    except PoseFileError as exc:
        raise CalibError(str(exc)) from None
    return K, dist


def _matrix_yaml(T: np.ndarray) -> list[list[float]]:
    return [[round(float(x), 9) for x in row] for row in T]


def _station_boards(args) -> tuple[Board, list[np.ndarray], list[np.ndarray], list[str]]:
    """The stations of a hand-eye calibration where the board was found: (the board,
    their flange poses, the board's pose in the camera at each, the images where the
    board was not found)."""
    board = _board(args.board, for_poses=True)
    images, poses = _stations(_images(args.images), args.poses)
    K, dist = _intrinsics(args.intrinsics)
    detections, _ = _detect_all(images, board)
    found = [i for i, d in enumerate(detections) if d is not None]
    missing = [str(images[i]) for i, d in enumerate(detections) if d is None]
    boards = [board_pose(detections[i], K, dist) for i in found]
    return board, [poses[i] for i in found], boards, missing


def _write(args, out: dict, changes: dict) -> dict:
    """The result as YAML in --out, and into --update-cell's config if given (checked
    to be there before anything is written)."""
    if args.update_cell and not Path(args.update_cell).is_file():
        raise CalibError(f"--update-cell: no file {args.update_cell}")
    try:
        atomic_write_text(args.out, yaml.safe_dump(out, sort_keys=False, default_flow_style=None))
    except OSError as exc:
        raise CalibError(f"cannot write {args.out}: {exc.strerror or exc}") from None
    if args.update_cell:
        _update_cell(args.update_cell, changes)
    return out


def cmd_intrinsics(args) -> dict:
    board = _board(args.board, for_poses=False)
    paths = _images(args.images)
    detections, size = _detect_all(paths, board)
    try:
        cal = calibrate_intrinsics(detections, [str(p) for p in paths], size)
    except CalibrationError as exc:
        raise CalibError(str(exc)) from None
    if args.coverage:
        _, buf = cv2.imencode(".png", coverage_image(detections, size))
        atomic_write_bytes(args.coverage, buf.tobytes())
    change = {"K": cal.K, "dist": cal.dist, "image_size": size}
    key = _intrinsics_key(args.camera)
    return _write(args, {"board": board.spec, **cal.to_json()}, {key: change})


def cmd_eye_in_hand(args) -> dict:
    board, flanges, boards, missing = _station_boards(args)
    methods = list(METHODS) if args.method == "all" else [args.method]
    try:
        results = [eye_in_hand(flanges, boards, m) for m in methods]
    except HandEyeError as exc:
        raise CalibError(f"{exc} ({len(flanges)} stations with the board found)") from None
    best = results[0] if len(results) == 1 else next(r for r in results if r.method == "park")
    out = {
        "T_robot_eih": {"matrix": _matrix_yaml(best.T_robot_eih)},
        "method": best.method,
        "board": board.spec,
        "stations": len(flanges),
        "board_not_found": missing,
        "methods": {
            r.method: {
                "T_robot_eih": {"matrix": _matrix_yaml(r.T_robot_eih)},
                "residual_deg": r.residual_deg,
                "residual_mm": r.residual_mm,
            }
            for r in results
        },
    }
    return _write(args, out, {("T_robot_eih",): best.T_robot_eih})


def cmd_eye_to_hand(args) -> dict:
    board, flanges, boards, missing = _station_boards(args)
    try:
        r = eye_to_hand(flanges, boards, args.method)
    except HandEyeError as exc:
        raise CalibError(f"{exc} ({len(flanges)} stations with the board found)") from None
    out = {
        "T_base_eth": {"matrix": _matrix_yaml(r.T_base_eth)},
        "method": r.method,
        "board": board.spec,
        "stations": len(flanges),
        "board_not_found": missing,
        "residual_deg": r.residual_deg,
        "residual_mm": r.residual_mm,
    }
    return _write(args, out, {_pose_key(args.camera): r.T_base_eth})


def cmd_eye_to_hand_from_eih(args, T_robot_eih: np.ndarray) -> dict:
    board = _board(args.board, for_poses=True)
    eih_images, poses = _stations(_images(args.eih_images), args.poses)
    eth_images = _images(args.eth_images)
    if len(eth_images) != len(eih_images):
        raise CalibError(
            f"{len(eih_images)} eye-in-hand images but {len(eth_images)} guidance images"
        )
    K_eih, dist_eih = _intrinsics(args.eih_intrinsics)
    K_eth, dist_eth = _intrinsics(args.eth_intrinsics)
    eih_found, _ = _detect_all(eih_images, board)
    eth_found, _ = _detect_all(eth_images, board)
    both = [
        i for i in range(len(eih_images)) if eih_found[i] is not None and eth_found[i] is not None
    ]
    if not both:
        raise CalibError("no view where both cameras see the whole board")
    try:
        r = eye_to_hand_from_eih(
            [poses[i] for i in both],
            T_robot_eih,
            [board_pose(eih_found[i], K_eih, dist_eih) for i in both],
            [eth_found[i] for i in both],
            K_eth,
            dist_eth,
        )
    except HandEyeError as exc:
        raise CalibError(str(exc)) from None
    out = {
        "T_base_eth": {"matrix": _matrix_yaml(r.T_base_eth)},
        "method": r.method,
        "board": board.spec,
        "views": len(both),
        "residual_deg": r.residual_deg,
        "residual_mm": r.residual_mm,
        "reprojection_rms_px": r.reprojection_rms_px,
    }
    return _write(args, out, {_pose_key(args.camera): r.T_base_eth})


def _block(key: str, T: np.ndarray, indent: str = "") -> str:
    rows = "".join(f"{indent}    - [{', '.join(f'{x:.9g}' for x in row)}]\n" for row in T)
    return f"{indent}{key}:\n{indent}  matrix:\n{rows}"


def _pose_key(camera: str) -> tuple:
    """The cell config's key of guidance camera ``camera``'s T_base_eth (the first's
    is top-level, a further one's under extra_guidance)."""
    return ("T_base_eth",) if camera == "guidance" else ("extra_guidance", camera, "T_base_eth")


def _intrinsics_key(camera: str) -> tuple:
    """The cell config's key of camera ``camera``'s K and dist: under cameras for the
    first guidance and the inspection camera, under extra_guidance for a further one."""
    if camera in ("guidance", "inspection"):
        return ("cameras", camera)
    return ("extra_guidance", camera, "camera")


def _update_camera(body: str, value: dict, indent: str, path: Path, name: str) -> str:
    """A camera block's text (its lines at ``indent``) with K and dist replaced."""
    res = re.search(rf"^{indent}resolution_px: \[(\d+), (\d+)\]", body, re.M)
    size = tuple(value["image_size"])
    if res and (int(res.group(1)), int(res.group(2))) != size:
        raise CalibError(
            f"{path}: camera {name!r} is {res.group(1)} x {res.group(2)}, "
            f"the images {size[0]} x {size[1]}: not updated"
        )
    rows = "".join(f"{indent}  - [{', '.join(f'{x:.9g}' for x in row)}]\n" for row in value["K"])
    body, n_K = re.subn(
        rf"^{indent}K:\n(?:{indent}  - .*\n)+", f"{indent}K:\n{rows}", body, count=1, flags=re.M
    )
    dist_text = ", ".join(f"{x:.9g}" for x in value["dist"])
    body, n_dist = re.subn(
        rf"^{indent}dist: \[[^\]]*\](.*)\n",
        lambda d: f"{indent}dist: [{dist_text}]{d.group(1)}\n",
        body,
        count=1,
        flags=re.M,
    )
    # Written another way (K in one line, dist as a list of lines), the key would be
    # left as it was while the other changed.
    for key, n, form in (
        ("K", n_K, "'K:' and a line '- [...]' per row"),
        ("dist", n_dist, "'dist: [...]'"),
    ):
        if not n:
            raise CalibError(
                f"{path}: camera {name!r}'s {key} is not written as {form}: not updated"
            )
    return body


def _extra_span(text: str, path: Path, name: str) -> tuple[int, int]:
    """Where extra_guidance's camera ``name`` block lies in the config's text (its
    lines after the name's)."""
    m = re.search(r"^extra_guidance:\n((?:[ \t]+.*\n|\s*\n)+)", text, re.M)
    inner = m and re.search(rf"^  {name}:\n((?:    .*\n|\s*\n)+)", m.group(1), re.M)
    if not inner:
        raise CalibError(f"{path}: no guidance camera {name!r} under extra_guidance")
    start = m.start(1) + inner.start(1)
    return start, start + len(inner.group(1))


def _update_cell(path: Path, changes: dict) -> None:
    """Write the changes into the cell config in place, its comments kept: each
    top-level pose (T_base_eth, T_robot_eih) replaced whole, a camera's K and dist
    replaced, and the same for a further guidance camera under extra_guidance. The
    new file is validated (loaded as a cell) before it replaces the old, which is kept
    beside it as NAME.bak-YYYYmmdd-HHMMSS."""
    from mixline.cell import Cell

    path = Path(path)
    text = path.read_text()
    for key, value in changes.items():
        if key[0] in ("T_base_eth", "T_robot_eih"):
            pattern = re.compile(rf"^{key[0]}:\n(?:[ \t]+.*\n)+", re.M)
            if not pattern.search(text):
                raise CalibError(f"{path}: no top-level {key[0]} to replace")
            text = pattern.sub(lambda _m, k=key[0], T=value: _block(k, T), text, count=1)
        elif key[0] == "extra_guidance":
            a, b = _extra_span(text, path, key[1])
            block = text[a:b]
            if key[2] == "T_base_eth":
                pattern = re.compile(r"^    T_base_eth:\n(?:      .*\n)+", re.M)
                if not pattern.search(block):
                    raise CalibError(f"{path}: guidance camera {key[1]!r} has no T_base_eth")
                block = pattern.sub(
                    lambda _m, T=value: _block("T_base_eth", T, "    "), block, count=1
                )
            else:
                m = re.search(r"^    camera:\n((?:      .*\n|\s*\n)+)", block, re.M)
                if not m:
                    raise CalibError(f"{path}: guidance camera {key[1]!r} has no camera block")
                body = _update_camera(m.group(1), value, "      ", path, key[1])
                block = block[: m.start(1)] + body + block[m.end(1) :]
            text = text[:a] + block + text[b:]
        else:  # ("cameras", name): K and dist of that camera
            name = key[1]
            m = re.search(rf"^  {name}:\n((?:    .*\n|\s*\n)+)", text, re.M)
            if not m:
                raise CalibError(f"{path}: no camera {name!r} under cameras")
            body = _update_camera(m.group(1), value, "    ", path, name)
            text = text[: m.start(1)] + body + text[m.end(1) :]
    check = path.with_name(f"{path.name}.check-{time.time_ns()}.yaml")
    try:
        check.write_text(text)
        Cell.load(check)
    except (ConfigError, ValueError) as exc:
        raise CalibError(
            f"{path}: the updated config would not load ({exc}); left as it was"
        ) from None
    finally:
        check.unlink(missing_ok=True)
    shutil.copy2(path, path.with_name(f"{path.name}.bak-{time.strftime('%Y%m%d-%H%M%S')}"))
    atomic_write_text(path, text)
