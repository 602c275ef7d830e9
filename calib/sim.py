"""A simulated calibration of the cell: stations from the robot model, board images
rendered for both cameras, then the same detection and solvers as on real images.

The cell (configs/cell.yaml) is the truth: its T_robot_eih and T_base_eth, its
cameras (at ``scale`` of their resolution, for speed). A chessboard lies on the belt
under the guidance camera. Eye-in-hand: stations where the inspection camera looks at
the board from 450-700 mm, up to 30 deg off its normal, turned about its axis at
random; each must be reachable (the arm's IK) with the whole board in view. The
shortcut (eq. 5): one of those stations, the guidance camera seeing the board too.
The classic eye-to-hand: the board on the flange, stations where the guidance camera
sees it. Noise: each detected corner moved by a Gaussian of ``corner_px``, each
flange pose by the robot's repeatability (position, and that over 500 mm as an angle).

Images are rendered through the lens: for every pixel its ideal (undistorted) ray,
then the board plane by the inverse homography, then the board's texture, averaged
over 2 x 2 samples per pixel.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from calib.boards import Board, Detection, detect
from calib.handeye import (
    HandEyeError,
    board_pose,
    eye_in_hand,
    eye_to_hand,
    eye_to_hand_from_eih,
)
from mixline import se3
from mixline.camera import Camera, scaled_camera, undistort_pixels
from mixline.cell import Cell

#: Texture resolution, pixels per mm of board.
TEXTURE_PPM = 4.0
#: How far the inspection camera stands from the board, mm (it sees all of a
#: 9 x 6 board of 30 mm squares at half resolution).
EIH_DISTANCE_MM = (450.0, 700.0)


class Lens:
    """A camera's undistorted rays per pixel, computed once: (H, W, 2) ideal pixels
    (the same K) of 2 x 2 samples in each pixel."""

    def __init__(self, camera: Camera) -> None:
        self.camera = camera
        w, h = camera.width_px, camera.height_px
        offsets = (-0.25, 0.25)
        self.ideal = []
        for dy in offsets:
            for dx in offsets:
                u, v = np.meshgrid(np.arange(w) + dx, np.arange(h) + dy)
                uv = undistort_pixels(np.stack([u.ravel(), v.ravel()], 1), camera.K, camera.dist)
                self.ideal.append(uv.reshape(h, w, 2).astype(np.float32))


def board_texture(board: Board, ppm: float = TEXTURE_PPM) -> tuple[np.ndarray, np.ndarray]:
    """(texture uint8, A (3, 3): board mm -> texture pixel): the chessboard with a white
    square diagonally beyond its first corner and a white margin of two squares."""
    s = board.square_mm
    w_mm, h_mm = (board.cols + 3) * s, (board.rows + 3) * s
    u, v = np.meshgrid(np.arange(int(w_mm * ppm)), np.arange(int(h_mm * ppm)))
    x, y = (u + 0.5) / ppm - 2 * s, (v + 0.5) / ppm - 2 * s
    black = (np.floor(x / s) + np.floor(y / s)).astype(int) % 2 == 1
    inside = (x > -s) & (x < board.cols * s) & (y > -s) & (y < board.rows * s)
    texture = np.where(inside & black, 25, 230).astype(np.uint8)
    A = np.array([[ppm, 0, 2 * s * ppm - 0.5], [0, ppm, 2 * s * ppm - 0.5], [0, 0, 1]])
    return texture, A


def render(lens: Lens, texture: np.ndarray, A: np.ndarray, T_cam_board: np.ndarray) -> np.ndarray:
    """The board seen by the camera at T_cam_board (4, 4) mm: (H, W) uint8, white
    where the board is not."""
    K = lens.camera.K
    H = K @ np.column_stack([T_cam_board[:3, 0], T_cam_board[:3, 1], T_cam_board[:3, 3]])
    to_texture = A @ np.linalg.inv(H)
    acc = np.zeros(lens.ideal[0].shape[:2], np.float32)
    for ideal in lens.ideal:
        p = ideal @ to_texture[:2, :2].T.astype(np.float32) + to_texture[:2, 2].astype(np.float32)
        wgt = ideal @ to_texture[2, :2].astype(np.float32) + np.float32(to_texture[2, 2])
        with np.errstate(divide="ignore", invalid="ignore"):  # rays along the board's plane
            mx, my = p[..., 0] / wgt, p[..., 1] / wgt
        acc += cv2.remap(texture, mx, my, cv2.INTER_LINEAR, borderValue=230).astype(np.float32)
    return np.round(acc / len(lens.ideal)).astype(np.uint8)


def _look_at(eye_mm: np.ndarray, target_mm: np.ndarray, roll_rad: float) -> np.ndarray:
    """T_base_cam of a camera at eye looking at target (OpenCV axes: z forward)."""
    z = target_mm - eye_mm
    z /= np.linalg.norm(z)
    up = [0.0, 0.0, 1.0] if abs(z[2]) < 0.9 else [0.0, 1.0, 0.0]
    x = np.cross(up, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.column_stack([x, y, z]) @ se3.Rz(roll_rad)
    return se3.make_T(R, eye_mm)


@dataclass
class Views:
    """Noise-free views of one simulated calibration: flange poses, and the board's
    true pose in the camera with the image the camera took."""

    T_base_robot: list[np.ndarray]
    T_cam_board: list[np.ndarray]
    images: list[np.ndarray]


class CalibrationSim:
    """The cell's calibration, simulated (module docstring)."""

    def __init__(self, cell: Cell, board: Board, scale: float = 0.5, seed: int = 0) -> None:
        self.cell, self.board = cell, board
        self.rng = np.random.default_rng(seed)
        self.scale = scale
        self._lenses: dict[str, Lens] = {}
        self.texture, self.A = board_texture(board)
        self.T_base_board, self.centre = self.board_on_belt(np.zeros(2), 0.3)

    @property
    def eih(self) -> Lens:
        """The inspection camera's lens (computed on first use: seconds)."""
        if "eih" not in self._lenses:
            self._lenses["eih"] = Lens(scaled_camera(self.cell.inspection, self.scale))
        return self._lenses["eih"]

    @property
    def eth(self) -> Lens:
        """The guidance camera's lens (computed on first use)."""
        if "eth" not in self._lenses:
            self._lenses["eth"] = Lens(scaled_camera(self.cell.guidance, self.scale))
        return self._lenses["eth"]

    def board_on_belt(self, xy_mm: np.ndarray, yaw_rad: float) -> tuple[np.ndarray, np.ndarray]:
        """(T_base_board, its centre in the base) of the board face up on the belt,
        centred at belt xy_mm: its z (into it) points down."""
        b = self.board
        size = np.array([(b.cols - 1) * b.square_mm, (b.rows - 1) * b.square_mm])
        R = se3.Rz(yaw_rad) @ se3.Rx(np.pi)
        T_belt_board = se3.make_T(R, np.r_[xy_mm, 0.0] - R @ np.r_[size / 2, 0.0])
        centre = se3.transform_points(self.cell.T_base_belt, [np.r_[xy_mm, 0.0]])[0]
        return se3.compose(self.cell.T_base_belt, T_belt_board), centre

    def _in_view(self, lens: Lens, T_cam_board: np.ndarray, margin: float = 10.0) -> bool:
        xyz = se3.transform_points(T_cam_board, self.board.object_points())
        if np.any(xyz[:, 2] <= 0):
            return False
        return bool(np.all(lens.camera.in_image(lens.camera.project(xyz), margin_px=margin)))

    def _keep(self, out: Views, lens: Lens, T_base_robot: np.ndarray, T_cam_board) -> None:
        """Add the station to out if the arm reaches it and the camera sees the whole
        board, with the image the camera takes there."""
        if self._in_view(lens, T_cam_board) and self.cell.robot.ik(T_base_robot).reachable:
            out.T_base_robot.append(T_base_robot)
            out.T_cam_board.append(T_cam_board)
            out.images.append(render(lens, self.texture, self.A, T_cam_board))

    @staticmethod
    def _enough(out: Views, n: int) -> Views:
        if len(out.T_base_robot) < n:
            raise RuntimeError(f"found only {len(out.T_base_robot)} reachable stations of {n}")
        return out

    def eye_in_hand_views(self, n: int, T_base_board=None, centre=None) -> Views:
        """n reachable stations of the inspection camera over the board (the sim's own,
        or the one at T_base_board with that centre)."""
        cell, out = self.cell, Views([], [], [])
        if T_base_board is None:
            T_base_board, centre = self.T_base_board, self.centre
        for _ in range(200 * n):
            if len(out.T_base_robot) == n:
                break
            d = self.rng.uniform(*EIH_DISTANCE_MM)
            tilt, azimuth = np.radians(self.rng.uniform(0, 30)), self.rng.uniform(0, 2 * np.pi)
            direction = np.array(
                [np.sin(tilt) * np.cos(azimuth), np.sin(tilt) * np.sin(azimuth), np.cos(tilt)]
            )
            roll = self.rng.uniform(-np.pi, np.pi)
            T_base_cam = _look_at(centre + d * direction, centre, roll)
            T_base_robot = se3.compose(T_base_cam, se3.invert(cell.T_robot_eih))
            T_cam_board = se3.compose(se3.invert(T_base_cam), T_base_board)
            self._keep(out, self.eih, T_base_robot, T_cam_board)
        return self._enough(out, n)

    def shared_views(self, n: int) -> tuple[Views, Views]:
        """n views both cameras share (the shortcut's): each time the board is put
        somewhere else on the belt (anywhere in its usable area, any yaw), the guidance
        camera sees it whole, and one reachable station of the inspection camera looks
        at it. (eye-in-hand views, guidance views), the flange poses in the first."""
        eih, eth = Views([], [], []), Views([], [], [])
        for _ in range(50 * n):
            if len(eih.T_base_robot) == n:
                break
            area = self.cell.usable_area_mm
            xy = self.rng.uniform(area[:, 0], area[:, 1])
            T_base_board, centre = self.board_on_belt(xy, self.rng.uniform(-np.pi, np.pi))
            T_eth_board = se3.compose(se3.invert(self.cell.T_base_eth), T_base_board)
            if not self._in_view(self.eth, T_eth_board):
                continue
            try:
                one = self.eye_in_hand_views(1, T_base_board, centre)
            except RuntimeError:
                continue
            for field_ in ("T_base_robot", "T_cam_board", "images"):
                getattr(eih, field_).extend(getattr(one, field_))
            eth.T_cam_board.append(T_eth_board)
            eth.images.append(render(self.eth, self.texture, self.A, T_eth_board))
        if len(eih.T_base_robot) < n:
            raise RuntimeError(f"found only {len(eih.T_base_robot)} shared views of {n}")
        return eih, eth

    def eye_to_hand_views(self, n: int, T_robot_board: np.ndarray) -> Views:
        """n reachable stations holding the board (on the flange at T_robot_board) under
        the guidance camera, 600-900 mm below it, tilted up to 25 deg."""
        cell, out = self.cell, Views([], [], [])
        eye = cell.T_base_eth[:3, 3]
        for _ in range(200 * n):
            if len(out.T_base_robot) == n:
                break
            d = self.rng.uniform(600, 900)
            spot = eye + cell.T_base_eth[:3, :3] @ np.array(
                [self.rng.uniform(-150, 150), self.rng.uniform(-150, 150), d]
            )
            # The board faces the camera: its z (into it) away from the camera, tilted.
            tilt = se3.R_from_axis_angle(np.r_[self.rng.normal(0, 0.25, 2), 0.0])
            R = cell.T_base_eth[:3, :3] @ tilt @ se3.Rz(self.rng.uniform(-np.pi, np.pi))
            T_base_board = se3.make_T(R, spot)
            T_base_robot = se3.compose(T_base_board, se3.invert(T_robot_board))
            T_cam_board = se3.compose(se3.invert(cell.T_base_eth), T_base_board)
            self._keep(out, self.eth, T_base_robot, T_cam_board)
        return self._enough(out, n)


