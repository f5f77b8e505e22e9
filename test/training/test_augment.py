"""Views carry their labels: a junction drawn on the image stays under its label after the warp."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from labcl_ros.structures import Junctions
from labcl_ros.training.augment import photometric, random_view
from labcl_ros.training.config import AugmentConfig

GEOMETRY_ONLY = AugmentConfig(blur_prob=0.0, erase_prob=0.0, brightness=0.0, contrast=0.0, saturation=0.0,
                              crop_scale=[0.5, 1.0], crop_ratio=[0.7, 1.4])


def drawn_scene(size: int = 300) -> tuple[np.ndarray, Junctions]:
    """A black image with a white dot at each junction and a grey arm along its direction."""
    junctions = Junctions(x=[0.3, 0.7, 0.5, 0.25], y=[0.3, 0.4, 0.75, 0.6],
                          direction=[0.0, math.pi / 2, -2.5, 1.0], shape=[0, 1, 0, 1], score=[1, 1, 1, 1])
    image = np.zeros((size, size, 3), np.uint8)
    for x, y, d in zip(junctions.x, junctions.y, junctions.direction):
        u, v = x * size, y * size
        end = (u + 40 * math.cos(d), v + 40 * math.sin(d))
        cv2.line(image, (round(u - 0.5), round(v - 0.5)), (round(end[0] - 0.5), round(end[1] - 0.5)), (0, 128, 0), 5)
        cv2.circle(image, (round(u - 0.5), round(v - 0.5)), 4, (255, 255, 255), -1)
    return image, junctions


def pixel(view: np.ndarray, u: float, v: float) -> np.ndarray:
    return view[int(np.clip(math.floor(v), 0, view.shape[0] - 1)), int(np.clip(math.floor(u), 0, view.shape[1] - 1))]


@pytest.mark.parametrize("seed", range(8))
def test_junctions_and_directions_follow_the_image(seed: int) -> None:
    image, junctions = drawn_scene()
    size = 128
    view, moved = random_view(image, junctions, size, np.random.default_rng(seed), GEOMETRY_ONLY)
    assert view.shape == (size, size, 3)
    assert np.all((moved.x >= 0) & (moved.x < 1) & (moved.y >= 0) & (moved.y < 1))
    assert len(moved) >= 1
    for x, y, d in zip(moved.x, moved.y, moved.direction):
        u, v = x * size, y * size
        assert pixel(view, u, v)[0] > 120, "the white dot lies under the junction"
        # Along the new direction, past the dot, lies the green arm; opposite it lies nothing.
        along = (u + 8 * math.cos(d) * 128 / 300 / 0.9, v + 8 * math.sin(d) * 128 / 300 / 0.9)
        if 0 <= along[0] < size and 0 <= along[1] < size:
            assert pixel(view, *along)[1] > 40
    # Every bright dot left in the view has a label: none was dropped that is still visible.
    bright = cv2.connectedComponentsWithStats((view[..., 0] > 200).astype(np.uint8))[3][1:]
    labelled = np.stack([moved.x * size, moved.y * size], axis=1)
    for centre in bright:
        inside = np.all((centre > 3) & (centre < size - 3))
        if inside:
            assert np.min(np.linalg.norm(labelled - centre, axis=1)) < 4


def test_junctions_leaving_the_view_are_dropped() -> None:
    image, junctions = drawn_scene()
    config = AugmentConfig(rotation_deg=0.0, crop_scale=[0.2, 0.2], crop_ratio=[1.0, 1.0], blur_prob=0.0,
                           erase_prob=0.0, brightness=0.0, contrast=0.0, saturation=0.0)
    counts = {len(random_view(image, junctions, 64, np.random.default_rng(s), config)[1]) for s in range(20)}
    assert min(counts) < len(junctions)


def test_photometric_keeps_shape_and_type_and_changes_pixels() -> None:
    image = np.random.default_rng(0).integers(0, 256, (64, 64, 3), dtype=np.uint8)
    config = AugmentConfig(blur_prob=1.0, erase_prob=1.0)
    out = photometric(image, np.random.default_rng(1), config)
    assert out.shape == image.shape and out.dtype == np.uint8
    assert not np.array_equal(out, image)
