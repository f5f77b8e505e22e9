"""Drawing detections onto images (the node's debug image, replay frames and videos). No ROS imports.

The colours are shared with the RViz markers so an image and the 3-D view read the same way.
"""

from __future__ import annotations

import cv2
import numpy as np

from labcl_ros.detector import Detection
from labcl_ros.structures import SHAPE_NAMES, SLOT_PARALLEL, SLOT_PERPENDICULAR, SLOT_SLANTED

# BGR, indexed by slot kind and by junction shape.
SLOT_COLOURS_BGR: dict[int, tuple[int, int, int]] = {
    SLOT_PERPENDICULAR: (60, 200, 60),  # green
    SLOT_PARALLEL: (230, 160, 40),  # blue
    SLOT_SLANTED: (200, 60, 200),  # magenta
}
JUNCTION_COLOURS_BGR: tuple[tuple[int, int, int], ...] = (
    (0, 0, 255),  # T: red
    (0, 220, 255),  # L: yellow
)


def draw_detection(image_bgr: np.ndarray, detection: Detection) -> np.ndarray:
    """A BGR copy of `image_bgr` (mono is expanded) with slot polygons, junctions, their
    direction arrows and scores drawn in pixels of that image."""
    canvas = cv2.cvtColor(image_bgr, cv2.COLOR_GRAY2BGR) if image_bgr.ndim == 2 else image_bgr.copy()
    height, width = canvas.shape[:2]
    # Detections are normalised, so they scale to whatever size the image has.
    scale = np.array([width / detection.image_size[0], height / detection.image_size[1]])
    size = max(1.0, (width + height) / 1200.0)
    thickness = max(1, round(2 * size))

    for corners, kind in zip(detection.slot_polygons_pixels() * scale, detection.slots.kind):
        points = np.round(corners).astype(np.int32).reshape(-1, 1, 2)
        colour = SLOT_COLOURS_BGR.get(int(kind), (255, 255, 255))
        cv2.polylines(canvas, [points], isClosed=True, color=colour, thickness=thickness, lineType=cv2.LINE_AA)

    u, v, angle = detection.junction_pixels()
    u, v = u * scale[0], v * scale[1]
    arrow = 25.0 * size
    for uk, vk, ak, shape, score in zip(u, v, angle, detection.junctions.shape, detection.junctions.score):
        colour = JUNCTION_COLOURS_BGR[int(shape)]
        start = (int(round(uk)), int(round(vk)))
        end = (int(round(uk + arrow * np.cos(ak))), int(round(vk + arrow * np.sin(ak))))
        cv2.circle(canvas, start, thickness + 2, colour, -1, cv2.LINE_AA)
        cv2.arrowedLine(canvas, start, end, colour, thickness, cv2.LINE_AA, tipLength=0.3)
        label = f"{SHAPE_NAMES[int(shape)]} {score:.2f}"
        cv2.putText(canvas, label, (start[0] + 4, start[1] - 4), cv2.FONT_HERSHEY_SIMPLEX,
                    0.4 * size, colour, max(1, thickness // 2), cv2.LINE_AA)
    return canvas
