"""Slots from junction pairs, after DMPR-PS's `inference_slots` and `pair_marking_points`.

Each junction is classified against the line to its partner (the "point shape" of DMPR-PS):
T along the entrance (bridge), T or L along the entrance normal one way or the other, L along
the entrance. The pair is a slot when the two classes agree, and the classes fix the order
(a, b) so that the slot lies on the side of n = (b - a) rotated by -90 degrees, PS2.0's
convention.

`infer_slots` takes one of two paths, both giving the reference's results. Up to `SCALAR_UP_TO`
junctions (a PS2.0 image has 2 at the median) `infer_slots_scalar` walks the pairs in scalars, the
cheap tests first: numpy costs a few tenths of a microsecond per call whatever the size, and the
vectorised path's ~60 calls would cost more than the pairs themselves. Beyond that,
`infer_slots_vectorised` evaluates every ordered pair at once in a fixed number of numpy calls:
the pairs' quantities are rows of one flat buffer (layout below), one `arctan2` gives all their
angles, one comparison all their tests, and `np.packbits` makes those a byte per ordered pair; the
bytes of a pair's two orders index a table of what the pair is (no slot, or the slot (a, b) with
its length class and which ends give a separator). The third-point test and the geometry
(separators, slanted test, polygon) then run on the slots so far, each slot gathering what it
needs in one call. The index tables that only depend on the number of junctions are built once per
count. Both paths keep the reference's order of floating-point operations, so the tests compare
the same values (but for numpy's arctan2, which can differ from math.atan2 in the last bit).
`labcl_bench` times both paths against the per-pair reference (`labcl_ros.harness.reference_rules`)
at 1 to 30 junctions; tests check that all three agree.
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
_ORDER_ROWS = _ORDER_BY_SHAPES.tolist()  # the scalar path's copy
for _table in (_ORDER_BY_SHAPES, _SHAPE_BY_KEY):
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


# Up to this many junctions (PS2.0's median is 2) the pairs run in scalars: numpy's fixed cost of
# about 60 calls exceeds the work on so few pairs. Set where `labcl_bench`'s slot_rules table shows
# the vectorised path overtaking the scalar one.
SCALAR_UP_TO = 7


def infer_slots(junctions: Junctions, config: SlotConfig, metres_per_unit: float = 10.0) -> Slots:
    """Slots among `junctions` (normalised coordinates). `metres_per_unit` converts the slot
    depths to normalised units (PS2.0: the 600 px image spans 10 m)."""
    n = len(junctions)
    if n < 2:
        return Slots.empty()
    if n <= SCALAR_UP_TO:
        return infer_slots_scalar(junctions, config, metres_per_unit)
    return infer_slots_vectorised(junctions, config, metres_per_unit)


def slot_path(count: int) -> str:
    """Which code of `infer_slots` runs for `count` junctions (for the benchmark's table)."""
    return "none (fewer than 2)" if count < 2 else "scalar" if count <= SCALAR_UP_TO else "vectorised"


# The vectorised path. Every ordered pair of junctions is a column of one flat float buffer whose
# rows (blocks of L = N (N - 1) values) hold the pair's quantities; pair 2p is (i, j) and 2p + 1
# is (j, i) for the p-th i < j in row-major order, the reference's order. numpy costs about the
# same per call for 6 values as for 600, so the rows are laid out for few calls: each step below
# is one call over a contiguous run of rows, and the rows one step reads are the ones an earlier
# step wrote next to each other.
#
#   rows  0-7   v' = (vx, vy, vy, vx), e = (ex, ey), (ds, ds)   v = xy[dst] - xy[src], e = v / |v|
#   rows  8-15  minus rows 0-7 (-vx as the reference's -vx: -0 for +0, which arctan2 tells apart)
#   rows 16-37  gathered: d_src x4, d_dst, 0 (rows 16-21, replaced in place by the angles of rows
#               38-43 minus them), xy[dst] and xy[src] as v' needs them, cos and sin of d_src and
#               d_dst, the two scores, shape_src, 1
#   rows 38-43  arctan2: along, up, down, normal (twice), shape (atan(shape_src), 0 only for a T)
#
# Rows 14-21 are then compared at once, one bit each for: ds >= min (as -ds < nextafter(-min)),
# ds > max, bridge, up, down, valid_src, valid_dst, T; even columns with the perpendicular range,
# odd ones with the parallel range. np.packbits makes that a byte per ordered pair, and the two
# bytes of pairs 2p and 2p + 1 read as one uint16 index the table of what the unordered pair is.
_NOT_SHORT, _LONG, _BRIDGE, _UP, _DOWN, _VALID_SRC, _VALID_DST, _IS_T = 128, 64, 32, 16, 8, 4, 2, 1
_V, _E, _DS, _NEG, _TESTS, _DIRS, _DST, _SRC, _OWN, _SCORE, _SHAPE, _ONE, _ANGLES, _ROWS = (
    0, 4, 6, 8, 14, 16, 22, 26, 30, 34, 36, 37, 38, 44)
_GATHERED = slice(_DIRS, _ANGLES)
# arctan2's y then x arguments: along (vy, vx), up (-vx, vy), down (vx, -vy), normal (-ex, ey) twice,
# shape (shape_src, 1).
_ARGUMENT_ROWS = np.array([_V + 1, _NEG + _V, _V, _NEG + _E, _NEG + _E, _SHAPE,
                           _V, _V + 1, _NEG + _V + 1, _E + 1, _E + 1, _ONE])
_U2 = np.dtype("<u2")


def _slot_codes() -> np.ndarray:
    """(65536, 2) codes of ordered pairs (2p, 2p + 1) by their key bytes k(2p) + 256 k(2p + 1): 0
    for no slot, else 1 + 4 (parallel) + 2 valid_a + valid_b of the slot (a, b) that pair is."""
    key = np.arange(256)
    shape = np.array([_point_shape_rule(bool(k & _IS_T), bool(k & _BRIDGE), bool(k & _UP), bool(k & _DOWN))
                      for k in range(256)])
    fwd, rev = key[None, :], key[:, None]
    order = _ORDER_BY_SHAPES[shape[fwd], shape[rev]]
    perpendicular = (fwd & (_NOT_SHORT | _LONG)) == _NOT_SHORT  # the perpendicular range first, as the reference
    parallel = (rev & (_NOT_SHORT | _LONG)) == _NOT_SHORT
    base = np.where(perpendicular, 1, np.where(parallel, 5, 0))

    def code(byte: np.ndarray) -> np.ndarray:
        return base + ((byte & _VALID_SRC) > 0) * 2 + ((byte & _VALID_DST) > 0)
    codes = np.stack((np.where((order > 0) & (base > 0), code(fwd), 0),
                      np.where((order < 0) & (base > 0), code(rev), 0)), axis=-1)
    return codes.astype(np.intp).reshape(65536, 2)


def _separator_rows(code: int) -> tuple[tuple[int, int], tuple[int, int]]:
    """Rows of (x, y) of the separators of a and b for a slot code: a junction pointing into the
    slot side gives its own; an end without one borrows its partner's; with neither both run along
    the entrance normal (ey, -ex)."""
    valid_a, valid_b = (code - 1) >> 1 & 1, (code - 1) & 1
    own_a, own_b, normal = (_OWN, _OWN + 1), (_OWN + 2, _OWN + 3), (_E + 1, _NEG + _E)
    return (own_a if valid_a else own_b if valid_b else normal), (own_b if valid_b else own_a if valid_a else normal)


# Per slot code, the rows a slot's geometry gathers: a, b, then b, a (the far corners' bases), the
# separators of b and a, the two scores and the normal's angle.
_GEOMETRY_ROWS = np.zeros((9, 15), dtype=np.intp)
for _code in range(1, 9):
    _sa, _sb = _separator_rows(_code)
    _GEOMETRY_ROWS[_code] = (_SRC, _SRC + 1, _DST, _DST + 1, _DST, _DST + 1, _SRC, _SRC + 1, *_sb, *_sa,
                             _SCORE, _SCORE + 1, _ANGLES + 3)
_SLOT_CODES = _slot_codes()
_KIND_BY_CODE = np.array([0, 0, 0, 0, 0, 1, 1, 1, 1], dtype=np.int64)  # perpendicular, parallel by length
for _table in (_ARGUMENT_ROWS, _GEOMETRY_ROWS, _SLOT_CODES, _KIND_BY_CODE):
    _table.setflags(write=False)
_PI_0D, _TWO_PI_0D = np.array(math.pi), np.array(_TWO_PI)
_ZERO_ONE = np.array([0.0, 1.0])


class _PairTables:
    """Index tables of the ordered pairs of N junctions (see the row layout above)."""

    def __init__(self, n: int) -> None:
        i, j = np.triu_indices(n, 1)
        src, dst = np.stack((i, j), axis=1).reshape(-1), np.stack((j, i), axis=1).reshape(-1)
        count = len(src)
        # c = [x, y, d, shape, cos d, sin d, score], N each, then the constants 0 and 1
        x, y, d, shape, cos, sin, score, zero, one = (k * n for k in range(9))
        self.count = count
        self.ends = np.stack((src, dst))
        self.gather = np.concatenate((
            d + src, d + src, d + src, d + src, d + dst, np.full(count, zero),
            x + dst, y + dst, y + dst, x + dst, x + src, y + src, y + src, x + src,
            cos + src, sin + src, cos + dst, sin + dst, score + src, score + dst, shape + src, np.full(count, one)))
        self.geometry = (_GEOMETRY_ROWS * count).T.copy()  # (15, 9): gather positions by code
        if n > 2:
            # For pair (a, b), the pairs (a, k) then (k, b) of every other junction k.
            index = np.zeros((n, n), dtype=np.intp)
            index[src, dst] = np.arange(count)
            others = np.arange(n)[None, :].repeat(count, axis=0)
            others = others[(others != src[:, None]) & (others != dst[:, None])].reshape(count, n - 2)
            self.via = np.concatenate((index[src[:, None], others], index[others, dst[:, None]]), axis=1)
        for table in vars(self).values():
            if isinstance(table, np.ndarray):
                table.setflags(write=False)
        self.thresholds: dict[tuple, np.ndarray] = {}

    def compare_thresholds(self, key: tuple) -> np.ndarray:
        """What rows 14-21 are compared with (`<`) for `_SlotConstants.key`."""
        thresholds = self.thresholds.get(key)
        if thresholds is None:
            half = self.count // 2
            lo_1, hi_1, lo_2, hi_2, bridge, separator = key[:6]
            thresholds = np.concatenate(
                [np.tile([math.nextafter(-lo_1, math.inf), math.nextafter(-lo_2, math.inf)], half),
                 np.tile([-hi_1, -hi_2], half)]
                + [np.full(self.count, value) for value in (bridge, separator, separator, separator, separator, 0.1)])
            thresholds.setflags(write=False)
            if len(self.thresholds) >= 8:
                self.thresholds.clear()
            self.thresholds[key] = thresholds
        return thresholds


_cached_tables = lru_cache(maxsize=None)(_PairTables)
_CACHED_UP_TO = 32  # about 7 MB of tables for all counts up to 32; larger counts build theirs per call


def _pair_tables(n: int) -> _PairTables:
    return _cached_tables(n) if n <= _CACHED_UP_TO else _PairTables(n)


@dataclass(frozen=True)
class _SlotConstants:
    key: tuple  # the configuration values the comparison thresholds depend on
    third_point_dot: np.ndarray
    slanted_angle: np.ndarray
    depths: np.ndarray  # perpendicular, parallel, slanted, in normalised units
    cancel: bool  # whether two separators can cancel (see infer_slots_vectorised)


_constants_cache: dict[tuple, _SlotConstants] = {}


def _slot_constants(config: SlotConfig, metres_per_unit: float) -> _SlotConstants:
    key = (config.perpendicular_min_sq, config.perpendicular_max_sq, config.parallel_min_sq, config.parallel_max_sq,
           config.bridge_angle, config.separator_angle, config.third_point_dot, config.slanted_angle,
           config.depth_perpendicular_m, config.depth_parallel_m, config.depth_slanted_m, metres_per_unit)
    constants = _constants_cache.get(key)
    if constants is None:
        # Separators cancel when they are opposite (a tolerance above 90 degrees) or both the normal of
        # a zero-length entrance (minimum length 0).
        cancel = config.separator_angle > math.pi / 2 or min(config.perpendicular_min_sq, config.parallel_min_sq) <= 0
        depths = np.array([config.depth_perpendicular_m / metres_per_unit, config.depth_parallel_m / metres_per_unit,
                           config.depth_slanted_m / metres_per_unit])
        constants = _SlotConstants(key[:6], np.array(config.third_point_dot), np.array(config.slanted_angle), depths,
                                   cancel)
        if len(_constants_cache) >= 64:
            _constants_cache.clear()
        _constants_cache[key] = constants
    return constants


def infer_slots_vectorised(junctions: Junctions, config: SlotConfig, metres_per_unit: float = 10.0) -> Slots:
    """`infer_slots` over all ordered pairs at once, for any number of junctions."""
    n = len(junctions)
    if n < 2:
        return Slots.empty()
    t = _pair_tables(n)
    k = _slot_constants(config, metres_per_unit)
    L = t.count  # noqa: N806
    d = junctions.direction
    c = np.concatenate((junctions.x, junctions.y, d, junctions.shape, np.cos(d), np.sin(d), junctions.score, _ZERO_ONE))
    g = np.empty(_ROWS * L)
    c.take(t.gather, out=g[_GATHERED.start * L:_GATHERED.stop * L], mode="clip")
    v = g[_V * L:_E * L]
    np.subtract(g[_DST * L:_SRC * L], g[_SRC * L:_OWN * L], v)
    squares = v * v
    ds = g[_DS * L:_NEG * L]
    np.add(squares[:2 * L], squares[2 * L:], ds)  # dx * dx + dy * dy, twice
    e = g[_E * L:_DS * L]
    norm = np.sqrt(ds)
    if np.count_nonzero(ds) == 2 * L:
        np.divide(v[:2 * L], norm, e)
    else:  # coincident junctions: a zero unit vector, as the reference
        e[...] = 0.0
        np.divide(v[:2 * L], norm, out=e, where=norm > 0)
    np.negative(g[:_NEG * L], g[_NEG * L:2 * _NEG * L])  # rows 8-15
    angles = g[_ANGLES * L:]
    arguments = g.reshape(_ROWS, L).take(_ARGUMENT_ROWS, axis=0).reshape(-1)
    np.arctan2(arguments[:6 * L], arguments[6 * L:], angles)
    tests = g[_DIRS * L:_DST * L]  # angle - direction (the valid tests direction - normal, negated back)
    np.subtract(angles, tests, tests)
    valid = tests[3 * L:5 * L]
    np.negative(valid, valid)
    _wrapped_abs(tests)
    bits = np.less(g[_TESTS * L:_DST * L], t.compare_thresholds(k.key)).reshape(8, L)
    code = _SLOT_CODES.take(np.packbits(bits, axis=0).view(_U2)[0], axis=0).reshape(-1)
    q = code.nonzero()[0]  # slots so far, in the reference's order
    if len(q) == 0:
        return Slots.empty()
    if n > 2:
        # A third junction k on the segment: unit(k - a) . unit(b - k) > third_point_dot.
        m = n - 2
        ends = e.reshape(2, L).take(t.via.take(q, axis=0), axis=1)
        products = ends[:, :, :m] * ends[:, :, m:]
        dots = products[0] + products[1]
        keep = (np.maximum.reduce(dots, axis=1) if m > 1 else dots[:, 0]) <= k.third_point_dot
        if np.count_nonzero(keep) < len(q):
            q = q[keep]
            if len(q) == 0:
                return Slots.empty()
    code = code.take(q)
    z = g.take(t.geometry.take(code, axis=1) + q)  # rows of _GEOMETRY_ROWS, a column per slot
    # The mean of the separators, against the normal: a slanted slot.
    mean = z[8:10] + z[10:12]
    squares = mean * mean
    mean_norm = np.sqrt(squares[0] + squares[1])
    if k.cancel and np.count_nonzero(mean_norm) < len(q):
        mean = np.divide(mean, mean_norm, out=np.zeros_like(mean), where=mean_norm > 0)
    else:
        mean = mean / mean_norm
    deviation = np.arctan2(mean[1], mean[0])
    np.subtract(deviation, z[14], deviation)
    _wrapped_abs(deviation)
    kind = _KIND_BY_CODE.take(code)
    kind[deviation > k.slanted_angle] = SLOT_SLANTED
    far = z[8:12] * k.depths.take(kind)
    far += z[4:8]
    ends = t.ends.take(q, axis=1)
    return Slots(ends[0], ends[1], np.minimum(z[12], z[13]), kind,
                 np.concatenate((z[:4], far)).T.reshape(-1, 4, 2))


def _wrapped_abs(diff: np.ndarray) -> None:
    """`angle_diff` in place from the difference a - b, in the reference's order of operations."""
    np.add(diff, _PI_0D, diff)
    np.remainder(diff, _TWO_PI_0D, diff)
    np.subtract(diff, _PI_0D, diff)
    np.absolute(diff, diff)


def infer_slots_scalar(junctions: Junctions, config: SlotConfig, metres_per_unit: float = 10.0) -> Slots:
    """`infer_slots_vectorised` in scalars, pair by pair, for the few junctions of a typical image:
    the same arithmetic (in the reference's order of operations) without numpy's per-call cost.
    The cheap tests run first (length, then the point shapes), so the third-point scan and the
    geometry run only for pairs that are slots so far."""
    xs, ys = junctions.x.tolist(), junctions.y.tolist()
    directions, scores = junctions.direction.tolist(), junctions.score.tolist()
    is_t = (junctions.shape == SHAPE_T).tolist()
    perpendicular_min, perpendicular_max = config.perpendicular_min_sq, config.perpendicular_max_sq
    parallel_min, parallel_max = config.parallel_min_sq, config.parallel_max_sq
    bridge, separator = config.bridge_angle, config.separator_angle
    n = len(xs)
    ends: list[int] = []
    slot_scores: list[float] = []
    kinds: list[int] = []
    corners: list[float] = []  # 8 per slot: a, b, b's far end, a's far end
    for i in range(n - 1):
        xi, yi, di, ti = xs[i], ys[i], directions[i], is_t[i]
        for j in range(i + 1, n):
            xj, yj = xs[j], ys[j]
            dx, dy = xj - xi, yj - yi
            dist_sq = dx * dx + dy * dy
            perpendicular = perpendicular_min <= dist_sq <= perpendicular_max
            if not (perpendicular or parallel_min <= dist_sq <= parallel_max):
                continue
            shape_i = _scalar_shape(dx, dy, di, ti, bridge, separator)
            if shape_i == NONE:
                continue
            # not -dx, -dy: x - x is +0, and atan2 tells -0 from +0
            order = _ORDER_ROWS[shape_i][_scalar_shape(xi - xj, yi - yj, directions[j], is_t[j], bridge, separator)]
            if order == 0 or (n > 2 and _scalar_third_point(xs, ys, i, j, config.third_point_dot)):
                continue
            a, b = (i, j) if order > 0 else (j, i)
            ends += (a, b)
            slot_scores.append(min(scores[a], scores[b]))
            kinds.append(_scalar_slot(xs, ys, directions, a, b, perpendicular, config, metres_per_unit, corners))
    if not kinds:
        return Slots.empty()
    # Flat lists make the arrays in one pass each, several times faster than nested ones.
    pairs = np.array(ends, dtype=np.int64).reshape(-1, 2)
    return Slots(pairs[:, 0], pairs[:, 1], np.array(slot_scores), np.array(kinds, dtype=np.int64),
                 np.array(corners).reshape(-1, 4, 2))


def _scalar_third_point(xs: list[float], ys: list[float], i: int, j: int, threshold: float) -> bool:
    """Some third junction k on the segment i-j: unit(k - i) . unit(j - k) > threshold (a zero
    vector's unit is zero, as the reference's)."""
    xi, yi, xj, yj = xs[i], ys[i], xs[j], ys[j]
    for k in range(len(xs)):
        if k == i or k == j:
            continue
        xk, yk = xs[k], ys[k]
        ax, ay, bx, by = xk - xi, yk - yi, xj - xk, yj - yk
        norm_a, norm_b = math.sqrt(ax * ax + ay * ay), math.sqrt(bx * bx + by * by)
        ax, ay = (ax / norm_a, ay / norm_a) if norm_a > 0 else (0.0, 0.0)
        bx, by = (bx / norm_b, by / norm_b) if norm_b > 0 else (0.0, 0.0)
        if ax * bx + ay * by > threshold:
            return True
    return False


def _scalar_slot(xs: list[float], ys: list[float], directions: list[float], a: int, b: int, perpendicular: bool,
                 config: SlotConfig, metres_per_unit: float, corners: list[float]) -> int:
    """The kind of the slot (a, b); its polygon's corners go onto `corners`."""
    xa, ya, xb, yb, da, db = xs[a], ys[a], xs[b], ys[b], directions[a], directions[b]
    ex, ey = xb - xa, yb - ya
    norm = math.sqrt(ex * ex + ey * ey)
    ex, ey = (ex / norm, ey / norm) if norm > 0 else (0.0, 0.0)
    normal_x, normal_y = ey, -ex
    normal_angle = math.atan2(normal_y, normal_x)
    valid_a = abs((da - normal_angle + math.pi) % _TWO_PI - math.pi) < config.separator_angle
    valid_b = abs((db - normal_angle + math.pi) % _TWO_PI - math.pi) < config.separator_angle
    own_a, own_b = (math.cos(da), math.sin(da)), (math.cos(db), math.sin(db))
    sep_a = own_a if valid_a else own_b if valid_b else (normal_x, normal_y)
    sep_b = own_b if valid_b else own_a if valid_a else (normal_x, normal_y)
    mean_x, mean_y = sep_a[0] + sep_b[0], sep_a[1] + sep_b[1]
    mean_norm = math.sqrt(mean_x * mean_x + mean_y * mean_y)
    mean_angle = math.atan2(mean_y / mean_norm, mean_x / mean_norm) if mean_norm > 0 else 0.0
    if abs((mean_angle - normal_angle + math.pi) % _TWO_PI - math.pi) > config.slanted_angle:
        kind, depth_m = SLOT_SLANTED, config.depth_slanted_m
    elif perpendicular:
        kind, depth_m = SLOT_PERPENDICULAR, config.depth_perpendicular_m
    else:
        kind, depth_m = SLOT_PARALLEL, config.depth_parallel_m
    depth = depth_m / metres_per_unit
    corners += (xa, ya, xb, yb, xb + depth * sep_b[0], yb + depth * sep_b[1], xa + depth * sep_a[0],
                ya + depth * sep_a[1])
    return kind


def _scalar_shape(vx: float, vy: float, direction: float, is_t: bool, bridge_angle: float,
                  separator_angle: float) -> int:
    """The point shape of a junction seen along (vx, vy): `_point_shape_rule`'s precedence, each
    angle test computed only when the ones before it fail."""
    if abs((math.atan2(vy, vx) - direction + math.pi) % _TWO_PI - math.pi) < bridge_angle:
        return T_MIDDLE if is_t else L_DOWN
    if abs((math.atan2(-vx, vy) - direction + math.pi) % _TWO_PI - math.pi) < separator_angle:
        return T_UP if is_t else L_UP
    if abs((math.atan2(vx, -vy) - direction + math.pi) % _TWO_PI - math.pi) < separator_angle:
        return T_DOWN if is_t else L_DOWN
    return NONE


def slot_depths(kind: np.ndarray, config: SlotConfig) -> np.ndarray:
    """Depth (m) of each slot by kind: `depth_perpendicular_m`, `depth_parallel_m`, `depth_slanted_m`."""
    depths = np.array([config.depth_perpendicular_m, config.depth_parallel_m, config.depth_slanted_m])
    return depths[np.asarray(kind, dtype=np.int64)]
