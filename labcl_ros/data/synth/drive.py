"""Synthetic drives: a car driving along rows of parking slots in a world larger than one view.

The world frame is the odometry frame (REP 103, metres, z up): the aisle starts at the origin
along +x and may turn left or right by 90 degrees into a second aisle. Rows of perpendicular,
parallel or slanted slots line both sides in blocks; every junction and every slot has a world ID
(its index in `World.junction_xy` / `World.slot_junctions`). The car (base_link, the centre of
the ego-car rectangle) drives along the aisle at a smoothly varying speed, weaving gently.

The ground and the paint are rendered once, at the views' scale (10 m per 600 px), into one
large canvas; a frame is that canvas warped to the car's pose (`cv2.warpAffine`), so the world
looks the same from frame to frame. Parked cars are drawn per frame, stretched along the rays
from the around-view cameras as `render` draws them; then the cameras' smear, exposure, blur,
noise and the black ego car follow. A frame's label is a DMPR label dict as `labels.label_dict`
writes it, of the junctions inside PS2.0's label window (41..559 px, outside the ego car) and the
slots whose two junctions are, plus `mark_ids` and `slot_ids`: the world ID of every mark and
slot. Everything follows from the seed: `np.random.default_rng((seed, stream))` per part.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field

import cv2
import numpy as np

from labcl_ros.config import GeometryConfig
from labcl_ros.data.labels import label_dict
from labcl_ros.data.synth.layout import (
    EGO_CAR,
    IMAGE_SIZE,
    LABEL_MAX,
    LABEL_MIN,
    PARALLEL_LENGTH_BINS,
    PERPENDICULAR_LENGTH_BINS,
    SEPARATOR_LENGTH,
    SLANT_RANGE_DEG,
    _from_bins,
    _rotate,
)
from labcl_ros.data.synth.render import (
    GROUND_COLORS,
    GROUND_GRAIN,
    NOISE_BANK,
    RADIUS_SQ,
    REGION_ONE_HOT,
    SHIFT,
    _arrow,
    _car_shadow,
    _draw_car,
    _ego_car,
    _far_from,
    _grain,
    _hides_a_junction,
    _line,
    _paint_color,
    _pixels,
    _smear,
    _stretched,
)
from labcl_ros.geometry import pixel_yaw_to_vehicle, pixels_to_vehicle, vehicle_to_pixels
from labcl_ros.structures import SHAPE_L, SHAPE_T, SLOT_PARALLEL, SLOT_PERPENDICULAR, SLOT_SLANTED, Junctions
from labcl_ros.tracking import se2

METRES_PER_PIXEL = 10.0 / IMAGE_SIZE
PX_PER_METRE = 1.0 / METRES_PER_PIXEL
# The canvas covers the path this far on every side: the view's half diagonal and a margin.
VIEW_REACH_M = 5.0 * np.sqrt(2.0) + 0.6
# The first image comes this long after the trajectory's start (and the last this long before
# its end), so odometry brackets every image.
LEAD_TIME_S = 0.2
TURNS = ("auto", "none", "left", "right")
# A turn (auto) only on drives of this length range (m): room for two aisles, a modest canvas.
AUTO_TURN_DISTANCE_M = (50.0, 200.0)
AUTO_TURN_SHARE = 0.35
# Largest world canvas (pixels): about 750 m of straight drive (a turn's world is wider).
MAX_CANVAS_PIXELS = 45_000_000
# The slots keep this far (m) from the car's path, and junctions of different rows this far apart.
PATH_CLEARANCE_M = 1.1
JUNCTION_CLEARANCE_M = 0.7
# Random streams per part of a drive, so that one part can change without moving the others.
_TRAJECTORY, _WORLD, _LOOK, _FRAME, _ODOMETRY = range(5)
# Row styles of a drive: (share of drives, weights of perpendicular, parallel, slanted blocks).
ROW_STYLES = ((0.55, (0.85, 0.10, 0.05)), (0.25, (0.20, 0.75, 0.05)), (0.20, (0.45, 0.30, 0.25)))


@dataclass(frozen=True)
class DriveConfig:
    frames: int
    seed: int = 0
    rate_hz: float = 10.0
    speed: float = 3.0  # mean speed (m/s); the profile varies smoothly around it
    turn: str = "auto"  # auto: the seed decides on drives of AUTO_TURN_DISTANCE_M; none, left, right

    def __post_init__(self) -> None:
        if self.frames < 1:
            raise ValueError(f"a drive needs at least 1 frame, got {self.frames}")
        if not 0.0 < self.rate_hz <= 1000.0:
            raise ValueError(f"the frame rate must be in (0, 1000] Hz, got {self.rate_hz}")
        if not 0.0 < self.speed <= 20.0:
            raise ValueError(f"the speed must be in (0, 20] m/s, got {self.speed}")
        if self.turn not in TURNS:
            raise ValueError(f"turn must be one of {', '.join(TURNS)}, got {self.turn!r}")


# -- trajectory -------------------------------------------------------------------------------

@dataclass(frozen=True)
class Trajectory:
    """base_link in the world over time: the aisle centreline as tables over its arc length
    `sigma` (heading from the integrated curvature), a lateral weave `d(sigma)` and a speed
    `v(t) = v0 (1 + a sin(w t + phi))` along the centreline (analytic, so sigma(t) is exact)."""

    sigma: np.ndarray  # (n,) centreline arc length, m
    centre: np.ndarray  # (n, 2)
    heading: np.ndarray  # (n,)
    curvature: np.ndarray  # (n,)
    speed_mean: float
    speed_amplitude: float  # relative
    speed_omega: float
    speed_phase: float
    weave_amplitude: float  # m
    weave_wavenumber: float  # rad/m
    weave_phase: float
    duration_s: float
    turn_start: float | None  # centreline arc length where the turn begins
    turn_length: float

    def arc_length(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=np.float64)
        w, a, phi = self.speed_omega, self.speed_amplitude, self.speed_phase
        return self.speed_mean * (t - a / w * (np.cos(w * t + phi) - np.cos(phi)))

    def _along(self, t: np.ndarray) -> tuple[np.ndarray, ...]:
        sigma = self.arc_length(t)
        cx = np.interp(sigma, self.sigma, self.centre[:, 0])
        cy = np.interp(sigma, self.sigma, self.centre[:, 1])
        heading = np.interp(sigma, self.sigma, self.heading)
        kappa = np.interp(sigma, self.sigma, self.curvature)
        phase = self.weave_wavenumber * sigma + self.weave_phase
        d = self.weave_amplitude * np.sin(phase)
        d_prime = self.weave_amplitude * self.weave_wavenumber * np.cos(phase)
        return cx, cy, heading, kappa, d, d_prime

    def poses(self, t: np.ndarray) -> np.ndarray:
        """(N, 3) x, y, yaw of base_link at times `t` (s); the car points along its path."""
        cx, cy, heading, kappa, d, d_prime = self._along(t)
        x = cx - d * np.sin(heading)
        y = cy + d * np.cos(heading)
        yaw = heading + np.arctan2(d_prime, 1.0 - kappa * d)
        return np.stack([x, y, np.arctan2(np.sin(yaw), np.cos(yaw))], axis=1)

    def twists(self, t: np.ndarray) -> np.ndarray:
        """(N, 2) forward speed (m/s) and yaw rate (rad/s) in base_link; no sideways motion."""
        t = np.asarray(t, dtype=np.float64)
        _, _, _, kappa, d, d_prime = self._along(t)
        v = self.speed_mean * (1.0 + self.speed_amplitude * np.sin(self.speed_omega * t + self.speed_phase))
        forward = np.hypot(1.0 - kappa * d, d_prime) * v
        h = 1e-3
        turn = self.poses(t + h)[:, 2] - self.poses(t - h)[:, 2]
        return np.stack([forward, np.arctan2(np.sin(turn), np.cos(turn)) / (2 * h)], axis=1)

    def distance(self, t0: float, t1: float) -> float:
        """Metres driven by base_link between t0 and t1."""
        t = np.linspace(t0, t1, max(2, int((t1 - t0) * 200) + 1))
        return float(np.trapezoid(self.twists(t)[:, 0], t))


def make_trajectory(config: DriveConfig, rng: np.random.Generator) -> Trajectory:
    duration = 2 * LEAD_TIME_S + (config.frames - 1) / config.rate_hz
    amplitude = rng.uniform(0.08, 0.18)
    omega = 2 * np.pi / rng.uniform(12.0, 30.0)
    phase = rng.uniform(0, 2 * np.pi)
    total = config.speed * (duration + amplitude / omega * 2)  # an upper bound on sigma(duration)
    turn = config.turn
    if turn == "auto":
        lo, hi = AUTO_TURN_DISTANCE_M
        turn = str(rng.choice(["left", "right"])) if lo <= total <= hi and rng.random() < AUTO_TURN_SHARE else "none"
    turn_length = rng.uniform(16.0, 24.0)
    turn_start = rng.uniform(0.35, 0.55) * total if turn != "none" else None
    sigma = np.arange(-30.0, total + 30.0, 0.05)
    curvature = np.zeros_like(sigma)
    if turn_start is not None:
        # A raised-cosine curvature: the steering moves smoothly in and out of a 90 degree turn.
        inside = (sigma >= turn_start) & (sigma <= turn_start + turn_length)
        angle = np.pi / 2 * (1.0 if turn == "left" else -1.0)
        curvature[inside] = angle / turn_length * (1 - np.cos(2 * np.pi * (sigma[inside] - turn_start) / turn_length))
    heading = _cumulative(curvature, sigma)
    centre = np.stack([_cumulative(np.cos(heading), sigma), _cumulative(np.sin(heading), sigma)], axis=1)
    zero = int(np.argmin(np.abs(sigma)))
    centre -= centre[zero] - np.array([sigma[zero], 0.0])  # the centreline passes the origin at sigma 0
    wavelength = rng.uniform(25.0, 45.0)
    return Trajectory(sigma, centre, heading, curvature, config.speed, amplitude, omega, phase,
                      weave_amplitude=rng.uniform(0.15, 0.45), weave_wavenumber=2 * np.pi / wavelength,
                      weave_phase=rng.uniform(0, 2 * np.pi), duration_s=duration, turn_start=turn_start,
                      turn_length=turn_length)


def _cumulative(values: np.ndarray, grid: np.ndarray) -> np.ndarray:
    steps = (values[1:] + values[:-1]) / 2 * np.diff(grid)
    return np.concatenate([[0.0], np.cumsum(steps)])


# -- world ------------------------------------------------------------------------------------

@dataclass
class WorldRow:
    """One painted block of slots, junctions in entrance order (a before b); world metres."""

    kind: int
    xy: np.ndarray  # (K, 2)
    separator: np.ndarray  # (K, 2) unit vectors along the separators, into the slots
    entrance: np.ndarray  # (2,) unit vector a -> b; the slots lie to its left
    depth: float  # separator length, m
    extension: tuple[float, float]  # entrance line beyond the first and last junction, m (0: an L)
    first_junction: int = 0  # world ID of xy[0], the row's junction IDs follow on (set by World)
    first_slot: int = 0  # world ID of the slot (xy[0], xy[1]), and so on (set by World)


@dataclass
class ParkedCar:
    footprint: np.ndarray  # (4, 2) world metres
    stretch: float  # how far the around-view projection lays it out along the rays
    look: int  # seed of its paint, the same in every frame


@dataclass
class World:
    rows: list[WorldRow]
    cars: list[ParkedCar]
    canvas: np.ndarray  # (H, W, 3) uint8, lit ground and paint
    canvas_origin: np.ndarray  # world (x, y) of the canvas's top-left corner; canvas y runs along -y
    sun: np.ndarray  # (2,) world unit vector the shadows are cast along
    night: bool = False
    junction_xy: np.ndarray = field(init=False)  # (J, 2) by world ID
    junction_direction: np.ndarray = field(init=False)  # (J, 2) unit vectors of the label directions
    junction_shape: np.ndarray = field(init=False)  # (J,) SHAPE_T / SHAPE_L
    slot_junctions: np.ndarray = field(init=False)  # (S, 2) junction IDs (a, b) by slot ID
    slot_angle: np.ndarray = field(init=False)  # (S,) degrees between the entrance and a's separator

    def __post_init__(self) -> None:
        """World IDs in row order, and the per-junction and per-slot tables the labels use."""
        xy, direction, shape, slots, angles = [], [], [], [], []
        junction_count = slot_count = 0
        for row in self.rows:
            k = len(row.xy)
            row.first_junction, row.first_slot = junction_count, slot_count
            junction_count, slot_count = junction_count + k, slot_count + k - 1
            ids = row.first_junction + np.arange(k)
            is_l = np.array([row.extension[0] == 0] + [False] * (k - 2) + [row.extension[1] == 0])
            # PS2.0: a T and an L at a point along the separator, an L at b back along the entrance.
            row_direction = row.separator.copy()
            if is_l[-1]:
                row_direction[-1] = -row.entrance
            xy.append(row.xy)
            direction.append(row_direction)
            shape.append(np.where(is_l, SHAPE_L, SHAPE_T))
            slots.append(np.stack([ids[:-1], ids[1:]], axis=1))
            cosine = np.clip(row.separator[:-1] @ row.entrance, -1.0, 1.0)
            angles.append(np.degrees(np.arccos(cosine)) if row.kind == SLOT_SLANTED else np.full(k - 1, 90.0))
        self.junction_xy = np.concatenate(xy).reshape(-1, 2) if xy else np.zeros((0, 2))
        self.junction_direction = np.concatenate(direction).reshape(-1, 2) if xy else np.zeros((0, 2))
        self.junction_shape = np.concatenate(shape).astype(np.int64) if xy else np.zeros(0, np.int64)
        self.slot_junctions = np.concatenate(slots).reshape(-1, 2).astype(np.int64) if xy else np.zeros((0, 2), int)
        self.slot_angle = np.concatenate(angles) if xy else np.zeros(0)

    def to_canvas(self, points: np.ndarray) -> np.ndarray:
        """World metres to continuous canvas pixels."""
        points = np.asarray(points, dtype=np.float64)
        return np.stack([(points[..., 0] - self.canvas_origin[0]) * PX_PER_METRE,
                         (self.canvas_origin[1] - points[..., 1]) * PX_PER_METRE], axis=-1)


def _canvas_direction(vectors: np.ndarray) -> np.ndarray:
    vectors = np.asarray(vectors, dtype=np.float64)
    return np.stack([vectors[..., 0], -vectors[..., 1]], axis=-1)


def _left(v: np.ndarray) -> np.ndarray:
    return np.array([-v[1], v[0]])


def _leg_blocks(rng: np.random.Generator, origin: np.ndarray, along: np.ndarray, span: tuple[float, float],
                weights: tuple[float, float, float]) -> list[WorldRow]:
    """Candidate blocks of slots on both sides of one straight aisle from `origin` along `along`."""
    blocks = []
    kinds = (SLOT_PERPENDICULAR, SLOT_PARALLEL, SLOT_SLANTED)
    for side in (1.0, -1.0):
        if rng.random() < 0.08:  # an aisle with slots on one side only
            continue
        offset = rng.uniform(1.7, 2.8)  # entrance line from the aisle centre, m
        into = side * _left(along)
        entrance = side * along  # the slots lie to the entrance's left (PS2.0's n points into them)
        s = span[0] + rng.uniform(0.0, 3.0)
        kind = int(rng.choice(kinds, p=np.asarray(weights)))
        gap_before = np.inf
        while s < span[1]:
            if rng.random() < 0.1:  # a stretch without slots (a wall, an exit)
                stretch = rng.uniform(5.0, 12.0)
                s, gap_before = s + stretch, gap_before + stretch
                continue
            if rng.random() < 0.3:  # rows mostly keep their kind
                kind = int(rng.choice(kinds, p=np.asarray(weights)))
            bins = PARALLEL_LENGTH_BINS if kind == SLOT_PARALLEL else PERPENDICULAR_LENGTH_BINS
            spacing = _from_bins(rng, bins)
            count = int(rng.integers(2, 6)) if kind == SLOT_PARALLEL else int(rng.integers(4, 13))
            gaps = np.clip(spacing + rng.normal(0.0, 1.5, count), bins[0][0], bins[-1][1]) * METRES_PER_PIXEL
            t = s + np.concatenate([[0.0], np.cumsum(gaps)])
            xy = origin + t[:, None] * along + side * offset * _left(along)
            if side < 0:  # entrance order runs against the driving direction on the right
                xy = xy[::-1]
            separator = into
            if kind == SLOT_SLANTED:
                separator = _rotate(into, np.radians(rng.uniform(*SLANT_RANGE_DEG)) * rng.choice([-1.0, 1.0]))
            depth = SEPARATOR_LENGTH[kind] * rng.uniform(0.9, 1.05) * METRES_PER_PIXEL
            gap_after = rng.uniform(1.5, 5.0)
            # A block end is an L where its entrance line stops, a T where the line runs on, but
            # never into the next block's line (which would make that block's L a T).
            back, ahead = (0.0 if rng.random() < 0.5 else min(rng.uniform(0.6, 2.5), gap / 2 - 0.3)
                           for gap in (gap_before, gap_after))
            extension = (float(back), float(ahead)) if side > 0 else (float(ahead), float(back))
            blocks.append(WorldRow(kind, xy, np.repeat(separator[None], len(xy), axis=0), entrance, depth, extension))
            s, gap_before = t[-1] + gap_after, gap_after
    return blocks


def _quads(xy: np.ndarray, separator: np.ndarray, depth: float) -> np.ndarray:
    """(K - 1, 4, 2) the slots of a block: a, b, b's far end, a's far end."""
    far = xy + separator * depth
    return np.stack([xy[:-1], xy[1:], far[1:], far[:-1]], axis=1)


def _distance_to_quads(points: np.ndarray, quads: np.ndarray) -> np.ndarray:
    """(Q,) the least distance from any of `points` (P, 2) to each convex quad (0 inside)."""
    if len(points) == 0 or len(quads) == 0:
        return np.full(len(quads), np.inf)
    start = quads[:, None, :, :]  # (Q, 1, 4, 2)
    edge = np.roll(quads, -1, axis=1)[:, None] - start
    rel = points[None, :, None, :] - start  # (Q, P, 4, 2)
    t = np.clip(np.sum(rel * edge, -1) / np.maximum(np.sum(edge**2, -1), 1e-12), 0.0, 1.0)
    distance = np.linalg.norm(rel - t[..., None] * edge, axis=-1).min(axis=2)
    cross = edge[..., 0] * rel[..., 1] - edge[..., 1] * rel[..., 0]
    inside = np.all(cross >= 0, axis=2) | np.all(cross <= 0, axis=2)
    return np.where(inside, 0.0, distance).min(axis=1)


def _sample_points(quads: np.ndarray) -> np.ndarray:
    """(Q * 25, 2) a 5 x 5 grid of points over each quad (bilinear in its corners)."""
    w = np.linspace(0.0, 1.0, 5)
    u, v = (g.reshape(-1) for g in np.meshgrid(w, w))
    a, b, fb, fa = (quads[:, i, None, :] for i in range(4))
    near = a + u[None, :, None] * (b - a)
    far = fa + u[None, :, None] * (fb - fa)
    return (near + v[None, :, None] * (far - near)).reshape(-1, 2)


def _prune(blocks: list[WorldRow], path: np.ndarray, accepted: list[np.ndarray], accepted_xy: list[np.ndarray]
           ) -> list[WorldRow]:
    """Rows of the blocks' slots that keep clear of the path and of the slots accepted before
    (other aisles); a block split by the pruning ends in an L on each side of the cut."""
    rows = []
    for block in blocks:
        quads = _quads(block.xy, block.separator, block.depth)
        low, high = quads.min(axis=(0, 1)) - PATH_CLEARANCE_M, quads.max(axis=(0, 1)) + PATH_CLEARANCE_M
        nearby = path[np.all((path >= low) & (path <= high), axis=1)]  # the rest is farther anyway
        keep = _distance_to_quads(nearby, quads) > PATH_CLEARANCE_M
        if accepted:
            others = np.concatenate(accepted)
            keep &= _distance_to_quads(_sample_points(others), quads) > 0.2
            keep &= np.array([_distance_to_quads(_sample_points(q[None]), others).min() > 0.2 for q in quads])
            closest = np.linalg.norm(block.xy[:, None] - np.concatenate(accepted_xy)[None], axis=-1).min(axis=1)
            keep &= (closest[:-1] > JUNCTION_CLEARANCE_M) & (closest[1:] > JUNCTION_CLEARANCE_M)
        cut = np.flatnonzero(np.diff(np.concatenate([[0], keep.astype(np.int8), [0]])))
        for first, stop in zip(cut[0::2], cut[1::2]):  # slots first .. stop - 1 are kept
            extension = (block.extension[0] if first == 0 else 0.0,
                         block.extension[1] if stop == len(keep) else 0.0)
            rows.append(WorldRow(block.kind, block.xy[first:stop + 1], block.separator[first:stop + 1],
                                 block.entrance, block.depth, extension))
    return rows


def _legs(trajectory: Trajectory, end_sigma: float) -> list[tuple[np.ndarray, np.ndarray, tuple[float, float]]]:
    """(origin, direction, span along it) of each straight aisle."""
    if trajectory.turn_start is None:
        return [(np.zeros(2), np.array([1.0, 0.0]), (-25.0, end_sigma + 25.0))]
    start, length = trajectory.turn_start, trajectory.turn_length
    end = start + length
    origin = np.array([np.interp(end, trajectory.sigma, trajectory.centre[:, i]) for i in range(2)])
    heading = float(np.interp(end, trajectory.sigma, trajectory.heading))
    return [(np.zeros(2), np.array([1.0, 0.0]), (-25.0, start + length)),
            (origin, np.array([np.cos(heading), np.sin(heading)]), (-length, end_sigma - end + 25.0))]


def _parked_cars(rows: list[WorldRow], rng: np.random.Generator) -> list[ParkedCar]:
    """Cars in some slots, sized as `render` sizes them, clear of the slot's entrance."""
    occupancy = rng.uniform(0.15, 0.55)
    cars = []
    for row in rows:
        normal = _left(row.entrance)
        for p, q, sep in zip(row.xy[:-1], row.xy[1:], row.separator[:-1]):
            if rng.random() > occupancy:
                continue
            entrance_length = np.linalg.norm(q - p) * PX_PER_METRE
            if row.kind == SLOT_PARALLEL:
                length, width, axis = entrance_length * rng.uniform(0.6, 0.8), rng.uniform(100, 115), row.entrance
                centre = (p + q) / 2 + normal * (width / 2 + rng.uniform(14, 22)) * METRES_PER_PIXEL
            else:
                length, width, axis = rng.uniform(250, 290), min(rng.uniform(100, 115), entrance_length * 0.7), sep
                centre = (p + q) / 2 + sep * (length / 2 + rng.uniform(20, 40)) * METRES_PER_PIXEL
            side = _left(axis)
            corners = np.array([[0.5, 0.5], [0.5, -0.5], [-0.5, -0.5], [-0.5, 0.5]]) @ np.stack(
                [axis * length, side * width]) * METRES_PER_PIXEL
            cars.append(ParkedCar(centre + corners, float(rng.uniform(1.5, 2.8)), int(rng.integers(2**31))))
    return cars


