"""Augmentation keeps images and labels together and never renames a corner."""

import numpy as np
import torch

from train.augment import augment, hflip, transform_keypoints
from train.config import AugmentConfig

KP = torch.tensor([[[30.0, 20.0, 2], [100.0, 25.0, 2], [95.0, 70.0, 2], [35.0, 75.0, 2]]])


def _dot(k, h=96, w=128):
    """A dark image with one 3 x 3 bright square on corner k of KP."""
    img = torch.zeros(1, 1, h, w)
    u, v = int(KP[0, k, 0]), int(KP[0, k, 1])
    img[0, 0, v - 1 : v + 2, u - 1 : u + 2] = 1.0
    return img


def _centroid(img):
    w = img[0, 0].numpy()
    v, u = np.mgrid[0 : w.shape[0], 0 : w.shape[1]]
    return np.array([(w * u).sum(), (w * v).sum()]) / w.sum()


def _signed_area(q):
    """Shoelace area of a polygon (N, 2): its sign is the corners' turning direction."""
    x, y = q[:, 0], q[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


CHECKED = []


def _inside(uv, h=96, w=128, margin=4):
    """The dot around uv lies wholly inside the image (rotated and scaled up to 1.1)."""
    return margin <= uv[0] <= w - 1 - margin and margin <= uv[1] <= h - 1 - margin


def _check(p, seed):
    """Each corner's dot, augmented with the same draw, lands on that corner's new label
    (where the dot stays wholly inside; CHECKED counts the comparisons made)."""
    for k in range(4):
        out, kp2 = augment(_dot(k), KP, p, torch.Generator().manual_seed(seed))
        if kp2[0, k, 2] == 2 and _inside(kp2[0, k, :2].numpy()):
            np.testing.assert_allclose(_centroid(out), kp2[0, k, :2].numpy(), atol=0.05)
            CHECKED.append(k)
    return kp2


def _geometry_only(**geometry) -> AugmentConfig:
    """No photometric change (the dots stay measurable), the given geometry."""
    photometric = {"brightness": 0.0, "contrast": [1, 1], "noise_std": 0.0, "blur_sigma_px": [0, 0]}
    return AugmentConfig(**photometric, **geometry)


def test_geometric_augmentation_moves_labels_with_the_image():
    p = _geometry_only(rotation_deg=40.0, scale=[0.9, 1.1], shift_frac=0.03)
    CHECKED.clear()
    for seed in range(5):
        _check(p, seed)
    assert len(CHECKED) >= 15  # of 20: the test looked


def test_no_default_augmentation_renames_a_corner():
    """Under the default augmentation's geometry, corner k's label follows corner k's
    dot, and the corners keep their cyclic order TL -> TR -> BR -> BL (the signed area
    keeps its sign): rotations turn the unit, nothing mirrors it."""
    p = _geometry_only()
    assert not p.flip
    sign = np.sign(_signed_area(KP[0, :, :2].numpy()))
    CHECKED.clear()
    areas = 0
    for seed in range(10):
        kp2 = _check(p, seed)
        if np.all(kp2[0, :, 2].numpy() == 2):
            assert np.sign(_signed_area(kp2[0, :, :2].numpy())) == sign
            areas += 1
    assert len(CHECKED) >= 20 and areas >= 5


def test_flip_through_augment_keeps_labels_on_the_mirrored_corners():
    """With flip on, some draws mirror: the dot of physical corner TR then carries the
    name TL (FLIP_ORDER), and still lands on its label."""
    p = _geometry_only(rotation_deg=0.0, scale=[1, 1], shift_frac=0.0, flip=True)
    mirrored = 0
    for seed in range(8):
        out, kp2 = augment(_dot(1), KP, p, torch.Generator().manual_seed(seed))
        flipped = not torch.equal(kp2, KP)
        k = 0 if flipped else 1  # where the TR dot's label went
        np.testing.assert_allclose(_centroid(out), kp2[0, k, :2].numpy(), atol=1e-5)
        if flipped:
            assert kp2[0, 0, 0] == (128 - 1) - KP[0, 1, 0]
            assert np.sign(_signed_area(kp2[0, :, :2].numpy())) == np.sign(
                _signed_area(KP[0, :, :2].numpy())
            )  # the mirrored names keep the turning order of a (mirrored) unit
        mirrored += flipped
    assert 0 < mirrored < 8


def test_flip_mirrors_and_swaps_left_and_right_names():
    img = _dot(1)  # the TR dot
    out, kp2 = hflip(img, KP)
    w = img.shape[-1]
    # The new TL is the old TR mirrored, and so on.
    assert kp2[0, 0, 0] == (w - 1) - KP[0, 1, 0] and kp2[0, 0, 1] == KP[0, 1, 1]
    assert kp2[0, 3, 0] == (w - 1) - KP[0, 2, 0]
    np.testing.assert_allclose(_centroid(out), kp2[0, 0, :2].numpy(), atol=1e-6)


def test_a_corner_moved_out_of_the_image_is_no_longer_visible():
    # A shift of 40 px left: TL and BL (u 30 and 35) leave the 128 px wide image, as
    # coordinates (0, 0) and visibility 0; TR stays seen, BR stays hidden (1).
    kp = KP.clone()
    kp[0, 2, 2] = 1
    shift = torch.tensor([[[1.0, 0.0, -40.0], [0.0, 1.0, 0.0]]], dtype=torch.float64)
    out = transform_keypoints(kp, shift, width=128, height=96)
    assert out[0, :, 2].tolist() == [0, 2, 1, 0]
    assert out[0, 0, :2].tolist() == [0, 0] and out[0, 3, :2].tolist() == [0, 0]
    assert out[0, 1, :2].tolist() == [60.0, 25.0] and out[0, 2, :2].tolist() == [55.0, 70.0]
