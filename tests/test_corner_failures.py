"""benchmarks/corner_failures.py's tally: which corners fail, and in which fifth of the
image's rows, counted from hand-made errors."""

import importlib.util
from pathlib import Path

import numpy as np

PATH = Path(__file__).resolve().parent.parent / "benchmarks" / "corner_failures.py"
spec = importlib.util.spec_from_file_location("corner_failures", PATH)
corner_failures = importlib.util.module_from_spec(spec)
spec.loader.exec_module(corner_failures)

NAN, INF = np.nan, np.inf
# Image 0: TL within, TR 3 % off, BR not scored, BL missed. Image 1: TL 5 % off, TR and
# BR within, BL exactly at T (fails: AP needs d / ref < T). Image 2: nothing scored.
ERRORS = np.array([[0.001, 0.03, NAN, INF], [0.05, 0.0, 0.019, 0.02], [NAN] * 4])
# Rows of an image 100 high: fifths 0-19, 20-39, 40-59, 60-79, 80-99.
V_PX = np.array([[10, 50, 90, 99], [0, 99, 60, 45], [5, 5, 5, 5]], float)


def test_counts_each_corner_scored_and_failing():
    table = corner_failures.failure_table(ERRORS, V_PX, 100, 0.02)
    assert table["corners"] == {"TL": [2, 1], "TR": [2, 1], "BR": [1, 0], "BL": [2, 2]}


def test_counts_each_fifth_of_the_rows():
    bands = corner_failures.failure_table(ERRORS, V_PX, 100, 0.02)["bands"]
    empty = [0, 0]
    assert bands["TL"] == [[2, 1], empty, empty, empty, empty]
    assert bands["TR"] == [empty, empty, [1, 1], empty, [1, 0]]
    assert bands["BR"] == [empty, empty, empty, [1, 0], empty]
    assert bands["BL"] == [empty, empty, [1, 1], empty, [1, 1]]


def test_a_row_at_the_bottom_edge_is_in_the_last_fifth():
    errors = np.array([[0.03, NAN, NAN, NAN]])
    bands = corner_failures.failure_table(errors, np.array([[100.0, 0, 0, 0]]), 100, 0.02)
    assert bands["bands"]["TL"][-1] == [1, 1]


def test_tables_add_up_and_the_empty_one_is_neutral():
    one = corner_failures.failure_table(ERRORS, V_PX, 100, 0.02)
    assert corner_failures.add_tables({}, one) == one
    two = corner_failures.add_tables(one, one)
    assert two["corners"]["BL"] == [4, 4]
    assert two["bands"]["TR"][2] == [2, 2]
