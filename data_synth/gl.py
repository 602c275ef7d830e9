"""Headless OpenGL for pyrender: one place that makes ``import pyrender`` work here.

pyrender renders without a screen through OSMesa (Debian's libosmesa6) when
PYOPENGL_PLATFORM is ``osmesa``, which must be set before OpenGL is first imported.
pyrender 0.1.45 still uses ``np.infty``, gone in NumPy 2: whatever computes scene
bounds (shadows among them) fails unless the alias is restored first.

PyOpenGL keeps per-context data (and pyrender its shader cache) in dicts keyed by the
current context; under OSMesa that is a new ctypes pointer object on every call, with
the same hash but never equal to the last. So pyrender's cache never hit (every
primitive of every frame compiled its shaders again: half the time of a frame) and
PyOpenGL's dict grew by one entry per call, all in one hash bucket: each frame slower
than the one before (4x slower after 1,500 images). ``import_pyrender`` makes the
context key its address, and keys pyrender's cache on shader files and defines.

pyrender also believes OSMesa has no framebuffer objects and then draws straight into
OSMesa's buffer, without multisampling: every edge pixel all or nothing. llvmpipe has
them (OpenGL 4.5), so ``import_pyrender`` lets pyrender use its 4x multisampled
framebuffer: antialiased edges at little cost.

Shadows: pyrender's fragment shader filters each directional shadow with 3 x 3
bilinear comparisons (36 shadow-map reads per pixel per light), which on a software
renderer costs more than the rest of the frame. ``import_pyrender`` has it use one
bilinear comparison (4 reads); the shadow's edge is a texel wide instead of three. Its
shadow maps are 2048 x 2048 px, drawn for every frame: SHADOW_MAP_PX makes them 1024
(pyrender reads the size from one constant in two modules, for the texture and for the
viewport that draws it: both must change together).
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from pathlib import Path
from types import ModuleType

import numpy as np

#: Side of the directional lights' shadow maps, px (pyrender's default: 2048).
SHADOW_MAP_PX = 1024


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
    _stable_context_key()
    _fix_program_cache(pyrender.shader_program.ShaderProgramCache, _cheap_shadow_shader(pyrender))
    pyrender.light.SHADOW_TEX_SZ = pyrender.renderer.SHADOW_TEX_SZ = SHADOW_MAP_PX
    if os.environ["PYOPENGL_PLATFORM"] == "osmesa":
        from pyrender.platforms import osmesa

        osmesa.OSMesaPlatform.supports_framebuffers = lambda self: True
    return pyrender


_PCF_LOOP = """    float result = 0.0;
    for(int x=-1; x<=1; x++){
        for(int y=-1; y<=1; y++){
            vec2 off = vec2(x,y)/size;
            result += texture2DShadowLerp(depths, size, uv+off, compare);
        }
    }
    return result/9.0;"""


def _stable_context_key() -> None:
    """OpenGL.contextdata.getContext returns the context's address, not a fresh pointer."""
    import ctypes

    from OpenGL import contextdata

    if getattr(contextdata.getContext, "_mixline", False):
        return
    get_context = contextdata.getContext

    def stable_get_context(context=None):
        context = get_context(context)
        if isinstance(context, ctypes._Pointer):
            return ctypes.cast(context, ctypes.c_void_p).value
        return context

    stable_get_context._mixline = True
    contextdata.getContext = stable_get_context


def _cheap_shadow_shader(pyrender: ModuleType) -> str | None:
    """Path of pyrender's mesh.frag with one bilinear shadow comparison instead of 3 x 3,
    written once to the temp folder; None (keep pyrender's) if its shader is not the one
    this was written for."""
    source = (Path(pyrender.__file__).parent / "shaders" / "mesh.frag").read_text()
    if _PCF_LOOP not in source:
        return None
    patched = source.replace(
        _PCF_LOOP, "    return texture2DShadowLerp(depths, size, uv, compare);"
    )
    digest = hashlib.sha256(patched.encode()).hexdigest()[:12]
    path = Path(tempfile.gettempdir()) / f"mixline-shaders-{digest}" / "mesh.frag"
    if not path.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f"mesh.frag.tmp-{os.getpid()}")
        tmp.write_text(patched)
        os.replace(tmp, path)
    return str(path)


def _fix_program_cache(cache_class: type, mesh_frag: str | None) -> None:
    """Make ShaderProgramCache.get_program hit for the same shaders and defines, and
    take mesh.frag from ``mesh_frag`` when given (an absolute path wins os.path.join)."""
    if getattr(cache_class, "_mixline_fixed", False):
        return
    get_program, clear = cache_class.get_program, cache_class.clear

    def cached_get_program(
        self, vertex_shader, fragment_shader, geometry_shader=None, defines=None
    ):
        if mesh_frag and fragment_shader == "mesh.frag":
            fragment_shader = mesh_frag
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
