"""Slot geometry of the synthetic scenes: PS2.0's label conventions hold on every slot, and the
DMPR-PS slot rules recover the generated slots from the ground-truth junctions."""

from __future__ import annotations

import numpy as np
import pytest

from labcl_ros.config import SlotConfig
from labcl_ros.data.synth.layout import (
    EGO_CAR,
    EGO_MARGIN,
    LABEL_MAX,
    LABEL_MIN,
    MIN_JUNCTION_DISTANCE,
    Layout,
    sample_layout,
)
from labcl_ros.slots import infer_slots
from labcl_ros.slots.rules import angle_diff
from labcl_ros.structures import SHAPE_L, SHAPE_T, SLOT_SLANTED

LAYOUTS = 400


@pytest.fixture(scope="module")
def layouts() -> list[Layout]:
    return [sample_layout(np.random.default_rng((7, i))) for i in range(LAYOUTS)]


def test_junctions_inside_the_label_window_and_clear_of_the_ego_car(layouts: list[Layout]) -> None:
    xy = np.concatenate([layout.xy for layout in layouts])
    assert np.all((xy >= LABEL_MIN) & (xy <= LABEL_MAX))
    x0, y0, x1, y1 = EGO_CAR
    inside = ((xy[:, 0] > x0 - EGO_MARGIN) & (xy[:, 0] < x1 + EGO_MARGIN)
              & (xy[:, 1] > y0 - EGO_MARGIN) & (xy[:, 1] < y1 + EGO_MARGIN))
    assert not inside.any()
    for layout in layouts:
        if len(layout.xy) > 1:
            d = np.linalg.norm(layout.xy[:, None] - layout.xy[None], axis=-1)
            assert d[np.triu_indices(len(d), 1)].min() >= MIN_JUNCTION_DISTANCE


def test_near_car_layouts_touch_the_car_and_never_reach_under_it() -> None:
    x0, y0, x1, y1 = EGO_CAR
    distances = []
    for i in range(60):
        xy = sample_layout(np.random.default_rng((8, i)), near_car=1.0).xy
        assert not np.any((xy[:, 0] > x0) & (xy[:, 0] < x1) & (xy[:, 1] > y0) & (xy[:, 1] < y1))
        beside = np.hypot(np.maximum(np.maximum(x0 - xy[:, 0], xy[:, 0] - x1), 0),
                          np.maximum(np.maximum(y0 - xy[:, 1], xy[:, 1] - y1), 0))
        distances.append(beside.min())
    # Most of them hold a junction closer than the default margin keeps any (none in the 400 above).
    assert np.mean(np.array(distances) < EGO_MARGIN) > 0.3
    with pytest.raises(ValueError, match="near_car"):
        sample_layout(np.random.default_rng(0), near_car=1.5)


def _slot_geometry(layout: Layout) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    a, b = layout.slots[:, 0], layout.slots[:, 1]
    e = layout.xy[b] - layout.xy[a]
    entrance = np.arctan2(e[:, 1], e[:, 0])
    normal = np.arctan2(-e[:, 0], e[:, 1])  # n = (e_y, -e_x): e rotated by -90 degrees
    return a, b, entrance, normal


def test_every_slot_follows_the_ps2_direction_convention(layouts: list[Layout]) -> None:
    """T (a or b) and L at a point along the separator: n, or n turned by the slant of a
    slanted slot; L at b points back along the entrance (a - b); the label angle is the angle
    between e and a's direction, 90 exactly unless slanted."""
    checked = 0
    for layout in layouts:
        if len(layout.slots) == 0:
            continue
        a, b, entrance, normal = _slot_geometry(layout)
        slant = np.radians(np.abs(layout.slot_angles - 90.0))
        slanted = layout.slot_kinds == SLOT_SLANTED
        assert np.all(layout.slot_angles[~slanted] == 90.0)
        assert np.all((slant[slanted] > np.radians(15.0)) & (slant[slanted] < np.radians(24.0)))
        along_separator = np.concatenate([np.ones(len(a), bool), layout.shape[b] == SHAPE_T])
        ends = np.concatenate([a, b])
        error = np.where(along_separator,
                         np.abs(angle_diff(layout.direction[ends], np.tile(normal, 2)) - np.tile(slant, 2)),
                         angle_diff(layout.direction[ends], np.tile(entrance + np.pi, 2)))
        assert np.all(error < 1e-9)
        assert np.allclose(np.degrees(angle_diff(layout.direction[a], entrance)), layout.slot_angles, atol=1e-6)
        checked += len(a)
    assert checked > LAYOUTS / 2


def test_slot_order_puts_the_slot_on_the_side_of_n(layouts: list[Layout]) -> None:
    """The separators of every slot point to the side of n = (b - a) rotated by -90 degrees."""
    for layout in layouts:
        if len(layout.slots) == 0:
            continue
        a, b, _, normal = _slot_geometry(layout)
        ends = np.concatenate([a, b[layout.shape[b] == SHAPE_T]])
        normals = np.concatenate([normal, normal[layout.shape[b] == SHAPE_T]])
        assert np.all(np.cos(layout.direction[ends] - normals) > np.cos(np.radians(24.0)))


def test_class_balance_is_near_ps2(layouts: list[Layout]) -> None:
    shapes = np.concatenate([layout.shape for layout in layouts])
    ratio = (shapes == SHAPE_T).sum() / max(1, (shapes == SHAPE_L).sum())
    assert 4.5 < ratio < 12.0
    counts = np.array([len(layout.xy) for layout in layouts])
    assert counts.min() >= 1 and 1.6 < counts.mean() < 2.4
    assert (counts == 1).any() and (counts >= 4).any()
    assert any((layout.slot_kinds == SLOT_SLANTED).any() for layout in layouts)


def test_slot_rules_recover_the_generated_slots(layouts: list[Layout]) -> None:
    config = SlotConfig()
    found = total = 0
    slanted_found = slanted_total = 0
    for layout in layouts:
        slots = infer_slots(layout.junctions(), config)
        predicted = {tuple(p) for p in slots.pairs.tolist()}
        for pair, kind in zip(layout.slots.tolist(), layout.slot_kinds):
            hit = tuple(pair) in predicted
            found += hit
            total += 1
            if kind == SLOT_SLANTED:
                slanted_found += hit
                slanted_total += 1
    assert total > LAYOUTS / 2 and slanted_total > 0
    assert found / total >= 0.99
    assert slanted_found / slanted_total >= 0.99
