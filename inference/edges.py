"""Refining a unit's pose against the outline of its top plate in the image.

Four corners hold little of a plate's pose: a few tenths of a pixel on each moves the
tilt by tenths of a degree. The plate's outline holds far more, hundreds of points along
four straight edges. From a first pose (PnP on the corners), each round projects the
plate's silhouette into the image, finds the image's edge along the silhouette's normal
at every sample point (the peak of the intensity gradient, to a fraction of a pixel),
and moves the 6-DoF pose by Gauss-Newton until the silhouette lies on those edges:
robust (Huber) weights, the corners found as a weak prior (so that a pose stays
determined when an edge is hidden), the search narrowed each round.

Each edge also gets an unknown offset of its own along its normal, solved for with
the pose. The bend's shading moves where the image's edge lies, by an amount that
depends on how the light falls on that edge (up to 1.5 px inwards at full resolution
on rendered units). A tilt of a few tenths of a degree moves the edges by as little,
so a fit that takes each edge's position at face value turns one shaded edge into a
tilt. With the offsets free (within EDGE_BIAS_MM), the tilt comes from what they cannot
fake: the edges' directions and where they meet.

The silhouette. The top plate's flat face is [0, W] x [0, D] at z = 0 in the object
frame (its corners are the labelled ones); the sheet bends down over the edge radius r
into a lip (configs/products.yaml). Across an edge, with n its outward normal and z up,
a ray from the camera that meets the edge at angle theta from the vertical (theta > 0:
the camera is on the plate's side of the edge) grazes the bend at

    P + r cos(theta) n + r (sin(theta) - 1) z,     P the point of the edge at z = 0,

so the outline lies r cos(theta) outside the top face, a little below it. Where the
camera sees an edge from outside (theta < 0), the lip's face and the body beneath it
show, and the plate's outline is not the image's edge there: those points are not used.

Pixels: the image's own (distorted) pixels, OpenCV's convention; the camera (K, dist) at
the image's size. Lengths in mm, angles in rad.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from inference.pose import PoseError, perturb
from mixline import se3
from mixline.config import Product

#: The top plate's edges between its corners TL, TR, BR, BL: (name, start, end, outward
#: normal), as fractions of (W, D).
EDGES = (
    ("back", (0, 1), (1, 1), (0, 1)),
    ("right", (1, 1), (1, 0), (1, 0)),
    ("front", (1, 0), (0, 0), (0, -1)),
    ("left", (0, 0), (0, 1), (-1, 0)),
)
Z_UP = np.array([0.0, 0.0, 1.0])
#: Huber's threshold, in robust standard deviations of the edge residuals.
HUBER_K = 1.5
#: The residual scale is never taken below this (px): exact edges would weigh too much.
MIN_SCALE_PX = 0.05
#: Near a corner not found, this much of each of the two edges that end there (a
#: fraction of its length) is not used (clear_of).
HIDDEN_REACH = 0.25
#: The offset one whole edge shares (1 sigma, mm on the plate), as the fit models it:
#: where the bend's shading puts the edge (on rendered units, tenths of a mm, edge to
#: edge, and inwards only: up to 1.5 px at full resolution). Solving for an offset per
#: edge (0.3 mm) took the 99th percentile of the pose's error on 208 held-out units
#: from 3.7 to 2.5 mm and 0.69 to 0.32 deg; 0.15 mm fits a little better (2.1 mm) but
#: leaves the covariance too sure of itself, 0.5 mm lets the edges slide (3.3 mm).
#: On those units the covariance (_covariance) is about 1.4 times too sure of itself in
#: sigma: the poses' errors have a median Mahalanobis distance^2 of 10.6 against a
#: chi-square's 5.3 with 6 degrees of freedom.
EDGE_BIAS_MM = 0.3


@dataclass(frozen=True)
class PlateEdge:
    """Sample points along one edge of the top face: xyz_mm (N, 3) at z = 0, object
    frame; normal (3,) the outward horizontal normal."""

    name: str
    xyz_mm: np.ndarray
    normal: np.ndarray


def clear_of(
    edges: list[PlateEdge], corners_mm: np.ndarray, reach: float | np.ndarray
) -> list[PlateEdge]:
    """The edges without their points within ``reach`` (a fraction of the edge's length,
    measured along it; one for all, or (M,): one per corner) of any of corners_mm (M, 3),
    object frame, that the edge ends at: a corner the network did not find is hidden by
    something, which is likely to lie over the two edges that meet there. The other two
    edges keep all their points."""
    corners_mm = np.asarray(corners_mm, float).reshape(-1, 3)
    reaches = np.broadcast_to(np.asarray(reach, float), (len(corners_mm),))
    out = []
    for e in edges:
        start = e.xyz_mm[0]
        length = float(np.linalg.norm(e.xyz_mm[-1] - start))
        along = (e.xyz_mm[-1] - start) / length
        keep = np.ones(len(e.xyz_mm), bool)
        for c, c_reach in zip(corners_mm, reaches, strict=True):
            off_line = (c - start) - np.dot(c - start, along) * along
            if np.linalg.norm(off_line) > 1e-6 * length:  # not an end of this edge
                continue
            keep &= np.abs((e.xyz_mm - c) @ along) > c_reach * length
        out.append(PlateEdge(e.name, e.xyz_mm[keep], e.normal))
    return out


@dataclass
class EdgeFit:
    """The refined pose and how well the outline fits.

    T_eth_object (4, 4) mm. points: sample points used per edge (by name). rms_px: RMS
    of the normal distances of the used points after the fit; scale_px, their robust
    standard deviation. cov_delta (6, 6): covariance of the local perturbation
    (inference.pose), rad^2 and mm^2: each point's noise at that scale, an error shared
    by each edge's points (EDGE_BIAS_MM) and the corners' prior (_covariance).
    """

    T_eth_object: np.ndarray
    points: dict[str, int]
    rms_px: float
    scale_px: float
    cov_delta: np.ndarray


def plate_edges(
    product: Product, spacing_mm: float = 4.0, margin_mm: float = 20.0
) -> list[PlateEdge]:
    """The four edges of the top face, sampled every ``spacing_mm`` and ``margin_mm``
    clear of the corners (where the bend turns round and the outline is not straight)."""
    W, D = product.width_mm, product.depth_mm
    edges = []
    for name, a, b, n in EDGES:
        A = np.array([a[0] * W, a[1] * D, 0.0])
        B = np.array([b[0] * W, b[1] * D, 0.0])
        length = float(np.linalg.norm(B - A))
        margin = min(margin_mm, length / 4)
        s = np.linspace(
            margin, length - margin, max(2, int((length - 2 * margin) / spacing_mm) + 1)
        )
        edges.append(PlateEdge(name, A + (s / length)[:, None] * (B - A), np.array([*n, 0.0])))
    return edges


def silhouette(
    T_eth_object: np.ndarray, xyz_mm: np.ndarray, normal: np.ndarray, radius_mm: float
) -> tuple[np.ndarray, np.ndarray]:
    """Points P (N, 3) of an edge of the top face (object frame, mm) with outward normal
    (3,) or (N, 3) -> (the outline the camera sees there (N, 3), object frame, mm; theta (N,) rad,
    the ray's angle from the vertical across the edge, > 0 from the plate's side)."""
    camera_mm = se3.invert(T_eth_object)[:3, 3]
    v = camera_mm - xyz_mm
    theta = np.arctan2(-np.sum(v * normal, axis=-1), v @ Z_UP)
    out = (
        xyz_mm
        + radius_mm * np.cos(theta)[:, None] * normal
        + radius_mm * (np.sin(theta) - 1.0)[:, None] * Z_UP
    )
    return out, theta


def edge_offsets(
    image: np.ndarray, uv_px: np.ndarray, normal_px: np.ndarray, search_px: float
) -> tuple[np.ndarray, np.ndarray]:
    """Where the image's edge lies along each normal: (offset_px (N,), from uv_px along
    normal_px (N, 2), unit vectors; strength (N,), the gradient there, per pixel, in the
    image's units; 0 where no edge of the edge's polarity peaks within +/- search_px,
    give or take half a pixel).

    image: (H, W) float32, smoothed. The profile is sampled a whole pixel apart (finer
    steps only sample the bilinear interpolation, whose gradient is flat between pixel
    centres), past each end so that a peak at +/- search_px has neighbours, and the
    gradient's peak placed by a parabola through its three samples: up to 0.07 px
    off, on an edge along the pixel grid. The polarity (brighter inside or outside) is
    the one most of the N points vote for, so a point where the plate meets a brighter
    neighbour finds no edge rather than a wrong one."""
    reach = int(np.ceil(search_px))
    offsets = np.arange(-reach - 2, reach + 2.5)  # the gradient's, and one more each end
    xy = uv_px[:, None, :] + offsets[None, :, None] * normal_px[:, None, :]
    xy = xy.astype(np.float32)
    profile = cv2.remap(
        image, xy[..., 0], xy[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
    )
    # Central differences at offsets -reach - 1 .. reach + 1, falling outwards: positive.
    grad = (profile[:, :-2] - profile[:, 2:]) / 2
    if np.sum(np.sign(profile[:, 0] - profile[:, -1])) < 0:  # most are darker inside
        grad = -grad
    k = np.argmax(grad[:, 1:-1], axis=1) + 1  # a peak at -reach .. reach, neighbours both sides
    i = np.arange(len(k))
    g0, g1, g2 = grad[i, k - 1], grad[i, k], grad[i, k + 1]
    curvature = g0 - 2 * g1 + g2
    peak = (g1 >= g0) & (g1 >= g2) & (curvature < 0) & (g1 > 0)
    sub = np.zeros(len(k))
    sub[peak] = 0.5 * (g0 - g2)[peak] / curvature[peak]
    offset = offsets[1:-1][k] + sub
    peak &= np.abs(offset) <= search_px + 0.5
    return offset, np.where(peak, g1, 0.0)


def project_with_jacobian(
    T_eth_object: np.ndarray, xyz_mm: np.ndarray, K: np.ndarray, dist: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Object points (N, 3), mm -> (distorted pixels uv (N, 2); J (N, 2, 6), d uv / d delta
    of the pose perturb(T_eth_object, delta) at delta = 0: rotation (rad), then mm)."""
    R, t = T_eth_object[:3, :3], T_eth_object[:3, 3]
    rotated = np.asarray(xyz_mm, float) @ R.T
    cam = rotated + t
    if np.any(cam[:, 2] <= 0):
        raise PoseError("the top plate lies behind the camera for this pose")
    uv, jac = cv2.projectPoints(
        cam.reshape(-1, 1, 3),
        np.zeros(3),
        np.zeros(3),
        np.asarray(K, float),
        np.asarray(dist, float),
    )
    d_cam = jac[:, 3:6].reshape(-1, 2, 3)  # d uv / d (camera-frame point)
    x, y, z = rotated.T
    zero = np.zeros_like(x)
    # d cam / d rotation = -[R p]x (the rotation is applied on the left, about the origin)
    minus_skew = np.stack(
        [np.stack([zero, z, -y], -1), np.stack([-z, zero, x], -1), np.stack([y, -x, zero], -1)], 1
    )
    return uv.reshape(-1, 2), np.concatenate([d_cam @ minus_skew, d_cam], axis=2)


