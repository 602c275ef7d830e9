"""The pose refined against the top plate's outline (inference.edges)."""

import cv2
import numpy as np
import pytest
from plate_image import render_plate

from inference.edges import (
    clear_of,
    edge_offsets,
    plate_edges,
    project_with_jacobian,
    refine_pose,
    silhouette,
)
from inference.pose import PoseError, perturb
from mixline import se3
from mixline.camera import project_points, scaled_camera
from mixline.cell import Cell, T_belt_object_on_belt
from mixline.config import load_catalogue

CELL = Cell.load()
PRODUCT = load_catalogue().get("compact-700")
T_ETH_BELT = se3.compose(se3.invert(CELL.T_base_eth), CELL.T_base_belt)


def _looking_down_at(xyz_mm):
    """T_eth_object of a camera at object point xyz_mm, looking straight down."""
    return se3.invert(se3.make_T(se3.Rx(np.pi), xyz_mm))


def test_the_outline_is_where_the_rays_graze_the_bend():
    r = 3.0
    P = np.array([[100.0, 0.0, 0.0]])
    front = np.array([0.0, -1.0, 0.0])
    # From straight above the edge: the bend's outermost point, r out and r down.
    out, theta = silhouette(_looking_down_at([100.0, 0.0, 1000.0]), P, front, r)
    np.testing.assert_allclose(theta, [0.0], atol=1e-12)
    np.testing.assert_allclose(out, [[100.0, -3.0, -3.0]], atol=1e-12)
    # From 45 degrees on the plate's side: r cos 45 out, r (1 - sin 45) down.
    out, theta = silhouette(_looking_down_at([100.0, 1000.0, 1000.0]), P, front, r)
    np.testing.assert_allclose(theta, [np.pi / 4], atol=1e-12)
    np.testing.assert_allclose(out, [[100.0, -3 / np.sqrt(2), 3 / np.sqrt(2) - 3]], atol=1e-12)
    # From outside the edge: theta < 0 (the lip's face shows; such points are not used).
    _, theta = silhouette(_looking_down_at([100.0, -500.0, 1000.0]), P, front, r)
    assert theta[0] == pytest.approx(-np.arctan(0.5))


def test_the_edges_run_round_the_plate_clear_of_the_corners():
    edges = plate_edges(PRODUCT, spacing_mm=5.0, margin_mm=20.0)
    W, D = PRODUCT.width_mm, PRODUCT.depth_mm
    assert [e.name for e in edges] == ["back", "right", "front", "left"]
    for e in edges:
        ahead = e.xyz_mm + 10 * e.normal  # outwards: off the top face
        assert np.all((ahead[:, 0] < 0) | (ahead[:, 0] > W) | (ahead[:, 1] < 0) | (ahead[:, 1] > D))
        to_corner = np.linalg.norm(e.xyz_mm[:, None, :] - PRODUCT.top_plate_corners_mm, axis=2)
        assert to_corner.min() == pytest.approx(20.0)
    assert len(edges[0].xyz_mm) == int((W - 40) / 5) + 1


def test_edges_near_a_hidden_corner_are_left_out():
    edges = plate_edges(PRODUCT, spacing_mm=5.0, margin_mm=0.0)
    W, D = PRODUCT.width_mm, PRODUCT.depth_mm  # compact-700: 700 x 285 mm
    br = PRODUCT.top_plate_corners_mm[2]  # (W, 0, 0)
    cleared = {e.name: e.xyz_mm for e in clear_of(edges, br[None], 0.25)}
    # The right edge (length D) loses its points within D / 4 of BR, the front edge
    # (length W) those within W / 4; the back and left edges keep all theirs.
    assert (
        np.all(cleared["right"][:, 1] > 0.25 * D) and cleared["right"][:, 1].min() <= 0.25 * D + 5
    )
    assert (
        np.all(cleared["front"][:, 0] < 0.75 * W) and cleared["front"][:, 0].max() >= 0.75 * W - 5
    )
    assert len(cleared["back"]) == len(edges[0].xyz_mm)
    assert len(cleared["left"]) == len(edges[3].xyz_mm)
    # Half of each: the back edge lies within W / 2 of BR near TR (D < W / 2), but it does
    # not end at BR and keeps all its points.
    half = {e.name: e.xyz_mm for e in clear_of(edges, br[None], 0.5)}
    assert np.all(half["front"][:, 0] < 0.5 * W) and half["front"][:, 0].max() >= 0.5 * W - 5
    assert np.all(half["right"][:, 1] > 0.5 * D) and half["right"][:, 1].min() <= 0.5 * D + 5
    assert len(half["back"]) == len(edges[0].xyz_mm) and D < 0.5 * W
    assert len(half["left"]) == len(edges[3].xyz_mm)
    none_hidden = clear_of(edges, np.zeros((0, 3)), 0.25)
    assert [len(e.xyz_mm) for e in none_hidden] == [len(e.xyz_mm) for e in edges]