# -- painting the world canvas ------------------------------------------------------------------

def _field(rng: np.random.Generator, shape: tuple[int, int], cells_per_view: float) -> np.ndarray:
    """(H, W) smooth noise of about unit spread with `cells_per_view` cells per 600 px."""
    height, width = shape
    grid = rng.standard_normal((max(2, round(height / IMAGE_SIZE * cells_per_view) + 1),
                                max(2, round(width / IMAGE_SIZE * cells_per_view) + 1))).astype(np.float32)
    return cv2.resize(grid, (width, height), interpolation=cv2.INTER_CUBIC)


def _fractal(rng: np.random.Generator, shape: tuple[int, int], octaves: tuple[int, ...]) -> np.ndarray:
    total = np.zeros(shape, np.float32)
    amplitude = 0.6
    for cells in octaves:
        total += np.float32(amplitude) * _field(rng, shape, cells)
        amplitude *= 0.6
    return total


def _ground_color(rng: np.random.Generator, kind: str) -> np.ndarray:
    palette = GROUND_COLORS[kind]
    color = np.array(palette[int(rng.integers(len(palette)))]) * rng.uniform(0.75, 1.25)
    return (color + rng.normal(0, 0.015, 3)).astype(np.float32)


def _tone(rng: np.random.Generator, shape: tuple[int, int], kind: str) -> np.ndarray:
    """The ground's brightness: large-scale variation, stains and patches, grain."""
    tone = 1.0 + 0.22 * _fractal(rng, shape, (3, 8, 24))
    if rng.random() < 0.6:  # oil stains, tyre marks and repaired patches
        patch = np.clip((_fractal(rng, shape, (5, 14, 40)) - rng.uniform(0.6, 1.2)) * 3.0, 0, 1)
        tone *= 1.0 - np.float32(rng.uniform(0.05, 0.2)) * patch
    tone += np.float32(GROUND_GRAIN[kind]) * rng.standard_normal(shape, dtype=np.float32)
    return tone


