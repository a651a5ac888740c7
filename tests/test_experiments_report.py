"""experiments/report.py: the numbers the report derives from eval rows (metric, direction, gain over scratch)."""
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))
import report  # noqa: E402


def test_gain_is_positive_when_the_pretrained_arm_is_better_in_either_direction():
    cls_scr = [{"top1": 0.40}, {"top1": 0.60}]
    cls_pre = [{"top1": 0.75}, {"top1": 0.75}]
    assert report.metric_of(cls_scr[0]) == ("top-1", 0.40, True)
    assert report.gain(cls_pre, cls_scr) == pytest.approx(0.5)            # 75% vs 50%: +50%
    pose_scr = [{"rmse_mm": 10.0, "baseline_rmse_mm": 12.0}, {"rmse_mm": 12.0, "baseline_rmse_mm": 12.0}]
    pose_pre = [{"rmse_mm": 8.8, "baseline_rmse_mm": 12.0}]
    assert report.metric_of(pose_scr[0])[2] is False
    assert report.gain(pose_pre, pose_scr) == pytest.approx(0.2)          # 8.8 vs 11 mm: 20% lower
    assert report.mean_std(cls_scr) == "50.0 ± 14.1%"
    assert report.mean_std(pose_scr) == "11.00 ± 1.41"
    assert report.baseline(pose_scr) == "12.00 (dataset mean)" and "chance" in report.baseline(cls_scr)


def test_the_report_shows_which_pretraining_tasks_were_not_learnt(tmp_path):
    """Phase II's tasks each against their baseline (a classifier at chance is marked, not averaged away), and
    phase I's error on contact and flat patches and of its print-locating pretext."""
    import json
    from types import SimpleNamespace

    runs = tmp_path / "runs"
    for name, rows in (("mae_tiny_m80", [{"dataset": "cnc_mini", "loss": 0.93, "objective_contact": 0.97,
                                          "objective_flat": 3.9, "locate": 0.4}]),
                       ("multitask_tiny_m80", [
                           {"dataset": "cnc_mini", "task": "cls_cnc", "top1": 0.19},
                           {"dataset": "cnc_mini", "task": "pose_estimation_3d", "rmse_mm": 2.0,
                            "baseline_rmse_mm": 8.1},
                           {"dataset": "cnc_mini", "task": "force", "rmse": 0.98, "baseline_rmse": 1.02,
                            "unit": "N"}])):
        (runs / name).mkdir(parents=True)
        (runs / name / "eval.json").write_text(json.dumps(rows))
    ex = SimpleNamespace(out=tmp_path, s={"size": "tiny", "mae_steps": 500, "multitask_steps": 1200},
                         plan={"mae_loss": "print", "mae_locate": 3}, figures=tmp_path / "figures")
    lines = []
    report.pretraining_section(ex, lines, lambda p: str(p))
    text = "\n".join(lines)
    assert "| cnc_mini | 0.930 | 0.970 | 3.90 | 0.400 |" in text and "`locate: 3`" in text
    assert "| cnc_mini | cls_cnc | top-1 19.0% | 16.7% | **no** |" in text
    assert "| cnc_mini | pose_estimation_3d | RMSE 2.00 mm | 8.10 | yes |" in text
    assert "| cnc_mini | force | RMSE 0.98 N | 1.02 | **no** |" in text
