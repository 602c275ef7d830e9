"""Writing files so that a crash or a power cut never leaves half of one."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np


def json_safe(value: Any) -> Any:
    """value with numpy arrays, scalars and bools as plain Python, NaN and infinities as
    None (they are not JSON), floats rounded to 12 decimals (drops 1e-17 noise, keeps
    FK -> IK round trips exact)."""
    if isinstance(value, np.ndarray):
        return json_safe(value.tolist())
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, (float, np.floating)):
        if not np.isfinite(value):
            return None
        v = round(float(value), 12)
        return 0.0 if v == 0 else v
    if isinstance(value, np.bool_):
        return bool(value)
    return value


def atomic_write_bytes(path: Path | str, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file and a rename (never half a file)."""
    path = Path(path)
    tmp = path.with_name(f"{path.name}.tmp-{os.getpid()}")
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())  # on disk before the name points at it (power loss)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def atomic_write_text(path: Path | str, text: str) -> None:
    atomic_write_bytes(path, text.encode())


def atomic_write_json(path: Path | str, obj: object, indent: int | None = None) -> None:
    """JSON (compact unless ``indent``) with NaN and infinities refused: they are not JSON."""
    separators = (",", ":") if indent is None else None
    text = json.dumps(obj, separators=separators, indent=indent, allow_nan=False)
    atomic_write_text(path, text + "\n")


class ImageFileError(ValueError):
    """An image file that cannot be read (empty, or not an image); names the file."""


def read_image(path: Path | str, grey: bool = False):
    """An image file as OpenCV reads it: grey, BGR or BGRA, 8 or 16 bit as stored, or
    (``grey``) 8-bit grey. ImageFileError for an empty file or a non-image."""
    import cv2

    path = Path(path)
    if path.stat().st_size == 0:
        raise ImageFileError(f"{path}: the file is empty")
    image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE if grey else cv2.IMREAD_UNCHANGED)
    if image is None:
        raise ImageFileError(f"{path}: not an image OpenCV can read")
    return image
