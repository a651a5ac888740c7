"""Gel geometry (flat, dome, finger), the mechanics grid, the camera and its lookup maps."""
import numpy as np
import pytest
import torch

from tacsim.sensors import load_sensor, load_spec
from tacsim.sensors.geometry import Camera, grid_shape, make_grid, surface_height


def _spec(shape, **gel):
    over = {"gel.shape": shape, **{f"gel.{k}": v for k, v in gel.items()}}
    return load_spec("wedge", over)


def test_flat_grid_matches_contract():
    spec = load_spec("wedge")
    g = make_grid(spec, "cpu")
    assert (g.ny, g.nx) == grid_shape(spec) == (240, 320)
    assert torch.all(g.surface_z == 0) and torch.all(g.gel_mask)
    # cell centres x = (j - (nx-1)/2) dx
    assert g.x[0].item() == pytest.approx(-(g.nx - 1) / 2 * g.dx_mm, abs=1e-5)
    assert g.y[-1].item() == pytest.approx((g.ny - 1) / 2 * g.dx_mm, abs=1e-5)
    xmin, xmax, ymin, ymax = g.active_xy_mm
    assert (xmax - xmin, ymax - ymin) == pytest.approx(tuple(spec["mechanics"]["active_area_mm"]))


def test_dome_surface_is_a_spherical_cap():
    spec = _spec("dome", dome_radius_mm=40.0)
    g = make_grid(spec, "cpu")
    X, Y = np.meshgrid(g.x.numpy(), g.y.numpy())
    want = np.sqrt(40.0 ** 2 - X ** 2 - Y ** 2) - 40.0
    assert np.abs(g.surface_z.numpy() - want).max() < 1e-5
    assert g.surface_z.max().item() <= 0 and g.surface_z.max().item() > -1e-3  # apex at 0
    assert g.surface_z[0, 0].item() < -1.0  # corners lower than the apex


def test_finger_one_axis_is_a_cylinder_and_two_axes_add():
    g = make_grid(_spec("finger", finger_radius_x_mm=15.0), "cpu")
    z = g.surface_z.numpy()
    assert np.allclose(z, z[:1, :], atol=1e-6)  # no change along y
    x = g.x.numpy()
    assert np.allclose(z[0], np.sqrt(15.0 ** 2 - x ** 2) - 15.0, atol=1e-5)
    spec2 = _spec("finger", finger_radius_x_mm=15.0, finger_radius_y_mm=30.0)
    g2 = make_grid(spec2, "cpu")
    y = g2.y.numpy()[:, None]
    assert np.allclose(g2.surface_z.numpy(), z[:1] + np.sqrt(30.0 ** 2 - y ** 2) - 30.0, atol=1e-5)


def test_round_dome_mask_is_a_disk():
    g = make_grid(load_spec("densetact"), "cpu")
    m = g.gel_mask.numpy()
    assert m[g.ny // 2, g.nx // 2] and not m[0, 0] and not m[-1, -1]
    assert abs(m.mean() - np.pi / 4) < 0.02


def test_camera_cast_and_project_round_trip_with_distortion():
    spec = load_spec("gs_360")
    cam = Camera(spec["camera"])
    v, u = np.mgrid[20:220:17, 40:280:23].astype(float)
    pts, valid = cam.cast(spec["gel"], u, v)
    assert valid.any()
    # the cast points lie on the dome surface, and project back onto their pixels
    assert np.abs(pts[..., 2] - surface_height(spec["gel"], pts[..., 0], pts[..., 1])).max() < 1e-6
    pu, pv = cam.project(pts)
    assert np.abs(pu - u)[valid].max() < 1e-3 and np.abs(pv - v)[valid].max() < 1e-3


def test_barrel_distortion_pulls_points_inwards():
    spec = load_spec("gs_360")
    cam = Camera(spec["camera"])
    straight = Camera({**spec["camera"], "k1": 0.0, "k2": 0.0})
    p = np.array([[4.0, 3.0, -1.0]])
    r_d = np.hypot(*(np.array(cam.project(p)).ravel() - [cam.cx, cam.cy]))
    r_u = np.hypot(*(np.array(straight.project(p)).ravel() - [cam.cx, cam.cy]))
    assert r_d < r_u


def test_flat_view_maps_pixel_size():
    s = load_sensor("mini", {"camera.resolution": [48, 64]})
    # 18.88 mm across 64 pixels at the gel plane
    assert s.view.footprint_mm[24, 32] == pytest.approx(18.88 / 64, rel=1e-3)
    assert s.view.valid.all()
    (x, y, z), ok = s.pixel_to_sensor(s.camera.cx, s.camera.cy)
    assert ok and abs(x) < 1e-9 and abs(y) < 1e-9 and z == 0


def test_dome_image_is_round():
    s = load_sensor("densetact", {"camera.resolution": [64, 64]})
    assert s.view.valid[32, 32] and not s.view.valid[0, 0] and not s.view.valid[63, 63]


def _press():
    from tacsim.mechanics.engine import press

    return press


def test_penetration_is_measured_against_the_curved_surface():
    """On a dome a probe above (x0, 0) first touches at surface_z(x0, 0) < 0: the press depth counts from there."""
    from tacsim.mechanics import shapes

    press = _press()
    s = load_sensor("gelsight_r15", {"mechanics.dx_mm": 0.118, "camera.resolution": [60, 80]})
    x0 = 5.0
    probe_z = shapes.heightfield(s.grid, "sphere:r=2", x=x0, y=0.0)
    gap = probe_z - s.grid.surface_z
    first = float(gap[s.grid.gel_mask].min())
    sag = 50.0 - np.sqrt(50.0 ** 2 - x0 ** 2)
    assert first == pytest.approx(sag, abs=0.02)  # the gap is probe_z - surface_z, not probe_z
    res = press(s, probe_z, depth=0.3)
    assert res.depth_mm == pytest.approx(0.3, abs=1e-3)
    assert res.probe_offset_mm == pytest.approx(first + 0.3, abs=2e-3)
    i, j = np.unravel_index(int(torch.argmax(res.uz)), res.uz.shape)
    assert abs(s.grid.x[j].item() - x0) < 0.3 and abs(s.grid.y[i].item()) < 0.3
