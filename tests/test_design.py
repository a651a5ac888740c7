"""`tacsim design`: a 2-variant quick sweep of the gel thickness whose metrics move the way the physics says."""
import json

from tacsim.cli import main as tacsim
from tacsim.limits import STRAIN_WARN


def test_quick_thickness_sweep_report_and_trends(tmp_path, capsys):
    out = tmp_path / "design"
    assert tacsim(["design", "--sensor", "mini", "--vary", "gel.thickness_mm=1.5,4", "--quick", "--out", str(out),
                   "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)  # --json: pure JSON on stdout
    for f in ("report.md", "metrics.json", "gallery.png", "plots/gel_thickness_mm.png"):
        assert (out / f).stat().st_size > 0, f
    thin, thick = summary["variants"]
    assert thin["settings"] == {"gel.thickness_mm": 1.5} and thick["settings"] == {"gel.thickness_mm": 4}
    # a thicker (more compliant) layer: deeper per newton, more image change per newton, a blurrier edge, and
    # a smaller strain at the same top force
    assert thick["depth_per_N_mm"] > 1.3 * thin["depth_per_N_mm"]
    assert thick["sensitivity_grey_per_N"] > thin["sensitivity_grey_per_N"]
    assert thick["edge_spread_mm"] > 1.1 * thin["edge_spread_mm"]
    assert thick["strain_top"] < 0.8 * thin["strain_top"]
    assert thin["strain_warning"] == (thin["strain_top"] > STRAIN_WARN) and not thick["strain_warning"]
    for v in (thin, thick):
        assert 0 < v["detectable_force_N"] < 1.5 and v["marker_shift_mm_per_N"] > 0 and v["shear_force_N"] > 0
        assert v["learned"]["location_mm"] < 0.7 * v["learned"]["baseline"]["location_mm"]  # it learned where
    assert "gel.thickness_mm=1.5" in (out / "report.md").read_text()
    # each variant was saved as it finished: the same command again resumes and measures nothing (issue 21, 6)
    assert len(list((out / "variants").glob("*.npz"))) == 2
    assert tacsim(["design", "--sensor", "mini", "--vary", "gel.thickness_mm=1.5,4", "--quick", "--out", str(out),
                   "--json"]) == 0
    cap = capsys.readouterr()
    assert "2 already measured" in cap.err and json.loads(cap.out)["variants"] == summary["variants"]


def test_two_factors_plot_one_line_per_level_and_say_what_was_not_learned():
    """Issue 21, item 13: a product of factors is drawn as one line per level of the other factor, and a learned
    error that loses to the mean predictor is marked in the tables."""
    from tacsim.design.report import cell, factor_lines, not_learned

    results = [{"variant": f"E={e}, m={m}", "settings": {"gel.E_MPa": e, "markers": m},
                "learned": {"location_mm": 1.0, "force_N": 1.1, "baseline": {"location_mm": 6.0, "force_N": 0.8}}}
               for m in (None, "default") for e in (0.6, 0.3)]
    lines = factor_lines(results, "gel.E_MPa")
    assert list(lines) == ["markers=None", "markers=default"]
    assert all([r["settings"]["gel.E_MPa"] for r in v] == [0.3, 0.6] for v in lines.values())
    assert list(factor_lines(results[:2], "gel.E_MPa")) == ["markers=None"]
    assert not_learned(results[0]) == ["force_N"]
    assert cell(results[0], ("learned", "force_N")) == "1.1 (not learned)"
    assert cell(results[0], ("learned", "location_mm")) == "1"


def test_bad_variation_is_one_clear_line(tmp_path, capsys):
    for argv, expected in [(["--vary", "gel.thickness_mm"], "KEY=V1,V2"),
                           (["--vary", "gel.thickness_mm=-1,2"], "gel.thickness_mm"),
                           (["--vary", "gel.no_such=1,2"], "no_such")]:
        capsys.readouterr()
        assert tacsim(["design", "--sensor", "mini", "--quick", "--out", str(tmp_path / "d"), *argv]) == 2
        err = capsys.readouterr().err
        assert err.startswith("error: ") and expected in err and "Traceback" not in err, err
        assert not (tmp_path / "d").exists()
