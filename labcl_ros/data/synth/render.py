"""Appearance of a synthetic around-view mosaic: ground, paint, parked cars, light, camera.

Everything is drawn on 600 x 600 float32 images with vectorised numpy and cv2; noise fields are
drawn at low resolution and upscaled, which keeps a scene well under 100 ms on one core.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from labcl_ros.data.synth.layout import EGO_CAR, IMAGE_SIZE, SEPARATOR_LENGTH, Layout, sample_layout
from labcl_ros.structures import Junctions

SIZE = IMAGE_SIZE
CENTRE = np.array([SIZE / 2, SIZE / 2])
# cv2 draws with integer coordinates; 4 fractional bits keep sub-pixel line positions.
SHIFT = 4


@dataclass
class Scene:
    image: np.ndarray  # (600, 600, 3) BGR uint8
    junctions: Junctions  # normalised coordinates
    slots: np.ndarray  # (M, 2) int, 0-based ordered pairs (a, b)
    slot_angles: np.ndarray  # (M,) degrees


def _noise(rng: np.random.Generator, cells: int, channels: int = 1) -> np.ndarray:
    """Smooth noise in about [-1, 1]: a cells x cells random grid upscaled to the image."""
    grid = rng.standard_normal((cells, cells, channels)).astype(np.float32)
    field = cv2.resize(grid, (SIZE, SIZE), interpolation=cv2.INTER_CUBIC)
    return field.reshape(SIZE, SIZE, channels)


def _fractal(rng: np.random.Generator, octaves: tuple[int, ...] = (4, 12, 40, 150)) -> np.ndarray:
    total = np.zeros((SIZE, SIZE, 1), np.float32)
    amplitude = 1.0
    for cells in octaves:
        total += amplitude * _noise(rng, cells)
        amplitude *= 0.55
    return total / 2.0


GROUNDS = ("asphalt", "concrete", "epoxy", "tiles", "brick", "grass")


def _ground(rng: np.random.Generator, kind: str) -> np.ndarray:
    """A float32 BGR ground texture in [0, 1]."""
    base = {
        "asphalt": (0.33, 0.33, 0.34), "concrete": (0.55, 0.57, 0.58), "epoxy": (0.45, 0.55, 0.42),
        "tiles": (0.50, 0.52, 0.55), "brick": (0.32, 0.38, 0.52), "grass": (0.18, 0.40, 0.30),
    }[kind]
    if kind == "epoxy" and rng.random() < 0.5:
        base = (0.55, 0.42, 0.32)
    color = np.array(base, np.float32) * rng.uniform(0.75, 1.2) + rng.normal(0, 0.03, 3).astype(np.float32)
    image = np.ones((SIZE, SIZE, 3), np.float32) * color
    grain = {"asphalt": 0.10, "concrete": 0.06, "epoxy": 0.03, "tiles": 0.05, "brick": 0.06, "grass": 0.14}[kind]
    image *= 1.0 + 0.25 * _fractal(rng, (3, 9))
    fine = rng.standard_normal((SIZE // 2, SIZE // 2, 1)).astype(np.float32)
    image += grain * cv2.resize(fine, (SIZE, SIZE), interpolation=cv2.INTER_LINEAR)[..., None]
    if kind in ("tiles", "brick"):
        pitch = rng.uniform(25, 60) if kind == "tiles" else rng.uniform(14, 22)
        angle = rng.uniform(0, np.pi)
        yy, xx = np.mgrid[0:SIZE, 0:SIZE].astype(np.float32)
        u = (xx * np.cos(angle) + yy * np.sin(angle)) / pitch
        v = (-xx * np.sin(angle) + yy * np.cos(angle)) / (pitch * (1.0 if kind == "tiles" else 2.0))
        if kind == "brick":
            u += 0.5 * (np.floor(v) % 2)
        joint = (np.minimum(u % 1.0, 1 - u % 1.0) < 0.06) | (np.minimum(v % 1.0, 1 - v % 1.0) < 0.04)
        image[joint] *= 0.75
        cell_tone = (np.floor(u) * 7.3 + np.floor(v) * 3.1) % 1.0
        image *= (0.93 + 0.14 * cell_tone)[..., None]
    if kind == "grass":
        image += 0.10 * _noise(rng, 200, 3)
    return image


def _paint_mask(layout: Layout, rng: np.random.Generator, width: float) -> np.ndarray:
    """Float32 coverage of the painted lines, worn by smooth noise."""
    mask = np.zeros((SIZE, SIZE), np.uint8)
    scale = 1 << SHIFT
    thickness = max(1, int(round(width)))

    def line(p: np.ndarray, q: np.ndarray) -> None:
        a = tuple(int(v) for v in np.round((p - 0.5) * scale))
        b = tuple(int(v) for v in np.round((q - 0.5) * scale))
        cv2.line(mask, a, b, 255, thickness, cv2.LINE_AA, SHIFT)

    for row in layout.rows:
        first, last = row.xy[0], row.xy[-1]
        start = first if row.starts_here else first - row.entrance * 900.0
        end = last if row.ends_here else last + row.entrance * 900.0
        # An L corner ends the entrance line flush with the separator's outer edge.
        line(start - (row.entrance * width / 2 if row.starts_here else 0), end + (row.entrance * width / 2
                                                                                 if row.ends_here else 0))
        length = SEPARATOR_LENGTH[row.kind] * rng.uniform(0.9, 1.1)
        for p, sep in zip(row.xy, row.separator):
            line(p, p + sep * length)
    coverage = mask.astype(np.float32) / 255.0
    wear = np.clip(0.9 + 0.6 * _fractal(rng, (8, 30, 90)), 0.0, 1.0)[..., 0]
    return coverage * (wear ** rng.uniform(0.5, 2.0))


def _ego_mask() -> np.ndarray:
    x0, y0, x1, y1 = EGO_CAR
    mask = np.zeros((SIZE, SIZE), np.float32)
    mask[int(y0):int(y1), int(x0):int(x1)] = 1.0
    return mask


def _parked_cars(image: np.ndarray, layout: Layout, rng: np.random.Generator) -> None:
    """Cars in some slots, stretched radially away from the ego car as AVM stitching does."""
    for row in layout.rows:
        depth = SEPARATOR_LENGTH[row.kind]
        for p, q in zip(row.xy[:-1], row.xy[1:]):
            if rng.random() > 0.35:
                continue
            sep = row.separator[0]
            inset = rng.uniform(25, 45)
            corners = np.array([p + sep * inset, q + sep * inset, q + sep * depth * 0.95, p + sep * depth * 0.95])
            mid = corners.mean(axis=0)
            corners = mid + (corners - mid) * np.array([0.85, 0.85])
            radial = corners - CENTRE
            stretched = CENTRE + radial * rng.uniform(1.4, 2.2)
            polygon = np.concatenate([corners, stretched])
            hull = cv2.convexHull(np.round((polygon - 0.5) * (1 << SHIFT)).astype(np.int32))
            color = rng.uniform(0.05, 0.9, 3) if rng.random() < 0.6 else np.full(3, rng.uniform(0.05, 0.9))
            mask = np.zeros((SIZE, SIZE), np.uint8)
            cv2.fillConvexPoly(mask, hull, 255, cv2.LINE_AA, SHIFT)
            alpha = (mask.astype(np.float32) / 255.0)[..., None]
            shade = 0.8 + 0.4 * _noise(rng, 6)
            image[:] = image * (1 - alpha) + alpha * np.clip(color * shade, 0, 1)


def _radial_smear(image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Blur along rays from the image centre, stronger far out (log-polar makes it proportional)."""
    flags = cv2.WARP_POLAR_LOG | cv2.INTER_LINEAR
    radius = SIZE * 0.75
    polar = cv2.warpPolar(image, (SIZE, SIZE), tuple(CENTRE), radius, flags)
    k = int(rng.integers(5, 13)) | 1
    polar = cv2.blur(polar, (k, 1))
    return cv2.warpPolar(polar, (SIZE, SIZE), tuple(CENTRE), radius, flags | cv2.WARP_INVERSE_MAP)


