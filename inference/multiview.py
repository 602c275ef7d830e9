"""A unit seen by several guidance cameras (a wide belt): one pose from every corner
any camera found, by a joint fit, not an average of poses.

The unit stands on the belt and its type gives its height, so its pose is three
numbers in the belt frame: x, y (mm) and yaw (rad) of its object frame's origin on
the plane of its top plate. Each camera's corners (undistorted through its own
calibration) constrain the same three: ``inference.pose.plane_pose_views`` minimises their
reprojection errors in all cameras at once, so a unit straddling two fields of view,
two corners in each, is located like a unit seen whole. A corner found by two cameras
must land on one place of the plate's plane in both: where it does not, one of them
named it wrongly, and the camera that found fewer of the unit's corners (its view cut
by the image's border) loses it; between cameras that found as many, the unit is
refused. A corner found near an image's border is not used: a
plate cut by the border makes a corner of its own there.

A camera that sees every corner of the plate, clear of its border, judges the unit by
the one-camera pipeline (inference.locator), as a cell with that camera alone would
(of several, the one that sees the corners furthest from its border), and its refusal
stands, but for one: an outline fit that holds the plate's turn by too little
(max_turn_sigma_deg) says what that view lacks, not what the unit is. Where it places
the unit, or refuses it for the turn alone, and another camera sees two of its corners
or more, the joint fit places it, if it finds a pose (else the one camera's result
stands): a view from above holds the plate's tilt by little, two views from either side
hold it well. The joint fit is also for the units no camera sees whole.
The joint fit of the corners then starts the outline fit over every camera at once
(inference.edges.refine_pose_views: the 6-DoF pose in the robot base against the top
plate's outline in each image, each camera's part of it), as the one-camera pipeline
refines its corners' pose; its checks are the outline's of one camera, the turn among
them (the one setting, LocateConfig.max_turn_sigma_deg, for every fit), and the tilt, but
not the plate's size (size_tolerance_mm: the type is told, and each camera that sees the
plate whole checks it in its own pipeline). A corner that no camera
found gets the one camera's recheck (inference.locator, recheck_mm): the outline fitted
again with more of the edges next to it left out (recheck_reach; a corner only some
camera missed keeps the first fit's cut), and no targets where the plate's corners move
more than recheck_mm between the two fits. Not yet the one camera's check of a corner
found where neither of its edges is seen (inference.locator).

Frames and units: mm, rad; T_a_b is frame b in frame a (4, 4); uv in pixels.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from inference.edges import HIDDEN_REACH, EdgeView, refine_pose_views
from inference.locator import (
    LocateConfig,
    Locator,
    corner_shift_mm,
    outline_fit_problem,
    recheck_problem,
    targets_with_sigma,
    turn_sigma_deg,
)
from inference.pose import (
    CornerView,
    PoseError,
    perturbation_in,
    plane_pose_views,
    project,
    rays_on_plane,
    tilt_rad,
)
from mixline import se3
from mixline.camera import undistort_pixels
from mixline.cell import Cell
from mixline.config import CORNER_NAMES, Product

#: How seam_accuracy renders its units (data_synth overrides): a unit in every image, at
#: the cameras' full resolution, each camera exactly where the cell has it.
SEAM_RENDER = (
    "unit.empty_fraction=0",
    "camera.scale=1.0",
    "camera.pose_error.rotation_deg=0",
    "camera.pose_error.translation_mm=0",
)
#: The corners' joint fit flat on the belt may miss them by this many times max_rms_px:
#: it cannot tilt, the outline fit after it can.
PLANE_RMS_FACTOR = 3.0


@dataclass
class MultiLocation:
    """The plain result for one unit under several cameras (to_json for the keys)."""

    located: bool
    reason: str
    product: str
    corners: dict[str, list[dict]] = field(default_factory=dict)
    T_base_object: np.ndarray | None = None
    #: The joint fit's 1-sigma on the belt: {"xy_mm": (x, y) of the unit's origin,
    #: "yaw_deg": its turn about the belt's normal}, from the outline fit; None for a
    #: camera's own pipeline (its targets carry their sigma).
    sigma: dict | None = None
    reprojection_error_px: float | None = None
    outline: dict[str, int] | None = None
    #: The camera whose own pipeline placed (or refused) the unit: it saw the whole
    #: plate; None for the joint fit over the cameras.
    camera: str | None = None
    #: The joint fit, with a corner no camera found: how far the plate's corners moved
    #: when the outline was fitted again with more of the edges next to it left out; a
    #: camera's own pipeline (camera set): its Location.recheck_mm.
    recheck_mm: float | None = None
    #: The outline fit's largest 1-sigma turn (deg; inference.locator.turn_sigma_deg):
    #: the joint fit's, or the camera's own (camera set); None without an outline fit.
    turn_sigma_deg: float | None = None
    targets: list[dict] = field(default_factory=list)
    timing_ms: dict[str, float] = field(default_factory=dict)

    def to_json(self) -> dict:
        return {
            "located": self.located,
            "reason": self.reason,
            "product": self.product,
            "corners": self.corners,
            "T_base_object": None if self.T_base_object is None else self.T_base_object.tolist(),
            "sigma": self.sigma,
            "reprojection_error_px": self.reprojection_error_px,
            "outline": self.outline,
            "camera": self.camera,
            "recheck_mm": self.recheck_mm,
            "turn_sigma_deg": self.turn_sigma_deg,
            "targets": self.targets,
            "timing_ms": self.timing_ms,
        }


class MultiLocator:
    """The locate pipeline over every guidance camera of a cell (Cell.views): the
    network on each image (inference.locator's, the same decoding), then the joint
    fit. config: inference.locator.LocateConfig, every camera's own pipeline's and the
    joint fit's (min_corners, corner_sigma_px, max_turn_sigma_deg, ...); agree_mm: how
    far one corner seen by two cameras may land apart on the plate's plane; max_rms_px:
    the corners' joint fit's reprojection rms allowed, PLANE_RMS_FACTOR times it (it
    is flat on the belt; after the outline fit the rms is reported, not checked);
    border_px: corners found nearer an image's border are not used
    (full-resolution pixels)."""

    def __init__(
        self,
        cell: Cell,
        network,
        config=None,
        agree_mm: float = 15.0,
        max_rms_px: float = 3.0,
        border_px: float = 24.0,
    ):
        self.cell = cell
        self.config = config or LocateConfig()
        self.agree_mm, self.max_rms_px, self.border_px = agree_mm, max_rms_px, border_px
        self.locators = {
            v.name: Locator(
                replace(cell, guidance=v.camera, T_base_eth=v.T_base_eth, extra_guidance=()),
                network,
                self.config,
            )
            for v in cell.views
        }

    def _from_one_camera(self, out: MultiLocation, name: str, one) -> MultiLocation:
        """The result of camera ``name``'s own pipeline (inference.locator's Location)
        as the unit's: located or not, its reason, its pose in the base, its targets."""
        out.located, out.reason, out.camera = one.located, one.reason, name
        out.recheck_mm, out.turn_sigma_deg = one.recheck_mm, one.turn_sigma_deg
        out.timing_ms.update({k: v for k, v in one.timing_ms.items() if k != "total"})
        out.timing_ms["total"] = one.timing_ms["total"]
        if not one.located:
            return out
        out.T_base_object = se3.compose(self.locators[name].cell.T_base_eth, one.T_eth_object)
        out.reprojection_error_px = one.reprojection_error_px
        pose = one.poses.get(one.pose_method)
        if pose is not None and pose.outline is not None:
            out.outline = dict(pose.outline.get("points", {})) or None
        # Its targets: the chain through that camera's own T_base_eth, in the base (with
        # their uncertainty, as one camera gives it).
        out.targets = one.targets
        return out

    def _agree(self, cams: dict, product: Product) -> str:
        """A corner found by several cameras must land on one place of the plate's
        plane in all (within agree_mm). Where it does not, the camera that found fewer
        corners of the unit (a plate cut by its border, most likely) loses that corner
        (cams' used flags changed in place); between cameras that found as many the
        unit is refused: the reason, or ""."""
        places = {}
        for name, (found, ok, ideal) in cams.items():
            if not ok.any():
                continue
            T_eth_belt = self.locators[name].T_eth_belt
            xy = rays_on_plane(ideal[ok], found.camera.K, T_eth_belt, product.height_mm)
            for k, p in zip(np.flatnonzero(ok), xy, strict=True):
                places.setdefault(int(k), []).append((name, p))
        for k, at in places.items():
            spread = max(np.linalg.norm(a[1] - b[1]) for a in at for b in at)
            if spread <= self.agree_mm:
                continue
            count = {c: int(cams[c][1].sum()) for c, _ in at}
            most = max(count.values())
            if list(count.values()).count(most) > 1:
                names = " and ".join(c for c, _ in at)
                return (
                    f"corner {CORNER_NAMES[k]}: {names} put it {spread:.0f} mm apart "
                    f"(at most {self.agree_mm:g})"
                )
            for c in count:
                if count[c] < most:
                    cams[c][1][k] = False
        return ""

    def _recheck(self, out, outline, product, T_start, fit, missing, sigma_px, search_px) -> str:
        """The joint outline fit again from T_start with more of the edges next to the
        corners no camera found (``missing``, names) left out (recheck_reach; the others
        as in the first fit): sets out.recheck_mm, the largest move of the plate's
        corners from ``fit``; why the pose is not to be trusted, or ""."""
        cfg = self.config
        refit = f"with more of the edges next to {', '.join(missing)} left out,"
        reach = np.where(np.isin(CORNER_NAMES, missing), cfg.recheck_reach, HIDDEN_REACH)
        try:
            again = refine_pose_views(
                outline,
                product,
                T_start,
                corner_sigma_px=sigma_px,
                search_px=search_px,
                hidden_reach=reach,
                corner_huber=cfg.corner_huber_sigma,
            )
        except PoseError as exc:
            return recheck_problem(refit, None, cfg.recheck_mm, str(exc))
        corners = product.top_plate_corners_mm
        out.recheck_mm = corner_shift_mm(fit.T_eth_object, again.T_eth_object, corners)
        return recheck_problem(refit, out.recheck_mm, cfg.recheck_mm)

    def _outline_problem(self, fit, views, T_belt_object, product, sigma_px, scale) -> str:
        """Why the outline fit over the cameras is not to be trusted, or "": its own
        uncertainty (max_turn_sigma_deg), then the one-camera pipeline's checks
        (inference.locator): edges found both ways round,
        fitted closely, the corners found within 3 sigma (median over every camera),
        the plate at the type's height above the belt."""
        # The turn (outline_fit_problem's max_turn_sigma_deg, checked first): a unit
        # across the seam, split two and two along its length, shows each camera its
        # near end's edge from outside: the fit then holds its tilt about that length by
        # little. On 15 units of the wide belt (seed 1) the four worst (2.1-3.9 mm, up to
        # 1.8 deg) had a 1-sigma turn of 0.17-0.68 deg, the others 0.09 at most: refused,
        # as one camera refuses.
        off = float(np.median(_off_px(views, T_belt_object)))
        tolerance = self.config.height_tolerance_mm
        return outline_fit_problem(
            fit, off, T_belt_object, product, scale, sigma_px, tolerance,
            self.config.max_turn_sigma_deg,
        )  # fmt: skip

    def locate(self, images: dict[str, np.ndarray], product: Product) -> MultiLocation:
        """The unit of type ``product`` in one image per camera (by name; a camera may
        be left out): a MultiLocation, never an exception for what the images show;
        timing_ms["total"] whether located or not."""
        start = time.perf_counter()
        out = self._locate(images, product, start)
        out.timing_ms.setdefault("total", 1000 * (time.perf_counter() - start))
        return out

    def _locate(self, images: dict[str, np.ndarray], product: Product, start: float):
        unknown = sorted(set(images) - set(self.locators))
        if unknown:
            raise ValueError(f"no guidance camera {unknown}; the cell has {list(self.locators)}")
        out = MultiLocation(False, "", product.name)
        # Per camera: its Found, the corners used (4,) bool, the corners undistorted.
        cams, scale = {}, 1.0
        for name, image in images.items():
            found = self.locators[name].corners(image)
            scale = found.r  # working / full resolution (the same for every camera)
            # border_px is in the full resolution's pixels; found.camera is at the image's.
            full_width = self.locators[name].cell.guidance.width_px
            margin = self.border_px * found.camera.width_px / full_width
            ok = found.found & found.camera.in_image(found.uv_px, margin)
            ideal = undistort_pixels(found.uv_px, found.camera.K, found.camera.dist)
            cams[name] = (found, ok, ideal)
            out.corners[name] = [
                {"name": n, "uv_px": found.uv_px[k].tolist(), "score": float(found.score[k])}
                for k, n in enumerate(CORNER_NAMES)
                if ok[k]
            ]
        out.timing_ms["network"] = 1000 * (time.perf_counter() - start)
        # A camera that sees the whole plate (every corner, clear of its border) judges
        # the unit by the one-camera pipeline, as a cell with that camera alone would,
        # and its refusal stands (with fields that merely met at the seam, the joint fit
        # placed a unit its camera had refused as not seated flat 6.8 mm off). Of
        # several, the one that sees it furthest from its border: nearest its own nadir,
        # it sees the plate's edges from above the plate, not from outside.
        whole = [name for name, (_, ok, _) in cams.items() if ok.all()]
        if not whole:
            return self._joint(out, cams, product, scale, start)
        name = max(whole, key=lambda c: border_clearance_px(cams[c][0]))
        one = self.locators[name].from_corners(cams[name][0], product, start)
        # Placed, or refused for the turn alone, and seen by another camera too (two
        # corners or more): the joint fit places it, where it finds a pose. A view from
        # above holds the plate's tilt by little; two views 700 mm apart hold it well
        # (wide belt, seed 2: a unit one camera placed 9.4 mm and 1.2 deg off, the joint
        # fit 0.2 mm and 0.02 deg; seed 1: two units whose camera held the turn by too
        # little, the joint fit 0.4 and 3.3 mm off).
        judged = one.located or one.turn_refused
        if judged and sum(int(ok.sum()) >= 2 for _, ok, _ in cams.values()) >= 2:
            joint = self._joint(
                MultiLocation(False, "", product.name, corners=out.corners,
                              timing_ms=dict(out.timing_ms)),
                {c: (found, ok.copy(), ideal) for c, (found, ok, ideal) in cams.items()},
                product, scale, start,
            )  # fmt: skip
            if joint.located:
                return joint
        return self._from_one_camera(out, name, one)

    def _joint(self, out: MultiLocation, cams: dict, product: Product, scale: float, start):
        """The joint fit over every camera's corners (cams: per camera its Found, the
        corners used (4,) bool, the corners undistorted), then over their outlines,
        into out."""
        if problem := self._agree(cams, product):
            out.reason = problem
            return out
        views, outline, seen = [], [], set()
        for name, (found, ok, ideal) in cams.items():
            locator = self.locators[name]
            T_cam_base = se3.invert(locator.cell.T_base_eth)
            prior = np.where(ok[:, None], found.uv_px, np.nan)
            outline.append(
                EdgeView(found.grey, found.camera.K, found.camera.dist, T_cam_base, prior)
            )
            if ok.any():
                corners = product.top_plate_corners_mm[ok]
                views.append(CornerView(corners, ideal[ok], found.camera.K, locator.T_eth_belt))
                seen.update(int(k) for k in np.flatnonzero(ok))
        missing = [CORNER_NAMES[k] for k in range(4) if k not in seen]
        if not seen:
            out.reason = "no unit: no corner found by any camera"
            return out
        if len(seen) < self.config.min_corners:
            out.reason = f"corners not found: {', '.join(missing)}"
            return out
        sigma_px = self.config.corner_sigma_px / scale
        try:
            T, _, rms = plane_pose_views(views, product.height_mm, sigma_px)
        except PoseError as exc:
            out.reason = str(exc)
            return out
        out.reprojection_error_px = rms
        # Flat on the plate's plane, a unit tilted by a degree leaves pixels.
        if rms > PLANE_RMS_FACTOR * self.max_rms_px:
            out.reason = (
                f"the corners do not fit one pose: {rms:.1f} px rms "
                f"(at most {PLANE_RMS_FACTOR * self.max_rms_px:g} flat on the belt)"
            )
            return out
        t0 = time.perf_counter()
        T_start = se3.compose(self.cell.T_base_belt, T)
        search_px = self.config.outline_search_px / scale
        try:
            fit = refine_pose_views(
                outline,
                product,
                T_start,
                corner_sigma_px=sigma_px,
                search_px=search_px,
                corner_huber=self.config.corner_huber_sigma,
            )
        except PoseError as exc:
            out.reason = f"the top plate's outline: {exc}"
            return out
        out.timing_ms["outline"] = 1000 * (time.perf_counter() - t0)
        out.outline = dict(fit.points)
        out.turn_sigma_deg = turn_sigma_deg(fit)
        T_belt_fit = se3.compose(se3.invert(self.cell.T_base_belt), fit.T_eth_object)
        out.reprojection_error_px = _rms(views, T_belt_fit)
        if problem := self._outline_problem(fit, views, T_belt_fit, product, sigma_px, scale):
            out.reason = f"the top plate's outline: {problem}"
            return out
        tilt = float(np.degrees(tilt_rad(T_belt_fit, np.eye(4))))
        if tilt > self.config.max_tilt_deg:
            out.reason = (
                f"not seated flat: tilted {tilt:.1f} deg (limit {self.config.max_tilt_deg:g})"
            )
            return out
        if missing and self.config.recheck_mm > 0:
            problem = self._recheck(
                out, outline, product, T_start, fit, missing, sigma_px, search_px
            )
            if problem:
                out.reason = problem
                return out
        out.located = True
        out.T_base_object = fit.T_eth_object  # the fit's reference frame is the base
        # Its uncertainty is the outline fit's (a perturbation of the pose in the base):
        # on the belt's axes for sigma, in the guidance camera's for the targets, as one
        # camera gives them.
        R_base_belt = self.cell.T_base_belt[:3, :3]
        on_belt = perturbation_in(R_base_belt, fit.cov_delta)
        out.sigma = {
            "xy_mm": np.sqrt(np.diag(on_belt)[3:5]).tolist(),
            "yaw_deg": float(np.degrees(np.sqrt(on_belt[2, 2]))),
        }
        if missing:
            out.reason = f"from {len(seen)} corners ({', '.join(missing)} not found)"
        T_eth_object = se3.compose(se3.invert(self.cell.T_base_eth), out.T_base_object)
        cov_eth = perturbation_in(self.cell.T_base_eth[:3, :3], fit.cov_delta)
        out.targets = targets_with_sigma(self.cell, product, T_eth_object, cov_eth)
        out.timing_ms["total"] = 1000 * (time.perf_counter() - start)
        return out


