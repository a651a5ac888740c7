"""Every built-in sensor loads and renders at its own resolution, and looks like its family in simple ways."""
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from tacsim.sensors import list_sensors, load_sensor


def dent(sensor, depth=0.4, radius=2.0):
    Y, X = torch.meshgrid(sensor.grid.y, sensor.grid.x, indexing="ij")
    uz = (depth * torch.clamp(1 - (X ** 2 + Y ** 2) / radius ** 2, min=0) ** 2).float()
    z = torch.zeros_like(uz)
    return SimpleNamespace(uz=uz, ux=z, uy=z)


@pytest.mark.parametrize("name", list_sensors())
def test_builtin_loads_and_renders(name):
    s = load_sensor(name)
    H, W = s.spec["camera"]["resolution"]
    assert s.image_size == (H, W)
    assert s.grid.surface_z.shape == (s.grid.ny, s.grid.nx) and s.grid.ny * s.grid.nx <= 240 * 330
    img = s.render(dent(s), np.random.default_rng(0))
    assert img.shape == (H, W, 3) and img.dtype == np.uint8
    bg = s.background()
    cy, cx = H // 2, W // 2
    centre = np.abs(img[cy - 15:cy + 16, cx - 15:cx + 16].astype(int) - bg[cy - 15:cy + 16, cx - 15:cx + 16])
    assert centre.mean() > 2  # the dent shows
    assert 10 < bg.mean() < 245  # neither black nor blown out
    assert s.geometry in ("flat", "dome", "finger") and s.markers == (s.spec["markers"] is not None)


@pytest.mark.parametrize("name", ["densetact", "gs_360"])
def test_domes_look_round(name):
    s = load_sensor(name)
    bg = s.background().astype(int)
    H, W = s.image_size
    assert bg[:3, :3].max() < 20 and bg[-3:, -3:].max() < 20  # housing in the corners
    assert bg[H // 2 - 5:H // 2 + 5, W // 2 - 5:W // 2 + 5].mean() > 60
    valid = s.view.valid
    rows = np.nonzero(valid.any(axis=1))[0]
    cols = np.nonzero(valid.any(axis=0))[0]
    # the visible gel is a disk: as tall as it is wide, and filling about pi/4 of its bounding box
    assert abs((rows[-1] - rows[0]) - (cols[-1] - cols[0])) <= 3
    assert abs(s.view.coverage.sum() / ((rows[-1] - rows[0] + 1) * (cols[-1] - cols[0] + 1)) - np.pi / 4) < 0.04


@pytest.mark.parametrize("name", ["svelte", "densetact", "gs_360"])
def test_gel_outline_is_antialiased(name):
    """A curved gel's outline is no 1-px staircase: each outline pixel shows the gel in proportion to the part of it
    that sees the gel (16 rays), the housing in the rest."""
    s = load_sensor(name)
    cov = s.view.coverage
    bg = s.background().astype(float).mean(axis=2)
    housing = np.median(bg[cov == 0])
    part = np.argwhere((cov > 0.1) & (cov < 0.9))
    rows_spanned = np.ptp(np.nonzero(s.view.valid.any(axis=1))[0])
    assert len(part) > 0.5 * rows_spanned   # partial pixels all along the outline
    ratios = []
    for r, c in part:
        near = (slice(max(0, r - 2), r + 3), slice(max(0, c - 2), c + 3))
        inside = bg[near][cov[near] == 1]
        if len(inside) and abs(inside.mean() - housing) > 20:
            ratios.append((bg[r, c] - housing) / (inside.mean() - housing) - cov[r, c])
    assert len(ratios) > 0.3 * len(part) and abs(np.median(ratios)) < 0.15


def test_digit_lit_from_three_sides():
    s = load_sensor("digit")
    bg = s.background().astype(float)
    H, W = s.image_size
    left, right, bottom = bg[H // 2, 5], bg[H // 2, W - 6], bg[H - 6, W // 2]
    assert left.argmax() == 0 and right.argmax() == 2 and bottom.argmax() == 1  # red, blue, green


def test_marker_sensors_have_dark_dots():
    for name in ("mini", "gs_green", "densetact"):
        s = load_sensor(name)
        with_markers = s.background().astype(int)
        s.set_optics(s.optics.without_markers())
        plain = s.background().astype(int)
        darker = (plain - with_markers).max(axis=2) > 40
        assert 0.01 < darker[s.view.valid].mean() < 0.3, name
