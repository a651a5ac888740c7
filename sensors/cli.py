"""`tacsim sensors [--json]`: the built-in sensors (or given spec files) with their geometry and gel."""
import json

SUMMARY_KEYS = ("name", "encoder", "geometry", "markers", "image_size", "grid", "dx_mm", "thickness_mm", "E_MPa",
                "nu", "force_range_N", "background", "description")


def add_arguments(p):
    p.add_argument("specs", nargs="*", metavar="NAME|SPEC_FILE",
                   help="sensors to describe (default: all built-ins); a path to a spec .yaml works too")
    p.add_argument("--sensor", nargs="+", default=[], metavar="NAME|SPEC_FILE", dest="sensor",
                   help="the same, spelled as in the other commands")
    p.add_argument("--json", action="store_true", help="print one JSON list of objects instead of a table")


def summary(name_or_path):
    """One sensor's summary as a plain dict (reads and validates the spec; no rendering)."""
    from tacsim.sensors import load_spec
    from tacsim.sensors.geometry import grid_shape

    spec = load_spec(name_or_path)
    gel = spec["gel"]
    bg = spec["optics"]["background"]
    return {
        "name": spec["name"], "encoder": spec["encoder"], "geometry": gel["shape"],
        "markers": spec["markers"] is not None, "image_size": list(spec["camera"]["resolution"]),
        "grid": list(grid_shape(spec)), "dx_mm": spec["mechanics"]["dx_mm"], "thickness_mm": gel["thickness_mm"],
        "E_MPa": gel["E_MPa"], "nu": gel["nu"], "force_range_N": list(spec["mechanics"]["force_range_N"]),
        "background": bg if bg == "render" or bg.startswith("taxim:") else "frame file",
        "description": spec["description"],
    }


def run(args):
    from tacsim.sensors import list_sensors

    rows = [summary(n) for n in (list(args.specs) + list(args.sensor) or list_sensors())]
    if args.json:
        print(json.dumps(rows, indent=1))
        return 0
    head = ["name", "encoder", "geometry", "markers", "image HxW", "grid", "gel h (mm)", "E (MPa)", "nu",
            "force (N)", "background"]
    table = [[r["name"], r["encoder"], r["geometry"], "yes" if r["markers"] else "no",
              "x".join(map(str, r["image_size"])), "x".join(map(str, r["grid"])), f"{r['thickness_mm']:g}",
              f"{r['E_MPa']:g}", f"{r['nu']:g}", "-".join(f"{f:g}" for f in r["force_range_N"]), r["background"]]
             for r in rows]
    widths = [max(len(str(x)) for x in col) for col in zip(head, *table)]
    for line in [head] + table:
        print("  ".join(str(x).ljust(w) for x, w in zip(line, widths)).rstrip())
    return 0
