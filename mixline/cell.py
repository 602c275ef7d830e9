"""The cell at run time: its cameras, calibration, robot and conveyor as arrays, and
the gripper-target chain of cell.md (paper eq. 2-3).

    T_base_robot @ T_robot_eih @ T_eih_object = T_base_eth @ T_eth_object
    T_eih_object = T_eih_target @ inv(T_object_target)
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from mixline import se3
from mixline.camera import Camera
from mixline.config import CONFIG_DIR, CellConfig, Product, load_cell
from mixline.robot import Robot


@dataclass(frozen=True)
class GuidanceView:
    """One guidance camera of the cell: its name, the camera, T_base_eth (4, 4) mm."""

    name: str
    camera: Camera
    T_base_eth: np.ndarray


@dataclass(frozen=True)
class Cell:
    """One inspection cell.

    guidance, inspection: the eye-to-hand (eth) and eye-in-hand (eih) cameras.
    T_base_eth, T_robot_eih: (4, 4) hand-eye calibration, mm.
    T_base_belt: (4, 4) belt frame (x along travel, z up, belt surface at z = 0), mm.
    usable_area_mm: (2, 2) [[x_min, x_max], [y_min, y_max]] in the belt frame.
    light_screen_tolerance_mm: how far a measured width or height may be from a type's.
    belt_speed_mm_s: the belt's nominal speed while units are inspected (0: stopped).
    extra_guidance: further guidance cameras, (name, camera, T_base_eth) each; ``views``
    lists them all, the first ("guidance", guidance, T_base_eth).
    """

    guidance: Camera
    inspection: Camera
    T_base_eth: np.ndarray
    T_robot_eih: np.ndarray
    robot: Robot
    T_base_belt: np.ndarray
    usable_area_mm: np.ndarray
    light_screen_tolerance_mm: float
    belt_speed_mm_s: float = 0.0
    extra_guidance: tuple[GuidanceView, ...] = ()

    @property
    def T_eth_belt(self) -> np.ndarray:
        """(4, 4) mm: the belt frame in the (first) guidance camera's."""
        return se3.compose(se3.invert(self.T_base_eth), self.T_base_belt)

    @property
    def views(self) -> tuple[GuidanceView, ...]:
        """Every guidance camera, the first one first."""
        return (GuidanceView("guidance", self.guidance, self.T_base_eth), *self.extra_guidance)

    def with_view_pose(self, name: str, T_base_eth: np.ndarray) -> Cell:
        """This cell with guidance camera ``name``'s pose replaced (calibration's)."""
        if name == "guidance":
            return replace(self, T_base_eth=T_base_eth)
        names = [v.name for v in self.extra_guidance]
        if name not in names:
            raise ValueError(f"no guidance camera {name!r}; the cell has {['guidance', *names]}")
        return replace(
            self,
            extra_guidance=tuple(
                replace(v, T_base_eth=T_base_eth) if v.name == name else v
                for v in self.extra_guidance
            ),
        )

    @classmethod
    def from_config(cls, cfg: CellConfig) -> Cell:
        return cls(
            guidance=cfg.cameras.guidance.camera(),
            inspection=cfg.cameras.inspection.camera(),
            T_base_eth=cfg.T_base_eth.T,
            T_robot_eih=cfg.T_robot_eih.T,
            robot=cfg.robot.robot(),
            T_base_belt=cfg.conveyor.T_base_belt.T,
            usable_area_mm=np.array([cfg.conveyor.usable_area.x_mm, cfg.conveyor.usable_area.y_mm]),
            light_screen_tolerance_mm=cfg.light_screen.tolerance_mm,
            belt_speed_mm_s=cfg.conveyor.speed_mm_s,
            extra_guidance=tuple(
                GuidanceView(name, g.camera.camera(), g.T_base_eth.T)
                for name, g in cfg.extra_guidance.items()
            ),
        )

    @classmethod
    def load(cls, path: Path | str = CONFIG_DIR / "cell.yaml") -> Cell:
        return cls.from_config(load_cell(path))


@dataclass(frozen=True)
class TargetSolution:
    """The gripper pose for one target and whether the robot can take it.

    T_base_robot: (4, 4) flange pose, mm. joints_rad: (6,) or None when unreachable.
    """

    name: str
    T_base_robot: np.ndarray
    joints_rad: np.ndarray | None
    reachable: bool
    reason: str = ""

    def to_json(self) -> dict:
        """Plain JSON types: name, T_base_robot, xyz_mm, rpy_deg (the paper's Rz, Ry, Rx),
        joints_deg (or None), reachable, and reason when it is not."""
        xyz, rpy = se3.xyz_rpy_deg_from_T(self.T_base_robot)
        return {
            "name": self.name,
            "T_base_robot": self.T_base_robot.tolist(),
            "xyz_mm": xyz.tolist(),
            "rpy_deg": rpy.tolist(),
            "joints_deg": None if self.joints_rad is None else np.degrees(self.joints_rad).tolist(),
            "reachable": self.reachable,
            **({} if self.reachable else {"reason": self.reason}),
        }


