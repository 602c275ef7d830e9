"""The unit's pose from its corners: PnP, the plane-constrained fit, their uncertainty."""

import numpy as np
import pytest

from inference.pose import (
    CornerView,
    PoseError,
    perturb,
    plane_pose,
    plane_residual,
    plate_size_mm,
    pnp,
    project,
    propagate,
    tilt_rad,
)
from mixline import se3
from mixline.cell import Cell, T_belt_object_on_belt
from mixline.config import load_catalogue

CELL = Cell.load()
PRODUCT = load_catalogue().get("large-955")
K = CELL.guidance.K
T_ETH_BELT = se3.compose(se3.invert(CELL.T_base_eth), CELL.T_base_belt)
CORNERS = PRODUCT.top_plate_corners_mm


def _unit(x=210.0, y=-160.0, yaw_deg=37.0, tilt_deg=(0.0, 0.0)):
    """T_eth_object of the unit at belt (x, y), yawed, optionally tilted about its
    plate centre (rx, ry deg)."""
    T_belt = T_belt_object_on_belt(PRODUCT, np.array([x, y]), np.radians(yaw_deg))
    c = np.array([PRODUCT.width_mm / 2, PRODUCT.depth_mm / 2, 0.0])
    R = se3.R_from_rpy(np.radians([0.0, tilt_deg[1], tilt_deg[0]]))
    tilt = se3.compose(se3.translation(c), se3.make_T(R, [0, 0, 0]), se3.translation(-c))
    return se3.compose(T_ETH_BELT, T_belt, tilt)


def _close(T_a, T_b, mm=1e-6, rad=1e-9):
    d, a = se3.pose_difference(T_a, T_b)
    assert d < mm and a < rad, (d, a)


def test_pnp_recovers_a_tilted_pose_from_exact_corners():
    T = _unit(tilt_deg=(1.5, -0.8))
    est = pnp(CORNERS, project(T, CORNERS, K), K, sigma_px=1.0)
    _close(est.T_eth_object, T)
    assert est.reprojection_error_px < 1e-6
    assert est.alternative_error_px is None or est.alternative_error_px > 1e-3
    assert tilt_rad(est.T_eth_object, T_ETH_BELT) == pytest.approx(
        np.radians(np.hypot(1.5, 0.8)), abs=1e-3
    )


@pytest.mark.parametrize("corners", [(0, 1, 2, 3), (0, 2, 3), (1, 3), (0, 1)])
def test_plane_pose_recovers_a_flat_unit_from_any_two_corners(corners):
    T = _unit(x=-420.0, y=300.0, yaw_deg=-121.0)
    uv = project(T, CORNERS, K)
    c = list(corners)
    est = plane_pose(CORNERS[c], uv[c], K, T_ETH_BELT, PRODUCT.height_mm, 1.0, corners)
    _close(est.T_eth_object, T)
    assert est.corners == corners and est.reprojection_error_px < 1e-6
    assert tilt_rad(est.T_eth_object, T_ETH_BELT) < 1e-9


def test_plate_size_on_the_plane():
    uv = project(_unit(yaw_deg=80.0), CORNERS, K)
    size = plate_size_mm(uv, K, T_ETH_BELT, PRODUCT.height_mm)
    np.testing.assert_allclose(size, [PRODUCT.width_mm, PRODUCT.depth_mm], atol=1e-6)


def test_too_few_or_bad_corners_are_pose_errors():
    uv = project(_unit(), CORNERS, K)
    with pytest.raises(PoseError, match="4 corners"):
        pnp(CORNERS[:3], uv[:3], K, 1.0)
    with pytest.raises(PoseError, match="at least 2"):
        plane_pose(CORNERS[:1], uv[:1], K, T_ETH_BELT, PRODUCT.height_mm, 1.0, (0,))
    with pytest.raises(PoseError, match="z = 0"):
        pnp(CORNERS + np.array([0, 0, 5.0]), uv, K, 1.0)


