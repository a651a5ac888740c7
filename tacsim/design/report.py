"""The design comparison's outputs: terminal table, metrics.json, report.md, plots/*.png and gallery.png."""
import json
from pathlib import Path

import numpy as np

from tacsim.io import atomic_write, json_default

# (column, key path in a variant's metrics, unit, which way is better)
COLUMNS = [
    ("contrast@top", ("contrast", -1), "SNR", "higher"),
    ("sensitivity", ("sensitivity_grey_per_N",), "grey/N", "higher"),
    ("depth/N", ("depth_per_N_mm",), "mm/N", "-"),
    ("min force", ("detectable_force_N",), "N", "lower"),
    ("min depth", ("detectable_depth_mm",), "mm", "lower"),
    ("edge spread", ("edge_spread_mm",), "mm", "lower"),
    ("marker shift", ("marker_shift_mm_per_N",), "mm/N", "higher"),
    ("strain@top", ("strain_top",), "", "lower"),
    ("loc err", ("learned", "location_mm"), "mm", "lower"),
    ("force err", ("learned", "force_N"), "N", "lower"),
]


def value(metrics, path):
    v = metrics
    for k in path:
        if v is None:
            return None
        if isinstance(k, int):
            vals = list(v.values())
            v = vals[k] if vals else None
        else:
            v = v.get(k)
    return v


def fmt(v):
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    return f"{v:.3g}" if isinstance(v, float) else str(v)


def not_learned(metrics):
    """The learned errors no better than the mean predictor's: they measure nothing about the design."""
    learned = metrics.get("learned") or {}
    base = learned.get("baseline") or {}
    return [k for k in ("location_mm", "force_N") if k in learned and k in base and learned[k] >= base[k]]


def cell(metrics, path):
    """A table cell: the value, marked when it is a learned error no better than the mean predictor's."""
    text = fmt(value(metrics, path))
    return text + " (not learned)" if path[0] == "learned" and path[-1] in not_learned(metrics) else text


def table(results):
    """Plain-text table, one row per variant."""
    head = ["variant"] + [f"{c} ({u})" if u else c for c, _, u, _ in COLUMNS]
    rows = [[r["variant"]] + [cell(r, p) for _, p, _, _ in COLUMNS] for r in results]
    widths = [max(len(x) for x in col) for col in zip(head, *rows)]
    line = lambda cells: "  ".join(c.ljust(w) for c, w in zip(cells, widths))
    return "\n".join([line(head), line(["-" * w for w in widths])] + [line(r) for r in rows])


def markdown_table(results):
    head = ["variant"] + [f"{c} ({u}, {b})" if u else f"{c} ({b})" for c, _, u, b in COLUMNS]
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in results:
        out.append("| " + " | ".join([r["variant"]] + [cell(r, p) for _, p, _, _ in COLUMNS]) + " |")
    return "\n".join(out)


def factor_lines(results, key):
    """{label: variants sorted by `key`}: one line per combination of the other varied settings (a product of
    factors is not one curve); the label names that combination (None when `key` is the only factor)."""
    others = [k for k in results[0]["settings"] if k != key]
    lines = {}
    for r in results:
        label = ", ".join(f"{k}={r['settings'].get(k)}" for k in others) or None
        lines.setdefault(label, []).append(r)
    return {label: sorted(members, key=lambda r: r["settings"][key]) for label, members in lines.items()}


