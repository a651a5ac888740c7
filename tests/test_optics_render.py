"""Optics sanity: background without contact, locality, markers under shear, determinism, noise, JPEG, the
fittable parameter vector."""
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from tacsim.sensors import load_sensor
from tacsim.sensors.sensor import load_frame

SMALL = {"camera.resolution": [96, 128], "mechanics.dx_mm": 0.12}


def fields(sensor, uz=None, ux=None, uy=None):
    """A hand-built PressResult stand-in: the renderer reads only uz, ux, uy."""
    z = torch.zeros((sensor.grid.ny, sensor.grid.nx), dtype=torch.float32)
    return SimpleNamespace(uz=z if uz is None else uz, ux=z if ux is None else ux, uy=z if uy is None else uy)


def bump(sensor, x0, y0, radius, depth):
    """A smooth dent of compact support (zero beyond `radius`)."""
    Y, X = torch.meshgrid(sensor.grid.y, sensor.grid.x, indexing="ij")
    q = ((X - x0) ** 2 + (Y - y0) ** 2) / radius ** 2
    return (depth * torch.clamp(1 - q, min=0) ** 2).float()


@pytest.fixture(scope="module")
def mini():
    return load_sensor("mini", SMALL)


@pytest.fixture(scope="module")
def wedge():
    return load_sensor("wedge", SMALL)


def test_no_contact_is_the_background_exactly(mini, wedge):
    for s in (mini, wedge):
        bg = s.background()
        assert bg.shape == (96, 128, 3) and bg.dtype == np.uint8
        assert np.array_equal(s.render(fields(s), rng=None, noise=False), bg)
        assert np.array_equal(s.render(None, noise=False), bg)


def test_real_frame_background_is_reproduced():
    s = load_sensor("mini_nomarkers", SMALL)
    frame = np.round(load_frame("taxim:gelsight_mini", (96, 128))).astype(np.uint8)
    assert np.array_equal(s.background(), frame)


def test_contact_changes_pixels_only_near_it(wedge):
    s = wedge
    x0, y0, radius = 2.0, -1.0, 1.5
    img = s.render(fields(s, uz=bump(s, x0, y0, radius, 0.4)), noise=False).astype(int)
    changed = np.abs(img - s.background().astype(int)).max(axis=2) > 0
    assert changed.sum() > 50
    rows, cols = np.nonzero(changed)
    pts = s.view.points[rows, cols]
    dist = np.hypot(pts[:, 0] - x0, pts[:, 1] - y0)
    assert dist.max() < radius + 2 * s.grid.dx_mm  # bilinear sampling spreads one cell at most
    u0, v0 = s.sensor_to_pixel(np.array([x0, y0, 0.0]))
    v0, u0 = int(round(v0)), int(round(u0))
    assert changed[v0 - 4:v0 + 5, u0 - 4:u0 + 5].mean() > 0.5  # and it does change them there


def test_markers_move_with_shear(mini):
    s = mini
    shift = 0.3
    Y, X = torch.meshgrid(s.grid.y, s.grid.x, indexing="ij")
    ux = torch.where((X.abs() < 4) & (Y.abs() < 4), shift, 0.0).float()
    before = s.render(None, noise=False).astype(float).mean(axis=2)
    after = s.render(fields(s, ux=ux), noise=False).astype(float).mean(axis=2)
    assert not np.array_equal(before, after)
    # the dot at the sensor origin: darkness-weighted centroid in a window around it
    u0, v0 = s.sensor_to_pixel(np.array([0.0, 0.0, 0.0]))
    r = 6
    sl = (slice(int(v0) - r, int(v0) + r + 2), slice(int(u0) - r, int(u0) + r + 2))

    def centroid(img):
        w = np.clip(img[sl].max() - img[sl] - 20, 0, None)  # the dot only, not the shading around it
        vv, uu = np.mgrid[sl]
        return (w * uu).sum() / w.sum(), (w * vv).sum() / w.sum()

    (ub, vb), (ua, va) = centroid(before), centroid(after)
    px = shift / s.view.footprint_mm[int(v0), int(u0)]
    assert ua - ub == pytest.approx(px, abs=0.25)  # moves right (+x) by the shear in pixels
    assert abs(va - vb) < 0.1