def _text(mask: np.ndarray, text: str, centre: np.ndarray, angle: float, height: float) -> None:
    """Painted characters at any angle: cv2 text on a small canvas, warped into its place."""
    font = cv2.FONT_HERSHEY_SIMPLEX
    thickness = max(2, int(round(height / 7)))
    (w, h), base = cv2.getTextSize(text, font, height / 22.0, thickness)
    small = np.zeros((h + base + 8, w + 8), np.uint8)
    cv2.putText(small, text, (4, h + 4), font, height / 22.0, 255, thickness, cv2.LINE_AA)
    reach = int(np.hypot(*small.shape) / 2) + 2
    x0, y0 = int(centre[0]) - reach, int(centre[1]) - reach
    if x0 < 0 or y0 < 0 or x0 + 2 * reach > mask.shape[1] or y0 + 2 * reach > mask.shape[0]:
        return
    rotation = cv2.getRotationMatrix2D((small.shape[1] / 2, small.shape[0] / 2), -np.degrees(angle), 1.0)
    rotation[:, 2] += centre - 0.5 - np.array([x0, y0]) - np.array([small.shape[1] / 2, small.shape[0] / 2])
    region = mask[y0:y0 + 2 * reach, x0:x0 + 2 * reach]
    np.maximum(region, cv2.warpAffine(small, rotation, (2 * reach, 2 * reach)), out=region)


