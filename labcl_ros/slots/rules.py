"""Slots from junction pairs, after DMPR-PS's `inference_slots` and `pair_marking_points`.

Each junction is classified against the line to its partner (the "point shape" of DMPR-PS):
T along the entrance (bridge), T or L along the entrance normal one way or the other, L along
the entrance. The pair is a slot when the two classes agree, and the classes fix the order
(a, b) so that the slot lies on the side of n = (b - a) rotated by -90 degrees, PS2.0's
convention.

`infer_slots` works on all ordered junction pairs at once: one gather and one `arctan2` give
every pair's three angles, the point shapes and the pair order are table look-ups, and the
third-point test and the polygons run on the pairs that are slots so far. The tables that only
depend on the number of junctions are built once per count. Exactly two junctions, a PS2.0
image's median, are one pair: there is nothing to vectorise over, and numpy's fixed cost per call
would exceed the whole computation, so that pair is evaluated with scalars by the same rules and
the same look-up tables. `labcl_bench` times both paths against the per-pair reference
(`labcl_ros.bench.reference_rules`) at 1 to 30 junctions; tests check that all three agree.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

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
_TWO_PI = 2 * math.pi


def angle_diff(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Absolute difference of two angles, in [0, pi]."""
    return np.abs((a - b + np.pi) % (2 * np.pi) - np.pi)


def _point_shape_rule(is_t: bool, bridge: bool, up: bool, down: bool) -> int:
    """DMPR-PS `detemine_point_shape` from the three angle tests, in its order of precedence.

    DMPR-PS gives an L no "down" class; PS2.0 labels do have Ls at a slot's b end whose arm runs
    along the separator (20160816-1-1365), so such an L pairs like an L along the entrance."""
    if bridge:
        return T_MIDDLE if is_t else L_DOWN
    if up:
        return T_UP if is_t else L_UP
    if down:
        return T_DOWN if is_t else L_DOWN
    return NONE


def _pair_order_rule(shape_i: int, shape_j: int) -> int:
    """DMPR-PS `pair_marking_points`: 1 for slot (i, j), -1 for slot (j, i), 0 for no slot."""
    if NONE in (shape_i, shape_j) or shape_i == shape_j == T_MIDDLE:
        return 0
    if (shape_i > T_MIDDLE and shape_j > T_MIDDLE) or (shape_i < T_MIDDLE and shape_j < T_MIDDLE):
        return 0
    if shape_i != T_MIDDLE:
        return 1 if shape_i > T_MIDDLE else -1
    return 1 if shape_j < T_MIDDLE else -1


# The rules above as look-up tables. A pair end's key packs its angle tests as np.packbits packs
# rows (bridge 128, up 64, down 32) and its shape (1 for anything but a T, as DMPR-PS's else).
_BRIDGE_BIT, _UP_BIT, _DOWN_BIT, _L_BIT = 128, 64, 32, 1
_ORDER_BY_SHAPES = np.array([[_pair_order_rule(i, j) for j in range(6)] for i in range(6)], dtype=np.int8)
_SHAPE_BY_KEY = np.array([_point_shape_rule(not key & _L_BIT, bool(key & _BRIDGE_BIT), bool(key & _UP_BIT),
                                            bool(key & _DOWN_BIT)) for key in range(256)], dtype=np.int64)
_ORDER_BY_KEYS = _ORDER_BY_SHAPES[_SHAPE_BY_KEY[:, None], _SHAPE_BY_KEY[None, :]]
_ORDER_ROWS = _ORDER_BY_SHAPES.tolist()  # the scalar path's copy
for _table in (_ORDER_BY_SHAPES, _SHAPE_BY_KEY, _ORDER_BY_KEYS):
    _table.setflags(write=False)