def test_each_hidden_corner_can_have_a_reach_of_its_own():
    """BR with half of its edges left out and TL with a quarter: the right and front
    edges are cut as by BR alone at 0.5, the back and left as by TL alone at 0.25."""
    edges = plate_edges(PRODUCT, spacing_mm=5.0, margin_mm=0.0)
    W, D = PRODUCT.width_mm, PRODUCT.depth_mm
    tl, br = PRODUCT.top_plate_corners_mm[0], PRODUCT.top_plate_corners_mm[2]  # (0, D), (W, 0)
    both = {e.name: e.xyz_mm for e in clear_of(edges, np.stack([br, tl]), np.array([0.5, 0.25]))}
    assert np.all(both["front"][:, 0] < 0.5 * W) and both["front"][:, 0].max() >= 0.5 * W - 5
    assert np.all(both["right"][:, 1] > 0.5 * D) and both["right"][:, 1].min() <= 0.5 * D + 5
    assert np.all(both["back"][:, 0] > 0.25 * W) and both["back"][:, 0].min() <= 0.25 * W + 5
    assert np.all(both["left"][:, 1] < 0.75 * D) and both["left"][:, 1].max() >= 0.75 * D - 5
    alone = {e.name: e.xyz_mm for e in clear_of(edges, tl[None], 0.25)}
    np.testing.assert_array_equal(both["back"], alone["back"])
    np.testing.assert_array_equal(both["left"], alone["left"])


def test_the_pose_jacobian_matches_finite_differences():
    T = T_ETH_BELT @ T_belt_object_on_belt(PRODUCT, np.array([150.0, -80.0]), 0.6)
    K, dist = CELL.guidance.K, CELL.guidance.dist
    xyz = np.array([[0.0, 0.0, 0.0], [700.0, 285.0, 0.0], [350.0, -3.0, -2.0]])
    uv, J = project_with_jacobian(T, xyz, K, dist)
    np.testing.assert_allclose(uv, project_points(se3.transform_points(T, xyz), K, dist))
    for i, h in enumerate([1e-6] * 3 + [1e-3] * 3):
        d = np.zeros(6)
        d[i] = h
        plus = project_with_jacobian(perturb(T, d), xyz, K, dist)[0]
        minus = project_with_jacobian(perturb(T, -d), xyz, K, dist)[0]
        np.testing.assert_allclose(J[:, :, i], (plus - minus) / (2 * h), rtol=1e-5, atol=1e-6)


def _step_image(edge_u: float, inside: float, outside: float, size=(40, 48)):
    """A vertical edge at u = edge_u (pixel centres at integers): each pixel holds the
    area-weighted mean of the two sides, plate (inside) to the left."""
    u = np.arange(size[1])
    left = np.clip(edge_u - (u - 0.5), 0.0, 1.0)  # the share of each pixel left of the edge
    row = left * inside + (1 - left) * outside
    return np.tile(row, (size[0], 1)).astype(np.float32)


@pytest.mark.parametrize("inside, outside", [(0.8, 0.2), (0.2, 0.9)])
@pytest.mark.parametrize("edge_u", [20.0, 20.15, 20.3, 20.5, 20.85])
def test_an_edge_is_found_to_a_fifteenth_of_a_pixel_either_way_round(edge_u, inside, outside):
    image = cv2.GaussianBlur(_step_image(edge_u, inside, outside), (0, 0), 1.0)
    uv = np.stack([np.full(11, 18.6), np.arange(15.0, 26.0)], axis=1)
    normal = np.tile([1.0, 0.0], (11, 1))
    offset, strength = edge_offsets(image, uv, normal, search_px=4.0)
    # Along the pixel grid, the worst case (pixel locking): up to 0.07 px.
    np.testing.assert_allclose(offset, edge_u - 18.6, atol=0.07)
    assert np.all(strength > 0.1)
    _, strength = edge_offsets(np.full((40, 48), 0.5, np.float32), uv, normal, 4.0)
    assert np.all(strength == 0)


