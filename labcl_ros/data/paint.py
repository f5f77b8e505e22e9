"""The paint's contrast at a junction: how bright its markings stand over the ground.

Worn, faint paint is where the detector loses most of its synthetic junctions; evaluation counts
the misses by it (labcl_ros.evaluation.errors) and training can weigh such junction cells more
(`loss.faint_paint_weight`). Both measure it with this one function.

No ROS imports.
"""

from __future__ import annotations

import numpy as np

from labcl_ros.data.labels import PS2_IMAGE_SIZE
from labcl_ros.structures import Junctions

# The windows at 600 px: the paint at the junction, and the ground around it.
PAINT_RADIUS_PX = 6
GROUND_RADIUS_PX = 20


def paint_contrast(image: np.ndarray, junctions: Junctions) -> np.ndarray:
    """Each junction's paint contrast in grey levels (the mean of the colour channels): the 90th
    percentile of the window of PAINT_RADIUS_PX around it (the brightest paint there) minus the
    median of the window of GROUND_RADIUS_PX (mostly ground). The radii are pixels of a 600 px
    tall frame, scaled with the image's height (a PS2.0 image, a 192 x 600 strip and its
    half-size copy alike). Markings are brighter than the ground, so faint or worn paint scores low."""
    height, width = image.shape[:2]
    scale = height / PS2_IMAGE_SIZE
    paint, ground = (max(1, round(r * scale)) for r in (PAINT_RADIUS_PX, GROUND_RADIUS_PX))
    x = np.clip(np.round(junctions.x * width).astype(int), 0, width - 1)
    y = np.clip(np.round(junctions.y * height).astype(int), 0, height - 1)
    contrast = np.empty(len(x), np.float64)
    # One label at a time: a few per image, and the windows are clipped at the border. Only the
    # ground window is turned grey (training measures every view).
    for k, (u, v) in enumerate(zip(x, y)):
        top, left = max(v - ground, 0), max(u - ground, 0)
        window = image[top:v + ground + 1, left:u + ground + 1].astype(np.float32)
        grey = window.mean(axis=2) if window.ndim == 3 else window
        u0, v0 = u - left, v - top
        inner = grey[max(v0 - paint, 0):v0 + paint + 1, max(u0 - paint, 0):u0 + paint + 1]
        contrast[k] = _quantile(inner, 0.9) - _quantile(grey, 0.5)
    return contrast


def _quantile(values: np.ndarray, q: float) -> float:
    """np.quantile's linear interpolation, from one sort (np.quantile's overhead is most of the
    time on windows this small)."""
    ordered = np.sort(values, axis=None)
    position = q * (len(ordered) - 1)
    low = int(position)
    high = min(low + 1, len(ordered) - 1)
    return float(ordered[low] + (ordered[high] - ordered[low]) * (position - low))
