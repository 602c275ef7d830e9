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

from dataclasses import dataclass, replace

import numpy as np

from mixline import se3
from mixline.cell import Cell
from mixline.config import Catalogue, Product
from mixline.identify import identify
from mixline.robot import reached_flange

#: The sticker's face lies this far outside the target's (data_synth.meshes.sticker_parts):
#: the target's origin is this far along the sticker's z.
STICKER_DEPTH_MM = 1.2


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


def target_error(
    T_cam_target: np.ndarray, T_eih_target: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """How far a target is from its preset view: (|dx|, |dy|, |dz|) mm of its origin in
    the camera frame, and (|dRz|, |dRy|, |dRx|) deg of its RPY (the paper's Table 3).

    T_cam_target: (4, 4) the target in the inspection camera; T_eih_target: the preset."""
    T_cam_target = se3.as_array("T_cam_target", T_cam_target, (4, 4))
    T_eih_target = se3.as_array("T_eih_target", T_eih_target, (4, 4))
    d_xyz = np.abs(T_cam_target[:3, 3] - T_eih_target[:3, 3])
    rpy = se3.rpy_from_R(T_cam_target[:3, :3]) - se3.rpy_from_R(T_eih_target[:3, :3])
    d_rpy = np.abs((rpy + np.pi) % (2 * np.pi) - np.pi)
    return d_xyz, np.degrees(d_rpy)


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
    image."""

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


class CellSim:
    """Trials of the closed loop (module docstring).

    truth, belief: the cell as it is and as calibrated. network: the corner network
    (inference.network's OnnxNetwork or train.evaluate's TorchRunner). locate_config:
    inference.locator.LocateConfig. synth_overrides: of configs/synth.yaml, on top of
    those the loop needs (a unit in every scene; the guidance camera exactly where the
    truth has it, at the sensor's full resolution). light_screen_sigma_mm: the light
    screen's noise per size. label_rates: the shares of units drawn with their label
    missing and with another type's (each type has a label design of its own,
    ``label_designs``)."""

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
        self.label_rates = (float(missing), float(wrong))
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

    def close(self) -> None:
        self.synth.close()

    def trial(self, index: int, budget: tuple[Sources, ...] = BUDGET, inspect: bool = True) -> dict:
        """Trial ``index``: the unit, the guidance image and the light screen once, then
        for each set of sources its location and targets. Returns {"index", "product",
        "product_seen", "light_screen_mm", "T_base_object", "sample", "image",
        "results": {sources name: {"located", "reason", "locate_ms", "targets":
        [TargetResult]}}}. inspect: with every source on, render each target's
        inspection image and measure the sticker in it."""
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
        image, _ = self.synth.render(sample)
        T_eth_object = se3.compose(se3.invert(sample.T_base_eth), sample.T_base_object)
        found = self.locators[(False, False)].corners(image)
        exact = found.camera.project(
            se3.transform_points(T_eth_object, product.top_plate_corners_mm)
        )
        results = {}
        for k, sources in enumerate(budget):
            results[sources.name] = self._run(
                sources,
                found,
                exact,
                seen,
                why,
                sample.T_base_object,
                product,
                np.random.default_rng([self.seed, 10, index, k]),
                sample if inspect and sources == ALL else None,
                label_state,
            )
        return {
            "index": index,
            "product": product.name,
            "product_seen": None if seen is None else seen.name,
            "light_screen_mm": reading,
            "T_base_object": sample.T_base_object,
            "label": label_state,
            "sample": sample,
            "image": image,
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
    ) -> dict:
        """One set of sources on one trial's unit: the location from the corners (the
        network's or the exact ones), each target sent, reached and its error; with
        ``sample``, the inspection images and their checks too."""
        from inference.robot_sim import JOINT_SPEED_DEG_S

        if seen is None:
            return {
                "located": False,
                "reason": f"light screen: {why}",
                "locate_ms": 0.0,
                "targets": [],
            }
        locator = self.locators[(sources.calibration, sources.pose)]
        corners = found if sources.corners else replace(found, uv_px=exact, score=np.ones(4))
        loc = locator.from_corners(corners, seen)
        out = {"located": loc.located, "reason": loc.reason, "targets": []}
        # The whole pipeline's time: the network's stages (run once for every set of
        # sources, in corners()) and the rest.
        network_ms = sum(found.timing_ms.get(k, 0.0) for k in ("preprocess", "network", "decode"))
        out["locate_ms"] = float(network_ms + loc.timing_ms.get("total", 0.0))
        if not loc.located:
            return out
        targets = {t.name: t for t in product.targets}
        q_prev = self.truth.robot.home_rad
        for sent in loc.targets:
            target = targets.get(sent["name"])
            if not sent["reachable"] or target is None:
                reason = (
                    sent.get("reason", "") or f"{sent['name']} is not a target of {product.name}"
                )
                out["targets"].append(TargetResult(sent["name"], False, None, None, 0.0, reason))
                continue
            q = np.radians(sent["joints_deg"])
            motion_s = float(np.max(np.abs(np.degrees(q - q_prev)))) / JOINT_SPEED_DEG_S
            q_prev = q
            reached = reached_flange(
                np.asarray(sent["T_base_robot"]),
                self.truth.robot.repeatability_mm,
                rng if sources.robot else None,
            )
            T_ct = T_cam_target_reached(
                self.truth, reached, T_base_object, target.T_object_target.T
            )
            error = target_error(T_ct, target.T_eih_target.T)
            result = TargetResult(target.name, True, error, reached, motion_s)
            if sample is not None:
                self._inspect(result, sample, target, T_ct)
                if target is product.targets[0] and result.image is not None:
                    result.label = label_state
                    result.label_verdict = self._check_label(result, product, target)
            out["targets"].append(result)
        return out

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

    def _inspect(self, result: TargetResult, sample, target, T_cam_target_true: np.ndarray) -> None:
        """The inspection image at the reached pose, and the target's pose in it as the
        sticker gives it (the paper's measurement), against the preset and against its
        true pose there (T_cam_target_true (4, 4), mm)."""
        from inference.sticker import StickerError, sticker_pose

        camera = self.truth.inspection
        T_base_cam = se3.compose(result.T_base_robot_reached, self.truth.T_robot_eih)
        colour = self.synth.view(sample, camera, T_base_cam).colour
        result.image = (np.clip(colour, 0, 1) * 255).astype(np.uint8)
        try:
            T_cam_sticker = sticker_pose(colour, camera.K, camera.dist)
        except StickerError as exc:
            result.measure_problem = str(exc)
            return
        T_cam_target = se3.compose(T_cam_sticker, se3.translation([0.0, 0.0, STICKER_DEPTH_MM]))
        result.measured = target_error(T_cam_target, target.T_eih_target.T)
        result.sticker_error = target_error(T_cam_target, T_cam_target_true)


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
    """One trial's record (plain JSON): everything on (trial_json), and under
    "budget" the paper's target's true error for each set of sources run."""
    record = trial_json(trial, ALL)
    record["budget"] = {}
    for sources in budget:
        r = trial_json(trial, sources)
        record["budget"][sources.name] = {
            k: r[k] for k in ("located", "reason", "position_error_mm", "angle_error_deg")
        }
    return record


def trial_json(trial: dict, sources: Sources = ALL) -> dict:
    """One trial's record under ``sources``: the paper's target (the type's first, its
    label) with its true error and the sticker's, and every target's."""
    r = trial["results"][sources.name]
    rows = [
        {
            "name": t.name,
            "sent": t.sent,
            **(_errors_json(t.error) or {}),
            "measured": _errors_json(t.measured),
            "sticker_error": _errors_json(t.sticker_error),
            **({"measure_problem": t.measure_problem} if t.measure_problem else {}),
            **({"reason": t.reason} if t.reason else {}),
            **({"label": {"truth": t.label, "verdict": t.label_verdict}} if t.label else {}),
            "motion_s": t.motion_s,
        }
        for t in r["targets"]
    ]
    first = rows[0] if rows else None
    return {
        "index": trial["index"],
        "product": trial["product"],
        "product_seen": trial["product_seen"],
        "light_screen_mm": list(trial["light_screen_mm"]),
        "located": r["located"],
        "reason": r["reason"],
        "target": None if first is None else first["name"],
        "position_error_mm": None if first is None else first.get("position_error_mm"),
        "angle_error_deg": None if first is None else first.get("angle_error_deg"),
        "measured": None if first is None else first["measured"],
        "sticker_error": None if first is None else first["sticker_error"],
        "label": {
            "truth": trial["label"],
            "verdict": None if first is None else first.get("label", {}).get("verdict"),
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
        "paper": PAPER,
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
    """Append one record to a trials file as a line, flushed to disk."""
    import json
    import os

    with open(path, "a") as f:
        f.write(json.dumps(record) + "\n")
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
