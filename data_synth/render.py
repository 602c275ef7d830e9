"""Rendering a scene through a calibrated camera with pyrender (OpenGL, headless).

The rest of mixline speaks OpenCV: camera x right, y down, z forward, pixel (0, 0) at
the centre of the top-left pixel. pyrender speaks OpenGL: the camera looks down its
-z with y up, and a pixel's centre is half a pixel into it. ``gl_camera_pose`` and
``gl_intrinsics`` are the one place that converts between the two.

Lens distortion: OpenGL draws a pinhole image. ``LensMap`` renders a pinhole camera
with the same focal length, large enough to cover every pixel of the real (distorted)
image, then resamples it: for each output pixel, the pinhole pixel that the lens
images there (cv2.undistortPoints). Colour is resampled bilinearly (the render is
already antialiased by 4x multisampling); depth takes the nearest pixel.

Windows: ``LensMap.window`` maps a rectangle of the real image from a rectangle of the
same pinhole grid, shifted by whole pixels, so a window renders what the full image
holds there (up to rounding), for a fraction of the cost: full-resolution patches
around the corners, for instance.
"""

from __future__ import annotations

import copy
from collections import OrderedDict
from dataclasses import dataclass, field

import cv2
import numpy as np

from data_synth.gl import import_pyrender
from data_synth.meshes import Part
from mixline import se3
from mixline.camera import Camera

#: OpenCV camera frame -> OpenGL camera frame (x kept, y and z turned round).
GL_FROM_CV = np.diag([1.0, -1.0, -1.0, 1.0])
Z_NEAR_MM, Z_FAR_MM = 50.0, 20000.0


def gl_camera_pose(T_world_cam: np.ndarray) -> np.ndarray:
    """(4, 4) pose of an OpenCV camera (z forward, y down) -> the pose pyrender wants for
    the same camera (z backward, y up). The only frame conversion in mixline."""
    return se3.compose(se3.as_array("T_world_cam", T_world_cam, (4, 4)), GL_FROM_CV)


def gl_intrinsics(K: np.ndarray) -> tuple[float, float, float, float]:
    """OpenCV K (pixel centres at integers) -> pyrender's (fx, fy, cx, cy), whose pixel
    centres lie at half-integers: the principal point moves by +0.5 px."""
    return float(K[0, 0]), float(K[1, 1]), float(K[0, 2]) + 0.5, float(K[1, 2]) + 0.5


# -- what a scene is made of ----------------------------------------------------------------


@dataclass(frozen=True)
class Look:
    """How a part looks: linear RGB in [0, 1], PBR roughness and metallic, and an optional
    (H, W, 3) uint8 texture, repeated every texture_mm when the part has no uv."""

    rgb: tuple[float, float, float]
    roughness: float = 0.6
    metallic: float = 0.0
    texture: np.ndarray | None = field(default=None, compare=False)
    texture_mm: float = 500.0


@dataclass(frozen=True)
class Placed:
    """A part placed in the world: T_world_part (4, 4), mm."""

    part: Part
    T_world_part: np.ndarray
    look: Look


@dataclass(frozen=True)
class Light:
    """A light at position_mm aiming at target_mm (world, mm).

    kind: "directional" (a distant source from that direction; the only kind that
    casts shadows here), "point" or "spot". intensity: relative, 1 is a well-lit hall.
    """

    kind: str
    position_mm: np.ndarray
    target_mm: np.ndarray
    rgb: tuple[float, float, float]
    intensity: float


@dataclass
class SceneSpec:
    """Everything to draw, in the world frame (the robot base for the cell)."""

    placed: list[Placed]
    lights: list[Light]
    ambient: float = 0.2
    background: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class View:
    """A rendered image in the real (distorted) camera.

    colour: (H, W, 3) float32 RGB in [0, 1]. depth_mm: (H, W) float32, each pixel's depth
    along the optical axis (OpenCV z), 0 where nothing was hit.
    """

    colour: np.ndarray
    depth_mm: np.ndarray


# -- lens ---------------------------------------------------------------------------------


