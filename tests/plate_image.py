"""An exact image of a top plate for the outline tests: the plate's outline (the
silhouette of inference.edges) filled, every pixel the share of its sample points inside."""

import cv2
import numpy as np

from inference.edges import plate_edges, silhouette
from mixline import se3
from mixline.camera import project_points, undistort_pixels


def render_plate(
    product, T_eth_object, K, dist, size, supersample=6, inside=0.8, outside=0.25, blur_px=0.7
):
    """(H, W) float32: the top plate (``inside``) on a plain ground (``outside``), seen
    by the camera (K, dist) of image size (W, H), then blurred by blur_px. Each edge's
    outline is a straight line in the undistorted image, so the supersample x
    supersample points of every pixel are undistorted and tested against four lines.
    The camera must see every edge from the plate's side."""
    lines = []
    for e in plate_edges(product, spacing_mm=10.0, margin_mm=0.0):
        out, theta = silhouette(T_eth_object, e.xyz_mm, e.normal, product.top_plate.edge_radius_mm)
        if not np.all(theta > 0):
            raise ValueError("the camera must see every edge from the plate's side")
        ends = project_points(se3.transform_points(T_eth_object, out[[0, -1]]), K, np.zeros(5))
        centre = [[product.width_mm / 2, product.depth_mm / 2, 0.0]]
        inner = project_points(se3.transform_points(T_eth_object, centre), K, np.zeros(5))[0]
        a, b = ends[1] - ends[0], inner - ends[0]
        lines.append((ends[0], a, np.sign(a[0] * b[1] - a[1] * b[0])))
    w, h = size
    corners = project_points(
        se3.transform_points(T_eth_object, product.top_plate_corners_mm), K, dist
    )
    (u0, v0), (u1, v1) = np.floor(corners.min(0)) - 8, np.ceil(corners.max(0)) + 8
    u0, v0, u1, v1 = int(max(u0, 0)), int(max(v0, 0)), int(min(u1, w - 1)), int(min(v1, h - 1))
    step = (np.arange(supersample) + 0.5) / supersample - 0.5
    us = (np.arange(u0, u1 + 1)[:, None] + step).ravel()
    vs = (np.arange(v0, v1 + 1)[:, None] + step).ravel()
    uu, vv = np.meshgrid(us, vs)
    ideal = undistort_pixels(np.stack([uu.ravel(), vv.ravel()], 1), K, dist)
    inside_all = np.ones(len(ideal), bool)
    for p, a, sign in lines:
        inside_all &= sign * (a[0] * (ideal[:, 1] - p[1]) - a[1] * (ideal[:, 0] - p[0])) > 0
    share = inside_all.reshape(v1 - v0 + 1, supersample, u1 - u0 + 1, supersample).mean(axis=(1, 3))
    image = np.full((h, w), outside, np.float32)
    image[v0 : v1 + 1, u0 : u1 + 1] = outside + (inside - outside) * share
    return cv2.GaussianBlur(image, (0, 0), blur_px)
