"""`tacsim calibrate`: frames rendered with known (parametric) optics -> calibrate -> the learned model re-renders
held-out presses, and a probe shape it never saw, close to the known optics; ball detection; bad input."""
import csv
import json

import cv2
import numpy as np
import pytest
import yaml

from tacsim.cli import main
from tacsim.cli.press import probe_heightfield
from tacsim.mechanics.engine import press
from tacsim.sensors import calibrate as cal
from tacsim.sensors import load_sensor, shading

BALL = 2.0


@pytest.fixture(scope="module")
def known(tmp_path_factory):
    """A small GelSight R1.5 with its parametric LEDs (the 'real' sensor) and a folder of its ball presses."""
    root = tmp_path_factory.mktemp("calib")
    with open(cal.base_spec_path("gelsight_r15")) as f:
        spec = yaml.safe_load(f)
    spec["camera"]["resolution"] = [120, 160]
    spec["mechanics"]["dx_mm"] = 0.118
    spec["optics"]["background"] = "render"
    spec["optics"]["noise_std"] = 0.0
    spec["optics"]["calibration"] = None    # the LED model is the "real" sensor here
    base = root / "base.yaml"
    base.write_text(yaml.safe_dump(spec))
    sensor = load_sensor(str(base))
    data = root / "presses"
    rows = press_folder(sensor, data, [(-4, -2, 0.5), (3, 2, 0.7), (0, 0, 0.9), (-3, 3, 0.6), (4, -3, 0.8),
                                       (1, -1, 0.4), (-5, 0, 0.7), (2, 4, 0.5)])
    return sensor, base, data, rows


