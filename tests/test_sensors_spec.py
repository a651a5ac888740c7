"""Spec files: every built-in validates; bad input is refused with one message naming file, field and range."""
import copy
import json

import pytest
import yaml

from tacsim.errors import UserError
from tacsim.sensors import list_sensors, load_spec
from tacsim.sensors.spec import validate

FOTA_ENCODERS = {"gs_360_v2", "gs_green", "gs_black", "gs_tag", "digit", "mini", "wedge", "finray", "svelte",
                 "densetact"}
EXPECTED = {"gs_green", "mini", "mini_nomarkers", "wedge", "finray", "finray_baby", "svelte", "densetact", "gs_360",
            "digit", "gelsight_r15"}


def base_spec():
    return yaml.safe_load("""
name: test
encoder: mini
gel: {shape: flat, width_mm: 10, height_mm: 8, thickness_mm: 2, E_MPa: 0.3, nu: 0.45}
mechanics: {dx_mm: 0.1}
camera: {resolution: [60, 80], distance_mm: 20, view_width_mm: 9}
optics:
  leds:
    - {colour: [1, 0, 0], position_mm: [-7, 0, -2], half_distance_mm: 10}
""")


def write(tmp_path, data, name="bad.yaml"):
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data))
    return path


def refused(tmp_path, data):
    path = write(tmp_path, data)
    with pytest.raises(UserError) as e:
        load_spec(path)
    msg = str(e.value)
    assert str(path) in msg, msg
    return msg


def test_builtins_all_validate_and_use_fota_encoders():
    assert EXPECTED <= set(list_sensors())
    for name in list_sensors():
        spec = load_spec(name)
        assert spec["name"] == name
        assert spec["encoder"] in FOTA_ENCODERS
    assert load_spec("mini")["markers"] is not None and load_spec("mini_nomarkers")["markers"] is None
    assert load_spec("densetact")["gel"]["shape"] == "dome" and load_spec("densetact")["markers"] is not None
    assert load_spec("gs_360")["encoder"] == "gs_360_v2"
    assert load_spec("svelte")["mechanics"]["force_range_N"] == [1.5, 5.0]


def test_defaults_are_filled(tmp_path):
    spec = load_spec(write(tmp_path, base_spec(), "ok.yaml"))
    assert spec["mechanics"]["force_range_N"] == [0.3, 2.1]
    assert spec["mechanics"]["active_area_mm"] == [10.0, 8.0]
    assert spec["optics"]["background"] == "render" and spec["markers"] is None


def test_unknown_key_names_field_and_allowed_keys(tmp_path):
    data = base_spec()
    data["gel"]["thicknes_mm"] = 2
    msg = refused(tmp_path, data)
    assert "gel.thicknes_mm" in msg and "thickness_mm" in msg and "allowed keys" in msg


def test_unknown_top_level_key(tmp_path):
    data = base_spec()
    data["colour"] = "red"
    assert "unknown key 'colour'" in refused(tmp_path, data)


def test_wrong_type(tmp_path):
    data = base_spec()
    data["gel"]["E_MPa"] = "soft"
    msg = refused(tmp_path, data)
    assert "gel.E_MPa" in msg and "wrong type" in msg and "a number" in msg


def test_bool_is_not_a_number(tmp_path):
    data = base_spec()
    data["camera"]["distance_mm"] = True
    assert "camera.distance_mm" in refused(tmp_path, data)


@pytest.mark.parametrize("nu", [0.5, 0.6, -0.1])
def test_poisson_ratio_range(tmp_path, nu):
    data = base_spec()
    data["gel"]["nu"] = nu
    msg = refused(tmp_path, data)
    assert "gel.nu" in msg and "[0, 0.5)" in msg


@pytest.mark.parametrize("h", [0, -1.0])
def test_thickness_must_be_positive(tmp_path, h):
    data = base_spec()
    data["gel"]["thickness_mm"] = h
    msg = refused(tmp_path, data)
    assert "gel.thickness_mm" in msg and "(0, 100]" in msg


def test_resolution_must_be_positive_integers(tmp_path):
    data = base_spec()
    data["camera"]["resolution"] = [0, 80]
    assert "camera.resolution[0]" in refused(tmp_path, data)
    data["camera"]["resolution"] = [60.5, 80]
    assert "camera.resolution" in refused(tmp_path, data)


