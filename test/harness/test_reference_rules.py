"""The per-pair Python DMPR-PS rules (the benchmark's comparison) against the vectorised ones."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from labcl_ros.config import DecodeConfig, SlotConfig
from labcl_ros.decoding import decode_junctions
from labcl_ros.harness.reference_rules import decode_junctions_reference, infer_slots_reference
from labcl_ros.harness.stages import prediction_map, slot_row_junctions
from labcl_ros.slots.rules import infer_slots, infer_slots_scalar, infer_slots_vectorised
from labcl_ros.structures import SHAPE_L, SHAPE_UNKNOWN, Junctions

unit = st.floats(0.0, 1.0, allow_nan=False)
angle = st.floats(-math.pi, math.pi, allow_nan=False)
# Directions near the four axes, as junctions of real slot rows point, plus anything.
axis_angle = st.one_of(angle, st.sampled_from([0.0, math.pi / 2, -math.pi / 2, math.pi]).flatmap(
    lambda a: st.floats(a - 0.3, a + 0.3)))
junction = st.tuples(unit, unit, axis_angle, st.integers(0, 1), st.floats(0.5, 1.0))


def _junctions(points: list[tuple[float, float, float, int, float]]) -> Junctions:
    if not points:
        return Junctions.empty()
    return Junctions(*(np.array(column) for column in zip(*points)))


def _assert_same_slots(actual, expected) -> None:
    np.testing.assert_array_equal(actual.a, expected.a)
    np.testing.assert_array_equal(actual.b, expected.b)
    np.testing.assert_array_equal(actual.kind, expected.kind)
    np.testing.assert_array_equal(actual.score, expected.score)
    np.testing.assert_allclose(actual.polygon, expected.polygon, rtol=0, atol=1e-12)


@settings(max_examples=300, deadline=None)
@given(st.lists(junction, max_size=20))
def test_random_junction_sets_give_identical_slots(points):
    junctions = _junctions(points)
    _assert_same_slots(infer_slots(junctions, SlotConfig(), 10.0), infer_slots_reference(junctions, SlotConfig(), 10.0))


@st.composite
def slot_configs(draw) -> SlotConfig:
    """Any valid SlotConfig: overlapping length ranges, zero minimum lengths, negative third-point
    dots and separator tolerances beyond 90 degrees reach the rules' rarer branches."""
    lengths = st.floats(0.0, 0.6)
    perpendicular, parallel = sorted(draw(st.tuples(lengths, lengths))), sorted(draw(st.tuples(lengths, lengths)))
    return SlotConfig(
        perpendicular_min_sq=perpendicular[0], perpendicular_max_sq=perpendicular[1],
        parallel_min_sq=parallel[0], parallel_max_sq=parallel[1], third_point_dot=draw(st.floats(-1.0, 1.0)),
        bridge_angle=draw(st.floats(0.0, math.pi)), separator_angle=draw(st.floats(0.0, math.pi)),
        # Not 0: a slot whose separators are its normal deviates from it by exactly 0, which each path
        # computes to within an ulp of 0, so at a threshold of 0 rounding alone would pick its kind.
        slanted_angle=draw(st.floats(1e-9, math.pi / 2)), depth_perpendicular_m=draw(st.floats(0.0, 50.0)),
        depth_parallel_m=draw(st.floats(0.0, 50.0)), depth_slanted_m=draw(st.floats(0.0, 50.0)))


# Coordinates from a few values as well, so that junctions coincide or share a row or column.
coarse = st.one_of(unit, st.sampled_from([0.0, 0.25, 0.5, 0.75, 1.0]))
coarse_junction = st.tuples(coarse, coarse, axis_angle, st.integers(-1, 1), st.floats(0.5, 1.0))


@pytest.mark.filterwarnings("error::RuntimeWarning")  # no division by a zero length on the way
@settings(max_examples=300, deadline=None)
@given(st.lists(coarse_junction, min_size=2, max_size=12), slot_configs())
def test_any_config_gives_identical_slots_on_both_paths(points, config):
    """`infer_slots`, both of its paths at every count and the reference agree for any valid
    configuration."""
    junctions = _junctions(points)
    expected = infer_slots_reference(junctions, config, 10.0)
    _assert_same_slots(infer_slots(junctions, config, 10.0), expected)
    _assert_same_slots(infer_slots_scalar(junctions, config, 10.0), expected)
    _assert_same_slots(infer_slots_vectorised(junctions, config, 10.0), expected)


