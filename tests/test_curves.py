"""The training curves' accuracy axis: 0 to 1 for a run from scratch, zoomed for a fine-tune."""

import numpy as np
import pytest

from train.curves import accuracy_floor


@pytest.mark.parametrize(
    ("values", "floor"),
    [
        ([0.9349, 0.9868, 0.962], 0.90),  # a fine-tune: its lowest, 0.9349, rounds down to 0.90
        ([0.95, 0.99], 0.95),  # a value on the step is its own floor
        ([0.02, 0.81, 0.95], 0.0),  # from scratch: the whole axis
        ([0.999, 1.0], 0.95),  # never the top itself: the panel keeps a band of 0.05
        ([np.nan, np.nan], 0.0),  # no validation yet
    ],
)
def test_accuracy_floor_is_the_lowest_value_rounded_down_to_a_twentieth(values, floor):
    series = {"a": np.array(values, float), "b": np.array([np.nan] * len(values))}
    assert accuracy_floor(series) == pytest.approx(floor)


def test_accuracy_floor_takes_the_lowest_of_all_series():
    series = {"PCKm": np.array([0.99, 0.98]), "AP": np.array([0.93, 0.96])}
    assert accuracy_floor(series) == pytest.approx(0.90)
