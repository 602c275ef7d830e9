"""The closed-loop cell in simulation (the paper's Table 3): a unit arrives, the cell
locates it with what calibration told it, the robot moves, and the inspection camera's
true pose says how far from its preset view of each target it ended up.

Truth and belief. The truth is the cell config (configs/cell.yaml): its cameras,
hand-eye transforms, belt and robot render the images and move the arm. The cell's
belief is what calibration gave it: ``calibrated_cell`` runs the calibration
simulator (calib.sim: board images rendered for both cameras, corners detected with
noise, flange poses off by the arm's repeatability, Park's eye-in-hand and the
paper's eye-to-hand shortcut) and puts its T_robot_eih and T_base_eth in a copy of
the cell. The intrinsics are taken as known (the belief has the truth's).

One trial. The synthesizer draws a scene with a unit (data_synth: its type from the
mixed line, its pose on the belt, tilted as units stand, neighbours, cables, tools)
and renders the guidance image from the true camera. The light screen measures the
unit's width and height with noise and picks its type (mixline.identify). The locate
pipeline (inference.locator) runs on the image with the belief's cell and gives each
target's flange pose and joints; the arm reaches each flange pose up to its
repeatability (ISO 9283: RP / 3.615 per axis, mixline.robot); the inspection camera is
then where the true T_robot_eih puts it. The error of a target: its true pose in that
camera against the preset T_eih_target, per axis, position in mm (x, y, z of the
camera) and angle in deg as (Rz, Ry, Rx) of the paper's RPY.

Error sources (``Sources``), each switched on or off, the others alike:
- corners: the network's corners in the rendered image; off, the true corners
  projected exactly;
- pose: the pipeline's pose (its default, the outline fit); off, PnP on the corners,
  which is exact for exact corners;
- calibration: the belief's T_robot_eih and T_base_eth; off, the truth's;
- robot: the arm's repeatability; off, it reaches exactly.
With all off the chain closes: errors below 0.1 mm and 0.01 deg.

Frames and units: mm, rad in the code, deg in reports; T_a_b is frame b in frame a.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

from mixline import se3
from mixline.belt import carry
from mixline.cell import Cell
from mixline.config import Catalogue, Product
from mixline.identify import identify
from mixline.robot import reached_flange

if TYPE_CHECKING:
    from inference.locator import Found

#: The name of the result with the belt running (CellSim.trial).
BELT = "belt"
#: The sticker's face lies this far outside the target's (data_synth.meshes.sticker_parts):
#: the target's origin is this far along the sticker's z.
STICKER_DEPTH_MM = 1.2


def exact_corners(found: Found, exact_px: np.ndarray) -> Found:
    """``found`` with the network's corners replaced by the exact ones, (4, 2) in the
    image's pixels: every one found and seen (the error budget's corners-off runs; the
    network's visibility head does not judge corners it did not find)."""
    return replace(found, uv_px=np.asarray(exact_px, float), score=np.ones(4), seen=np.ones(4))


class CellSimError(ValueError):
    """A simulation that cannot run as asked (no such product, too few trials)."""


@dataclass(frozen=True)
class Sources:
    """Which error sources are on (module docstring)."""

    corners: bool = True
    pose: bool = True
    calibration: bool = True
    robot: bool = True

    @property
    def name(self) -> str:
        on = [k for k in ("corners", "pose", "calibration", "robot") if getattr(self, k)]
        if len(on) == 4:
            return "all"
        return " + ".join(on) if on else "none"


ALL = Sources()
NONE = Sources(False, False, False, False)
#: The error budget: nothing, each source alone, everything.
BUDGET = (
    NONE,
    replace(NONE, corners=True),
    replace(NONE, pose=True),
    replace(NONE, calibration=True),
    replace(NONE, robot=True),
    ALL,
)


@dataclass(frozen=True)
class BeltSim:
    """The running belt in the simulation (mixline.belt). speed_mm_s: nominal; ripple:
    its speed's variation (a share of it, at ripple_hz); mm_per_count and
    scale_error: the encoder's step and its calibration's relative error;
    exposure_ms: the guidance camera's (the unit moves during it: motion blur);
    stamp_jitter_ms: the 1-sigma error of the encoder reading latched for the image
    (the trigger against the exposure's middle); follow_jitter_ms: the controller's
    1-sigma following error, in time, once it carries a target along the belt. These
    are a line's typical values, not the paper's (its belt stops)."""

    speed_mm_s: float = 200.0
    ripple: float = 0.02
    ripple_hz: float = 0.5
    mm_per_count: float = 0.05
    scale_error: float = 1e-4
    exposure_ms: float = 1.0
    stamp_jitter_ms: float = 0.1
    follow_jitter_ms: float = 0.2


@dataclass(frozen=True)
class SecondLook:
    """The correction from the inspection camera: once arrived, the sticker's reading
    of the target against its preset; a move (second_look_move) when the position is
    off by more than tolerance_mm on an axis (x, y across the view, z along it; the
    sticker reads the distance least well) or the turn about the view by more than
    tolerance_deg, at most max_moves times; a move larger than max_move_mm or
    max_move_deg is refused (a misreading, not an error the first look left)."""

    tolerance_mm: tuple[float, float, float] = (0.1, 0.1, 0.3)
    tolerance_deg: float = 0.2
    max_moves: int = 2
    max_move_mm: float = 10.0
    max_move_deg: float = 3.0


def label_designs(catalogue: Catalogue) -> dict[str, np.ndarray]:
    """Each type's label design (data_synth.textures.label), drawn from its name: the
    same on every run."""
    import zlib

    from data_synth import textures

    return {
        p.name: textures.label(np.random.default_rng(zlib.crc32(p.name.encode())))
        for p in catalogue.products
    }


def with_label(sample, design: np.ndarray | None):
    """The drawn scene with its unit's label printed with ``design``, or without the
    label (None)."""
    placed = []
    for p in sample.scene.placed:
        if p.part.name == "label":
            if design is None:
                continue
            p = replace(p, look=replace(p.look, texture=design))
        placed.append(p)
    return replace(sample, scene=replace(sample.scene, placed=placed))


