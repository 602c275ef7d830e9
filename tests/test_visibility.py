"""Fitting a network's visibility head (train/visibility.py) on hand-made features."""

import json

import cv2
import numpy as np
import pytest
import torch

from inference.decode import SEEN
from models.corner_net import fast_net
from train.visibility import (
    VisibilityError,
    false_hidden_threshold,
    fit_logistic,
    fit_weights,
    hidden_logits,
    operating_threshold,
    reached,
    roc_area,
    with_head,
    write_checkpoint,
)


def _features(n=2000, seed=0, noise=True):
    """Features (n, 3) in units far from standard (x0 = 5 + 10 z0, x1 = 0.1 z1, x2 = z2
    for z standard normal), and hidden drawn from the logistic model whose logit is
    2 z0 + z1 - 0.3 = 0.2 x0 + 10 x1 - 1.3 (noise=False: hidden where that is > 0)."""
    rng = np.random.default_rng(seed)
    z = rng.standard_normal((n, 3))
    X = z * [10.0, 0.1, 1.0] + [5.0, 0.0, 0.0]
    logit = 2 * z[:, 0] + z[:, 1] - 0.3
    if noise:
        logit = logit + rng.logistic(size=n)
    return X, logit > 0


def test_fit_logistic_recovers_the_model_in_the_features_own_units():
    X, hidden = _features(40000)
    w, b = fit_logistic(X, hidden, l2=0.0)
    # Each weight within 5 % of its feature's scale (x0: 0.2, x1: 10, x2: 1).
    assert np.all(np.abs(w - [0.2, 10.0, 0.0]) < 0.05 * np.array([0.2, 10.0, 1.0]))
    # The hidden class weighed by visible / hidden adds the log of that to the intercept.
    balance = np.mean(~hidden) / np.mean(hidden)
    assert b == pytest.approx(-1.3 + np.log(balance), abs=0.06)


def test_a_feature_that_hardly_varies_gets_no_outsized_weight():
    # x1 varies by 0.001 at the fit's corners and follows the label as closely as x0 does;
    # scaled to unit variance on its own it would take a weight 1000 times x0's.
    rng = np.random.default_rng(2)
    hidden = rng.random(4000) < 0.2
    signal = np.where(hidden, 1.0, -1.0)
    X = np.stack(
        [signal + rng.standard_normal(4000), 0.001 * (signal + rng.standard_normal(4000))], 1
    )
    w, _ = fit_logistic(X, hidden)
    assert abs(w[1]) < abs(w[0])


def test_fit_logistic_needs_both_kinds():
    X, _ = _features(50)
    with pytest.raises(VisibilityError, match="both kinds"):
        fit_logistic(X, np.zeros(50, bool))


def test_roc_area_by_hand():
    # Positives 0.9, 0.5 over negatives 0.1, 0.5: 1 + 1 + 1 + one tie (half) of 4 pairs.
    z, y = [0.9, 0.1, 0.5, 0.5], [True, False, True, False]
    assert roc_area(z, y) == pytest.approx(3.5 / 4)
    assert roc_area([0.0, 1.0], [False, True]) == 1.0
    with pytest.raises(VisibilityError):
        roc_area([0.3], [True])


def test_the_operating_threshold_calls_the_asked_share_hidden():
    z = np.arange(10.0)
    t = operating_threshold(z, 0.9)
    assert np.mean(z >= t) == pytest.approx(0.9)
    with pytest.raises(VisibilityError, match="no hidden"):
        operating_threshold(np.array([]), 0.9)


def test_the_operating_point_is_recorded_as_it_came_out_not_as_asked():
    # Three hidden corners, 0.9 asked: their 0.1 quantile is 0.2, over which 2 of 3 lie.
    z_hidden = np.array([0.0, 1.0, 2.0])
    t = operating_threshold(z_hidden, 0.9)
    assert t == pytest.approx(0.2)
    got = reached(z_hidden, np.array([-1.0, 0.5, 3.0, -2.0]), t)
    assert got == {"recall": pytest.approx(2 / 3), "visible_called_hidden": pytest.approx(0.5)}


def test_the_false_hidden_threshold_calls_at_most_the_asked_share_of_visible_ones():
    z = np.arange(10.0)
    t = false_hidden_threshold(z, 0.25)  # 2.5 of 10: the two highest, 8 and 9
    assert np.mean(z >= t) == pytest.approx(0.2) and 7.0 < t <= 8.0
    t = false_hidden_threshold(z[::-1], 0.3)  # order does not matter: 7, 8 and 9
    assert np.mean(z >= t) == pytest.approx(0.3) and 6.0 < t <= 7.0
    # Three tied at the top: two of four may be called hidden, but not two of the three.
    tied = np.array([5.0, 1.0, 5.0, 5.0])
    assert np.mean(tied >= false_hidden_threshold(tied, 0.5)) == 0.0
    assert np.mean(tied >= false_hidden_threshold(tied, 0.75)) == 0.75
    with pytest.raises(VisibilityError, match="no visible"):
        false_hidden_threshold(np.array([]), 0.1)