def test_led_inside_the_gel(tmp_path):
    data = base_spec()
    data["optics"]["leds"][0]["position_mm"] = [0, 0, -1.0]  # the gel spans z in (-2, 0) here
    msg = refused(tmp_path, data)
    assert "optics.leds[0].position_mm" in msg and "inside the gel" in msg


def test_led_strip_point_inside_the_gel(tmp_path):
    data = base_spec()
    data["optics"]["leds"][0].update(position_mm=[-7, 0, -1], strip_end_mm=[3, 0, -1], count=3)
    assert "inside the gel" in refused(tmp_path, data)


def test_direction_light_must_come_from_below(tmp_path):
    data = base_spec()
    led = data["optics"]["leds"][0]
    del led["position_mm"], led["half_distance_mm"]
    led["direction"] = [0, 0, 1]
    assert "optics.leds[0].direction" in refused(tmp_path, data)


def test_dome_needs_a_radius_that_fits(tmp_path):
    data = base_spec()
    data["gel"]["shape"] = "dome"
    assert "gel.dome_radius_mm" in refused(tmp_path, data)
    data["gel"]["dome_radius_mm"] = 5.0  # half-diagonal of a 10 x 8 footprint is 6.4
    assert "too small" in refused(tmp_path, data)


def test_camera_inside_the_gel(tmp_path):
    data = base_spec()
    data["camera"]["distance_mm"] = 1.5
    assert "camera.distance_mm" in refused(tmp_path, data)


def test_missing_required_field(tmp_path):
    data = base_spec()
    del data["gel"]["E_MPa"]
    msg = refused(tmp_path, data)
    assert "gel.E_MPa" in msg and "missing" in msg


def test_duplicate_key_is_refused(tmp_path):
    path = tmp_path / "dup.yaml"
    text = yaml.safe_dump(base_spec()).replace("nu: 0.45", "nu: 0.45\n  nu: 0.3")
    path.write_text(text)
    with pytest.raises(UserError, match="duplicate key 'nu'"):
        load_spec(path)


def test_bad_yaml_names_the_line(tmp_path):
    path = tmp_path / "broken.yaml"
    path.write_text("name: x\ngel: [1, 2\n")
    with pytest.raises(UserError, match=r"broken.yaml: not valid YAML at line"):
        load_spec(path)


def test_missing_background_file(tmp_path):
    data = base_spec()
    data["optics"]["background"] = "nothere.png"
    assert "optics.background" in refused(tmp_path, data)


def test_overrides_are_validated():
    with pytest.raises(UserError, match=r"gel\.nu"):
        load_spec("mini", {"gel.nu": 0.7})
    spec = load_spec("mini", {"camera.resolution": [48, 64]})
    assert spec["camera"]["resolution"] == [48, 64]


def test_unknown_sensor_name_lists_builtins():
    with pytest.raises(UserError, match="built-in sensors: .*digit"):
        load_spec("no_such_sensor")


def test_validate_does_not_modify_its_input():
    data = base_spec()
    before = copy.deepcopy(data)
    validate(data, "<test>")
    assert data == before


def test_cli_sensors_json(capsys):
    from tacsim.cli import main

    assert main(["sensors", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    by_name = {r["name"]: r for r in rows}
    assert set(by_name) == set(list_sensors())
    assert by_name["densetact"]["geometry"] == "dome" and by_name["densetact"]["markers"] is True
    assert by_name["svelte"]["geometry"] == "finger"
    assert by_name["mini"]["image_size"] == [240, 320]
    for r in rows:
        assert r["thickness_mm"] > 0 and r["E_MPa"] > 0 and 0 <= r["nu"] < 0.5
        assert r["grid"][0] * r["grid"][1] <= 240 * 330  # mechanics grids stay near 240x320 or below


def test_cli_sensors_table_and_bad_path(capsys, tmp_path):
    from tacsim.cli import main

    assert main(["sensors"]) == 0
    out = capsys.readouterr().out
    assert "gelsight_r15" in out and "taxim:gelsight" in out
    bad = write(tmp_path, {**base_spec(), "extra": 1})
    assert main(["sensors", str(bad)]) == 2
    assert "unknown key 'extra'" in capsys.readouterr().err