def seam_accuracy(
    cell: Cell, network, config, n: int, seed: int, synth_overrides=(), progress: bool = True
) -> dict:
    """n units rendered on the cell's belt under every guidance camera (data_synth, at
    the cameras' full resolution, each camera exactly where the cell has it), located
    by the joint fit and, where one camera sees all four corners, by that camera alone
    with the default pipeline (inference.locator). Errors: T_base_object against the
    truth, the distance between origins (mm) and the rotation's angle (deg). Returns
    {"n", "groups": {"whole" (some camera sees all four corners), "straddling" (every
    corner seen, by no camera all four), "other" (a corner hidden or out of every
    view)}: {"n", "located", "position_mm", "angle_deg", "reasons"}, "whole_one_camera"
    (the same units by the one camera's default pipeline), "seam": {"across" (the
    unit's corners lie nearest to different cameras' nadirs: it lies across the line
    where the belt passes from one camera's half to the other's), "one_side"}: the same
    summaries, "views_seen": how many units each camera saw a corner of, "units": each
    unit's row (index, product, group, across, seen_whole_by, the camera that placed it
    or None, located, reason, mm, deg)}."""
    from collections import Counter

    from data_synth.config import SynthSetup
    from data_synth.scene import Synthesizer
    from inference.accuracy import _stats
    from mixline.progress import Progress

    synth = Synthesizer(SynthSetup(overrides=(*SEAM_RENDER, *synth_overrides)), seed)
    multi = MultiLocator(cell, network, config)
    single = multi.locators  # each camera's own pipeline
    names = [v.name for v in cell.views]
    rows: dict[str, list] = {
        g: [] for g in ("whole", "straddling", "other", "whole_one_camera", "across", "one_side")
    }
    seen_by = Counter()
    units = []
    bar = Progress(n, "seam", unit="units") if progress else None
    try:
        for i in range(n):
            sample = synth.sample(i)
            rendered = synth.render_views(sample)
            vis = np.array([c.visibility for _, c in rendered])  # (cameras, 4)
            images = {name: im for name, (im, _) in zip(names, rendered, strict=True)}
            for name, v in zip(names, vis, strict=True):
                seen_by[name] += bool((v == 2).any())
            whole = np.flatnonzero((vis == 2).all(axis=1))
            if whole.size:
                group = "whole"
            elif (vis == 2).any(axis=0).all():
                group = "straddling"
            else:
                group = "other"
            loc = multi.locate(images, sample.product)
            row = _row(loc.located, loc.reason, loc.T_base_object, sample.T_base_object)
            rows[group].append(row)
            across = across_seam(cell, sample.product, sample.T_base_object)
            rows["across" if across else "one_side"].append(row)
            units.append(
                {"index": i, "product": sample.product.name, "group": group, "across": across,
                 "seen_whole_by": [names[k] for k in whole], "camera": loc.camera, **row}
            )  # fmt: skip
            if whole.size:
                name = names[whole[0]]
                one = single[name].locate(images[name], sample.product)
                T = None
                if one.located:
                    T = se3.compose(single[name].cell.T_base_eth, one.T_eth_object)
                rows["whole_one_camera"].append(
                    _row(one.located, one.reason, T, sample.T_base_object)
                )
            if bar:
                bar.update()
    finally:
        if bar:
            bar.close()
        synth.close()

    def summary(rs):
        ok = [r for r in rs if r["located"]]
        return {
            "n": len(rs),
            "located": len(ok) / len(rs) if rs else None,
            "position_mm": _stats([r["mm"] for r in ok]),
            "angle_deg": _stats([r["deg"] for r in ok]),
            "reasons": dict(Counter(r["reason"].split(":")[0] for r in rs if not r["located"])),
        }

    return {
        "n": n,
        "seed": seed,
        "groups": {g: summary(rows[g]) for g in ("whole", "straddling", "other")},
        "whole_one_camera": summary(rows["whole_one_camera"]),
        "seam": {g: summary(rows[g]) for g in ("across", "one_side")},
        "units": units,
        "views_seen": dict(seen_by),
    }


