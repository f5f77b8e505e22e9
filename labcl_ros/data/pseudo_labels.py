"""Direction pseudo-labels for position-only junctions (the PSDet strips), read from the paint.

A junction's direction is the way its separating line runs from the entrance into the slot,
away from the car. At a labelled point the separating line is a bright painted stripe, so the
direction is the ray from the point, within `max_deviation_deg` of the outward normal (the
entrance line itself runs near +-90 degrees from it and is left out), along which the paint is
brighter than on both sides, less what the ray opposite it shows (the entrance line of a T runs
on through the point; the separating line ends there). Where no ray is bright enough by `min_contrast` grey levels the
direction stays unknown (NaN), and the training masks leave that cell out of the direction loss.

This is a guess, not truth: it is off for worn paint, shadows and stitching seams, which is why
it is switchable (`DataSource.pseudo_directions`) and its error is measured on labels that do
carry a direction (`labcl_eval --pseudo-directions --data DIR`). Lengths are pixels of the
image the points are in (600 px for PS2.0 images and the 192 x 600 strip frame alike).

No ROS imports.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class PaintDirectionConfig:
    max_deviation_deg: float = 70.0  # from the outward normal: oblique separators lean up to ~60
    step_deg: float = 2.0
    ray_start_px: float = 10.0  # past the entrance line's own paint, which the point sits on
    ray_length_px: float = 50.0
    ray_samples: int = 16
    side_offset_px: float = 8.0  # beside a 4 to 10 px wide stripe, on bare ground
    blur_sigma_px: float = 1.5
    min_contrast: float = 10.0  # grey levels the stripe is brighter than both of its sides
    min_inside: float = 0.6  # share of a ray's samples that must fall inside the image

    def validate(self) -> None:
        if not 0 < self.max_deviation_deg < 90:
            raise ValueError(f"max_deviation_deg must be in (0, 90), got {self.max_deviation_deg}")
        if not (self.step_deg > 0 and self.ray_length_px > 0 and self.ray_samples >= 2
                and self.side_offset_px > 0 and 0 < self.min_inside <= 1):
            raise ValueError(f"invalid paint-direction settings: {self}")


DEFAULT_PAINT_DIRECTIONS = PaintDirectionConfig()


def paint_directions(image_bgr: np.ndarray, points: np.ndarray, outward: np.ndarray,
                     config: PaintDirectionConfig = DEFAULT_PAINT_DIRECTIONS) -> np.ndarray:
    """The direction in radians of each point, NaN where no stripe is bright enough.

    `points` are (N, 2) continuous pixel coordinates (u, v) (0 at the first pixel's outer edge),
    `outward` the (N,) angle of the normal pointing away from the car (0: +u, pi: -u). Angles are
    `atan2(dv, du)` in pixels, as `Junctions.direction`."""
    config.validate()
    points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    outward = np.broadcast_to(np.asarray(outward, dtype=np.float64), (len(points),))
    if len(points) == 0:
        return np.zeros(0)
    grey = cv2.cvtColor(image_bgr, cv2.COLOR_BGR2GRAY).astype(np.float32)
    grey = cv2.GaussianBlur(grey, (0, 0), config.blur_sigma_px)
    # Stripe contrast on the whole circle of rays, then the candidates near the outward normal.
    steps = round(360 / config.step_deg)
    step = 2 * math.pi / steps
    circle = outward[:, None] + step * np.arange(steps)[None, :]  # (N, S), index 0: the normal
    contrast = _stripe_contrast(grey, points, circle, config)
    # The entrance line runs on through the point (a T) while the separating line ends at it, so
    # a ray is worth its contrast less what the ray opposite it shows.
    opposite = np.roll(contrast, -steps // 2, axis=1)
    score = contrast - np.maximum(np.nan_to_num(opposite, nan=0.0, neginf=0.0), 0.0)
    reach = round(config.max_deviation_deg / config.step_deg)
    candidates = np.r_[np.arange(0, reach + 1), np.arange(steps - reach, steps)]
    best = candidates[np.argmax(score[:, candidates], axis=1)]
    rows = np.arange(len(points))
    strength = score[rows, best]
    # Parabolic refinement between the two neighbouring angles (a stripe is wider than one step).
    left = score[rows, (best - 1) % steps]
    right = score[rows, (best + 1) % steps]
    with np.errstate(invalid="ignore", divide="ignore"):  # rays off the image score -inf
        curvature = left - 2 * strength + right
        shift = np.where(np.isfinite(curvature) & (curvature < 0), 0.5 * (left - right) / curvature, 0.0)
    direction = circle[rows, best] + np.clip(np.nan_to_num(shift), -1, 1) * step
    direction = np.arctan2(np.sin(direction), np.cos(direction))
    sure = np.isfinite(strength) & (strength >= config.min_contrast)
    return np.where(sure, direction, np.nan)


def _stripe_contrast(grey: np.ndarray, points: np.ndarray, angles: np.ndarray, config: PaintDirectionConfig
                     ) -> np.ndarray:
    """(N, K) mean grey levels by which the ray at each angle is brighter than both rays beside it,
    -inf where too little of it lies inside the image."""
    height, width = grey.shape
    radii = np.linspace(config.ray_start_px, config.ray_start_px + config.ray_length_px, config.ray_samples)
    offsets = np.array([0.0, -config.side_offset_px, config.side_offset_px])
    cos, sin = np.cos(angles)[..., None, None], np.sin(angles)[..., None, None]
    # (N, K, 3 rays: stripe, one side, other side, R samples); pixel centres sit at index + 0.5.
    u = points[:, 0, None, None, None] + radii * cos - offsets[:, None] * sin - 0.5
    v = points[:, 1, None, None, None] + radii * sin + offsets[:, None] * cos - 0.5
    inside = ((u >= 0) & (u <= width - 1) & (v >= 0) & (v <= height - 1)).all(axis=2)
    values = cv2.remap(grey, u.reshape(-1, len(radii)).astype(np.float32), v.reshape(-1, len(radii)).astype(np.float32),
                       cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).reshape(u.shape)
    margin = values[:, :, 0] - np.maximum(values[:, :, 1], values[:, :, 2])  # (N, K, R)
    count = inside.sum(axis=2)
    contrast = np.where(inside, margin, 0.0).sum(axis=2) / np.maximum(count, 1)
    contrast[count < config.min_inside * len(radii)] = -np.inf
    return contrast


def side_normal(side: str) -> float:
    """The outward normal of a PSDet strip: its slots run away from the car, which touches the
    strip's right edge on the left side and its left edge on the right side."""
    if side == "left":
        return math.pi
    if side == "right":
        return 0.0
    raise ValueError(f"side must be 'left' or 'right', got {side!r}")