def _centred_unit():
    """A unit under the camera, slightly tilted, every edge seen from the plate's side."""
    T_belt = T_belt_object_on_belt(PRODUCT, np.array([-10.0, 60.0]), np.radians(20.0))
    c = np.array([PRODUCT.width_mm / 2, PRODUCT.depth_mm / 2, 0.0])
    tilt = se3.compose(
        se3.translation(c),
        se3.make_T(se3.R_from_rpy(np.radians([0, 0.4, -0.7])), [0, 0, 0]),
        se3.translation(-c),
    )
    return se3.compose(T_ETH_BELT, T_belt, tilt)


def test_the_pose_is_recovered_from_the_outline_far_better_than_it_started():
    camera = scaled_camera(CELL.guidance, 0.25)
    K, size = camera.K, (camera.width_px, camera.height_px)
    T = _centred_unit()
    image = render_plate(PRODUCT, T, K, np.zeros(5), size)
    start = perturb(T, np.r_[np.radians([0.3, -0.2, 0.25]), [2.0, -3.0, 4.0]])
    fit = refine_pose(image, K, np.zeros(5), PRODUCT, start, search_px=6.0)
    d_mm, a_rad = se3.pose_difference(fit.T_eth_object, T)
    assert d_mm < 0.1 and np.degrees(a_rad) < 0.01, (d_mm, np.degrees(a_rad))
    assert set(fit.points) == {"back", "right", "front", "left"}
    assert min(fit.points.values()) > 30 and fit.rms_px < 0.05
    # The corners' prior pulls only as hard as its sigma says.
    corners = project_points(
        se3.transform_points(start, PRODUCT.top_plate_corners_mm), K, np.zeros(5)
    )
    fit = refine_pose(image, K, np.zeros(5), PRODUCT, start, corners, 5.0, 6.0)
    assert se3.pose_difference(fit.T_eth_object, T)[0] < 0.3


def test_no_outline_no_pose():
    camera = scaled_camera(CELL.guidance, 0.5)
    blank = np.full((camera.height_px, camera.width_px), 0.4, np.float32)
    with pytest.raises(PoseError, match="outline"):
        refine_pose(blank, camera.K, camera.dist, PRODUCT, _centred_unit())
    with pytest.raises(ValueError, match="rounds must be at least 1, got 0"):
        refine_pose(blank, camera.K, camera.dist, PRODUCT, _centred_unit(), rounds=0)


def test_an_edge_beyond_the_search_or_against_the_vote_is_not_found():
    image = cv2.GaussianBlur(_step_image(20.0, 0.8, 0.2), (0, 0), 1.0)
    normal = np.tile([1.0, 0.0], (11, 1))
    rows = np.arange(15.0, 26.0)
    # 3 px out, the search 2 px: no edge (not the window's end taken for one).
    _, strength = edge_offsets(image, np.stack([np.full(11, 17.0), rows], 1), normal, 2.0)
    assert np.all(strength == 0)
    offset, strength = edge_offsets(image, np.stack([np.full(11, 18.2), rows], 1), normal, 2.0)
    assert np.all(strength > 0.1)
    np.testing.assert_allclose(offset, 1.8, atol=0.07)
    # A few points where the plate meets something brighter lose the vote, however
    # strong their edge: the others find theirs.
    mixed = image.copy()
    mixed[15:18] = cv2.GaussianBlur(_step_image(20.0, 0.3, 1.0), (0, 0), 1.0)[15:18]
    offset, strength = edge_offsets(mixed, np.stack([np.full(11, 19.0), rows], 1), normal, 3.0)
    assert np.all(strength[:3] == 0) and np.all(strength[3:] > 0.1)
    np.testing.assert_allclose(offset[3:], 1.0, atol=0.07)


