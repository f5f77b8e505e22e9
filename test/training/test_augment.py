"""Views carry their labels: a junction drawn on the image stays under its label after the warp, and
the cells that reach into a band where the labels are silent are told apart."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from labcl_ros.data.psdet import strip_truth
from labcl_ros.geometry import direction_to_pixels
from labcl_ros.harness.reference_augment import photometric_reference
from labcl_ros.structures import Junctions
from labcl_ros.training.augment import labelled_cells, photometric, random_strip_view, random_view, view_affine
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
    view, moved, _ = random_view(image, junctions, size, np.random.default_rng(seed), GEOMETRY_ONLY)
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


def drawn_strip() -> tuple[np.ndarray, Junctions]:
    """A 192 x 600 strip with a white dot at each point and a green arm along its pixel direction."""
    points = np.array([[120.0, 100.0], [60.0, 290.0], [150.0, 480.0]])
    directions = np.array([math.pi, 2.5, -0.4])  # pixel angles
    image = np.zeros((600, 192, 3), np.uint8)
    for (u, v), d in zip(points, directions):
        end = (u + 40 * math.cos(d), v + 40 * math.sin(d))
        cv2.line(image, (round(u - 0.5), round(v - 0.5)), (round(end[0] - 0.5), round(end[1] - 0.5)), (0, 128, 0), 5)
        cv2.circle(image, (round(u - 0.5), round(v - 0.5)), 5, (255, 255, 255), -1)
    return image, strip_truth(points, directions).junctions


def test_a_strip_view_keeps_its_own_shape_one_scale_and_its_labels() -> None:
    image, junctions = drawn_strip()
    size = (48, 128)
    turns = set()
    for seed in range(12):
        view, moved, _ = random_strip_view(image, junctions, size, np.random.default_rng(seed), GEOMETRY_ONLY)
        assert view.shape == (128, 48, 3)
        assert len(moved) >= 1
        pixel_directions = direction_to_pixels(moved.direction, size)
        for x, y, d in zip(moved.x, moved.y, pixel_directions):
            u, v = x * size[0], y * size[1]
            assert pixel(view, u, v)[0] > 120, "the white dot lies under the junction"
            # One scale on both axes: the arm lies along the pixel direction the label says.
            along = (u + 5 * math.cos(d), v + 5 * math.sin(d))
            if 0 <= along[0] < size[0] and 0 <= along[1] < size[1]:
                assert pixel(view, *along)[1] > 40
        # The first point's arm points to -u in the strip: a half turn makes it +u.
        level = np.abs(np.sin(pixel_directions)) < 0.05
        turns.update(bool(c > 0) for c in np.cos(pixel_directions[level]))
    assert turns == {False, True}, "both a half turn and none occur"


def test_junctions_leaving_the_view_are_dropped() -> None:
    image, junctions = drawn_scene()
    config = AugmentConfig(rotation_deg=0.0, crop_scale=[0.2, 0.2], crop_ratio=[1.0, 1.0], blur_prob=0.0,
                           erase_prob=0.0, brightness=0.0, contrast=0.0, saturation=0.0)
    counts = {len(random_view(image, junctions, 64, np.random.default_rng(s), config)[1]) for s in range(20)}
    assert min(counts) < len(junctions)


def test_labelled_cells_of_an_unwarped_view_are_the_cells_inside_the_window() -> None:
    # A 100 px image seen whole on a 10 x 10 grid, labels silent within 15 px of each edge: cells
    # 2 to 7 lie wholly inside [15, 85], cells 1 and 8 reach into the band, cells 0 and 9 too.
    affine = view_affine((100, 100), 100, 0.0, (0.0, 0.0, 100.0, 100.0))
    cells = labelled_cells(affine, (100, 100), 100, (10, 10), (0.15, 0.15, 0.85, 0.85))
    inside = np.zeros(10, bool)
    inside[2:8] = True
    assert np.array_equal(cells, (inside[:, None] & inside[None, :]).astype(np.float32))


def test_labelled_cells_off_the_image_are_background_and_follow_a_turn() -> None:
    # The crop reaches 50 px past the right edge: its cells there are black fill, known background;
    # the columns that cover the band (80 to 100 px) and the image's first 20 px are unknown.
    affine = view_affine((100, 100), 150, 0.0, (0.0, 0.0, 150.0, 150.0))
    cells = labelled_cells(affine, (100, 100), 150, (15, 15), (0.2, 0.2, 0.8, 0.8))
    columns = cells[7]  # a middle row (70 to 80 px), inside the window vertically
    assert columns.tolist() == [0, 0] + [1] * 6 + [0, 0] + [1] * 5
    assert np.all(cells[10:] == 1)  # rows wholly below the image
    # A quarter turn about the centre maps the window onto itself: the same cells, turned.
    square = view_affine((100, 100), 100, 0.0, (0.0, 0.0, 100.0, 100.0))
    turned = view_affine((100, 100), 100, math.pi / 2, (0.0, 0.0, 100.0, 100.0))
    window = (0.12, 0.33, 0.88, 0.67)  # edges off the cell lines, symmetric about the centre
    plain = labelled_cells(square, (100, 100), 100, (10, 10), window)
    assert np.array_equal(labelled_cells(turned, (100, 100), 100, (10, 10), window), np.rot90(plain))


def test_photometric_keeps_shape_and_type_and_changes_pixels() -> None:
    image = np.random.default_rng(0).integers(0, 256, (64, 64, 3), dtype=np.uint8)
    config = AugmentConfig(blur_prob=1.0, erase_prob=1.0)
    out = photometric(image, np.random.default_rng(1), config)
    assert out.shape == image.shape and out.dtype == np.uint8
    assert not np.array_equal(out, image)


def test_colour_jitter_as_one_matrix_matches_the_float_passes_within_one_grey_level() -> None:
    """The one-pass jitter against today's seven float passes (`photometric_reference`): the same
    draws, so only rounding differs (cv2 rounds where the float form truncated)."""
    config = AugmentConfig(blur_prob=0.0, erase_prob=0.0, brightness=0.5, contrast=0.5, saturation=0.8)
    for seed in range(20):
        image = np.random.default_rng(seed).integers(0, 256, (48, 40, 3), dtype=np.uint8)
        fast = photometric(image, np.random.default_rng(100 + seed), config).astype(int)
        today = photometric_reference(image, np.random.default_rng(100 + seed), config).astype(int)
        assert np.abs(fast - today).max() <= 1
    # The strong jitter saturates some pixels: the bound above held at 0 and 255 too.
    assert (fast == 255).any() and (fast == 0).any()


def test_colour_jitter_keeps_the_random_stream_of_the_float_passes() -> None:
    """Blur and erasing draw after the jitter: the same numbers in both forms, so the same boxes."""
    config = AugmentConfig(blur_prob=0.0, erase_prob=1.0)
    image = np.full((64, 64, 3), 128, dtype=np.uint8)
    rng_fast, rng_today = np.random.default_rng(3), np.random.default_rng(3)
    fast, today = photometric(image, rng_fast, config), photometric_reference(image, rng_today, config)
    assert rng_fast.random() == rng_today.random()
    assert np.array_equal(fast != fast[0, 0], today != today[0, 0])
