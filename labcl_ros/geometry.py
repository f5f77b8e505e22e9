"""Image pixels to the vehicle frame after REP 103: x forward (image up), y left (image left).

Normalised coordinates (x, y in [0, 1], see `structures`) become continuous pixel coordinates
u = x * width, v = y * height. Directions are kept in normalised space by the core, so they are
rescaled per axis when an image is not square. Slots in metres (`slot_geometry`) are what a
planner needs: centre, heading into the slot, width, depth and entrance ends.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from labcl_ros.config import GeometryConfig


def to_pixels(x: np.ndarray, y: np.ndarray, image_size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    width, height = image_size
    return np.asarray(x) * width, np.asarray(y) * height


def direction_to_pixels(direction: np.ndarray, image_size: tuple[int, int]) -> np.ndarray:
    """A direction in normalised space as an angle in pixel space (atan2(dv, du))."""
    width, height = image_size
    return np.arctan2(np.sin(direction) * height, np.cos(direction) * width)


def direction_from_pixels(angle: np.ndarray, image_size: tuple[int, int]) -> np.ndarray:
    """An angle in pixel space (atan2(dv, du)) as a direction in normalised space."""
    width, height = image_size
    return np.arctan2(np.sin(angle) / height, np.cos(angle) / width)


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


def vehicle_to_pixels(x: np.ndarray, y: np.ndarray, config: GeometryConfig,
                      image_size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Metres in the vehicle frame to pixel coordinates (the inverse of `pixels_to_vehicle`)."""
    u0, v0 = origin_pixel(config, image_size)
    return u0 - np.asarray(y) / config.metres_per_pixel, v0 - np.asarray(x) / config.metres_per_pixel


def pixel_yaw_to_vehicle(angle: np.ndarray) -> np.ndarray:
    """A pixel-space angle (atan2(dv, du)) as a REP 103 yaw: (du, dv) maps to (x, y) = (-dv, -du).
    The swap is its own inverse, so the same function turns a yaw back into a pixel angle."""
    return np.arctan2(-np.cos(angle), -np.sin(angle))

@dataclass(frozen=True)
class SlotGeometry:
    """Slots in metres of the vehicle frame (REP 103), one row per slot in the order of `Slots`.

    A slot is the parallelogram with the entrance from `a` to `b` and sides of length `depth`
    along `yaw`, the direction a car drives in (into the slot, along the separators); `centre`
    is its centre and `width` the distance between its separators (the entrance length when the
    separators are square to the entrance, less for a slanted slot).
    """

    a: np.ndarray  # (M, 2) entrance end at junction a
    b: np.ndarray  # (M, 2) entrance end at junction b
    centre: np.ndarray  # (M, 2)
    yaw: np.ndarray  # (M,) rad
    width: np.ndarray  # (M,)
    depth: np.ndarray  # (M,)

    def __len__(self) -> int:
        return len(self.yaw)


def _unit(v: np.ndarray) -> np.ndarray:
    norm = np.linalg.norm(v, axis=-1, keepdims=True)
    return np.divide(v, norm, out=np.zeros_like(v), where=norm > 0)


def slot_geometry(corners: np.ndarray, depth: np.ndarray) -> SlotGeometry:
    """Slot geometry from (M, 4, 2) vehicle-frame corners (a, b, b's far end, a's far end, as the
    slot rules make them) and the slot depths (M,).

    The direction into the slot is the mean of the two separators (a to its far end, b to its
    far end); with zero depth there are none, and it is the entrance normal on the slot's side,
    which in a right-handed frame seen from above is to the left of a to b."""
    corners = np.asarray(corners, dtype=np.float64).reshape(-1, 4, 2)
    depth = np.asarray(depth, dtype=np.float64).reshape(-1)
    a, b, far_b, far_a = corners[:, 0], corners[:, 1], corners[:, 2], corners[:, 3]
    entrance = b - a
    into = _unit(_unit(far_a - a) + _unit(far_b - b))
    normal = _unit(np.stack([-entrance[:, 1], entrance[:, 0]], axis=1))
    into = np.where(np.linalg.norm(into, axis=1, keepdims=True) > 0, into, normal)
    width = np.abs(entrance[:, 0] * into[:, 1] - entrance[:, 1] * into[:, 0])
    centre = (a + b) / 2.0 + depth[:, None] / 2.0 * into
    return SlotGeometry(a, b, centre, np.arctan2(into[:, 1], into[:, 0]), width, depth)


def quaternion_yaw(x: float, y: float, z: float, w: float) -> float:
    """The rotation about z of a quaternion (x, y, z, w) (its yaw; roll and pitch are left out)."""
    return float(np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)))


def yaw_quaternions(yaw: np.ndarray) -> np.ndarray:
    """(M, 4) quaternions (x, y, z, w) of rotations by `yaw` about z."""
    half = np.asarray(yaw, dtype=np.float64).reshape(-1) / 2.0
    zeros = np.zeros_like(half)
    return np.stack([zeros, zeros, np.sin(half), np.cos(half)], axis=1)