def target_delta(
    T_cam_target: np.ndarray, T_eih_target: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """A target's signed offset from its preset view: (dx, dy, dz) mm of its origin in
    the camera frame, and (dRz, dRy, dRx) deg of its RPY, wrapped to [-180, 180).

    T_cam_target: (4, 4) the target in the inspection camera; T_eih_target: the preset."""
    T_cam_target = se3.as_array("T_cam_target", T_cam_target, (4, 4))
    T_eih_target = se3.as_array("T_eih_target", T_eih_target, (4, 4))
    d_xyz = T_cam_target[:3, 3] - T_eih_target[:3, 3]
    rpy = se3.rpy_from_R(T_cam_target[:3, :3]) - se3.rpy_from_R(T_eih_target[:3, :3])
    return d_xyz, np.degrees((rpy + np.pi) % (2 * np.pi) - np.pi)


def target_error(
    T_cam_target: np.ndarray, T_eih_target: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """How far a target is from its preset view: (|dx|, |dy|, |dz|) mm and (|dRz|, |dRy|,
    |dRx|) deg, target_delta's absolute values (the paper's Table 3)."""
    d_xyz, d_rpy = target_delta(T_cam_target, T_eih_target)
    return np.abs(d_xyz), np.abs(d_rpy)


def second_look_move(
    T_cam_target_measured: np.ndarray,
    T_eih_target: np.ndarray,
    tolerance_mm: tuple[float, float, float] = (0.0, 0.0, 0.0),
    tolerance_deg: float = 0.0,
) -> np.ndarray:
    """The inspection camera's correction move, (4, 4) mm: its new pose in its present
    frame, so that the target as measured (T_cam_target_measured) lands at the preset
    (T_eih_target). Only what the sticker reads well is corrected, and only where the
    reading is off by more than the tolerance: each axis of the position (tolerance_mm,
    x, y, z of the camera), and the turn about the camera's optical axis
    (tolerance_deg). The measured tilt (off by a degree or more, README) is ignored:
    the camera keeps its axis' direction. The identity when nothing is off."""
    T_m = se3.as_array("T_cam_target_measured", T_cam_target_measured, (4, 4))
    T_p = se3.as_array("T_eih_target", T_eih_target, (4, 4))
    R = T_m[:3, :3] @ T_p[:3, :3].T  # the full turn the measurement asks for
    turn = float(np.arctan2(R[1, 0], R[0, 0]))
    R_z = se3.Rz(turn if abs(np.degrees(turn)) > tolerance_deg else 0.0)
    # The new camera C sees the target at C^-1 T_m; its position is the preset's where
    # an axis is corrected: R_z^T (t_m - t_C) = t_p.
    t = T_m[:3, 3] - R_z @ T_p[:3, 3]
    off = np.abs(T_m[:3, 3] - T_p[:3, 3]) > np.asarray(tolerance_mm, float)
    return se3.make_T(R_z, np.where(off, t, 0.0))


def T_cam_target_reached(
    truth: Cell, T_base_robot_reached: np.ndarray, T_base_object: np.ndarray, T_object_target
) -> np.ndarray:
    """The target's true pose in the inspection camera (4, 4), mm, once the flange is at
    T_base_robot_reached: the camera where the true T_robot_eih puts it."""
    T_base_cam = se3.compose(T_base_robot_reached, truth.T_robot_eih)
    return se3.compose(se3.invert(T_base_cam), T_base_object, T_object_target)


def light_screen(
    catalogue: Catalogue,
    product: Product,
    sigma_mm: float,
    tolerance_mm: float,
    rng: np.random.Generator,
) -> tuple[Product | None, tuple[float, float], str]:
    """The light screen's reading of a unit of type ``product`` (its width and height
    with N(0, sigma_mm) noise) and the type it gives: (type or None, (width, height)
    mm, why none)."""
    w = product.width_mm + rng.normal(0.0, sigma_mm)
    h = product.height_mm + rng.normal(0.0, sigma_mm)
    try:
        return identify(catalogue, w, h, tolerance_mm).product, (float(w), float(h)), ""
    except ValueError as exc:  # IdentificationError, or a reading below zero
        return None, (float(w), float(h)), str(exc)


def summary(errors: list[tuple[np.ndarray, np.ndarray]]) -> dict:
    """Means and worst cases of per-target errors [(d_xyz mm (3,), d_rpy deg (3,))]:
    mean per axis, the worst position (Euclidean) and angle (the largest axis)."""
    if not errors:
        return {
            "n": 0,
            "mean_position_error_mm": None,
            "mean_angle_error_deg": None,
            "max_position_error_mm": None,
            "max_angle_error_deg": None,
        }
    p = np.array([e[0] for e in errors])
    a = np.array([e[1] for e in errors])
    return {
        "n": len(errors),
        "mean_position_error_mm": p.mean(axis=0).tolist(),
        "mean_angle_error_deg": a.mean(axis=0).tolist(),
        "max_position_error_mm": float(np.linalg.norm(p, axis=1).max()),
        "max_angle_error_deg": float(a.max()),
    }


def calibrated_cell(
    truth: Cell,
    board_spec: str = "chessboard:9x6:30mm",
    stations: int = 15,
    corner_px: float = 0.1,
    scale: float = 0.5,
    seed: int = 0,
) -> tuple[Cell, dict]:
    """The cell as calibration leaves it: ``truth`` with T_robot_eih from Park's
    eye-in-hand over ``stations`` stations and T_base_eth from the paper's shortcut over
    as many shared views, both simulated (calib.sim) with corner noise ``corner_px``
    (at ``scale`` of the cameras' resolution) and the arm's repeatability. Returns
    (the calibrated cell, {"eye_in_hand", "eye_to_hand": (mm, deg) off the truth})."""
    from calib.boards import parse_board
    from calib.handeye import eye_in_hand, eye_to_hand_from_eih
    from calib.sim import (
        CalibrationSim,
        detect_all,
        errors,
        noisy,
        noisy_board_poses,
        noisy_flanges,
    )

    sim = CalibrationSim(truth, parse_board(board_spec), scale=scale, seed=seed)
    rng = np.random.default_rng([seed, 8])
    rep = truth.robot.repeatability_mm
    views = sim.eye_in_hand_views(stations)
    T_robot_eih = eye_in_hand(
        noisy_flanges(views.T_base_robot, rep, rng),
        noisy_board_poses(detect_all(views, sim.board), sim.eih, corner_px, rng),
        "park",
    ).T_robot_eih
    shared_eih, shared_eth = sim.shared_views(stations)
    T_base_eth = eye_to_hand_from_eih(
        noisy_flanges(shared_eih.T_base_robot, rep, rng),
        T_robot_eih,
        noisy_board_poses(detect_all(shared_eih, sim.board), sim.eih, corner_px, rng),
        noisy(detect_all(shared_eth, sim.board), corner_px, rng),
        sim.eth.camera.K,
        sim.eth.camera.dist,
    ).T_base_eth
    belief = replace(truth, T_robot_eih=T_robot_eih, T_base_eth=T_base_eth)
    report = {
        "eye_in_hand": errors(T_robot_eih, truth.T_robot_eih),
        "eye_to_hand": errors(T_base_eth, truth.T_base_eth),
    }
    return belief, report


@dataclass
class TargetResult:
    """One target of one trial under one set of sources: sent (reachable, located),
    its true error (d_xyz mm (3,), d_rpy deg (3,)) or None, the flange reached and the
    joint motion's time from the previous pose, s. With the inspection image taken:
    the error as the sticker measures it (or why it could not), the sticker's own
    error (its pose against the target's true pose in the camera, same axes), and the
    image. delta: the true error signed (target_delta). arrival_s: from the guidance
    image's capture to the arm's arrival; travel_mm: the belt's travel by then;
    untracked: the true error had the arm gone where the unit was at the capture (the
    belt not followed; None on a stopped belt). After the second look: its moves, the
    true error then (corrected, corrected_delta; the first look's when no move was
    needed) or why it made none (second_look)."""

    name: str
    sent: bool
    error: tuple[np.ndarray, np.ndarray] | None
    T_base_robot_reached: np.ndarray | None
    motion_s: float
    reason: str = ""
    measured: tuple[np.ndarray, np.ndarray] | None = None
    measure_problem: str = ""
    sticker_error: tuple[np.ndarray, np.ndarray] | None = None
    image: np.ndarray | None = None
    label: str | None = None
    label_verdict: str | None = None
    delta: tuple[np.ndarray, np.ndarray] | None = None
    arrival_s: float = 0.0
    travel_mm: float = 0.0
    untracked: tuple[np.ndarray, np.ndarray] | None = None
    corrected: tuple[np.ndarray, np.ndarray] | None = None
    corrected_delta: tuple[np.ndarray, np.ndarray] | None = None
    moves: int = 0
    second_look: str = ""
    T_cam_target_true: np.ndarray | None = None
    T_cam_target_measured: np.ndarray | None = None
    measure_s: float = 0.0


class _Clock:
    """One trial's belt, from the guidance image's capture (t = 0), mm and s: the true
    travel, the travel the arm plans with (the nominal speed) and the travel the
    controller follows (the encoder's, from the reading latched for the image). On a
    stopped belt (belt None) all three are 0."""

    def __init__(self, belt: BeltSim | None, rng: np.random.Generator) -> None:
        from mixline.belt import BeltMotion, Encoder

        self.belt, self.rng = belt, rng
        if belt is None:
            return
        self.motion = BeltMotion(
            belt.speed_mm_s, belt.ripple, belt.ripple_hz, float(rng.uniform(0, 2 * np.pi))
        )
        self.encoder = Encoder(belt.mm_per_count, belt.scale_error)
        self.s0 = float(rng.uniform(0, 1e5))  # where the belt's counts stand at the capture
        stamp = rng.normal(0.0, belt.stamp_jitter_ms / 1000)
        self.reference_mm = self._reading(stamp)  # published with the targets (belt_mm)

    def _reading(self, t_s: float) -> float:
        return self.encoder.reading_mm(self.s0 + self.motion.position_mm(t_s))

    def travel(self, t_s: float) -> float:
        """The belt's true travel since the capture."""
        if self.belt is None:
            return 0.0
        return self.motion.position_mm(t_s) - self.motion.position_mm(0.0)

    def planned(self, t_s: float) -> float:
        """The travel the arm plans its move with: the nominal speed."""
        return 0.0 if self.belt is None else self.belt.speed_mm_s * t_s

    def followed(self, t_s: float) -> float:
        """The travel the controller has carried a target by at t_s: the encoder's since
        the image's reading, with the controller's following error."""
        if self.belt is None:
            return 0.0
        lag = self.rng.normal(0.0, self.belt.follow_jitter_ms / 1000)
        return self._reading(t_s + lag) - self.reference_mm


class CellSim:
    """Trials of the closed loop (module docstring).

    truth, belief: the cell as it is and as calibrated. network: the corner network
    (inference.network's OnnxNetwork or train.evaluate's TorchRunner). locate_config:
    inference.locator.LocateConfig. synth_overrides: of configs/synth.yaml, on top of
    those the loop needs (a unit in every scene; the guidance camera exactly where the
    truth has it, at the sensor's full resolution). light_screen_sigma_mm: the light
    screen's noise per size. label_rates: the shares of units drawn with their label
    missing and with another type's (each type has a label design of its own,
    ``label_designs``). belt: a running belt (BeltSim), or None for the paper's
    stopped one. second_look: the correction from the inspection camera (SecondLook),
    or None."""

    def __init__(
        self,
        truth: Cell,
        belief: Cell,
        network,
        locate_config,
        seed: int = 0,
        synth_overrides: tuple[str, ...] = (),
        light_screen_sigma_mm: float = 2.0,
        label_rates: tuple[float, float] = (0.0, 0.0),
        belt: BeltSim | None = None,
        second_look: SecondLook | None = None,
    ) -> None:
        from data_synth.config import SynthSetup
        from data_synth.scene import Synthesizer
        from inference.locator import Locator

        overrides = (
            "unit.empty_fraction=0",
            "camera.scale=1.0",
            "camera.pose_error.rotation_deg=0",
            "camera.pose_error.translation_mm=0",
            *synth_overrides,
        )
        self.setup = SynthSetup(overrides=overrides)
        self.synth = Synthesizer(self.setup, seed)
        self.catalogue = self.setup.catalogue
        self.truth, self.belief, self.seed = truth, belief, int(seed)
        self.light_screen_sigma_mm = light_screen_sigma_mm
        missing, wrong = label_rates
        if not (0 <= missing and 0 <= wrong and missing + wrong <= 1):
            raise CellSimError(
                f"label rates must be shares that add up to 1 at most, got {label_rates}"
            )
        if belt is not None and not belt.speed_mm_s > 0:
            raise CellSimError(f"a running belt needs a speed > 0, got {belt.speed_mm_s} mm/s")
        self.label_rates = (float(missing), float(wrong))
        self.belt, self.second_look = belt, second_look
        self.designs = label_designs(self.catalogue)
        self.locators = {
            (calibrated, pose): Locator(
                belief if calibrated else truth,
                network,
                locate_config if pose else locate_config.model_copy(update={"pose": "pnp"}),
            )
            for calibrated in (False, True)
            for pose in (False, True)
        }

    #: The record's main result: every source on, on the belt as it runs.
    @property
    def main(self) -> str:
        return BELT if self.belt is not None else ALL.name

    def close(self) -> None:
        self.synth.close()

    def trial(self, index: int, budget: tuple[Sources, ...] = BUDGET, inspect: bool = True) -> dict:
        """Trial ``index``: the unit, the guidance image and the light screen once, then
        for each set of sources its location and targets (on a stopped belt). Returns
        {"index", "product", "product_seen", "light_screen_mm", "T_base_object",
        "unit_uv_px", "sample", "image", "main", "results": {name: {"located",
        "reason", "locate_ms", "targets": [TargetResult]}}}; on a running belt,
        results["belt"] is every source on with the belt running (the image blurred by
        the exposure, the arm following the belt) and ``main`` names it. inspect: on the
        main result, render each target's inspection image, measure the sticker in it
        and, with a second look, correct."""
        from mixline.belt import image_motion_px

        sample = self.synth.sample(index)
        product = sample.product
        label_state, design = self._label_state(index, product)
        sample = with_label(sample, self.designs.get(design) if design else None)
        rng = np.random.default_rng([self.seed, 9, index])
        seen, reading, why = light_screen(
            self.catalogue,
            product,
            self.light_screen_sigma_mm,
            self.truth.light_screen_tolerance_mm,
            rng,
        )
        T_eth_object = se3.compose(se3.invert(sample.T_base_eth), sample.T_base_object)
        centre_eth = se3.transform_points(T_eth_object, product.top_plate_corners_mm).mean(axis=0)
        motions = [(0.0, 0.0)]
        if self.belt is not None:
            T_eth_belt = se3.compose(se3.invert(sample.T_base_eth), self.truth.T_base_belt)
            exposure_mm = self.belt.speed_mm_s * self.belt.exposure_ms / 1000
            motions.append(
                image_motion_px(self.truth.guidance, T_eth_belt, centre_eth, exposure_mm)
            )
        images = self.synth.render_exposures(sample, motions)
        found = self.locators[(False, False)].corners(images[0])
        exact = found.camera.project(
            se3.transform_points(T_eth_object, product.top_plate_corners_mm)
        )
        results = {}
        args = (exact, seen, why, sample.T_base_object, product)
        for k, sources in enumerate(budget):
            main = self.belt is None and sources == ALL
            results[sources.name] = self._run(
                sources,
                found,
                *args,
                np.random.default_rng([self.seed, 10, index, k]),
                sample if inspect and main else None,
                label_state,
            )
        if self.belt is not None:
            results[BELT] = self._run(
                ALL,
                self.locators[(False, False)].corners(images[1]),
                *args,
                np.random.default_rng([self.seed, 10, index, len(budget)]),
                sample if inspect else None,
                label_state,
                _Clock(self.belt, np.random.default_rng([self.seed, 12, index])),
            )
        return {
            "index": index,
            "product": product.name,
            "product_seen": None if seen is None else seen.name,
            "light_screen_mm": reading,
            "T_base_object": sample.T_base_object,
            "unit_uv_px": self.truth.guidance.project(centre_eth[None])[0],
            "label": label_state,
            "sample": sample,
            "image": images[-1],
            "main": self.main,
            "results": results,
        }

    def _run(
        self,
        sources,
        found,
        exact,
        seen,
        why,
        T_base_object,
        product,
        rng,
        sample=None,
        label_state="present",
        clock: _Clock | None = None,
    ) -> dict:
        """One set of sources on one trial's unit: the location from the corners (the
        network's or the exact ones), each target sent, reached and its error; with
        ``sample``, the inspection images, their checks and the second look too. clock:
        the running belt's (None: stopped)."""
        if seen is None:
            return {
                "located": False,
                "reason": f"light screen: {why}",
                "locate_ms": 0.0,
                "targets": [],
            }
        clock = clock or _Clock(None, rng)
        locator = self.locators[(sources.calibration, sources.pose)]
        corners = found if sources.corners else exact_corners(found, exact)
        loc = locator.from_corners(corners, seen)
        out = {"located": loc.located, "reason": loc.reason, "targets": []}
        # The whole pipeline's time: the network's stages (run once for every set of
        # sources, in corners()) and the rest.
        network_ms = sum(found.timing_ms.get(k, 0.0) for k in ("preprocess", "network", "decode"))
        out["locate_ms"] = float(network_ms + loc.timing_ms.get("total", 0.0))
        if clock.belt is not None:
            out["belt_mm"] = clock.reference_mm
        if not loc.located:
            return out
        targets = {t.name: t for t in product.targets}
        q_prev = self.truth.robot.home_rad
        t_s = out["locate_ms"] / 1000  # the targets are ready: the arm sets off
        for sent in loc.targets:
            target = targets.get(sent["name"])
            if not sent["reachable"] or target is None:
                reason = (
                    sent.get("reason", "") or f"{sent['name']} is not a target of {product.name}"
                )
                out["targets"].append(TargetResult(sent["name"], False, None, None, 0.0, reason))
                continue
            T_cmd = np.asarray(sent["T_base_robot"])
            q, motion_s, why_not = self._move(
                T_cmd, q_prev, t_s, clock, np.radians(sent["joints_deg"])
            )
            if q is None:
                out["targets"].append(TargetResult(sent["name"], False, None, None, 0.0, why_not))
                continue
            q_prev, t_s = q, t_s + motion_s
            result = self._arrive(T_cmd, target, T_base_object, t_s, clock, rng, sources.robot)
            result.motion_s = motion_s
            if sample is not None:
                self._inspect(result, sample, target, clock)
                if self.second_look is not None:
                    q_prev, t_s = self._second_look(
                        result, T_cmd, q_prev, target, T_base_object, sample, clock, rng
                    )
                if target is product.targets[0] and result.image is not None:
                    result.label = label_state
                    result.label_verdict = self._check_label(result, product, target)
            out["targets"].append(result)
        return out

    def _move(self, T_cmd, q_prev, t_s, clock: _Clock, q_still=None):
        """The arm's move from q_prev to the flange pose T_cmd (4, 4, mm, where the unit
        was at the capture) carried down the belt to where the arm meets it, setting off
        at t_s: (joints (6,) or None, the move's time s, why not). q_still: T_cmd's
        joints if known (the locator's), else they are solved. On a running belt the
        meeting point and the move's time depend on each other: three rounds of
        planning settle them."""
        from inference.robot_sim import JOINT_SPEED_DEG_S

        def seconds(q):
            return float(np.max(np.abs(np.degrees(q - q_prev)))) / JOINT_SPEED_DEG_S

        if clock.belt is None and q_still is not None:
            return q_still, seconds(q_still), ""
        q = q_prev if q_still is None else q_still
        for _ in range(3 if clock.belt is not None else 1):
            travel = clock.planned(t_s + seconds(q))
            ik = self.truth.robot.ik(carry(T_cmd, self.truth.T_base_belt, travel), q_prev)
            if not ik.reachable:
                where = f" (where the arm meets the unit, {travel:.0f} mm down the belt)"
                return None, 0.0, ik.reason + (where if clock.belt is not None else "")
            q = ik.joints_rad
        return q, seconds(q), ""

    def _arrive(self, T_cmd, target, T_base_object, t_s, clock: _Clock, rng, repeat: bool):
        """The arm at T_cmd (the flange pose for the unit where it was at the capture)
        carried by the belt as the controller follows it, at t_s: the target's true error
        there, and the error had it not followed (on a running belt)."""
        followed, travel = clock.followed(t_s), clock.travel(t_s)
        reached = reached_flange(
            carry(T_cmd, self.truth.T_base_belt, followed),
            self.truth.robot.repeatability_mm,
            rng if repeat else None,
        )
        T_base_unit = carry(T_base_object, self.truth.T_base_belt, travel)
        T_ct = T_cam_target_reached(self.truth, reached, T_base_unit, target.T_object_target.T)
        delta = target_delta(T_ct, target.T_eih_target.T)
        result = TargetResult(target.name, True, (np.abs(delta[0]), np.abs(delta[1])), reached, 0.0)
        result.delta, result.arrival_s, result.travel_mm = delta, float(t_s), float(travel)
        result.T_cam_target_true = T_ct
        if clock.belt is not None:
            still = carry(reached, self.truth.T_base_belt, -followed)
            result.untracked = target_error(
                T_cam_target_reached(self.truth, still, T_base_unit, target.T_object_target.T),
                target.T_eih_target.T,
            )
        return result

    def _second_look(self, result, T_cmd, q_prev, target, T_base_object, sample, clock, rng):
        """Correct the arrived target by the sticker's reading (SecondLook), each move
        reached with the arm's repeatability, the belt still followed: fills the
        result's moves, corrected error and why it stopped; returns the arm's joints and
        the time after the last move."""

        look, preset = self.second_look, target.T_eih_target.T
        t_s, q = result.arrival_s, q_prev
        T_ct = result.T_cam_target_true
        result.corrected, result.corrected_delta = result.error, result.delta
        for _ in range(look.max_moves + 1):
            if result.T_cam_target_measured is None:
                result.second_look = f"no reading: {result.measure_problem}"
                break
            C = second_look_move(
                result.T_cam_target_measured, preset, look.tolerance_mm, look.tolerance_deg
            )
            if np.allclose(C, np.eye(4)):  # within the tolerances
                result.second_look = ""
                break
            if result.moves == look.max_moves:
                result.second_look = f"still off after {look.max_moves} moves"
                break
            move_mm = float(np.linalg.norm(C[:3, 3]))
            move_deg = float(np.degrees(se3.rotation_angle(C[:3, :3])))
            if move_mm > look.max_move_mm or move_deg > look.max_move_deg:
                result.second_look = (
                    f"move refused: {move_mm:.1f} mm, {move_deg:.2f} deg is more than "
                    f"{look.max_move_mm} mm, {look.max_move_deg} deg"
                )
                break
            eih = self.belief.T_robot_eih
            T_new = se3.compose(T_cmd, eih, C, se3.invert(eih))
            t_s += result.measure_s
            q_new, motion_s, why_not = self._move(T_new, q, t_s, clock)
            if q_new is None:
                result.second_look = f"move refused: {why_not}"
                break
            T_cmd, q, t_s = T_new, q_new, t_s + motion_s
            again = self._arrive(T_cmd, target, T_base_object, t_s, clock, rng, True)
            self._inspect(again, sample, target, clock)
            result.moves += 1
            result.corrected, result.corrected_delta = again.error, again.delta
            result.T_cam_target_measured, result.measure_s = (
                again.T_cam_target_measured,
                again.measure_s,
            )
            result.measure_problem = again.measure_problem
            if again.image is not None:
                result.image = again.image
            T_ct = again.T_cam_target_true
        result.T_cam_target_true = T_ct
        return q, t_s

    def _label_state(self, index: int, product: Product) -> tuple[str, str | None]:
        """What label unit ``index`` carries: ("present", its type's design), ("missing",
        None) or ("wrong", another type's design), drawn at the label rates."""
        rng = np.random.default_rng([self.seed, 11, index])
        missing, wrong = self.label_rates
        u = rng.random()
        if u < missing:
            return "missing", None
        others = [n for n in self.designs if n != product.name]
        if u < missing + wrong and others:
            return "wrong", others[int(rng.integers(len(others)))]
        return "present", product.name

    def _check_label(self, result: TargetResult, product: Product, target) -> str:
        """The label check on the label target's inspection image (inference.label_check),
        the label expected where the preset view puts it."""
        from data_synth.meshes import product_parts, sticker_parts
        from inference.label_check import check_label, label_corners_px

        label = next(p for p in product_parts(product) if p.name == "label")
        sticker = sticker_parts(product)[0]
        T_cam_object = se3.compose(target.T_eih_target.T, se3.invert(target.T_object_target.T))
        camera = self.truth.inspection
        corners = label_corners_px(label.mesh.vertices[[3, 2, 1, 0]], T_cam_object, camera)
        square = label_corners_px(sticker.mesh.vertices, T_cam_object, camera)
        try:
            return check_label(result.image, corners, self.designs, product.name, square).verdict
        except ValueError as exc:
            return f"unchecked: {exc}"

    def _inspect(self, result: TargetResult, sample, target, clock: _Clock) -> None:
        """The inspection image at the reached pose (the unit moved down the belt by the
        result's travel: the camera moved back by as much, the scene's fixed parts
        shifting with it), and the target's pose in it as the sticker gives it (the
        paper's measurement), against the preset and against its true pose there; the
        measurement's time (measure_s)."""
        from inference.sticker import StickerError, sticker_pose

        camera = self.truth.inspection
        T_base_cam = carry(
            se3.compose(result.T_base_robot_reached, self.truth.T_robot_eih),
            self.truth.T_base_belt,
            -result.travel_mm,
        )
        colour = self.synth.view(sample, camera, T_base_cam).colour
        result.image = (np.clip(colour, 0, 1) * 255).astype(np.uint8)
        start = time.perf_counter()
        try:
            T_cam_sticker = sticker_pose(colour, camera.K, camera.dist)
        except StickerError as exc:
            result.measure_problem = str(exc)
            return
        finally:
            result.measure_s = time.perf_counter() - start
        T_cam_target = se3.compose(T_cam_sticker, se3.translation([0.0, 0.0, STICKER_DEPTH_MM]))
        result.T_cam_target_measured = T_cam_target
        result.measured = target_error(T_cam_target, target.T_eih_target.T)
        result.sticker_error = target_error(T_cam_target, result.T_cam_target_true)


#: The paper's Table 3 (cell.md): 15 trials, the label target, (x, y, z) mm and (Rz, Ry, Rx) deg.
PAPER = {
    "trials": 15,
    "mean_position_error_mm": [3.73, 3.00, 2.75],
    "mean_angle_error_deg": [0.73, 1.94, 1.54],
    "max_position_error_mm": 7.73,
    "max_angle_error_deg": 2.95,
}


def _errors_json(e: tuple[np.ndarray, np.ndarray] | None) -> dict | None:
    if e is None:
        return None
    return {"position_error_mm": e[0].tolist(), "angle_error_deg": e[1].tolist()}


def trial_record(trial: dict, budget: tuple[Sources, ...] = (ALL,)) -> dict:
    """One trial's record (plain JSON): its main result (trial_json; every source on,
    on the belt as it runs), under "budget" the paper's target's true error for each
    set of sources run (on a stopped belt), and on a running belt the same under
    "stationary", every source on."""
    record = trial_json(trial, trial.get("main", ALL.name))
    keys = ("located", "reason", "position_error_mm", "angle_error_deg")
    record["budget"] = {}
    for sources in budget:
        r = trial_json(trial, sources)
        record["budget"][sources.name] = {k: r[k] for k in keys}
    if record["results"] != ALL.name:
        r = trial_json(trial, ALL)
        record["stationary"] = {k: r[k] for k in keys}
    return record


def _signed_json(e: tuple[np.ndarray, np.ndarray] | None) -> dict | None:
    if e is None:
        return None
    return {"position_mm": e[0].tolist(), "angle_deg": e[1].tolist()}


def trial_json(trial: dict, sources: Sources | str = ALL) -> dict:
    """One trial's record under ``sources`` (or the name of a result: "belt"): the
    paper's target (the type's first, its label) with its true error and the
    sticker's, and every target's."""
    name = sources if isinstance(sources, str) else sources.name
    r = trial["results"][name]
    rows = [
        {
            "name": t.name,
            "sent": t.sent,
            **(_errors_json(t.error) or {}),
            "delta": _signed_json(t.delta),
            "measured": _errors_json(t.measured),
            "sticker_error": _errors_json(t.sticker_error),
            **({"measure_problem": t.measure_problem} if t.measure_problem else {}),
            **({"reason": t.reason} if t.reason else {}),
            **({"label": {"truth": t.label, "verdict": t.label_verdict}} if t.label else {}),
            "motion_s": t.motion_s,
            "arrival_s": t.arrival_s,
            "travel_mm": t.travel_mm,
            "untracked": _errors_json(t.untracked),
            "corrected": _errors_json(t.corrected),
            "corrected_delta": _signed_json(t.corrected_delta),
            "moves": t.moves,
            **({"second_look": t.second_look} if t.second_look else {}),
        }
        for t in r["targets"]
    ]
    first = rows[0] if rows else {}
    return {
        "index": trial["index"],
        "results": name,
        "product": trial["product"],
        "product_seen": trial["product_seen"],
        "light_screen_mm": list(trial["light_screen_mm"]),
        "unit_uv_px": np.asarray(trial["unit_uv_px"]).tolist() if "unit_uv_px" in trial else None,
        "located": r["located"],
        "reason": r["reason"],
        "target": first.get("name"),
        "position_error_mm": first.get("position_error_mm"),
        "angle_error_deg": first.get("angle_error_deg"),
        "delta": first.get("delta"),
        "measured": first.get("measured"),
        "sticker_error": first.get("sticker_error"),
        "corrected": first.get("corrected"),
        "corrected_delta": first.get("corrected_delta"),
        "moves": first.get("moves"),
        "untracked": first.get("untracked"),
        "travel_mm": first.get("travel_mm"),
        "belt_mm": r.get("belt_mm"),
        "label": {
            "truth": trial["label"],
            "verdict": first.get("label", {}).get("verdict"),
        },
        "targets": rows,
        "locate_ms": r["locate_ms"],
        "motion_s": float(sum(t.motion_s for t in r["targets"])),
    }


LABEL_STATES = ("present", "missing", "wrong")


def label_confusion(records: list[dict]) -> dict:
    """{truth: {verdict: count}} over the trials whose label was checked, and the share
    classified right."""
    matrix = {t: dict.fromkeys(LABEL_STATES, 0) for t in LABEL_STATES}
    right = checked = 0
    for r in records:
        truth, verdict = r["label"]["truth"], r["label"]["verdict"]
        if verdict not in LABEL_STATES:
            continue
        matrix[truth][verdict] += 1
        checked += 1
        right += truth == verdict
    return {"matrix": matrix, "checked": checked, "accuracy": right / checked if checked else None}


def _as_errors(d: dict | None) -> tuple[np.ndarray, np.ndarray] | None:
    if not d or d.get("position_error_mm") is None:
        return None
    return np.asarray(d["position_error_mm"]), np.asarray(d["angle_error_deg"])


def summarise(records: list[dict]) -> dict:
    """The run's summary from its trial records (trial_record): the paper's target's
    true errors (summary's keys at the top), ``measured`` (the sticker's reading against
    the preset), ``sticker_error`` (that reading against the truth: the measurement's own
    error), every target's, the label check, the error budget, the cycle's times."""
    true = [e for r in records if (e := _as_errors(r))]
    measured = [e for r in records if (e := _as_errors(r["measured"]))]
    sticker = [e for r in records if (e := _as_errors(r.get("sticker_error")))]
    every = [e for r in records for t in r["targets"] if t["sent"] and (e := _as_errors(t))]
    names = list(records[0]["budget"]) if records else []
    s = summary(true)
    return {
        **{k: v for k, v in s.items() if k != "n"},
        "n_targets_measured": s["n"],
        "located": sum(r["located"] for r in records) / len(records) if records else None,
        "label_sent": sum(bool(r["targets"] and r["targets"][0]["sent"]) for r in records)
        / len(records)
        if records
        else None,
        "not_located": _reason_heads(r["reason"] for r in records if not r["located"]),
        "not_sent": _not_sent(records),
        "measured": summary(measured),
        "sticker_error": summary(sticker),
        "all_targets": summary(every),
        "labels": label_confusion(records),
        "budget": {
            n: summary([e for r in records if (e := _as_errors(r["budget"][n]))]) for n in names
        },
        "cycle": _cycle(records) if records else None,
        "error_split": error_split([r["delta"] for r in records if r.get("delta")]),
        "second_look": _second_look_summary(records),
        "belt": _belt_summary(records),
        "paper": PAPER,
    }


def error_split(deltas: list[dict]) -> dict:
    """Systematic and random error of signed deltas ({"position_mm": (3,), "angle_deg":
    (3,)}, target_delta's): per axis the mean (systematic: what a better calibration or
    a fixed offset would remove) and the standard deviation about it (random: what
    only a better measurement removes), as odometry benchmarks split them."""
    if not deltas:
        return {"n": 0, "systematic": None, "random": None}
    p = np.array([d["position_mm"] for d in deltas])
    a = np.array([d["angle_deg"] for d in deltas])
    sd = {"ddof": 1} if len(deltas) > 1 else {}
    return {
        "n": len(deltas),
        "systematic": {
            "position_mm": p.mean(axis=0).tolist(),
            "angle_deg": a.mean(axis=0).tolist(),
        },
        "random": {
            "position_mm": p.std(axis=0, **sd).tolist(),
            "angle_deg": a.std(axis=0, **sd).tolist(),
        },
    }


def _second_look_summary(records: list[dict]) -> dict | None:
    """Every target sent with an inspection image: its true error at the first look
    and after the second (``before``, ``after``), the paper's target alone too, how many
    correction moves each took, and why none was made where the sticker could not
    tell."""
    from collections import Counter

    sent = [t for r in records for t in r["targets"] if t["sent"] and t.get("corrected")]
    if not sent:
        return None
    label = [r for r in records if r.get("corrected")]
    return {
        "before": summary([_as_errors(t) for t in sent]),
        "after": summary([_as_errors(t["corrected"]) for t in sent]),
        "label_before": summary([_as_errors(r) for r in label]),
        "label_after": summary([_as_errors(r["corrected"]) for r in label]),
        "label_after_split": error_split([r["corrected_delta"] for r in label]),
        "moves": {str(k): v for k, v in sorted(Counter(t["moves"] for t in sent).items())},
        "not_corrected": _reason_heads(t["second_look"] for t in sent if t.get("second_look")),
    }


def _belt_summary(records: list[dict]) -> dict | None:
    """On a running belt: the paper's target's true error with the belt followed
    (``tracked``) and on the stopped belt (``stationary``), over the units where both
    reached it; had the arm not followed the belt (``untracked``); the belt's travel by
    the arm's arrival; the ratio tracked / stationary of the mean error per axis."""
    if not any("stationary" in r for r in records):
        return None
    both = [
        r for r in records if "stationary" in r and _as_errors(r) and _as_errors(r["stationary"])
    ]
    tracked = summary([_as_errors(r) for r in both])
    still = summary([_as_errors(r["stationary"]) for r in both])
    travel = np.array([r["travel_mm"] for r in both] or [np.nan])
    ratio = None
    if both:
        ratio = {
            k: (np.array(tracked[k]) / np.maximum(np.array(still[k]), 1e-12)).tolist()
            for k in ("mean_position_error_mm", "mean_angle_error_deg")
        }
    return {
        "tracked": tracked,
        "stationary": still,
        "untracked": summary([_as_errors(r["untracked"]) for r in both if r.get("untracked")]),
        "ratio_tracked_to_stationary": ratio,
        "travel_mm_median": float(np.nanmedian(travel)),
        "travel_mm_max": float(np.nanmax(travel)),
        "tracked_split": error_split([r["delta"] for r in both]),
    }


def _reason_heads(reasons) -> dict[str, int]:
    """Reasons counted by their head, the text before the first colon ("corners not
    found", "beyond the joint limits"), most frequent first."""
    from collections import Counter

    return dict(Counter(why.split(":")[0] or "unknown" for why in reasons).most_common())


def _not_sent(records: list[dict]) -> dict[str, int]:
    """Why targets of located units were not sent (out of reach, mostly), counted."""
    return _reason_heads(
        t.get("reason", "") for r in records for t in r["targets"] if not t["sent"]
    )


def _cycle(records: list[dict]) -> dict:
    """Per unit: the pipeline's time (locate and every target) and the arm's moves to
    its targets; recognition stalls nothing while its worst is below the shortest move."""
    ms = np.array([r["locate_ms"] for r in records])
    moves = np.array([r["motion_s"] for r in records if r["motion_s"] > 0] or [np.nan])
    return {
        "locate_ms_median": float(np.median(ms)),
        "locate_ms_max": float(ms.max()),
        "motion_s_median": float(np.nanmedian(moves)),
        "motion_s_min": float(np.nanmin(moves)),
    }


def read_records(path) -> list[dict]:
    """The trial records of a trials file (one JSON object per line); a last line cut
    short (the run stopped while writing it) is dropped."""
    import json
    from pathlib import Path

    records = []
    path = Path(path)
    if not path.exists():
        return records
    for line in path.read_text().splitlines():
        try:
            records.append(json.loads(line))
        except json.JSONDecodeError:
            break
    return records


def append_record(path, record: dict) -> None:
    """Append one record to a trials file as a line, flushed to disk. A last line cut
    short (the run stopped while writing it: read_records drops it) is cut off first,
    so that the record starts a line of its own."""
    import json
    import os

    with open(path, "a+b") as f:
        end = f.seek(0, os.SEEK_END)
        if end:
            f.seek(end - 1)
            if f.read(1) != b"\n":
                f.seek(0)
                f.truncate(f.read().rfind(b"\n") + 1)
        f.write((json.dumps(record) + "\n").encode())
        f.flush()
        os.fsync(f.fileno())


def contact_sheet(images: list[np.ndarray], labels: list[str], columns: int = 5) -> np.ndarray:
    """The inspection images (H, W, 3) uint8 RGB side by side, a quarter of their size,
    each with the image centre marked (where the preset puts the target) and its label;
    BGR for cv2.imwrite."""
    import cv2

    tiles = []
    for image, label in zip(images, labels, strict=True):
        small = cv2.resize(image, (image.shape[1] // 4, image.shape[0] // 4), cv2.INTER_AREA)
        tile = cv2.cvtColor(small, cv2.COLOR_RGB2BGR)
        h, w = tile.shape[:2]
        cv2.drawMarker(tile, (w // 2, h // 2), (0, 0, 255), cv2.MARKER_CROSS, 40, 1)
        cv2.putText(tile, label, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 255, 255), 1)
        tiles.append(tile)
    if not tiles:
        raise CellSimError("no inspection image to put on a contact sheet")
    blank = np.zeros_like(tiles[0])
    tiles += [blank] * (-len(tiles) % columns)
    rows = [np.hstack(tiles[i : i + columns]) for i in range(0, len(tiles), columns)]
    return np.vstack(rows)


def error_map(
    records: list[dict],
    camera,
    T_eth_belt: np.ndarray,
    area_mm: np.ndarray,
    key: str = "position_error_mm",
    title: str = "",
    scale: float = 0.25,
    cells: tuple[int, int] = (6, 5),
) -> np.ndarray:
    """(H, W, 3) uint8 BGR: the paper's target's true error against where its unit
    stood in the guidance image: each unit's top-plate centre (record "unit_uv_px") a
    dot coloured by its error's norm (record[key], mm: "position_error_mm" for the
    first look, "corrected" after the second), the usable area's outline on
    the belt, the image cut in cells x rows with the mean error of the units in each
    written in it, and the colour scale. camera: the guidance camera; T_eth_belt (4, 4)
    mm; area_mm (2, 2) [[x_min, x_max], [y_min, y_max]] on the belt; scale: of the
    camera's resolution."""
    import cv2

    w, h = int(camera.width_px * scale), int(camera.height_px * scale)
    image = np.full((h + 40, w, 3), 40, np.uint8)

    def error(r):  # the top level's, or that of a result under key ("corrected")
        e = (
            r.get(key)
            if key == "position_error_mm"
            else (r.get(key) or {}).get("position_error_mm")
        )
        return None if e is None else float(np.linalg.norm(e))

    points = [
        (np.asarray(r["unit_uv_px"]) * scale, v)
        for r in records
        if r.get("unit_uv_px") is not None and (v := error(r)) is not None
    ]
    top = max([v for _, v in points] + [1e-6])

    def colour(v):
        level = np.uint8(np.clip(255 * v / top, 0, 255))
        return tuple(
            int(c) for c in cv2.applyColorMap(np.array([[level]]), cv2.COLORMAP_TURBO)[0, 0]
        )

    # The usable area's outline on the belt, sampled along its sides (the lens bends it).
    (x0, x1), (y0, y1) = area_mm
    t = np.linspace(0, 1, 50)
    sides = [
        np.stack([x0 + (x1 - x0) * t, np.full_like(t, y0)], 1),
        np.stack([np.full_like(t, x1), y0 + (y1 - y0) * t], 1),
        np.stack([x1 - (x1 - x0) * t, np.full_like(t, y1)], 1),
        np.stack([np.full_like(t, x0), y1 - (y1 - y0) * t], 1),
    ]
    outline = np.concatenate(sides)
    xyz = se3.transform_points(T_eth_belt, np.column_stack([outline, np.zeros(len(outline))]))
    uv = camera.project(xyz) * scale
    cv2.polylines(image, [np.round(uv).astype(np.int32)], True, (200, 200, 200), 1, cv2.LINE_AA)
    nx, ny = cells
    for i in range(1, nx):
        cv2.line(image, (i * w // nx, 0), (i * w // nx, h), (70, 70, 70), 1)
    for j in range(1, ny):
        cv2.line(image, (0, j * h // ny), (w, j * h // ny), (70, 70, 70), 1)
    sums = np.zeros((ny, nx)), np.zeros((ny, nx))
    for uv_, v in points:
        cv2.circle(image, tuple(int(c) for c in np.round(uv_)), 4, colour(v), -1, cv2.LINE_AA)
        i = int(np.clip(uv_[0] * nx // w, 0, nx - 1))
        j = int(np.clip(uv_[1] * ny // h, 0, ny - 1))
        sums[0][j, i] += v
        sums[1][j, i] += 1
    font = cv2.FONT_HERSHEY_SIMPLEX
    for j in range(ny):
        for i in range(nx):
            if sums[1][j, i]:
                text = f"{sums[0][j, i] / sums[1][j, i]:.2f} ({int(sums[1][j, i])})"
                cv2.putText(
                    image,
                    text,
                    (i * w // nx + 4, j * h // ny + 14),
                    font,
                    0.4,
                    (255, 255, 255),
                    1,
                    cv2.LINE_AA,
                )
    # The colour scale, 0 to the largest error.
    bar = np.linspace(0, 255, w - 160).astype(np.uint8)[None, :].repeat(12, 0)
    image[h + 8 : h + 20, 80 : w - 80] = cv2.applyColorMap(bar, cv2.COLORMAP_TURBO)
    cv2.putText(image, "0 mm", (30, h + 19), font, 0.4, (255, 255, 255), 1, cv2.LINE_AA)
    cv2.putText(
        image, f"{top:.2f} mm", (w - 76, h + 19), font, 0.4, (255, 255, 255), 1, cv2.LINE_AA
    )
    caption = "|position error|, mean per cell (units)"
    cv2.putText(
        image,
        f"{title}: {caption}" if title else caption,
        (80, h + 36),
        font,
        0.4,
        (255, 255, 255),
        1,
        cv2.LINE_AA,
    )
    return image
