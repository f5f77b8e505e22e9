"""Image pixels to the vehicle frame after REP 103: x forward (image up), y left (image left).

Normalised coordinates (x, y in [0, 1], see `structures`) become continuous pixel coordinates
u = x * width, v = y * height. Directions are kept in normalised space by the core, so they are
rescaled per axis when an image is not square.
"""

from __future__ import annotations

import numpy as np

from labcl_ros.config import GeometryConfig


def to_pixels(x: np.ndarray, y: np.ndarray, image_size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    width, height = image_size
    return np.asarray(x) * width, np.asarray(y) * height


def direction_to_pixels(direction: np.ndarray, image_size: tuple[int, int]) -> np.ndarray:
    """A direction in normalised space as an angle in pixel space (atan2(dv, du))."""
    width, height = image_size
    return np.arctan2(np.sin(direction) * height, np.cos(direction) * width)


def origin_pixel(config: GeometryConfig, image_size: tuple[int, int]) -> tuple[float, float]:
    width, height = image_size
    u0 = config.origin_u if config.origin_u >= 0 else width / 2.0
    v0 = config.origin_v if config.origin_v >= 0 else height / 2.0
    return u0, v0


def pixels_to_vehicle(u: np.ndarray, v: np.ndarray, config: GeometryConfig,
                      image_size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates to metres in the vehicle frame."""
    u0, v0 = origin_pixel(config, image_size)
    return (v0 - np.asarray(v)) * config.metres_per_pixel, (u0 - np.asarray(u)) * config.metres_per_pixel


def pixel_yaw_to_vehicle(angle: np.ndarray) -> np.ndarray:
    """A pixel-space angle (atan2(dv, du)) as a REP 103 yaw: (du, dv) maps to (x, y) = (-dv, -du)."""
    return np.arctan2(-np.cos(angle), -np.sin(angle))
