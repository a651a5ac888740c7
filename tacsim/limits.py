"""Where the contact model stops being physics, and the checks that say so.

The gel is a linear-elastic layer bonded to a rigid backing (tacsim.mechanics) whose loads are stiffened by the
large-strain correction (tacsim.mechanics.large_strain), validated against a finite-strain FEM up to a nominal
strain of 0.7; a rubber layer pressed by more than its own thickness is not a layer any more. The nominal strain
of a press is its indentation depth over the gel thickness, depth_mm / thickness_mm:
- strain >= 1 (the probe would pass through the gel into the backing): refused, with a UserError (a solved
  press: BeyondGelError);
- strain > STRAIN_WARN: accepted but flagged (`strain_warning` in `tacsim press` output and in dataset labels,
  counted by `tacsim check` and in metadata.json): beyond the validated range, the forces there are estimates.
Every number a press is given must be finite; a probe that does not reach the gel is "no contact" (force 0),
which `tacsim press` says in words and in its JSON (`"contact": false`).
"""
import math

from tacsim.errors import BeyondGelError, UserError

# Nominal strain above which a press is flagged: the top of the validated range. With the large-strain correction
# the fast model's sphere forces are within 0.5 % of the finite-strain FEM up to strain 0.7 on spheres the fit
# never saw (R/h 0.67-7, nu 0.46-0.495; bench/bench_large_strain.py); the linear layer alone was 3-9 % short at
# 0.5 and 5-17 % at 0.7 (it was flagged from 0.3).
STRAIN_WARN = 0.7
STRAIN_MAX = 1.0


def thickness(sensor):
    """Gel thickness (mm); inf for a half-space (test sensors)."""
    h = getattr(getattr(sensor, "gel", None), "thickness_mm", None)
    return math.inf if h is None else float(h)


def _name(sensor):
    return getattr(sensor, "name", None) or "the sensor"


def strain(sensor, depth_mm):
    """Nominal compressive strain of a press: indentation depth / gel thickness."""
    return float(depth_mm) / thickness(sensor)


def check_finite(name, value):
    """UserError unless value is a finite real number (NaN and inf are refused everywhere)."""
    try:
        ok = math.isfinite(float(value))
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise UserError(f"{name}: {value!r} is not a finite number")
    return float(value)


def check_press_args(sensor, force=None, depth=None, shear=(0.0, 0.0)):
    """Before solving: finite inputs, and a prescribed depth inside the gel."""
    if force is not None:
        check_finite("press: force (N)", force)
    if depth is not None:
        check_finite("press: depth (mm)", depth)
        h = thickness(sensor)
        if depth >= STRAIN_MAX * h:
            raise UserError(f"press: depth {depth:g} mm is not less than the {h:g} mm gel thickness of "
                            f"{_name(sensor)}: the probe would pass through the gel (the model holds for depth < "
                            f"thickness; strains above {STRAIN_WARN:g} are flagged)")
    for k, v in zip("xy", shear):
        check_finite(f"press: shear {k} (mm)", v)


def check_result(sensor, res, force=None):
    """After solving: refuse a press that went through the gel (strain >= 1)."""
    h = thickness(sensor)
    if not math.isfinite(res.depth_mm) or res.depth_mm >= STRAIN_MAX * h:
        what = f"force {force:g} N" if force is not None else "this press"
        raise BeyondGelError(f"press: {what} drives the probe {res.depth_mm:.3g} mm into the {h:g} mm gel of "
                             f"{_name(sensor)}: beyond the gel, outside the model's validity (depth < thickness); "
                             f"use a lower force (the sensor's range is {fmt_range(sensor)} N)")
    return res


def fmt_range(sensor):
    lo, hi = getattr(sensor, "force_range_N", (math.nan, math.nan))
    return f"{lo:g}-{hi:g}"


def label_fields(sensor, depth_mm):
    """The validity keys of a press, for JSON output and labels."""
    s = strain(sensor, depth_mm)
    return {"strain": round(s, 5), "strain_warning": bool(s > STRAIN_WARN)}