def test_markers_follow_normal_displacement_in_perspective(mini):
    """A dent moves the membrane towards the camera: a marker off the optical axis drifts outwards in the image."""
    s = mini
    x0, y0 = 4.0, 0.0
    uz = torch.full((s.grid.ny, s.grid.nx), 1.0)
    before = s.render(None, noise=False).astype(float).mean(axis=2)
    after = s.render(fields(s, uz=uz), noise=False).astype(float).mean(axis=2)
    u0, v0 = s.sensor_to_pixel(np.array([x0, y0, 0.0]))
    u1, _ = s.sensor_to_pixel(np.array([x0, y0, -1.0]))
    assert u1 > u0 + 0.5  # the camera model says it should move right by this much
    sl = (slice(int(v0) - 5, int(v0) + 7), slice(int(u0) - 5, int(u0) + 8))
    vv, uu = np.mgrid[sl]
    wb = np.clip(before[sl].max() - before[sl] - 20, 0, None)
    wa = np.clip(after[sl].max() - after[sl] - 20, 0, None)
    cb, ca = (wb * uu).sum() / wb.sum(), (wa * uu).sum() / wa.sum()
    assert ca - cb == pytest.approx(u1 - u0, abs=0.3)


def test_same_seed_same_bytes_and_noise_statistics(mini):
    s = mini
    res = fields(s, uz=bump(s, 0, 0, 2.0, 0.5))
    a = s.render(res, np.random.default_rng(7))
    b = s.render(res, np.random.default_rng(7))
    c = s.render(res, np.random.default_rng(8))
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    clean = s.render(res, noise=False).astype(float)
    diff = a.astype(float) - clean
    assert abs(diff.mean()) < 0.1
    assert diff.std() == pytest.approx(s.optics.noise_std, rel=0.15)  # rounding adds a little


def test_render_needs_rng_for_noise(mini):
    with pytest.raises(ValueError, match="rng"):
        mini.render(None)


def test_jpeg_round_trip(mini):
    img = mini.render(None, np.random.default_rng(0), jpeg_quality=90)
    clean = mini.render(None, np.random.default_rng(0))
    assert img.shape == clean.shape and img.dtype == np.uint8
    assert 0 < np.abs(img.astype(int) - clean).mean() < 3


def test_optics_vector_round_trip_and_effect(wedge):
    s = wedge
    optics = s.optics
    vec = optics.to_vector()
    assert len(vec) == len(optics.vector_names())
    assert np.array_equal(optics.from_vector(vec).to_vector(), vec)
    res = fields(s, uz=bump(s, 0, 0, 2.0, 0.4))
    ref = s.render(res, noise=False)
    brighter = vec.copy()
    brighter[[n.startswith("ambient") for n in optics.vector_names()]] += 0.1
    s.set_optics(optics.from_vector(brighter))
    try:
        assert s.render(res, noise=False).astype(int).sum() > ref.astype(int).sum()
    finally:
        s.set_optics(optics)
    assert np.array_equal(s.render(res, noise=False), ref)


