"""The renderer: OpenCV <-> OpenGL conversion, lens distortion, labels to sub-pixel."""

import cv2
import numpy as np
import pytest
from synth_helpers import BLACK, WHITE, edge_corner, top_face_mask_scene, unit_pose

from data_synth.meshes import Part, box, product_parts, quad, sticker_parts
from data_synth.render import LensMap, Placed, SceneSpec, gl_camera_pose
from data_synth.scene import corner_labels
from mixline import se3
from mixline.camera import Camera
from mixline.cell import T_belt_object_on_belt

YAWS_DEG = [2.0, 87.0, 181.0, 273.0]  # near 0, 90, 180 and 270 degrees


def _fits(cell, product, xy, yaw_deg) -> bool:
    T = T_belt_object_on_belt(product, np.asarray(xy, float), np.radians(yaw_deg))
    xy_corners = se3.transform_points(T, product.top_plate_corners_mm)[:, :2]
    lo, hi = cell.usable_area_mm.T
    return bool(np.all(xy_corners >= lo) and np.all(xy_corners <= hi))


def _placement(cell, product, k):
    """A spot towards one corner of the usable area (where the lens bends most)."""
    corner = np.array([[-1, -1], [1, 1], [1, -1], [-1, 1]][k]) * cell.usable_area_mm[:, 1]
    for s in np.linspace(1.0, 0.0, 41):
        if _fits(cell, product, s * corner, YAWS_DEG[k]):
            return s * corner
    raise AssertionError("no placement")


def test_gl_pose_conversion_flips_y_and_z_only():
    T = se3.make_T(se3.R_from_rpy([0.3, -0.2, 0.1]), [1.0, 2.0, 3.0])
    T_gl = gl_camera_pose(T)
    np.testing.assert_allclose(T_gl[:3, 0], T[:3, 0])
    np.testing.assert_allclose(T_gl[:3, 1:3], -T[:3, 1:3])
    np.testing.assert_allclose(T_gl[:3, 3], T[:3, 3])


def test_rendered_dot_lands_where_opencv_projects_it(renderer):
    """A small bright square at a known 3-D point: the centroid of its pixels is where
    cv2.projectPoints puts the point (pixel-centre convention, pose conversion)."""
    K = np.array([[300.0, 0.0, 97.3], [0.0, 310.0, 61.8], [0.0, 0.0, 1.0]])
    cam = Camera(200, 120, K, np.zeros(5))
    T_world_cam = se3.make_T(se3.R_from_rpy([0.4, 0.2, -0.1]), [10.0, -20.0, 5.0])
    p_cam = np.array([23.0, -11.0, 600.0])
    mesh, _ = quad(20.0, 20.0)  # 20 mm at 600 mm: about 10 x 10 px, fronto-parallel
    T_world_dot = se3.compose(T_world_cam, se3.make_T(se3.Rx(np.pi), p_cam))  # faces the camera
    scene = SceneSpec([Placed(Part("dot", mesh, "top"), T_world_dot, WHITE)], [], ambient=1.0)
    # 3 x 3 supersampling on top of 4x multisampling: the mask is nearly exact coverage.
    view = renderer.render(scene, cam, T_world_cam, flat=True, supersample=3)
    w = view.colour[..., 0]
    v, u = np.mgrid[0 : cam.height_px, 0 : cam.width_px]
    centroid = np.array([(w * u).sum(), (w * v).sum()]) / w.sum()
    uv, _ = cv2.projectPoints(p_cam.reshape(1, 3), np.zeros(3), np.zeros(3), K, np.zeros(5))
    # Coverage is quantised to 36 samples per pixel: a few hundredths of a pixel. A slip
    # of the half-pixel convention would show as 0.5 px.
    np.testing.assert_allclose(centroid, uv.ravel(), atol=0.05)
    assert view.depth_mm[round(uv[0, 0, 1]), round(uv[0, 0, 0])] == pytest.approx(600.0, abs=0.5)


