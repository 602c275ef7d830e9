"""Random scenes of the mixed line under the guidance camera, and their labels.

A ``Synthesizer`` turns (seed, index) into one image and its labels. Everything an
image depends on is drawn from ``np.random.default_rng([seed, 0, index])`` and from
texture and shape pools drawn from ``[seed, 1, k]`` (the seed alone), so image i is the
same whichever worker renders it and whether or not the run was interrupted.

Frames: the world is the robot base (cell.md); the belt frame has x along travel and
z up, its surface at z = 0; the unit's object frame is cell.md's.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from data_synth import meshes, textures
from data_synth.config import SynthSetup
from data_synth.meshes import Part
from data_synth.render import Light, Look, Placed, Renderer, SceneSpec, View
from data_synth.sensor import SensorParams, expose, to_grey
from mixline import se3
from mixline.camera import Camera, scaled_camera
from mixline.cell import Cell, T_belt_object_on_belt
from mixline.config import CORNER_NAMES, Product

#: A corner counts as occluded when something is this much nearer the camera than it.
OCCLUSION_TOLERANCE_MM = 5.0
#: How far around a corner corner_labels looks for an occluder's pixels (clearance_px).
CLEARANCE_RADIUS_PX = 32
#: The belt runs this much wider than the usable area on each side, to its rails.
BELT_MARGIN_MM = 70.0
#: Each rail: this wide beyond the belt's edge, its top this high over the belt.
RAIL_WIDTH_MM, RAIL_TOP_MM = 70.0, 60.0
FLOOR_Z_MM = -860.0


@dataclass(frozen=True)
class Corners:
    """Labels of one unit: uv_px (4, 2) distorted pixels (TL, TR, BR, BL), visibility (4,)
    2 visible, 1 occluded, 0 outside the image (COCO), depth_mm (4,) camera z,
    clearance_px (4,) distance from each corner to the nearest pixel of something over
    it (inf: nothing within CLEARANCE_RADIUS_PX, or no depth; nan: outside the image)."""

    uv_px: np.ndarray
    visibility: np.ndarray
    depth_mm: np.ndarray
    clearance_px: np.ndarray


@dataclass
class Sample:
    """One drawn scene before rendering.

    T_base_eth: the camera pose that renders it (nominal calibration + its error).
    product / T_base_object: the unit, or None for an empty image.
    """

    index: int
    scene: SceneSpec
    shadows: bool
    T_base_eth: np.ndarray
    product: Product | None
    T_base_object: np.ndarray | None
    sensor: SensorParams
    rng: np.random.Generator

    @property
    def T_eth_object(self) -> np.ndarray | None:
        if self.T_base_object is None:
            return None
        return se3.compose(se3.invert(self.T_base_eth), self.T_base_object)


def corner_labels(
    camera: Camera, T_eth_object: np.ndarray, product: Product, depth_mm: np.ndarray | None
) -> Corners:
    """The four top-plate corners in the image, with COCO visibility.

    depth_mm: (H, W) the rendered depth (0 = nothing); a corner inside the image is
    occluded when the depth at its pixel is more than OCCLUSION_TOLERANCE_MM nearer;
    its clearance is the distance from the corner to the nearest such pixel (centres).
    Without a depth image, every corner inside the image counts as visible.
    """
    xyz_eth = se3.transform_points(T_eth_object, product.top_plate_corners_mm)
    z = xyz_eth[:, 2]
    visibility = np.zeros(4, int)
    uv = np.full((4, 2), np.nan)
    front = z > 0
    if np.any(front):
        uv[front] = camera.project(xyz_eth[front])
    inside = front & camera.in_image(np.nan_to_num(uv, nan=-1e9))
    visibility[inside] = 2
    clearance = np.where(inside, np.inf, np.nan)
    if depth_mm is not None:
        h, w = depth_mm.shape
        for k in np.flatnonzero(inside):
            # The pixel holding the corner (u = w - 0.5 is still the last column's).
            col, row = np.clip(np.floor(uv[k] + 0.5).astype(int), 0, [w - 1, h - 1])
            d = depth_mm[row, col]
            if 0 < d < z[k] - OCCLUSION_TOLERANCE_MM:
                visibility[k] = 1
            clearance[k] = _clearance_px(depth_mm, uv[k], z[k] - OCCLUSION_TOLERANCE_MM)
    return Corners(uv_px=uv, visibility=visibility, depth_mm=z, clearance_px=clearance)


def _clearance_px(depth_mm: np.ndarray, uv_px: np.ndarray, nearer_than_mm: float) -> float:
    """Distance (px) from uv_px (2,) to the nearest pixel centre of depth_mm (H, W) with
    0 < depth < nearer_than_mm, within CLEARANCE_RADIUS_PX (inf if none)."""
    h, w = depth_mm.shape
    r = CLEARANCE_RADIUS_PX
    c0, r0 = np.floor(uv_px + 0.5).astype(int)
    cols = np.arange(max(c0 - r, 0), min(c0 + r + 1, w))
    rows = np.arange(max(r0 - r, 0), min(r0 + r + 1, h))
    if cols.size == 0 or rows.size == 0:
        return float("inf")
    patch = depth_mm[np.ix_(rows, cols)]
    near = (patch > 0) & (patch < nearer_than_mm)
    if not near.any():
        return float("inf")
    # Pixel centres lie at integer coordinates (u = col), as in the corner's pixel above.
    dv, du = np.nonzero(near)
    d = np.hypot(cols[du] - uv_px[0], rows[dv] - uv_px[1])
    d = d[d <= r]
    return float(d.min()) if d.size else float("inf")


def kelvin_rgb(kelvin: float) -> tuple[float, float, float]:
    """Approximate linear RGB of a light of colour temperature ``kelvin`` (max channel 1)."""
    t = np.clip(kelvin, 1500.0, 12000.0) / 100.0
    r = 1.0 if t <= 66 else 1.29294 * (t - 60) ** -0.1332
    g = 0.39008 * np.log(t) - 0.63184 if t <= 66 else 1.12989 * (t - 60) ** -0.0755
    b = 1.0 if t >= 66 else (0.0 if t <= 19 else 0.54321 * np.log(t - 10) - 1.19625)
    rgb = np.clip([r, g, b], 0.0, 1.0)
    return tuple(float(c) for c in rgb / rgb.max())


def rectangles_overlap(a_xy: np.ndarray, b_xy: np.ndarray) -> bool:
    """Do two convex quadrilaterals (4, 2) overlap? (separating-axis test)"""
    for poly in (a_xy, b_xy):
        edges = np.roll(poly, -1, axis=0) - poly
        for e in edges:
            n = np.array([-e[1], e[0]])
            pa, pb = a_xy @ n, b_xy @ n
            if pa.max() < pb.min() or pb.max() < pa.min():
                return False
    return True


class TexturePool:
    """Textures drawn once from the dataset's seed, shared by every image and worker."""

    def __init__(self, seed: int, size: int = 6) -> None:
        rng = np.random.default_rng([seed, 1, 0])  # image streams are [seed, 0, index]
        self.belt = [textures.belt(rng) for _ in range(size)]
        self.floor = [textures.concrete(rng) for _ in range(size)]
        self.cardboard = [textures.cardboard(rng) for _ in range(size)]
        self.label = [textures.label(rng) for _ in range(size)]
        self.sticker = textures.sticker()

    def pick(self, rng: np.random.Generator, name: str) -> np.ndarray:
        pool = getattr(self, name)
        return pool[rng.integers(len(pool))]