@dataclass
class _Observed:
    """One round's edge points: on the top face P (N, 3) with outward normals (N, 3),
    object frame; where the image's edge was found, uv (N, 2), and the image normal
    there (N, 2); which (N,), the index of each point's edge; points used per edge."""

    P: np.ndarray
    normal: np.ndarray
    uv: np.ndarray
    normal_px: np.ndarray
    which: np.ndarray
    used: dict[str, int]


def _observe(image, origin, T, edges, r, K, dist, search_px, min_contrast) -> _Observed:
    """Look for the image's edge along the normal of each silhouette point; image is a
    crop of the whole whose top-left pixel is at origin (2,)."""
    h, w = image.shape
    P = np.concatenate([e.xyz_mm for e in edges])
    normal = np.concatenate([np.broadcast_to(e.normal, e.xyz_mm.shape) for e in edges])
    which = np.concatenate([np.full(len(e.xyz_mm), k) for k, e in enumerate(edges)])
    xyz, theta = silhouette(T, P, normal, r)
    seen = theta > 0
    P, normal, which, xyz = P[seen], normal[seen], which[seen], xyz[seen]
    used = {e.name: 0 for e in edges}
    if len(P) < 20:
        raise PoseError("too little of the top plate's outline found to refine the pose")
    # The image normal: across the projected edge (not the projected normal, which
    # perspective slants), pointing outwards.
    n = len(xyz)
    projected = project_with_jacobian(
        T, np.concatenate([xyz, xyz + np.cross(Z_UP, normal), xyz + normal]), K, dist
    )[0]  # one call for the three: most of its time is the call's own
    uv, along, out = projected[:n], projected[n : 2 * n], projected[2 * n :]
    t = (along - uv) / np.linalg.norm(along - uv, axis=1, keepdims=True)
    n_px = np.stack([-t[:, 1], t[:, 0]], axis=1)
    n_px *= np.sign(np.sum(n_px * (out - uv), axis=1))[:, None]
    local = uv - origin
    margin = search_px + 1
    inside = np.all((local > margin) & (local < [w - 1 - margin, h - 1 - margin]), axis=1)
    keep = np.zeros(len(P), bool)
    offset = np.zeros(len(P))
    for k, edge in enumerate(edges):  # each edge its own polarity
        on = which == k
        if on.sum() < 2:
            continue
        offset[on], strength = edge_offsets(image, local[on], n_px[on], search_px)
        good = inside[on] & (strength >= min_contrast)
        if good.sum() >= max(5, on.sum() // 5):  # else the edge is hidden or off the image
            keep[np.flatnonzero(on)[good]] = True
            used[edge.name] = int(good.sum())
    if keep.sum() < 20:
        raise PoseError("too little of the top plate's outline found to refine the pose")
    found = uv[keep] + offset[keep, None] * n_px[keep]
    return _Observed(P[keep], normal[keep], found, n_px[keep], which[keep], used)


@dataclass
class _Linear:
    """The fit linearised at a pose: edge residuals e (N,) px with their Jacobian
    Je (N, 6), Huber weights w (N,) and robust scale (px); the corners' whitened
    residuals rp (2M,) and Jacobian Jp (2M, 6) (empty without a prior)."""

    e: np.ndarray
    Je: np.ndarray
    w: np.ndarray
    scale: float
    rp: np.ndarray
    Jp: np.ndarray

    def normal_equations(
        self, which: np.ndarray | None = None, bias_px: float = 0.0
    ) -> tuple[np.ndarray, np.ndarray]:
        """Gauss-Newton's H, g: the step solves H delta = -g. With ``which`` (N,), each
        point's edge, and bias_px > 0, every edge also has an unknown offset of its own
        (N(0, bias_px^2), px along its normal: the bend's shading), solved for with the
        pose and eliminated (Schur complement): the pose then takes from the edges what
        such offsets cannot fake, their directions and where they meet."""
        W = self.w / self.scale**2
        J_hat = self.less_edge_shares(which, bias_px)
        H = J_hat.T @ (W[:, None] * self.Je) + self.Jp.T @ self.Jp
        return H, J_hat.T @ (W * self.e) + self.Jp.T @ self.rp

    def less_edge_shares(self, which: np.ndarray | None, bias_px: float) -> np.ndarray:
        """Je (N, 6) with each point's edge's share taken off, sum_k W_k J_k / (sum_k W_k
        + 1 / bias_px^2) over the edge's points: with the edges' offsets eliminated, the
        step is linear in the residuals through these rows (H = J_hat^T W Je, g = J_hat^T
        W e). Je itself without offsets (which None or bias_px 0)."""
        if which is None or bias_px <= 0:
            return self.Je
        W = self.w / self.scale**2
        J_hat = self.Je.copy()
        for k in np.unique(which):
            on = which == k
            J_hat[on] -= (W[on] @ self.Je[on]) / (W[on].sum() + 1.0 / bias_px**2)
        return J_hat


def _linearise(T, obs: _Observed, prior, r, K, dist, corner_sigma_px, corner_huber=None) -> _Linear:
    outline, _ = silhouette(T, obs.P, obs.normal, r)
    n = len(outline)
    xyz = outline if prior is None else np.concatenate([outline, prior[0]])
    uv_all, J_all = project_with_jacobian(T, xyz, K, dist)  # the prior's corners too
    uv, J = uv_all[:n], J_all[:n]
    e = np.sum((uv - obs.uv) * obs.normal_px, axis=1)
    Je = np.einsum("nk,nkj->nj", obs.normal_px, J)
    scale = max(MIN_SCALE_PX, 1.4826 * float(np.median(np.abs(e))))
    w = np.minimum(1.0, HUBER_K / np.maximum(np.abs(e / scale), 1e-12))
    rp, Jp = np.zeros(0), np.zeros((0, 6))
    if prior is not None:
        rp = (uv_all[n:] - prior[1]) / corner_sigma_px
        Jp = J_all[n:] / corner_sigma_px
        if corner_huber is not None:  # Huber's weight on each corner's distance, in sigmas
            far = np.maximum(np.linalg.norm(rp, axis=1), 1e-12)
            root_w = np.sqrt(np.minimum(1.0, corner_huber / far))
            rp, Jp = rp * root_w[:, None], Jp * root_w[:, None, None]
        rp, Jp = rp.ravel(), Jp.reshape(-1, 6)
    return _Linear(e, Je, w, scale, rp, Jp)


def _sandwich(lin: _Linear, which: np.ndarray, bias_px: float) -> tuple[np.ndarray, np.ndarray]:
    """(H, M) of the fitted pose's covariance H^-1 M H^-1 (_covariance), in the frame
    the Jacobians are in."""
    H, _ = lin.normal_equations(which, bias_px)
    W = lin.w / lin.scale**2
    # The step is linear in the residuals: g = sum_i W_i Jhat_i e_i + Jp^T rp.
    J_hat = lin.less_edge_shares(which, bias_px)
    M = J_hat.T @ ((W**2 * lin.scale**2)[:, None] * J_hat) + lin.Jp.T @ lin.Jp
    for k in np.unique(which):
        s = W[which == k] @ J_hat[which == k]
        M += bias_px**2 * np.outer(s, s)
    return H, M


def _covariance(lin: _Linear, which: np.ndarray, bias_px: float) -> np.ndarray:
    """(6, 6) covariance of the fitted pose's local perturbation (rad^2, mm^2). The
    points of one edge share an error (the bend's shading moves where its edge is
    seen, by tenths of a mm; a fact of the edge, not of each point): the fit solves for
    it (_Linear.normal_equations), and the sandwich H^-1 M H^-1 counts each point's own
    noise (the robust scale), that shared offset of bias_px per edge, and the corners'
    prior as itself."""
    H, M = _sandwich(lin, which, bias_px)
    H_inv = np.linalg.inv(H)
    return H_inv @ M @ H_inv


@dataclass(frozen=True)
class EdgeView:
    """One camera's image of the unit, for refine_pose_views.

    image: (H, W) float32 in [0, 1] grey at the camera's size; K (3, 3), dist: the
    camera; T_cam_ref (4, 4): the frame the pose is solved in, in this camera (the
    identity for the camera's own frame; T_eth_base for the robot base); corners_uv_px:
    (4, 2) TL, TR, BR, BL found in this image, NaN rows for those not found, or None."""

    image: np.ndarray
    K: np.ndarray
    dist: np.ndarray
    T_cam_ref: np.ndarray
    corners_uv_px: np.ndarray | None = None


def refine_pose(
    image: np.ndarray,
    K: np.ndarray,
    dist: np.ndarray,
    product: Product,
    T_eth_object: np.ndarray,
    corners_uv_px: np.ndarray | None = None,
    corner_sigma_px: float = 2.0,
    search_px: float = 8.0,
    rounds: int | None = None,
    steps: int = 2,
    smooth_px: float = 1.0,
    min_contrast: float = 0.02,
    hidden_reach: float | np.ndarray = HIDDEN_REACH,
    corner_huber: float | None = None,
) -> EdgeFit:
    """The pose T_eth_object (4, 4) moved to fit the top plate's outline in ``image``
    (module docstring).

    image: (H, W) float32 in [0, 1], grey, at the size of the camera (K, dist).
    corners_uv_px: (4, 2) TL, TR, BR, BL found in the image, NaN rows for those not found,
    or None: the prior, each with 1-sigma ``corner_sigma_px``. search_px: how far from
    the first silhouette an edge is looked for; halved each round down to 2 px; rounds:
    how many (None: until the search is down to 2 px, and at least 2: on the full
    image 8, 4, 2 px, at the working resolution 2, 2); steps: Gauss-Newton steps per
    round. smooth_px: the Gaussian the image is smoothed with
    first. min_contrast: the least gradient (image units per pixel) that counts as an
    edge. hidden_reach: how much of each edge (a fraction of its length) next to a corner
    not found is left out (clear_of); one for all corners, or (4,): TL, TR, BR, BL.
    corner_huber: a corner found further than this many sigmas from where the pose puts
    it pulls no harder than one that far (Huber's loss, its weight taken afresh each
    step): a corner found a few pixels off, where something hides the plate's own, then
    moves the outline little, and shows how far off it is; None: every corner's pull
    grows with its distance (a Gaussian prior).
    Raises PoseError when too little of the outline is found to fit.
    """
    view = EdgeView(image, K, dist, np.eye(4), corners_uv_px)
    return refine_pose_views(
        [view],
        product,
        T_eth_object,
        corner_sigma_px,
        search_px,
        rounds,
        steps,
        smooth_px,
        min_contrast,
        hidden_reach,
        corner_huber,
    )


@dataclass
class _Camera:
    """One view's state in refine_pose_views: its smoothed crop and where it starts,
    its edges (those clear of its corners not found), its corner prior, A, the (6, 6)
    map of a perturbation of the reference frame's pose into this camera's, and its
    pixels per mm on the plate (at the first pose)."""

    view: EdgeView
    crop: np.ndarray
    origin: np.ndarray
    edges: list
    prior: tuple | None
    A: np.ndarray
    mm_to_px: float
    obs: _Observed | None = None


def refine_pose_views(
    views: list[EdgeView],
    product: Product,
    T_ref_object: np.ndarray,
    corner_sigma_px: float = 2.0,
    search_px: float = 8.0,
    rounds: int | None = None,
    steps: int = 2,
    smooth_px: float = 1.0,
    min_contrast: float = 0.02,
    hidden_reach: float | np.ndarray = HIDDEN_REACH,
    corner_huber: float | None = None,
) -> EdgeFit:
    """refine_pose over several cameras at once: one 6-DoF pose T_ref_object (4, 4) of
    the reference frame (EdgeView.T_cam_ref) fitted to the outline every camera sees,
    each camera's edges with offsets of their own; a camera that sees too little of
    the outline in a round is left out of it. The options are refine_pose's. With one
    view in its own frame it is refine_pose. PoseError when no camera sees enough."""
    r = product.top_plate.edge_radius_mm
    reach = np.broadcast_to(np.asarray(hidden_reach, float), (4,))
    T = np.array(T_ref_object, float)
    cams: list[_Camera] = []
    outside = None
    for view in views:
        image = np.asarray(view.image, np.float32)
        if image.ndim != 2:
            raise ValueError(f"the image must be grey (H, W), got shape {image.shape}")
        K = se3.as_array("K", view.K, (3, 3))
        dist = np.asarray(view.dist, float).ravel()
        T_cam_ref = se3.as_array("T_cam_ref", view.T_cam_ref, (4, 4))
        view = EdgeView(image, K, dist, T_cam_ref, view.corners_uv_px)
        edges = plate_edges(product)
        prior = None
        if view.corners_uv_px is not None:
            if np.shape(view.corners_uv_px) != (4, 2):
                raise ValueError(
                    f"corners_uv_px must have shape (4, 2), got {np.shape(view.corners_uv_px)}"
                )
            c = np.asarray(view.corners_uv_px, float)
            seen = np.all(np.isfinite(c), axis=1)
            if seen.any():
                prior = (product.top_plate_corners_mm[seen], c[seen])
            edges = clear_of(edges, product.top_plate_corners_mm[~seen], reach[~seen])
        # Only the plate's surroundings are smoothed and searched.
        T_cam = T_cam_ref @ T
        outline = np.concatenate([silhouette(T_cam, e.xyz_mm, e.normal, r)[0] for e in edges])
        uv = project_with_jacobian(T_cam, outline, K, dist)[0]
        pad = search_px + 3 * smooth_px + 4
        h, w = image.shape
        x0, y0 = np.clip(np.floor(uv.min(axis=0) - pad).astype(int), 0, [w, h])
        x1, y1 = np.clip(np.ceil(uv.max(axis=0) + pad).astype(int) + 1, 0, [w, h])
        if x1 - x0 < 8 or y1 - y0 < 8:
            outside = PoseError("the top plate lies outside the image for this pose")
            continue
        crop = image[y0:y1, x0:x1]
        if smooth_px > 0:
            crop = cv2.GaussianBlur(crop, (0, 0), smooth_px)
        R = T_cam_ref[:3, :3]
        A = np.zeros((6, 6))
        A[:3, :3] = A[3:, 3:] = R  # a perturbation (rotation vector, shift) seen from the camera
        mm_to_px = float(K[0, 0]) / float(T_cam[2, 3])  # on the plate, near enough
        cams.append(_Camera(view, crop, np.array([x0, y0], float), edges, prior, A, mm_to_px))
    if not cams:
        raise outside or PoseError("no view to refine the pose in")

    def linearised(cam: _Camera) -> _Linear:
        v = cam.view
        return _linearise(
            v.T_cam_ref @ T, cam.obs, cam.prior, r, v.K, v.dist, corner_sigma_px, corner_huber
        )

    search = float(search_px)
    if rounds is None:
        rounds = max(2, 1 + int(np.ceil(np.log2(max(search_px, 2.0) / 2.0))))
    if rounds < 1:
        raise ValueError(f"rounds must be at least 1, got {rounds}")
    for _ in range(rounds):
        problem = None
        for cam in cams:
            v = cam.view
            try:
                cam.obs = _observe(
                    cam.crop,
                    cam.origin,
                    v.T_cam_ref @ T,
                    cam.edges,
                    r,
                    v.K,
                    v.dist,
                    search,
                    min_contrast,
                )
            except PoseError as exc:
                cam.obs, problem = None, exc
        seeing = [c for c in cams if c.obs is not None]
        if not seeing:
            raise problem
        for _ in range(steps):
            H, g = np.zeros((6, 6)), np.zeros(6)
            for cam in seeing:
                H_c, g_c = linearised(cam).normal_equations(
                    cam.obs.which, cam.mm_to_px * EDGE_BIAS_MM
                )
                H += cam.A.T @ H_c @ cam.A
                g += cam.A.T @ g_c
            try:
                delta = -np.linalg.solve(H, g)
            except np.linalg.LinAlgError:
                delta = np.full(6, np.nan)
            if not np.all(np.isfinite(delta)):
                raise PoseError("the outline found does not fix the pose (too few edges)")
            T = perturb(T, delta)
            if np.all(np.abs(delta[:3]) < 1e-7) and np.all(np.abs(delta[3:]) < 1e-4):
                break
        search = max(2.0, search / 2)
    H, M = np.zeros((6, 6)), np.zeros((6, 6))
    used: dict[str, int] = {}
    residuals, scales = [], []
    for cam in seeing:
        lin = linearised(cam)
        H_c, M_c = _sandwich(lin, cam.obs.which, cam.mm_to_px * EDGE_BIAS_MM)
        H += cam.A.T @ H_c @ cam.A
        M += cam.A.T @ M_c @ cam.A
        for name, n in cam.obs.used.items():
            used[name] = used.get(name, 0) + n
        residuals.append(lin.e)
        scales.append(lin.scale)
    H_inv = np.linalg.inv(H)
    e = np.concatenate(residuals)
    return EdgeFit(T, used, float(np.sqrt(np.mean(e**2))), float(max(scales)), H_inv @ M @ H_inv)
