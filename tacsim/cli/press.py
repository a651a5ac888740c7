"""`tacsim press`: one press of a probe into a sensor, its numbers and its rendered image."""
import json
import math
import os
import sys
import time

from tacsim.cli import seed_arg


def add_arguments(p):
    p.add_argument("--sensor", required=True, help="built-in sensor name or path to a sensor spec .yaml")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a spec field for this run, e.g. --set gel.thickness_mm=2 (repeatable)")
    from tacsim.probes import PROBE_FORMS  # the package alone: no trimesh for a help string

    p.add_argument("--probe", default="sphere:r=2", help=PROBE_FORMS.replace("%", "%%") + " (default: sphere:r=2)")
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--depth", type=float, help="indentation depth from first touch (mm)")
    g.add_argument("--force", type=float, help="target normal force (N)")
    p.add_argument("--x", type=float, default=0.0, help="probe position in the sensor frame (mm)")
    p.add_argument("--y", type=float, default=0.0, help="probe position in the sensor frame (mm)")
    p.add_argument("--rot", type=float, default=0.0, help="probe rotation about the sensor's z axis (degrees)")
    p.add_argument("--shear", type=float, nargs=2, default=(0.0, 0.0), metavar=("SX", "SY"),
                   help="tangential probe displacement after loading (mm); stick/slip per --interface")
    p.add_argument("--twist", type=float, default=0.0, help="probe rotation about z after loading (degrees)")
    p.add_argument("--interface", choices=("frictionless", "no_slip", "coulomb"), default=None,
                   help="probe-gel contact (default: the spec's mechanics.interface); frictionless carries a "
                        "shear/twist under full stick")
    p.add_argument("--friction", type=float, default=None, help="Coulomb friction coefficient (default: the spec's)")
    p.add_argument("--units", default="mm", help="units of a mesh file given as --probe (mm, cm, m, in)")
    p.add_argument("--seed", type=seed_arg, default=0, help="camera-noise seed")
    p.add_argument("--no-noise", action="store_true", help="render without camera noise")
    p.add_argument("--out", default="press.png", help="image file to write (.png or .jpg)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of a text summary")


def probe_heightfield(sensor, probe, x=0.0, y=0.0, rot=0.0, units="mm"):
    """Underside height field of a --probe (tacsim.probes.PROBE_FORMS: analytic shape, gantry:/tool: probe,
    mesh file)."""
    from tacsim.mechanics import shapes
    from tacsim.probes import raster, resolve_probe

    kind, value = resolve_probe(probe, units=units)
    if kind == "shape":
        return shapes.heightfield(sensor.grid, value, x=x, y=y, rot=rot)
    return raster.heightfield(sensor.grid, value.mesh, raster.pose_matrix(x=x, y=y, yaw_deg=rot))


def run(args):
    import numpy as np

    from tacsim.mechanics.engine import press
    from tacsim.errors import UserError
    from tacsim.sensors import load_sensor

    from tacsim.limits import STRAIN_WARN, check_finite, label_fields

    for name in ("force", "depth", "x", "y", "rot"):
        if getattr(args, name) is not None:
            check_finite(f"--{name}", getattr(args, name))
    for v in args.shear:
        check_finite("--shear", v)
    if (args.force if args.force is not None else args.depth) < 0:
        raise UserError(f"--{'force' if args.force is not None else 'depth'}: must be >= 0")
    ext = os.path.splitext(args.out)[1].lower()
    if ext not in (".png", ".jpg", ".jpeg"):
        raise UserError(f"--out {args.out!r}: the image must be a .png or .jpg file")
    from tacsim.io import output_path, parse_assignments, write_image

    output_path(args.out)

    sensor = load_sensor(args.sensor, parse_assignments(args.set) or None)
    t0 = time.perf_counter()
    probe_z = probe_heightfield(sensor, args.probe, args.x, args.y, args.rot, args.units)
    res = press(sensor, probe_z, force=args.force, depth=args.depth, shear=tuple(args.shear),
                interface=getattr(args, "interface", None), mu=getattr(args, "friction", None),
                twist_deg=getattr(args, "twist", 0.0))
    t1 = time.perf_counter()
    if not res.force_N > 0 and args.force is not None and args.force > 0:  # before anything is written
        raise UserError(f"--force {args.force:g}: the probe never touches the gel at ({args.x:g}, {args.y:g}) mm, so "
                        f"no force builds up; press inside the gel's footprint (see tacsim sensors --json)")
    img = sensor.render(res, rng=np.random.default_rng(args.seed), noise=not args.no_noise)
    t2 = time.perf_counter()
    write_image(args.out, img)
    out = {"sensor": sensor.name, "probe": args.probe, "x_mm": args.x, "y_mm": args.y,
           "force_N": res.force_N, "depth_mm": res.depth_mm, "contact_area_mm2": res.contact_area_mm2,
           "max_pressure_kPa": res.max_pressure_kPa, "contact": res.force_N > 0,
           **label_fields(sensor, res.depth_mm), "converged": res.converged, "iterations": res.iterations,
           "interface": res.interface, "shear_force_N": list(res.shear_force_N),
           "twist_torque_Nmm": res.twist_torque_Nmm, "stick_ratio": res.stick_ratio, "slip_state": res.slip_state,
           "mechanics_ms": round((t1 - t0) * 1e3, 2), "optics_ms": round((t2 - t1) * 1e3, 2),
           "image": os.path.abspath(args.out)}
    if out["strain_warning"]:
        print(f"warning: strain {out['strain']:.2f} (depth / gel thickness) is above {STRAIN_WARN:g}: beyond the "
              f"range the mechanics is validated for, the force-depth relation is an estimate", file=sys.stderr)
    if not out["contact"]:
        print("no contact: the probe does not reach the gel at this position (force 0)", file=sys.stderr)
    if args.json:
        print(json.dumps(out, allow_nan=False))
    else:
        print(f"{sensor.name}: {args.probe} at ({args.x:.2f}, {args.y:.2f}) mm  force {res.force_N:.3f} N  "
              f"depth {res.depth_mm:.3f} mm  contact {res.contact_area_mm2:.2f} mm^2  "
              f"p_max {res.max_pressure_kPa:.1f} kPa  -> {args.out}")
    return 0 if math.isfinite(res.force_N) else 1