def detect_all(views: Views, board: Board) -> list[Detection]:
    """The board detected in each rendered image (RuntimeError where it is not)."""
    found = [detect(image, board) for image in views.images]
    if any(d is None for d in found):
        raise RuntimeError("the board was not found in a rendered view")
    return found


def noisy(detections: list[Detection], corner_px: float, rng) -> list[Detection]:
    """Each detection's corners moved by N(0, corner_px)."""
    return [
        Detection(d.uv_px + rng.normal(0, corner_px, d.uv_px.shape), d.xyz_mm) for d in detections
    ]


def noisy_board_poses(
    detections: list[Detection], lens: Lens, corner_px: float, rng
) -> list[np.ndarray]:
    """Each detection's corners moved by N(0, corner_px), then PnP: T_cam_board each."""
    return [
        board_pose(d, lens.camera.K, lens.camera.dist) for d in noisy(detections, corner_px, rng)
    ]


def noisy_flanges(T_base_robot: list[np.ndarray], repeatability_mm: float, rng) -> list[np.ndarray]:
    """Flange poses as the controller reports them: off by the arm's repeatability."""
    out = []
    for T in T_base_robot:
        d = np.r_[rng.normal(0, repeatability_mm / 500.0, 3), rng.normal(0, repeatability_mm, 3)]
        out.append(se3.make_T(se3.R_from_axis_angle(d[:3]) @ T[:3, :3], T[:3, 3] + d[3:]))
    return out


