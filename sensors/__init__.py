"""Sensor models: one YAML spec per built-in sensor (specs/*.yaml), validated on load and turned into a `Sensor`
(mechanics grid, camera, optics). Everywhere a sensor is named, a path to a spec file works too."""
from pathlib import Path

SPEC_DIR = Path(__file__).parent / "specs"


def list_sensors():
    """Names of the built-in sensors (the spec files in specs/)."""
    return sorted(p.stem for p in SPEC_DIR.glob("*.yaml"))


def spec_path(name_or_path):
    """The spec file for a built-in name or a path to a .yaml file."""
    from tacsim.errors import UserError

    text = str(name_or_path)
    candidate = Path(text)
    if candidate.suffix.lower() in (".yaml", ".yml") or candidate.is_file() or "/" in text:
        if not candidate.is_file():
            raise UserError(f"sensor spec file {text} not found")
        return candidate
    builtin = SPEC_DIR / f"{text}.yaml"
    if not builtin.is_file():
        raise UserError(f"unknown sensor {text!r}; built-in sensors: {', '.join(list_sensors())} "
                        "(or give a path to a spec .yaml file)")
    return builtin


def load_spec(name_or_path, overrides=None):
    """The validated spec dict of a sensor (no Taichi/torch work)."""
    from tacsim.sensors.spec import load_spec as _load

    return _load(spec_path(name_or_path), overrides)


def load_sensor(name_or_path, overrides=None):
    """A ready `Sensor` from a built-in name ("mini") or a spec file path; `overrides` maps dotted spec paths to
    values (e.g. {"camera.resolution": [120, 160]}), validated like the file."""
    from tacsim.sensors.sensor import Sensor

    path = spec_path(name_or_path)
    return Sensor(load_spec(path, overrides), path)