def press_folder(sensor, data, presses):
    """What `tacsim calibrate` reads, rendered by `sensor` (the 'real' one): DATA/background.png, a ball press
    per (x, y, depth) and presses.csv with each press's pixel centre and contact radius. -> the csv rows."""
    data.mkdir()
    cv2.imwrite(str(data / "background.png"), sensor.background()[..., ::-1])
    rows = []
    for k, (x, y, depth) in enumerate(presses):
        res = press(sensor, probe_heightfield(sensor, f"sphere:r={BALL}", x, y), depth=depth)
        u, v = sensor.sensor_to_pixel(np.array([x, y, 0.0]))
        r_px = cal.contact_radius_mm(res) / sensor.view.footprint_mm[int(v), int(u)]
        cv2.imwrite(str(data / f"press_{k}.png"), sensor.render(res, noise=False)[..., ::-1])
        rows.append({"file": f"press_{k}.png", "u": float(u), "v": float(v), "radius_px": float(r_px)})
    with open(data / "presses.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=["file", "u", "v", "radius_px"])
        w.writeheader()
        w.writerows(rows)
    return rows


def contact_mae(a, b, centre, radius):
    m = cal.disk(a.shape[:2], centre, radius)
    return float(np.abs(a.astype(float) - b.astype(float))[m].mean())


def test_calibrate_recovers_known_optics(known, tmp_path, capsys):
    sensor, base, data, rows = known
    out = tmp_path / "cal" / "mine.yaml"
    assert main(["calibrate", str(data), "--base", str(base), "--ball-radius", str(BALL), "--out", str(out),
                 "--depth-scales", "1.0", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["presses"] == 8 and not report["centres_detected"] and report["rms_residual"] < 3.0
    assert (tmp_path / "cal" / "mine.calib.npz").is_file() and (tmp_path / "cal" / "mine.background.png").is_file()
    # the picture to look at: four presses, real | render | difference, each at 240 x 320
    check = cv2.imread(report["picture"])
    assert check.shape == (4 * 240, 3 * 320, 3)
    learned = load_sensor(str(out))
    assert learned.optics.learned is not None and learned.name == "mine"
    # the background pool: every press frame with its contact blended into the background estimate
    pool = learned.spec["randomize"]["background_pool"]
    assert len(pool) == len(rows) == len(set(pool))
    for name, row in zip(pool, rows):
        frame = cv2.imread(str(tmp_path / "cal" / name)).astype(float)
        shot = cv2.imread(str(data / row["file"])).astype(float)
        far = ~cal.disk(frame.shape[:2], (row["u"], row["v"]), 4 * row["radius_px"])
        near = cal.disk(frame.shape[:2], (row["u"], row["v"]), 1.5 * row["radius_px"])
        assert np.abs(frame - shot)[far].max() <= 1 and np.abs(frame - shot)[near].mean() > 3
        assert np.abs(frame[..., ::-1] - learned.background())[near].max() <= 2
    assert np.abs(learned.background().astype(int) - sensor.background().astype(int)).max() <= 1
    # held-out presses (other places, depths) and probes the calibration never saw
    for probe, x, y, depth in [(f"sphere:r={BALL}", 2.5, -2.0, 0.6), ("sphere:r=4", -2.0, 1.0, 0.5),
                               ("cylinder:r=1.5,l=8", 0.0, 0.0, 0.4), ("2", 0.5, 0.5, 0.3)]:
        truth = sensor.render(press(sensor, probe_heightfield(sensor, probe, x, y), depth=depth), noise=False)
        again = learned.render(press(learned, probe_heightfield(learned, probe, x, y), depth=depth), noise=False)
        changed = np.abs(truth.astype(float) - sensor.background()).max(axis=2) > 3
        err = np.abs(truth.astype(float) - again.astype(float)).max(axis=2)
        signal = np.abs(truth.astype(float) - sensor.background()).max(axis=2)[changed].mean()
        # within 3 grey levels on average where the press shows (max over the channels; uint8 rounding ~0.7 of it),
        # and it explains >= 75% of the change (the polynomial cannot follow the LEDs' clipped Lambert exactly)
        assert err[changed].mean() < 3.0 and err[changed].mean() < 0.25 * signal, (probe, err[changed].mean(), signal)


def test_detect_ball_finds_the_centre(known):
    sensor, base, data, rows = known
    frame = cv2.imread(str(data / "background.png"))[..., ::-1].astype(np.float32)
    for row in rows[:4]:
        img = cv2.imread(str(data / row["file"]))[..., ::-1].astype(np.float32)
        u, v, r = cal.detect_ball(img, frame)
        assert np.hypot(u - row["u"], v - row["v"]) < 0.25 * row["radius_px"] + 1
        assert r == pytest.approx(row["radius_px"], rel=0.5)


def test_calibrate_bad_input_is_one_line(tmp_path, capsys):
    assert main(["calibrate", str(tmp_path), "--base", "gelsight_r15", "--ball-radius", "2",
                 "--out", str(tmp_path / "x.yaml")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "background" in err and len(err.strip().splitlines()) == 1
    assert main(["calibrate", "taxim:gelsight", "--base", "nosuch", "--ball-radius", "2",
                 "--out", str(tmp_path / "x.yaml")]) == 2
    assert "--base" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


def test_calibrate_recovers_a_shadow_tail(known, tmp_path):
    """Frames whose dents cast a known red tail (a 'real' sensor: a learned model with shadow weights, the red
    tail on one side as on taxim's R1.5): calibration recovers the tail on held-out presses, which the shading
    of the normal alone cannot (the fitted model with its shadow term dropped is checked to miss it)."""
    import dataclasses

    from tacsim.sensors import shadows

    sensor, base, data, rows = known
    presses = cal.load_presses(str(data))
    fitted, _ = cal.calibrate(presses, str(base), BALL, depth_scales=(1.0,))
    w = np.zeros((shadows.N_FEATURES, 3))
    w[4, 0] = -25.0  # direction 4 (180 degrees), the shorter fall-off, red: grey levels per mm of dent
    truth = dataclasses.replace(fitted.optics, learned=shading.LearnedShading(fitted.optics.learned.coef, w))
    fitted.set_optics(truth)
    tailed = dataclasses.replace(presses, images=np.stack([
        fitted.render(res, noise=False).astype(np.float32)
        for res in cal.ball_presses(fitted, presses, BALL, range(len(rows)))[1.0]]))
    again, _ = cal.calibrate(tailed, str(base), BALL, depth_scales=(1.0,))
    assert np.abs(again.optics.learned.shadow[4, 0] - w[4, 0]) < 0.2 * abs(w[4, 0])
    x, y, depth = 2.5, -2.0, 0.6  # a held-out press
    res = press(fitted, probe_heightfield(fitted, f"sphere:r={BALL}", x, y), depth=depth)
    target = fitted.render(res, noise=False).astype(float)
    u, v = fitted.sensor_to_pixel(np.array([x, y, 0.0]))
    r_px = cal.contact_radius_mm(res) / fitted.view.footprint_mm[int(v), int(u)]
    ring = cal.disk(target.shape[:2], (u, v), 2.5 * r_px) & ~cal.disk(target.shape[:2], (u, v), r_px)
    fitted.set_optics(dataclasses.replace(truth, learned=shading.LearnedShading(fitted.optics.learned.coef)))
    tail = np.abs(target[..., 0] - fitted.render(res, noise=False)[..., 0])[ring].max()  # the shadow's share
    err = np.abs(again.render(press(again, res.probe_z, depth=depth), noise=False)[..., 0] - target[..., 0])[ring]
    no_shadow = dataclasses.replace(again.optics, learned=shading.LearnedShading(again.optics.learned.coef))
    again.set_optics(no_shadow)
    err0 = np.abs(again.render(press(again, res.probe_z, depth=depth), noise=False)[..., 0] - target[..., 0])[ring]
    assert tail > 8 and err.max() < 0.25 * tail and err0.max() > 0.5 * tail, (tail, err.max(), err0.max())


@pytest.mark.parametrize("name,source", [("gelsight_r15", "taxim:gelsight"), ("mini_nomarkers", "taxim:gelsight_mini")])
def test_builtin_calibration_beats_the_led_model_on_held_out_real_presses(name, source):
    """The built-ins render with the fit shipped in sensors/specs (even presses, detected centres): on odd
    presses it never saw, rendered at a quarter of the pixels, its contact-disk error is well below the LED
    model's (`--set optics.calibration=none`)."""
    presses = cal.load_presses(source)
    small = cal.downscaled(presses, 4)   # 120 x 160
    odd = [1, 5, 9]
    small = cal.with_detected(small, odd)
    over = {"camera.resolution": [120, 160], "mechanics.dx_mm": 0.118}
    shipped, leds = load_sensor(name, over), load_sensor(name, {**over, "optics.calibration": None})
    assert shipped.optics.learned is not None and leds.optics.learned is None
    scale = shading.load_fit_report(shipped.spec["optics"]["calibration"])["depth_scale"]
    sims = cal.ball_presses(shipped, small, BALL, odd, (scale,))[scale]
    mae = {}
    for label, sensor in (("shipped", shipped), ("leds", leds)):
        mae[label] = np.mean([np.abs(sensor.render(r, noise=False).astype(float) - small.images[k])[
            cal.disk((120, 160), small.centres[k], 1.5 * small.radii[k])].mean() for r, k in zip(sims, odd)])
    assert mae["shipped"] < 0.75 * mae["leds"], mae


def test_learned_shading_saturates_beyond_the_presses_it_was_fitted_on(tmp_path):
    """The shipped Mini fit saw presses 0.12-0.20 mm deep: a 1.2 mm press (the gantry's range) saturates at
    the fit's steepest look instead of following the polynomial and the linear shadow term out of the data."""
    import dataclasses

    from tacsim.mechanics import shapes

    s = load_sensor("mini_nomarkers", {"camera.resolution": [120, 160], "mechanics.dx_mm": 0.12})
    fit = s.optics.learned
    assert 0.1 < fit.normal_limit < 0.5 and 0.1 < fit.uz_limit_mm < 0.3
    z = shapes.heightfield(s.grid, "sphere:r=2", x=0.0, y=0.0)
    bg = s.render_float(None)

    def change(depth):
        return float(np.abs(s.render_float(press(s, z, depth=depth)) - bg).max())

    fitted, deep = change(0.2), change(1.2)
    s.set_optics(dataclasses.replace(s.optics, learned=dataclasses.replace(fit, normal_limit=1.0,
                                                                         uz_limit_mm=float("inf"))))
    unlimited = change(1.2)
    assert deep < 2.0 * fitted and unlimited > 5.0 * fitted, (fitted, deep, unlimited)
    # the limits travel with the calibration file
    shading.save_learned(tmp_path / "x.calib.npz", fit, {})
    again = shading.load_learned(tmp_path / "x.calib.npz")
    assert (again.normal_limit, again.uz_limit_mm) == (fit.normal_limit, fit.uz_limit_mm)


def test_calibrate_a_marker_sensor_masks_its_dots(tmp_path, capsys):
    """A sensor with markers (the Mini's LED model and dot grid as the 'real' one): the dots are left out of the
    fit and filled in in the background, so the calibrated spec's marker model paints the only dots."""
    with open(cal.base_spec_path("mini")) as f:
        spec = yaml.safe_load(f)
    spec["camera"]["resolution"] = [120, 160]
    spec["mechanics"]["dx_mm"] = 0.12
    spec["optics"].update(background="render", noise_std=0.0, calibration=None)
    base = tmp_path / "base.yaml"
    base.write_text(yaml.safe_dump(spec))
    sensor = load_sensor(str(base))
    data = tmp_path / "presses"
    press_folder(sensor, data, [(-4, -2, 0.4), (3, 2, 0.5), (0, 0, 0.6), (-3, 3, 0.45), (4, -3, 0.55), (1, -1, 0.35)])
    frame = sensor.background()
    out = tmp_path / "cal" / "mine.yaml"
    assert main(["calibrate", str(data), "--base", str(base), "--ball-radius", str(BALL), "--out", str(out),
                 "--depth-scales", "1.0", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["rms_residual"] < 4.0, report
    dot_px = spec["markers"]["radius_mm"] / (18.88 / 160)
    before = cal.marker_dots(frame.astype(np.float32), dot_px).sum()
    background = cv2.imread(report["background"])[..., ::-1].astype(np.float32)
    assert before > 500 and cal.marker_dots(background, dot_px).sum() < 0.05 * before
    calibrated = load_sensor(str(out))
    assert calibrated.spec["markers"] is not None     # ... and the marker model paints them back
    assert cal.marker_dots(calibrated.background().astype(np.float32), dot_px).sum() > 0.5 * before


def test_the_render_evaluates_the_learned_model_as_fitted():
    """The render's matmul form of F (LearnedShading.shade) is the fit's design matrix times the coefficients,
    normals steeper than the limit shortened to it."""
    import torch

    rng = np.random.default_rng(3)
    H, W = 7, 9
    fit = shading.LearnedShading(coef=rng.normal(0, 20, (shading.LearnedShading.N_FEATURES, 3)), normal_limit=0.4)
    ab = rng.uniform(-0.6, 0.6, (H, W, 2))
    normals = np.concatenate([ab, np.sqrt(np.clip(1 - (ab ** 2).sum(-1, keepdims=True), 0, 1))], axis=-1)
    got = fit.shade(torch.tensor(normals, dtype=torch.float32), fit.position_terms(H, W),
                    torch.tensor(fit.coef, dtype=torch.float32)).numpy().transpose(1, 2, 0)
    norm = np.linalg.norm(ab, axis=-1, keepdims=True)
    a, b = np.moveaxis(np.where(norm > 0.4, ab * 0.4 / norm, ab), -1, 0)
    v, u = np.meshgrid(np.linspace(-1, 1, H), np.linspace(-1, 1, W), indexing="ij")
    want = fit.features(a, b, u, v) @ fit.coef
    assert (norm > 0.4).any() and (norm < 0.4).any()
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-3 * np.abs(want).max())


def test_new_learned_optics_replace_what_the_sensor_kept_of_the_old():
    """The sensor keeps its learned model's tensors and the undeformed shade across set_optics (the randomiser
    sets optics for every draw): other coefficients or another normal limit must render as a fresh sensor does."""
    import dataclasses

    from tacsim.mechanics import shapes

    over = {"camera.resolution": [60, 80], "mechanics.dx_mm": 0.24}
    s = load_sensor("mini_nomarkers", over)
    res = press(s, shapes.heightfield(s.grid, "sphere:r=2", x=0.5, y=-0.3), depth=0.15)
    before = s.render_float(res)
    fit = s.optics.learned
    for other in (dataclasses.replace(fit, coef=fit.coef * 1.1), dataclasses.replace(fit, normal_limit=0.05)):
        optics = dataclasses.replace(s.optics, learned=other)
        s.set_optics(optics)
        fresh = load_sensor("mini_nomarkers", over)
        fresh.set_optics(optics)
        np.testing.assert_array_equal(s.render_float(res), fresh.render_float(res))
        np.testing.assert_array_equal(s.render(None, noise=False), fresh.render(None, noise=False))
        assert np.abs(s.render_float(res) - before).max() > 0.5


def test_the_led_fits_parameters_round_trip_and_move_a_strip_as_one():
    """bench_fidelity --fit's vector (`LedFit`): read from a spec's optics it gives those optics back exactly (a
    fit starts at the spec), a strip's points move, and share their colour, together, and split LEDs are separate."""
    import importlib.util
    from pathlib import Path

    from tacsim.sensors import load_spec

    path = Path(__file__).resolve().parents[1] / "bench" / "bench_fidelity.py"
    spec = importlib.util.spec_from_file_location("bench_fidelity", path)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    base = load_spec("gelsight_r15")["optics"]["leds"]
    for leds, lights, size in ((base, 3, 25), (bench.as_strips(base, 8.0), 15, 34),
                               (bench.as_strips(base, 8.0, 3, split=True), 9, 67)):
        optics = load_sensor("gelsight_r15", {"optics.calibration": None, "optics.leds": leds}).optics
        fit = bench.LedFit(optics, leds)
        x, lo, hi = fit.vector()
        assert len(x) == size and len(optics.led_xyz) == lights and np.all((lo <= x) & (x <= hi))
        assert np.allclose(fit.optics(x).to_vector(), optics.to_vector(), atol=1e-12)
        assert sum(len(line.split("position_mm")) - 1 for line in fit.yaml(x).splitlines()) == len(leds)
    strips = bench.as_strips(base, 8.0)
    fit = bench.LedFit(load_sensor("gelsight_r15", {"optics.calibration": None, "optics.leds": strips}).optics,
                       strips)
    x = fit.vector()[0]
    moved = fit.optics(x + np.eye(len(x))[0])          # the first strip's centre, 1 mm along x
    shift = moved.led_xyz - fit.start.led_xyz
    assert np.allclose(shift[:5], [1, 0, 0]) and np.allclose(shift[5:], 0)
    brighter = fit.optics(x + 5 * np.eye(len(x))[6])    # the first strip's total red
    assert np.allclose(brighter.led_rgb[:5, 0] - fit.start.led_rgb[:5, 0], 1.0)
