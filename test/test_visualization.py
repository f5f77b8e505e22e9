"""labcl_ros.visualization: slots and junctions drawn where the detection says, on a copy."""

import numpy as np

from labcl_ros.detector import Detection
from labcl_ros.structures import SHAPE_L, SHAPE_T, SLOT_PARALLEL, SLOT_PERPENDICULAR, Junctions, Slots
from labcl_ros.visualization import JUNCTION_COLOURS_BGR, SLOT_COLOURS_BGR, draw_detection


def _detection(size: tuple[int, int]) -> Detection:
    junctions = Junctions(x=[0.3, 0.7], y=[0.4, 0.4], direction=[np.pi / 2, np.pi / 2],
                          shape=[SHAPE_T, SHAPE_L], score=[0.9, 0.8])
    polygon = [[[0.3, 0.4], [0.7, 0.4], [0.7, 0.8], [0.3, 0.8]],
               [[0.1, 0.1], [0.2, 0.1], [0.2, 0.2], [0.1, 0.2]]]
    slots = Slots(a=[0, 0], b=[1, 1], score=[0.85, 0.5], kind=[SLOT_PERPENDICULAR, SLOT_PARALLEL], polygon=polygon)
    return Detection(junctions, slots, size)


def _close(pixel: np.ndarray, colour: tuple[int, int, int]) -> bool:
    return bool(np.abs(pixel.astype(int) - colour).max() <= 40)


def test_draws_slots_and_junctions_in_their_colours() -> None:
    image = np.zeros((300, 400, 3), np.uint8)
    canvas = draw_detection(image, _detection((400, 300)))
    assert not image.any(), "the input must stay untouched"
    assert canvas.shape == image.shape and canvas.dtype == np.uint8
    # The far edge of the perpendicular slot (y = 0.8 * 300 = 240) midway between x = 120 and 280.
    assert _close(canvas[240, 200], SLOT_COLOURS_BGR[SLOT_PERPENDICULAR])
    # A side of the small parallel slot (x = 0.1 * 400 = 40) at y = 45.
    assert _close(canvas[45, 40], SLOT_COLOURS_BGR[SLOT_PARALLEL])
    # Junction dots at (120, 120) and (280, 120), arrows pointing down the image.
    assert _close(canvas[120, 120], JUNCTION_COLOURS_BGR[SHAPE_T])
    assert _close(canvas[120, 280], JUNCTION_COLOURS_BGR[SHAPE_L])
    assert _close(canvas[135, 280], JUNCTION_COLOURS_BGR[SHAPE_L])
    assert not canvas[100, 270].any(), "nothing drawn above the junction, against its direction"
    # Far from everything the image is unchanged.
    assert not canvas[280, 390].any()


def test_mono_input_and_rescaled_image() -> None:
    # The same detection drawn on an image twice its size lands at twice the pixel coordinates.
    canvas = draw_detection(np.zeros((600, 800), np.uint8), _detection((400, 300)))
    assert canvas.shape == (600, 800, 3)
    assert _close(canvas[480, 400], SLOT_COLOURS_BGR[SLOT_PERPENDICULAR])
    assert _close(canvas[240, 240], JUNCTION_COLOURS_BGR[SHAPE_T])


def test_empty_detection_leaves_the_image_as_it_was() -> None:
    image = np.full((50, 60, 3), 7, np.uint8)
    canvas = draw_detection(image, Detection(Junctions.empty(), Slots.empty(), (60, 50)))
    np.testing.assert_array_equal(canvas, image)
    assert canvas is not image
