"""Typed, validated configs of the cell (``configs/cell.yaml``) and the product
catalogue (``configs/products.yaml``).

Every config error is a ConfigError naming the file and the key path, such as
``configs/cell.yaml: cameras.guidance.K: ...``: unknown keys, missing fields, wrong
types (no silent "700" -> 700.0), rotations that are not rotations beyond rounding,
duplicate keys and duplicate product or target names.

Units are in the key names: ``*_mm``, ``*_deg``, ``*_px``. Poses are written either as
``{matrix: 4x4 (or its top 3 rows)}`` or as ``{xyz_mm: [x, y, z], rpy_deg: [rz, ry, rx]}``
(the paper's RPY, see mixline.se3); matrices are re-orthonormalised on load.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from functools import cached_property
from pathlib import Path
from typing import Annotated, Literal, get_args

import numpy as np
import yaml
from annotated_types import Len
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

from mixline import se3
from mixline.camera import DIST_LENGTHS, Camera
from mixline.robot import Robot
from mixline.yamlio import ConfigError, read_yaml

#: Folder of the bundled configs (beside the package, in the repository).
CONFIG_DIR = Path(__file__).resolve().parent.parent / "configs"

Vec2 = Annotated[list[float], Len(2, 2)]
Vec3 = Annotated[list[float], Len(3, 3)]
Vec6 = Annotated[list[float], Len(6, 6)]
Positive = Annotated[float, Field(gt=0)]


#: The four corners of the top plate in cell.md's order, short (as the service and
#: the logs name them) and as COCO names them.
CornerName = Literal["TL", "TR", "BR", "BL"]
CORNER_NAMES: tuple[str, ...] = get_args(CornerName)
KEYPOINTS = ["top_left", "top_right", "bottom_right", "bottom_left"]


class Strict(BaseModel):
    """Base of every config model: no unknown keys, no type coercion, immutable."""

    model_config = ConfigDict(extra="forbid", strict=True, frozen=True, allow_inf_nan=False)


def check_interval(name: str, lo_hi: list[float]) -> None:
    if not lo_hi[0] <= lo_hi[1]:
        raise ValueError(f"{name} must be [min, max] with min <= max, got {lo_hi}")


class Pose(Strict):
    """A rigid transform: ``matrix`` (4x4 or 3x4) or ``xyz_mm`` + ``rpy_deg``."""

    matrix: Annotated[list[Annotated[list[float], Len(4, 4)]], Len(3, 4)] | None = None
    xyz_mm: Vec3 | None = None
    rpy_deg: Vec3 | None = None

    @model_validator(mode="after")
    def _one_form(self) -> Pose:
        by_matrix = self.matrix is not None
        by_angles = self.xyz_mm is not None or self.rpy_deg is not None
        if by_matrix == by_angles:
            raise ValueError("give either 'matrix' or both 'xyz_mm' and 'rpy_deg'")
        if by_angles and (self.xyz_mm is None or self.rpy_deg is None):
            raise ValueError("'xyz_mm' and 'rpy_deg' go together")
        self.T  # noqa: B018 - raises NotARotationError (a ValueError) for a bad rotation
        return self

    @property
    def T(self) -> np.ndarray:
        """The pose as a (4, 4) matrix, mm, rotation re-orthonormalised (a fresh copy)."""
        return np.array(self._T_rows)

    @cached_property
    def _T_rows(self) -> tuple[tuple[float, ...], ...]:
        # Worked out once (the model is frozen; the inner loops ask often), kept as
        # tuples so that the models still compare equal field by field.
        if self.matrix is not None:
            rows = np.array(self.matrix, dtype=np.float64)
            if rows.shape[0] == 3:
                rows = np.vstack([rows, [0.0, 0.0, 0.0, 1.0]])
            T = se3.orthonormalise_T(rows)
        else:
            T = se3.T_from_xyz_rpy_deg(self.xyz_mm, self.rpy_deg)
        return tuple(map(tuple, T.tolist()))


class CameraConfig(Strict):
    """A camera: its model, image size, intrinsics and OpenCV distortion."""

    model: str
    lens: str
    resolution_px: Annotated[list[Annotated[int, Field(gt=0)]], Len(2, 2)]
    K: Annotated[list[Vec3], Len(3, 3)]
    dist: list[float]

    @model_validator(mode="after")
    def _check(self) -> CameraConfig:
        K = np.array(self.K)
        if not (np.allclose(K[2], [0, 0, 1]) and K[1, 0] == 0 and K[0, 1] == 0):
            raise ValueError("K must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]")
        if K[0, 0] <= 0 or K[1, 1] <= 0:
            raise ValueError(f"K: fx and fy must be positive, got {K[0, 0]}, {K[1, 1]}")
        w, h = self.resolution_px
        if not (0 <= K[0, 2] < w and 0 <= K[1, 2] < h):
            raise ValueError(
                f"K: principal point ({K[0, 2]}, {K[1, 2]}) lies outside the {w}x{h} image"
            )
        if len(self.dist) not in DIST_LENGTHS:
            raise ValueError(
                f"dist must have one of {DIST_LENGTHS} coefficients, got {len(self.dist)}"
            )
        return self

    def camera(self) -> Camera:
        """The runtime camera model."""
        return Camera(
            self.resolution_px[0], self.resolution_px[1], np.array(self.K), np.array(self.dist)
        )


class Cameras(Strict):
    guidance: CameraConfig
    inspection: CameraConfig


class DHRow(Strict):
    """One row of the standard D-H table: theta = q + theta_offset_deg."""

    theta_offset_deg: float
    d_mm: float
    alpha_deg: float
    a_mm: float


class RobotConfig(Strict):
    model: str
    reach_mm: Positive
    repeatability_mm: Positive
    dh: Annotated[list[DHRow], Len(6, 6)]
    joint_limits_deg: Annotated[list[Vec2], Len(6, 6)]
    home_deg: Vec6

    @model_validator(mode="after")
    def _check(self) -> RobotConfig:
        for i, lim in enumerate(self.joint_limits_deg):
            if not lim[0] < lim[1]:
                raise ValueError(f"joint_limits_deg: joint {i + 1} needs min < max, got {lim}")
            if not lim[0] <= self.home_deg[i] <= lim[1]:
                raise ValueError(f"home_deg: joint {i + 1} = {self.home_deg[i]} is outside {lim}")
        self.robot()  # UnsupportedArmError for a D-H table the IK cannot solve
        return self

    def robot(self) -> Robot:
        """The runtime kinematic model."""
        return Robot(
            theta_offset_rad=np.radians([r.theta_offset_deg for r in self.dh]),
            d_mm=np.array([r.d_mm for r in self.dh]),
            alpha_rad=np.radians([r.alpha_deg for r in self.dh]),
            a_mm=np.array([r.a_mm for r in self.dh]),
            joint_limits_rad=np.radians(self.joint_limits_deg),
            repeatability_mm=self.repeatability_mm,
            home_rad=np.radians(self.home_deg),
        )


class Area(Strict):
    """A rectangle in the belt frame, mm."""

    x_mm: Vec2
    y_mm: Vec2

    @model_validator(mode="after")
    def _check(self) -> Area:
        check_interval("x_mm", self.x_mm)
        check_interval("y_mm", self.y_mm)
        return self


class ConveyorConfig(Strict):
    """The belt: its frame in the base (origin on the belt surface, x along travel,
    z up out of the belt, so the belt plane is z = 0) and its usable area, the rectangle
    a unit's whole footprint stays in while it is inspected."""

    T_base_belt: Pose
    usable_area: Area
    speed_mm_s: Annotated[float, Field(ge=0)] = 0.0

    @model_validator(mode="after")
    def _check(self) -> ConveyorConfig:
        up = self.T_base_belt.T[2, 2]
        if up < 0.9:
            raise ValueError(
                "T_base_belt: the belt's z axis must point up in the base frame, "
                f"its z component is {up:.3f}"
            )
        return self


