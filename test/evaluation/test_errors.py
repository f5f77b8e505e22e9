"""The classes of missed and false junctions, on hand-made cases at the 600 px scale."""

from __future__ import annotations

import math

import numpy as np

from labcl_ros.evaluation.errors import JunctionErrors, format_errors, junction_errors
from labcl_ros.evaluation.matching import EvalConfig, match_junctions
from labcl_ros.structures import SHAPE_L, SHAPE_T, Junctions

CONFIG = EvalConfig(score_threshold=0.5)


def junctions(rows: list[tuple[float, float, float, int, float]]) -> Junctions:
    """Rows of (x px, y px, direction degrees, shape, score)."""
    if not rows:
        return Junctions.empty()
    x, y, direction, shape, score = (np.array(column, dtype=np.float64) for column in zip(*rows))
    return Junctions(x / 600, y / 600, np.radians(direction), shape.astype(np.int64), score)


def errors(predicted: Junctions, labelled: Junctions, config: EvalConfig = CONFIG,
           contrast: np.ndarray | None = None) -> JunctionErrors:
    return junction_errors(predicted, labelled, match_junctions(predicted, labelled, config), config, contrast)


def test_each_miss_and_each_false_detection_gets_its_class() -> None:
    labelled = junctions([
        (100, 100, 0, SHAPE_T, 1),  # found exactly
        (300, 100, 0, SHAPE_T, 1),  # nothing near: not found
        (100, 300, 0, SHAPE_T, 1),  # a detection 15 px away: misplaced
        (300, 300, 0, SHAPE_T, 1),  # 3 px away, direction 40 degrees off
        (500, 300, 0, SHAPE_T, 1),  # 3 px away, the other shape
        (500, 500, 0, SHAPE_T, 1),  # a below-threshold detection only: not found
    ])
    predicted = junctions([
        (100, 100, 0, SHAPE_T, 0.9),
        (115, 300, 0, SHAPE_T, 0.9),
        (303, 300, 40, SHAPE_T, 0.9),
        (503, 300, 0, SHAPE_L, 0.9),
        (500, 500, 0, SHAPE_T, 0.4),
        (450, 100, 0, SHAPE_T, 0.9),  # no label within 20 px
    ])
    found = errors(predicted, labelled)
    assert (found.missed_not_found, found.missed_misplaced, found.missed_direction, found.missed_shape,
            found.missed_taken) == (2, 1, 1, 1, 0)
    assert (found.false_no_label_near, found.false_misplaced, found.false_at_a_label) == (1, 1, 2)
    # The classes add up to the operating point's counts.
    match = match_junctions(predicted, labelled, CONFIG)
    kept = predicted.score >= CONFIG.score_threshold
    assert found.false == int(np.sum(kept & ~match.true_positive))
    assert found.missed == len(labelled) - int(np.sum(kept & match.true_positive))


def test_two_labels_within_reach_of_one_detection_leave_one_taken() -> None:
    labelled = junctions([(100, 100, 0, SHAPE_T, 1), (106, 100, 0, SHAPE_T, 1)])
    predicted = junctions([(103, 100, 0, SHAPE_T, 0.9)])
    found = errors(predicted, labelled)
    assert found.missed == found.missed_taken == 1 and found.false == 0


def test_empty_sides_and_the_sum() -> None:
    nothing = errors(junctions([]), junctions([(100, 100, 0, SHAPE_T, 1)]))
    unlabelled = errors(junctions([(100, 100, 0, SHAPE_T, 0.9)]), junctions([]))
    assert nothing == JunctionErrors(missed_not_found=1, border_over_100px_labels=1, border_over_100px_missed=1)
    assert unlabelled == JunctionErrors(false_no_label_near=1)
    total = nothing + unlabelled
    assert (total.missed, total.false) == (1, 1)
    assert errors(junctions([]), junctions([])) == JunctionErrors()


def test_the_report_names_the_distances_of_the_config() -> None:
    wide = EvalConfig(max_squared_distance=(15 / 600) ** 2, max_direction_angle=math.radians(30))
    text = format_errors(JunctionErrors(missed_misplaced=2, false_at_a_label=1), wide)
    assert "missed junctions 2:" in text and "2 found 15 to 30 px away" in text
    assert "false junctions 1:" in text and "1 at a label" in text


def test_misses_are_counted_by_the_labels_distance_from_the_border() -> None:
    labelled = junctions([
        (45, 300, 0, SHAPE_T, 1),  # 45 px from the left border: missed
        (300, 550, 0, SHAPE_T, 1),  # 50 px from the bottom: found
        (300, 80, 0, SHAPE_T, 1),  # 80 px from the top: missed
        (300, 300, 0, SHAPE_T, 1),  # the middle: found
        (100, 300, 0, SHAPE_T, 1),  # exactly 100 px: the outer band, missed
    ])
    predicted = junctions([(300, 550, 0, SHAPE_T, 0.9), (300, 300, 0, SHAPE_T, 0.9)])
    found = errors(predicted, labelled)
    assert (found.border_under_60px_labels, found.border_under_60px_missed) == (2, 1)
    assert (found.border_60_to_100px_labels, found.border_60_to_100px_missed) == (1, 1)
    assert (found.border_over_100px_labels, found.border_over_100px_missed) == (2, 1)
    assert found.missed == 3
    text = format_errors(found, CONFIG)
    assert "missed by distance from the border: under 60 px 1 of 2 (50.0 %), 60 to 100 px 1 of 1 (100.0 %)" in text
    assert "100 px and more 1 of 2 (50.0 %)" in text
    assert "60 to 100 px 0 of 0," in format_errors(JunctionErrors(), CONFIG)


def test_misses_are_counted_by_the_paint_contrast_when_it_was_measured() -> None:
    labelled = junctions([(100, 100, 0, SHAPE_T, 1), (300, 300, 0, SHAPE_T, 1), (500, 300, 0, SHAPE_T, 1),
                          (300, 500, 0, SHAPE_T, 1)])
    predicted = junctions([(100, 100, 0, SHAPE_T, 0.9), (300, 500, 0, SHAPE_T, 0.9)])
    found = errors(predicted, labelled, contrast=np.array([10.0, 19.9, 20.0, 55.0]))
    assert found.by_contrast == ((2, 1), (1, 1), (1, 0))  # 20 itself is the middle band
    text = format_errors(found, CONFIG)
    assert ("missed by paint contrast (grey levels): under 20 1 of 2 (50.0 %), 20 to 40 1 of 1 (100.0 %), "
            "40 and more 0 of 1 (0.0 %)") in text
    without = errors(predicted, labelled)
    assert without.by_contrast == ((0, 0), (0, 0), (0, 0)) and without.missed == found.missed
    assert "paint contrast" not in format_errors(without, CONFIG)