class LensMap:
    """The pinhole camera to render and the resampling that applies the lens distortion.

    camera: the real camera (its K, dist and image size).
    K_pinhole (3, 3), size_pinhole (width, height): what OpenGL renders.
    """

    def __init__(self, camera: Camera, pad_px: int = 3) -> None:
        self.camera = camera
        w, h = camera.width_px, camera.height_px
        u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
        xy = self._rays(u, v)
        fx, fy = camera.K[0, 0], camera.K[1, 1]
        lo, hi = xy.min(axis=0), xy.max(axis=0)
        cx = -fx * lo[0] + pad_px
        cy = -fy * lo[1] + pad_px
        self.size_pinhole = (
            int(np.ceil(fx * (hi[0] - lo[0]))) + 2 * pad_px + 1,
            int(np.ceil(fy * (hi[1] - lo[1]))) + 2 * pad_px + 1,
        )
        self.K_pinhole = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
        self.map_x = (fx * xy[:, 0] + cx).reshape(h, w).astype(np.float32)
        self.map_y = (fy * xy[:, 1] + cy).reshape(h, w).astype(np.float32)

    def window(
        self, u0: int, v0: int, width: int, height: int, at_least: tuple[int, int] = (0, 0)
    ) -> LensMap:
        """The map of the real image's pixels u0..u0 + width - 1, v0..v0 + height - 1
        (a window, which may reach past the image), rendered from a window of the same
        pinhole grid that starts at a whole pixel and is at least ``at_least`` (width,
        height) pinhole pixels (a renderer keeps one size)."""
        if width < 1 or height < 1:
            raise ValueError(f"a window needs a positive size, got {width} x {height}")
        u = np.arange(u0, u0 + width, dtype=np.float64)
        v = np.arange(v0, v0 + height, dtype=np.float64)
        map_x, map_y = self._pinhole_of(*np.meshgrid(u, v))
        x0 = int(np.floor(map_x.min())) - 2
        y0 = int(np.floor(map_y.min())) - 2
        size = (
            max(int(np.ceil(map_x.max())) + 3 - x0, at_least[0]),
            max(int(np.ceil(map_y.max())) + 3 - y0, at_least[1]),
        )
        sub = copy.copy(self)
        sub.K_pinhole = self.K_pinhole.copy()
        sub.K_pinhole[:2, 2] -= (x0, y0)
        sub.size_pinhole = size
        # Rounded to float32 first, as the full map is: then the whole-pixel shift is
        # exact, and the nearest pixel (depth) the same as the full image's.
        sub.map_x = map_x.astype(np.float32) - np.float32(x0)
        sub.map_y = map_y.astype(np.float32) - np.float32(y0)
        return sub

    def _rays(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Real pixels (any shape) -> (N, 2) the undistorted rays (x / z, y / z) they see."""
        uv = np.stack([u.ravel(), v.ravel()], axis=1).reshape(-1, 1, 2)
        criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12)
        xy = cv2.undistortPoints(uv, self.camera.K, self.camera.dist, criteria=criteria)
        return xy.reshape(-1, 2)

    def _pinhole_of(self, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Real pixels (any shape) -> where the lens takes them from in the pinhole grid."""
        xy = self._rays(u, v)
        K = self.K_pinhole
        return (
            (K[0, 0] * xy[:, 0] + K[0, 2]).reshape(u.shape),
            (K[1, 1] * xy[:, 1] + K[1, 2]).reshape(u.shape),
        )

    def apply(self, image: np.ndarray, nearest: bool = False) -> np.ndarray:
        """A pinhole render (size_pinhole) -> the real camera's image (its size)."""
        flag = cv2.INTER_NEAREST if nearest else cv2.INTER_LINEAR
        return cv2.remap(image, self.map_x, self.map_y, flag, borderMode=cv2.BORDER_CONSTANT)


# -- the renderer ---------------------------------------------------------------------------


class Renderer:
    """Draws SceneSpecs through cameras; keeps its OpenGL context, lens maps and uploaded
    meshes between calls (one per process: OSMesa contexts are not shared)."""

    def __init__(self) -> None:
        self._pyrender = import_pyrender()
        self._offscreen = None
        self._size = None
        self._lens: dict[tuple, LensMap] = {}
        # Uploaded meshes and textures, least recently used first: parts that come back
        # (the units, the belt) keep their buffers, one-off parts age out.
        self._meshes: OrderedDict[tuple, tuple[Part, object]] = OrderedDict()
        self._textures: OrderedDict[int, tuple[np.ndarray, object]] = OrderedDict()

    def close(self) -> None:
        if self._offscreen is not None:
            self._offscreen.delete()
            self._offscreen = None

    def __enter__(self) -> Renderer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def lens(self, camera: Camera) -> LensMap:
        key = (camera.width_px, camera.height_px, camera.K.tobytes(), camera.dist.tobytes())
        if key not in self._lens:
            self._lens[key] = LensMap(camera)
        return self._lens[key]

    def render(
        self,
        scene: SceneSpec,
        camera: Camera,
        T_world_cam: np.ndarray,
        *,
        shadows: bool = False,
        flat: bool = False,
        supersample: int = 1,
        window: tuple[int, int, int, int] | None = None,
    ) -> View:
        """Draw ``scene`` as seen by ``camera`` at T_world_cam (4, 4, OpenCV frame, mm).

        shadows: directional lights cast shadows. flat: no lighting, each part in its
        base colour (masks, checks). supersample: draw at this many times the resolution
        and average down (module docstring). window: (u0, v0, width, height) of the
        camera's image to draw alone (LensMap.window); the View then holds that window.
        """
        pyr = self._pyrender
        ss = int(supersample)
        if ss < 1:
            raise ValueError(f"supersample must be a whole number >= 1, got {supersample}")
        lens = self.lens(camera)
        if window is not None:
            lens = lens.window(*window)
            # A new size is a new OpenGL context: windows share the one there is when it
            # fits them and is not much larger.
            need = np.array(lens.size_pinhole)
            held = np.array(self._size or (0, 0)) // ss
            if np.all(held >= need) and held.prod() <= 4 * need.prod():
                lens = self.lens(camera).window(*window, at_least=tuple(held))
        K = lens.K_pinhole.copy()
        K[:2, :2] *= ss
        K[:2, 2] = (K[:2, 2] + 0.5) * ss - 0.5  # the same pixel centres at s times the size
        fx, fy, cx, cy = gl_intrinsics(K)
        gl_scene = _ordered_scene_class(pyr)(
            bg_color=[*scene.background, 1.0], ambient_light=[scene.ambient] * 3
        )
        used: set[tuple] = set()
        for i, placed in enumerate(scene.placed):
            gl_scene.add(self._mesh(placed, used), name=f"{i:06d}", pose=placed.T_world_part)
        gl_scene.add(
            pyr.IntrinsicsCamera(fx, fy, cx, cy, znear=Z_NEAR_MM, zfar=Z_FAR_MM),
            pose=gl_camera_pose(T_world_cam),
        )
        for i, light in enumerate(scene.lights):
            self._add_light(gl_scene, light, f"{i:06d}")
        flags = pyr.RenderFlags.NONE
        if shadows:
            flags |= pyr.RenderFlags.SHADOWS_DIRECTIONAL
        if flat:
            flags |= pyr.RenderFlags.FLAT
        w, h = lens.size_pinhole
        colour, depth = self._offscreen_for((w * ss, h * ss)).render(gl_scene, flags=flags)
        colour = colour[..., :3].astype(np.float32) / 255.0
        if ss > 1:
            colour = cv2.resize(colour, (w, h), interpolation=cv2.INTER_AREA)
            nearest = np.where(depth > 0, depth, np.inf).reshape(h, ss, w, ss).min(axis=(1, 3))
            depth = np.where(np.isfinite(nearest), nearest, 0.0).astype(np.float32)
        colour = lens.apply(colour)
        return View(colour=colour, depth_mm=lens.apply(depth, nearest=True))

    # -- internals ------------------------------------------------------------------------

    def _offscreen_for(self, size: tuple[int, int]):
        if self._size != size:
            self.close()
            self._offscreen = self._pyrender.OffscreenRenderer(*size)
            self._size = size
        return self._offscreen

    def _mesh(self, placed: Placed, used: set[tuple]):
        """The pyrender Mesh of a part with its look; a part's buffers are built once."""
        pyr = self._pyrender
        key = (id(placed.part), placed.look.texture is not None, placed.look.texture_mm)
        cached = self._meshes.get(key)
        if cached is None or cached[0] is not placed.part or key in used:
            primitive = pyr.Primitive(**_flat_arrays(placed.part, placed.look), mode=4)
            cached = (placed.part, pyr.Mesh(primitives=[primitive]))
            if key not in used:
                self._meshes[key] = cached
                _trim(self._meshes)
        self._meshes.move_to_end(key)
        used.add(key)
        mesh = cached[1]
        mesh.primitives[0].material = self._material(placed.look)
        return mesh

    def _material(self, look: Look):
        pyr = self._pyrender
        texture = None
        if look.texture is not None:
            key = id(look.texture)
            cached = self._textures.get(key)
            if cached is None or cached[0] is not look.texture:
                # RGBA: OpenGL reads RGB rows in 4-byte steps, so an RGB image whose
                # width is not a multiple of 4 would be read skewed (and past its end).
                rgba = np.dstack([look.texture, np.full(look.texture.shape[:2], 255, np.uint8)])
                cached = (look.texture, pyr.Texture(source=rgba, source_channels="RGBA"))
                self._textures[key] = cached
                _trim(self._textures)
            self._textures.move_to_end(key)
            texture = cached[1]
        return pyr.MetallicRoughnessMaterial(
            baseColorFactor=[*look.rgb, 1.0],
            metallicFactor=float(look.metallic),
            roughnessFactor=float(look.roughness),
            baseColorTexture=texture,
        )

    def _add_light(self, gl_scene, light: Light, name: str) -> None:
        pyr = self._pyrender
        position = np.asarray(light.position_mm, float)
        pose = _light_pose(position, np.asarray(light.target_mm, float))
        rgb = list(light.rgb)
        if light.kind == "directional":
            gl_light = pyr.DirectionalLight(color=rgb, intensity=3.0 * light.intensity)
        else:
            distance = np.linalg.norm(np.asarray(light.target_mm, float) - position)
            # pyrender's point and spot lights fall off as 1 / d^2 (d in mm).
            power = 3.0 * light.intensity * distance**2
            if light.kind == "point":
                gl_light = pyr.PointLight(color=rgb, intensity=power)
            elif light.kind == "spot":
                gl_light = pyr.SpotLight(
                    color=rgb, intensity=power, innerConeAngle=0.35, outerConeAngle=0.7
                )
            else:
                raise ValueError(f"unknown light kind {light.kind!r}")
        gl_scene.add(gl_light, name=name, pose=pose)


_ORDERED_SCENE: list[type] = []


def _ordered_scene_class(pyr) -> type:
    """pyrender.Scene whose mesh and light nodes come in the order they were added (by
    name). pyrender keeps them in sets, so draw order (which surface wins a depth tie)
    and the order lights are summed in would follow memory addresses: the same scene
    could render a grey level differently from one run to the next."""
    if not _ORDERED_SCENE:

        class OrderedScene(pyr.Scene):
            @property
            def mesh_nodes(self):
                return sorted(self._mesh_nodes, key=lambda n: n.name)

            @property
            def light_nodes(self):
                nodes = self._point_light_nodes | self._spot_light_nodes
                return sorted(nodes | self._directional_light_nodes, key=lambda n: n.name)

        _ORDERED_SCENE.append(OrderedScene)
    return _ORDERED_SCENE[0]


def _trim(cache: OrderedDict, size: int = 256) -> None:
    while len(cache) > size:
        cache.popitem(last=False)


def _light_pose(position: np.ndarray, target: np.ndarray) -> np.ndarray:
    """pyrender lights shine along their -z: the pose that aims one from position to target."""
    back = position - target
    z = back / np.linalg.norm(back)
    up = np.array([0.0, 0.0, 1.0]) if abs(z[2]) < 0.99 else np.array([1.0, 0.0, 0.0])
    x = np.cross(up, z)
    x /= np.linalg.norm(x)
    return se3.make_T(np.column_stack([x, np.cross(z, x), z]), position)


def _flat_arrays(part: Part, look: Look) -> dict:
    """Per-face vertex arrays (flat shading) with texture coordinates: the part's own uv,
    or for a textured look a projection on the plane most facing each triangle."""
    mesh = part.mesh
    faces = mesh.faces
    positions = mesh.vertices[faces].reshape(-1, 3).astype(np.float32)
    normals = np.repeat(mesh.face_normals, 3, axis=0).astype(np.float32)
    out = {"positions": positions, "normals": normals, "indices": None}
    if part.uv is not None:
        out["texcoord_0"] = np.asarray(part.uv, np.float32)[faces].reshape(-1, 2)
    elif look.texture is not None:
        axis = np.argmax(np.abs(normals), axis=1)
        keep = np.array([[1, 2], [0, 2], [0, 1]])[axis]
        uv = np.take_along_axis(positions, keep, axis=1) / look.texture_mm
        out["texcoord_0"] = uv.astype(np.float32)
    return out


def render_view(scene: SceneSpec, camera: Camera, T_world_cam: np.ndarray, **kwargs) -> View:
    """Render one view with a renderer of its own (for many views, keep a Renderer)."""
    with Renderer() as renderer:
        return renderer.render(scene, camera, T_world_cam, **kwargs)