class Synthesizer:
    """Draws and renders guidance-camera images for one synth config and seed."""

    def __init__(self, setup: SynthSetup, seed: int) -> None:
        self.setup = setup
        self.config = setup.config
        self.seed = int(seed)
        self.cell = Cell.from_config(setup.cell_config)
        self.camera = setup.guidance
        self.products = [setup.catalogue.get(n) for n in setup.product_names]
        self.all_products = list(setup.catalogue.products)
        self._parts = {
            p.name: meshes.merged_by_kind(meshes.product_parts(p) + meshes.sticker_parts(p))
            for p in self.all_products
        }
        self.textures = TexturePool(self.seed)
        self._top_faces = {
            p.name: textures.top_face(p.width_mm, p.depth_mm, p.top_plate.marks)
            for p in self.all_products
        }
        # Shapes of the things around the unit, drawn once from the seed like the
        # textures: each image picks and places some (their buffers are uploaded once).
        pool_rng = np.random.default_rng([self.seed, 1, 1])
        self._pool = {
            "carton": [meshes.carton(pool_rng) for _ in range(16)],
            "cable": [meshes.cable(pool_rng) for _ in range(8)],
            "hanging": [meshes.cable(pool_rng, 2500.0, hanging=True) for _ in range(6)],
            "tool": [meshes.tool(pool_rng) for _ in range(10)],
            "clutter": [meshes.floor_clutter(pool_rng) for _ in range(16)],
        }
        # The belt spans the usable area's width and a margin (1240 mm for the cell's).
        half = float(np.max(np.abs(self.cell.usable_area_mm[1]))) + BELT_MARGIN_MM
        self.belt_half_width_mm = half
        self._static = [
            Part(
                "belt",
                meshes.box([-3500, -half, -30], [3500, half, 0]),
                "belt",
            ),
            Part(
                "rail",
                meshes.box([-3500, -half - RAIL_WIDTH_MM, -80], [3500, -half, RAIL_TOP_MM]),
                "rail",
            ),
            Part(
                "rail",
                meshes.box([-3500, half, -80], [3500, half + RAIL_WIDTH_MM, RAIL_TOP_MM]),
                "rail",
            ),
            Part(
                "floor",
                # As much floor as the camera sees (about +-2.2 x 1.7 m at floor level):
                # a directional light's shadow map spans the whole scene.
                meshes.box([-3500, -3000, FLOOR_Z_MM - 20], [3500, 3000, FLOOR_Z_MM]),
                "floor",
            ),
        ]
        self._renderer: Renderer | None = None

    @property
    def renderer(self) -> Renderer:
        if self._renderer is None:
            self._renderer = Renderer()
        return self._renderer

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # -- drawing a scene --------------------------------------------------------------------

    def sample(self, index: int) -> Sample:
        """Draw scene ``index`` (no rendering)."""
        rng = np.random.default_rng([self.seed, 0, int(index)])
        cfg = self.config
        T_base_belt = self.cell.T_base_belt
        placed: list[Placed] = []
        for part in self._static:
            placed.append(Placed(part, T_base_belt, self._look(rng, part.kind, None)))

        product = T_base_object = None
        footprints: list[np.ndarray] = []
        if rng.random() >= cfg.unit.empty_fraction:
            product = self.products[rng.integers(len(self.products))]
            T_belt_object = self._place_unit(rng, product)
            T_base_object = se3.compose(T_base_belt, T_belt_object)
            placed += self._unit(rng, product, T_base_object)
            footprints.append(_footprint(product, T_belt_object))

        T_base_eth = self._camera_pose(rng)
        if rng.random() < cfg.scene.neighbour_probability:
            placed += self._neighbour(rng, T_base_eth, footprints)
        placed += self._distractors(rng, footprints, product, T_base_object, T_base_eth)
        placed += self._clutter(rng)
        lights, shadows = self._lights(rng)
        scene = SceneSpec(placed, lights, ambient=float(rng.uniform(*cfg.scene.ambient)))
        s = cfg.sensor
        sensor = SensorParams(
            exposure=float(rng.uniform(*s.exposure)),
            gamma=float(rng.uniform(*s.gamma)),
            blur_sigma_px=float(rng.uniform(*s.blur_sigma_px)),
            noise_std=float(rng.uniform(*s.noise_std)),
            shot_noise=float(rng.uniform(*s.shot_noise)),
            vignetting=float(rng.uniform(*s.vignetting)),
        )
        return Sample(index, scene, shadows, T_base_eth, product, T_base_object, sensor, rng)

    def _place_unit(self, rng: np.random.Generator, product: Product) -> np.ndarray:
        """T_belt_object: anywhere in the usable area, yaw in range, tilted <= tilt_max;
        with unit.rail_corner_probability, placed with a corner seen over a rail."""
        area = self.cell.usable_area_mm
        yaw_lo, yaw_hi = np.radians(self.config.unit.yaw_deg)
        for _ in range(200):
            yaw = rng.uniform(yaw_lo, yaw_hi)
            xy = rng.uniform(area[:, 0], area[:, 1])
            T = T_belt_object_on_belt(product, xy, yaw)
            corners = se3.transform_points(T, product.top_plate_corners_mm)[:, :2]
            if np.all(corners >= area[:, 0]) and np.all(corners <= area[:, 1]):
                break
        else:  # a unit larger than the area: centre it
            T = T_belt_object_on_belt(product, area.mean(axis=1), yaw)
        rail = self.config.unit.rail_corner_probability
        if rail > 0 and rng.random() < rail:  # at 0 nothing drawn: the images of before
            # A large unit, one corner named: 7 % of draws fit, 200 all fail < 1e-6.
            for _ in range(200):
                over_rail = self._over_rail(rng, product, rng.uniform(yaw_lo, yaw_hi))
                if over_rail is not None:
                    T = over_rail
                    break
        # Tilt about a random horizontal axis through the centre of the unit's bottom.
        tilt = np.radians(self.config.unit.tilt_max_deg) * np.sqrt(rng.random())
        phi = rng.uniform(0, 2 * np.pi)
        pivot = se3.transform_points(
            T, [[product.width_mm / 2, product.depth_mm / 2, -product.height_mm]]
        )[0]
        R_tilt = se3.R_from_axis_angle(tilt * np.array([np.cos(phi), np.sin(phi), 0.0]))
        T_tilt = se3.compose(
            se3.translation(pivot), se3.make_T(R_tilt, [0, 0, 0]), se3.translation(-pivot)
        )
        return se3.compose(T_tilt, T)

    def _over_rail(self, rng, product: Product, yaw: float) -> np.ndarray | None:
        """T_belt_object at ``yaw`` with the top plate's outermost corner across the belt,
        on a side drawn at random, where the guidance camera (its nominal pose) sees it
        in front of a point of that side's rail top; None if the unit would then not
        stand on the belt (or leave the usable area along it), or if that corner is not
        one of unit.rail_corners (where any are named)."""
        side = 1.0 if rng.random() < 0.5 else -1.0
        x_lo, x_hi = self.cell.usable_area_mm[0]
        half = self.belt_half_width_mm
        rail_xyz = [
            rng.uniform(x_lo, x_hi),
            side * rng.uniform(half, half + RAIL_WIDTH_MM),
            RAIL_TOP_MM,
        ]
        eye_xyz = se3.transform_points(
            se3.invert(self.cell.T_base_belt), self.cell.T_base_eth[None, :3, 3]
        )[0]
        # Along the sight line from the camera to the rail point, at the plate's height.
        s = (product.height_mm - eye_xyz[2]) / (rail_xyz[2] - eye_xyz[2])
        corner_xy = (eye_xyz + s * (np.asarray(rail_xyz) - eye_xyz))[:2]
        centred = se3.transform_points(
            T_belt_object_on_belt(product, np.zeros(2), yaw), product.top_plate_corners_mm
        )[:, :2]
        k = int(np.argmax(side * centred[:, 1]))
        allowed = self.config.unit.rail_corners
        if allowed and CORNER_NAMES[k] not in allowed:
            return None
        T = T_belt_object_on_belt(product, corner_xy - centred[k], yaw)
        plate = se3.transform_points(T, product.top_plate_corners_mm)[:, :2]
        on_belt = np.all(np.abs(plate[:, 1]) <= half)
        along = np.all((plate[:, 0] >= x_lo) & (plate[:, 0] <= x_hi))
        return T if on_belt and along else None

    def _camera_pose(self, rng: np.random.Generator) -> np.ndarray:
        """The nominal T_base_eth moved by a calibration-sized error (in the camera frame)."""
        err = self.config.camera.pose_error
        rotvec = np.radians(err.rotation_deg) * rng.standard_normal(3)
        shift = err.translation_mm * rng.standard_normal(3)
        return se3.compose(self.cell.T_base_eth, se3.make_T(se3.R_from_axis_angle(rotvec), shift))

    def _unit(self, rng, product: Product, T_base_object: np.ndarray) -> list[Placed]:
        """The parts of one unit at T_base_object, in one paint drawn from its ranges."""
        paint = self._paint(rng, product)
        out = []
        for part in self._parts[product.name]:
            look = self._look(rng, part.kind, paint)
            if part.kind == "top_face":
                look = replace(look, texture=self._top_faces[product.name])
            out.append(Placed(part, T_base_object, look))
        return out

    def _paint(self, rng: np.random.Generator, product: Product) -> Look:
        m = product.material
        lo, hi = np.array(m.rgb_min), np.array(m.rgb_max)
        rgb = lo + (hi - lo) * np.clip(rng.random() + 0.1 * rng.standard_normal(3), 0, 1)
        return Look(tuple(rgb), float(rng.uniform(*m.roughness)), float(rng.uniform(*m.metallic)))

    def _look(self, rng: np.random.Generator, kind: str, paint: Look | None) -> Look:
        """A material for a part of ``kind``; product parts vary around their paint."""

        def grey(lo: float, hi: float) -> tuple[float, float, float]:
            g = rng.uniform(lo, hi)
            return tuple(float(c) for c in np.clip(g * (1 + 0.05 * rng.standard_normal(3)), 0, 1))

        if kind in ("paint", "top", "top_face"):
            shade = 1.0 if kind == "paint" else rng.uniform(0.96, 1.04)
            rgb = tuple(float(c) for c in np.clip(np.array(paint.rgb) * shade, 0, 1))
            return Look(rgb, paint.roughness, paint.metallic)
        if kind == "dark":
            return Look(grey(0.03, 0.12), 0.7)
        if kind == "plastic":
            return Look(grey(0.08, 0.45), 0.6)
        if kind == "grille":
            return Look(grey(0.03, 0.25), 0.5, float(rng.uniform(0, 0.6)))
        if kind == "label":
            return Look((1.0, 1.0, 1.0), 0.5, texture=self.textures.pick(rng, "label"))
        if kind == "sticker":
            return Look((1.0, 1.0, 1.0), 0.6, texture=self.textures.sticker)
        if kind == "belt":
            return Look(
                (1.0, 1.0, 1.0),
                0.85,
                texture=self.textures.pick(rng, "belt"),
                texture_mm=float(rng.uniform(250, 600)),
            )
        if kind == "floor":
            return Look(
                (1.0, 1.0, 1.0),
                0.9,
                texture=self.textures.pick(rng, "floor"),
                texture_mm=float(rng.uniform(800, 2500)),
            )
        if kind == "cardboard":
            return Look(
                (1.0, 1.0, 1.0),
                0.9,
                texture=self.textures.pick(rng, "cardboard"),
                texture_mm=float(rng.uniform(300, 800)),
            )
        if kind == "rail":
            return Look(grey(*self.config.scene.rail_grey), 0.4, float(rng.uniform(0.3, 0.9)))
        if kind == "rubber":
            c = [(0.05, 0.05, 0.05), (0.1, 0.1, 0.3), (0.5, 0.1, 0.05), (0.6, 0.5, 0.1)]
            return Look(c[rng.integers(len(c))], 0.7)
        if kind == "metal":
            return Look(grey(0.2, 0.7), 0.35, float(rng.uniform(0.5, 1.0)))
        raise ValueError(f"no material for part kind {kind!r}")

    def _pick(self, rng: np.random.Generator, what: str) -> Part:
        pool = self._pool[what]
        return pool[rng.integers(len(pool))]

    def _neighbour(self, rng, T_base_eth, footprints) -> list[Placed]:
        """Part of another unit up- or downstream, at the image border, its corners outside."""
        product = self.all_products[rng.integers(len(self.all_products))]
        T_eth_base = se3.invert(T_base_eth)
        for _ in range(20):
            x = rng.choice([-1, 1]) * rng.uniform(1100, 1900)
            y = rng.uniform(-400, 400)
            T_belt_object = T_belt_object_on_belt(product, [x, y], rng.uniform(-0.3, 0.3))
            T_base_object = se3.compose(self.cell.T_base_belt, T_belt_object)
            xyz = se3.transform_points(
                se3.compose(T_eth_base, T_base_object), product.top_plate_corners_mm
            )
            if np.any(xyz[:, 2] <= 0):
                continue
            outside = ~self.camera.in_image(self.camera.project(xyz), margin_px=-3.0)
            fp = _footprint(product, T_belt_object)
            if np.all(outside) and not any(rectangles_overlap(fp, f) for f in footprints):
                return self._unit(rng, product, T_base_object)
        return []

    def _distractors(self, rng, footprints, product, T_base_object, T_base_eth) -> list[Placed]:
        cfg = self.config.scene
        T_base_belt = self.cell.T_base_belt
        out: list[Placed] = []
        for _ in range(rng.integers(cfg.distractors[0], cfg.distractors[1] + 1)):
            kind = rng.choice(["carton", "cable", "tool"], p=[0.4, 0.3, 0.3])
            part = self._pick(rng, str(kind))
            for _ in range(20):
                half = self.belt_half_width_mm
                xy = rng.uniform([-1500, -half + 50], [1500, half - 50])
                T = se3.make_T(se3.Rz(rng.uniform(0, 2 * np.pi)), [*xy, 0.0])
                if kind != "carton":
                    break
                lo, hi = part.mesh.bounds[:, :2]
                fp = se3.transform_points(
                    T,
                    np.array(
                        [[lo[0], lo[1], 0], [hi[0], lo[1], 0], [hi[0], hi[1], 0], [lo[0], hi[1], 0]]
                    ),
                )
                if not any(rectangles_overlap(fp[:, :2], f) for f in footprints):
                    footprints.append(fp[:, :2])
                    break
            else:
                continue
            out.append(Placed(part, se3.compose(T_base_belt, T), self._look(rng, part.kind, None)))
        if product is not None and rng.random() < cfg.occluder_probability:
            out.append(self._occluder(rng, product, T_base_object, T_base_eth))
        return out

    def _occluder(self, rng, product: Product, T_base_object, T_base_eth) -> Placed:
        """A tool lying on the top plate over a corner, or a cable hanging across the
        corner's line of sight, its lowest point 10-45 % of the way up to the camera."""
        corner = product.top_plate_corners_mm[rng.integers(4)]
        if rng.random() < 0.5:
            part = self._pick(rng, "tool")
            shift = rng.uniform(-60, 60, 2)
            T = se3.make_T(se3.Rz(rng.uniform(0, 2 * np.pi)), [*(corner[:2] + shift), 3.0])
        else:
            part = self._pick(rng, "hanging")
            T_object_base = se3.invert(T_base_object)
            eye = se3.transform_points(T_object_base, T_base_eth[:3, 3][None])[0]
            # The mesh's ends are at its origin, its lowest point a sag below: keep the
            # ends at least 300 mm below the camera.
            sag = -part.mesh.bounds[0, 2]
            f_hi = (eye[2] - 300.0 - sag - corner[2]) / (eye[2] - corner[2])
            low = corner + rng.uniform(0.1, np.clip(f_hi, 0.1, 0.45)) * (eye - corner)
            T = se3.make_T(se3.Rz(rng.uniform(0, 2 * np.pi)), low + np.array([0.0, 0.0, sag]))
        return Placed(part, se3.compose(T_base_object, T), self._look(rng, part.kind, None))

    def _clutter(self, rng) -> list[Placed]:
        lo, hi = self.config.scene.clutter
        out = []
        for _ in range(rng.integers(lo, hi + 1)):
            part = self._pick(rng, "clutter")
            side = rng.choice([-1, 1])
            half = self.belt_half_width_mm
            xy = [rng.uniform(-2500, 2500), side * rng.uniform(half + 500, half + 1580)]
            T = se3.make_T(se3.Rz(rng.uniform(0, 2 * np.pi)), [*xy, FLOOR_Z_MM])
            out.append(
                Placed(
                    part, se3.compose(self.cell.T_base_belt, T), self._look(rng, part.kind, None)
                )
            )
        return out

    def _lights(self, rng) -> tuple[list[Light], bool]:
        cfg = self.config.scene
        n = int(rng.integers(cfg.lights[0], cfg.lights[1] + 1))
        shadows = bool(rng.random() < cfg.shadow_probability)
        lights = []
        for i in range(n):
            p_belt = [
                rng.uniform(-2000, 2000),
                rng.uniform(-1500, 1500),
                rng.uniform(*cfg.light_height_mm),
            ]
            t_belt = [rng.uniform(-600, 600), rng.uniform(-400, 400), 0.0]
            p, t = se3.transform_points(self.cell.T_base_belt, np.array([p_belt, t_belt]))
            if i == 0 and shadows:
                kind = "directional"
            else:
                kind = str(rng.choice(["point", "spot"], p=[0.7, 0.3]))
            intensity = float(rng.uniform(*cfg.light_intensity)) / np.sqrt(n)
            lights.append(Light(kind, p, t, kelvin_rgb(rng.uniform(*cfg.light_kelvin)), intensity))
        return lights, shadows

    # -- rendering ---------------------------------------------------------------------------

    def render(self, sample: Sample) -> tuple[np.ndarray, Corners | None]:
        """The camera image (H, W) uint8 grey and the unit's corner labels (or None)."""
        return self._shot(sample, self.camera, sample.T_base_eth, sample.rng)

    def _shot(
        self, sample: Sample, camera: Camera, T_base_cam: np.ndarray, rng: np.random.Generator
    ) -> tuple[np.ndarray, Corners | None]:
        """The sample from a guidance camera at T_base_cam (4, 4, mm), through the sensor
        with noise from ``rng``: (image (H, W) uint8 grey, the unit's corner labels or
        None)."""
        view = self.view(sample, camera, T_base_cam)
        # pyrender's colour is gamma-encoded (1 / 2.2), as a camera with gamma on gives;
        # the sensor's own gamma varies around it.
        image = expose(to_grey(view.colour), sample.sensor, rng)
        corners = None
        if sample.product is not None:
            T_cam_object = se3.compose(se3.invert(T_base_cam), sample.T_base_object)
            corners = corner_labels(camera, T_cam_object, sample.product, view.depth_mm)
        return image, corners

    def render_exposures(
        self, sample: Sample, motions_px: Sequence[tuple[float, float]]
    ) -> list[np.ndarray]:
        """The camera image (H, W) uint8 grey once per motion (du, dv) px during the
        exposure (SensorParams.motion_px): one rendering, each exposure with the same
        noise (a copy of the sample's random state), so that the images differ only by
        the motion. The sample's own random state is not used."""
        grey = to_grey(self.view(sample, self.camera, sample.T_base_eth).colour)
        return [
            expose(grey, replace(sample.sensor, motion_px=tuple(m)), copy.deepcopy(sample.rng))
            for m in motions_px
        ]

    def render_views(self, sample: Sample) -> list[tuple[np.ndarray, Corners | None]]:
        """The scene from every guidance camera of the cell (Cell.views), each at the
        config's scale: [(image (H, W) uint8 grey, the unit's corner labels or None)],
        the first render()'s. Each further camera is at its nominal pose moved by the
        sample's calibration-sized error (the first camera's, in the camera frame), and
        has its own sensor noise."""
        out = [self._shot(sample, self.camera, sample.T_base_eth, copy.deepcopy(sample.rng))]
        error = se3.compose(se3.invert(self.cell.T_base_eth), sample.T_base_eth)
        for k, view in enumerate(self.cell.views[1:], start=1):
            camera = scaled_camera(view.camera, self.config.camera.scale)
            T_base_cam = se3.compose(view.T_base_eth, error)
            rng = np.random.default_rng([self.seed, 13, sample.index, k])
            out.append(self._shot(sample, camera, T_base_cam, rng))
        return out

    def view(self, sample: Sample, camera: Camera, T_base_cam: np.ndarray) -> View:
        """The sample's scene, lit as drawn, from any camera at T_base_cam (4, 4, OpenCV
        frame, mm): the inspection camera at a target's viewpoint, for instance. Colour as
        rendered (no sensor model)."""
        return self.renderer.render(
            sample.scene,
            camera,
            T_base_cam,
            shadows=sample.shadows,
            supersample=self.config.camera.supersample,
        )


def _footprint(product: Product, T_belt_object: np.ndarray) -> np.ndarray:
    """(4, 2) the unit's top-plate corners on the belt plane, mm."""
    return se3.transform_points(T_belt_object, product.top_plate_corners_mm)[:, :2]