def point_shapes(junctions: Junctions, config: SlotConfig) -> np.ndarray:
    """(N, N) DMPR-PS point shape of junction i seen along the vector from i to j."""
    xy = junctions.xy
    v = xy[None, :, :] - xy[:, None, :]  # [i, j] = j - i
    along = np.arctan2(v[..., 1], v[..., 0])
    up = np.arctan2(-v[..., 0], v[..., 1])  # v rotated by -90 degrees: the slot side
    down = np.arctan2(v[..., 0], -v[..., 1])
    direction = junctions.direction[:, None]
    key = ((angle_diff(along, direction) < config.bridge_angle) * _BRIDGE_BIT
           + (angle_diff(up, direction) < config.separator_angle) * _UP_BIT
           + (angle_diff(down, direction) < config.separator_angle) * _DOWN_BIT
           + (junctions.shape != SHAPE_T)[:, None] * _L_BIT)
    return _SHAPE_BY_KEY[key]


def pair_order(shape_i: np.ndarray, shape_j: np.ndarray) -> np.ndarray:
    """DMPR-PS `pair_marking_points`: 1 for slot (i, j), -1 for slot (j, i), 0 for no slot."""
    return _ORDER_BY_SHAPES[shape_i, shape_j].astype(np.int64)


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


def _unit(v: np.ndarray) -> np.ndarray:
    norm = np.linalg.norm(v, axis=-1, keepdims=True)
    return np.divide(v, norm, out=np.zeros_like(v), where=norm > 0)


@dataclass(frozen=True)
class _PairTables:
    """Index tables of the N (N - 1) ordered pairs of N junctions, interleaved: pair 2p is
    (i, j) and 2p + 1 is (j, i) for the p-th i < j in row-major order, the reference's order."""

    src: np.ndarray  # (L,) the junction a pair is seen from
    src3: np.ndarray  # (3, L) src for each of the three angles
    rev: np.ndarray  # (L,) the same pair the other way round
    ends: np.ndarray  # (2, L) src and dst
    ends_xy: np.ndarray  # (2, 2, L) where x then y of src and dst sit in c = [x, y]
    # (c[plus] - c[minus]) * _SIGNS: arctan2's y and x arguments of the along, up and down angles.
    plus: np.ndarray  # (2, 3, L) where x or y of dst sit in c
    minus: np.ndarray  # (2, 3, L) the same of src
    # The ordered pairs (src, k) and (k, dst) for every other junction k, for the third-point test.
    via: np.ndarray  # (L, 2, N - 2)


def _build_tables(n: int) -> _PairTables:
    i, j = np.triu_indices(n, 1)
    src = np.stack((i, j), axis=1).reshape(-1)
    dst = np.stack((j, i), axis=1).reshape(-1)
    count = len(src)
    index = np.zeros((n, n), dtype=np.intp)
    index[src, dst] = np.arange(count)
    others = np.arange(n)[None, :].repeat(count, axis=0)
    others = others[(others != src[:, None]) & (others != dst[:, None])].reshape(count, n - 2)
    tables = _PairTables(
        src=src, src3=np.stack((src, src, src)), rev=np.arange(count) ^ 1, ends=np.stack((src, dst)),
        ends_xy=np.stack((np.stack((src, dst)), np.stack((src, dst)) + n)),
        # along = atan2(vy, vx), up = atan2(-vx, vy), down = atan2(vx, -vy), v = xy[dst] - xy[src].
        plus=np.array([[dst + n, dst, dst], [dst, dst + n, dst + n]]),
        minus=np.array([[src + n, src, src], [src, src + n, src + n]]),
        via=np.stack((index[src[:, None], others], index[others, dst[:, None]]), axis=1))
    for table in vars(tables).values():
        table.setflags(write=False)
    return tables


_cached_tables = lru_cache(maxsize=None)(_build_tables)
_CACHED_UP_TO = 32  # 6 MB of tables for all counts up to 32; larger counts build theirs per call


def _pair_tables(n: int) -> _PairTables:
    return _cached_tables(n) if n <= _CACHED_UP_TO else _build_tables(n)


