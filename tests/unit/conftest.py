"""Fixtures the unit tests share: the simulated camera's renderer and the colour table built from its beacons."""

from __future__ import annotations

import pytest

from sim_backend.render import Renderer, color_samples
from vision.color_lut import ColorTable, build_color_table


@pytest.fixture(scope="module")
def renderer() -> Renderer:
    """The default scene and camera (a module's tests may share it: rendering does not change it)."""
    return Renderer()


@pytest.fixture(scope="module")
def colors(renderer: Renderer) -> ColorTable:
    """The colour table calibrated on the renderer's beacons (``rhex-servo calibrate colors`` on sim frames)."""
    return build_color_table(color_samples(renderer))
