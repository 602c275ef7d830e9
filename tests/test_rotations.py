import numpy as np
import pytest
import torch

from inference.decode import decode
from inference.rotations import RotationEnsemble, turn_back_offsets
from models.grid import to_cells


class BlobFinder:
    """A stride-4 'network' that finds the one bright blob of its input: corner 0's
    heatmap peaks at the blob's centroid's cell, with the offset to the centroid, so it
    turns with the image. Its k-th call scores the blob scores[k] and gives it the
    visibility seen[k]."""

    stride = 4

    def __init__(self, scores, seen):
        self.scores, self.seen, self.calls = scores, seen, []

    def __call__(self, x):
        img = np.asarray(x)[0, 0]
        v, u = np.nonzero(img > 0.5 * img.max())
        w = img[v, u]
        xy = to_cells(np.array([(u * w).sum() / w.sum(), (v * w).sum() / w.sum()]), 4)
        cell = np.floor(xy + 0.5).astype(int)
        h4, w4 = img.shape[0] // 4, img.shape[1] // 4
        heat = np.full((1, 4, h4, w4), 0.01, np.float32)
        off = np.zeros((1, 8, h4, w4), np.float32)
        vis = np.ones((1, 4, h4, w4), np.float32)
        k = len(self.calls)
        heat[0, 0, cell[1], cell[0]] = self.scores[k]
        off[0, :2, cell[1], cell[0]] = xy - cell
        vis[0, 0, cell[1], cell[0]] = self.seen[k]
        self.calls.append(img.shape)
        return {"heatmaps": heat, "offsets": off, "visibility": vis, "stride": 4}


def _blob(centre_xy, hw=(64, 96)):
    v, u = np.mgrid[: hw[0], : hw[1]]
    d2 = (u - centre_xy[0]) ** 2 + (v - centre_xy[1]) ** 2
    return np.exp(-d2 / (2 * 2.0**2)).astype(np.float32)[None, None]


def test_offsets_turn_back_by_quarter_turns():
    off = torch.zeros(1, 8, 2, 3)
    off[0, 0], off[0, 1] = 0.3, -0.1  # corner 0: (0.3, -0.1) cells
    got = [turn_back_offsets(off, k)[0, :2, 0, 0].numpy() for k in range(5)]
    # (dx', dy') in a view turned once is (-dy', dx') in the image (the function's docstring)
    want = [[0.3, -0.1], [0.1, 0.3], [-0.3, 0.1], [-0.1, -0.3], [0.3, -0.1]]
    np.testing.assert_allclose(got, want, atol=1e-7)


@pytest.mark.parametrize("views", [2, 4])
def test_each_view_turned_back_finds_the_blob_where_the_image_has_it(views):
    image = _blob((37.3, 21.7))
    alone = decode(**_args(BlobFinder([0.9], [1.0])(image)))
    net = BlobFinder([0.5, 0.85, 0.6, 0.7][:views], [0.2, 0.4, 0.6, 0.8][:views])
    merged = RotationEnsemble(net, views)(image)
    peaks = decode(**_args(merged))
    np.testing.assert_allclose(peaks.uv_px[0, 0], alone.uv_px[0, 0], atol=1e-5)
    assert net.calls[1] == ((96, 64) if views == 4 else (64, 96))  # the turned view
    assert peaks.score[0, 0] == pytest.approx(max(net.scores))  # the best view's score
    assert peaks.seen[0, 0] == pytest.approx(np.mean(net.seen))
    assert merged["heatmaps"].shape == (1, 4, 16, 24)


def _args(out):
    return {
        "heatmaps": np.asarray(out["heatmaps"]),
        "offsets": np.asarray(out["offsets"]),
        "stride": out["stride"],
        "visibility": np.asarray(out["visibility"]),
    }


def test_a_corner_one_view_finds_is_found_and_one_view_is_the_network_itself():
    image = _blob((50.0, 30.0))
    one = RotationEnsemble(BlobFinder([0.7], [0.9]), 1)(image)
    assert decode(**_args(one)).found[0, 0] == np.False_
    four = RotationEnsemble(BlobFinder([0.7, 0.7, 0.81, 0.7], [0.9] * 4), 4)(image)
    assert decode(**_args(four)).found[0, 0] == np.True_


class Recorder:
    """A stride-4 'network' that keeps each image it is given; its heatmaps are the
    image's largest pixel in each 4 x 4 block (turning with it, and symmetric under no
    turn)."""

    stride = 4

    def __init__(self):
        self.images = []

    def __call__(self, x):
        img = np.asarray(x)[0, 0].copy()
        self.images.append(img)
        h, w = img.shape
        blocks = img.reshape(h // 4, 4, w // 4, 4).max(axis=(1, 3))
        heat = np.repeat(blocks[None, None], 4, axis=1)
        return {
            "heatmaps": heat,
            "offsets": np.zeros((1, 8, *heat.shape[2:]), np.float32),
            "stride": 4,
        }


@pytest.mark.parametrize(("views", "turns"), [(1, [0]), (2, [0, 2]), (4, [0, 1, 2, 3])])
def test_the_views_are_the_image_turned_by_the_documented_quarter_turns(views, turns):
    image = np.random.default_rng(3).random((1, 1, 64, 96), dtype=np.float32)
    net = Recorder()
    out = RotationEnsemble(net, views)(image)
    assert len(net.images) == len(turns)
    for got, k in zip(net.images, turns, strict=True):
        np.testing.assert_array_equal(got, np.rot90(image[0, 0], k))
    # Each view's heatmaps turned back are the image's own: their maximum is too.
    blocks = image[0, 0].reshape(16, 4, 24, 4).max(axis=(1, 3))
    np.testing.assert_array_equal(np.asarray(out["heatmaps"])[0, 0], blocks)


def test_an_ensemble_of_an_unknown_size_is_refused():
    with pytest.raises(ValueError, match="views must be one of"):
        RotationEnsemble(BlobFinder([], []), 3)


def test_one_turned_view_alone_is_the_network_on_the_turned_image_turned_back():
    image = _blob((61.2, 14.6))  # 64 x 96: the view turned once is 96 x 64
    net = BlobFinder([0.9], [0.3])
    one = RotationEnsemble(net, turns=(1,))(image)
    assert net.calls == [(96, 64)]
    peaks = decode(**_args(one))
    alone = decode(**_args(BlobFinder([0.9], [1.0])(image)))  # the unturned image
    np.testing.assert_allclose(peaks.uv_px[0, 0], alone.uv_px[0, 0], atol=1e-5)
    np.testing.assert_allclose(peaks.uv_px[0, 0], [61.2, 14.6], atol=0.1)  # the blob's centre
    assert peaks.seen[0, 0] == pytest.approx(0.3)


@pytest.mark.parametrize("turns", [(), (4,), (0, -1)])
def test_turns_outside_a_quarter_turn_are_refused(turns):
    with pytest.raises(ValueError, match="turns must be quarter turns"):
        RotationEnsemble(BlobFinder([], []), turns=turns)