def across_seam(cell: Cell, product: Product, T_base_object: np.ndarray) -> bool:
    """True when the unit's top-plate corners (T_base_object (4, 4), mm) lie nearest,
    on the belt, to more than one guidance camera's nadir (the point of the belt below
    the camera's centre): the unit lies across a seam between the cameras' shares of
    the belt."""
    T_belt_base = se3.invert(cell.T_base_belt)
    nadir_xy = np.array([(T_belt_base @ v.T_base_eth)[:2, 3] for v in cell.views])
    T_belt_object = T_belt_base @ se3.as_array("T_base_object", T_base_object, (4, 4))
    xy = se3.transform_points(T_belt_object, product.top_plate_corners_mm)[:, :2]
    nearest = np.argmin(np.linalg.norm(xy[:, None] - nadir_xy[None], axis=2), axis=1)
    return len(set(nearest.tolist())) > 1


def border_clearance_px(found) -> float:
    """How far (the image's pixels: found.camera is at its size) the corners found
    (inference.locator.Found) stay from their image's border, at the nearest."""
    w, h = found.camera.width_px, found.camera.height_px
    uv = np.asarray(found.uv_px, float) + 0.5  # pixel centres at integers: edges at -0.5
    return float(np.min(np.concatenate([uv, [w, h] - uv], axis=1)))


def _off_px(views: list[CornerView], T_belt_object: np.ndarray) -> np.ndarray:
    """(N,) each corner's distance (px) from where T_belt_object (4, 4) puts it."""
    return np.concatenate(
        [
            np.linalg.norm(
                project(v.T_eth_belt @ T_belt_object, v.xyz_object_mm, v.K) - v.uv_px, axis=1
            )
            for v in views
        ]
    )


def _rms(views: list[CornerView], T_belt_object: np.ndarray) -> float:
    """The corners' reprojection rms (px) over every view at T_belt_object (4, 4)."""
    return float(np.sqrt(np.mean(_off_px(views, T_belt_object) ** 2)))


def _row(located: bool, reason: str, T: np.ndarray | None, truth: np.ndarray) -> dict:
    row = {"located": bool(located and T is not None), "reason": reason}
    if row["located"]:
        d_mm, a_rad = se3.pose_difference(T, truth)
        row |= {"mm": float(d_mm), "deg": float(np.degrees(a_rad))}
    return row