def test_the_response_exponent_raises_each_lights_irradiance(wedge):
    """optics.response_exponent k (Minnaert's): each light's Lambertian irradiance E becomes E^k. One distant
    light, no specular, ambient or vignetting: the render with k must be the k-th power of the render with k = 1
    (in units of the light's colour), on a dented membrane."""
    import dataclasses

    s = wedge
    res = fields(s, uz=bump(s, 0.5, -0.5, 2.5, 0.6))
    base = s.optics
    d = np.array([[0.5, 0.3, -0.8]])
    one = dataclasses.replace(base, led_xyz=d / np.linalg.norm(d), led_is_direction=np.array([True]),
                              led_rgb=np.array([[0.6, 0.6, 0.6]]), led_falloff=np.zeros(1), specular=0.0,
                              ambient=np.zeros(3), vignetting=0.0, albedo=np.ones(3))
    try:
        s.set_optics(one)
        lam = s.render_float(res) / (255 * 0.6)
        s.set_optics(dataclasses.replace(one, response_exponent=1.7))
        powered = s.render_float(res) / (255 * 0.6)
    finally:
        s.set_optics(base)
    inner = (slice(10, -10), slice(10, -10))   # off the gel's outline, where the housing shows through
    assert lam[inner].std() > 0.01                                # the dent shades
    np.testing.assert_allclose(powered[inner], lam[inner] ** 1.7, atol=2e-3)


def test_shadows_only_darken(wedge):
    import dataclasses

    s = wedge
    res = fields(s, uz=bump(s, 0, 0, 2.5, 0.8))
    plain = s.render(res, noise=False).astype(int)
    s.set_optics(dataclasses.replace(s.optics, shadows=True))
    try:
        shadowed = s.render(res, noise=False).astype(int)
    finally:
        s.set_optics(dataclasses.replace(s.optics, shadows=False))
    # an extended light (light_spread_deg 25) casts soft shadows: 5 grey levels here at most, 12 with point lights
    assert (shadowed <= plain + 1).all() and (shadowed < plain - 3).any()


def test_render_float_matches_render(wedge):
    res = fields(wedge, uz=bump(wedge, 1, 1, 2.0, 0.5))
    f = wedge.render_float(res)
    img = wedge.render(res, noise=False)
    assert np.abs(np.clip(np.round(f), 0, 255) - img).max() <= 1


def seam_ratio(sensor, force):
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "bench" / "bench_seams.py"
    spec = importlib.util.spec_from_file_location("bench_seams", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.seam_ratio(sensor, force)[0]


@pytest.mark.parametrize("name,force", [("mini_nomarkers", 2.0), ("gelsight_r15", 1.2)])
def test_parametric_sphere_press_is_seamless(name, force):
    """The LED model (`optics.calibration: none`) at the sensors' own resolution, bench/bench_seams.py's measure
    (the largest second difference of a sphere press's change over its amplitude): extended lights
    (light_spread_deg, default 25) shade it smoothly (0.05 / 0.02 measured); point lights left the hard seams
    and overlapping discs of issue 23 (0.31 / 0.36)."""
    over = {"optics.calibration": None}
    smooth = seam_ratio(load_sensor(name, over), force)
    hard = seam_ratio(load_sensor(name, {**over, "optics.light_spread_deg": 0.0}), force)
    assert smooth < 0.1 < 0.25 < hard, (smooth, hard)


def test_the_noise_columns_are_the_kernels_hash():
    """noise_columns hoists the column part of every pixel's noise hash out of the render kernel: its numpy
    lowbias32 must give the kernel's bits, or the same seed would draw other noise than before 0.3.2."""
    import taichi as ti

    from tacsim import runtime
    from tacsim.sensors import optics

    runtime.ti_init(threads=1)

    @ti.kernel
    def column_hash(seed: ti.i32, out: ti.types.ndarray(dtype=ti.i32, ndim=2)):
        for k, c in ti.ndrange(out.shape[0], out.shape[1]):
            h = optics._mix(ti.cast(c, ti.u32) ^ optics._mix(ti.cast(seed, ti.u32) ^ ti.u32(k + 1)))
            out[k, c] = ti.cast(h, ti.i32)

    for seed in (0, 12345, 2**31 - 2):
        want = torch.zeros((3, 333), dtype=torch.int32)
        column_hash(seed, want)
        np.testing.assert_array_equal(optics.noise_columns(seed, 333), want.numpy())
    assert not optics.noise_columns(-1, 5).any()
