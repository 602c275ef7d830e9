"""benchmarks/visibility_probe.py's two pieces: the features at a corner's cell, and the
probe fitted to them."""

import numpy as np

from benchmarks.visibility_probe import corner_features, fit_probe
from inference.locator import Found


def test_the_features_are_read_at_each_corners_output_cell():
    """Working pixels = (image pixels + 0.5) * r - 0.5; cell = floor(/ stride), clipped."""
    C, H, W = 2, 3, 5
    features = np.arange(C * H * W, dtype=float).reshape(C, H, W)
    # r 0.5, stride 4: image (17.5, 9.5) -> working (8.5, 4.5) -> cell (2, 1);
    # (1.5, 1.5) -> (0.5, 0.5) -> (0, 0); far out -> the last cell (4, 2).
    uv = np.array([[17.5, 9.5], [1.5, 1.5], [1000.0, 1000.0], [49.5, 17.5]])
    found = Found(uv, np.ones(4), None, 0.5, {}, None)
    got = corner_features(features, found, 4)
    # (49.5, 17.5) -> (24.5, 8.5) -> (6, 2), clipped to (4, 2).
    cells = [(2, 1), (0, 0), (4, 2), (4, 2)]  # (x, y)
    want = np.array([[features[c, y, x] for c in range(C)] for x, y in cells])
    np.testing.assert_array_equal(got, want)


def test_the_probe_ranks_the_hidden_class_above_the_visible():
    """Two clouds apart along the first feature, the hidden one rarer: every hidden
    point's logit above every visible one's, and the boundary between the clouds."""
    rng = np.random.default_rng(0)
    visible = rng.normal([0.0, 0.0], 0.3, (200, 2))
    hidden = rng.normal([3.0, 0.0], 0.3, (20, 2))
    probe = fit_probe(np.vstack([visible, hidden]), np.r_[np.zeros(200, bool), np.ones(20, bool)])
    assert probe(hidden).min() > probe(visible).max()
    assert probe(np.array([[0.0, 0.0]]))[0] < 0 < probe(np.array([[3.0, 0.0]]))[0]