class LightScreenConfig(Strict):
    tolerance_mm: Positive


class ExtraGuidance(Strict):
    """A further guidance camera (a wide belt needs two): its camera and its pose in
    the robot base, as T_base_eth is the first's."""

    camera: CameraConfig
    T_base_eth: Pose


class CellConfig(Strict):
    cameras: Cameras
    T_base_eth: Pose
    T_robot_eih: Pose
    robot: RobotConfig
    conveyor: ConveyorConfig
    light_screen: LightScreenConfig
    #: Further guidance cameras by name (the first is cameras.guidance at T_base_eth).
    extra_guidance: dict[str, ExtraGuidance] = {}

    @model_validator(mode="after")
    def _check_names(self) -> CellConfig:
        for name in self.extra_guidance:
            if name in ("guidance", "inspection") or not re.fullmatch(r"[a-z][a-z0-9_]*", name):
                raise ValueError(
                    f"extra_guidance: {name!r} must be a lower-case name (letters, digits, _) "
                    "other than guidance and inspection"
                )
        return self


# -- products ---------------------------------------------------------------------------

Face = Literal["front", "back", "left", "right"]
#: Object-frame axes of a face's 2-D coordinates (u, v): front/back (y = 0 / D) use
#: (x, z), left/right (x = 0 / W) use (y, z). z is <= 0 on the body (cell.md).
FACE_AXES = {"front": (0, 2), "back": (0, 2), "left": (1, 2), "right": (1, 2)}