def _length_edges(config: SlotConfig) -> np.ndarray | None:
    """Bin edges that sort a squared length into 0 short, 1 perpendicular, 2 between, 3 parallel,
    4 long (`np.searchsorted(..., side="right")`, both ranges closed); None when they overlap."""
    lo_1, lo_2 = config.perpendicular_min_sq, config.parallel_min_sq
    hi_1, hi_2 = math.nextafter(config.perpendicular_max_sq, math.inf), math.nextafter(config.parallel_max_sq, math.inf)
    return np.array([lo_1, hi_1, lo_2, hi_2]) if lo_1 <= hi_1 <= lo_2 <= hi_2 else None


# Length classes of `_length_edges`; the slot kind of the two ranges is class // 2.
_SHORT, _PERPENDICULAR, _BETWEEN, _PARALLEL, _LONG = range(5)
assert (_PERPENDICULAR // 2, _PARALLEL // 2) == (SLOT_PERPENDICULAR, SLOT_PARALLEL)
# Whether ordered pair (i, j) is a slot (i, j), by its length class and its two ends' keys.
_SLOT_BY_LENGTH_KEYS = (np.isin(np.arange(5), (_PERPENDICULAR, _PARALLEL))[:, None, None]
                        & (_ORDER_BY_KEYS > 0)[None])
_SLOT_BY_LENGTH_KEYS.setflags(write=False)


def infer_slots(junctions: Junctions, config: SlotConfig, metres_per_unit: float = 10.0) -> Slots:
    """Slots among `junctions` (normalised coordinates). `metres_per_unit` converts the slot
    depths to normalised units (PS2.0: the 600 px image spans 10 m)."""
    n = len(junctions)
    if n < 2:
        return Slots.empty()
    if n == 2:
        return _one_pair(junctions, config, metres_per_unit)
    return infer_slots_vectorised(junctions, config, metres_per_unit)


def slot_path(count: int) -> str:
    """Which code of `infer_slots` runs for `count` junctions (for the benchmark's table)."""
    return "none (fewer than 2)" if count < 2 else "scalar (one pair)" if count == 2 else "vectorised"


def infer_slots_vectorised(junctions: Junctions, config: SlotConfig, metres_per_unit: float = 10.0) -> Slots:
    """`infer_slots` over all ordered pairs at once, for any number of junctions."""
    n = len(junctions)
    if n < 2:
        return Slots.empty()
    t = _pair_tables(n)
    c = np.concatenate((junctions.x, junctions.y))
    # Negated, not swapped: x - x is +0 where -(x - x) is -0, and arctan2 tells them apart.
    args = (c[t.plus] - c[t.minus]) * _SIGNS
    v = args[:, 0]  # vy, vx of every ordered pair
    squares = v * v
    dist_sq = squares[1] + squares[0]
    edges = _length_edges(config)
    if edges is not None:
        length = np.searchsorted(edges, dist_sq, side="right")
    else:  # overlapping ranges: perpendicular first, as the reference
        length = np.where((dist_sq >= config.perpendicular_min_sq) & (dist_sq <= config.perpendicular_max_sq),
                          _PERPENDICULAR, np.where((dist_sq >= config.parallel_min_sq)
                                                   & (dist_sq <= config.parallel_max_sq), _PARALLEL, _SHORT))
    angles = np.arctan2(args[0], args[1])  # along, up, down
    tests = (np.abs((angles - junctions.direction[t.src3] + np.pi) % _TWO_PI - np.pi)
             < np.array([[config.bridge_angle], [config.separator_angle], [config.separator_angle]]))
    key = np.packbits(tests, axis=0)[0] | (junctions.shape != SHAPE_T).view(np.uint8)[t.src]
    q = _SLOT_BY_LENGTH_KEYS[length, key, key[t.rev]].nonzero()[0]  # slots so far, in the reference's order
    if len(q) == 0:
        return Slots.empty()
    norm = np.sqrt(dist_sq)
    zero = norm == 0
    unit = np.divide(v, norm, out=np.zeros_like(v), where=~zero) if zero.any() else v / norm  # 0 for 0
    if n > 2:
        # A third junction k on the segment: unit(k - a) . unit(b - k) > third_point_dot.
        ends = unit[:, t.via[q]]
        products = ends[:, :, 0] * ends[:, :, 1]
        q = q[~((products[1] + products[0]) > config.third_point_dot).any(axis=1)]
        if len(q) == 0:
            return Slots.empty()
    return _slots(junctions, c, t.ends[:, q], t.ends_xy[:, :, q], unit[:, q], length[q] // 2, config,
                  metres_per_unit)


def _slots(junctions: Junctions, c: np.ndarray, ends: np.ndarray, ends_xy: np.ndarray, entrance: np.ndarray,
           kind: np.ndarray, config: SlotConfig, metres_per_unit: float) -> Slots:
    """Slots with `ends` the rows (a, b), `entrance` the unit vectors b - a as rows (y, x) and
    `kind` perpendicular or parallel by length.

    A junction whose direction points into the slot side gives its own separator, so slanted
    slots come out right; an end without one (an L pointing along the entrance) borrows its
    partner's, and with neither the separators run along the entrance normal."""
    normal = entrance * _TO_NORMAL  # (ey, -ex): into the slot
    normal_angle = np.arctan2(normal[1], normal[0])
    direction = junctions.direction[ends]
    valid = np.abs((direction - normal_angle + np.pi) % _TWO_PI - np.pi) < config.separator_angle
    own = np.empty((2,) + direction.shape)
    np.cos(direction, out=own[0])
    np.sin(direction, out=own[1])
    # Rows x, y; columns a's separator, b's.
    separator = np.where(valid, own, np.where(valid[::-1], own[:, ::-1], normal[:, None]))
    mean = separator[:, 0] + separator[:, 1]
    squares = mean * mean
    mean_norm = np.sqrt(squares[0] + squares[1])
    # Separators cancel when they are opposite (a tolerance above 90 degrees) or both the normal of
    # a zero-length entrance (minimum length 0).
    cancel = config.separator_angle > math.pi / 2 or min(config.perpendicular_min_sq, config.parallel_min_sq) <= 0
    if cancel and not mean_norm.all():
        mean = np.divide(mean, mean_norm, out=np.zeros_like(mean), where=mean_norm > 0)  # atan2(0, 0) = 0
    else:
        mean = mean / mean_norm
    slanted = (np.abs((np.arctan2(mean[1], mean[0]) - normal_angle + np.pi) % _TWO_PI - np.pi)
               > config.slanted_angle)
    kind[slanted] = SLOT_SLANTED
    corners = c[ends_xy]  # x, y of a and b
    far = corners[:, ::-1] + slot_depths(kind, config) / metres_per_unit * separator[:, ::-1]
    polygon = np.concatenate((corners, far), axis=1).transpose(2, 1, 0)  # a, b, b + d sep_b, a + d sep_a
    score = junctions.score[ends]
    return Slots(ends[0], ends[1], np.minimum(score[0], score[1]), kind, polygon)


_SIGNS = np.array([[[1.0], [-1.0], [1.0]], [[1.0], [1.0], [-1.0]]])  # vy, -vx, vx over vx, vy, -vy
_TO_NORMAL = np.array([[1.0], [-1.0]])
for _table in (_SIGNS, _TO_NORMAL):
    _table.setflags(write=False)


def _one_pair(junctions: Junctions, config: SlotConfig, metres_per_unit: float) -> Slots:
    """`infer_slots_vectorised` for exactly two junctions, in scalars: the same arithmetic on
    the one pair (and on the reference's order of operations), without numpy's per-call cost."""
    (x0, x1), (y0, y1) = junctions.x.tolist(), junctions.y.tolist()
    dx, dy = x1 - x0, y1 - y0
    dist_sq = dx * dx + dy * dy
    perpendicular = config.perpendicular_min_sq <= dist_sq <= config.perpendicular_max_sq
    if not (perpendicular or config.parallel_min_sq <= dist_sq <= config.parallel_max_sq):
        return Slots.empty()
    (d0, d1), (s0, s1) = junctions.direction.tolist(), junctions.shape.tolist()
    back_x, back_y = x0 - x1, y0 - y1  # not -dx, -dy: x - x is +0, and atan2 tells -0 from +0
    order = _ORDER_ROWS[_scalar_shape(dx, dy, d0, s0, config)][_scalar_shape(back_x, back_y, d1, s1, config)]
    if order == 0:
        return Slots.empty()
    if order > 0:
        a, b, xa, ya, xb, yb, da, db, ex, ey = 0, 1, x0, y0, x1, y1, d0, d1, dx, dy
    else:
        a, b, xa, ya, xb, yb, da, db, ex, ey = 1, 0, x1, y1, x0, y0, d1, d0, back_x, back_y
    norm = math.sqrt(dist_sq)
    if norm > 0:
        ex, ey = ex / norm, ey / norm
    else:
        ex = ey = 0.0
    normal_x, normal_y = ey, -ex
    normal_angle = math.atan2(normal_y, normal_x)
    valid_a = _scalar_angle_diff(da, normal_angle) < config.separator_angle
    valid_b = _scalar_angle_diff(db, normal_angle) < config.separator_angle
    own_a, own_b = (math.cos(da), math.sin(da)), (math.cos(db), math.sin(db))
    sep_a = own_a if valid_a else own_b if valid_b else (normal_x, normal_y)
    sep_b = own_b if valid_b else own_a if valid_a else (normal_x, normal_y)
    mean_x, mean_y = sep_a[0] + sep_b[0], sep_a[1] + sep_b[1]
    mean_norm = math.sqrt(mean_x * mean_x + mean_y * mean_y)
    mean_angle = math.atan2(mean_y / mean_norm, mean_x / mean_norm) if mean_norm > 0 else 0.0
    if _scalar_angle_diff(mean_angle, normal_angle) > config.slanted_angle:
        kind, depth_m = SLOT_SLANTED, config.depth_slanted_m
    elif perpendicular:
        kind, depth_m = SLOT_PERPENDICULAR, config.depth_perpendicular_m
    else:
        kind, depth_m = SLOT_PARALLEL, config.depth_parallel_m
    depth = depth_m / metres_per_unit
    polygon = [[[xa, ya], [xb, yb], [xb + depth * sep_b[0], yb + depth * sep_b[1]],
                [xa + depth * sep_a[0], ya + depth * sep_a[1]]]]
    return Slots([a], [b], [min(junctions.score.tolist())], [kind], polygon)


def _scalar_angle_diff(a: float, b: float) -> float:
    return abs((a - b + math.pi) % _TWO_PI - math.pi)


def _scalar_shape(vx: float, vy: float, direction: float, shape: int, config: SlotConfig) -> int:
    """The point shape of a junction seen along (vx, vy), by the vectorised path's own table."""
    key = 0 if shape == SHAPE_T else _L_BIT
    if _scalar_angle_diff(math.atan2(vy, vx), direction) < config.bridge_angle:
        key |= _BRIDGE_BIT
    if _scalar_angle_diff(math.atan2(-vx, vy), direction) < config.separator_angle:
        key |= _UP_BIT
    if _scalar_angle_diff(math.atan2(vx, -vy), direction) < config.separator_angle:
        key |= _DOWN_BIT
    return _SHAPE_BY_KEY_ROWS[key]


_SHAPE_BY_KEY_ROWS = _SHAPE_BY_KEY.tolist()


def slot_depths(kind: np.ndarray, config: SlotConfig) -> np.ndarray:
    """Depth (m) of each slot by kind: `depth_perpendicular_m`, `depth_parallel_m`, `depth_slanted_m`."""
    depths = np.array([config.depth_perpendicular_m, config.depth_parallel_m, config.depth_slanted_m])
    return depths[np.asarray(kind, dtype=np.int64)]
