"""Pixel to vehicle frame after REP 103: x forward = image up, y left = image left."""

from __future__ import annotations

import math

import numpy as np
import pytest

from labcl_ros.config import GeometryConfig
from labcl_ros.geometry import (
    direction_to_pixels,
    origin_pixel,
    pixel_yaw_to_vehicle,
    pixels_to_vehicle,
    to_pixels,
)

PS2 = (600, 600)


def test_image_centre_is_the_origin_by_default() -> None:
    assert origin_pixel(GeometryConfig(), PS2) == (300.0, 300.0)
    assert origin_pixel(GeometryConfig(), (640, 480)) == (320.0, 240.0)
    assert origin_pixel(GeometryConfig(origin_u=100.0, origin_v=420.0), PS2) == (100.0, 420.0)
    x, y = pixels_to_vehicle(np.array([300.0]), np.array([300.0]), GeometryConfig(), PS2)
    assert x[0] == 0.0 and y[0] == 0.0


def test_image_up_is_plus_x_and_image_left_is_plus_y() -> None:
    config = GeometryConfig()  # PS2.0: 10 m over 600 px
    u = np.array([300.0, 300.0, 0.0, 600.0])
    v = np.array([0.0, 600.0, 300.0, 300.0])
    x, y = pixels_to_vehicle(u, v, config, PS2)
    np.testing.assert_allclose(x, [5.0, -5.0, 0.0, 0.0], atol=1e-12)  # top edge 5 m ahead
    np.testing.assert_allclose(y, [0.0, 0.0, 5.0, -5.0], atol=1e-12)  # left edge 5 m to the left


def test_metres_per_pixel_and_custom_origin() -> None:
    config = GeometryConfig(metres_per_pixel=0.02, origin_u=100.0, origin_v=400.0)
    x, y = pixels_to_vehicle(np.array([50.0]), np.array([300.0]), config, PS2)
    assert x[0] == pytest.approx(2.0)
    assert y[0] == pytest.approx(1.0)


@pytest.mark.parametrize(("pixel_angle", "yaw"), [
    (-math.pi / 2, 0.0),  # pointing image-up: straight ahead
    (math.pi, math.pi / 2),  # pointing image-left: +y
    (0.0, -math.pi / 2),  # pointing image-right
    (math.pi / 2, math.pi),  # pointing image-down: backwards
    (-3 * math.pi / 4, math.pi / 4),  # up-left
])
def test_pixel_yaw_to_vehicle(pixel_angle: float, yaw: float) -> None:
    got = float(pixel_yaw_to_vehicle(np.array([pixel_angle]))[0])
    assert abs((got - yaw + math.pi) % (2 * math.pi) - math.pi) < 1e-12


def test_yaw_agrees_with_the_position_transform() -> None:
    """Moving a pixel along its direction moves the vehicle point along its yaw."""
    rng = np.random.default_rng(3)
    angle = rng.uniform(-math.pi, math.pi, 50)
    u, v = rng.uniform(0, 600, 50), rng.uniform(0, 600, 50)
    x0, y0 = pixels_to_vehicle(u, v, GeometryConfig(), PS2)
    x1, y1 = pixels_to_vehicle(u + np.cos(angle), v + np.sin(angle), GeometryConfig(), PS2)
    np.testing.assert_allclose(np.arctan2(y1 - y0, x1 - x0), pixel_yaw_to_vehicle(angle), atol=1e-9)


def test_normalised_to_pixels_and_anisotropic_directions() -> None:
    u, v = to_pixels(np.array([0.5, 0.25]), np.array([0.5, 1.0]), (640, 480))
    np.testing.assert_allclose(u, [320.0, 160.0])
    np.testing.assert_allclose(v, [240.0, 480.0])
    # 45 degrees in normalised space on a 2:1 image is atan2(1 * 480, 1 * 960) in pixels.
    angle = direction_to_pixels(np.array([math.pi / 4]), (960, 480))
    assert angle[0] == pytest.approx(math.atan2(480, 960))
    np.testing.assert_allclose(direction_to_pixels(np.array([0.3, -2.0]), PS2), [0.3, -2.0])