def errors(T: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    d_mm, a_rad = se3.pose_difference(T, truth)
    return float(d_mm), float(np.degrees(a_rad))


def _solved(truth: np.ndarray, solver, *args) -> tuple[float, float]:
    """(mm, deg) off the truth of the transform solver(*args) gives (its T_robot_eih
    or T_base_eth), (nan, nan) where the stations cannot determine it (HandEyeError: a
    study's few stations may not)."""
    try:
        r = solver(*args)
    except HandEyeError:
        return (float("nan"), float("nan"))
    return errors(r.T_robot_eih if hasattr(r, "T_robot_eih") else r.T_base_eth, truth)


def one_trial(sim: CalibrationSim, n: int, noises_px: list[float], methods: list[str], rng) -> dict:
    """Every calibration from n stations (n shared views for the shortcut, which starts
    from Park's T_robot_eih), the views rendered and detected once, then for each corner
    noise: {noise: {"eye_in_hand": {method: (mm, deg)}, "shortcut": (mm, deg),
    "classic": {method: (mm, deg)}}} against the cell's truth, (nan, nan) where the
    stations were refused."""
    cell = sim.cell
    rep = cell.robot.repeatability_mm
    views = sim.eye_in_hand_views(n)
    shared_eih, shared_eth = sim.shared_views(n)
    held = sim.eye_to_hand_views(n, se3.translation([0.0, 0.0, 60.0]))  # the board on the flange
    found = {
        "eih": detect_all(views, sim.board),
        "shared_eih": detect_all(shared_eih, sim.board),
        "shared_eth": detect_all(shared_eth, sim.board),
        "held": detect_all(held, sim.board),
    }
    out = {}
    for noise in noises_px:
        flanges = noisy_flanges(views.T_base_robot, rep, rng)
        boards = noisy_board_poses(found["eih"], sim.eih, noise, rng)
        r: dict = {"eye_in_hand": {}, "classic": {}}
        for m in methods:
            r["eye_in_hand"][m] = _solved(cell.T_robot_eih, eye_in_hand, flanges, boards, m)
        try:
            park = eye_in_hand(flanges, boards, "park").T_robot_eih
        except HandEyeError:
            park = None
        r["shortcut"] = (float("nan"), float("nan"))
        if park is not None:
            r["shortcut"] = _solved(
                cell.T_base_eth,
                eye_to_hand_from_eih,
                noisy_flanges(shared_eih.T_base_robot, rep, rng),
                park,
                noisy_board_poses(found["shared_eih"], sim.eih, noise, rng),
                noisy(found["shared_eth"], noise, rng),
                sim.eth.camera.K,
                sim.eth.camera.dist,
            )
        held_flanges = noisy_flanges(held.T_base_robot, rep, rng)
        held_boards = noisy_board_poses(found["held"], sim.eth, noise, rng)
        for m in methods:
            r["classic"][m] = _solved(cell.T_base_eth, eye_to_hand, held_flanges, held_boards, m)
        out[noise] = r
    return out
