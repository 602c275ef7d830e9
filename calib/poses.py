"""Robot poses and camera intrinsics from files, as calibration reads them.

Pose files (YAML or JSON), the units stated in the file:

    units: mm                       # or m
    poses:                          # one per station, in the images' order
      - [[1, 0, 0, 400], [0, 1, 0, 0], [0, 0, 1, 600], [0, 0, 0, 1]]   # 4x4
      - [400, 0, 600, 0.0, 3.1416, 0.0]     # tx, ty, tz, then an axis-angle (rad)

or one file per station (a glob), matched to the images by the number in the file
names: ``pose: ...`` with ``units``, or ViSP's 6x1 pose (``rows: 6``, ``cols: 1``,
``data: [[tx], [ty], [tz], [tux], [tuy], [tuz]]``: metres and theta-u, as
vpPoseVector writes it). Every pose is returned as a 4x4 in mm.

Intrinsics: mixline's own (``K``, ``dist``, ``image_size``) or ViSP's camera XML
(px, py, u0, v0 and kud, its radial term, OpenCV's k1).
"""

from __future__ import annotations

import glob as globbing
import json
import re
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import yaml

from mixline import se3
from mixline.camera import DIST_LENGTHS


class PoseFileError(ValueError):
    """A pose or intrinsics file that cannot be read; the message names the file."""


def _load(path: Path) -> object:
    try:
        text = path.read_text()
    except OSError as exc:
        raise PoseFileError(f"{path}: cannot read ({exc.strerror or exc})") from None
    try:
        return json.loads(text) if path.suffix.lower() == ".json" else yaml.safe_load(text)
    except (json.JSONDecodeError, yaml.YAMLError) as exc:
        raise PoseFileError(
            f"{path}: not valid {path.suffix[1:].upper() or 'YAML'} ({exc})"
        ) from None


def pose_matrix(value: object, scale: float, where: str) -> np.ndarray:
    """A 4x4 or [tx, ty, tz, rx, ry, rz] (axis-angle, rad), lengths times ``scale``
    (1000 for metres) -> (4, 4) mm."""
    arr = np.asarray(value, dtype=object)
    try:
        if arr.shape == (4, 4):
            T = se3.as_array(where, value, (4, 4)).copy()
            if np.max(np.abs(T[3] - [0, 0, 0, 1])) > 1e-9:
                raise PoseFileError(f"{where}: the last row must be [0, 0, 0, 1]")
            T[:3, :3] = se3.orthonormalise(T[:3, :3])
            T[:3, 3] *= scale
            return T
        if arr.shape in ((6,), (6, 1)):
            v = se3.as_array(where, np.asarray(value, dtype=float).ravel(), (6,))
            return se3.make_T(se3.R_from_axis_angle(v[3:]), v[:3] * scale)
    except (se3.NotARotationError, ValueError) as exc:
        if isinstance(exc, PoseFileError):
            raise
        raise PoseFileError(f"{where}: {exc}") from None
    raise PoseFileError(
        f"{where}: a pose is a 4x4 matrix or [tx, ty, tz, rx, ry, rz], got shape {arr.shape}"
    )


def _scale(data: dict, where: str) -> float:
    units = data.get("units")
    if units not in ("mm", "m"):
        raise PoseFileError(f"{where}: state the units: 'units: mm' or 'units: m'")
    return 1000.0 if units == "m" else 1.0


def _one_station(path: Path) -> np.ndarray:
    data = _load(path)
    if isinstance(data, dict) and data.get("rows") == 6 and data.get("cols") == 1:
        return pose_matrix(data.get("data"), 1000.0, f"{path} (ViSP pose, m)")
    if isinstance(data, dict) and "pose" in data:
        return pose_matrix(data["pose"], _scale(data, str(path)), str(path))
    raise PoseFileError(f"{path}: expected 'units' and 'pose', or ViSP's 6x1 pose")


