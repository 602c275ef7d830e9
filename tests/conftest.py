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


@pytest.fixture(scope="session")
def renderer():
    """One headless OpenGL renderer for every rendering test (contexts are costly)."""
    from data_synth.render import Renderer

    with Renderer() as r:
        yield r


@pytest.fixture(scope="session")
def guidance(cell):
    """The guidance camera at the synthetic images' working resolution (648 x 486)."""
    from mixline.camera import scaled_camera

    return scaled_camera(cell.guidance, 0.25)
