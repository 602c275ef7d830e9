"""Kinematics of the cell's 6-axis arm from its standard D-H table.

Frames: ``base`` is the robot base, ``robot`` the flange (tool) frame. Joint angles in
radians, lengths in mm. Standard D-H: link i is ``Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i)``
with ``theta_i = q_i + theta_offset_i``.

Inverse kinematics is closed-form for the arm shape of the paper's robot (cell.md): a
shoulder offset (a1), an elbow offset (a3) and a spherical wrist. It gives all (up to
8) solutions, keeps those within the joint limits, and returns the one closest to a
seed, polished by Newton steps so that FK(IK(T)) = T to floating-point precision.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mixline import se3

HALF_PI = np.pi / 2
_ANGLE_ATOL = 1e-9


def repeatability_sigma_mm(repeatability_mm: float) -> float:
    """The per-axis standard deviation of an arm's return to a taught pose, mm, from
    its ISO 9283 pose repeatability RP = mean + 3 std of the distance to the mean pose.
    For an isotropic Gaussian of sigma per axis the distance has mean 1.596 sigma and
    std 0.673 sigma, so RP = 3.615 sigma."""
    return repeatability_mm / 3.615


def reached_flange(
    T_base_robot: np.ndarray, repeatability_mm: float, rng: np.random.Generator | None
) -> np.ndarray:
    """Where the arm's flange ends up when sent to T_base_robot (4, 4), mm: off by its
    repeatability per axis (repeatability_sigma_mm), or exactly there when rng is None."""
    reached = np.array(T_base_robot, float)
    if rng is not None:
        reached[:3, 3] += rng.normal(0.0, repeatability_sigma_mm(repeatability_mm), 3)
    return reached


class UnsupportedArmError(ValueError):
    """The D-H table is not of the shape the closed-form IK solves (checked on construction)."""


@dataclass(frozen=True)
class IKResult:
    """Outcome of an IK query.

    joints_rad: (6,) the solution closest to the seed within the joint limits, or None.
    reachable: True when such a solution exists.
    reason: why the pose is not reachable ("" when it is).
    residual: (position mm, angle rad) of FK(joints) against the asked pose.
    """

    joints_rad: np.ndarray | None
    reachable: bool
    reason: str = ""
    residual: tuple[float, float] = (0.0, 0.0)


@dataclass(frozen=True)
class Robot:
    """A 6-axis arm: D-H table, joint limits, repeatability and a home posture.

    theta_offset_rad, d_mm, alpha_rad, a_mm: (6,) columns of the standard D-H table.
    joint_limits_rad: (6, 2) [min, max] per joint.
    home_rad: (6,) default IK seed.
    """

    theta_offset_rad: np.ndarray
    d_mm: np.ndarray
    alpha_rad: np.ndarray
    a_mm: np.ndarray
    joint_limits_rad: np.ndarray
    repeatability_mm: float = 0.0
    home_rad: np.ndarray = field(default_factory=lambda: np.zeros(6))

    def __post_init__(self) -> None:
        for name in ("theta_offset_rad", "d_mm", "alpha_rad", "a_mm", "home_rad"):
            object.__setattr__(self, name, se3.as_array(name, getattr(self, name), (6,)))
        limits = se3.as_array("joint_limits_rad", self.joint_limits_rad, (6, 2))
        bad = [i + 1 for i in range(6) if not limits[i, 0] < limits[i, 1]]
        if bad:
            raise ValueError(f"joint limits must have min < max; not so for joint(s) {bad}")
        object.__setattr__(self, "joint_limits_rad", limits)
        self._check_shape()

    # -- forward kinematics -------------------------------------------------------------

    def link_transforms(self, q_rad: np.ndarray) -> list[np.ndarray]:
        """The six D-H link transforms ``T_{i-1}_i`` (4, 4) for joints q_rad (6,)."""
        q = se3.as_array("q_rad", q_rad, (6,))
        return [
            dh_link(q[i] + self.theta_offset_rad[i], self.d_mm[i], self.alpha_rad[i], self.a_mm[i])
            for i in range(6)
        ]

    def fk(self, q_rad: np.ndarray) -> np.ndarray:
        """Flange pose ``T_base_robot`` (4, 4), mm, for joint angles q_rad (6,) in radians."""
        return se3.compose(*self.link_transforms(q_rad))

    def within_limits(self, q_rad: np.ndarray) -> bool:
        """True when every joint of q_rad (6,) lies within its limits."""
        q = se3.as_array("q_rad", q_rad, (6,))
        lo, hi = self.joint_limits_rad.T
        return bool(np.all(q >= lo - _ANGLE_ATOL) and np.all(q <= hi + _ANGLE_ATOL))

    def jacobian(self, q_rad: np.ndarray) -> np.ndarray:
        """Geometric Jacobian (6, 6) in the base frame: rows (v mm/rad, w rad/rad)."""
        frames = [np.eye(4)]
        for A in self.link_transforms(q_rad):
            frames.append(frames[-1] @ A)
        p_end = frames[-1][:3, 3]
        J = np.zeros((6, 6))
        for i in range(6):
            z = frames[i][:3, 2]
            J[:3, i] = np.cross(z, p_end - frames[i][:3, 3])
            J[3:, i] = z
        return J

    # -- inverse kinematics -------------------------------------------------------------

    def ik(self, T_base_robot: np.ndarray, seed_rad: np.ndarray | None = None) -> IKResult:
        """Joint angles that put the flange at ``T_base_robot`` (4, 4, mm).

        Returns the solution within the joint limits closest to ``seed_rad`` (6,)
        (default: the home posture), or an unreachable result whose reason says
        whether the pose is beyond the arm's reach or only beyond its joint limits.
        ValueError when ``T_base_robot`` is not a rigid transform (to 1e-6).
        """
        T = se3.as_array("T_base_robot", T_base_robot, (4, 4))
        if se3.rotation_error(T[:3, :3]) > 1e-6 or np.linalg.det(T[:3, :3]) < 0:
            raise ValueError("T_base_robot: its rotation is not orthonormal (to 1e-6)")
        if np.max(np.abs(T[3] - [0.0, 0.0, 0.0, 1.0])) > 1e-9:
            raise ValueError(f"T_base_robot: last row must be [0, 0, 0, 1], got {T[3].tolist()}")
        seed = self.home_rad if seed_rad is None else se3.as_array("seed_rad", seed_rad, (6,))
        candidates, geometric_reason = self._closed_form(T, seed)
        if not candidates:
            return IKResult(None, False, geometric_reason)

        within = [
            q for q in (self._nearest_within_limits(q, seed) for q in candidates) if q is not None
        ]
        if not within:
            closest = min(candidates, key=self._limit_excess)
            return IKResult(
                None,
                False,
                f"beyond the joint limits: the closest of {len(candidates)} solutions needs "
                + self._describe_violation(closest),
            )
        # Polishing costs Newton steps: only the solution taken (the next where it fails).
        for q in sorted(within, key=lambda q: float(np.linalg.norm(q - seed))):
            q = self._polish(T, q)
            residual = se3.pose_difference(self.fk(q), T)
            if max(residual) < 1e-7:
                return IKResult(q, True, "", residual)
        # Cannot happen for a rigid T; guards the closed form itself.
        return IKResult(None, False, "no joint solution reproduces the pose to 1e-7")

    def _check_shape(self) -> None:
        d, a, al = self.d_mm, self.a_mm, self.alpha_rad
        expected_alpha = [HALF_PI, 0.0, HALF_PI, -HALF_PI, HALF_PI, 0.0]
        ok = (
            np.allclose(al, expected_alpha, atol=1e-9)
            and np.allclose([d[1], d[2], d[4], a[3], a[4], a[5]], 0.0, atol=1e-9)
            and a[1] > 0
            and d[3] > 0
        )
        if not ok:
            raise UnsupportedArmError(
                "closed-form IK needs the D-H shape of cell.md: alpha = (90, 0, 90, -90, 90, 0) "
                "deg, d2 = d3 = d5 = 0, a4 = a5 = a6 = 0, a2 > 0, d4 > 0 (a spherical wrist)"
            )

    def _closed_form(self, T: np.ndarray, seed: np.ndarray) -> tuple[list[np.ndarray], str]:
        """All geometric solutions (joint limits ignored) and, if none, the reason."""
        d1, d4, d6 = self.d_mm[0], self.d_mm[3], self.d_mm[5]
        a1, a2, a3 = self.a_mm[0], self.a_mm[1], self.a_mm[2]
        off = self.theta_offset_rad
        L3 = float(np.hypot(a3, d4))  # joint 3 axis to the wrist centre
        beta = float(np.arctan2(d4, a3))

        w = T[:3, 3] - d6 * T[:3, 2]  # wrist centre in base
        if np.hypot(w[0], w[1]) < 1e-9:
            # On the base axis any theta1 places the wrist: take the seed's, within J1's range.
            lo, hi = self.joint_limits_rad[0]
            theta1 = float(np.clip(seed[0], lo, hi)) + off[0]
            theta1_options = [theta1, theta1 + np.pi]
        else:
            phi = float(np.arctan2(w[1], w[0]))
            theta1_options = [phi, phi + np.pi]

        solutions: list[np.ndarray] = []
        shortest = np.inf
        for theta1 in theta1_options:
            A1 = dh_link(theta1, d1, HALF_PI, a1)
            x, y, _ = se3.transform_points(se3.invert(A1), w[None])[0]
            r = float(np.hypot(x, y))
            cos_gamma = (r * r - a2 * a2 - L3 * L3) / (2 * a2 * L3)
            if abs(cos_gamma) > 1 + 1e-12:
                shortest = min(shortest, abs(r - np.clip(r, abs(a2 - L3), a2 + L3)))
                continue
            gamma0 = float(np.arccos(np.clip(cos_gamma, -1.0, 1.0)))
            for gamma in {gamma0, -gamma0}:
                theta2 = np.arctan2(y, x) - np.arctan2(L3 * np.sin(gamma), a2 + L3 * np.cos(gamma))
                theta3 = gamma + beta
                q123 = np.array([theta1, theta2, theta3]) - off[:3]
                A = self.link_transforms(np.concatenate([q123, np.zeros(3)]))
                R03 = (A[0] @ A[1] @ A[2])[:3, :3]
                for q456 in self._wrist_solutions(R03.T @ T[:3, :3], seed):
                    solutions.append(np.concatenate([q123, q456]))
        reason = ""
        if not solutions:
            reason = (
                f"beyond the arm's reach: the wrist centre {np.round(w, 1).tolist()} mm is "
                f"{shortest:.1f} mm outside the annulus the arm can reach "
                f"({abs(a2 - L3):.1f} to {a2 + L3:.1f} mm from the shoulder)"
            )
        return [_wrap_pi(q) for q in solutions], reason

    def _wrist_solutions(self, R36: np.ndarray, seed: np.ndarray) -> list[np.ndarray]:
        """(q4, q5, q6) rad for the wrist rotation R36 = R03^T R (3, 3).

        The wrist of cell.md's arm, ``Rz(t4) Rx(-pi/2) Rz(t5) Rx(pi/2) Rz(t6)``, is
        ``Rz(t4) Ry(t5) Rz(t6)`` (t = q + offset): two solutions in general. At the
        singularity (t5 = 0 or pi) only t4 + t6 (or t4 - t6) is defined, a line of
        solutions: each turn of it gives the point closest to the seed within the limits.
        """
        off = self.theta_offset_rad[3:]
        s5 = float(np.hypot(R36[0, 2], R36[1, 2]))
        if s5 > 1e-9:
            t5 = float(np.arctan2(s5, R36[2, 2]))
            t4 = float(np.arctan2(R36[1, 2], R36[0, 2]))
            t6 = float(np.arctan2(R36[2, 1], -R36[2, 0]))
            return [np.array([t4, t5, t6]) - off, np.array([t4 + np.pi, -t5, t6 + np.pi]) - off]
        if R36[2, 2] > 0:  # t5 = 0: R36 = Rz(t4 + t6)
            sign, t5, c = 1.0, 0.0, float(np.arctan2(R36[1, 0], R36[0, 0]))
        else:  # t5 = pi: R36 = Rz(t4) diag(-1, 1, -1) Rz(t6), so t4 - t6 = atan2(-R10, -R00)
            sign, t5, c = -1.0, np.pi, float(np.arctan2(-R36[1, 0], -R36[0, 0]))
        # In joint space: q4 + u = c_q with u = sign * q6.
        c_q = c - off[0] - sign * off[2]
        (lo4, hi4), (lo6, hi6) = self.joint_limits_rad[3], self.joint_limits_rad[5]
        u_lo, u_hi = (lo6, hi6) if sign > 0 else (-hi6, -lo6)
        a4, a_u = seed[3], sign * seed[5]
        out = []
        for k in range(-3, 4):
            c_k = c_q + 2 * np.pi * k
            q4_lo, q4_hi = max(lo4, c_k - u_hi), min(hi4, c_k - u_lo)
            if q4_lo > q4_hi:
                continue
            q4 = float(np.clip(a4 + (c_k - a4 - a_u) / 2, q4_lo, q4_hi))  # even split, clipped
            out.append(np.array([q4, t5 - off[1], sign * (c_k - q4)]))
        if not out:  # no turn fits the limits: the even split, for the reason to name
            q4 = a4 + _wrap_pi(c_q - a4 - a_u) / 2
            out.append(np.array([q4, t5 - off[1], sign * (c_q - q4)]))
        return out

    def _polish(self, T: np.ndarray, q: np.ndarray, iterations: int = 3) -> np.ndarray:
        """Newton steps on the pose error; removes the closed form's rounding.

        A step is kept only when it lowers the error: at a singularity the Jacobian's
        near-null direction would otherwise turn rounding noise into a large motion.
        """

        def error(q_: np.ndarray) -> np.ndarray:
            T_q = self.fk(q_)
            dw = T_q[:3, :3] @ se3.axis_angle_from_R(T_q[:3, :3].T @ T[:3, :3])
            return np.concatenate([T[:3, 3] - T_q[:3, 3], dw])

        e = error(q)
        for _ in range(iterations):
            if np.linalg.norm(e[:3]) < 1e-12 and np.linalg.norm(e[3:]) < 1e-14:
                break
            step = np.linalg.lstsq(self.jacobian(q), e, rcond=1e-10)[0]
            e_new = error(q + step)
            if np.linalg.norm(e_new) >= np.linalg.norm(e):
                break
            q, e = q + step, e_new
        return q

    def _nearest_within_limits(self, q: np.ndarray, seed: np.ndarray) -> np.ndarray | None:
        """q with each joint shifted by a multiple of 2 pi to be in limits and near the seed."""
        lo, hi = self.joint_limits_rad.T
        turn = 2 * np.pi
        k_lo = np.ceil((lo - _ANGLE_ATOL - q) / turn)
        k_hi = np.floor((hi + _ANGLE_ATOL - q) / turn)
        if np.any(k_lo > k_hi):
            return None
        # |q + 2 pi k - seed| is convex in k: the nearest whole turn, clipped to the range.
        return q + turn * np.clip(np.round((seed - q) / turn), k_lo, k_hi)

    def _excess_per_joint(self, q: np.ndarray) -> np.ndarray:
        """(6,) how far, rad, each joint of q is from its range at the best 2 pi multiple."""
        out = np.zeros(6)
        for i in range(6):
            lo, hi = self.joint_limits_rad[i]
            shifted = q[i] + 2 * np.pi * np.arange(-2, 3)
            out[i] = np.min(np.maximum(lo - shifted, 0) + np.maximum(shifted - hi, 0))
        return out

    def _limit_excess(self, q: np.ndarray) -> float:
        return float(np.sum(self._excess_per_joint(q)))

    def _describe_violation(self, q: np.ndarray) -> str:
        excess = self._excess_per_joint(q)
        parts = []
        for i in np.flatnonzero(excess > _ANGLE_ATOL):
            lo, hi = np.degrees(self.joint_limits_rad[i])
            parts.append(
                f"J{i + 1} = {np.degrees(q[i]):.1f} deg, {np.degrees(excess[i]):.1f} deg "
                f"outside [{lo:.0f}, {hi:.0f}]"
            )
        return "; ".join(parts)


def dh_link(theta_rad: float, d_mm: float, alpha_rad: float, a_mm: float) -> np.ndarray:
    """Standard D-H link transform ``Rz(theta) Tz(d) Tx(a) Rx(alpha)`` -> (4, 4)."""
    ct, st = np.cos(theta_rad), np.sin(theta_rad)
    ca, sa = np.cos(alpha_rad), np.sin(alpha_rad)
    return np.array(
        [
            [ct, -st * ca, st * sa, a_mm * ct],
            [st, ct * ca, -ct * sa, a_mm * st],
            [0.0, sa, ca, d_mm],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


def _wrap_pi(q: np.ndarray) -> np.ndarray:
    """Angles (N,) wrapped to [-pi, pi)."""
    return (np.asarray(q) + np.pi) % (2 * np.pi) - np.pi