def test_the_corners_hold_what_the_edges_found_leave_free():
    """With the left and right edges hidden (the plate runs into something as bright),
    the fit may slide along the plate's width: there, the corners decide."""
    camera = scaled_camera(CELL.guidance, 0.25)
    K, size = camera.K, (camera.width_px, camera.height_px)
    T = _centred_unit()
    image = render_plate(PRODUCT, T, K, np.zeros(5), size)
    uv = project_points(se3.transform_points(T, PRODUCT.top_plate_corners_mm), K, np.zeros(5))
    for a, b in ((0, 3), (1, 2)):  # TL-BL (left), TR-BR (right)
        p, q = np.round(uv[a]).astype(int), np.round(uv[b]).astype(int)
        cv2.line(image, tuple(p), tuple(q), 0.8, thickness=17)
    shifted = T @ se3.translation([3.0, 0.0, 0.0])  # 3 mm along the width
    corners = project_points(
        se3.transform_points(shifted, PRODUCT.top_plate_corners_mm), K, np.zeros(5)
    )
    fit = refine_pose(image, K, np.zeros(5), PRODUCT, T, corners, 1.0, 3.0)
    assert fit.points["left"] == 0 and fit.points["right"] == 0
    assert fit.points["back"] > 50 and fit.points["front"] > 50
    moved = (se3.invert(T) @ fit.T_eth_object)[:3, 3]
    assert moved[0] == pytest.approx(3.0, abs=0.5)  # the corners' way
    assert abs(moved[1]) < 0.2  # the edges' way: across the back and front edges