@pytest.mark.parametrize("method", ["pnp", "plane"])
def test_covariance_matches_the_scatter_of_noisy_fits(method):
    """Fit 400 noisy copies of the corners: the scatter of the local perturbation
    (rotation vector, translation) matches the predicted covariance."""
    T = _unit(x=300.0, y=250.0, yaw_deg=15.0)
    uv = project(T, CORNERS, K)
    rng = np.random.default_rng(0)
    sigma = 1.5

    def fit(points):
        if method == "pnp":
            return pnp(CORNERS, points, K, sigma)
        return plane_pose(CORNERS, points, K, T_ETH_BELT, PRODUCT.height_mm, sigma)

    deltas = []
    for _ in range(400):
        Te = fit(uv + rng.normal(0, sigma, uv.shape)).T_eth_object
        rot = se3.axis_angle_from_R(Te[:3, :3] @ T[:3, :3].T)
        deltas.append(np.concatenate([rot, Te[:3, 3] - T[:3, 3]]))
    deltas = np.array(deltas)
    cov = fit(uv).cov_delta
    predicted = np.sqrt(np.diag(cov))
    measured = deltas.std(axis=0)
    for block in (slice(0, 3), slice(3, 6)):  # rad, then mm
        p, m = predicted[block], measured[block]
        big = p > 0.05 * p.max()  # the plane fit barely tilts: those are near zero
        np.testing.assert_allclose(m[big], p[big], rtol=0.15)
        assert np.all(m[~big] < 0.1 * p.max())


def test_propagation_through_a_fixed_offset_matches_sampling():
    """A target 500 mm off the object origin: its position sigma comes from the pose's
    rotation as well as its translation; checked against sampled perturbations."""
    T = _unit()
    cov = np.diag([2e-6, 3e-6, 1e-6, 0.4, 0.5, 0.9]) ** 1  # rad^2, mm^2
    offset = se3.T_from_xyz_rpy_deg([500.0, 100.0, -300.0], [10.0, 20.0, 30.0])
    sigma_xyz, sigma_rpy = propagate(lambda X: X @ offset, T, cov)
    rng = np.random.default_rng(1)
    samples = rng.multivariate_normal(np.zeros(6), cov, size=20000)
    xyz = np.array([(perturb(T, d) @ offset)[:3, 3] for d in samples])
    rpy = np.array([se3.rpy_from_R((perturb(T, d) @ offset)[:3, :3]) for d in samples])
    np.testing.assert_allclose(sigma_xyz, xyz.std(axis=0), rtol=0.05)
    np.testing.assert_allclose(sigma_rpy, rpy.std(axis=0), rtol=0.05)
    # With no offset, the position sigma is the translation's own.
    sigma_xyz, _ = propagate(lambda X: X, T, cov)
    np.testing.assert_allclose(sigma_xyz, np.sqrt(np.diag(cov)[3:]), rtol=1e-6)


def test_the_plane_fits_jacobian_is_its_residuals_derivative():
    """plane_residual's exact Jacobian against central differences of its residual, for
    a unit seen by two cameras (the second turned and shifted, its K skewed), away from
    the solution so that every residual is non-zero."""
    T = _unit(x=-120.0, y=90.0, yaw_deg=63.0)
    second = se3.compose(se3.make_T(se3.R_from_rpy([0.2, -0.15, 0.1]), [300, -80, 150]), T_ETH_BELT)
    K2 = K.copy()
    K2[0, 1] = 2.5
    views = [
        CornerView(CORNERS, project(T, CORNERS, K) + 3.0, K, T_ETH_BELT),
        CornerView(
            CORNERS[:3], project(second @ se3.invert(T_ETH_BELT) @ T, CORNERS[:3], K2), K2, second
        ),
    ]
    p = np.array([-110.0, 95.0, np.radians(60.0)])
    r, J = plane_residual(views, PRODUCT.height_mm, p)
    assert r.shape == (14,) and J.shape == (14, 3) and np.all(np.abs(r) > 0.1)
    steps = [1e-4, 1e-4, 1e-7]
    for i, h in enumerate(steps):
        e = np.zeros(3)
        e[i] = h
        numeric = (plane_residual(views, PRODUCT.height_mm, p + e)[0]
                   - plane_residual(views, PRODUCT.height_mm, p - e)[0]) / (2 * h)  # fmt: skip
        np.testing.assert_allclose(J[:, i], numeric, rtol=1e-6, atol=1e-6 * np.abs(numeric).max())
