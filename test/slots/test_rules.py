"""DMPR-PS slot rules on ground truth: real PS2.0 samples and hand-built layouts.

Hand-built junctions follow PS2.0's convention (ps2_label_stats.md): with e = b - a and n = e
rotated by -90 degrees in image coordinates (into the slot), a T points along n, an L at a
points along n, an L at b points back along a - b.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from labcl_ros.config import SlotConfig
from labcl_ros.data.labels import read_label
from labcl_ros.slots.rules import (
    L_DOWN,
    L_UP,
    NONE,
    T_DOWN,
    T_MIDDLE,
    T_UP,
    angle_diff,
    infer_slots,
    pair_order,
    point_shapes,
    slot_depths,
    third_point_between,
)
from labcl_ros.structures import SHAPE_L, SHAPE_T, SLOT_PARALLEL, SLOT_PERPENDICULAR, SLOT_SLANTED, Junctions

PS2_METRES_PER_UNIT = 10.0  # 600 px span 10 m
PERPENDICULAR_SPACING = 0.25  # 150 px, 2.5 m
PARALLEL_SPACING = 0.5  # 300 px, 5 m


def normal_of(entrance: np.ndarray) -> np.ndarray:
    """e rotated by -90 degrees in image coordinates (x right, y down)."""
    return np.array([entrance[1], -entrance[0]])


def row(start: tuple[float, float], entrance_angle: float, spacing: float, shapes: str,
        slant: float = 0.0) -> tuple[list[np.ndarray], list[float], list[int], list[tuple[int, int]]]:
    """A row of junctions along the entrance line with slots (k, k + 1); `shapes` like "LTTL".
    `slant` turns every separator away from the entrance normal (radians)."""
    e = np.array([math.cos(entrance_angle), math.sin(entrance_angle)])
    n = normal_of(e)
    separator = math.atan2(n[1], n[0]) + slant
    xy, direction, shape = [], [], []
    for k, letter in enumerate(shapes):
        xy.append(np.asarray(start) + k * spacing * e)
        if letter == "L" and k == len(shapes) - 1:
            direction.append(math.atan2(-e[1], -e[0]))  # an L at b points back along a - b
            shape.append(SHAPE_L)
        else:
            if letter == "L" and k != 0:
                raise ValueError("an L inside a row would end two slots")
            direction.append(separator)
            shape.append(SHAPE_L if letter == "L" else SHAPE_T)
    slots = [(k, k + 1) for k in range(len(shapes) - 1)]
    return xy, direction, shape, slots


def layout(*rows, rotation: float = 0.0, centre: tuple[float, float] = (0.5, 0.5)) -> tuple[Junctions, set]:
    """Concatenate rows and rotate the whole layout about `centre` (image coordinates)."""
    xy, direction, shape, slots = [], [], [], set()
    for row_xy, row_direction, row_shape, row_slots in rows:
        offset = len(xy)
        xy += row_xy
        direction += row_direction
        shape += row_shape
        slots |= {(a + offset, b + offset) for a, b in row_slots}
    c, s = math.cos(rotation), math.sin(rotation)
    rotated = (np.array(xy) - centre) @ np.array([[c, s], [-s, c]]) + centre
    junctions = Junctions(rotated[:, 0], rotated[:, 1], np.array(direction) + rotation, shape,
                          np.ones(len(xy)))
    return junctions, slots


def found(junctions: Junctions, config: SlotConfig | None = None) -> set[tuple[int, int]]:
    slots = infer_slots(junctions, config or SlotConfig(), PS2_METRES_PER_UNIT)
    return {(int(a), int(b)) for a, b in zip(slots.a, slots.b)}


# Both sides of the car (the car is the image's vertical middle). Left of the car the slots open
# to -x, so the entrance runs upwards (angle -90 deg); right of it they open to +x (angle +90 deg).
LAYOUTS = {
    "perpendicular both sides, T rows": lambda: (
        row((0.25, 0.75), -math.pi / 2, PERPENDICULAR_SPACING, "TTT"),
        row((0.75, 0.25), math.pi / 2, PERPENDICULAR_SPACING, "TTT"),
    ),
    "perpendicular both sides, L ends": lambda: (
        row((0.25, 0.75), -math.pi / 2, PERPENDICULAR_SPACING, "LTL"),
        row((0.75, 0.25), math.pi / 2, PERPENDICULAR_SPACING, "LTT"),
    ),
    "perpendicular, L at b only": lambda: (
        row((0.25, 0.8), -math.pi / 2, PERPENDICULAR_SPACING, "TTL"),
        row((0.75, 0.3), math.pi / 2, PERPENDICULAR_SPACING, "TL"),
    ),
    "parallel both sides": lambda: (
        row((0.3, 0.75), -math.pi / 2, PARALLEL_SPACING, "TT"),
        row((0.7, 0.25), math.pi / 2, PARALLEL_SPACING, "TT"),
    ),
    "parallel both sides, L ends": lambda: (
        row((0.3, 0.75), -math.pi / 2, PARALLEL_SPACING, "LL"),
        row((0.7, 0.25), math.pi / 2, PARALLEL_SPACING, "TL"),
    ),
    "perpendicular across the top, parallel on one side": lambda: (
        row((0.2, 0.2), 0.0, PERPENDICULAR_SPACING, "TTT"),
        row((0.2, 0.9), -math.pi / 2, PARALLEL_SPACING, "TT"),
    ),
}
ROTATIONS = [0.0, math.radians(17), math.radians(45), math.radians(90), math.radians(160), math.radians(-120)]


@pytest.mark.parametrize("rotation", ROTATIONS, ids=[f"{math.degrees(r):.0f}deg" for r in ROTATIONS])
@pytest.mark.parametrize("name", sorted(LAYOUTS))
def test_hand_built_layouts_recover_every_slot_in_order(name: str, rotation: float) -> None:
    junctions, expected = layout(*LAYOUTS[name](), rotation=rotation)
    assert found(junctions) == expected


def test_mirrored_directions_reverse_the_order() -> None:
    """Turning every junction by 180 degrees puts the slots on the other side of the entrance:
    the same pairs come out in the opposite order, so the order follows the directions."""
    junctions, expected = layout(row((0.25, 0.75), -math.pi / 2, PERPENDICULAR_SPACING, "TTT"))
    mirrored = Junctions(junctions.x, junctions.y, junctions.direction + math.pi, junctions.shape, junctions.score)
    assert found(mirrored) == {(b, a) for a, b in expected}


def test_real_samples_recover_every_labelled_slot(real_samples) -> None:
    labels = sorted(real_samples.glob("*.json"))
    assert len(labels) >= 3
    for path in labels:
        truth = read_label(path)
        expected = {(int(a), int(b)) for a, b in truth.slots}
        assert expected, path
        assert found(truth.junctions) == expected, path.name


def test_slot_kind_and_score() -> None:
    perpendicular, _ = layout(row((0.25, 0.75), -math.pi / 2, PERPENDICULAR_SPACING, "TT"))
    perpendicular.score = np.array([0.9, 0.6])
    slots = infer_slots(perpendicular, SlotConfig(), PS2_METRES_PER_UNIT)
    assert slots.kind.tolist() == [SLOT_PERPENDICULAR]
    assert slots.score.tolist() == [0.6]  # the smaller of the two junction scores
    parallel, _ = layout(row((0.3, 0.75), -math.pi / 2, PARALLEL_SPACING, "TT"))
    assert infer_slots(parallel, SlotConfig(), PS2_METRES_PER_UNIT).kind.tolist() == [SLOT_PARALLEL]


@pytest.mark.parametrize("spacing", [0.20, 0.34, 0.37, 0.68])
def test_entrance_lengths_outside_both_ranges_give_no_slot(spacing: float) -> None:
    junctions, _ = layout(row((0.2, 0.9), -math.pi / 2, spacing, "TT"))
    assert found(junctions) == set()


def test_third_point_between_rejects_the_outer_pair() -> None:
    # 0 and 2 are 0.5 apart (parallel range) with 1 on the line between them.
    junctions, expected = layout(row((0.25, 0.75), -math.pi / 2, PERPENDICULAR_SPACING, "TTT"))
    assert (0, 2) not in found(junctions) and expected == {(0, 1), (1, 2)}
    between = third_point_between(junctions, SlotConfig().third_point_dot)
    assert between[0, 2] and between[2, 0]
    assert not between[0, 1] and not between[1, 2]
    # Without the middle junction the outer pair is a parallel slot.
    assert found(junctions.select(np.array([0, 2]))) == {(0, 1)}


def test_third_point_dot_threshold() -> None:
    def between(k: tuple[float, float]) -> bool:
        j = Junctions([0.0, 1.0, k[0]], [0.0, 0.0, k[1]], [0, 0, 0], [0, 0, 0], [1, 1, 1])
        return bool(third_point_between(j, 0.8)[0, 1])

    assert between((0.5, 0.0))
    assert between((0.5, 0.1))  # dot 0.92
    assert not between((0.5, 0.2))  # dot 0.72
    assert not between((1.5, 0.0))  # beyond b: dot -1
    assert not between((-0.5, 0.0))  # before a


def test_point_shapes_and_pair_order_follow_dmpr() -> None:
    # a at the origin, b to the right (e = +x), so n = -y (image up) is the slot side.
    up, down, along = -math.pi / 2, math.pi / 2, 0.0
    cases = [
        (SHAPE_T, along, T_MIDDLE), (SHAPE_T, up, T_UP), (SHAPE_T, down, T_DOWN), (SHAPE_T, 2.0, NONE),
        (SHAPE_L, along, L_DOWN), (SHAPE_L, up, L_UP), (SHAPE_L, down, L_DOWN), (SHAPE_L, math.pi, NONE),
    ]
    for shape, direction, expected in cases:
        j = Junctions([0.3, 0.6], [0.5, 0.5], [direction, math.pi], [shape, SHAPE_T], [1, 1])
        assert point_shapes(j, SlotConfig())[0, 1] == expected, (shape, direction)
    codes = np.array([NONE, L_DOWN, T_DOWN, T_MIDDLE, T_UP, L_UP])
    order = pair_order(codes[:, None], codes[None, :])
    assert order[codes == T_UP][0].tolist() == [0, 1, 1, 1, 0, 0]  # i T_UP pairs with a "down" j as (i, j)
    assert order[codes == T_DOWN][0].tolist() == [0, 0, 0, -1, -1, -1]
    assert order[codes == T_MIDDLE][0].tolist() == [0, 1, 1, 0, -1, -1]
    assert np.all(order[codes == NONE] == 0) and np.all(order[:, codes == NONE] == 0)
    np.testing.assert_array_equal(order, -order.T)


def test_fewer_than_two_junctions() -> None:
    assert len(infer_slots(Junctions.empty(), SlotConfig())) == 0
    assert len(infer_slots(Junctions([0.5], [0.5], [0], [0], [1]), SlotConfig())) == 0


def test_angle_diff_wraps() -> None:
    np.testing.assert_allclose(angle_diff(np.array([0.1, math.pi - 0.1, 3.0]), np.array([-0.1, -math.pi + 0.1, -3.0])),
                               [0.2, 0.2, 2 * math.pi - 6.0])


def test_polygon_of_upright_slots_extrudes_along_the_normal() -> None:
    junctions, _ = layout(row((0.25, 0.75), -math.pi / 2, PERPENDICULAR_SPACING, "TTL"))
    slots = infer_slots(junctions, SlotConfig(), PS2_METRES_PER_UNIT)
    depth = SlotConfig().depth_perpendicular_m / PS2_METRES_PER_UNIT
    by_pair = {(int(a), int(b)): p for a, b, p in zip(slots.a, slots.b, slots.polygon)}
    np.testing.assert_allclose(by_pair[(0, 1)], [[0.25, 0.75], [0.25, 0.5], [0.25 - depth, 0.5], [0.25 - depth, 0.75]],
                               atol=1e-12)
    # The L at b points along the entrance, so that end borrows a's separator.
    np.testing.assert_allclose(by_pair[(1, 2)], [[0.25, 0.5], [0.25, 0.25], [0.25 - depth, 0.25], [0.25 - depth, 0.5]],
                               atol=1e-12)
    assert slots.kind.tolist() == [SLOT_PERPENDICULAR, SLOT_PERPENDICULAR]


def test_polygon_of_parallel_slot_uses_parallel_depth() -> None:
    junctions, _ = layout(row((0.7, 0.25), math.pi / 2, PARALLEL_SPACING, "TT"))
    slots = infer_slots(junctions, SlotConfig(), PS2_METRES_PER_UNIT)
    depth = SlotConfig().depth_parallel_m / PS2_METRES_PER_UNIT
    np.testing.assert_allclose(slots.polygon[0], [[0.7, 0.25], [0.7, 0.75], [0.7 + depth, 0.75], [0.7 + depth, 0.25]],
                               atol=1e-12)


@pytest.mark.parametrize("slant_deg", [-20.0, 20.0])
def test_slanted_slot_polygon_follows_the_junction_directions(slant_deg: float) -> None:
    slant = math.radians(slant_deg)
    junctions, expected = layout(row((0.75, 0.3), math.pi / 2, PERPENDICULAR_SPACING, "TT", slant=slant))
    slots = infer_slots(junctions, SlotConfig(), PS2_METRES_PER_UNIT)
    assert {(int(a), int(b)) for a, b in zip(slots.a, slots.b)} == expected
    assert slots.kind.tolist() == [SLOT_SLANTED]
    depth = SlotConfig().depth_slanted_m / PS2_METRES_PER_UNIT
    separator = np.array([math.cos(slant), math.sin(slant)])  # n = +x here, turned by the slant
    a, b = junctions.xy[0], junctions.xy[1]
    np.testing.assert_allclose(slots.polygon[0], [a, b, b + depth * separator, a + depth * separator], atol=1e-12)
    # A slant under `slanted_angle` still counts as upright.
    small, _ = layout(row((0.75, 0.3), math.pi / 2, PERPENDICULAR_SPACING, "TT", slant=math.radians(5)))
    assert infer_slots(small, SlotConfig(), PS2_METRES_PER_UNIT).kind.tolist() == [SLOT_PERPENDICULAR]


def test_thresholds_are_parameters() -> None:
    junctions, expected = layout(row((0.25, 0.75), -math.pi / 2, PERPENDICULAR_SPACING, "TTT"))
    assert found(junctions, SlotConfig(perpendicular_min_sq=0.07)) == set()
    tilted = Junctions(junctions.x, junctions.y, junctions.direction + math.radians(30), junctions.shape,
                       junctions.score)
    assert found(tilted) == set()  # 30 degrees exceeds the separator tolerance (about 24 degrees)
    assert found(tilted, SlotConfig(separator_angle=math.radians(35))) == expected


def test_slot_depths_follow_the_kind() -> None:
    config = SlotConfig(depth_perpendicular_m=4.5, depth_parallel_m=2.0, depth_slanted_m=5.5)
    kinds = np.array([SLOT_PARALLEL, SLOT_SLANTED, SLOT_PERPENDICULAR, SLOT_PARALLEL])
    np.testing.assert_array_equal(slot_depths(kinds, config), [2.0, 5.5, 4.5, 2.0])
    assert slot_depths(np.zeros(0, np.int64), config).shape == (0,)
