"""Pixel to vehicle frame after REP 103: x forward = image up, y left = image left; slots in metres."""

from __future__ import annotations

import math

import numpy as np
import pytest

from labcl_ros.config import GeometryConfig
from labcl_ros.geometry import (
    direction_from_pixels,
    direction_to_pixels,
    origin_pixel,
    pixel_yaw_to_vehicle,
    pixels_to_vehicle,
    slot_geometry,
    to_pixels,
    yaw_quaternions,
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
    # And back: pixel angles to normalised space on a narrow frame, and the round trip.
    assert direction_from_pixels(np.array([math.atan2(480, 960)]), (960, 480))[0] == pytest.approx(math.pi / 4)
    angles = np.array([0.0, 1.0, -2.5, math.pi])
    np.testing.assert_allclose(direction_to_pixels(direction_from_pixels(angles, (192, 600)), (192, 600)),
                               np.arctan2(np.sin(angles), np.cos(angles)), atol=1e-12)
    assert np.isnan(direction_from_pixels(np.array([math.nan]), (192, 600))).all()


def _corners(a: tuple[float, float], b: tuple[float, float], yaw: float, depth: float) -> np.ndarray:
    """The corners the slot rules make: a, b, then b and a moved `depth` along `yaw`."""
    step = depth * np.array([math.cos(yaw), math.sin(yaw)])
    a, b = np.array(a), np.array(b)
    return np.stack([a, b, b + step, a + step])


def test_slot_geometry_of_perpendicular_parallel_and_slanted_slots() -> None:
    corners = np.stack([
        _corners((1.0, 1.5), (1.0, -1.5), 0.0, 5.0),  # ahead, entrance across the car: drive forward in
        _corners((2.5, -3.0), (-2.5, -3.0), -math.pi / 2, 2.2),  # parallel, on the right
        _corners((0.0, 4.0), (3.0, 4.0), math.radians(110.0), 5.0),  # on the left, slanted 20 degrees
    ])
    geometry = slot_geometry(corners, np.array([5.0, 2.2, 5.0]))
    assert len(geometry) == 3
    np.testing.assert_allclose(geometry.yaw, [0.0, -math.pi / 2, math.radians(110.0)], atol=1e-12)
    np.testing.assert_allclose(geometry.depth, [5.0, 2.2, 5.0])
    np.testing.assert_allclose(geometry.a, corners[:, 0])
    np.testing.assert_allclose(geometry.b, corners[:, 1])
    # Width: between the separators, the entrance length unless the slot is slanted.
    np.testing.assert_allclose(geometry.width, [3.0, 5.0, 3.0 * math.cos(math.radians(20.0))], atol=1e-12)
    # Centre: half the depth in from the middle of the entrance, the mean of the four corners.
    np.testing.assert_allclose(geometry.centre[:2], [[3.5, 0.0], [0.0, -4.1]], atol=1e-12)
    np.testing.assert_allclose(geometry.centre, corners.mean(axis=1), atol=1e-12)


def test_slot_yaw_is_the_mean_separator_and_the_normal_without_depth() -> None:
    a, b = np.array([0.0, 1.0]), np.array([0.0, -1.0])
    splayed = np.stack([a, b, b + [4.0, -0.4], a + [4.0, 0.4]])  # separators 0.1 rad apart, symmetric
    flat = np.stack([a, b, b, a])  # depth 0: no separators; the slot side is left of a to b, +x here
    swapped = np.stack([b, a, a, b])  # b to a: the other side, -x
    geometry = slot_geometry(np.stack([splayed, flat, swapped]), np.array([4.0, 0.0, 0.0]))
    np.testing.assert_allclose(np.abs(geometry.yaw), [0.0, 0.0, math.pi], atol=1e-12)
    np.testing.assert_allclose(geometry.centre, [[2.0, 0.0], [0.0, 0.0], [0.0, 0.0]], atol=1e-12)
    np.testing.assert_allclose(geometry.width, [2.0, 2.0, 2.0])


def test_slot_geometry_without_slots() -> None:
    geometry = slot_geometry(np.zeros((0, 4, 2)), np.zeros(0))
    assert len(geometry) == 0
    assert geometry.centre.shape == geometry.a.shape == geometry.b.shape == (0, 2)
    assert geometry.yaw.shape == geometry.width.shape == geometry.depth.shape == (0,)
    assert yaw_quaternions(geometry.yaw).shape == (0, 4)


def test_slot_geometry_is_invariant_to_moving_the_frame() -> None:
    """Translating and rotating the corners moves the centre and turns the yaw the same way."""
    rng = np.random.default_rng(4)
    count = 40
    a = rng.uniform(-8, 8, (count, 2))
    entrance = rng.uniform(2.0, 6.0, count)
    heading = rng.uniform(-math.pi, math.pi, count)
    b = a + entrance[:, None] * np.stack([np.cos(heading), np.sin(heading)], axis=1)
    into = heading + math.pi / 2 + rng.uniform(-0.4, 0.4, count)  # left of a to b
    depth = rng.uniform(0.5, 6.0, count)
    step = depth[:, None] * np.stack([np.cos(into), np.sin(into)], axis=1)
    corners = np.stack([a, b, b + step, a + step], axis=1)
    geometry = slot_geometry(corners, depth)
    np.testing.assert_allclose(np.cos(geometry.yaw - into), 1.0, atol=1e-12)
    np.testing.assert_allclose(geometry.centre, corners.mean(axis=1), atol=1e-12)
    np.testing.assert_allclose(geometry.width, entrance * np.abs(np.sin(into - heading)), atol=1e-12)
    turn, shift = 0.7, np.array([3.0, -2.0])
    rotation = np.array([[math.cos(turn), -math.sin(turn)], [math.sin(turn), math.cos(turn)]])
    moved = slot_geometry(corners @ rotation.T + shift, depth)
    np.testing.assert_allclose(moved.centre, geometry.centre @ rotation.T + shift, atol=1e-12)
    np.testing.assert_allclose(np.cos(moved.yaw - geometry.yaw - turn), 1.0, atol=1e-12)
    np.testing.assert_allclose(moved.width, geometry.width, atol=1e-12)


@pytest.mark.parametrize("yaw", [0.0, math.pi / 2, -math.pi / 2, math.pi, 2.0, -3.0])
def test_yaw_quaternions_rotate_about_z(yaw: float) -> None:
    (qx, qy, qz, qw), = yaw_quaternions(np.array([yaw]))
    assert (qx, qy) == (0.0, 0.0) and qx**2 + qy**2 + qz**2 + qw**2 == pytest.approx(1.0)
    assert math.atan2(2 * qw * qz, 1 - 2 * qz**2) == pytest.approx(math.atan2(math.sin(yaw), math.cos(yaw)))