def _paint_rows(world: World, lines: np.ndarray, marks: np.ndarray, rng: np.random.Generator, width: float,
                legs: list[tuple[np.ndarray, np.ndarray, tuple[float, float]]]) -> None:
    """Entrance lines, separators, the far lines of some rows, slot numbers and lane arrows."""
    thickness = max(2, int(round(width)))
    junctions = world.to_canvas(world.junction_xy)
    for row in world.rows:
        xy, e = world.to_canvas(row.xy), _canvas_direction(row.entrance)
        separator = _canvas_direction(row.separator)
        depth = row.depth * PX_PER_METRE
        start = xy[0] - e * (row.extension[0] * PX_PER_METRE or thickness / 2)
        end = xy[-1] + e * (row.extension[1] * PX_PER_METRE or thickness / 2)
        _line(lines, start, end, thickness)
        for p, sep in zip(xy, separator):
            _line(lines, p, p + sep * depth, thickness)
        if row.kind != SLOT_PARALLEL and rng.random() < 0.3:  # the line closing the slots' far end
            far = xy + separator * depth
            _line(lines, far[0] - e * thickness / 2, far[-1] + e * thickness / 2, thickness)
        if rng.random() < 0.45:  # slot numbers, clear of every junction
            prefix = "ABCDEF"[int(rng.integers(6))] if rng.random() < 0.6 else ""
            first, height = int(rng.integers(1, 300)), rng.uniform(16, 30)
            inward = rng.uniform(25, 40) * rng.choice([-1.0, 1.0])
            angle = np.arctan2(e[1], e[0]) + (np.pi if rng.random() < 0.5 else 0.0)
            normal = _canvas_direction(_left(row.entrance))
            for i, (p, q) in enumerate(zip(xy[:-1], xy[1:])):
                centre = (p + q) / 2 + normal * inward
                if _far_from(junctions, centre, 45.0):
                    _text(marks, f"{prefix}{first + i:03d}", centre, angle, height)
    for origin, along, (s0, s1) in legs:  # lane arrows along the aisle
        for s in np.arange(s0 + rng.uniform(5, 20), s1, rng.uniform(18, 35)):
            centre = world.to_canvas(origin + s * along)
            if _far_from(junctions, centre, 80.0):
                _arrow(marks, centre, _canvas_direction(along), rng.uniform(80, 120), rng.uniform(10, 18))