@settings(max_examples=300, deadline=None)
@given(st.lists(junction, min_size=2, max_size=2))
def test_two_junctions_give_identical_slots_on_both_paths(points):
    """Two junctions, a PS2.0 image's median, take the scalar path of `infer_slots`."""
    junctions = _junctions(points)
    expected = infer_slots_reference(junctions, SlotConfig(), 10.0)
    _assert_same_slots(infer_slots(junctions, SlotConfig(), 10.0), expected)
    _assert_same_slots(infer_slots_scalar(junctions, SlotConfig(), 10.0), expected)
    _assert_same_slots(infer_slots_vectorised(junctions, SlotConfig(), 10.0), expected)


@settings(max_examples=100, deadline=None)
@given(st.integers(2, 20), st.integers(0, 2**32 - 1))
def test_slot_rows_give_identical_slots(count, seed):
    junctions = slot_row_junctions(count, np.random.default_rng(seed))
    expected = infer_slots_reference(junctions, SlotConfig())
    _assert_same_slots(infer_slots(junctions, SlotConfig()), expected)
    _assert_same_slots(infer_slots_scalar(junctions, SlotConfig()), expected)
    _assert_same_slots(infer_slots_vectorised(junctions, SlotConfig()), expected)


def test_slot_rows_do_form_slots():
    """Otherwise the comparison above and the benchmark would only compare empty results."""
    slots = infer_slots(slot_row_junctions(20, np.random.default_rng(0)), SlotConfig())
    assert len(slots) >= 10


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 2**32 - 1), st.sampled_from([8, 16]), st.floats(0.0, 0.9))
def test_random_maps_decode_identically(seed, grid, threshold):
    rng = np.random.default_rng(seed)
    prediction = rng.uniform(0.0, 1.0, (6, grid, grid)).astype(np.float32)
    prediction[4:] = prediction[4:] * 2 - 1
    config = DecodeConfig(score_threshold=threshold)
    actual, expected = decode_junctions(prediction, config), decode_junctions_reference(prediction, config)
    assert len(actual) == len(expected)
    np.testing.assert_array_equal(actual.x, expected.x)
    np.testing.assert_array_equal(actual.y, expected.y)
    np.testing.assert_array_equal(actual.shape, expected.shape)
    np.testing.assert_array_equal(actual.score, expected.score)
    # numpy's arctan2 of float32 inputs rounds to float32; the reference works in float64.
    np.testing.assert_allclose(actual.direction, expected.direction, rtol=0, atol=1e-6)


def test_prediction_map_decodes_back_to_its_junctions():
    rng = np.random.default_rng(3)
    junctions = slot_row_junctions(12, rng)
    decoded = decode_junctions(prediction_map(junctions, 16, rng), DecodeConfig(score_threshold=0.5))
    order = np.lexsort(((junctions.x * 16).astype(int), (junctions.y * 16).astype(int)))  # cells, row-major
    np.testing.assert_allclose(decoded.xy, junctions.xy[order], atol=1e-6)


@pytest.mark.parametrize("count", [3, 4, 8, 33, 41])
def test_vectorised_path_matches_the_reference_beyond_the_cached_counts(count: int) -> None:
    """Counts above 32 build their pair tables per call; the slots are the same either way."""
    junctions = slot_row_junctions(count, np.random.default_rng(count))
    expected = infer_slots_reference(junctions, SlotConfig())
    assert len(expected) > 0
    _assert_same_slots(infer_slots_vectorised(junctions, SlotConfig()), expected)
    _assert_same_slots(infer_slots(junctions, SlotConfig()), expected)


def test_unknown_directions_and_other_shape_codes_match_the_reference() -> None:
    """Position-only junctions (direction NaN, shape unknown) never pair; any shape but T pairs as an L."""
    rows = slot_row_junctions(8, np.random.default_rng(3))
    as_l = rows.shape.copy()
    as_l[[0, 3]] = SHAPE_L
    odd = as_l.copy()
    odd[0], odd[3] = 7, SHAPE_UNKNOWN
    direction = rows.direction.copy()
    direction[5] = np.nan
    changed = Junctions(rows.x, rows.y, direction, odd, rows.score)
    expected = infer_slots_reference(changed, SlotConfig())
    assert len(expected) > 0 and 5 not in expected.a and 5 not in expected.b
    plain_l = infer_slots_reference(Junctions(rows.x, rows.y, direction, as_l, rows.score), SlotConfig())
    _assert_same_slots(expected, plain_l)
    for implementation in (infer_slots, infer_slots_scalar, infer_slots_vectorised):
        _assert_same_slots(implementation(changed, SlotConfig()), expected)
