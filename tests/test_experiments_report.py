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
