"""Procedural meshes: the units' geometry matches the catalogue and cell.md's frame."""

import numpy as np
import pytest

from data_synth import meshes
from mixline import se3


@pytest.mark.parametrize("name", ["compact-700", "large-955"])
def test_top_face_is_the_top_plate_rectangle_and_nothing_rises_above_it(catalogue, name):
    product = catalogue.get(name)
    parts = meshes.product_parts(product) + meshes.sticker_parts(product)
    top = next(p for p in parts if p.name == "top").mesh
    W, D = product.width_mm, product.depth_mm
    corners = {tuple(v) for v in np.round(top.vertices, 9)}
    assert corners == {(0.0, D, 0.0), (W, D, 0.0), (W, 0.0, 0.0), (0.0, 0.0, 0.0)}
    assert np.all(top.face_normals[:, 2] > 0.999)  # faces up
    for p in parts:
        assert p.mesh.vertices[:, 2].max() <= 1e-9, f"{p.name} rises above the top face"
        assert p.mesh.vertices[:, 2].min() >= -product.height_mm - 1e-9, f"{p.name} below base"


def test_top_plate_bends_down_into_a_lip_around_the_top_face(catalogue):
    product = catalogue.get("compact-700")
    plate = next(p for p in meshes.product_parts(product) if p.name == "top_plate").mesh
    r, lip = product.top_plate.edge_radius_mm, product.top_plate.lip_mm
    lo, hi = plate.bounds
    np.testing.assert_allclose(lo, [-r, -r, -lip], atol=r * 0.03)
    np.testing.assert_allclose(hi, [product.width_mm + r, product.depth_mm + r, 0.0], atol=r * 0.03)
    # Its own top facets were removed: the flat top is the separate "top" part.
    on_top = np.all(np.abs(plate.vertices[plate.faces][:, :, 2]) < 1e-9, axis=1)
    assert not np.any(on_top & (plate.face_normals[:, 2] > 0.999))


@pytest.mark.parametrize("face", ["front", "back", "left", "right"])
def test_face_frames_are_right_handed_and_point_out(catalogue, face):
    product = catalogue.get("compact-700")
    T = meshes.face_frame(product, face, [100.0, -200.0])
    R = T[:3, :3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    np.testing.assert_allclose(R[:, 1], [0, 0, 1])  # y up
    centre = np.array([product.width_mm / 2, product.depth_mm / 2, T[2, 3]])
    assert np.dot(R[:, 2], T[:3, 3] - centre) > 0  # z away from the body


def test_stickers_sit_on_their_targets_with_the_targets_axes(catalogue):
    product = catalogue.get("compact-700")
    for target, part in zip(product.targets, meshes.sticker_parts(product), strict=True):
        T_object_target = target.T_object_target.T
        local = se3.transform_points(se3.invert(T_object_target), part.mesh.vertices)
        np.testing.assert_allclose(local[:, :2].mean(axis=0), [0.0, 0.0], atol=1e-9)
        np.testing.assert_allclose(local[:, 2], -1.2, atol=1e-9)  # just outside the face
        # Texture u grows along the target's x, texture rows (t falling) along its y.
        order = np.argsort(local[:, 0])
        assert np.all(np.diff(part.uv[order, 0]) >= 0)
        order = np.argsort(local[:, 1])
        assert np.all(np.diff(part.uv[order, 1]) <= 0)


def test_tube_follows_its_path_at_its_radius():
    path = np.column_stack(
        [np.linspace(0, 500, 20), 50 * np.sin(np.linspace(0, 3, 20)), np.zeros(20)]
    )
    mesh = meshes.tube(path, 7.0, sections=8)
    # Every vertex is 7 mm from the polyline's nearest sample (dense path: within 1 %).
    d = np.linalg.norm(mesh.vertices[:, None, :] - path[None], axis=2).min(axis=1)
    np.testing.assert_allclose(d, 7.0, rtol=0.01)


def test_merging_by_kind_keeps_every_triangle(catalogue):
    product = catalogue.get("medium-860")
    parts = meshes.product_parts(product) + meshes.sticker_parts(product)
    merged = meshes.merged_by_kind(parts)
    assert sum(len(p.mesh.faces) for p in merged) == sum(len(p.mesh.faces) for p in parts)
    assert len(merged) < len(parts)
    assert any(p.name == "top" for p in merged)
