"""The pure parts of the pre-processing benchmark: sources, pooling, the table."""

import numpy as np
import pytest

from services.bench.preprocess import discover, pooled, table_lines
from services.calibration.convert import fit_image
from services.io.calibration import write_calibration
from tests.helpers.scenes import small_rig


def test_fit_image_letterboxes_like_the_pose2sim_videos():
    img = np.full((1920, 1088, 3), 255, np.uint8)
    out = fit_image(img, 1080, 1920)
    assert out.shape == (1920, 1080, 3)
    assert out[:7].max() == 0 and out[-7:].max() == 0 and out[7:-7].min() == 255


def test_discover_finds_sequences_and_pose2sim_projects(tmp_path):
    for name in ("b_seq", "a_seq"):
        write_calibration(small_rig(), tmp_path / name / "calibration.json")
    project = tmp_path / "c_project"
    for sub in ("calibration", "videos"):
        (project / sub).mkdir(parents=True)
    (project / "Config.toml").write_text("")
    (tmp_path / ".hidden").mkdir()
    assert [p.name for p in discover(tmp_path)] == ["a_seq", "b_seq", "c_project"]
    assert discover(tmp_path / "a_seq") == [tmp_path / "a_seq"]
    with pytest.raises(FileNotFoundError, match="no such file or directory"):
        discover(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="holds no sequence"):
        discover(tmp_path / "empty")


def _row(name, frames, n_gt, rate, fp, root, ms):
    return {
        "sequence": name,
        "frames": frames,
        "cameras": 3,
        "true_people": n_gt,
        "detection_rate": rate,
        "false_positives": fp,
        "root_error_cm": {"mean": root, "median": root},
        "ms_per_triplet": ms,
        "cpu_ms_per_triplet": ms,
        "ms_per_triplet_with_warmup": ms,
        "mask_iou_improved": None,
        "mask_iou_raw": None,
        "notes": ["a note"] if name == "a" else [],
    }


def test_pooled_figures_sum_counts_and_weight_means_by_frames_and_matches():
    rows = [_row("a", 10, 10, 1.0, 1, 4.0, 100.0), _row("b", 30, 20, 0.5, 2, 10.0, 200.0)]
    p = pooled(rows)
    assert p["sequence"] == "all (2)" and p["frames"] == 40 and p["true_people"] == 30
    assert p["detection_rate"] == pytest.approx(20 / 30) and p["false_positives"] == 3
    assert p["root_error_cm"]["mean"] == pytest.approx((4.0 * 10 + 10.0 * 10) / 20)
    assert p["ms_per_triplet"] == pytest.approx((100.0 * 10 + 200.0 * 30) / 40)
    assert p["mask_iou_improved"] is None


def test_the_table_has_a_row_per_sequence_the_pooled_row_and_the_notes():
    rows = [_row("a", 10, 10, 1.0, 1, 4.0, 100.0), _row("b", 30, 20, 0.5, 2, 10.0, 200.0)]
    lines = table_lines(rows)
    assert lines[0].split()[:4] == ["sequence", "frames", "cams", "det.rate"]
    assert [line.split()[0] for line in lines[1:4]] == ["a", "b", "all"]
    assert lines[1].split()[:6] == ["a", "10", "3", "1.000", "1", "4.0"]
    assert lines[4] == "  a: a note"
    assert [line.split()[0] for line in table_lines(rows[:1])] == ["sequence", "a", "a:"]
