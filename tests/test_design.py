"""`tacsim design`: a 2-variant quick sweep of the gel thickness whose metrics move the way the physics says."""
import json

from tacsim.cli import main as tacsim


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
    assert thin["strain_warning"]  # 1.5 mm of gel pressed 1 mm deep at 5 N
    for v in (thin, thick):
        assert 0 < v["detectable_force_N"] < 1.5 and v["marker_shift_mm_per_N"] > 0 and v["shear_force_N"] > 0
        assert v["learned"]["location_mm"] < 0.7 * v["learned"]["baseline"]["location_mm"]  # it learned where
    assert "gel.thickness_mm=1.5" in (out / "report.md").read_text()


def test_bad_variation_is_one_clear_line(tmp_path, capsys):
    for argv, expected in [(["--vary", "gel.thickness_mm"], "KEY=V1,V2"),
                           (["--vary", "gel.thickness_mm=-1,2"], "gel.thickness_mm"),
                           (["--vary", "gel.no_such=1,2"], "no_such")]:
        capsys.readouterr()
        assert tacsim(["design", "--sensor", "mini", "--quick", "--out", str(tmp_path / "d"), *argv]) == 2
        err = capsys.readouterr().err
        assert err.startswith("error: ") and expected in err and "Traceback" not in err, err
        assert not (tmp_path / "d").exists()
