"""A world of junctions in two rows beside an aisle, seen from a car driving along it: the
detections of each frame as a `Detection`, with misses, scatter and false junctions drawn from
a seeded generator, and the world ID of every detection. For the tracker's tests (no images)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from labcl_ros.config import DetectorConfig
from labcl_ros.detector import Detection
from labcl_ros.geometry import direction_from_pixels, pixel_yaw_to_vehicle, vehicle_to_pixels
from labcl_ros.structures import SHAPE_T, SLOT_PERPENDICULAR, Junctions, Slots
from labcl_ros.tracking import se2

IMAGE_SIZE = (600, 600)
ROW_Y = (2.6, -2.6)  # metres, left and right of the aisle
SPACING = 2.5
ROW_LENGTH = 40.0


@dataclass
class Frame:
    stamp_ns: int
    pose: np.ndarray  # the car in the world
    detection: Detection
    world_id: np.ndarray  # per detected junction; -1 for a false one
    visible_ids: np.ndarray  # world junctions inside the view


def world() -> tuple[np.ndarray, np.ndarray]:
    """Junction positions (N, 2) and their directions (into the slots, away from the aisle)."""
    xs = np.arange(0.0, ROW_LENGTH + 1e-9, SPACING)
    points = np.concatenate([np.stack([xs, np.full_like(xs, y)], axis=1) for y in ROW_Y])
    yaw = np.where(points[:, 1] > 0, np.pi / 2, -np.pi / 2)
    return points, yaw


def _slot_pairs(points: np.ndarray) -> list[tuple[int, int]]:
    """Neighbours in a row, ordered as DMPR-PS's rules order them (the slot to the left of a to b)."""
    per_row = len(points) // 2
    return [(row * per_row + k, row * per_row + k + 1)[::1 if row == 0 else -1]
            for row in (0, 1) for k in range(per_row - 1)]


def drive(frames: int, rng: np.random.Generator, speed: float = 3.0, rate: float = 10.0, recall: float = 0.75,
          scatter_m: float = 0.03, false_rate: float = 0.3, weak_share: float = 0.3,
          config: DetectorConfig | None = None) -> list[Frame]:
    """The car drives along the aisle from x = 0; a seen junction is strong (score 0.99) or, a
    `weak_share` of the time, weak (0.7, under the operating threshold)."""
    config = config or DetectorConfig()
    points, yaw = world()
    pairs = _slot_pairs(points)
    out = []
    boundary = config.decode.boundary
    for k in range(frames):
        pose = np.array([k * speed / rate, 0.0, 0.0])
        local = se2.apply(se2.inverse(pose), points)
        u, v = vehicle_to_pixels(local[:, 0], local[:, 1], config.geometry, IMAGE_SIZE)
        nx, ny = u / IMAGE_SIZE[0], v / IMAGE_SIZE[1]
        visible = (nx > boundary) & (nx < 1 - boundary) & (ny > boundary) & (ny < 1 - boundary)
        seen = visible & (rng.random(len(points)) < recall)
        ids = np.nonzero(seen)[0]
        xy = local[ids] + rng.normal(0.0, scatter_m, (len(ids), 2))
        scores = np.where(rng.random(len(ids)) < weak_share, 0.7, 0.99)
        n_false = rng.poisson(false_rate)
        false_xy = rng.uniform(-4.0, 4.0, (n_false, 2))
        all_xy = np.concatenate([xy, false_xy])
        all_yaw = np.concatenate([yaw[ids] - pose[2], rng.uniform(-np.pi, np.pi, n_false)])
        all_score = np.concatenate([scores, np.full(n_false, 0.99)])
        world_id = np.concatenate([ids, np.full(n_false, -1)])
        out.append(Frame(int(k * 1e9 / rate), pose, _detection(all_xy, all_yaw, all_score, world_id, pairs, config),
                         world_id, np.nonzero(visible)[0]))
    return out


def _detection(xy: np.ndarray, yaw: np.ndarray, score: np.ndarray, world_id: np.ndarray,
               pairs: list[tuple[int, int]], config: DetectorConfig) -> Detection:
    u, v = vehicle_to_pixels(xy[:, 0], xy[:, 1], config.geometry, IMAGE_SIZE)
    direction = direction_from_pixels(pixel_yaw_to_vehicle(yaw), IMAGE_SIZE)
    junctions = Junctions(u / IMAGE_SIZE[0], v / IMAGE_SIZE[1], direction, np.full(len(u), SHAPE_T), score)
    index = {int(w): k for k, w in enumerate(world_id) if w >= 0}
    slot_rows = [(index[a], index[b]) for a, b in pairs if a in index and b in index]
    a = np.array([r[0] for r in slot_rows], dtype=np.int64)
    b = np.array([r[1] for r in slot_rows], dtype=np.int64)
    depth = config.slots.depth_perpendicular_m
    into = np.stack([np.cos(yaw[a]), np.sin(yaw[a])], axis=1).reshape(-1, 2)
    ends_a, ends_b = xy[a].reshape(-1, 2), xy[b].reshape(-1, 2)
    corners = np.stack([ends_a, ends_b, ends_b + depth * into, ends_a + depth * into], axis=1)
    cu, cv = vehicle_to_pixels(corners[..., 0], corners[..., 1], config.geometry, IMAGE_SIZE)
    polygon = np.stack([cu / IMAGE_SIZE[0], cv / IMAGE_SIZE[1]], axis=-1)
    slot_score = np.minimum(score[a], score[b]) if len(a) else np.zeros(0)
    slots = Slots(a, b, slot_score, np.full(len(a), SLOT_PERPENDICULAR), polygon)
    return Detection(junctions, slots, IMAGE_SIZE)