class Material(Strict):
    """Ranges the renderer draws a unit's paint from (linear RGB in [0, 1])."""

    rgb_min: Vec3
    rgb_max: Vec3
    roughness: Vec2
    metallic: Vec2

    @model_validator(mode="after")
    def _check(self) -> Material:
        for i in range(3):
            check_interval(f"rgb channel {i}", [self.rgb_min[i], self.rgb_max[i]])
        check_interval("roughness", self.roughness)
        check_interval("metallic", self.metallic)
        values = [*self.rgb_min, *self.rgb_max, *self.roughness, *self.metallic]
        if not all(0.0 <= v <= 1.0 for v in values):
            raise ValueError("colours, roughness and metallic must lie in [0, 1]")
        return self


class TopMark(Strict):
    """Something printed or fixed on the top face, seen by the guidance camera: what tells
    the front of a unit from its back from above (the plate itself is symmetric).

    kind: "logo" (a dark badge with lettering), "label" (a white printed label) or
    "screw". centre_mm: (x, y) on the top face, object frame. size_mm: (along x, along y).
    """

    kind: Literal["logo", "label", "screw"]
    centre_mm: Vec2
    size_mm: Annotated[list[Positive], Len(2, 2)]


class TopPlate(Strict):
    """Sheet-metal top plate: the lip folded down around it, its edge radius and its marks."""

    lip_mm: Annotated[float, Field(ge=0)]
    edge_radius_mm: Annotated[float, Field(ge=0)]
    marks: list[TopMark] = []


class FaceFeature(Strict):
    """A rectangular feature on a side face; centre_mm in the face's (u, v), see FACE_AXES."""

    face: Face
    centre_mm: Vec2
    size_mm: Annotated[list[Positive], Len(2, 2)]


class FanGrille(Strict):
    """A round fan grille on a face, with the fan behind it."""

    face: Face
    centre_mm: Vec2
    diameter_mm: Positive
    blades: Annotated[int, Field(ge=2)] = 3


class SidePanel(Strict):
    """The service side: its face and the valve cover over the refrigerant connections."""

    face: Face
    valve_cover: FaceFeature


class Target(Strict):
    """An area to inspect: its pose on the product and where the inspection camera sees it."""

    name: str
    description: str = ""
    T_object_target: Pose
    T_eih_target: Pose


