"""Slot geometry and labels of one synthetic scene, after the PS2.0 statistics.

Rows of slots run along a lane through the image centre where the ego car stands; each row lies
on one side of the car with its slots opening away from it. Coordinates are continuous pixels
(pixel i spans [i, i + 1]), so `normalised = pixel / 600` matches DMPR-PS's `(x - 0.5) / 600`.

PS2.0 convention (../shared/ps2_label_stats.md): e = b - a, n = e rotated by -90 degrees in image
coordinates points into the slot; a T points along its separator, an L at a along n, an L at b
along a - b. The junction count per image is drawn from the PS2.0 histogram first and row layouts
are drawn until one shows exactly that many junctions, so the count follows PS2.0 while the rows
stay natural.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from labcl_ros.structures import SHAPE_L, SHAPE_T, SLOT_PARALLEL, SLOT_PERPENDICULAR, SLOT_SLANTED, Junctions

IMAGE_SIZE = 600
# DMPR-PS drops junctions within 5 % of the border; PS2.0 positions span 41..559 px.
LABEL_MIN, LABEL_MAX = 41.0, 559.0
# The black ego-car rectangle (x0, y0, x1, y1) and how far junctions keep from it.
EGO_CAR = (250.0, 175.0, 350.0, 425.0)
EGO_MARGIN = 12.0
# A near-car scene's rows run this far (px) from the lane through the car's centre, from the
# car's side outwards, and its junctions may touch the car: real images show them there (the car
# drives close past the entrances), and the other scenes keep rows 70 px out and EGO_MARGIN clear.
NEAR_CAR_OFFSET = ((EGO_CAR[2] - EGO_CAR[0]) / 2, 70.0)
MIN_JUNCTION_DISTANCE = 40.0

# PS2.0 junctions per image (training split): count -> images.
JUNCTION_COUNT_HISTOGRAM = {1: 2700, 2: 3656, 3: 619, 4: 741, 5: 58, 6: 52, 7: 11, 8: 3, 10: 4}
# Entrance length histograms (px) of PS2.0, clipped inside DMPR-PS's length rules (127..199, 233..400).
# Rows of short slots show more slots per image, so the short bins are drawn at half weight to
# give PS2.0's histogram per slot.
PERPENDICULAR_LENGTH_BINS = ((128.0, 140.0, 78), (140.0, 160.0, 2486), (160.0, 180.0, 764), (180.0, 198.0, 80))
PARALLEL_LENGTH_BINS = ((234.0, 300.0, 84), (300.0, 340.0, 120), (340.0, 360.0, 1417), (360.0, 380.0, 1406),
                        (380.0, 399.0, 235))
# Slanted separators deviate from the entrance normal by this much (degrees): beyond the
# 15 degree slanted threshold and inside DMPR-PS's 24 degree separator tolerance.
SLANT_RANGE_DEG = (16.0, 21.0)
# Separator length (px) per slot kind: 5 m deep perpendicular and slanted slots, 2.2 m parallel.
SEPARATOR_LENGTH = {SLOT_PERPENDICULAR: 300.0, SLOT_PARALLEL: 132.0, SLOT_SLANTED: 300.0}
MAX_LAYOUT_TRIES = 400
# A layout whose image holds k junctions without a slot (with more than one junction) is kept
# with probability UNPAIRED_ACCEPTANCE ** k, which brings the unpaired share to PS2.0's.
UNPAIRED_ACCEPTANCE = 0.3
# Some perpendicular rows paint each separator as a pair of lines this far apart (px), which
# gives PS2.0's few close junction pairs (its closest are 40 px apart).
PAIRED_SEPARATOR_SHARE = 0.15
PAIRED_GAP = (42.0, 60.0)


@dataclass
class Row:
    """One painted row: every junction of it (in or out of view) in entrance order (a before b)."""

    kind: int
    xy: np.ndarray  # (K, 2) pixels
    separator: np.ndarray  # (K, 2) unit vectors along each separator, into the slots
    entrance: np.ndarray  # (2,) unit vector a -> b
    starts_here: bool  # the row begins at its first junction (an L), else the line runs on
    ends_here: bool  # the row ends at its last junction (an L)
    is_slot: np.ndarray  # (K - 1,) bool: junctions i and i + 1 bound a slot (not a paired-line gap)


@dataclass
class Layout:
    """Labelled junctions (pixels) and slots plus the painted rows they come from."""

    xy: np.ndarray  # (N, 2)
    direction: np.ndarray  # (N,) radians, image frame
    shape: np.ndarray  # (N,) SHAPE_T / SHAPE_L
    slots: np.ndarray  # (M, 2) 0-based ordered pairs
    slot_angles: np.ndarray  # (M,) degrees between entrance and a's separator
    slot_kinds: np.ndarray  # (M,)
    rows: list[Row]
    lane_direction: np.ndarray  # (2,) unit vector along the lane (the car's long axis)

    def junctions(self) -> Junctions:
        return Junctions(self.xy[:, 0] / IMAGE_SIZE, self.xy[:, 1] / IMAGE_SIZE, self.direction, self.shape,
                         np.ones(len(self.xy)))


def _from_bins(rng: np.random.Generator, bins: tuple[tuple[float, float, int], ...]) -> float:
    weights = np.array([b[2] for b in bins], dtype=np.float64)
    lo, hi, _ = bins[rng.choice(len(bins), p=weights / weights.sum())]
    return float(rng.uniform(lo, hi))


def _rotate(v: np.ndarray, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.stack([c * v[..., 0] - s * v[..., 1], s * v[..., 0] + c * v[..., 1]], axis=-1)


def _normal(e: np.ndarray) -> np.ndarray:
    """e rotated by -90 degrees in image coordinates (y down): (x, y) -> (y, -x)."""
    return np.stack([e[..., 1], -e[..., 0]], axis=-1)


def _lane_angle(rng: np.random.Generator) -> float:
    """Lane direction in the image: mostly along the vertical, sometimes any way."""
    draw = rng.random()
    if draw < 0.83:
        offset = rng.normal(np.radians(1.5), np.radians(5.0))
    elif draw < 0.86:  # the car crossing a row of slots, as in 20160816-1-1365
        offset = np.pi / 2 + rng.normal(0.0, np.radians(6.0))
    else:
        offset = rng.uniform(-np.pi / 2, np.pi / 2)
    return np.pi / 2 + offset


def _sample_row(rng: np.random.Generator, lane: np.ndarray, side: int, near_car: bool) -> Row:
    kind = int(rng.choice([SLOT_PERPENDICULAR, SLOT_PARALLEL, SLOT_SLANTED], p=[0.40, 0.50, 0.10]))
    bins = PARALLEL_LENGTH_BINS if kind == SLOT_PARALLEL else PERPENDICULAR_LENGTH_BINS
    spacing = _from_bins(rng, bins)
    lateral = _normal(lane)  # lane rotated by -90: the right-hand side for a lane pointing down
    if near_car:
        offset = rng.uniform(*NEAR_CAR_OFFSET)
    else:
        offset = rng.uniform(70.0, 200.0) if kind != SLOT_PARALLEL else rng.uniform(70.0, 170.0)
    centre = np.array([IMAGE_SIZE / 2, IMAGE_SIZE / 2]) + side * offset * lateral
    # The entrance runs along +lane on the right side and -lane on the left, so n points outward.
    entrance = lane * side
    paired = kind == SLOT_PERPENDICULAR and rng.random() < PAIRED_SEPARATOR_SHARE
    count = 24 if paired else 12
    # Painted rows are not perfectly regular, but every gap stays inside DMPR-PS's length rules.
    lo, hi = bins[0][0], bins[-1][1]
    gaps = np.clip(spacing + rng.normal(0.0, 1.5, count - 1), lo, hi)
    is_slot = np.ones(count - 1, bool)
    if paired:  # gap, slot, gap, slot, ...: junction 2i and 2i + 1 are the two lines of a pair
        is_slot[0::2] = False
        gaps[0::2] = rng.uniform(*PAIRED_GAP)
    t = np.concatenate([[0.0], np.cumsum(gaps)])
    t += rng.uniform(0.0, spacing) - t[count // 2]
    start = 0
    stop = count
    starts_here = rng.random() < 0.22
    ends_here = rng.random() < 0.30
    if starts_here:
        start = int(rng.integers(2, count // 2 + 2)) & ~int(paired)  # a paired row starts with a pair
    if ends_here:
        stop = int(rng.integers(count // 2 - 1, count - 1))
        stop += int(paired and (stop - start) % 2 == 1)  # and ends with one
    if stop - start < 2:
        starts_here = ends_here = False
        start, stop = 0, count
    xy = centre + t[start:stop, None] * entrance
    normal = _normal(entrance)
    if kind == SLOT_SLANTED:
        slant = np.radians(rng.uniform(*SLANT_RANGE_DEG)) * rng.choice([-1.0, 1.0])
        separator = np.repeat(_rotate(normal, slant)[None], len(xy), axis=0)
    else:
        separator = np.repeat(normal[None], len(xy), axis=0)
    return Row(kind, xy, separator, entrance, starts_here, ends_here, is_slot[start:stop - 1])


def _visible(xy: np.ndarray) -> np.ndarray:
    """Junctions inside the label window (the rest are painted, not labelled)."""
    return np.all((xy >= LABEL_MIN) & (xy <= LABEL_MAX), axis=-1)


def _in_ego_zone(xy: np.ndarray, margin: float) -> np.ndarray:
    x0, y0, x1, y1 = EGO_CAR
    return ((xy[:, 0] > x0 - margin) & (xy[:, 0] < x1 + margin)
            & (xy[:, 1] > y0 - margin) & (xy[:, 1] < y1 + margin))


def _labels(rows: list[Row]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    xy, direction, shape, slots, angles, kinds = [], [], [], [], [], []
    offset = 0
    for row in rows:
        visible = _visible(row.xy)
        k = len(row.xy)
        is_l = np.zeros(k, bool)
        is_l[0] = row.starts_here
        is_l[-1] = row.ends_here
        sep_angle = np.arctan2(row.separator[:, 1], row.separator[:, 0])
        back = np.arctan2(-row.entrance[1], -row.entrance[0])
        # An L at a points along n (its separator), an L at b back along the entrance.
        row_direction = np.where(is_l & (np.arange(k) == k - 1), back, sep_angle)
        index = np.full(k, -1)
        index[visible] = offset + np.arange(visible.sum())
        offset += int(visible.sum())
        xy.append(row.xy[visible])
        direction.append(row_direction[visible])
        shape.append(np.where(is_l, SHAPE_L, SHAPE_T)[visible])
        pair = np.stack([index[:-1], index[1:]], axis=1)
        labelled = np.all(pair >= 0, axis=1) & row.is_slot
        slots.append(pair[labelled])
        entrance_angle = np.arctan2(row.entrance[1], row.entrance[0])
        slot_angle = np.degrees(np.abs((sep_angle[:-1] - entrance_angle + np.pi) % (2 * np.pi) - np.pi))
        if row.kind != SLOT_SLANTED:  # exactly 90, as PS2.0 writes it, not 90 less a rounding error
            slot_angle = np.full(len(slot_angle), 90.0)
        angles.append(slot_angle[labelled])
        kinds.append(np.full(int(labelled.sum()), row.kind))
    return (np.concatenate(xy).reshape(-1, 2), np.concatenate(direction), np.concatenate(shape).astype(np.int64),
            np.concatenate(slots).reshape(-1, 2).astype(np.int64), np.concatenate(angles), np.concatenate(kinds))


def _acceptable(rows: list[Row], xy: np.ndarray, ego_margin: float) -> bool:
    painted = np.concatenate([row.xy for row in rows])
    in_view = np.all((painted > -20) & (painted < IMAGE_SIZE + 20), axis=1)
    if np.any(_in_ego_zone(painted[in_view], ego_margin)):
        return False
    if len(xy) > 1:
        d = np.linalg.norm(xy[:, None] - xy[None], axis=-1)
        d[np.diag_indices(len(xy))] = np.inf
        if d.min() < MIN_JUNCTION_DISTANCE:
            return False
    return True


def sample_layout(rng: np.random.Generator, near_car: float = 0.0) -> Layout:
    """A random layout with PS2.0's junction count distribution (the closest found when no
    layout in MAX_LAYOUT_TRIES has the drawn count, which practically never happens); with
    probability `near_car` a near-car layout (NEAR_CAR_OFFSET). At 0 no draw is made for it, so a
    seed gives the scenes it gave before the option."""
    if not 0.0 <= near_car <= 1.0:
        raise ValueError(f"near_car must be in [0, 1], got {near_car}")
    near = near_car > 0 and rng.random() < near_car
    margin = 0.0 if near else EGO_MARGIN
    counts = np.array(list(JUNCTION_COUNT_HISTOGRAM))
    weights = np.array(list(JUNCTION_COUNT_HISTOGRAM.values()), dtype=np.float64)
    target = int(rng.choice(counts, p=weights / weights.sum()))
    best = None
    for _ in range(MAX_LAYOUT_TRIES):
        lane_angle = _lane_angle(rng)
        lane = np.array([np.cos(lane_angle), np.sin(lane_angle)])
        sides = [int(rng.choice([-1, 1]))] if rng.random() < 0.5 else [-1, 1]
        rows = [_sample_row(rng, lane, side, near) for side in sides]
        labels = _labels(rows)
        if not _acceptable(rows, labels[0], margin) or len(labels[0]) == 0:
            continue
        layout = Layout(*labels, rows=rows, lane_direction=lane)
        # PS2.0 images with several junctions seldom hold one without a partner (about 5 %).
        unpaired = len(layout.xy) - len(np.unique(layout.slots))
        if len(layout.xy) == target and rng.random() < UNPAIRED_ACCEPTANCE ** (unpaired if target > 1 else 0):
            return layout
        if best is None or abs(len(best.xy) - target) > abs(len(layout.xy) - target):
            best = layout
    if best is None:
        raise RuntimeError("no acceptable slot layout found")
    return best
