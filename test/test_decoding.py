"""Decoding and DMPR-PS NMS on hand-made G x G prediction maps."""

from __future__ import annotations

import math

import numpy as np
import pytest

from labcl_ros.config import DecodeConfig
from labcl_ros.decoding import decode_junctions, non_maximum_suppression
from labcl_ros.model.network import PRED_COS, PRED_SCORE, PRED_SHAPE, PRED_SIN, PRED_X, PRED_Y
from labcl_ros.structures import SHAPE_L, SHAPE_T, Junctions


def empty_map(grid: int = 16) -> np.ndarray:
    prediction = np.zeros((6, grid, grid), dtype=np.float64)
    prediction[PRED_COS] = 1.0
    return prediction


def put(prediction: np.ndarray, row: int, col: int, score: float, x: float = 0.5, y: float = 0.5,
        direction: float = 0.0, l_prob: float = 0.0) -> None:
    prediction[:, row, col] = 0.0
    prediction[PRED_SCORE, row, col] = score
    prediction[PRED_SHAPE, row, col] = l_prob
    prediction[PRED_X, row, col] = x
    prediction[PRED_Y, row, col] = y
    prediction[PRED_COS, row, col] = math.cos(direction)
    prediction[PRED_SIN, row, col] = math.sin(direction)


def dmpr_reference(prediction: np.ndarray, config: DecodeConfig) -> list[tuple[float, float, float, float, int]]:
    """DMPR-PS `get_predicted_points` and `non_maximum_suppression`, loop for loop."""
    points = []
    for i in range(prediction.shape[1]):
        for j in range(prediction.shape[2]):
            if prediction[PRED_SCORE, i, j] >= config.score_threshold:
                xval = (j + prediction[PRED_X, i, j]) / prediction.shape[2]
                yval = (i + prediction[PRED_Y, i, j]) / prediction.shape[1]
                if not (config.boundary <= xval <= 1 - config.boundary
                        and config.boundary <= yval <= 1 - config.boundary):
                    continue
                direction = math.atan2(prediction[PRED_SIN, i, j], prediction[PRED_COS, i, j])
                shape = SHAPE_L if prediction[PRED_SHAPE, i, j] >= 0.5 else SHAPE_T
                points.append((prediction[PRED_SCORE, i, j], xval, yval, direction, shape))
    suppressed = [False] * len(points)
    for i in range(len(points) - 1):
        for j in range(i + 1, len(points)):
            if abs(points[j][1] - points[i][1]) < config.nms_distance and \
                    abs(points[j][2] - points[i][2]) < config.nms_distance:
                suppressed[i if points[i][0] < points[j][0] else j] = True
    return [p for p, s in zip(points, suppressed) if not s]


def as_tuples(junctions: Junctions) -> list[tuple[float, float, float, float, int]]:
    return [(s, x, y, d, int(k)) for s, x, y, d, k in
            zip(junctions.score, junctions.x, junctions.y, junctions.direction, junctions.shape)]


def test_single_junction_position_direction_shape_and_score() -> None:
    prediction = empty_map(16)
    put(prediction, row=3, col=5, score=0.9, x=0.25, y=0.75, direction=math.pi / 2, l_prob=0.7)
    junctions = decode_junctions(prediction, DecodeConfig(score_threshold=0.5))
    assert len(junctions) == 1
    assert junctions.x[0] == pytest.approx(5.25 / 16)
    assert junctions.y[0] == pytest.approx(3.75 / 16)
    assert junctions.direction[0] == pytest.approx(math.pi / 2)
    assert junctions.shape[0] == SHAPE_L
    assert junctions.score[0] == pytest.approx(0.9)


def test_direction_is_atan2_of_unnormalised_sin_cos() -> None:
    prediction = empty_map(8)
    prediction[:, 4, 4] = [0.8, 0.2, 0.5, 0.5, -0.3, -0.3]
    junctions = decode_junctions(prediction, DecodeConfig(score_threshold=0.5))
    assert junctions.direction[0] == pytest.approx(-3 * math.pi / 4)
    assert junctions.shape[0] == SHAPE_T


def test_score_threshold_is_inclusive() -> None:
    prediction = empty_map(16)
    put(prediction, 4, 4, score=0.5)
    put(prediction, 10, 10, score=0.4999)
    junctions = decode_junctions(prediction, DecodeConfig(score_threshold=0.5))
    assert len(junctions) == 1 and junctions.score[0] == 0.5
    assert len(decode_junctions(prediction, DecodeConfig(score_threshold=0.3))) == 2


