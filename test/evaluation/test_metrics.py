"""Precision, recall, PR curve, 11-point AP and per-category pooling on hand-made results."""

from __future__ import annotations

import numpy as np
import pytest

from labcl_ros.data.labels import GroundTruth
from labcl_ros.evaluation.matching import EvalConfig, MatchResult, match_junctions
from labcl_ros.evaluation.metrics import (
    PRCurve,
    average_precision,
    evaluate_image,
    operating_point,
    pr_curve,
    summarise,
    summarise_by_category,
)
from labcl_ros.structures import SHAPE_L, SHAPE_T, Junctions

PX = 1.0 / 600.0


def result(scores: list[float], true_positive: list[bool], num_labels: int) -> MatchResult:
    matched = np.where(true_positive, np.arange(len(scores)), -1) if scores else np.zeros(0, np.int64)
    return MatchResult(np.array(scores, dtype=np.float64), np.asarray(matched, dtype=np.int64), num_labels)


# TP 0.9, FP 0.8, TP 0.7, FP 0.6 against four labels.
HAND_MADE = result([0.6, 0.9, 0.7, 0.8], [False, True, True, False], 4)


def test_operating_point_counts_and_rates() -> None:
    point = operating_point(HAND_MADE, 0.7)
    assert (point.true_positives, point.false_positives, point.false_negatives) == (2, 1, 2)
    assert point.precision == pytest.approx(2 / 3)
    assert point.recall == pytest.approx(0.5)
    # The threshold is inclusive, as DMPR-PS's `>=`.
    assert operating_point(HAND_MADE, 0.9).true_positives == 1


def test_operating_point_without_predictions_or_labels_is_undefined_not_perfect() -> None:
    point = operating_point(HAND_MADE, 0.95)
    assert point.precision is None and point.recall == 0.0 and point.false_negatives == 4
    assert operating_point(result([0.5], [False], 0), 0.1).recall is None


def test_pr_curve_on_a_hand_made_ranking() -> None:
    curve = pr_curve(HAND_MADE)
    np.testing.assert_allclose(curve.thresholds, [0.9, 0.8, 0.7, 0.6])
    np.testing.assert_allclose(curve.precision, [1.0, 0.5, 2 / 3, 0.5])
    np.testing.assert_allclose(curve.recall, [0.25, 0.25, 0.5, 0.5])


def test_equal_scores_form_one_curve_point() -> None:
    curve = pr_curve(result([0.5, 0.5, 0.4], [True, False, True], 2))
    np.testing.assert_allclose(curve.thresholds, [0.5, 0.4])
    np.testing.assert_allclose(curve.precision, [0.5, 2 / 3])
    np.testing.assert_allclose(curve.recall, [0.5, 1.0])


def test_eleven_point_ap_of_the_hand_made_curve() -> None:
    # Best precision at recall >= r: 1 for r in 0, 0.1, 0.2; 2/3 for 0.3 to 0.5; 0 above 0.5.
    assert average_precision(pr_curve(HAND_MADE)) == pytest.approx((3 * 1.0 + 3 * 2 / 3) / 11)


def test_ap_reaches_a_recall_level_exactly() -> None:
    # Recall 3/10 must count for the 0.3 level (np.linspace's 0.30000000000000004 would miss it).
    curve = PRCurve(np.array([0.9]), np.array([1.0]), np.array([3 / 10]))
    assert average_precision(curve) == pytest.approx(4 / 11)


def test_ap_of_perfect_and_empty_rankings() -> None:
    assert average_precision(pr_curve(result([0.9, 0.8], [True, True], 2))) == pytest.approx(1.0)
    assert average_precision(pr_curve(result([], [], 3))) == 0.0


