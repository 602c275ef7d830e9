"""Headless OpenGL for pyrender: one place that makes ``import pyrender`` work here.

pyrender renders without a screen through OSMesa (Debian's libosmesa6) when
PYOPENGL_PLATFORM is ``osmesa``, which must be set before OpenGL is first imported.
pyrender 0.1.45 still uses ``np.infty``, gone in NumPy 2: whatever computes scene
bounds (shadows among them) fails unless the alias is restored first.

pyrender caches compiled shader programs under a key that holds the current OpenGL
context; under OSMesa that is a new ctypes pointer object on every call, so the cache
never hits: every primitive of every frame compiles its shaders again (about half the
time of a frame) and the programs leak. ``import_pyrender`` keys the cache on the
shader files and defines alone (each renderer has a cache, and a context, of its own).

pyrender also believes OSMesa has no framebuffer objects and then draws straight into
OSMesa's buffer, without multisampling: every edge pixel all or nothing. llvmpipe has
them (OpenGL 4.5), so ``import_pyrender`` lets pyrender use its 4x multisampled
framebuffer: antialiased edges at little cost.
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
    _fix_program_cache(pyrender.shader_program.ShaderProgramCache)
    if os.environ["PYOPENGL_PLATFORM"] == "osmesa":
        from pyrender.platforms import osmesa

        osmesa.OSMesaPlatform.supports_framebuffers = lambda self: True
    return pyrender


def _fix_program_cache(cache_class: type) -> None:
    """Make ShaderProgramCache.get_program hit for the same shaders and defines."""
    if getattr(cache_class, "_mixline_fixed", False):
        return
    get_program, clear = cache_class.get_program, cache_class.clear

    def cached_get_program(
        self, vertex_shader, fragment_shader, geometry_shader=None, defines=None
    ):
        key = (
            vertex_shader,
            fragment_shader,
            geometry_shader,
            tuple(sorted((defines or {}).items())),
        )
        programs = self.__dict__.setdefault("_mixline_programs", {})
        if key not in programs:
            programs[key] = get_program(
                self, vertex_shader, fragment_shader, geometry_shader, defines
            )
        return programs[key]

    def cached_clear(self):
        self.__dict__.pop("_mixline_programs", None)
        clear(self)

    cache_class.get_program = cached_get_program
    cache_class.clear = cached_clear
    cache_class._mixline_fixed = True