def plot_metrics(results, out_dir):
    """One figure per varied numeric parameter: every metric against it. Returns the files written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = [k for k in results[0]["settings"] if all(isinstance(r["settings"].get(k), (int, float))
                                                      and not isinstance(r["settings"].get(k), bool) for r in results)]
    files = []
    for key in keys:
        fig, axes = plt.subplots(2, 5, figsize=(17, 6.5))
        lines = factor_lines(results, key)
        for ax, (col, path, unit, better) in zip(axes.ravel(), COLUMNS):
            for g, (label, members) in enumerate(lines.items()):
                xs = [r["settings"][key] for r in members]
                ys = [np.nan if value(r, path) is None else float(value(r, path)) for r in members]
                ax.plot(xs, ys, "o-", color=f"C{g % 10}", label=label)
                if col in ("loc err", "force err"):
                    base = [np.nan if value(r, ("learned", "baseline", path[1])) is None else
                            float(value(r, ("learned", "baseline", path[1]))) for r in members]
                    ax.plot(xs, base, "x--", color=f"C{g % 10}", alpha=0.5,
                            label="mean predictor" if g == 0 else None)
            if col in ("loc err", "force err") or (len(lines) > 1 and col == COLUMNS[0][0]):
                ax.legend(fontsize=6)
            ax.set_title(f"{col} ({better} is better)" if better != "-" else col, fontsize=9)
            ax.set_xlabel(key, fontsize=8)
            ax.set_ylabel(unit, fontsize=8)
            ax.grid(alpha=0.3)
        fig.tight_layout()
        path = Path(out_dir) / "plots" / f"{key.replace('.', '_')}.png"
        path.parent.mkdir(parents=True, exist_ok=True)
        _save(fig, path)
        plt.close(fig)
        files.append(path)
    return files


def gallery(results, images, out_path):
    """Rows: variants; columns: the same presses on each."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cols = sorted({k for imgs in images for k in imgs}, key=lambda k: ["sphere, top force", "punch edge",
                                                                        "shear, markers"].index(k))
    fig, axes = plt.subplots(len(results), len(cols), figsize=(3.2 * len(cols), 2.6 * len(results)), squeeze=False)
    for i, (r, imgs) in enumerate(zip(results, images)):
        for j, c in enumerate(cols):
            ax = axes[i, j]
            ax.axis("off")
            shape = next(iter(imgs.values())).shape if imgs else (1, 1, 3)
            ax.imshow(imgs[c] if c in imgs else np.full(shape, 255, np.uint8))
            if c not in imgs:
                ax.text(0.5, 0.5, "none", transform=ax.transAxes, ha="center", va="center", fontsize=8, color="grey")
            if i == 0:
                ax.set_title(c, fontsize=9)
            if j == 0:
                ax.text(-0.03, 0.5, r["variant"], transform=ax.transAxes, ha="right", va="center", fontsize=8)
    fig.tight_layout()
    _save(fig, out_path)
    plt.close(fig)


def _save(fig, path):
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    atomic_write(path, buf.getvalue())


def write_report(out_dir, base, results, images, settings, seconds):
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    summary = {"base": base, "settings": settings.to_dict(), "seconds": round(seconds, 1), "variants": results}
    atomic_write(out_dir / "metrics.json", json.dumps(summary, indent=1, default=json_default))
    plots = plot_metrics(results, out_dir)
    gallery(results, images, out_dir / "gallery.png")
    lines = [f"# Sensor design comparison: {base}", "",
             f"{len(results)} variants, seed {settings.seed}, " + ("quick settings" if settings.scale != 1 else
                                                                  "full settings") +
             f" (grid and camera x{settings.scale:g}), {seconds:.0f} s.", "",
             markdown_table(results), "",
             "Metrics (same presses on every variant, centred, forces from the base design's range):",
             "- contrast@top: 99th percentile of the largest channel change against the no-contact image, over "
             "the camera noise, for a 2 mm sphere at the top force;",
             "- sensitivity: slope of that change with force; depth/N: indentation per newton;",
             "- min force / depth: the smallest force whose noisy JPEG frame the flat-frame score "
             "(`tacsim flat-filter`, robust) tells from the no-contact frame;",
             "- edge spread: width (FWHM) of the image change across a flat punch's edge;",
             "- marker shift: 95th percentile of the marker dots' image shift per newton of tangential force "
             "(a 0.2 mm sideways shift of the sphere at the middle force, full stick);",
             "- strain@top: indentation / gel thickness at the top force (> 0.3: beyond small-strain elasticity);",
             "- loc err / force err: test errors of a small CNN trained on frames of that variant alone "
             "(the mean predictor's in metrics.json).", ""]
    notes = [f"- {r['variant']}: {n}" for r in results for n in r["notes"]]
    for r in results:
        for k in not_learned(r):
            notes.append(f"- {r['variant']}: learned {k} error {r['learned'][k]:g} is no better than the mean "
                         f"predictor's {r['learned']['baseline'][k]:g}: not learned at these settings (the "
                         f"full settings train on more frames)")
    if notes:
        lines += ["## Warnings", ""] + sorted(set(notes)) + [""]
    for p in plots:
        lines += [f"![metrics against {p.stem}](plots/{p.name})", ""]
    lines += ["## Gallery (same presses on every variant)", "", "![gallery](gallery.png)", ""]
    atomic_write(out_dir / "report.md", "\n".join(lines))
    return summary