def test_operating_points_equal_a_matching_redone_above_each_threshold() -> None:
    """Greedy matching by descending score makes every threshold's matches a prefix of the whole."""
    rng = np.random.default_rng(3)
    config = EvalConfig()
    for _ in range(20):
        labels = Junctions(rng.uniform(0.3, 0.32, 5), rng.uniform(0.3, 0.32, 5), rng.uniform(-0.3, 0.3, 5),
                           rng.integers(0, 2, 5), np.ones(5))
        predicted = Junctions(rng.uniform(0.29, 0.33, 12), rng.uniform(0.29, 0.33, 12),
                              rng.uniform(-0.6, 0.6, 12), rng.integers(0, 2, 12), rng.uniform(0, 1, 12))
        whole = match_junctions(predicted, labels, config)
        assert whole.true_positive.any()
        for threshold in (0.2, 0.5, 0.8):
            kept = predicted.select(np.nonzero(predicted.score >= threshold)[0])
            redone = match_junctions(kept, labels, config)
            assert operating_point(whole, threshold).true_positives == int(redone.true_positive.sum())


def junctions(points: list[tuple[float, float, float, int, float]]) -> Junctions:
    x, y, deg, shape, score = (np.array(column, dtype=np.float64) for column in zip(*points))
    return Junctions(x * PX, y * PX, np.radians(deg), shape.astype(np.int64), score)


# Two junctions of one perpendicular slot (a above b on the left of the car), as labels.
TRUTH = GroundTruth(junctions([(150, 200, 0, SHAPE_T, 1), (150, 360, 0, SHAPE_T, 1)]), np.array([[0, 1]]))


def image(name: str, category: str | None, shift_px: float, shape: int = SHAPE_T) -> object:
    predicted = junctions([(150 + shift_px, 200, 0, shape, 0.9), (150, 360, 0, SHAPE_T, 0.8)])
    return evaluate_image(name, predicted, np.array([[0, 1]]), np.array([0.8]), TRUTH, EvalConfig(), category)


def test_evaluate_image_matches_junctions_and_slots() -> None:
    good = image("good", None, 2.0)
    assert good.junctions.true_positive.tolist() == [True, True]
    assert good.slots.true_positive.tolist() == [True]
    far = image("far", None, 15.0)
    assert far.junctions.true_positive.tolist() == [False, True]
    assert far.slots.true_positive.tolist() == [False]
    wrong_shape = image("shape", None, 0.0, SHAPE_L)
    assert wrong_shape.junctions.true_positive.tolist() == [False, True]
    assert wrong_shape.slots.true_positive.tolist() == [True]  # slots only look at the ends


def test_summaries_pool_overall_and_per_category() -> None:
    images = [image("a", "indoor", 2.0), image("b", "indoor", 15.0), image("c", "outdoor", 2.0),
              image("d", None, 15.0)]
    overall = summarise(images, 0.5)
    assert overall.num_images == 4
    assert (overall.junctions.operating.true_positives, overall.junctions.operating.false_positives) == (6, 2)
    assert overall.junctions.num_labels == 8
    assert overall.slots.operating.recall == pytest.approx(0.5)
    by_category = summarise_by_category(images, 0.5)
    assert list(by_category) == ["indoor", "outdoor"]  # the uncategorised image is in no row
    indoor, outdoor = by_category["indoor"], by_category["outdoor"]
    assert indoor.num_images == 2 and outdoor.num_images == 1
    assert indoor.junctions.operating.precision == pytest.approx(3 / 4)
    assert indoor.slots.operating.recall == pytest.approx(0.5)
    assert outdoor.slots.operating.precision == 1.0 and outdoor.slots.average_precision == pytest.approx(1.0)
    # At a threshold above every slot score nothing is predicted.
    assert summarise(images, 0.85).slots.operating.precision is None


def test_summary_of_images_without_labels_has_no_ap() -> None:
    empty = GroundTruth(Junctions.empty(), np.zeros((0, 2), np.int64))
    lonely = evaluate_image("x", junctions([(100, 100, 0, SHAPE_T, 0.7)]), np.zeros((0, 2)), np.zeros(0), empty,
                            EvalConfig())
    summary = summarise([lonely], 0.5)
    assert summary.junctions.average_precision is None
    assert summary.junctions.operating.false_positives == 1