@pytest.mark.parametrize(("row", "col", "x", "y", "kept"), [
    (8, 0, 0.8, 0.5, True),  # x = 0.05 exactly: DMPR keeps the boundary itself
    (8, 0, 0.6, 0.5, False),  # x = 0.0375
    (8, 15, 0.2, 0.5, True),  # x = 0.95 exactly
    (8, 15, 0.5, 0.5, False),  # x = 0.96875
    (0, 8, 0.5, 0.6, False),  # y = 0.0375
    (15, 8, 0.5, 0.6, False),  # y = 0.975
    (1, 1, 0.0, 0.0, True),  # x = y = 0.0625
])
def test_boundary_filter(row: int, col: int, x: float, y: float, kept: bool) -> None:
    prediction = empty_map(16)
    put(prediction, row, col, score=0.9, x=x, y=y)
    assert len(decode_junctions(prediction, DecodeConfig(score_threshold=0.5, boundary=0.05))) == int(kept)


def test_nms_keeps_the_higher_score_of_two_close_junctions() -> None:
    prediction = empty_map(16)
    put(prediction, 5, 5, score=0.6, x=0.9)
    put(prediction, 5, 6, score=0.9, x=0.1)  # 0.2 / 16 = 0.0125 apart
    junctions = decode_junctions(prediction, DecodeConfig(score_threshold=0.5))
    assert len(junctions) == 1
    assert junctions.score[0] == 0.9
    assert junctions.x[0] == pytest.approx(6.1 / 16)


def test_nms_needs_closeness_in_both_axes() -> None:
    prediction = empty_map(16)
    put(prediction, 5, 5, score=0.6)
    put(prediction, 7, 5, score=0.9)  # same x, 2 / 16 = 0.125 apart in y
    assert len(decode_junctions(prediction, DecodeConfig(score_threshold=0.5))) == 2


def test_nms_distance_is_strict() -> None:
    junctions = Junctions(x=[0.5, 0.5625], y=[0.5, 0.5], direction=[0, 0], shape=[0, 0], score=[0.9, 0.8])
    assert len(non_maximum_suppression(junctions, 0.0625)) == 2
    assert len(non_maximum_suppression(junctions, 0.0626)) == 1


def test_nms_tie_keeps_the_earlier_junction_as_dmpr() -> None:
    prediction = empty_map(16)
    put(prediction, 5, 5, score=0.7, x=0.8, direction=0.0)
    put(prediction, 5, 6, score=0.7, x=0.2, direction=1.0)
    junctions = decode_junctions(prediction, DecodeConfig(score_threshold=0.5))
    assert len(junctions) == 1
    assert junctions.direction[0] == pytest.approx(0.0)  # row-major first


def test_nms_suppressed_junction_still_suppresses() -> None:
    """A-B close, B-C close, A-C far: DMPR drops B (to A) and C (to B), leaving A alone."""
    junctions = Junctions(x=[0.30, 0.35, 0.40], y=[0.5, 0.5, 0.5], direction=[0, 0, 0], shape=[0, 0, 0],
                          score=[0.9, 0.8, 0.7])
    kept = non_maximum_suppression(junctions, 0.0625)
    np.testing.assert_allclose(kept.x, [0.30])


def test_empty_and_single_inputs() -> None:
    assert len(decode_junctions(empty_map(16), DecodeConfig(score_threshold=0.5))) == 0
    single = Junctions(x=[0.5], y=[0.5], direction=[0], shape=[0], score=[1])
    assert len(non_maximum_suppression(single, 0.0625)) == 1
    assert len(non_maximum_suppression(Junctions.empty(), 0.0625)) == 0


@pytest.mark.parametrize("grid", [4, 16, 32])
@pytest.mark.parametrize("seed", range(5))
def test_vectorised_decoding_matches_dmpr_loops(grid: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    prediction = rng.random((6, grid, grid))
    prediction[PRED_COS:] = rng.uniform(-1, 1, (2, grid, grid))
    config = DecodeConfig(score_threshold=0.4)
    expected = dmpr_reference(prediction, config)
    got = as_tuples(decode_junctions(prediction, config))
    assert len(got) == len(expected)
    np.testing.assert_allclose(np.array(got), np.array(expected), atol=1e-12)


def test_non_square_grid_uses_each_axis() -> None:
    prediction = np.zeros((6, 4, 8))
    prediction[:, 2, 3] = [0.9, 0.0, 0.5, 0.5, 1.0, 0.0]
    junctions = decode_junctions(prediction, DecodeConfig(score_threshold=0.5))
    assert junctions.x[0] == pytest.approx(3.5 / 8)
    assert junctions.y[0] == pytest.approx(2.5 / 4)