def T_eih_object(T_eih_target: np.ndarray, T_object_target: np.ndarray) -> np.ndarray:
    """Where the product must sit in the inspection camera (4, 4), mm (paper eq. 3)."""
    return se3.compose(T_eih_target, se3.invert(T_object_target))


def gripper_pose(
    T_base_eth: np.ndarray,
    T_eth_object: np.ndarray,
    T_object_target: np.ndarray,
    T_eih_target: np.ndarray,
    T_robot_eih: np.ndarray,
) -> np.ndarray:
    """``T_base_robot`` (4, 4), mm, that shows the target to the inspection camera as preset.

    T_base_robot = T_base_eth @ T_eth_object @ inv(T_eih_object) @ inv(T_robot_eih)
    (paper eq. 2), all inputs (4, 4) in mm.
    """
    return se3.compose(
        T_base_eth,
        T_eth_object,
        se3.invert(T_eih_object(T_eih_target, T_object_target)),
        se3.invert(T_robot_eih),
    )


def product_targets(
    cell: Cell, product: Product, T_eth_object: np.ndarray, seed_rad: np.ndarray | None = None
) -> list[TargetSolution]:
    """Gripper pose and IK for every target of ``product`` seen at ``T_eth_object`` (4, 4, mm).

    Targets are solved in the catalogue's order, each seeded with the previous reachable
    solution (the robot visits them in turn), the first with ``seed_rad`` or home.
    """
    seed = cell.robot.home_rad if seed_rad is None else seed_rad
    out = []
    for target in product.targets:
        T_base_robot = gripper_pose(
            cell.T_base_eth,
            T_eth_object,
            target.T_object_target.T,
            target.T_eih_target.T,
            cell.T_robot_eih,
        )
        ik = cell.robot.ik(T_base_robot, seed)
        out.append(
            TargetSolution(target.name, T_base_robot, ik.joints_rad, ik.reachable, ik.reason)
        )
        if ik.reachable:
            seed = ik.joints_rad
    return out


def T_belt_object_on_belt(product: Product, xy_mm: np.ndarray, yaw_rad: float) -> np.ndarray:
    """Pose (4, 4) of a unit standing flat on the belt, in the belt frame, mm.

    xy_mm: (2,) where the centre of its top plate is, over the belt. yaw_rad: rotation of
    the object's x axis from the belt's x axis (travel) about the belt normal.
    """
    x, y = se3.as_array("xy_mm", xy_mm, (2,))
    centre = se3.translation([-product.width_mm / 2, -product.depth_mm / 2, 0.0])
    return se3.compose(se3.make_T(se3.Rz(yaw_rad), [x, y, product.height_mm]), centre)


def footprint_in_area(product: Product, T_belt_object: np.ndarray, area_mm: np.ndarray) -> bool:
    """True when the unit's whole footprint lies inside area_mm (2, 2) of the belt frame."""
    xy = se3.transform_points(T_belt_object, product.top_plate_corners_mm)[:, :2]
    lo, hi = np.asarray(area_mm).T
    return bool(np.all(xy >= lo - 1e-9) and np.all(xy <= hi + 1e-9))


def reach_map(
    cell: Cell, product: Product, yaws_rad: np.ndarray, grid: int = 7
) -> tuple[np.ndarray, np.ndarray]:
    """Where the arm reaches a type's targets: the unit flat on the belt at each yaw
    (yaws_rad (Y,)) and at grid x grid centres spread over the usable area, those whose
    footprint fits inside it counted. Returns (placements (Y,) int, reached (Y, T) int:
    placements where target t is reachable, the targets in the catalogue's order, each
    solved as the arm visits them, product_targets)."""
    yaws = np.asarray(yaws_rad, float).ravel()
    if grid < 1:
        raise ValueError(f"grid must be at least 1, got {grid}")
    area = cell.usable_area_mm
    T_eth_belt = se3.compose(se3.invert(cell.T_base_eth), cell.T_base_belt)
    placements = np.zeros(len(yaws), int)
    reached = np.zeros((len(yaws), len(product.targets)), int)
    xs, ys = (np.linspace(lo, hi, grid) if grid > 1 else [(lo + hi) / 2] for lo, hi in area)
    for i, yaw in enumerate(yaws):
        for x in xs:
            for y in ys:
                T_belt_object = T_belt_object_on_belt(product, np.array([x, y]), float(yaw))
                if not footprint_in_area(product, T_belt_object, area):
                    continue
                placements[i] += 1
                sols = product_targets(cell, product, se3.compose(T_eth_belt, T_belt_object))
                reached[i] += [s.reachable for s in sols]
    return placements, reached