def test_lens_map_sends_each_pixel_to_its_undistorted_ray(guidance):
    lens = LensMap(guidance)
    rng = np.random.default_rng(0)
    rows = rng.integers(0, guidance.height_px, 200)
    cols = rng.integers(0, guidance.width_px, 200)
    rows[:4], cols[:4] = [0, 0, 485, 485], [0, 647, 0, 647]  # the image corners, too
    pinhole = np.column_stack([lens.map_x[rows, cols], lens.map_y[rows, cols]]).astype(float)
    K = lens.K_pinhole
    rays = np.column_stack([(pinhole - K[:2, 2]) / np.diag(K)[:2], np.ones(len(rows))])
    uv, _ = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), guidance.K, guidance.dist)
    np.testing.assert_allclose(uv.reshape(-1, 2), np.column_stack([cols, rows]), atol=1e-3)
    w, h = lens.size_pinhole
    assert pinhole.min() >= 0 and pinhole[:, 0].max() <= w - 1 and pinhole[:, 1].max() <= h - 1


@pytest.mark.parametrize("k", range(4), ids=[f"yaw{y:g}" for y in YAWS_DEG])
def test_labelled_corners_are_the_rendered_top_plate_corners(
    cell, catalogue, guidance, renderer, k
):
    """For every product type: the top face's corners measured in the rendered image
    (edges found where its antialiased mask crosses one half, lines fitted, intersected)
    lie within 0.5 px of the labels, and the depth buffer at each labelled pixel holds
    the corner's depth."""
    for product in catalogue.products:
        T_base_object = unit_pose(cell, product, _placement(cell, product, k), YAWS_DEG[k])
        view = renderer.render(
            top_face_mask_scene(product, T_base_object), guidance, cell.T_base_eth, flat=True
        )
        T_eth_object = se3.compose(se3.invert(cell.T_base_eth), T_base_object)
        labels = corner_labels(guidance, T_eth_object, product, view.depth_mm)
        assert labels.visibility.tolist() == [2, 2, 2, 2]
        coverage = view.colour[..., 0]
        for c in range(4):
            uv = labels.uv_px[c]
            measured, used = edge_corner(
                coverage, uv, [labels.uv_px[c - 1], labels.uv_px[(c + 1) % 4]]
            )
            assert used >= 30, f"{product.name} corner {c}: edges not found"
            assert np.linalg.norm(measured - uv) < 0.5, (product.name, c, measured, uv)
            col, row = np.rint(uv).astype(int)
            patch = view.depth_mm[row - 1 : row + 2, col - 1 : col + 2]
            assert np.min(np.abs(patch - labels.depth_mm[c])) < 2.0, (product.name, c)
            assert np.all((patch == 0) | (patch > labels.depth_mm[c] - 2.0)), "something nearer"


def test_labels_are_opencv_projections(cell, catalogue, guidance):
    product = catalogue.get("standard-780")
    rng = np.random.default_rng(4)
    for _ in range(5):
        T_base_object = unit_pose(cell, product, rng.uniform(-200, 200, 2), rng.uniform(0, 360))
        T_eth_object = se3.compose(se3.invert(cell.T_base_eth), T_base_object)
        labels = corner_labels(guidance, T_eth_object, product, None)
        rvec, _ = cv2.Rodrigues(T_eth_object[:3, :3])
        uv, _ = cv2.projectPoints(
            product.top_plate_corners_mm, rvec, T_eth_object[:3, 3], guidance.K, guidance.dist
        )
        np.testing.assert_allclose(labels.uv_px, uv.reshape(4, 2), atol=1e-9)


