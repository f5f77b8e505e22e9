"""The paint's contrast at a junction, on painted Ls in flat grey images."""

from __future__ import annotations

import numpy as np
import pytest

from labcl_ros.data.paint import paint_contrast
from labcl_ros.structures import SHAPE_L, Junctions


def painted_l(width: int, height: int, corners: list[tuple[int, int, int]], ground: int = 90) -> np.ndarray:
    """A flat grey BGR image with an L of 6 px wide lines, 40 px long, at each (x, y, brightness
    above the ground) in pixels of the image drawn 600 px tall, drawn `height` px tall."""
    image = np.full((height, width, 3), ground, np.uint8)
    scale = height / 600
    for x, y, above in corners:
        x0, y0, half, length = (round(v * scale) for v in (x, y, 3, 40))
        image[y0 - half:y0 + half, x0 - half:x0 + length] = ground + above  # along x
        image[y0 - half:y0 + length, x0 - half:x0 + half] = ground + above  # along y
    return image


def at(corners: list[tuple[int, int, int]], width_600: float) -> Junctions:
    """The corners as junctions of an image `width_600` px wide at the 600 px scale."""
    x, y = (np.array([c[k] for c in corners], np.float64) for k in (0, 1))
    count = len(corners)
    return Junctions(x / width_600, y / 600, np.zeros(count), np.full(count, SHAPE_L, np.int64), np.ones(count))


def test_the_contrast_is_the_markings_brightness_over_the_ground() -> None:
    corners = [(100, 100, 60), (300, 300, 15), (500, 200, 0)]
    for size in (600, 300):  # the windows scale with the image
        assert paint_contrast(painted_l(size, size, corners), at(corners, 600)) == pytest.approx([60, 15, 0])
    # Grey levels are the mean of the channels, so the channel order does not matter.
    tinted = painted_l(600, 600, corners)
    tinted[..., 0] = 90
    assert paint_contrast(tinted, at(corners, 600)) == pytest.approx([40, 10, 0])


def test_a_strip_scales_by_its_height() -> None:
    """A 192 x 600 PSDet strip and its 96 x 300 copy: the windows follow the 600 px height, not
    the narrow width (by the width the ground window would be a third as wide and all paint)."""
    corners = [(60, 100, 30), (60, 400, 10)]
    for width, height in ((192, 600), (96, 300)):
        measured = paint_contrast(painted_l(width, height, corners), at(corners, 192))
        assert measured == pytest.approx([30, 10])


def test_windows_clipped_at_the_border_and_no_junctions() -> None:
    corners = [(4, 4, 50)]
    assert paint_contrast(painted_l(600, 600, corners), at(corners, 600)) == pytest.approx([50])
    assert paint_contrast(painted_l(600, 600, []), Junctions.empty()).shape == (0,)