class Product(Strict):
    """One outdoor-unit type of the mixed line.

    Object frame (cell.md): origin at the top plate's bottom-left corner, x along the
    width, y along the depth (to the back), z up; the body lies at -height_mm <= z <= 0.
    """

    name: Annotated[str, Field(min_length=1)]
    description: str = ""
    width_mm: Positive
    depth_mm: Positive
    height_mm: Positive
    top_plate: TopPlate
    material: Material
    fan_grilles: Annotated[list[FanGrille], Len(1)]
    side_panel: SidePanel
    handles: list[FaceFeature] = []
    label: FaceFeature
    targets: Annotated[list[Target], Len(2)]

    @property
    def top_plate_corners_mm(self) -> np.ndarray:
        """(4, 3) TL, TR, BR, BL in the object frame (cell.md's order)."""
        W, D = self.width_mm, self.depth_mm
        return np.array([[0.0, D, 0.0], [W, D, 0.0], [W, 0.0, 0.0], [0.0, 0.0, 0.0]])

    @property
    def box_corners_mm(self) -> np.ndarray:
        """(8, 3) corners of the body's bounding box in the object frame: top, then bottom."""
        top = self.top_plate_corners_mm
        return np.vstack([top, top - [0.0, 0.0, self.height_mm]])

    def face_extent(self, face: Face) -> tuple[list[float], list[float]]:
        """((u_min, u_max), (v_min, v_max)) of a face in its (u, v) coordinates, mm."""
        u_len = self.width_mm if FACE_AXES[face][0] == 0 else self.depth_mm
        return [0.0, u_len], [-self.height_mm, 0.0]

    def target(self, name: str) -> Target:
        """The target called ``name``; KeyError naming the known targets otherwise."""
        for t in self.targets:
            if t.name == name:
                return t
        raise KeyError(f"product {self.name!r} has no target {name!r}; it has {self.target_names}")

    @property
    def target_names(self) -> list[str]:
        return [t.name for t in self.targets]

    @model_validator(mode="after")
    def _check(self) -> Product:
        for what, feat, half in self._face_features():
            (u0, u1), (v0, v1) = self.face_extent(feat.face)
            u, v = feat.centre_mm
            if not (
                u0 <= u - half[0] and u + half[0] <= u1 and v0 <= v - half[1] and v + half[1] <= v1
            ):
                raise ValueError(
                    f"{what} at {feat.centre_mm} mm does not fit on the {feat.face} face "
                    f"(u in [{u0:g}, {u1:g}], v in [{v0:g}, {v1:g}] mm)"
                )
        W, D = self.width_mm, self.depth_mm
        for i, mark in enumerate(self.top_plate.marks):
            (x, y), (w, d) = mark.centre_mm, mark.size_mm
            if not (w / 2 <= x <= W - w / 2 and d / 2 <= y <= D - d / 2):
                raise ValueError(
                    f"top_plate.marks[{i}] at {mark.centre_mm} mm does not fit on the "
                    f"{W:g} x {D:g} mm top face"
                )
        names = self.target_names
        dupes = sorted({n for n in names if names.count(n) > 1})
        if dupes:
            raise ValueError(f"duplicate target name(s) {dupes}")
        lo = np.array([0.0, 0.0, -self.height_mm]) - 1.0
        hi = np.array([self.width_mm, self.depth_mm, 0.0]) + 1.0
        for t in self.targets:
            T_object_target = t.T_object_target.T
            p = T_object_target[:3, 3]
            if np.any(p < lo) or np.any(p > hi):
                raise ValueError(
                    f"target {t.name!r}: T_object_target puts it at {np.round(p, 1).tolist()} mm, "
                    "off the unit's body (0..width, 0..depth, -height..0)"
                )
            T_eih_target = t.T_eih_target.T
            if T_eih_target[2, 3] <= 0:
                raise ValueError(
                    f"target {t.name!r}: T_eih_target puts it behind the inspection camera"
                )
            cam = se3.compose(T_object_target, se3.invert(T_eih_target))[:3, 3]
            if np.all(cam > lo) and np.all(cam < hi):
                raise ValueError(
                    f"target {t.name!r}: the inspection camera would sit inside the unit at "
                    f"{np.round(cam, 1).tolist()} mm"
                )
        return self

    def _face_features(self):
        for i, g in enumerate(self.fan_grilles):
            yield f"fan_grilles[{i}]", g, (g.diameter_mm / 2, g.diameter_mm / 2)
        vc = self.side_panel.valve_cover
        if vc.face != self.side_panel.face:
            raise ValueError(
                f"side_panel.valve_cover is on the {vc.face} face, the side panel on the "
                f"{self.side_panel.face} face"
            )
        yield "side_panel.valve_cover", vc, (vc.size_mm[0] / 2, vc.size_mm[1] / 2)
        for i, h in enumerate(self.handles):
            yield f"handles[{i}]", h, (h.size_mm[0] / 2, h.size_mm[1] / 2)
        yield "label", self.label, (self.label.size_mm[0] / 2, self.label.size_mm[1] / 2)