def test_occluded_and_outside_corners(cell, catalogue, guidance, renderer):
    product = catalogue.get("compact-700")
    T_base_object = unit_pose(cell, product, [0.0, 0.0], 0.0)
    # A plank on the line of sight from the top-left corner, a third of the way up.
    tl = product.top_plate_corners_mm[0]
    eye = se3.transform_points(se3.invert(T_base_object), cell.T_base_eth[:3, 3][None])[0]
    mid = tl + (eye - tl) / 3
    half = np.array([40.0, 40.0, 10.0])
    plank = Part("plank", box(mid - half, mid + half), "dark")
    scene = top_face_mask_scene(product, T_base_object)
    scene.placed.append(Placed(plank, T_base_object, BLACK))
    view = renderer.render(scene, guidance, cell.T_base_eth, flat=True)
    T_eth_object = se3.compose(se3.invert(cell.T_base_eth), T_base_object)
    labels = corner_labels(guidance, T_eth_object, product, view.depth_mm)
    assert labels.visibility.tolist() == [1, 2, 2, 2]
    # The plank over TL: its pixel is covered (within half a pixel's diagonal); the
    # others are clear of anything within the search radius.
    assert labels.clearance_px[0] <= 0.71 and np.all(np.isinf(labels.clearance_px[1:]))
    # Far along the belt, so that two corners leave the image.
    T_far = unit_pose(cell, product, [1000.0, 0.0], 0.0)
    T_eth_far = se3.compose(se3.invert(cell.T_base_eth), T_far)
    labels = corner_labels(guidance, T_eth_far, product, None)
    outside = ~guidance.in_image(labels.uv_px)
    assert 0 < outside.sum() < 4
    assert labels.visibility[outside].tolist() == [0] * outside.sum()
    assert labels.visibility[~outside].tolist() == [2] * (4 - outside.sum())


def test_inspection_view_puts_the_sticker_on_the_optical_axis(cell, catalogue, renderer):
    """render_view for the eye-in-hand camera: at the label target's preset viewpoint
    the sticker's centre is on the optical axis at 270 mm, and its x axis (red arrow)
    points to the image's left, as T_eih_target's 180-degree turn says."""
    from mixline.camera import scaled_camera

    eih = scaled_camera(cell.inspection, 0.25)
    product = catalogue.get("compact-700")
    target = product.target("front-label")
    T_base_object = unit_pose(cell, product, [0.0, 0.0], 30.0)
    T_base_eih = se3.compose(
        T_base_object, target.T_object_target.T, se3.invert(target.T_eih_target.T)
    )
    parts = product_parts(product) + sticker_parts(product)
    placed = [
        Placed(
            p,
            T_base_object,
            _sticker_look() if p.kind == "sticker" else WHITE if p.kind == "label" else BLACK,
        )
        for p in parts
    ]
    view = renderer.render(SceneSpec(placed, [], ambient=1.0), eih, T_base_eih, flat=True)
    cx, cy = eih.K[:2, 2]
    # The sticker lies 1.2 mm proud of the face, where the target is.
    assert view.depth_mm[round(cy), round(cx)] == pytest.approx(270.0 - 1.2, abs=0.3)
    rgb = view.colour
    red = (rgb[..., 0] > 0.5) & (rgb[..., 1] < 0.3) & (rgb[..., 2] < 0.3)
    green = (rgb[..., 1] > 0.4) & (rgb[..., 0] < 0.3) & (rgb[..., 2] < 0.3)
    rows, cols = np.nonzero(red)
    assert red.sum() > 20 and cols.mean() < cx - 10 and abs(rows.mean() - cy) < 3
    rows, cols = np.nonzero(green)  # the y axis: the target's y (down the face) is image up
    assert green.sum() > 20 and rows.mean() < cy - 10 and abs(cols.mean() - cx) < 3
    # The black circle: 15 mm at 268.8 mm is fx * 15 / 268.8 px from the centre.
    r_px = eih.K[0, 0] * 15.0 / 268.8
    ring = rgb[..., 0] + rgb[..., 1] + rgb[..., 2] < 0.3
    for angle in np.radians([45, 135, 225, 315]):
        u, v = cx + r_px * np.cos(angle), cy + r_px * np.sin(angle)
        near = ring[round(v) - 2 : round(v) + 3, round(u) - 2 : round(u) + 3]
        assert near.any(), f"no circle at {np.degrees(angle):.0f} deg"


def _sticker_look():
    from data_synth.render import Look
    from data_synth.textures import sticker

    return Look((1.0, 1.0, 1.0), texture=sticker())


