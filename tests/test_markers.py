"""Markers: soft, varied dots carried by the surface displacement that stay whole (one connected blob of about
their size) under the shear press of the issue, and a one-to-one marker field for any in-plane displacement."""
import numpy as np
import pytest
import torch
from scipy import ndimage

from tacsim.cli.press import probe_heightfield
from tacsim.mechanics.engine import press
from tacsim.sensors import load_sensor
from tacsim.sensors.markers import MAX_GRADIENT, marker_field, max_gradient


def blobs(sensor, res):
    """Connected marker blobs of a render: (areas in px, centroids [n, 2], nominal dot area in px), blobs touching
    the image border left out. Ink coverage = darkening against the same render without markers."""
    img = sensor.render(res, noise=False).astype(float).mean(axis=2)
    optics = sensor.optics
    sensor.set_optics(optics.without_markers())
    ref = sensor.render(res, noise=False).astype(float).mean(axis=2)
    sensor.set_optics(optics)
    cover = 1.0 - img / np.maximum(ref, 1.0)
    lab, n = ndimage.label(cover > 0.4)
    border = set(np.unique(np.concatenate([lab[0], lab[-1], lab[:, 0], lab[:, -1]]))) - {0}
    keep = [k for k in range(1, n + 1) if k not in border]
    areas = np.array(ndimage.sum(np.ones_like(cover), lab, keep))
    cents = np.array(ndimage.center_of_mass(np.ones_like(cover), lab, keep))
    H, W = img.shape
    nominal = np.pi * (optics.marker_radius_mm / sensor.view.footprint_mm[H // 2, W // 2]) ** 2
    return areas, cents, nominal


def assert_whole(sensor, res, ref_count):
    areas, cents, nominal = blobs(sensor, res)
    # each dot one blob of about its size (radius jitter +-12% and the soft edge allow ~0.6-1.5x)
    assert areas.min() > 0.55 * nominal and areas.max() < 1.6 * nominal, (areas.min() / nominal, areas.max() / nominal)
    # no dot painted twice: blobs stay about a pitch apart
    pitch_px = sensor.optics.marker_pitch_mm / sensor.view.footprint_mm[0, 0]
    d = np.hypot(*(cents[:, None] - cents[None]).transpose(2, 0, 1)) + np.eye(len(cents)) * 1e9
    assert d.min() > 0.6 * pitch_px
    # and none lost or added (a few may cross the image border)
    assert abs(len(areas) - ref_count) <= 3


@pytest.fixture(scope="module")
def gs_green():
    return load_sensor("gs_green")


def test_markers_stay_whole_under_the_shear_press(gs_green):
    """tacsim press --sensor gs_green --probe sphere:r=4 --force 1.5 --shear 0.5 0"""
    s = gs_green
    ref_count = len(blobs(s, None)[0])
    res = press(s, probe_heightfield(s, "sphere:r=4"), force=1.5, shear=(0.5, 0.0))
    assert res.converged and float(res.ux.max()) > 0.45
    assert_whole(s, res, ref_count)


def test_markers_stay_whole_under_a_step_shear_and_twist(gs_green):
    """A displacement with a jump (full stick inside a disk, nothing outside) and a 5-degree twist of that disk:
    the raw field folds over, the marker field may not."""
    s = gs_green
    ref_count = len(blobs(s, None)[0])
    Y, X = torch.meshgrid(s.grid.y, s.grid.x, indexing="ij")
    inside = (X ** 2 + Y ** 2 < 3.0 ** 2).float()
    a = np.radians(5.0)
    ux = inside * (0.5 + (np.cos(a) - 1) * X - np.sin(a) * Y)
    uy = inside * (np.sin(a) * X + (np.cos(a) - 1) * Y)
    assert max_gradient(ux, uy, s.grid.dx_mm) > 1.0
    sx, sy = marker_field(ux, uy, s.grid.dx_mm, 0.1)
    assert max_gradient(sx, sy, s.grid.dx_mm) < MAX_GRADIENT
    assert float(sx[s.grid.ny // 2, s.grid.nx // 2]) == pytest.approx(0.5, abs=0.02)  # the centre still moves
    z = torch.zeros_like(ux)
    from types import SimpleNamespace
    assert_whole(s, SimpleNamespace(uz=z, ux=ux.float(), uy=uy.float()), ref_count)


def test_dots_vary_in_size_and_grey():
    s = load_sensor("gs_green", {"markers.size_jitter": 0.2, "markers.grey_jitter": 0.3})
    areas, _, nominal = blobs(s, None)
    assert areas.std() / areas.mean() > 0.1  # sizes differ
    plain = load_sensor("gs_green", {"markers.size_jitter": 0.0, "markers.grey_jitter": 0.0,
                                     "markers.jitter": 0.0})
    areas0, _, _ = blobs(plain, None)
    assert areas0.std() / areas0.mean() < 0.05  # a regular grid of equal dots without them
    img = s.background().astype(float).mean(axis=2)
    lab, n = ndimage.label(img < 0.5 * np.median(img))
    darkest = np.array(ndimage.minimum(img, lab, range(1, n + 1)))
    assert np.ptp(darkest) > 10  # ink levels differ between dots (grey levels)


def _bilinear(field, dx, mx, my):
    n0, n1 = field.shape
    gi, gj = np.clip(my / dx, 0, n0 - 1), np.clip(mx / dx, 0, n1 - 1)
    i0, j0 = np.minimum(np.floor(gi).astype(int), n0 - 2), np.minimum(np.floor(gj).astype(int), n1 - 2)
    a, b = gi - i0, gj - j0
    return ((1 - a) * ((1 - b) * field[i0, j0] + b * field[i0, j0 + 1])
            + a * ((1 - b) * field[i0 + 1, j0] + b * field[i0 + 1, j0 + 1]))


@pytest.mark.parametrize("amp", [0.02, 0.07])   # largest |du/dm| ~0.1 and ~0.35 (the marker field's bound: 0.5)
def test_the_render_finds_the_material_point_a_pixel_sees(amp):
    # the kernel's inverse of m -> m + u(m) (one Newton step): at least as close as the three fixed-point steps it
    # replaced, and far under a pixel (0.06 mm on mini)
    import taichi as ti

    from tacsim.runtime import ti_init
    from tacsim.sensors import optics as O

    ti_init()

    @ti.kernel
    def invert(surf: ti.types.ndarray(dtype=ti.f32, ndim=3), view: ti.types.ndarray(dtype=ti.f32, ndim=3),
               prm: ti.types.ndarray(dtype=ti.f32, ndim=1), out: ti.types.ndarray(dtype=ti.f32, ndim=3)):
        for r, c in ti.ndrange(out.shape[0], out.shape[1]):
            px, py = view[r, c, 2], view[r, c, 3]
            out[r, c, 0], out[r, c, 1] = O._material_point(surf, view, prm, r, c, px, py, px - surf[r, c, 4],
                                                           py - surf[r, c, 5])

    n, dx = 48, 0.1
    y, x = np.mgrid[0:n, 0:n] * dx
    ux = amp * np.sin(2 * np.pi * x / 1.2) * np.cos(2 * np.pi * y / 1.5)
    uy = amp * np.cos(2 * np.pi * x / 1.4) * np.sin(2 * np.pi * y / 1.1)
    surf = np.zeros((n, n, O.N_SURF), np.float32)
    surf[..., 4], surf[..., 5] = ux, uy
    view = np.zeros((n, n, O.N_VIEW), np.float32)
    view[..., 0], view[..., 1], view[..., 2], view[..., 3] = y / dx, x / dx, x, y   # each pixel sees its grid node
    prm = np.zeros(O.N_PARAMS, np.float32)
    prm[O.P_DX] = dx
    out = np.zeros((n, n, 2), np.float32)
    invert(surf, view, prm, out)

    def residual(mx, my):   # |m + u(m) - p| away from the grid's edge
        return np.hypot(mx + _bilinear(ux, dx, mx, my) - x, my + _bilinear(uy, dx, mx, my) - y)[4:-4, 4:-4].max()

    mx, my = x - ux, y - uy
    for _ in range(3):
        mx, my = x - _bilinear(ux, dx, mx, my), y - _bilinear(uy, dx, mx, my)
    newton = residual(out[..., 0].astype(float), out[..., 1].astype(float))
    assert newton <= 1.2 * residual(mx, my) and newton < 2e-3, (newton, residual(mx, my))
    assert residual(x - ux, y - uy) > 10 * newton   # the guess alone is not it
