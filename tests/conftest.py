"""Shared fixtures: the bundled cell and catalogue, loaded once."""

from __future__ import annotations

import pytest

from mixline.cell import Cell
from mixline.config import load_catalogue


@pytest.fixture(scope="session")
def cell() -> Cell:
    return Cell.load()


@pytest.fixture(scope="session")
def catalogue():
    return load_catalogue()