def test_directional_light_casts_a_shadow_with_the_cheaper_filter(renderer):
    """A 200 mm cube 300 to 500 mm over a floor, the light coming down at 1 in 2 from -x:
    its shadow falls on x = 150 .. 350 mm. With shadows that floor is dark, without them
    as bright as the rest. (data_synth.gl swaps pyrender's 3 x 3 shadow filter for one
    bilinear comparison and shrinks its shadow maps: both must still give shadows.)"""
    import pyrender

    from data_synth.gl import _cheap_shadow_shader
    from data_synth.render import Light, Look

    assert _cheap_shadow_shader(pyrender) is not None
    grey = Look((0.8, 0.8, 0.8), roughness=1.0)
    floor = Placed(
        Part("floor", box([-1000, -1000, -10], [1000, 1000, 0]), "floor"), np.eye(4), grey
    )
    cube = Placed(Part("cube", box([-100, -100, 300], [100, 100, 500]), "dark"), np.eye(4), grey)
    sun = Light("directional", np.array([-1500.0, 0.0, 3000.0]), np.zeros(3), (1.0, 1.0, 1.0), 1.0)
    scene = SceneSpec([floor, cube], [sun], ambient=0.05)
    cam = Camera(160, 120, np.array([[150.0, 0, 79.5], [0, 150.0, 59.5], [0, 0, 1]]), np.zeros(5))
    # Looking down from 2 m, from the side the shadow falls on.
    T_world_cam = se3.make_T(se3.Rx(np.pi) @ se3.Ry(-0.35), [700.0, 0.0, 2000.0])
    eye_view = se3.invert(T_world_cam)
    under = se3.transform_points(eye_view, np.array([[250.0, 0.0, 0.0], [-500.0, 0.0, 0.0]]))
    (u0, v0), (u1, v1) = np.rint(cam.project(under)).astype(int)
    lit = renderer.render(scene, cam, T_world_cam).colour.mean(axis=2)
    shaded = renderer.render(scene, cam, T_world_cam, shadows=True).colour.mean(axis=2)
    assert shaded[v1, u1] == pytest.approx(lit[v1, u1], abs=0.02)  # open floor: unchanged
    assert shaded[v0, u0] < 0.5 * lit[v0, u0]  # under the cube: in its shadow


def test_textures_of_any_width_are_drawn_unskewed(renderer):
    """A 101 x 37 px texture (rows not a multiple of 4 bytes in RGB), black on its left
    half and white on its right, on a quad filling the view: the image is black on the
    left and white on the right on every row, the same on every render."""
    from data_synth.render import Look

    tex = np.zeros((37, 101, 3), np.uint8)
    tex[:, 51:] = 255
    mesh, uv = quad(400.0, 300.0)
    part = Part("card", mesh, "label", uv)
    T_world_card = se3.make_T(se3.Rx(np.pi), [0.0, 0.0, 1000.0])  # faces a camera at 0
    scene = SceneSpec(
        [Placed(part, T_world_card, Look((1.0, 1.0, 1.0), texture=tex))], [], ambient=1.0
    )
    cam = Camera(80, 60, np.array([[150.0, 0, 39.5], [0, 150.0, 29.5], [0, 0, 1]]), np.zeros(5))
    a = renderer.render(scene, cam, np.eye(4), flat=True).colour[..., 0]
    b = renderer.render(scene, cam, np.eye(4), flat=True).colour[..., 0]
    np.testing.assert_array_equal(a, b)
    # 400 x 300 mm at 1 m: u = 39.5 +- 30 px, v = 29.5 +- 22.5 px; the halves meet at
    # u = 39.5. Inside the card, away from its edges:
    assert np.all(a[10:50, 13:35] < 0.05) and np.all(a[10:50, 44:66] > 0.95)


def test_opengl_context_key_is_stable(renderer, guidance, cell, catalogue):
    """PyOpenGL's per-context storage must find its entry again (under OSMesa the raw
    context is a new pointer object on every call): one entry, however many frames."""
    from OpenGL import contextdata

    product = catalogue.get("compact-700")
    scene = top_face_mask_scene(product, unit_pose(cell, product, [0.0, 0.0], 10.0))
    renderer.render(scene, guidance, cell.T_base_eth, flat=True)
    before = len(contextdata.storedPointers)  # one per context this process has made
    for _ in range(3):
        renderer.render(scene, guidance, cell.T_base_eth, flat=True)
    assert contextdata.getContext() == contextdata.getContext()
    assert len(contextdata.storedPointers) == before