def test_offsets_per_edge_are_the_full_fit_with_them_eliminated():
    """The Schur-complement step equals the step of the whole system, pose and one
    offset per edge, solved directly."""
    from inference.edges import _Linear

    rng = np.random.default_rng(4)
    n = 40
    which = np.repeat(np.arange(4), n // 4)
    lin = _Linear(
        e=rng.normal(size=n),
        Je=rng.normal(size=(n, 6)),
        w=rng.uniform(0.3, 1.0, n),
        scale=0.5,
        rp=rng.normal(size=8),
        Jp=rng.normal(size=(8, 6)),
    )
    bias = 0.7
    H, g = lin.normal_equations(which, bias)
    # The whole system: residuals e + Je delta - E b (E: each point's edge), weights
    # w / scale^2, the prior b ~ N(0, bias^2) and the corners' rows.
    E = np.eye(4)[which]
    A = np.vstack(
        [
            np.hstack([lin.Je, -E]) * np.sqrt(lin.w / lin.scale**2)[:, None],
            np.hstack([np.zeros((4, 6)), np.eye(4) / bias]),
            np.hstack([lin.Jp, np.zeros((8, 4))]),
        ]
    )
    r = np.concatenate([lin.e * np.sqrt(lin.w / lin.scale**2), np.zeros(4), lin.rp])
    full = np.linalg.lstsq(A, -r, rcond=None)[0]
    np.testing.assert_allclose(-np.linalg.solve(H, g), full[:6], rtol=1e-9, atol=1e-12)
    # No offsets: the plain normal equations.
    H0, g0 = lin.normal_equations()
    W = lin.w / lin.scale**2
    np.testing.assert_allclose(H0, lin.Je.T @ (W[:, None] * lin.Je) + lin.Jp.T @ lin.Jp)
    np.testing.assert_allclose(g0, lin.Je.T @ (W * lin.e) + lin.Jp.T @ lin.rp)


def _shade(image, T, shade_px, K):
    """Darken a band shade_px (4,) wide inside each edge's outline to the ground's level,
    as a bend in shadow does: the image's edge moves inwards by that much."""
    c = [[PRODUCT.width_mm / 2, PRODUCT.depth_mm / 2, 0.0]]
    centre = project_points(se3.transform_points(T, c), K, np.zeros(5))[0]
    edges = plate_edges(PRODUCT, spacing_mm=2.0, margin_mm=0.0)
    for width, e in zip(shade_px, edges, strict=True):
        if width == 0:
            continue
        out, _ = silhouette(T, e.xyz_mm, e.normal, PRODUCT.top_plate.edge_radius_mm)
        uv = project_points(se3.transform_points(T, out), K, np.zeros(5))
        d = uv[-1] - uv[0]
        n = np.array([-d[1], d[0]]) / np.linalg.norm(d)
        n *= np.sign(n @ (centre - uv[0]))  # inwards
        band = np.concatenate([uv, uv[::-1] + width * n])
        cv2.fillPoly(image, [np.round(band * 16).astype(np.int32)], 0.25, shift=4)
    return cv2.GaussianBlur(image, (0, 0), 0.7)


def test_shaded_edges_do_not_tilt_the_plate(monkeypatch):
    """Plates across the belt, some of their edges' bends in shadow (the image's edge
    up to 0.75 px inside the outline, at half resolution), corners found within a
    pixel. Taken at face value, the shaded edges tilt the fit by tenths of a degree;
    with an offset per edge, much less. (The pose's position, measured on rendered
    units, is in the README.)"""
    import inference.edges as edges_module

    camera = scaled_camera(CELL.guidance, 0.5)
    K, size = camera.K, (camera.width_px, camera.height_px)
    rng = np.random.default_rng(0)
    errors = {1e-6: [], 0.3: []}
    for _ in range(6):
        T_belt = T_belt_object_on_belt(
            PRODUCT, rng.uniform([-300, -200], [300, 200]), rng.uniform(0, 2 * np.pi)
        )
        c = np.array([PRODUCT.width_mm / 2, PRODUCT.depth_mm / 2, 0.0])
        rpy = np.radians(rng.uniform(-0.7, 0.7, 3) * [0, 1, 1])
        tilt = se3.compose(
            se3.translation(c), se3.make_T(se3.R_from_rpy(rpy), [0, 0, 0]), se3.translation(-c)
        )
        T = se3.compose(T_ETH_BELT, T_belt, tilt)
        image = render_plate(PRODUCT, T, K, np.zeros(5), size, supersample=3, blur_px=0.01)
        shade = rng.uniform(0, 0.75, 4) * (rng.random(4) < 0.5)
        image = _shade(image, T, shade, K)
        xyz = se3.transform_points(T, PRODUCT.top_plate_corners_mm)
        corners = project_points(xyz, K, np.zeros(5)) + rng.normal(0, 1.0, (4, 2))
        for bias_mm, found in errors.items():
            monkeypatch.setattr(edges_module, "EDGE_BIAS_MM", bias_mm)
            fit = refine_pose(image, K, np.zeros(5), PRODUCT, T, corners, 1.0, search_px=4.0)
            found.append(np.degrees(se3.pose_difference(fit.T_eth_object, T)[1]))
    at_face_value, with_offsets = np.mean(errors[1e-6]), np.mean(errors[0.3])
    assert at_face_value > 0.2  # the shading matters
    assert with_offsets < 0.4 * at_face_value, (with_offsets, at_face_value)


def test_two_cameras_refine_one_pose_in_the_base_even_with_half_a_view():
    """Two cameras 400 mm apart above a unit: the pose in the robot base fitted to both
    outlines at once; with one image cut in half (the plate leaving its view), the
    other's outline and the half left still hold it."""
    from inference.edges import EdgeView, refine_pose_views

    camera = scaled_camera(CELL.guidance, 0.25)
    K, size = camera.K, (camera.width_px, camera.height_px)
    T_base_object = se3.compose(CELL.T_base_eth, _centred_unit())
    along = T_base_object[:3, 0]  # the unit's width: both cameras above its plate
    T_eth_base = [
        se3.invert(se3.compose(se3.translation(d * along), CELL.T_base_eth)) for d in (-200, 200)
    ]
    images = [render_plate(PRODUCT, T @ T_base_object, K, np.zeros(5), size) for T in T_eth_base]
    start = perturb(T_base_object, np.r_[np.radians([0.3, -0.2, 0.25]), [2.0, -3.0, 4.0]])
    views = [EdgeView(im, K, np.zeros(5), T) for im, T in zip(images, T_eth_base, strict=True)]
    fit = refine_pose_views(views, PRODUCT, start, search_px=6.0)
    d_mm, a_rad = se3.pose_difference(fit.T_eth_object, T_base_object)
    assert d_mm < 0.1 and np.degrees(a_rad) < 0.01, (d_mm, np.degrees(a_rad))
    # One view alone, in the base frame, is refine_pose in the camera's.
    alone = refine_pose_views(views[:1], PRODUCT, start, search_px=6.0)
    own = refine_pose(images[0], K, np.zeros(5), PRODUCT, T_eth_base[0] @ start, search_px=6.0)
    np.testing.assert_allclose(T_eth_base[0] @ alone.T_eth_object, own.T_eth_object, atol=1e-6)
    # The first camera's image cut through the plate: the fit still holds.
    half = images[0].copy()
    u_mid = int(
        project_points(
            se3.transform_points(T_eth_base[0] @ T_base_object, PRODUCT.top_plate_corners_mm),
            K,
            np.zeros(5),
        )[:, 0].mean()
    )
    half[:, u_mid:] = 0.25
    views[0] = EdgeView(half, K, np.zeros(5), T_eth_base[0])
    fit = refine_pose_views(views, PRODUCT, start, search_px=6.0)
    assert se3.pose_difference(fit.T_eth_object, T_base_object)[0] < 0.2