def _kerbs(world: World, albedo: np.ndarray, rng: np.random.Generator, indoor: bool) -> None:
    """Behind most parallel rows a kerb and then the pavement, verge or (indoors) a wall."""
    shape = albedo.shape[:2]
    beyond = np.zeros(shape, np.uint8)
    kerb = np.zeros(shape, np.uint8)
    for row in world.rows:
        if row.kind != SLOT_PARALLEL or rng.random() > 0.7:
            continue
        normal = _left(row.entrance)
        near = row.depth + rng.uniform(0.03, 0.5)
        band = rng.uniform(10, 22) * METRES_PER_PIXEL
        a, b = row.xy[0] - row.entrance * 1.0, row.xy[-1] + row.entrance * 1.0
        for mask, (lo, hi) in ((beyond, (near, near + 6.0)), (kerb, (near, near + band))):
            quad = np.array([a + normal * lo, b + normal * lo, b + normal * hi, a + normal * hi])
            cv2.fillConvexPoly(mask, _pixels(world.to_canvas(quad)), 255, cv2.LINE_AA, SHIFT)
    x, y, w, h = cv2.boundingRect(beyond)
    if w == 0:
        return
    kind = "kerb" if indoor else ("grass", "kerb", "tiles")[int(rng.integers(3))]
    other = _ground_color(rng, kind) * (0.5 if indoor else 1.0)
    grain = 1.0 + np.float32(GROUND_GRAIN[kind]) * rng.standard_normal((h, w, 1), dtype=np.float32)
    region = albedo[y:y + h, x:x + w]  # only the strips' bounding box: the world canvas is large
    alpha = beyond[y:y + h, x:x + w, None].astype(np.float32) / 255.0
    region += alpha * (other * grain - region)
    alpha = kerb[y:y + h, x:x + w, None].astype(np.float32) / 255.0
    region += alpha * (np.float32(rng.uniform(0.55, 0.8)) - region)


