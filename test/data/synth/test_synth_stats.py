"""Label statistics (labcl_ros/data/synth/stats.py) on labels whose figures are known by hand."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from labcl_ros.data.synth.stats import LENGTH_EDGES, ORIENTATION_EDGES, collect_stats, format_stats

REAL_SAMPLES = Path(__file__).resolve().parents[3].parent / "shared" / "real_samples"


def _write(folder: Path, name: str, label: dict) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / f"{name}.json").write_text(json.dumps(label))
    (folder / f"{name}.jpg").write_bytes(b"")  # find_samples pairs labels with images by name


def test_hand_made_labels(tmp_path: Path) -> None:
    training = tmp_path / "training"
    # A vertical perpendicular slot (150 px, entrance pointing down: 90 degrees), T then L at b.
    _write(training, "a", {"marks": [[100.5, 100.5, 150.5, 100.5, 0], [100.5, 250.5, 100.5, 200.5, 1],
                                      [500.5, 500.5, 450.5, 500.5, 0]],
                           "slots": [[1, 2, 1, 90]]})
    # One junction and no slot.
    _write(training, "b", {"marks": [[300.5, 60.5, 300.5, 110.5, 0]], "slots": []})
    stats = collect_stats(tmp_path, "training")
    assert stats.images == 2
    assert sorted(stats.junction_counts) == [1, 3]
    assert stats.slot_counts == [1, 0]
    assert stats.lengths == pytest.approx([150.0])
    assert stats.orientations == pytest.approx([90.0])
    assert stats.end_shapes == {"TT": 0, "TL": 1, "LT": 0, "LL": 0}
    assert stats.unpaired == 2
    assert stats.closest == pytest.approx([150.0])
    assert stats.junction_cells == 4 and stats.l_cells == 1
    report = format_stats(stats)
    length_row = next(line for line in report.splitlines() if line.startswith("  share") and "36.0" in line)
    shares = [float(v) for v in length_row.split()[2:]]
    assert len(shares) == 2 * (len(LENGTH_EDGES) - 1)
    assert shares[1] == 100.0  # 150 px falls in the 140..160 bin, beside PS2.0's 36.0 %
    orientation = next(line for line in report.splitlines() if line.startswith("entrance orientation"))
    ours = [float(v) for v in orientation.split()[5:5 + len(ORIENTATION_EDGES) - 1]]
    assert ours[6] == 100.0 and sum(ours) == 100.0  # 90 degrees falls in the 90..105 bin


@pytest.mark.skipif(not REAL_SAMPLES.is_dir(), reason="real PS2.0 samples not available")
def test_real_ps2_samples(tmp_path: Path) -> None:
    training = tmp_path / "training"
    training.mkdir()
    for path in REAL_SAMPLES.glob("*.json"):
        shutil.copy(path, training / path.name)
        (training / path.with_suffix(".jpg").name).write_bytes(b"")
    stats = collect_stats(tmp_path, "training")
    assert sorted(stats.junction_counts) == [2, 3, 4]
    assert sorted(stats.slot_counts) == [1, 2, 3]
    assert stats.end_shapes == {"TT": 4, "TL": 1, "LT": 1, "LL": 0}
    assert stats.unpaired == 0
