"""The PS2.0 matching rules on hand-made cases with known true and false positives."""

from __future__ import annotations

import math

import numpy as np
import pytest

from labcl_ros.config import ConfigError
from labcl_ros.evaluation.matching import EvalConfig, greedy_match, match_junctions, match_slots, slot_ends
from labcl_ros.structures import SHAPE_L, SHAPE_T, Junctions

PX = 1.0 / 600.0  # one pixel of a PS2.0 image in normalised units
CONFIG = EvalConfig()


def junctions(points: list[tuple[float, float, float, int, float]]) -> Junctions:
    """(x px, y px, direction deg, shape, score) at 600 x 600."""
    if not points:
        return Junctions.empty()
    x, y, deg, shape, score = (np.array(column, dtype=np.float64) for column in zip(*points))
    return Junctions(x * PX, y * PX, np.radians(deg), shape.astype(np.int64), score)


LABEL = junctions([(300, 300, 90, SHAPE_T, 1.0)])


@pytest.mark.parametrize(("offset_px", "matched"), [(9.9, True), (10.1, False)])
@pytest.mark.parametrize("axis", ["x", "diagonal"])
def test_distance_just_inside_and_outside_ten_pixels(offset_px: float, matched: bool, axis: str) -> None:
    dx = offset_px if axis == "x" else offset_px / math.sqrt(2)
    dy = 0.0 if axis == "x" else offset_px / math.sqrt(2)
    result = match_junctions(junctions([(300 + dx, 300 + dy, 90, SHAPE_T, 0.9)]), LABEL, CONFIG)
    assert result.true_positive.tolist() == [matched]
    assert result.num_labels == 1


@pytest.mark.parametrize(("angle_deg", "matched"), [(29.0, True), (31.0, False), (-29.0, True), (-31.0, False)])
def test_direction_within_thirty_degrees(angle_deg: float, matched: bool) -> None:
    result = match_junctions(junctions([(302, 301, 90 + angle_deg, SHAPE_T, 0.9)]), LABEL, CONFIG)
    assert result.true_positive.tolist() == [matched]


def test_direction_difference_wraps_around_pi() -> None:
    label = junctions([(300, 300, -179, SHAPE_L, 1.0)])
    result = match_junctions(junctions([(300, 300, 179, SHAPE_L, 0.9)]), label, CONFIG)
    assert result.true_positive.tolist() == [True]


def test_wrong_shape_is_no_match() -> None:
    result = match_junctions(junctions([(300, 300, 90, SHAPE_L, 0.9)]), LABEL, CONFIG)
    assert result.true_positive.tolist() == [False]


def test_two_predictions_near_one_label_give_one_true_and_one_false_positive() -> None:
    # The lower-scored prediction is closer, but predictions take labels by descending score.
    predicted = junctions([(301, 300, 90, SHAPE_T, 0.6), (306, 300, 90, SHAPE_T, 0.9)])
    result = match_junctions(predicted, LABEL, CONFIG)
    assert result.matched_label.tolist() == [-1, 0]
    assert result.scores.tolist() == [0.6, 0.9]


def test_a_prediction_between_two_labels_takes_the_nearer_and_leaves_the_other() -> None:
    labels = junctions([(300, 300, 90, SHAPE_T, 1.0), (312, 300, 90, SHAPE_T, 1.0)])
    predicted = junctions([(308, 300, 90, SHAPE_T, 0.9), (303, 300, 90, SHAPE_T, 0.8)])
    result = match_junctions(predicted, labels, CONFIG)
    assert result.matched_label.tolist() == [1, 0]


def test_no_predictions_or_no_labels() -> None:
    assert match_junctions(Junctions.empty(), LABEL, CONFIG).num_labels == 1
    result = match_junctions(junctions([(300, 300, 90, SHAPE_T, 0.9)]), Junctions.empty(), CONFIG)
    assert result.true_positive.tolist() == [False] and result.num_labels == 0


def test_greedy_match_respects_validity_and_uses_each_label_once() -> None:
    valid = np.array([[True, True], [True, False], [True, True]])
    cost = np.array([[0.1, 0.2], [0.0, 0.0], [0.3, 0.1]])
    scores = np.array([0.9, 0.8, 0.7])
    # 0 takes label 0 (cheaper); 1 may only match label 0, which is taken; 2 takes label 1.
    assert greedy_match(valid, cost, scores).tolist() == [0, -1, 1]


# Slot entrances [ax, ay, bx, by] in normalised units.
SLOT = np.array([[200, 150, 200, 300]]) * PX


def test_slot_with_both_ends_within_ten_pixels_matches() -> None:
    predicted = SLOT + np.array([[9.9, 0, 0, -9.9]]) * PX
    assert match_slots(predicted, [0.7], SLOT, CONFIG).true_positive.tolist() == [True]


def test_slot_with_one_end_beyond_ten_pixels_does_not_match() -> None:
    predicted = SLOT + np.array([[0, 0, 10.1, 0]]) * PX
    assert match_slots(predicted, [0.7], SLOT, CONFIG).true_positive.tolist() == [False]


def test_slot_with_ends_swapped_does_not_match() -> None:
    swapped = SLOT[:, [2, 3, 0, 1]]
    result = match_slots(swapped, [0.7], SLOT, CONFIG)
    assert result.true_positive.tolist() == [False]
    assert result.num_labels == 1


def test_duplicate_slot_predictions_count_once() -> None:
    predicted = np.concatenate([SLOT, SLOT + 2 * PX])
    result = match_slots(predicted, [0.5, 0.8], SLOT, CONFIG)
    assert result.matched_label.tolist() == [-1, 0]


def test_slot_ends_follow_the_ordered_pairs() -> None:
    points = junctions([(100, 100, 0, SHAPE_T, 1), (200, 100, 0, SHAPE_T, 1), (300, 100, 0, SHAPE_T, 1)])
    ends = slot_ends(points, np.array([[2, 0]]))
    np.testing.assert_allclose(ends, [[300 * PX, 100 * PX, 100 * PX, 100 * PX]])
    assert slot_ends(points, np.zeros((0, 2))).shape == (0, 4)


def test_mismatched_slot_scores_are_refused() -> None:
    with pytest.raises(ValueError, match="2 scores"):
        match_slots(SLOT, [0.1, 0.2], SLOT, CONFIG)


def test_eval_config_defaults_are_the_protocol_and_bad_values_are_refused() -> None:
    assert CONFIG.max_squared_distance == pytest.approx((10 / 600) ** 2, rel=1e-5)
    assert CONFIG.max_direction_angle == pytest.approx(math.pi / 6)
    CONFIG.validate()
    with pytest.raises(ConfigError, match="score_threshold"):
        EvalConfig(score_threshold=1.5).validate()
    with pytest.raises(ConfigError, match="max_squared_distance"):
        EvalConfig(max_squared_distance=0.0).validate()