def test_per_corner_weights_fit_each_corner_on_its_own():
    X, hidden = _features(4000, noise=False)
    X = (X - [5.0, 0.0, 0.0]) / [10.0, 0.1, 1.0]  # features of one scale, as a layer's
    corner = np.arange(4000) % 4
    flip = corner == 2  # corner BR's rule is the other way round
    hidden = np.where(flip, ~hidden, hidden)
    W, b = fit_weights(X, hidden, corner, shared=False)
    z = hidden_logits(W, b, X, corner)
    assert np.mean((z > 0) == hidden) > 0.98
    assert W[2] @ W[0] < 0
    Ws, bs = fit_weights(X, hidden, corner, shared=True)
    assert (Ws == Ws[0]).all() and (bs == bs[0]).all()
    assert roc_area(hidden_logits(Ws, bs, X, corner), hidden) < roc_area(z, hidden)


def test_the_head_gives_the_fitted_rule_with_its_operating_point_at_seen():
    torch.manual_seed(0)
    model = fast_net(8).eval()
    rng = np.random.default_rng(1)
    W, b = rng.standard_normal((4, 8)), rng.standard_normal(4)
    out = with_head(model, "fast", 8, W, b, threshold=0.7)
    x = torch.rand(1, 1, 64, 96)
    with torch.no_grad():
        f = model.forward_features(x)[0].numpy()  # (8, 16, 24)
        got, ref = out(x), model(x)
    z = np.einsum("kc,chw->khw", W, f) + b[:, None, None]  # the hidden logits
    np.testing.assert_allclose(got["visibility"][0], 1 / (1 + np.exp(z - 0.7)), atol=1e-5)
    called = got["visibility"][0].numpy() < SEEN
    np.testing.assert_array_equal(called, z > 0.7)
    np.testing.assert_array_equal(got["heatmaps"], ref["heatmaps"])  # the rest unchanged
    np.testing.assert_array_equal(got["offsets"], ref["offsets"])
    # A network of two stacks keeps both.
    two = fast_net(8, stacks=2).eval()
    assert len(with_head(two, "fast", 8, W, b, threshold=0.7).stacks) == 1
    # And one with attention at the bottleneck keeps it.
    seeing = fast_net(8, context=True).eval()
    assert with_head(seeing, "fast", 8, W, b, threshold=0.7).hourglass.context is not None


def test_the_command_line_turns_faults_into_one_line(tmp_path, capsys):
    from train.visibility import main

    base = ["--fit", str(tmp_path), "--calibrate", str(tmp_path), "--out", str(tmp_path / "o.pt")]
    assert main(["--checkpoint", str(tmp_path / "none.pt"), *base]) == 2
    assert main(["--checkpoint", str(tmp_path / "none.pt"), "--recall", "1.5", *base]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[0].startswith("visibility: no checkpoint file") and "recall" in err[1]
    assert main(["--checkpoint", "x.pt", "--visible-called-hidden", "0", *base]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["visibility: visible_called_hidden must lie in (0, 1), got 0.0"]
    with pytest.raises(SystemExit):  # one operating point or the other
        main(["--checkpoint", "x.pt", "--recall", "0.9", "--visible-called-hidden", "0.05", *base])
    assert "not allowed with argument" in capsys.readouterr().err
    assert not (tmp_path / "o.pt").exists()


def test_an_image_the_pipeline_cannot_take_is_named(tmp_path):
    from inference.locator import Locator
    from mixline.cell import Cell
    from mixline.config import load_catalogue
    from train.visibility import gather

    catalogue = load_catalogue()
    cv2.imwrite(str(tmp_path / "small.png"), np.zeros((10, 10), np.uint8))
    unit = {"T_eth_object": np.eye(4).tolist(), "keypoints": [0.0] * 12}
    coco = {
        "images": [{"id": 1, "file_name": "small.png"}],
        "annotations": [{"image_id": 1, "product": catalogue.products[0].name, **unit}],
    }
    (tmp_path / "annotations.json").write_text(json.dumps(coco))
    never = Locator(Cell.load(), network=None)  # refused before the network would run
    with pytest.raises(VisibilityError, match=r"small\.png: a 10 x 10 image is too small"):
        gather(never, None, [tmp_path], catalogue, "features")


def test_the_fitted_checkpoint_keeps_its_source_and_loads_with_the_head(tmp_path):
    from models.checkpoint import load_checkpoint

    torch.manual_seed(0)
    model = fast_net(8)
    config = {"model": {"name": "fast", "width": 8}, "target": {"sigma_cells": 1.0}}
    torch.save({"model": model.state_dict(), "config": config, "epoch": 7}, tmp_path / "s.pt")
    head = with_head(model, "fast", 8, np.ones((4, 8)), np.zeros(4), threshold=0.0)
    out = tmp_path / "a" / "b" / "c.pt"  # folders that do not exist yet
    write_checkpoint(tmp_path / "s.pt", head, {"recall": 0.9}, out)
    loaded, got_config = load_checkpoint(out)
    assert loaded.visibility is not None and got_config == config
    saved = torch.load(out, weights_only=True)
    assert saved["epoch"] == 7 and saved["visibility"]["recall"] == 0.9
    assert saved["visibility"]["checkpoint"] == str(tmp_path / "s.pt")
