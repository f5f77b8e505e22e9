"""Directions read from the paint: drawn junctions of known direction, and what must stay unknown."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from labcl_ros.data.pseudo_labels import PaintDirectionConfig, paint_directions, side_normal

GROUND = 80
PAINT = 230


def junction_image(direction_deg: float, shape: str = "T", size: int = 300, point: tuple[int, int] = (150, 150),
                   width: int = 7) -> np.ndarray:
    """Bare ground, an entrance line through `point` across the outward (+u) normal (both ways for
    a T, one way for an L) and a separating line from `point` at `direction_deg`."""
    image = np.full((size, size, 3), GROUND, np.uint8)
    u, v = point
    cv2.line(image, (u, v), (u, v - 200), (PAINT,) * 3, width)
    if shape == "T":
        cv2.line(image, (u, v), (u, v + 200), (PAINT,) * 3, width)
    angle = math.radians(direction_deg)
    cv2.line(image, (u, v), (round(u + 120 * math.cos(angle)), round(v + 120 * math.sin(angle))), (PAINT,) * 3, width)
    return image


def degrees_off(estimate: float, truth_deg: float) -> float:
    return abs((math.degrees(estimate) - truth_deg + 180) % 360 - 180)


@pytest.mark.parametrize("shape", ["T", "L"])
@pytest.mark.parametrize("direction_deg", [0.0, 25.0, -40.0, 60.0])
def test_the_separating_line_is_found_and_not_the_entrance_line(shape: str, direction_deg: float) -> None:
    image = junction_image(direction_deg, shape)
    directions = paint_directions(image, np.array([[150.5, 150.5]]), np.array([0.0]))
    assert degrees_off(directions[0], direction_deg) < 3.0


def test_a_left_strip_looks_the_other_way() -> None:
    image = junction_image(20.0)[:, ::-1].copy()  # mirrored: the separator now runs at 160 degrees
    directions = paint_directions(image, np.array([[150.5, 150.5]]), side_normal("left"))
    assert degrees_off(directions[0], 160.0) < 3.0
    assert side_normal("right") == 0.0
    with pytest.raises(ValueError, match="side"):
        side_normal("front")


def test_no_stripe_beyond_the_reach_or_on_bare_ground_stays_unknown() -> None:
    bare = np.full((300, 300, 3), GROUND, np.uint8)
    assert np.isnan(paint_directions(bare, np.array([[150.0, 150.0]]), 0.0)).all()
    # A separator 85 degrees off the outward normal runs where only the entrance line may run.
    steep = junction_image(85.0, "L")
    assert np.isnan(paint_directions(steep, np.array([[150.5, 150.5]]), 0.0)).all()
    # The separator runs away from the outward side: nothing to read on that side.
    behind = junction_image(180.0, "L")
    assert np.isnan(paint_directions(behind, np.array([[150.5, 150.5]]), 0.0)).all()


def test_points_at_the_border_many_points_and_none() -> None:
    image = junction_image(0.0)
    points = np.array([[150.5, 150.5], [299.0, 20.0], [0.0, 0.0]])  # the last two look off the image
    directions = paint_directions(image, points, np.zeros(3))
    assert degrees_off(directions[0], 0.0) < 3.0
    assert np.isnan(directions[1])  # every ray runs off the image
    assert np.isnan(directions[2])  # inside rays over bare ground only
    assert paint_directions(image, np.zeros((0, 2)), np.zeros(0)).shape == (0,)


def test_a_higher_contrast_floor_labels_fewer_faint_lines() -> None:
    faint = junction_image(10.0)
    faint[faint == PAINT] = GROUND + 25  # worn paint, 25 grey levels over the ground
    point = np.array([[150.5, 150.5]])
    assert np.isfinite(paint_directions(faint, point, 0.0, PaintDirectionConfig(min_contrast=5.0))).all()
    assert np.isnan(paint_directions(faint, point, 0.0, PaintDirectionConfig(min_contrast=40.0))).all()
    with pytest.raises(ValueError, match="max_deviation_deg"):
        paint_directions(faint, point, 0.0, PaintDirectionConfig(max_deviation_deg=95.0))
