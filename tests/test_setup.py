"""The set-up gives a working headless renderer: OSMesa + PyOpenGL 3.1.10 + pyrender."""

import numpy as np
import pytest

from data_synth.gl import import_pyrender


def test_osmesa_renders_a_box_at_its_known_depth():
    pyrender = import_pyrender()
    trimesh = pytest.importorskip("trimesh")
    scene = pyrender.Scene(bg_color=[0, 0, 0, 0], ambient_light=[1.0, 1.0, 1.0])
    box = trimesh.creation.box(extents=[200.0, 200.0, 200.0])  # mm, centred at the origin
    material = pyrender.MetallicRoughnessMaterial(baseColorFactor=[1.0, 1.0, 1.0, 1.0])
    # pyrender's camera looks down its -z: the box's near face is at 1000 - 100 mm.
    scene.add(pyrender.Mesh.from_trimesh(box, material=material), pose=np.eye(4))
    cam_pose = np.eye(4)
    cam_pose[2, 3] = 1000.0
    scene.add(
        pyrender.IntrinsicsCamera(fx=100, fy=100, cx=31.5, cy=23.5, znear=10, zfar=5000),
        pose=cam_pose,
    )
    scene.add(pyrender.DirectionalLight(intensity=3.0), pose=cam_pose)
    renderer = pyrender.OffscreenRenderer(64, 48)
    try:
        # Shadow maps need the scene's bounds, which pyrender computes with np.infty.
        colour, depth = renderer.render(scene, flags=pyrender.RenderFlags.SHADOWS_DIRECTIONAL)
    finally:
        renderer.delete()
    assert depth[24, 32] == pytest.approx(900.0, rel=1e-3)
    assert depth[0, 0] == 0.0  # background
    # 200 mm at 900 mm with fx = 100 px spans 22 px: the box covers about 22 x 22 pixels.
    assert 400 <= np.count_nonzero(depth) <= 560
    assert colour[24, 32].mean() > 100 and colour[0, 0].max() == 0