def test_a_window_renders_what_the_full_image_holds_there(cell, catalogue, guidance, renderer):
    """Windows around the four labelled corners of a unit towards the image's corner
    (where the lens bends most), one reaching past the image: each is the crop of the
    full render: colour to 2e-3, depth but for a silhouette pixel or so."""
    product = catalogue.get("large-955")
    T_base_object = unit_pose(cell, product, _placement(cell, product, 1), YAWS_DEG[1])
    scene = top_face_mask_scene(product, T_base_object)
    full = renderer.render(scene, guidance, cell.T_base_eth, flat=True)
    T_eth_object = se3.compose(se3.invert(cell.T_base_eth), T_base_object)
    labels = corner_labels(guidance, T_eth_object, product, None)
    windows = [(int(u) - 20, int(v) - 16, 41, 33) for u, v in labels.uv_px]
    windows.append((guidance.width_px - 30, guidance.height_px - 25, 40, 30))  # past it
    for i, (u0, v0, w, h) in enumerate(windows):
        view = renderer.render(scene, guidance, cell.T_base_eth, flat=True, window=(u0, v0, w, h))
        assert view.colour.shape == (h, w, 3)
        cols = slice(max(u0, 0), min(u0 + w, guidance.width_px))
        rows = slice(max(v0, 0), min(v0 + h, guidance.height_px))
        inside = (slice(rows.start - v0, rows.stop - v0), slice(cols.start - u0, cols.stop - u0))
        crop = full.colour[rows, cols]
        if i < 4:
            assert crop.max() > 0.9 and crop.min() < 0.1, "a corner's window holds edges"
        np.testing.assert_allclose(view.colour[inside], crop, atol=2e-3)
        # Depth is not antialiased: a silhouette pixel may round the other way in the
        # shifted projection (float32 on the GPU's side).
        same_depth = np.isclose(view.depth_mm[inside], full.depth_mm[rows, cols], atol=0.05)
        assert same_depth.mean() > 0.995, f"window {u0, v0}: {np.sum(~same_depth)} pixels differ"


def test_a_window_of_the_pinhole_grid_is_a_whole_pixel_shift(guidance):
    lens = LensMap(guidance)
    sub = lens.window(100, 50, 30, 20)
    shift = lens.K_pinhole[:2, 2] - sub.K_pinhole[:2, 2]
    np.testing.assert_array_equal(shift, np.round(shift))
    np.testing.assert_allclose(sub.map_x + shift[0], lens.map_x[50:70, 100:130], atol=1e-3)
    np.testing.assert_allclose(sub.map_y + shift[1], lens.map_y[50:70, 100:130], atol=1e-3)
    assert LensMap(guidance).window(100, 50, 30, 20, at_least=(90, 80)).size_pinhole == (90, 80)
    with pytest.raises(ValueError, match="positive size"):
        lens.window(0, 0, 0, 10)


def test_clearance_is_the_distance_to_the_nearest_occluder_pixel():
    """A hand-built depth map: the plate at 1000 mm, something at 600 mm in columns
    15-20 of rows 18-30, the belt (farther) elsewhere."""
    from data_synth.scene import CLEARANCE_RADIUS_PX, _clearance_px

    depth = np.full((60, 80), 1200.0)
    depth[18:31, 15:21] = 600.0
    assert _clearance_px(depth, np.array([10.3, 20.0]), 995.0) == pytest.approx(4.7)
    # Diagonal: from (12, 14) to the block's corner pixel (15, 18).
    assert _clearance_px(depth, np.array([12.0, 14.0]), 995.0) == pytest.approx(5.0)
    assert _clearance_px(depth, np.array([16.0, 25.0]), 995.0) == 0.0
    far = np.array([15.0 - CLEARANCE_RADIUS_PX - 1.0, 25.0])
    assert _clearance_px(depth, far, 995.0) == np.inf
    # Nearer than the corner by less than the tolerance: not over it.
    assert _clearance_px(depth, np.array([10.3, 20.0]), 550.0) == np.inf
