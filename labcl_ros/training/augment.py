"""Random views of a labelled image: rotation and resized crop as one affine warp with the
labels carried along, then colour jitter, Gaussian blur and random erasing.

Geometry is worked out in continuous pixel coordinates (pixel i spans [i, i + 1), so a label at
normalised x lies at u = x * width, see `geometry`); cv2 samples at pixel centres, hence the
half-pixel shifts. Junctions that leave the view are dropped. A view keeps its affine, so that
`labelled_cells` can tell which of its cells the source's labels speak for.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

import cv2
import numpy as np

from labcl_ros.structures import Junctions
from labcl_ros.training.config import AugmentConfig

# BT.601 luma weights for RGB, as torchvision's colour jitter uses them.
LUMA = np.array([0.299, 0.587, 0.114], dtype=np.float32)


Size = int | tuple[int, int]  # a square view's side, or (width, height)


class View(NamedTuple):
    image: np.ndarray  # RGB uint8
    junctions: Junctions  # normalised in the view
    affine: np.ndarray  # 2 x 3, source pixels to view pixels (view_affine)


def _width_height(size: Size) -> tuple[int, int]:
    return (size, size) if isinstance(size, int) else size


def view_affine(source_size: tuple[int, int], out_size: Size, angle: float, crop: tuple[float, float, float, float]
                ) -> np.ndarray:
    """2 x 3 map of continuous pixel coordinates from the source image to the view.

    The source is rotated by `angle` (radians, counter-clockwise on screen) about its centre, then
    the crop (x0, y0, width, height, in source pixels of the rotated frame) is scaled to the view."""
    width, height = source_size
    out_width, out_height = _width_height(out_size)
    centre = np.array([width / 2.0, height / 2.0])
    cos, sin = math.cos(angle), math.sin(angle)
    # Image y points down, so a counter-clockwise turn on screen is [[c, s], [-s, c]].
    rotation = np.array([[cos, sin], [-sin, cos]])
    x0, y0, crop_w, crop_h = crop
    scale = np.diag([out_width / crop_w, out_height / crop_h])
    linear = scale @ rotation
    shift = scale @ (centre - rotation @ centre - np.array([x0, y0]))
    return np.concatenate([linear, shift[:, None]], axis=1)


def warp_image(image: np.ndarray, affine: np.ndarray, out_size: Size) -> np.ndarray:
    """Apply a continuous-coordinate affine with cv2 (pixel-centre convention)."""
    linear, shift = affine[:, :2], affine[:, 2]
    centre_shift = linear @ np.array([0.5, 0.5]) + shift - 0.5
    matrix = np.concatenate([linear, centre_shift[:, None]], axis=1)
    return cv2.warpAffine(image, matrix, _width_height(out_size), flags=cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_CONSTANT, borderValue=(0, 0, 0))


def warp_junctions(junctions: Junctions, affine: np.ndarray, source_size: tuple[int, int],
                   out_size: Size) -> Junctions:
    """Junctions (normalised in the source) moved into the view; those outside it are dropped."""
    width, height = source_size
    out_width, out_height = _width_height(out_size)
    linear, shift = affine[:, :2], affine[:, 2]
    points = np.stack([junctions.x * width, junctions.y * height], axis=0)
    u, v = linear @ points + shift[:, None]
    # Directions live in normalised space: to pixels, through the linear part, back.
    vectors = linear @ np.stack([np.cos(junctions.direction) * width, np.sin(junctions.direction) * height])
    x, y = u / out_width, v / out_height
    direction = np.arctan2(vectors[1] / out_height, vectors[0] / out_width)
    moved = Junctions(x, y, direction, junctions.shape, junctions.score)
    inside = (x >= 0) & (x < 1) & (y >= 0) & (y < 1)
    return moved.select(np.nonzero(inside)[0])


def labelled_cells(affine: np.ndarray, source_size: tuple[int, int], out_size: Size, grid: tuple[int, int],
                   window: tuple[float, float, float, float]) -> np.ndarray:
    """(rows, columns) float32 of a view's grid: 1 where the cell lies wholly inside the source's
    label `window` (x0, y0, x1, y1, normalised in the source) or wholly off the source image (black
    fill), 0 where it reaches into the band between them, where the labels are silent.

    Each cell is mapped back to the source and bounded by the box of its four corners there."""
    width, height = source_size
    out_width, out_height = _width_height(out_size)
    columns, rows = grid
    inverse = cv2.invertAffineTransform(affine)
    linear, shift = inverse[:, :2], inverse[:, 2]
    cell = np.array([out_width / columns, out_height / rows])
    u, v = np.meshgrid((np.arange(columns) + 0.5) * cell[0], (np.arange(rows) + 0.5) * cell[1])
    cx, cy = (linear @ np.stack([u.ravel(), v.ravel()]) + shift[:, None]).reshape(2, rows, columns)
    corners = linear @ (np.array([[1, 1], [1, -1], [-1, 1], [-1, -1]]).T * (cell[:, None] / 2))
    rx, ry = np.abs(corners).max(axis=1)
    x0, y0, x1, y1 = window[0] * width, window[1] * height, window[2] * width, window[3] * height
    inside = (cx - rx >= x0) & (cx + rx <= x1) & (cy - ry >= y0) & (cy + ry <= y1)
    off_image = (cx + rx <= 0) | (cx - rx >= width) | (cy + ry <= 0) | (cy - ry >= height)
    return (inside | off_image).astype(np.float32)


def random_crop(rng: np.random.Generator, size: tuple[int, int], config: AugmentConfig
                ) -> tuple[float, float, float, float]:
    width, height = size
    area = rng.uniform(*config.crop_scale) * width * height
    ratio = math.exp(rng.uniform(math.log(config.crop_ratio[0]), math.log(config.crop_ratio[1])))
    crop_w = min(width, math.sqrt(area * ratio))
    crop_h = min(height, math.sqrt(area / ratio))
    return rng.uniform(0, width - crop_w), rng.uniform(0, height - crop_h), crop_w, crop_h


def colour_jitter_matrix(image: np.ndarray, brightness: float, contrast: float, saturation: float
                         ) -> np.ndarray:
    """Brightness, contrast (about the mean grey) and saturation (about each pixel's grey), applied
    one after another as torchvision does, are together one affine map of colour: 3 x 4, for
    cv2.transform, so the jitter is one pass over the pixels instead of seven float passes.

    x -> b x; then c (x - m) + m, m the mean grey of b x; then s x + (1 - s) grey(x). With
    sum(luma) = 1 that is c b (s I + (1 - s) 1 luma^T) x + (1 - c) m."""
    mean_grey = brightness * float(np.dot(cv2.mean(image)[:3], LUMA))
    linear = contrast * brightness * (saturation * np.eye(3) + (1 - saturation) * np.outer(np.ones(3), LUMA))
    return np.concatenate([linear, np.full((3, 1), (1 - contrast) * mean_grey)], axis=1)


def photometric(image: np.ndarray, rng: np.random.Generator, config: AugmentConfig) -> np.ndarray:
    """Colour jitter, then blur and erasing, each with its probability; RGB uint8 in and out."""
    brightness = rng.uniform(1 - config.brightness, 1 + config.brightness)
    contrast = rng.uniform(1 - config.contrast, 1 + config.contrast)
    saturation = rng.uniform(1 - config.saturation, 1 + config.saturation)
    # cv2.transform rounds and saturates to uint8, as the clip to [0, 255] did.
    out = cv2.transform(image, colour_jitter_matrix(image, brightness, contrast, saturation))
    return blur_and_erase(out, rng, config)


def blur_and_erase(out: np.ndarray, rng: np.random.Generator, config: AugmentConfig) -> np.ndarray:
    """Gaussian blur and random erasing of a jittered view, each with its probability (erasing in place)."""
    if rng.random() < config.blur_prob:
        out = cv2.GaussianBlur(out, (0, 0), rng.uniform(*config.blur_sigma))
    if rng.random() < config.erase_prob:
        height, width = out.shape[:2]
        area = rng.uniform(*config.erase_area) * width * height
        aspect = math.exp(rng.uniform(math.log(0.3), math.log(1 / 0.3)))
        erase_w = int(min(width, round(math.sqrt(area * aspect))))
        erase_h = int(min(height, round(math.sqrt(area / aspect))))
        top = int(rng.integers(0, height - erase_h + 1))
        left = int(rng.integers(0, width - erase_w + 1))
        out[top:top + erase_h, left:left + erase_w] = rng.integers(0, 256, (erase_h, erase_w, 3), dtype=np.uint8)
    return out


Photometric = Callable[[np.ndarray, np.random.Generator, AugmentConfig], np.ndarray]


def random_view(image_rgb: np.ndarray, junctions: Junctions, out_size: int, rng: np.random.Generator,
                config: AugmentConfig, colour: Photometric = photometric) -> View:
    """One augmented view (out_size x out_size RGB uint8) and its junctions; `colour` the
    photometric part (swappable for the float form that `labcl_bench --train` times as today's)."""
    source_size = (image_rgb.shape[1], image_rgb.shape[0])
    angle = math.radians(rng.uniform(-config.rotation_deg, config.rotation_deg))
    crop = random_crop(rng, source_size, config)
    return _warped_view(image_rgb, junctions, out_size, angle, crop, rng, config, colour)


def random_strip_view(image_rgb: np.ndarray, junctions: Junctions, out_size: tuple[int, int],
                      rng: np.random.Generator, config: AugmentConfig, colour: Photometric = photometric
                      ) -> View:
    """One augmented view of a PSDet strip at its own size: out_size (width, height) is narrow, so
    the strip keeps its long axis vertical (a half turn or none, which also swaps the car's side;
    the half turn only where `rotation_deg` reaches 90) and one scale on both axes (a crop of the
    view's shape, `crop_scale` of the height squared; where it is wider than the strip, black fills
    the rest, as beside the car)."""
    height, width = image_rgb.shape[:2]
    out_width, out_height = out_size
    crop_h = height * math.sqrt(rng.uniform(*config.crop_scale))
    crop_w = crop_h * out_width / out_height
    x0 = rng.uniform(min(0.0, width - crop_w), max(0.0, width - crop_w))
    y0 = rng.uniform(0.0, height - crop_h)
    angle = math.pi if config.rotation_deg >= 90.0 and rng.random() < 0.5 else 0.0
    return _warped_view(image_rgb, junctions, out_size, angle, (x0, y0, crop_w, crop_h), rng, config, colour)


def _warped_view(image_rgb: np.ndarray, junctions: Junctions, out_size: Size, angle: float,
                 crop: tuple[float, float, float, float], rng: np.random.Generator, config: AugmentConfig,
                 colour: Photometric) -> View:
    """The rotated crop warped to the view, its photometry, and the junctions carried along."""
    source_size = (image_rgb.shape[1], image_rgb.shape[0])
    affine = view_affine(source_size, out_size, angle, crop)
    view = warp_image(image_rgb, affine, out_size)
    return View(colour(view, rng, config), warp_junctions(junctions, affine, source_size, out_size), affine)
