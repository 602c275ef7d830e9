"""Headless OpenGL for pyrender: one place that makes ``import pyrender`` work here.

pyrender renders without a screen through OSMesa (Debian's libosmesa6) when
PYOPENGL_PLATFORM is ``osmesa``, which must be set before OpenGL is first imported.
pyrender 0.1.45 still uses ``np.infty``, gone in NumPy 2: whatever computes scene
bounds (shadows among them) fails unless the alias is restored first.
"""

from __future__ import annotations

import os
from types import ModuleType

import numpy as np


def import_pyrender() -> ModuleType:
    """pyrender, ready for offscreen rendering through OSMesa (unless told otherwise)."""
    if not os.environ.get("PYOPENGL_PLATFORM"):
        os.environ["PYOPENGL_PLATFORM"] = "osmesa"
    if not hasattr(np, "infty"):
        np.infty = np.inf  # type: ignore[attr-defined]
    try:
        import pyrender
    except ImportError as exc:  # missing package or a broken OpenGL binding
        raise RuntimeError(
            f"pyrender cannot be imported ({exc}); run scripts/setup.sh, which installs "
            "libosmesa6, pyrender and PyOpenGL 3.1.10"
        ) from exc
    return pyrender