def _camera_regions() -> np.ndarray:
    """(600, 600) int: 0 front, 1 right, 2 back, 3 left, split by diagonals from the car corners."""
    x0, y0, x1, y1 = EGO_CAR
    yy, xx = np.mgrid[0:SIZE, 0:SIZE].astype(np.float32) + 0.5
    front = (yy < y0) & (yy - y0 < -(xx - x0) * 1.0) & (yy - y0 < (xx - x1) * 1.0)
    back = (yy > y1) & (yy - y1 > (xx - x0) * 1.0) & (yy - y1 > -(xx - x1) * 1.0)
    right = ~front & ~back & (xx > (x0 + x1) / 2)
    return np.select([front, right, back], [0, 1, 2], 3)


REGIONS = _camera_regions()
EGO = _ego_mask()


def paint_scene(layout: Layout, rng: np.random.Generator) -> np.ndarray:
    """The BGR uint8 image of a layout."""
    ground = _ground(rng, GROUNDS[int(rng.integers(len(GROUNDS)))])
    paint_width = rng.uniform(6.0, 12.0)
    coverage = _paint_mask(layout, rng, paint_width)
    paint_color = np.array([0.92, 0.93, 0.95], np.float32) if rng.random() < 0.8 else np.array(
        [0.15, 0.75, 0.9], np.float32)
    paint = paint_color * rng.uniform(0.75, 1.0)
    image = ground * (1 - coverage[..., None]) + coverage[..., None] * paint
    _parked_cars(image, layout, rng)
    image = _radial_smear(image, rng)
    gains = rng.uniform(0.8, 1.2, (4, 3)).astype(np.float32)
    image *= gains[REGIONS]
    if rng.random() < 0.2:  # night
        light = 0.25 + 0.9 * np.clip(_noise(rng, 3), 0, None)
        image = image * light * rng.uniform(0.4, 0.8)
    image += rng.normal(0, rng.uniform(0.005, 0.03), image.shape).astype(np.float32)
    if rng.random() < 0.5:
        image = cv2.GaussianBlur(image, (0, 0), rng.uniform(0.5, 1.3))
    image *= (1 - EGO)[..., None]
    return np.clip(image * 255.0, 0, 255).astype(np.uint8)


def render_scene(rng: np.random.Generator) -> Scene:
    """A random scene: layout, labels and its rendered image."""
    layout = sample_layout(rng)
    image = paint_scene(layout, rng)
    return Scene(image, layout.junctions(), layout.slots, layout.slot_angles)
