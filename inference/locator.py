"""The locate pipeline: a guidance image in, the unit's pose and gripper targets out.

Image: a numpy array from the guidance camera, grey (H, W) or (H, W, 1), or OpenCV's
BGR (H, W, 3) / BGRA (H, W, 4); uint8, uint16, or float in [0, 1]. It must show the
calibrated camera's whole field at some scale (the full 2592 x 1944 sensor, or the
same resampled, as the synthetic images at 648 x 486).

Steps: grey -> resize to the network's working width -> zero pad to a multiple of 16 ->
network (onnxruntime or PyTorch) -> decode (inference.decode: 3x3 NMS, the 0.8
threshold, sub-pixel peak; a corner the network's visibility head calls hidden is not
used) -> corners mapped back to the image's pixels exactly
(u = (u_work + 0.5) / r - 0.5 for a resize by r) -> the plate's parallelogram (with all
four corners used and off one, the lowest-scored completed from the other three:
inference.parallelogram; locate.yaml's complete_parallelogram, where the pose is the
outline's) -> undistorted with the camera model -> checks -> pose (inference.pose:
PnP, the plane's) -> refined on the top plate's outline in the image itself, at its own
resolution (inference.edges) -> targets (cell.md's chain) with their 1-sigma.

Nothing is sent when the unit is not certain: too few corners, a quadrilateral that is
not convex or not in TL, TR, BR, BL order, a corner found off the outline with too few
others to go on without it, a pose from three corners that moves when more of the
edges next to the missing one are left out, a pose that moves without a corner found
where neither of its edges is seen, a unit that is not seated flat, or a top plate
whose size does not match the product type give ``located = False`` and a ``reason``
that names what is wrong.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from itertools import combinations
from pathlib import Path
from typing import Annotated, Any, Literal

import cv2
import numpy as np
from pydantic import Field

from inference.decode import THRESHOLD, called_hidden, decode
from inference.edges import EDGES, HIDDEN_REACH, EdgeFit, refine_pose
from inference.parallelogram import complete_corners
from inference.pose import (
    PoseError,
    PoseEstimate,
    plane_pose,
    plate_size_mm,
    pnp,
    propagate,
    reprojection_rms,
    size_error_mm,
    tilt_rad,
)
from inference.rotations import RotationEnsemble
from mixline import se3
from mixline.camera import Camera, scaled_camera, undistort_pixels
from mixline.cell import Cell, gripper_pose, product_targets
from mixline.config import CONFIG_DIR, CORNER_NAMES, Product, Strict, load_model
from models.corner_net import MULTIPLE

#: An outline fit whose edges scatter more about it (robust 1 sigma, working pixels)
#: fits something else than the plate's edges.
MAX_OUTLINE_SCALE_PX = 0.5
#: Narrower images hold too few pixels per unit to find corners in.
MIN_WIDTH_PX = 64
REPO = Path(__file__).resolve().parent.parent


class LocateInputError(ValueError):
    """An image the pipeline cannot take (empty, wrong shape or type, wrong size)."""


class LocateConfig(Strict):
    """configs/locate.yaml (see there)."""

    model: str = "../models/reference/model.onnx"
    threads: Annotated[int, Field(ge=0)] = 0
    working_width_px: Annotated[int, Field(ge=32)] = 648
    views: Literal[1, 2, 4] = 1
    corner_sigma_px: Annotated[float, Field(gt=0)] = 0.5
    pose: Literal["auto", "pnp", "plane", "edges"] = "auto"
    outline_search_px: Annotated[float, Field(gt=0)] = 2.0
    max_tilt_deg: Annotated[float, Field(gt=0)] = 2.0
    size_tolerance_mm: Annotated[float, Field(gt=0)] = 15.0
    height_tolerance_mm: Annotated[float, Field(gt=0)] = 10.0
    min_corners: Annotated[int, Field(ge=2, le=4)] = 3
    stray_corner_sigma: Annotated[float, Field(gt=0)] = 4.0
    corner_huber_sigma: Annotated[float, Field(gt=0)] | None = None
    recheck_reach: Annotated[float, Field(gt=HIDDEN_REACH, lt=1)] = 0.5
    recheck_mm: Annotated[float, Field(ge=0)] = 3.0
    max_turn_sigma_deg: Annotated[float, Field(gt=0)] | None = 0.15
    complete_parallelogram: bool = False


def load_locate_config(path: Path | str = CONFIG_DIR / "locate.yaml") -> tuple[LocateConfig, Path]:
    """The config and the model file it names (relative paths: to the config's folder)."""
    cfg = load_model(LocateConfig, path)
    model = Path(cfg.model)
    return cfg, model if model.is_absolute() else (Path(path).parent / model).resolve()


def as_grey(image: Any) -> np.ndarray:
    """Any accepted image (module docstring) -> (H, W) float32 in [0, 1]."""
    if not isinstance(image, np.ndarray):
        raise LocateInputError(f"the image must be a numpy array, got {type(image).__name__}")
    if image.size == 0:
        raise LocateInputError("the image is empty")
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[..., 0]
    if image.dtype not in (np.uint8, np.uint16, np.float32, np.float64):
        raise LocateInputError(f"unsupported pixel type {image.dtype} (uint8, uint16, float)")
    if image.ndim == 3 and image.shape[2] in (3, 4):
        code = cv2.COLOR_BGR2GRAY if image.shape[2] == 3 else cv2.COLOR_BGRA2GRAY
        if image.dtype == np.float64:
            image = image.astype(np.float32)
        image = cv2.cvtColor(image, code)
    if image.ndim != 2:
        raise LocateInputError(f"the image must be grey, BGR or BGRA, got shape {image.shape}")
    if image.dtype in (np.uint8, np.uint16):  # one pass, as astype then / (bit for bit)
        full = np.float32(np.iinfo(image.dtype).max)
        return np.divide(image, full, dtype=np.float32)
    if not np.all(np.isfinite(image)) or image.min() < 0 or image.max() > 1:
        raise LocateInputError("a float image must hold finite values in [0, 1]")
    return image.astype(np.float32)


def as_grey_u8(image: Any) -> np.ndarray:
    """Any accepted image (as_grey) -> (H, W) uint8 grey, for pictures."""
    return (as_grey(image) * 255).round().astype(np.uint8)


def image_camera(camera: Camera, width_px: int, height_px: int) -> Camera:
    """The calibrated camera at the image's size: the same field at scale width / width."""
    if width_px < MIN_WIDTH_PX:
        raise LocateInputError(
            f"a {width_px} x {height_px} image is too small (at least {MIN_WIDTH_PX} px wide)"
        )
    scale = width_px / camera.width_px
    if abs(camera.height_px * scale - height_px) > 0.5 or scale > 1:
        raise LocateInputError(
            f"a {width_px} x {height_px} image is not the guidance camera's "
            f"{camera.width_px} x {camera.height_px} field at any scale up to 1"
        )
    try:
        return scaled_camera(camera, scale)
    except ValueError as exc:
        raise LocateInputError(f"image size {width_px} x {height_px}: {exc}") from None


@dataclass
class Found:
    """What the network found in one image: uv_px (4, 2) each heatmap's top peak in the
    image's (distorted) pixels, its score (4,); seen (4,) the visibility head's value
    there (1 without a head); the camera at the image's size; r, the resize factor to
    the working resolution; timing_ms per stage; grey (H, W) float32, the image itself
    (the outline is fitted in it); cell (4, 2) int, each peak's output cell (column,
    row; None if not known); completed (4,) bool, the corner whose position is the
    plate's parallelogram's (inference.parallelogram), not its peak's. ``found``: the
    corners the pipeline uses."""

    uv_px: np.ndarray
    score: np.ndarray
    camera: Camera
    r: float
    timing_ms: dict[str, float]
    grey: np.ndarray
    seen: np.ndarray = field(default_factory=lambda: np.ones(4))
    cell: np.ndarray | None = None
    completed: np.ndarray = field(default_factory=lambda: np.zeros(4, bool))

    @property
    def found(self) -> np.ndarray:
        """(4,) bool: the score beats the threshold and the corner is called seen."""
        return (self.score > THRESHOLD) & ~self.called_hidden

    @property
    def called_hidden(self) -> np.ndarray:
        """(4,) bool: the score beats the threshold but the visibility head calls the
        corner hidden (under something: the peak is not the corner)."""
        return called_hidden(self.score, self.seen)


@dataclass
class Location:
    """The plain result of one image (see to_json for the schema's keys).

    uv_px (4, 2): the corners in the image's (distorted) pixels; score (4,); found (4,)
    the corners used. T_eth_object (4, 4) mm or None. poses: every pose computed, by
    method. seen (4,): the visibility head's value at each corner (1 without a head).
    completed (4,): the corner placed by the plate's parallelogram (Found.completed).
    """

    located: bool
    reason: str
    product: str
    uv_px: np.ndarray
    score: np.ndarray
    found: np.ndarray
    T_eth_object: np.ndarray | None = None
    pose_method: str | None = None
    reprojection_error_px: float | None = None
    poses: dict[str, PoseEstimate] = field(default_factory=dict)
    tilt_deg: float | None = None
    plate_size_mm: np.ndarray | None = None
    size_error_mm: float | None = None
    targets: list[dict] = field(default_factory=list)
    timing_ms: dict[str, float] = field(default_factory=dict)
    #: Corners found but set aside: name -> working pixels from the outline's corner.
    set_aside_px: dict[str, float] = field(default_factory=dict)
    #: With a corner not found: how far (mm) the plate's corners moved when the outline
    #: was fitted again with more of the edges next to it left out (Locator._recheck);
    #: with a corner found where neither of its edges is seen, without that corner
    #: (Locator._unconfirmed_corner); the larger where both were fitted again.
    recheck_mm: float | None = None
    seen: np.ndarray = field(default_factory=lambda: np.ones(4))
    #: The last outline fit's largest 1-sigma turn (turn_sigma_deg, deg); None before one.
    turn_sigma_deg: float | None = None
    #: Refused because that fit held the plate's turn by less than max_turn_sigma_deg:
    #: what this view shows, not the unit, is wanting (another view may hold it).
    turn_refused: bool = False
    completed: np.ndarray = field(default_factory=lambda: np.zeros(4, bool))

    @property
    def called_hidden(self) -> np.ndarray:
        """(4,) bool: found by the heatmaps, but the visibility head calls it hidden."""
        return called_hidden(self.score, self.seen)

    def to_json(self) -> dict:
        """The result as plain JSON types (README: the locate schema)."""
        corners = [
            {
                "name": n,
                "uv_px": self.uv_px[k].tolist(),
                "score": float(self.score[k]),
                "found": bool(self.found[k]),
                "seen": float(self.seen[k]),
                "called_hidden": bool(self.called_hidden[k]),
                "set_aside": n in self.set_aside_px,
                "completed": bool(self.completed[k]),
            }
            for k, n in enumerate(CORNER_NAMES)
        ]
        poses = {
            m: {
                "T_eth_object": p.T_eth_object.tolist(),
                "reprojection_error_px": p.reprojection_error_px,
                "corners": [CORNER_NAMES[k] for k in p.corners],
            }
            | ({"outline": p.outline} if p.outline is not None else {})
            for m, p in self.poses.items()
        }
        return {
            "located": self.located,
            "reason": self.reason,
            "product": self.product,
            "corners": corners,
            "T_eth_object": None if self.T_eth_object is None else self.T_eth_object.tolist(),
            "pose_method": self.pose_method,
            "reprojection_error_px": self.reprojection_error_px,
            "tilt_deg": self.tilt_deg,
            "plate_size_mm": None if self.plate_size_mm is None else self.plate_size_mm.tolist(),
            "size_error_mm": self.size_error_mm,
            "recheck_mm": self.recheck_mm,
            "turn_sigma_deg": self.turn_sigma_deg,
            "poses": poses,
            "targets": self.targets,
            "timing_ms": self.timing_ms,
        }


def quad_problem(uv_px: np.ndarray) -> str:
    """ "" if TL, TR, BR, BL (4, 2) image pixels (v down) form a convex quadrilateral in
    that turning order, else what is wrong with it."""
    p = np.asarray(uv_px, float)
    e = np.roll(p, -1, axis=0) - p
    cross = e[:, 0] * np.roll(e, -1, axis=0)[:, 1] - e[:, 1] * np.roll(e, -1, axis=0)[:, 0]
    if np.all(cross < 0):
        return "the corners run the wrong way round (TL, TR, BR, BL mirrored)"
    if not np.all(cross > 0):
        bad = [CORNER_NAMES[(k + 1) % 4] for k in np.flatnonzero(cross <= 0)]
        return f"the corners do not form a convex quadrilateral (at {', '.join(bad)})"
    return ""


def corner_offsets_px(
    camera: Camera, T_eth_object: np.ndarray, product: Product, uv_px: np.ndarray
) -> np.ndarray:
    """(4,) image pixels from each corner uv_px (4, 2) (TL, TR, BR, BL, distorted) to
    where the pose T_eth_object (4, 4) mm puts that top-plate corner in ``camera``."""
    xyz = se3.transform_points(T_eth_object, product.top_plate_corners_mm)
    return np.linalg.norm(camera.project(xyz) - uv_px, axis=1)


def corner_shift_mm(T_a: np.ndarray, T_b: np.ndarray, xyz_object_mm: np.ndarray) -> float:
    """How far (mm) the points xyz_object_mm (N, 3), object frame, lie apart at the poses
    T_a and T_b (4, 4) of the object in one frame: the largest of their distances."""
    a = se3.transform_points(T_a, xyz_object_mm)
    b = se3.transform_points(T_b, xyz_object_mm)
    return float(np.max(np.linalg.norm(a - b, axis=1)))


def recheck_problem(refit: str, shift_mm: float | None, limit_mm: float, failure: str = "") -> str:
    """Why a pose is not to be trusted after its outline was fitted again (``refit``
    says how, and ends where the verdict follows: "with more of the edges next to BL
    left out,"), or "": the second fit failed (``failure``, its error), or the plate's
    corners moved more than ``limit_mm`` between the two fits (``shift_mm``,
    corner_shift_mm)."""
    if failure:
        return f"unsure: {refit} the outline does not fit ({failure})"
    if shift_mm is not None and shift_mm > limit_mm:
        return f"unsure: {refit} the plate's corners move {shift_mm:.1f} mm (limit {limit_mm:g})"
    return ""


def turn_sigma_deg(fit: EdgeFit) -> float:
    """How well an outline fit holds the plate's turn: the largest 1-sigma rotation
    (deg) about the camera's axes in its covariance (fit.cov_delta, rotation first)."""
    return float(np.degrees(np.sqrt(np.max(np.diag(fit.cov_delta)[:3]))))


def targets_with_sigma(
    cell: Cell, product: Product, T_eth_object: np.ndarray, cov_delta: np.ndarray
) -> list[dict]:
    """Each of the product's targets (mixline.cell.product_targets) as JSON, with the
    1-sigma of its flange pose (sigma_xyz_mm, sigma_rpy_deg) from cov_delta (6, 6), the
    covariance of a perturbation of T_eth_object (4, 4) (inference.pose.perturb)."""
    out = []
    for sol, target in zip(
        product_targets(cell, product, T_eth_object), product.targets, strict=True
    ):
        # The chain is T_base_eth @ T_eth_object @ T_object_robot: the last factor
        # (the flange in the object's frame) does not depend on the pose.
        T_object_robot = gripper_pose(
            np.eye(4),
            np.eye(4),
            target.T_object_target.T,
            target.T_eih_target.T,
            cell.T_robot_eih,
        )

        def chain(T, T_object_robot=T_object_robot):
            return cell.T_base_eth @ T @ T_object_robot

        s_xyz, s_rpy = propagate(chain, T_eth_object, cov_delta)
        out.append(
            sol.to_json()
            | {"sigma_xyz_mm": s_xyz.tolist(), "sigma_rpy_deg": np.degrees(s_rpy).tolist()}
        )
    return out


def outline_fit_problem(
    fit: EdgeFit,
    corner_off_px: float,
    T_belt_object: np.ndarray,
    product: Product,
    working_scale: float,
    sigma_px: float,
    height_tolerance_mm: float,
    max_turn_sigma_deg: float | None = None,
) -> str:
    """Why an outline fit is not to be trusted, or "": its covariance must hold the
    plate's turn (its largest 1-sigma rotation about the camera's axes at most
    max_turn_sigma_deg; None: not checked), it must hold edges both ways round (parallel
    edges alone leave it sliding), fit them closely, agree with the corners found
    (corner_off_px, their median distance, within 3 sigma), and put the plate
    (T_belt_object (4, 4) mm, the fit's pose on the belt) at the type's height above the
    belt (a fit on the lip or a neighbour's edge does not). working_scale: the network's
    resolution over the image's."""
    if max_turn_sigma_deg is not None:
        turn_deg = turn_sigma_deg(fit)
        if turn_deg > max_turn_sigma_deg:
            return (
                f"it holds the plate's turn to {turn_deg:.2f} deg only (1 sigma; at most "
                f"{max_turn_sigma_deg:g})"
            )
    used = {name for name, n in fit.points.items() if n > 0}
    if not (used & {"back", "front"} and used & {"left", "right"}):
        return f"only the {' and '.join(sorted(used))} edge(s) found"
    limit_px = MAX_OUTLINE_SCALE_PX / working_scale
    if fit.scale_px > limit_px:
        return f"the edges scatter {fit.scale_px:.2f} px about it (limit {limit_px:.2f})"
    if corner_off_px > 3 * sigma_px:
        return (
            f"it puts the corners {corner_off_px:.1f} px from those found "
            f"(limit {3 * sigma_px:.1f})"
        )
    centre = [[product.width_mm / 2, product.depth_mm / 2, 0.0]]
    height = float(se3.transform_points(T_belt_object, centre)[0, 2])
    if abs(height - product.height_mm) > height_tolerance_mm:
        return (
            f"it puts the plate {height:.0f} mm above the belt, "
            f"{product.name} is {product.height_mm:g} mm high"
        )
    return ""


class Locator:
    """The locate pipeline for one cell (module docstring).

    network: a callable of a numpy (B, 1, H, W) float32 -> {"heatmaps", "offsets",
    "stride"}, such as inference.network.OnnxNetwork or, for a PyTorch CornerNet,
    train.evaluate.TorchRunner (its ``sigma_cells``, if it has one, decodes a network
    without offsets); run on ``config.views``
    quarter-turned views of each image (inference.rotations) if more than one.
    """

    def __init__(self, cell: Cell, network, config: LocateConfig | None = None) -> None:
        self.cell = cell
        self.config = config = config or LocateConfig()
        self.network = network if config.views == 1 else RotationEnsemble(network, config.views)
        self.T_eth_belt = cell.T_eth_belt
        scale = config.working_width_px / cell.guidance.width_px
        self.working_hw = (round(cell.guidance.height_px * scale), config.working_width_px)

    def corners(self, image: Any) -> Found:
        """The corners the network finds in one image (LocateInputError for an image
        the pipeline cannot take)."""
        t0 = time.perf_counter()
        grey = as_grey(image)
        h, w = grey.shape
        camera = image_camera(self.cell.guidance, w, h)
        wh, ww = self.working_hw
        work = grey
        if (h, w) != (wh, ww):
            interp = cv2.INTER_AREA if w > ww else cv2.INTER_LINEAR
            work = cv2.resize(grey, (ww, wh), interpolation=interp)
        x = np.pad(work, ((0, (-wh) % MULTIPLE), (0, (-ww) % MULTIPLE)))[None, None]
        t1 = time.perf_counter()
        out = self.network(x)
        t2 = time.perf_counter()
        heat = np.asarray(out["heatmaps"])
        offsets = None if out["offsets"] is None else np.asarray(out["offsets"])
        # A network without offsets is decoded with its targets' width, as evaluation does.
        sigma = getattr(self.network, "sigma_cells", None)
        vis = out.get("visibility")
        peaks = decode(heat, offsets, out["stride"], THRESHOLD, sigma_cells=sigma, visibility=vis)
        r = np.array([ww / w, wh / h])
        uv = (peaks.uv_px[0] + 0.5) / r - 0.5
        found = Found(
            uv, peaks.score[0], camera, float(r[0]), {}, grey, peaks.seen[0], peaks.cell[0]
        )
        # Corners off a parallelogram are a corner put off or a unit tilted: only the
        # outline tells which (a completed corner it does not confirm is set aside, and
        # the tilt is the outline's), so a pose from the corners alone gets them as found.
        if self.config.complete_parallelogram and self.config.pose == "edges":
            fixed, done = complete_corners(
                uv[None], found.found[None], found.score[None], camera, self.T_eth_belt[:3, :3]
            )
            found.uv_px, found.completed = fixed[0], done[0]
        t3 = time.perf_counter()
        timing = {"preprocess": t1 - t0, "network": t2 - t1, "decode": t3 - t2}
        found.timing_ms = {k: 1000 * v for k, v in timing.items()}
        return found

    def locate(self, image: Any, product: Product) -> Location:
        """The unit of type ``product`` in ``image``: a Location (never raises for what
        the image shows; LocateInputError for an image it cannot take)."""
        t_start = time.perf_counter()
        return self.from_corners(self.corners(image), product, t_start)

    def locate_any(self, image: Any, products: list[Product]) -> Location:
        """The unit in ``image`` when its type is not known: the network runs once and
        each type's pose is tried; the type whose top plate matches the measured one
        best is kept (it must pass every check, else the closest is returned with its
        reason)."""
        t_start = time.perf_counter()
        found = self.corners(image)
        # A type whose spacing no set of these corners can match would be refused by its
        # own pipeline (the size check), so it is tried only when no other type passes:
        # the result is the same, at one outline fit per image instead of one per type.
        may_fit = [self.spacing_may_fit(found, p) for p in products]
        results: list[Location | None] = [
            self.from_corners(found, p, t_start) if ok else None
            for p, ok in zip(products, may_fit, strict=True)
        ]
        if not any(loc is not None and loc.located for loc in results):
            results = [
                loc if loc is not None else self.from_corners(found, p, t_start)
                for loc, p in zip(results, products, strict=True)
            ]

        def mismatch(loc: Location, p: Product) -> float:
            if loc.plate_size_mm is None:
                return np.inf
            return float(np.max(np.abs(loc.plate_size_mm - [p.width_mm, p.depth_mm])))

        tried = [(loc, p) for loc, p in zip(results, products, strict=True) if loc is not None]
        ranked = sorted(tried, key=lambda lp: (not lp[0].located, mismatch(*lp)))
        best = ranked[0][0]
        if not best.located and best.plate_size_mm is not None:
            w, d = best.plate_size_mm
            best.reason = (
                f"no product type matches the top plate ({w:.0f} x {d:.0f} mm): {best.reason}"
            )
        best.timing_ms["total"] = 1000 * (time.perf_counter() - t_start)
        return best

    @property
    def corners_needed(self) -> int:
        """The fewest corners a pose is made from: PnP's 4, else min_corners (at least 2,
        as the size check's pairs need)."""
        return 4 if self.config.pose == "pnp" else self.config.min_corners

    def spacing_may_fit(self, found: Found, product: Product) -> bool:
        """False when from_corners must refuse ``product`` for these corners on the size
        check: the pose ends on the corners found less any set aside one at a time, never
        fewer than min_corners, and a subset's largest spacing error is at most its
        superset's, so if every subset of that least size is more than
        size_tolerance_mm off, so is whatever set the pose would end on. True whenever
        that cannot be told (too few corners, a ray that misses the plate's plane)."""
        cfg = self.config
        seen = np.flatnonzero(found.found)
        least = self.corners_needed
        if len(seen) < least:
            return True
        camera = found.camera
        ideal = undistort_pixels(found.uv_px[seen], camera.K, camera.dist)
        obj = product.top_plate_corners_mm[seen]
        try:
            return any(
                size_error_mm(ideal[list(s)], obj[list(s)], camera.K, self.T_eth_belt,
                              product.height_mm) <= cfg.size_tolerance_mm
                for s in combinations(range(len(seen)), least)
            )  # fmt: skip
        except PoseError:
            return True

    def from_corners(
        self, found: Found, product: Product, t_start: float | None = None
    ) -> Location:
        """The rest of the pipeline from corners() onwards, for one product type."""
        t_start = time.perf_counter() if t_start is None else t_start
        timing = dict(found.timing_ms)
        uv, score = found.uv_px, found.score
        loc = Location(
            False,
            "",
            product.name,
            uv,
            score,
            found.found,
            timing_ms=timing,
            seen=found.seen,
            completed=found.completed,
        )
        t0 = time.perf_counter()
        self._pose(loc, found, product)
        timing["pose"] = 1000 * (time.perf_counter() - t0)
        if loc.located:
            t0 = time.perf_counter()
            self._targets(loc, product)
            timing["targets"] = 1000 * (time.perf_counter() - t0)
        timing["total"] = 1000 * (time.perf_counter() - t_start)
        return loc

    def _pose(self, loc: Location, found: Found, product: Product) -> None:
        cfg = self.config
        camera = found.camera
        seen = [k for k in range(4) if loc.found[k]]
        missing = [
            CORNER_NAMES[k] + (" (called hidden)" if found.called_hidden[k] else "")
            for k in range(4)
            if not loc.found[k] and CORNER_NAMES[k] not in loc.set_aside_px
        ]
        if len(seen) == 0 and not found.called_hidden.any():
            loc.reason = "no unit: no corner found"
            return
        if len(seen) < self.corners_needed:
            loc.reason = f"corners not found: {', '.join(missing)}"
            return
        ideal = undistort_pixels(loc.uv_px, camera.K, camera.dist)
        if len(seen) == 4 and (problem := quad_problem(ideal)):
            loc.reason = problem
            return
        obj = product.top_plate_corners_mm
        sigma = cfg.corner_sigma_px / found.r  # in the image's pixels
        height = product.height_mm
        try:
            if len(seen) == 4:  # PnP needs no height: it tells a unit that is not flat
                loc.poses["pnp"] = pnp(obj, ideal, camera.K, sigma)
            if cfg.pose != "pnp":
                loc.poses["plane"] = plane_pose(
                    obj[seen], ideal[seen], camera.K, self.T_eth_belt, height, sigma, tuple(seen)
                )
            outline_problem = ""
            if cfg.pose in ("auto", "edges"):
                outline_problem = self._fit_outline(loc, found, product, seen, ideal, sigma)
                if outline_problem and cfg.pose == "edges":
                    loc.reason = f"the top plate's outline: {outline_problem}"
                    # The turn is checked first: over the limit, it is the refusal.
                    limit = cfg.max_turn_sigma_deg
                    turn = loc.turn_sigma_deg
                    loc.turn_refused = None not in (limit, turn) and turn > limit
                    return
                stray = None if outline_problem else self._stray_corner(loc, found, product, seen)
                if stray is not None:
                    k, off_px = stray
                    if len(seen) <= cfg.min_corners:  # the others are too few to go on
                        loc.reason = (
                            f"{CORNER_NAMES[k]} is {off_px:.1f} px from the outline's corner, "
                            f"and without it {len(seen) - 1} corners are too few"
                        )
                        return
                    loc.found[k] = False  # the pose again without it
                    loc.set_aside_px[CORNER_NAMES[k]] = off_px
                    loc.poses.clear()
                    loc.turn_sigma_deg = None
                    self._pose(loc, found, product)
                    return
            six_dof = loc.poses.get("edges") or loc.poses.get("pnp")
            if six_dof is not None:
                loc.tilt_deg = float(np.degrees(tilt_rad(six_dof.T_eth_object, self.T_eth_belt)))
                if loc.tilt_deg > cfg.max_tilt_deg:
                    loc.reason = (
                        f"not seated flat: tilted {loc.tilt_deg:.1f} deg "
                        f"(limit {cfg.max_tilt_deg:g})"
                    )
                    return
            if len(seen) == 4:
                loc.plate_size_mm = plate_size_mm(ideal, camera.K, self.T_eth_belt, height)
            # The spacing of the corners seen tells a wrong type (or a wrong label).
            loc.size_error_mm = size_error_mm(
                ideal[seen], obj[seen], camera.K, self.T_eth_belt, height
            )
            if loc.size_error_mm > cfg.size_tolerance_mm:
                nominal = f"{product.width_mm:g} x {product.depth_mm:g} mm"
                measured = (
                    f"measures {loc.plate_size_mm[0]:.0f} x {loc.plate_size_mm[1]:.0f} mm"
                    if loc.plate_size_mm is not None
                    else f"is {loc.size_error_mm:.0f} mm off in its corners' spacing"
                )
                loc.reason = (
                    f"the top plate {measured}, {product.name} is {nominal}: "
                    "another type or a wrong label?"
                )
                return
            # Last: a tilted unit or a wrong type is told as such, not as unsure.
            if "edges" in loc.poses and cfg.recheck_mm > 0:
                problem = self._unconfirmed_corner(loc, found, product, seen, sigma)
                if not problem and len(seen) < 4:
                    problem = self._recheck(loc, found, product, seen, sigma)
                if problem:
                    loc.reason = problem
                    return
        except PoseError as exc:
            loc.reason = str(exc)
            return
        if cfg.pose == "auto":
            method = "edges" if "edges" in loc.poses else "plane"
        else:
            method = cfg.pose
        chosen = loc.poses[method]
        loc.located = True
        loc.pose_method = method
        loc.T_eth_object = chosen.T_eth_object
        loc.reprojection_error_px = chosen.reprojection_error_px
        notes = []
        if missing or loc.set_aside_px:
            why = [f"{', '.join(missing)} not found"] if missing else []
            why += [
                f"{name} set aside, {off:.1f} px from the outline's corner"
                for name, off in loc.set_aside_px.items()
            ]
            notes.append(f"from {len(seen)} corners ({'; '.join(why)})")
        if outline_problem:
            notes.append(f"outline not used: {outline_problem}")
        loc.reason = "; ".join(notes)

    def _stray_corner(
        self, loc: Location, found: Found, product: Product, seen: list[int]
    ) -> tuple[int, float] | None:
        """The corner found furthest from where the outline fit puts it, with that
        distance (working pixels), if it is more than ``stray_corner_sigma`` corner
        sigmas: a corner hidden by something peaks where the plate's edge meets that
        something, and the network sometimes finds it there (above the threshold)."""
        off = corner_offsets_px(found.camera, loc.poses["edges"].T_eth_object, product, loc.uv_px)
        off = off * found.r
        k = max(seen, key=lambda j: off[j])
        limit = self.config.stray_corner_sigma * self.config.corner_sigma_px
        return (k, float(off[k])) if off[k] > limit else None

    def _fit_outline(
        self,
        loc: Location,
        found: Found,
        product: Product,
        seen: list[int],
        ideal: np.ndarray,
        sigma_px: float,
    ) -> str:
        """Refine the PnP pose (the plane pose with fewer corners) against the top
        plate's outline in the image (inference.edges): loc.poses["edges"], or why not."""
        camera = found.camera
        try:
            fit = self._refine(loc, found, product, seen, sigma_px, HIDDEN_REACH)
        except PoseError as exc:
            return str(exc)
        loc.turn_sigma_deg = turn_sigma_deg(fit)
        if problem := self._outline_problem(fit, loc, found, product, seen, sigma_px):
            return problem
        obj = product.top_plate_corners_mm
        loc.poses["edges"] = PoseEstimate(
            "edges",
            fit.T_eth_object,
            reprojection_rms(fit.T_eth_object, obj[seen], ideal[seen], camera.K),
            tuple(seen),
            fit.cov_delta,
            outline={"points": fit.points, "rms_px": fit.rms_px},
        )
        return ""

    def _refine(
        self,
        loc: Location,
        found: Found,
        product: Product,
        seen: list[int],
        sigma_px: float,
        hidden_reach: float,
    ) -> EdgeFit:
        """inference.edges.refine_pose from the PnP pose (the plane pose with fewer
        corners), the corners seen as its prior; PoseError when it cannot fit."""
        start = loc.poses.get("pnp") or loc.poses["plane"]
        prior = np.full((4, 2), np.nan)
        prior[seen] = loc.uv_px[seen]
        camera = found.camera
        return refine_pose(
            found.grey,
            camera.K,
            camera.dist,
            product,
            start.T_eth_object,
            prior,
            corner_sigma_px=sigma_px,
            search_px=self.config.outline_search_px / found.r,
            hidden_reach=hidden_reach,
            corner_huber=self.config.corner_huber_sigma,
        )

    def _refit_shift(
        self,
        loc: Location,
        found: Found,
        product: Product,
        seen: list[int],
        sigma_px: float,
        hidden_reach: float,
    ) -> float:
        """How far (mm) the plate's corners move from the edges pose when the outline is
        fitted again with the corners ``seen`` as its prior and ``hidden_reach``; kept
        in loc.recheck_mm (the largest so far). PoseError when it cannot fit."""
        fit = self._refine(loc, found, product, seen, sigma_px, hidden_reach)
        corners = product.top_plate_corners_mm
        shift = corner_shift_mm(loc.poses["edges"].T_eth_object, fit.T_eth_object, corners)
        loc.recheck_mm = max(shift, loc.recheck_mm or 0.0)
        return shift

    def _recheck(
        self, loc: Location, found: Found, product: Product, seen: list[int], sigma_px: float
    ) -> str:
        """With a corner not found, the outline fitted again with more of the edges next
        to it left out (recheck_reach): whatever hides the corner may lie over those
        edges too, and then the first fit leans on it and the two fits disagree. Sets
        loc.recheck_mm; why the pose is not to be trusted, or ""."""
        cfg = self.config
        names = ", ".join(CORNER_NAMES[k] for k in range(4) if k not in seen)
        refit = f"with more of the edges next to {names} left out,"
        try:
            shift = self._refit_shift(loc, found, product, seen, sigma_px, cfg.recheck_reach)
        except PoseError as exc:
            return recheck_problem(refit, None, cfg.recheck_mm, str(exc))
        return recheck_problem(refit, shift, cfg.recheck_mm)

    def _unconfirmed_corner(
        self, loc: Location, found: Found, product: Product, seen: list[int], sigma_px: float
    ) -> str:
        """A corner found where the outline fit used neither of the two edges that meet
        there (both seen from outside, or hidden) has only the network's word for it: a
        hidden corner found where the plate's edge meets what hides it drags the pose
        there unopposed. The outline is fitted again without that corner, and where the
        plate's corners move more than recheck_mm, the pose is not trusted (also when
        the corners left are fewer than min_corners). Sets loc.recheck_mm; why not, or ""."""
        cfg = self.config
        points = loc.poses["edges"].outline["points"]
        for k in seen:
            if any(points.get(EDGES[j][0], 0) for j in ((k - 1) % 4, k)):
                continue
            why = f"{CORNER_NAMES[k]} is found where neither of its edges is seen"
            others = [j for j in seen if j != k]
            if len(others) < cfg.min_corners:
                return f"unsure: {why}, and without it {len(others)} corners are too few"
            refit = f"{why}, and without it"
            try:
                shift = self._refit_shift(loc, found, product, others, sigma_px, HIDDEN_REACH)
            except PoseError as exc:
                return recheck_problem(refit, None, cfg.recheck_mm, str(exc))
            if problem := recheck_problem(refit, shift, cfg.recheck_mm):
                return problem
        return ""

    def _outline_problem(
        self, fit: EdgeFit, loc: Location, found: Found, product: Product, seen, sigma_px
    ) -> str:
        """Why an outline fit is not to be trusted, or "" (outline_fit_problem)."""
        offsets = corner_offsets_px(found.camera, fit.T_eth_object, product, loc.uv_px)
        off = float(np.median(offsets[seen]))
        T_belt_object = se3.compose(se3.invert(self.T_eth_belt), fit.T_eth_object)
        cfg = self.config
        return outline_fit_problem(
            fit, off, T_belt_object, product, found.r, sigma_px, cfg.height_tolerance_mm,
            cfg.max_turn_sigma_deg,
        )  # fmt: skip

    def _targets(self, loc: Location, product: Product) -> None:
        cov = loc.poses[loc.pose_method].cov_delta
        loc.targets.extend(targets_with_sigma(self.cell, product, loc.T_eth_object, cov))
