"""Position-only junction scoring on hand-made cases: the 10 px radius, one to one, greedy by score,
the boundary band, per-drive rows."""

from __future__ import annotations

import numpy as np
import pytest

from labcl_ros.config import ConfigError, DetectorConfig
from labcl_ros.evaluation import (
    PositionConfig,
    format_positions,
    in_band,
    match_positions,
    position_summary_dict,
    summarise_positions,
    summarise_positions_by_group,
)

CONFIG = PositionConfig()


def point(p: object) -> np.ndarray:
    return np.asarray(p, dtype=np.float64).reshape(-1, 2)


def test_defaults_follow_the_decoder() -> None:
    assert CONFIG.boundary == DetectorConfig().decode.boundary
    assert CONFIG.band_px == pytest.approx(40.0) and CONFIG.max_distance_px == 10.0


def test_exact_match() -> None:
    result = match_positions(point([[50, 300]]), [0.9], point([[50, 300]]))
    assert result.match.matched_label.tolist() == [0] and result.match.num_labels == 1
    summary = summarise_positions([result], 0.5)
    assert summary.junctions.operating.precision == 1.0 and summary.junctions.operating.recall == 1.0


def test_the_radius_is_10_px() -> None:
    label = point([[100, 300]])
    assert match_positions(point([[100 + 9.9, 300]]), [1.0], label).match.matched_label[0] == 0
    assert match_positions(point([[100, 300 + 10.1]]), [1.0], label).match.matched_label[0] == -1
    diagonal = 9.9 / np.sqrt(2)  # Euclidean, not per axis
    assert match_positions(point([[100 + diagonal, 300 + diagonal]]), [1.0], label).match.matched_label[0] == 0
    assert match_positions(point([[108, 308]]), [1.0], label).match.matched_label[0] == -1  # 11.3 px


def test_one_to_one_two_predictions_near_one_label() -> None:
    result = match_positions(point([[100, 300], [103, 300]]), [0.9, 0.8], point([[101, 300]]))
    assert result.match.matched_label.tolist() == [0, -1]
    point_ = summarise_positions([result], 0.0).junctions.operating
    assert (point_.true_positives, point_.false_positives, point_.false_negatives) == (1, 1, 0)


def test_greedy_by_score_not_by_distance() -> None:
    # The far prediction scores higher, so it takes the label though the other is closer.
    result = match_positions(point([[100, 300], [108, 300]]), [0.6, 0.95], point([[101, 300]]))
    assert result.match.matched_label.tolist() == [-1, 0]
    # Each prediction takes its nearest free label.
    result = match_positions(point([[100, 300]]), [0.9], point([[107, 300], [102, 300]]))
    assert result.match.matched_label.tolist() == [1]
    # Above a threshold the counted matches are those of the high-scoring predictions.
    high = summarise_positions([match_positions(point([[100, 300], [108, 300]]), [0.6, 0.95],
                                                point([[101, 300]]))], 0.9).junctions.operating
    assert (high.true_positives, high.false_positives) == (1, 0)


def test_boundary_band_leaves_labels_and_predictions_out() -> None:
    # 40 px of 600: v < 40 or v > 560 is in the band, the decoder's own test.
    assert in_band(np.array([39.9, 40.0, 300.0, 560.0, 560.1]), CONFIG).tolist() == [True, False, False, False, True]
    labels = point([[50, 10], [60, 300], [70, 590]])
    predictions = point([[50, 12], [60, 301], [120, 5]])
    result = match_positions(predictions, [0.9, 0.9, 0.9], labels)
    assert result.match.num_labels == 1 and result.excluded_labels == 2
    assert result.match.matched_label.tolist() == [0] and len(result.excluded_scores) == 2
    summary = summarise_positions([result], 0.5)
    operating = summary.junctions.operating
    assert operating.precision == 1.0 and operating.recall == 1.0
    assert summary.excluded_labels == 2 and summary.excluded_predictions == 2
    assert summarise_positions([result], 0.95).excluded_predictions == 0  # band predictions below threshold
    # Another decode.boundary moves the band.
    wide = PositionConfig(boundary=0.1)
    assert match_positions(predictions, [0.9] * 3, labels, wide).match.num_labels == 1
    none = PositionConfig(boundary=0.0)
    assert match_positions(predictions, [0.9] * 3, labels, none).match.num_labels == 3


def test_empty_sides() -> None:
    nothing = match_positions(point([]), [], point([[10, 300]]))
    assert nothing.match.num_labels == 1 and len(nothing.match.scores) == 0
    unlabelled = match_positions(point([[10, 300]]), [0.9], point([]))
    assert unlabelled.match.matched_label.tolist() == [-1]
    summary = summarise_positions([nothing, unlabelled], 0.5)
    assert summary.junctions.operating.precision == 0.0 and summary.junctions.operating.recall == 0.0
    with pytest.raises(ValueError, match="2 predicted points but 1 scores"):
        match_positions(point([[1, 50], [2, 50]]), [0.5], point([]))
    with pytest.raises(ConfigError):
        PositionConfig(boundary=0.5).validate()


def test_per_drive_rows_and_the_report() -> None:
    results = [
        match_positions(point([[50, 100], [50, 200]]), [0.9, 0.9], point([[50, 101], [50, 400]]),
                        name="1", group="Oblique/d_R"),
        match_positions(point([[50, 400]]), [0.9], point([[50, 400], [60, 10]]), name="2", group="Oblique/d_R"),
        match_positions(point([[80, 300]]), [0.99], point([[80, 300]]), name="3", group="Grass/g_L"),
    ]
    overall = summarise_positions(results, 0.5)
    groups = summarise_positions_by_group(results, 0.5)
    assert list(groups) == ["Grass/g_L", "Oblique/d_R"]  # sorted
    oblique = groups["Oblique/d_R"].junctions.operating
    # Image 1 misses its (50, 400); image 2's (60, 10) is in the band and not counted.
    assert (oblique.true_positives, oblique.false_positives, oblique.false_negatives) == (2, 1, 1)
    assert groups["Oblique/d_R"].num_images == 2 and groups["Oblique/d_R"].excluded_labels == 1
    assert groups["Grass/g_L"].junctions.operating.recall == 1.0
    o = overall.junctions.operating
    assert (o.true_positives, o.false_positives, o.false_negatives) == (3, 1, 1)
    data = position_summary_dict(overall, groups, CONFIG)
    assert data["overall"]["precision"] == pytest.approx(0.75) and data["overall"]["recall"] == pytest.approx(0.75)
    assert data["overall"]["excluded_labels"] == 1 and data["band_px"] == pytest.approx(40)
    assert sum(g["true_positives"] for g in data["groups"].values()) == data["overall"]["true_positives"]
    text = format_positions(overall, groups, CONFIG)
    lines = text.splitlines()
    assert "within 10 px" in lines[0] and "score >= 0.5" in lines[0]
    assert "40 px of the top or bottom edge" in lines[1] and "left out" in lines[1]
    rows = {line.split()[0]: line.split() for line in lines[2:] if line and not line.startswith("-")}
    assert rows["Oblique/d_R"][1:7] == ["2", "3", "3", "2", "1", "1"]
    assert rows["overall"][7:9] == ["0.750", "0.750"]
    assert set(rows) == {"drive", "Grass/g_L", "Oblique/d_R", "overall"}