def _light(world: World, shape: tuple[int, int], rng: np.random.Generator, indoor: bool, night: bool,
           legs: list[tuple[np.ndarray, np.ndarray, tuple[float, float]]]) -> np.ndarray:
    """(H, W, 3) light on the ground: daylight, or lamps along the aisles (street or ceiling)."""
    if not (night or indoor):
        return (rng.uniform(0.85, 1.15) * (1.0 + 0.12 * _field(rng, shape, 3)))[..., None]
    quarter = (shape[0] // 4 + 1, shape[1] // 4 + 1)
    pools = np.zeros(quarter + (3,), np.float32)
    pitch = rng.uniform(7.0, 10.0) if indoor else rng.uniform(14.0, 25.0)
    warm = not indoor and rng.random() < 0.6
    yy, xx = np.mgrid[0:quarter[0], 0:quarter[1]].astype(np.float32)
    for origin, along, (s0, s1) in legs:
        for s in np.arange(s0 + rng.uniform(0, pitch), s1, pitch):
            lateral = rng.choice([-1.0, 1.0]) * rng.uniform(0.0, 6.0)
            cx, cy = world.to_canvas(origin + s * along + lateral * _left(along)) / 4
            radius = rng.uniform(25, 70)
            reach = int(3 * radius)
            r0, r1 = max(0, int(cy) - reach), min(quarter[0], int(cy) + reach)
            c0, c1 = max(0, int(cx) - reach), min(quarter[1], int(cx) + reach)
            if r0 >= r1 or c0 >= c1:
                continue
            tone = np.array([0.55, 0.8, 1.0] if warm else [1.0, 0.97, 0.92], np.float32) * rng.uniform(0.6, 1.3)
            bump = np.exp(-((xx[r0:r1, c0:c1] - cx) ** 2 + (yy[r0:r1, c0:c1] - cy) ** 2) / (2 * radius**2))
            pools[r0:r1, c0:c1] += tone * bump[..., None]
    pools = cv2.resize(pools, (shape[1], shape[0]), interpolation=cv2.INTER_LINEAR)
    return (rng.uniform(0.3, 0.5) + 0.7 * pools) if night else (rng.uniform(0.5, 0.8) + 0.3 * pools)


def _shadows(shape: tuple[int, int], rng: np.random.Generator) -> np.ndarray:
    """(H, W) soft shadows of buildings and trees, a few over the whole world."""
    quarter = (shape[0] // 4 + 1, shape[1] // 4 + 1)
    mask = np.zeros(quarter, np.uint8)
    for _ in range(int(rng.integers(1, 2 + shape[1] // 3000))):
        centre = rng.uniform([0, 0], [quarter[1], quarter[0]])
        points = centre + rng.uniform(-1, 1, (int(rng.integers(3, 6)), 2)) * rng.uniform(60, 180)
        cv2.fillConvexPoly(mask, cv2.convexHull(_pixels(points)), 255, cv2.LINE_AA, SHIFT)
    soft = cv2.resize(cv2.blur(mask, (9, 9)), (shape[1], shape[0])).astype(np.float32) / 255.0
    return 1.0 - np.float32(rng.uniform(0.3, 0.55)) * soft


def paint_world(world: World, rng: np.random.Generator, shape: tuple[int, int],
                legs: list[tuple[np.ndarray, np.ndarray, tuple[float, float]]]) -> tuple[np.ndarray, bool]:
    """The canvas (uint8 BGR) of the world's ground, paint and light, and whether it is night.
    Auto exposure is settled here once, so the frames keep one brightness."""
    indoor = rng.random() < 0.2
    kind = str(rng.choice(["concrete", "epoxy"])) if indoor else str(rng.choice(["asphalt", "concrete"], p=[0.5, 0.5]))
    albedo = _tone(rng, shape, kind)[..., None] * _ground_color(rng, kind)
    if kind in ("concrete", "asphalt") and rng.random() < 0.5:  # slab joints a few metres apart
        joints = np.zeros(shape, np.uint8)
        pitch = rng.uniform(150, 360)
        for x in np.arange(rng.uniform(0, pitch), shape[1], pitch):
            _line(joints, np.array([x, -10.0]), np.array([x, shape[0] + 10.0]), int(rng.integers(1, 3)))
        albedo *= (1.0 - rng.uniform(0.2, 0.45) * joints.astype(np.float32) / 255.0)[..., None]
    _kerbs(world, albedo, rng, indoor)
    width = rng.uniform(6.0, 12.0)
    lines, marks = np.zeros(shape, np.uint8), np.zeros(shape, np.uint8)
    _paint_rows(world, lines, marks, rng, width, legs)
    sigma = rng.uniform(0.6, 1.2)
    # Wear: paint thins in patches and scratches but never vanishes entirely.
    wear = np.clip(rng.uniform(0.85, 1.3) + 0.55 * _fractal(rng, shape, (6, 20, 70)), 0.35, 1.0)
    wear *= np.clip(1.0 + 0.35 * rng.uniform(0.2, 1.0) * rng.standard_normal(shape, dtype=np.float32), 0, 1)
    wear *= np.float32(rng.uniform(0.75, 1.0))
    line_color = _paint_color(rng)
    mark_color = line_color if rng.random() < 0.6 else _paint_color(rng)
    for mask, color in ((lines, line_color), (marks, mark_color)):
        alpha = (cv2.GaussianBlur(mask, (0, 0), sigma).astype(np.float32) * (wear / 255.0))[..., None]
        albedo += alpha * (color - albedo)
    night = not indoor and rng.random() < 0.18
    shade = _shadows(shape, rng) if not indoor and not night and rng.random() < 0.35 else np.float32(1.0)
    light = _light(world, shape, rng, indoor, night, legs)
    light = 1.3 * np.tanh(light / 1.3)  # the cameras' auto exposure keeps the pools from burning out
    white_balance = (1.0 + rng.normal(0.0, 0.03, 3)).astype(np.float32)
    image = albedo  # lit in place: the canvas is large
    image *= shade[..., None] if np.ndim(shade) else shade
    image *= light
    image *= white_balance
    if not indoor and rng.random() < 0.15:  # rain: darker, glossier, puddles mirroring a grey sky
        image *= np.float32(rng.uniform(0.7, 0.9))
        puddles = np.clip((_fractal(rng, shape, (4, 10, 30)) - rng.uniform(0.2, 0.8)) * 2.0, 0, 1)[..., None]
        sky = np.array([0.55, 0.52, 0.48], np.float32) * rng.uniform(0.6, 1.1)
        image += 0.4 * puddles * (sky * (0.5 + 0.5 * image) - image)
    # Auto exposure lifts dark scenes (night, dark asphalt) and their noise with them.
    target = rng.uniform(0.22, 0.35)
    level = float(image[::8, ::8].mean())
    if level < target:
        image *= np.float32(min(3.0, target / max(level, 1e-3)))
    image *= np.float32(255.0)
    return np.clip(image, 0, 255, out=image).astype(np.uint8), night


def make_world(trajectory: Trajectory, end_time: float, rng: np.random.Generator) -> World:
    """Rows of slots along the aisles of the trajectory and the canvas that shows them."""
    end_sigma = float(trajectory.arc_length(end_time))
    times = np.linspace(0.0, end_time, max(2, int(end_sigma / 0.25)))
    path = trajectory.poses(times)[:, :2]
    low, high = path.min(axis=0) - VIEW_REACH_M, path.max(axis=0) + VIEW_REACH_M
    width, height = (int(np.ceil(v)) for v in (high - low) * PX_PER_METRE)
    if width * height > MAX_CANVAS_PIXELS:
        raise ValueError(f"the drive needs a world of {width} x {height} px, more than {MAX_CANVAS_PIXELS:,}; "
                         "drive fewer frames or more slowly")
    weights = ROW_STYLES[int(rng.choice(len(ROW_STYLES), p=[s[0] for s in ROW_STYLES]))][1]
    rows: list[WorldRow] = []
    legs = _legs(trajectory, end_sigma)
    accepted: list[np.ndarray] = []
    accepted_xy: list[np.ndarray] = []
    for origin, along, span in legs:
        leg_rows = _prune(_leg_blocks(rng, origin, along, span, weights), path, accepted, accepted_xy)
        accepted += [_quads(r.xy, r.separator, r.depth) for r in leg_rows]
        accepted_xy += [r.xy for r in leg_rows]
        rows += leg_rows
    sun_angle = rng.uniform(0, 2 * np.pi)
    world = World(rows, _parked_cars(rows, rng), np.zeros((0, 0, 3), np.uint8), np.array([low[0], high[1]]),
                  np.array([np.cos(sun_angle), np.sin(sun_angle)]))
    world.canvas, world.night = paint_world(world, rng, (height, width), legs)
    return world


# -- frames -----------------------------------------------------------------------------------

# The views' geometry: 10 m per 600 px, base_link at the image centre (labcl_ros.geometry).
VIEW_GEOMETRY = GeometryConfig(metres_per_pixel=METRES_PER_PIXEL)


def world_to_view(points: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """(N, 2) world metres to continuous pixels of the view at `pose` (x, y, yaw of base_link)."""
    x, y = se2.apply(se2.inverse(pose), points).T
    return np.stack(vehicle_to_pixels(x, y, VIEW_GEOMETRY, (IMAGE_SIZE, IMAGE_SIZE)), axis=-1)


def view_to_world(pixels: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """(N, 2) continuous view pixels at `pose` back to world metres."""
    pixels = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
    x, y = pixels_to_vehicle(pixels[:, 0], pixels[:, 1], VIEW_GEOMETRY, (IMAGE_SIZE, IMAGE_SIZE))
    return se2.apply(pose, np.stack([x, y], axis=1))


def _view_directions(vectors: np.ndarray, yaw: float) -> np.ndarray:
    """World directions as pixel-space angles atan2(dv, du) in the view."""
    return pixel_yaw_to_vehicle(np.arctan2(vectors[..., 1], vectors[..., 0]) - yaw)


@dataclass(frozen=True)
class CameraLook:
    """What the around-view cameras do to every frame of one drive, fixed for the drive (their
    exposure does not flicker); only the sensor noise is new in each frame."""

    gain_map: np.ndarray  # (600, 600, 3) per-camera exposure and tint times the vignette
    saturation: float
    blur_sigma: float
    noise: float
    chroma: float
    smear_seed: int
    ego_seed: int

    @staticmethod
    def draw(rng: np.random.Generator, night: bool) -> CameraLook:
        gains = (rng.uniform(0.85, 1.15, (4, 1)) * rng.uniform(0.97, 1.03, (4, 3))).astype(np.float32)
        vignette = 1.0 - np.float32(rng.uniform(0.0, 0.5)) * RADIUS_SQ
        return CameraLook((REGION_ONE_HOT @ gains) * vignette[..., None], float(rng.uniform(0.55, 0.9)),
                          float(rng.uniform(0.3, 1.0)), float(rng.uniform(0.01, 0.03) * (2.0 if night else 1.0)),
                          float(rng.uniform(0.0, 0.025)), int(rng.integers(2**31)), int(rng.integers(2**31)))

    def apply(self, image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        image = _smear(image, np.random.default_rng(self.smear_seed)) * self.gain_map
        grey = cv2.cvtColor(cv2.cvtColor(image, cv2.COLOR_BGR2GRAY), cv2.COLOR_GRAY2BGR)
        image = cv2.addWeighted(image, self.saturation, grey, 1.0 - self.saturation, 0.0)
        image = cv2.GaussianBlur(image, (0, 0), self.blur_sigma)
        image += np.float32(self.noise) * _grain(rng)
        r, c = rng.integers(0, IMAGE_SIZE // 2, 2)
        half = IMAGE_SIZE // 2
        chroma = NOISE_BANK[r:r + half, c:c + half * 3].reshape(half, half, 3)
        image += np.float32(self.chroma) * cv2.resize(chroma, (IMAGE_SIZE, IMAGE_SIZE),
                                                      interpolation=cv2.INTER_NEAREST)
        return _ego_car(image, np.random.default_rng(self.ego_seed))


@dataclass
class DriveFrame:
    index: int
    time_s: float  # since the trajectory's start
    pose: np.ndarray  # (3,) true x, y, yaw of base_link in the world
    image: np.ndarray  # (600, 600, 3) BGR uint8
    label: dict  # DMPR label plus "mark_ids" and "slot_ids"


def _ego_zone(uv: np.ndarray) -> np.ndarray:
    x0, y0, x1, y1 = EGO_CAR
    return (uv[:, 0] > x0) & (uv[:, 0] < x1) & (uv[:, 1] > y0) & (uv[:, 1] < y1)


@dataclass
class Drive:
    config: DriveConfig
    trajectory: Trajectory
    world: World
    look: CameraLook

    @property
    def frame_times(self) -> np.ndarray:
        return LEAD_TIME_S + np.arange(self.config.frames) / self.config.rate_hz

    def label(self, pose: np.ndarray) -> dict:
        """The DMPR label of the view at `pose`, with the world IDs of its marks and slots."""
        world = self.world
        uv = world_to_view(world.junction_xy, pose)
        visible = np.all((uv >= LABEL_MIN) & (uv <= LABEL_MAX), axis=1) & ~_ego_zone(uv)
        ids = np.flatnonzero(visible)
        index = np.full(len(uv), -1)
        index[ids] = np.arange(len(ids))
        slots = np.flatnonzero(np.all(visible[world.slot_junctions], axis=1))
        direction = _view_directions(world.junction_direction[ids], pose[2])
        junctions = Junctions(uv[ids, 0] / IMAGE_SIZE, uv[ids, 1] / IMAGE_SIZE, direction,
                              world.junction_shape[ids], np.ones(len(ids)))
        label = label_dict(junctions, index[world.slot_junctions[slots]], slot_angles=world.slot_angle[slots])
        label["mark_ids"] = ids.tolist()
        label["slot_ids"] = slots.tolist()
        return label

    def canvas_view(self, pose: np.ndarray) -> np.ndarray:
        """The world's canvas (ground, paint, light) as the view at `pose` shows it, uint8."""
        world = self.world
        # cv2 maps pixel centres (integers); the continuous positions are half a pixel further on.
        corners = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
        canvas_points = corners + 0.5
        view_points = world_to_view(world.canvas_origin + canvas_points * [METRES_PER_PIXEL, -METRES_PER_PIXEL],
                                    pose)
        matrix = cv2.getAffineTransform(corners.astype(np.float32), (view_points - 0.5).astype(np.float32))
        return cv2.warpAffine(world.canvas, matrix, (IMAGE_SIZE, IMAGE_SIZE), flags=cv2.INTER_LINEAR,
                              borderMode=cv2.BORDER_REFLECT)

    def render(self, pose: np.ndarray, rng: np.random.Generator, labelled: np.ndarray) -> np.ndarray:
        """The around-view image at `pose`; `labelled` (N, 2) view pixels no parked car may hide."""
        world = self.world
        image = self.canvas_view(pose).astype(np.float32) * np.float32(1.0 / 255.0)
        shade = np.ones((IMAGE_SIZE, IMAGE_SIZE), np.float32)
        sun_angle = _view_directions(world.sun, pose[2])
        sun = np.array([np.cos(sun_angle), np.sin(sun_angle)])
        targets = labelled - 0.5
        for car in world.cars:
            if np.linalg.norm(car.footprint.mean(axis=0) - pose[:2]) > 10.0:
                continue
            footprint = world_to_view(car.footprint, pose)
            # A car's projection never hides a labelled junction: it is laid out less far instead.
            for stretch in (car.stretch, (car.stretch + 1.0) / 2, 1.0):
                hull = _stretched(footprint, stretch)
                if len(targets) == 0 or not _hides_a_junction(hull, targets):
                    break
            else:
                continue
            _car_shadow(shade, footprint, sun)
            _draw_car(image, hull, footprint, np.random.default_rng(car.look))
        image *= shade[..., None]
        image = self.look.apply(image, rng)
        return np.clip(image * 255.0, 0, 255).astype(np.uint8)

    def frame(self, index: int) -> DriveFrame:
        time_s = float(self.frame_times[index])
        pose = self.trajectory.poses(np.array([time_s]))[0]
        label = self.label(pose)
        labelled = np.array([m[:2] for m in label["marks"]], np.float64).reshape(-1, 2) - 0.5
        image = self.render(pose, np.random.default_rng((self.config.seed, _FRAME, index)), labelled)
        return DriveFrame(index, time_s, pose, image, label)

    def frames(self) -> Iterator[DriveFrame]:
        for index in range(self.config.frames):
            yield self.frame(index)


def make_drive(config: DriveConfig) -> Drive:
    """The drive of `config`: trajectory, world and camera, all from `config.seed`."""
    trajectory = make_trajectory(config, np.random.default_rng((config.seed, _TRAJECTORY)))
    world = make_world(trajectory, trajectory.duration_s, np.random.default_rng((config.seed, _WORLD)))
    look = CameraLook.draw(np.random.default_rng((config.seed, _LOOK)), world.night)
    return Drive(config, trajectory, world, look)


# -- odometry ---------------------------------------------------------------------------------

@dataclass(frozen=True)
class Odometry:
    poses: np.ndarray  # (K, 3) x, y, yaw as the odometry integrates them
    translation_scale: float  # 1 + s: the run's scale error of the distances
    heading_scale: float  # 1 + r: the run's scale error of the heading changes


def dead_reckoning(poses: np.ndarray, noise: float, rng: np.random.Generator) -> Odometry:
    """Odometry with an error of about `noise` of the distance travelled, from true poses (K, 3).

    The true increments between consecutive poses (translation in the earlier pose's frame,
    heading change) are distorted and integrated again from the first pose:
      - a per-run scale error: every translation increment times (1 + s) and every heading
        increment times (1 + r), with s and r each +noise or -noise (the signs drawn per run);
      - per-step white noise: N(0, (noise * l)^2) on each translation component and
        N(0, (0.01 rad/m * noise * l)^2) on the heading, l the step's length in metres.
    On a straight drive the position error then grows as `noise` times the distance (the scale
    error; the white noise averages out); a turn of angle A adds a heading error of noise * A.
    `noise` 0 returns the true poses."""
    poses = np.asarray(poses, dtype=np.float64)
    if noise < 0:
        raise ValueError(f"the odometry noise must be >= 0, got {noise}")
    if noise == 0 or len(poses) < 2:
        return Odometry(poses.copy(), 1.0, 1.0)
    c, s = np.cos(poses[:-1, 2]), np.sin(poses[:-1, 2])
    delta = np.diff(poses[:, :2], axis=0)
    step = np.stack([c * delta[:, 0] + s * delta[:, 1], -s * delta[:, 0] + c * delta[:, 1]], axis=1)
    turn = np.diff(poses[:, 2])
    turn = np.arctan2(np.sin(turn), np.cos(turn))
    length = np.linalg.norm(step, axis=1)
    scale, turn_scale = 1.0 + noise * rng.choice([-1.0, 1.0], 2)
    step = step * scale + rng.standard_normal(step.shape) * (noise * length)[:, None]
    turn = turn * turn_scale + rng.standard_normal(len(turn)) * 0.01 * noise * length
    yaw = poses[0, 2] + np.concatenate([[0.0], np.cumsum(turn)])
    c, s = np.cos(yaw[:-1]), np.sin(yaw[:-1])
    moves = np.stack([c * step[:, 0] - s * step[:, 1], s * step[:, 0] + c * step[:, 1]], axis=1)
    xy = poses[0, :2] + np.concatenate([[[0.0, 0.0]], np.cumsum(moves, axis=0)])
    return Odometry(np.column_stack([xy, np.arctan2(np.sin(yaw), np.cos(yaw))]), float(scale), float(turn_scale))


def odometry_rng(seed: int) -> np.random.Generator:
    return np.random.default_rng((seed, _ODOMETRY))