def station_number(path: Path | str) -> int:
    """The last number in a file's name: franka_pose_rPe_12.yaml -> 12."""
    numbers = re.findall(r"\d+", Path(path).stem)
    if not numbers:
        raise PoseFileError(f"{path}: no number in the file name to match it to an image")
    return int(numbers[-1])


def read_poses(source: Path | str) -> tuple[list[np.ndarray], list[int] | None]:
    """The robot poses of a calibration: (4x4 mm each; the station numbers of the
    files of a glob, None for one file listing them in order)."""
    text = str(source)
    if any(c in text for c in "*?["):
        paths = sorted(globbing.glob(text), key=station_number)
        if not paths:
            raise PoseFileError(f"{text}: no file matches")
        numbers = [station_number(p) for p in paths]
        if len(set(numbers)) != len(numbers):
            raise PoseFileError(f"{text}: two files share a station number")
        return [_one_station(Path(p)) for p in paths], numbers
    path = Path(source)
    data = _load(path)
    if not isinstance(data, dict) or not isinstance(data.get("poses"), list):
        raise PoseFileError(f"{path}: expected 'units' and a list 'poses'")
    scale = _scale(data, str(path))
    return [pose_matrix(p, scale, f"{path}: poses[{i}]") for i, p in enumerate(data["poses"])], None


def read_intrinsics(path: Path | str) -> tuple[np.ndarray, np.ndarray, tuple[int, int] | None]:
    """(K (3, 3), dist (n,) with n in DIST_LENGTHS (ViSP's: 5), image size (w, h) or
    None) from mixline's intrinsics file
    (YAML/JSON: K, dist, image_size) or ViSP's camera XML."""
    path = Path(path)
    if path.suffix.lower() == ".xml":
        try:
            root = ET.parse(path).getroot()
        except (OSError, ET.ParseError) as exc:
            raise PoseFileError(f"{path}: not a readable XML file ({exc})") from None
        model = root.find("camera/model")
        if model is None:
            raise PoseFileError(f"{path}: no camera/model (not ViSP's camera XML?)")

        def number(tag: str, default: float | None = None) -> float:
            node = model.find(tag)
            if node is None or node.text is None:
                if default is None:
                    raise PoseFileError(f"{path}: camera/model/{tag} missing")
                return default
            try:
                return float(node.text)
            except ValueError:
                raise PoseFileError(f"{path}: camera/model/{tag} is not a number") from None

        K = np.array([[number("px"), 0, number("u0")], [0, number("py"), number("v0")], [0, 0, 1]])
        dist = np.array([number("kud", 0.0), 0, 0, 0, 0], float)
        w, h = root.find("camera/image_width"), root.find("camera/image_height")
        size = None
        if w is not None and h is not None:
            try:
                size = (int(w.text), int(h.text))
            except (TypeError, ValueError):
                raise PoseFileError(
                    f"{path}: camera/image_width and height must be whole numbers"
                ) from None
        return K, dist, size
    data = _load(path)
    if not isinstance(data, dict) or "K" not in data:
        raise PoseFileError(f"{path}: expected K (3x3) and dist")
    try:
        K = se3.as_array(f"{path}: K", data["K"], (3, 3))
        dist = np.asarray(data.get("dist", [0.0] * 5), float).ravel()
    except (TypeError, ValueError) as exc:
        raise PoseFileError(str(exc)) from None
    if dist.size not in DIST_LENGTHS or not np.all(np.isfinite(dist)):
        raise PoseFileError(
            f"{path}: dist must be {', '.join(map(str, DIST_LENGTHS))} finite numbers "
            f"(OpenCV's), got {dist.size}"
        )
    size = data.get("image_size")
    if size is not None and not (
        isinstance(size, (list, tuple))
        and len(size) == 2
        and all(isinstance(v, int) and not isinstance(v, bool) and v > 0 for v in size)
    ):
        raise PoseFileError(f"{path}: image_size must be [width, height] in pixels, got {size!r}")
    return K, dist, tuple(size) if size is not None else None
