"""benchmarks/ensemble_eval.py: two networks' outputs merged as views are, and each
network run once per view however many results are read from it."""

import importlib.util
from pathlib import Path

import numpy as np
import torch

PATH = Path(__file__).resolve().parent.parent / "benchmarks" / "ensemble_eval.py"
spec = importlib.util.spec_from_file_location("ensemble_eval", PATH)
ensemble_eval = importlib.util.module_from_spec(spec)
spec.loader.exec_module(ensemble_eval)


def outputs(heat, offsets, visibility=None):
    t = torch.tensor
    vis = None if visibility is None else t(visibility)
    return {"heatmaps": t(heat), "offsets": t(offsets), "visibility": vis, "stride": 4}


def test_merge_takes_the_largest_heat_and_the_mean_offset():
    a = outputs([[[[0.2, 0.9]]]], [[[[1.0, -2.0]], [[0.0, 4.0]]]], [[[[0.1, 0.3]]]])
    b = outputs([[[[0.5, 0.1]]]], [[[[3.0, 0.0]], [[-1.0, 2.0]]]], [[[[0.5, 0.7]]]])
    merged = ensemble_eval.merge([a, b])
    assert torch.allclose(merged["heatmaps"], torch.tensor([[[[0.5, 0.9]]]]))
    assert torch.allclose(merged["offsets"], torch.tensor([[[[2.0, -1.0]], [[-0.5, 3.0]]]]))
    assert torch.allclose(merged["visibility"], torch.tensor([[[[0.3, 0.5]]]]))
    assert merged["stride"] == 4


def test_merge_has_no_visibility_unless_every_network_has_one():
    a = outputs([[[[0.2]]]], [[[[0.0]], [[0.0]]]], [[[[0.4]]]])
    b = outputs([[[[0.3]]]], [[[[0.0]], [[0.0]]]])
    assert ensemble_eval.merge([a, b])["visibility"] is None


class Counting:
    """A stand-in network: heat from the image's mean over 4 x 4 cells, scaled; counts
    its runs."""

    def __init__(self, scale: float) -> None:
        self.scale, self.runs, self.sigma_cells = scale, 0, 1.0

    def eval(self):
        return self

    def __call__(self, images):
        self.runs += 1
        x = torch.as_tensor(images)
        cells = torch.nn.functional.avg_pool2d(x, 4) * self.scale
        return {
            "heatmaps": cells.repeat(1, 4, 1, 1),
            "offsets": torch.zeros(x.shape[0], 8, *cells.shape[2:]),
            "visibility": None,
            "stride": 4,
        }


def test_each_network_runs_once_per_view_for_all_three_readings():
    nets = [Counting(0.5), Counting(2.0)]
    shared = ensemble_eval.Shared(nets)
    image = np.random.default_rng(0).random((1, 1, 16, 16), dtype=np.float32)
    first, second, pair = (ensemble_eval.Reading(shared, w)(image) for w in (0, 1, None))
    assert [n.runs for n in nets] == [4, 4]
    # Quarter turns of a cell mean turned back are the cell mean: each view agrees.
    cells = torch.nn.functional.avg_pool2d(torch.as_tensor(image), 4)
    assert torch.allclose(first["heatmaps"][:, 0:1], 0.5 * cells)
    assert torch.allclose(second["heatmaps"][:, 0:1], 2.0 * cells)
    assert torch.allclose(pair["heatmaps"], second["heatmaps"])
