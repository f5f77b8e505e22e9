"""DMPR-PS decoding and slot rules written the straightforward way: Python loops over cells and
junction pairs, as DMPR-PS's `get_predicted_points` and `inference_slots` do.

Only the benchmark (the vectorised `labcl_ros.decoding` / `labcl_ros.slots.rules` against
these, in the same run) and a test that both agree use it. It follows the vectorised rules
exactly, including the L whose arm runs along the separator (see `point_shapes`).
"""

from __future__ import annotations

import math

import numpy as np

from labcl_ros.config import DecodeConfig, SlotConfig
from labcl_ros.model.network import PRED_COS, PRED_SCORE, PRED_SHAPE, PRED_SIN, PRED_X, PRED_Y
from labcl_ros.slots.rules import L_DOWN, L_UP, NONE, T_DOWN, T_MIDDLE, T_UP
from labcl_ros.structures import (
    SHAPE_L,
    SHAPE_T,
    SLOT_PARALLEL,
    SLOT_PERPENDICULAR,
    SLOT_SLANTED,
    Junctions,
    Slots,
)

Point = tuple[float, float, float, int, float]  # x, y, direction, shape, score


def decode_junctions_reference(prediction: np.ndarray, config: DecodeConfig) -> Junctions:
    grid_h, grid_w = prediction.shape[1:]
    points: list[Point] = []
    for row in range(grid_h):
        for col in range(grid_w):
            score = float(prediction[PRED_SCORE, row, col])
            if score < config.score_threshold:
                continue
            x = (col + float(prediction[PRED_X, row, col])) / grid_w
            y = (row + float(prediction[PRED_Y, row, col])) / grid_h
            if not (config.boundary <= x <= 1.0 - config.boundary and config.boundary <= y <= 1.0 - config.boundary):
                continue
            direction = math.atan2(float(prediction[PRED_SIN, row, col]), float(prediction[PRED_COS, row, col]))
            shape = SHAPE_L if prediction[PRED_SHAPE, row, col] >= 0.5 else SHAPE_T
            points.append((x, y, direction, shape, score))
    suppressed = [False] * len(points)
    for i in range(len(points) - 1):
        for j in range(i + 1, len(points)):
            if abs(points[j][0] - points[i][0]) < config.nms_distance and \
                    abs(points[j][1] - points[i][1]) < config.nms_distance:
                suppressed[i if points[i][4] < points[j][4] else j] = True
    kept = [p for p, s in zip(points, suppressed) if not s]
    if not kept:
        return Junctions.empty()
    x, y, direction, shape, score = zip(*kept)
    return Junctions(np.array(x), np.array(y), np.array(direction), np.array(shape), np.array(score))


def _angle_diff(a: float, b: float) -> float:
    return abs((a - b + math.pi) % (2 * math.pi) - math.pi)


def _unit(dx: float, dy: float) -> tuple[float, float]:
    norm = math.sqrt(dx * dx + dy * dy)
    return (dx / norm, dy / norm) if norm > 0 else (0.0, 0.0)


def _point_shape(p: Point, q: Point, config: SlotConfig) -> int:
    """DMPR-PS `detemine_point_shape` of p seen along the vector to q."""
    vx, vy = q[0] - p[0], q[1] - p[1]
    direction = p[2]
    if _angle_diff(math.atan2(vy, vx), direction) < config.bridge_angle:
        return T_MIDDLE if p[3] == SHAPE_T else L_DOWN
    if _angle_diff(math.atan2(-vx, vy), direction) < config.separator_angle:
        return T_UP if p[3] == SHAPE_T else L_UP
    if _angle_diff(math.atan2(vx, -vy), direction) < config.separator_angle:
        return T_DOWN if p[3] == SHAPE_T else L_DOWN
    return NONE


def _pair_order(shape_i: int, shape_j: int) -> int:
    if NONE in (shape_i, shape_j):
        return 0
    if shape_i == T_MIDDLE and shape_j == T_MIDDLE:
        return 0
    if (shape_i > T_MIDDLE and shape_j > T_MIDDLE) or (shape_i < T_MIDDLE and shape_j < T_MIDDLE):
        return 0
    if shape_i != T_MIDDLE:
        return 1 if shape_i > T_MIDDLE else -1
    return 1 if shape_j < T_MIDDLE else -1


def _third_point_between(points: list[Point], i: int, j: int, threshold: float) -> bool:
    for k, p in enumerate(points):
        if k in (i, j):
            continue
        ax, ay = _unit(p[0] - points[i][0], p[1] - points[i][1])
        bx, by = _unit(points[j][0] - p[0], points[j][1] - p[1])
        if ax * bx + ay * by > threshold:
            return True
    return False


def infer_slots_reference(junctions: Junctions, config: SlotConfig, metres_per_unit: float = 10.0) -> Slots:
    points: list[Point] = list(zip(junctions.x.tolist(), junctions.y.tolist(), junctions.direction.tolist(),
                                   junctions.shape.tolist(), junctions.score.tolist()))
    found = []
    for i in range(len(points) - 1):
        for j in range(i + 1, len(points)):
            dx, dy = points[j][0] - points[i][0], points[j][1] - points[i][1]
            dist_sq = dx * dx + dy * dy
            perpendicular = config.perpendicular_min_sq <= dist_sq <= config.perpendicular_max_sq
            parallel = config.parallel_min_sq <= dist_sq <= config.parallel_max_sq
            if not (perpendicular or parallel) or _third_point_between(points, i, j, config.third_point_dot):
                continue
            order = _pair_order(_point_shape(points[i], points[j], config), _point_shape(points[j], points[i], config))
            if order == 0:
                continue
            a, b = (i, j) if order > 0 else (j, i)
            found.append(_slot(points, a, b, perpendicular, config, metres_per_unit))
    if not found:
        return Slots.empty()
    a, b, score, kind, polygon = zip(*found)
    return Slots(np.array(a), np.array(b), np.array(score), np.array(kind), np.array(polygon))


def _slot(points: list[Point], a: int, b: int, perpendicular: bool, config: SlotConfig,
          metres_per_unit: float) -> tuple[int, int, float, int, list[list[float]]]:
    pa, pb = points[a], points[b]
    ex, ey = _unit(pb[0] - pa[0], pb[1] - pa[1])
    normal = (ey, -ex)
    normal_angle = math.atan2(normal[1], normal[0])
    valid_a = _angle_diff(pa[2], normal_angle) < config.separator_angle
    valid_b = _angle_diff(pb[2], normal_angle) < config.separator_angle
    own_a, own_b = (math.cos(pa[2]), math.sin(pa[2])), (math.cos(pb[2]), math.sin(pb[2]))
    sep_a = own_a if valid_a else own_b if valid_b else normal
    sep_b = own_b if valid_b else own_a if valid_a else normal
    mean = _unit(sep_a[0] + sep_b[0], sep_a[1] + sep_b[1])
    if _angle_diff(math.atan2(mean[1], mean[0]), normal_angle) > config.slanted_angle:
        kind, depth_m = SLOT_SLANTED, config.depth_slanted_m
    elif perpendicular:
        kind, depth_m = SLOT_PERPENDICULAR, config.depth_perpendicular_m
    else:
        kind, depth_m = SLOT_PARALLEL, config.depth_parallel_m
    depth = depth_m / metres_per_unit
    polygon = [[pa[0], pa[1]], [pb[0], pb[1]],
               [pb[0] + depth * sep_b[0], pb[1] + depth * sep_b[1]],
               [pa[0] + depth * sep_a[0], pa[1] + depth * sep_a[1]]]
    return a, b, min(pa[4], pb[4]), kind, polygon
