"""The label check (inference.label_check): the right design, another, or none."""

import cv2
import numpy as np
import pytest

from data_synth import textures
from inference.label_check import check_label

DESIGNS = {name: textures.label(np.random.default_rng(seed)) for seed, name in enumerate("abc")}
#: Where the label lies in a 640 x 480 image: a little turned, as a view off its preset.
CORNERS = np.array([[150.0, 120.0], [470.0, 132.0], [462.0, 345.0], [143.0, 333.0]])


def _image(design, shift=(0, 0)):
    """A grey face with ``design`` on it at CORNERS (shifted), or bare (None)."""
    face = np.full((480, 640, 3), 0.55, np.float32)
    if design is None:
        return face
    th, tw = design.shape[:2]
    src = np.array([[0, 0], [tw, 0], [tw, th], [0, th]], np.float32) - 0.5
    H = cv2.getPerspectiveTransform(src, (CORNERS + shift).astype(np.float32))
    warped = cv2.warpPerspective(design.astype(np.float32) / 255, H, (640, 480))
    mask = cv2.warpPerspective(np.ones((th, tw), np.float32), H, (640, 480))[..., None]
    return face * (1 - mask) + warped * mask


@pytest.mark.parametrize(
    "on_unit, verdict", [("a", "present"), ("b", "wrong"), ("c", "wrong"), (None, "missing")]
)
def test_the_label_is_told_right_wrong_or_missing(on_unit, verdict):
    # Seen 6 px off where it should be (the cell's error): the search finds it.
    image = _image(DESIGNS[on_unit] if on_unit else None, shift=(6, -4))
    found = check_label(image, CORNERS, DESIGNS, expected="a")
    assert found.verdict == verdict, found.scores
    if on_unit:
        assert found.best == on_unit and found.scores[on_unit] > 0.9


def test_an_unknown_design_or_a_label_off_the_image_is_an_error():
    with pytest.raises(ValueError, match="no label design"):
        check_label(_image(None), CORNERS, DESIGNS, expected="z")
    with pytest.raises(ValueError, match="not inside the image"):
        check_label(_image(None), CORNERS + np.array([300.0, 0.0]), DESIGNS, expected="a")