class Catalogue(Strict):
    """The product types of the mixed line."""

    products: Annotated[list[Product], Len(1)]

    @field_validator("products")
    @classmethod
    def _unique(cls, products: list[Product]) -> list[Product]:
        names = [p.name for p in products]
        for name in dict.fromkeys(n for n in names if names.count(n) > 1):
            where = [f"products[{i}]" for i, n in enumerate(names) if n == name]
            raise ValueError(f"duplicate product name(s) [{name!r}] at {' and '.join(where)}")
        return products

    def get(self, name: str) -> Product:
        """The product called ``name``; KeyError naming the known products otherwise."""
        for p in self.products:
            if p.name == name:
                return p
        raise KeyError(f"unknown product {name!r}; the catalogue has {self.names}")

    @property
    def names(self) -> list[str]:
        return [p.name for p in self.products]


# -- loading ----------------------------------------------------------------------------


def load_cell(path: Path | str = CONFIG_DIR / "cell.yaml") -> CellConfig:
    """Read and validate a cell config; ConfigError naming file and key on any fault."""
    return load_model(CellConfig, path)


def load_catalogue(path: Path | str = CONFIG_DIR / "products.yaml") -> Catalogue:
    """Read and validate a product catalogue; ConfigError naming file and key on any fault."""
    return load_model(Catalogue, path)


def load_model(model: type[Strict], path: Path | str, overrides: Sequence[str] = ()):
    """Read ``path`` into ``model`` with ``section.key=value`` overrides (values read as
    YAML) applied; ConfigError naming file and key on any fault (an override's key is
    checked like the file's)."""
    data = read_yaml(path)
    for item in overrides:
        key, sep, text = item.partition("=")
        if not sep or not key:
            raise ConfigError(path, item, "an override is section.key=value")
        if not isinstance(data, dict):
            break  # validate_data names the fault
        node = data
        parts = key.split(".")
        for part in parts[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ConfigError(path, key, f"{part} is not a section")
        try:
            node[parts[-1]] = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            problem = getattr(exc, "problem", None) or type(exc).__name__
            raise ConfigError(path, key, f"{text!r} is not a YAML value ({problem})") from None
    return validate_data(model, data, path)


def validate_data(model: type[Strict], data: object, path: Path | str):
    """``data`` (as read from ``path``, maybe changed since) into ``model``; ConfigError
    naming the file and the key on any fault."""
    if not isinstance(data, dict):
        raise ConfigError(path, "", f"must be a mapping of keys, got {type(data).__name__}")
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        err = exc.errors()[0]
        raise ConfigError(path, _key_path(err["loc"], data), _message(err)) from None


def _key_path(loc: tuple, data: object) -> str:
    """('products', 2, 'height_mm') -> 'products[2] (name).height_mm'."""
    out = ""
    node = data
    for part in loc:
        if isinstance(part, int) and isinstance(node, dict):  # a non-string key
            key = next((k for k in node if k == part), part)
            if isinstance(key, bool):  # YAML 1.1 reads a bare on/off/yes/no key so
                out += f".{str(key).lower()} (a YAML boolean: quote the key)"
            else:
                out += f".{key}"
            node = node.get(key)
        elif isinstance(part, int):
            out += f"[{part}]"
            node = node[part] if isinstance(node, list) and part < len(node) else None
            if isinstance(node, dict) and isinstance(node.get("name"), str):
                out += f" ({node['name']})"
        elif part in {"function-after", "function-before"} or "[" in str(part):
            continue  # pydantic's validator/union markers, not keys
        else:
            out += f".{part}" if out else str(part)
            node = node.get(part) if isinstance(node, dict) else None
    return out


def _message(err: dict) -> str:
    kind = err["type"]
    if kind == "extra_forbidden":
        return "unknown key"
    if kind == "missing":
        return "missing (required)"
    msg = err["msg"].removeprefix("Value error, ")
    if kind.endswith("_type") or kind.endswith("_parsing"):
        return f"{msg}, got {err['input']!r}"
    return msg
