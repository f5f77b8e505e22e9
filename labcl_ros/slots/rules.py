"""Slots from junction pairs, after DMPR-PS's `inference_slots` and `pair_marking_points`.

Each junction is classified against the line to its partner (the "point shape" of DMPR-PS):
T along the entrance (bridge), T or L along the entrance normal one way or the other, L along
the entrance. The pair is a slot when the two classes agree, and the classes fix the order
(a, b) so that the slot lies on the side of n = (b - a) rotated by -90 degrees, PS2.0's
convention. Everything runs as N x N (and N x N x N for the third-point test) array maths.
"""

from __future__ import annotations

import numpy as np

from labcl_ros.config import SlotConfig
from labcl_ros.structures import (
    SHAPE_T,
    SLOT_PARALLEL,
    SLOT_PERPENDICULAR,
    SLOT_SLANTED,
    Junctions,
    Slots,
)

# DMPR-PS PointShape values.
NONE, L_DOWN, T_DOWN, T_MIDDLE, T_UP, L_UP = range(6)


def angle_diff(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Absolute difference of two angles, in [0, pi]."""
    return np.abs((a - b + np.pi) % (2 * np.pi) - np.pi)


def _unit(v: np.ndarray) -> np.ndarray:
    norm = np.linalg.norm(v, axis=-1, keepdims=True)
    return np.divide(v, norm, out=np.zeros_like(v), where=norm > 0)


def point_shapes(junctions: Junctions, config: SlotConfig) -> np.ndarray:
    """(N, N) DMPR-PS point shape of junction i seen along the vector from i to j."""
    xy = junctions.xy
    v = xy[None, :, :] - xy[:, None, :]  # [i, j] = j - i
    along = np.arctan2(v[..., 1], v[..., 0])
    up = np.arctan2(-v[..., 0], v[..., 1])  # v rotated by -90 degrees: the slot side
    down = np.arctan2(v[..., 0], -v[..., 1])
    direction = junctions.direction[:, None]
    is_t = (junctions.shape == SHAPE_T)[:, None]
    bridge = angle_diff(along, direction) < config.bridge_angle
    sep_up = angle_diff(up, direction) < config.separator_angle
    sep_down = angle_diff(down, direction) < config.separator_angle
    t_code = np.select([bridge, sep_up, sep_down], [T_MIDDLE, T_UP, T_DOWN], NONE)
    # DMPR-PS gives an L no "down" class; PS2.0 labels do have Ls at a slot's b end whose arm
    # runs along the separator (20160816-1-1365), so such an L pairs like an L along the entrance.
    l_code = np.select([bridge, sep_up, sep_down], [L_DOWN, L_UP, L_DOWN], NONE)
    return np.where(is_t, t_code, l_code)


def pair_order(shape_i: np.ndarray, shape_j: np.ndarray) -> np.ndarray:
    """DMPR-PS `pair_marking_points`: 1 for slot (i, j), -1 for slot (j, i), 0 for no slot."""
    invalid = (
        (shape_i == NONE) | (shape_j == NONE)
        | ((shape_i == T_MIDDLE) & (shape_j == T_MIDDLE))
        | ((shape_i > T_MIDDLE) & (shape_j > T_MIDDLE))
        | ((shape_i < T_MIDDLE) & (shape_j < T_MIDDLE))
    )
    order = np.where(shape_i != T_MIDDLE, np.where(shape_i > T_MIDDLE, 1, -1),
                     np.where(shape_j < T_MIDDLE, 1, -1))
    return np.where(invalid, 0, order)


def third_point_between(junctions: Junctions, threshold: float) -> np.ndarray:
    """(N, N) True where some third junction k lies on the segment i-j:
    unit(k - i) . unit(j - k) > threshold."""
    xy = junctions.xy
    n = len(xy)
    u = _unit(xy[None, :, :] - xy[:, None, :])  # [i, k] = unit(k - i)
    dots = np.einsum("ikd,kjd->ijk", u, u)  # unit(k - i) . unit(j - k)
    eye = np.eye(n, dtype=bool)
    third = ~(eye[:, None, :] | eye[None, :, :])  # k differs from i and from j
    return np.any((dots > threshold) & third, axis=2)


def infer_slots(junctions: Junctions, config: SlotConfig, metres_per_unit: float = 10.0) -> Slots:
    """Slots among `junctions` (normalised coordinates). `metres_per_unit` converts the slot
    depths to normalised units (PS2.0: the 600 px image spans 10 m)."""
    n = len(junctions)
    if n < 2:
        return Slots.empty()
    xy = junctions.xy
    diff = xy[None, :, :] - xy[:, None, :]
    dist_sq = np.sum(diff**2, axis=-1)
    perpendicular = (dist_sq >= config.perpendicular_min_sq) & (dist_sq <= config.perpendicular_max_sq)
    parallel = (dist_sq >= config.parallel_min_sq) & (dist_sq <= config.parallel_max_sq)
    candidate = np.triu(perpendicular | parallel, k=1) & ~third_point_between(junctions, config.third_point_dot)
    shapes = point_shapes(junctions, config)
    order = pair_order(shapes, shapes.T) * candidate
    i, j = np.nonzero(order)
    forward = order[i, j] > 0
    a = np.where(forward, i, j)
    b = np.where(forward, j, i)
    if len(a) == 0:
        return Slots.empty()
    score = np.minimum(junctions.score[a], junctions.score[b])
    polygon, slanted = slot_polygons(junctions, a, b, config)
    kind = np.where(slanted, SLOT_SLANTED, np.where(perpendicular[a, b], SLOT_PERPENDICULAR, SLOT_PARALLEL))
    polygon = _extrude(polygon, slot_depths(kind, config) / metres_per_unit)
    return Slots(a, b, score, kind, polygon)


def slot_depths(kind: np.ndarray, config: SlotConfig) -> np.ndarray:
    """Depth (m) of each slot by kind: `depth_perpendicular_m`, `depth_parallel_m`, `depth_slanted_m`."""
    depths = np.array([config.depth_perpendicular_m, config.depth_parallel_m, config.depth_slanted_m])
    return depths[np.asarray(kind, dtype=np.int64)]


def slot_polygons(junctions: Junctions, a: np.ndarray, b: np.ndarray,
                  config: SlotConfig) -> tuple[np.ndarray, np.ndarray]:
    """Entrance corners and unit separator vectors, packed as (M, 4, 2) [a, b, sep_b, sep_a],
    and whether each slot is slanted.

    A junction whose direction points into the slot side gives its own separator, so slanted
    slots come out right; an end without one (an L pointing along the entrance) borrows its
    partner's, and with neither the separators run along the entrance normal."""
    xy = junctions.xy
    entrance = _unit(xy[b] - xy[a])
    normal = np.stack([entrance[:, 1], -entrance[:, 0]], axis=1)  # into the slot
    normal_angle = np.arctan2(normal[:, 1], normal[:, 0])
    sep = []
    valid = []
    for end in (a, b):
        direction = junctions.direction[end]
        valid.append(angle_diff(direction, normal_angle) < config.separator_angle)
        sep.append(np.stack([np.cos(direction), np.sin(direction)], axis=1))
    sep_a = np.where(valid[0][:, None], sep[0], np.where(valid[1][:, None], sep[1], normal))
    sep_b = np.where(valid[1][:, None], sep[1], np.where(valid[0][:, None], sep[0], normal))
    mean_sep = _unit(sep_a + sep_b)
    slanted = angle_diff(np.arctan2(mean_sep[:, 1], mean_sep[:, 0]), normal_angle) > config.slanted_angle
    return np.stack([xy[a], xy[b], sep_b, sep_a], axis=1), slanted


def _extrude(packed: np.ndarray, depth: np.ndarray) -> np.ndarray:
    """Corners a, b, b + depth * sep_b, a + depth * sep_a."""
    a, b, sep_b, sep_a = packed[:, 0], packed[:, 1], packed[:, 2], packed[:, 3]
    d = depth[:, None]
    return np.stack([a, b, b + d * sep_b, a + d * sep_a], axis=1)
