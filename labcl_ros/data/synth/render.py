"""Appearance of a synthetic around-view mosaic: ground, paint, parked cars, light, camera.

The scene is painted as ground albedo (textures, painted lines, distractor markings, parked cars),
lit (shade of buildings and cars, day or night with street-light pools, wet reflections), and
then passed through what the around-view monitor does to it: smear along rays away from the car,
four camera regions with their own exposure meeting at seams from the car's corners, the black
ego-car rectangle, blur and sensor noise. Everything is vectorised numpy and cv2 on 600 x 600
float32 images; random fields are drawn at low resolution and upscaled, fine grain is cut from a
fixed noise bank, so one scene takes a few tens of milliseconds on one core.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from labcl_ros.data.synth.layout import EGO_CAR, IMAGE_SIZE, SEPARATOR_LENGTH, Layout, sample_layout
from labcl_ros.structures import SLOT_PARALLEL, Junctions

SIZE = IMAGE_SIZE
CENTRE = np.array([SIZE / 2, SIZE / 2])
# cv2 draws on integer pixel centres; 4 fractional bits keep sub-pixel line positions.
SHIFT = 4
SCALE = 1 << SHIFT
# Smooth random fields are drawn at this resolution and upscaled.
FIELD_SIZE = 200
GROUNDS = ("asphalt", "concrete", "epoxy", "tiles", "brick")
GROUND_WEIGHTS = (0.32, 0.35, 0.15, 0.10, 0.08)
INDOOR_GROUNDS = ("concrete", "epoxy")
BORDERS = ("grass", "tiles", "brick", "kerb")


@dataclass
class Scene:
    image: np.ndarray  # (600, 600, 3) BGR uint8
    junctions: Junctions  # normalised coordinates
    slots: np.ndarray  # (M, 2) int, 0-based ordered pairs (a, b)
    slot_angles: np.ndarray  # (M,) degrees between the entrance and a's separator


def _camera_regions() -> np.ndarray:
    """(600, 600) int: 0 front, 1 right, 2 back, 3 left, split by seams that leave the car's
    corners steeply, as in PS2.0's mosaics (the front and back views are narrow)."""
    x0, y0, x1, y1 = EGO_CAR
    yy, xx = np.mgrid[0:SIZE, 0:SIZE].astype(np.float32) + 0.5
    slope = 0.48  # horizontal run of a seam per pixel of height
    front = (yy < y0) & (xx > x0 - slope * (y0 - yy)) & (xx < x1 + slope * (y0 - yy))
    back = (yy > y1) & (xx > x0 - slope * (yy - y1)) & (xx < x1 + slope * (yy - y1))
    right = ~front & ~back & (xx > (x0 + x1) / 2)
    return np.select([front, right, back], [0, 1, 2], 3).astype(np.int64)


REGIONS = _camera_regions()
YY, XX = np.mgrid[0:SIZE, 0:SIZE].astype(np.float32) + 0.5
# Fine grain is cut from this fixed bank at a random offset: cheaper than fresh normals.
NOISE_BANK = np.random.default_rng(20160725).standard_normal((SIZE * 2, SIZE * 2)).astype(np.float32)


def _grain(rng: np.random.Generator, channels: int = 1) -> np.ndarray:
    """(600, 600, channels) unit white noise: views into the bank at random offsets."""
    tiles = []
    for _ in range(channels):
        r, c = rng.integers(0, SIZE, 2)
        tile = NOISE_BANK[r:r + SIZE, c:c + SIZE]
        tiles.append(tile.T if rng.random() < 0.5 else tile)
    return tiles[0][..., None] if channels == 1 else np.stack(tiles, axis=-1)


def _low_res(rng: np.random.Generator, cells: int, channels: int) -> np.ndarray:
    grid = rng.standard_normal((cells, cells, channels)).astype(np.float32)
    return cv2.resize(grid, (FIELD_SIZE, FIELD_SIZE), interpolation=cv2.INTER_CUBIC).reshape(
        FIELD_SIZE, FIELD_SIZE, channels)


def _upscale(field: np.ndarray) -> np.ndarray:
    channels = field.shape[-1]
    return cv2.resize(field, (SIZE, SIZE), interpolation=cv2.INTER_LINEAR).reshape(SIZE, SIZE, channels)


def _smooth(rng: np.random.Generator, cells: int, channels: int = 1) -> np.ndarray:
    """(600, 600, channels) smooth noise of about unit spread from a cells x cells grid, built at
    low resolution (cells well below FIELD_SIZE) and upscaled once."""
    return _upscale(_low_res(rng, cells, channels))


def _fractal_low(rng: np.random.Generator, octaves: tuple[int, ...]) -> np.ndarray:
    """(FIELD_SIZE, FIELD_SIZE, 1) sum of smooth octaves, about unit spread."""
    total = np.zeros((FIELD_SIZE, FIELD_SIZE, 1), np.float32)
    amplitude = 1.0
    for cells in octaves:
        total += amplitude * _low_res(rng, cells, 1)
        amplitude *= 0.6
    return total * 0.6


def _fractal(rng: np.random.Generator, octaves: tuple[int, ...]) -> np.ndarray:
    return _upscale(_fractal_low(rng, octaves))


def _pixels(points: np.ndarray) -> np.ndarray:
    """Continuous pixel coordinates to cv2's shifted integer points."""
    return np.round((np.asarray(points) - 0.5) * SCALE).astype(np.int32)


def _cells(kind: str, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Mortar joints (bool) and a per-cell tone in [0, 1) for tiled grounds."""
    pitch = rng.uniform(24, 70) if kind == "tiles" else rng.uniform(12, 18)
    angle = rng.uniform(0, np.pi) if rng.random() < 0.5 else rng.choice([0.0, np.pi / 2]) + rng.normal(0, 0.05)
    # Python floats keep the float32 grids float32 (a numpy float64 scalar would promote them).
    cos, sin = float(np.cos(angle)) / pitch, float(np.sin(angle)) / pitch
    stretch = 0.5 if kind == "brick" else 1.0
    u = XX * cos + YY * sin
    v = (YY * cos - XX * sin) * stretch
    if kind == "brick":
        u = u + 0.5 * (np.floor(v) % 2)
    width = 0.04 if kind == "tiles" else 0.09
    du, dv = np.abs(u - np.round(u)), np.abs(v - np.round(v))
    joints = (du < width) | (dv < width * (0.5 if kind == "brick" else 1.0))
    table = rng.random((64, 64)).astype(np.float32)  # one tone per cell, repeating every 64 cells
    cell_u = np.floor(u).astype(np.int32) & 63
    cell_v = np.floor(v).astype(np.int32) & 63
    return joints, table[cell_u, cell_v]


GROUND_COLORS = {  # BGR albedo choices per ground
    "asphalt": ((0.30, 0.31, 0.33), (0.27, 0.28, 0.30), (0.31, 0.32, 0.32)),
    "concrete": ((0.58, 0.62, 0.64), (0.55, 0.61, 0.67), (0.62, 0.64, 0.64), (0.50, 0.52, 0.53)),
    "epoxy": ((0.44, 0.52, 0.42), (0.55, 0.55, 0.52), (0.50, 0.47, 0.44), (0.38, 0.46, 0.54)),
    "tiles": ((0.50, 0.52, 0.55), (0.46, 0.49, 0.53)),
    "brick": ((0.30, 0.36, 0.52), (0.45, 0.47, 0.50), (0.35, 0.42, 0.50)),
    "grass": ((0.20, 0.42, 0.33), (0.22, 0.40, 0.40)),
    "kerb": ((0.55, 0.57, 0.58), (0.45, 0.47, 0.48)),
}
GROUND_GRAIN = {"asphalt": 0.20, "concrete": 0.07, "epoxy": 0.025, "tiles": 0.06, "brick": 0.08, "grass": 0.30,
                "kerb": 0.06}


def _ground(rng: np.random.Generator, kind: str) -> np.ndarray:
    """A float32 BGR albedo in about [0, 1]: a colour times one tone field (cheap: single channel)."""
    palette = GROUND_COLORS[kind]
    color = np.array(palette[int(rng.integers(len(palette)))]) * rng.uniform(0.75, 1.25)
    color = (color + rng.normal(0, 0.015, 3)).astype(np.float32)
    low = 1.0 + 0.22 * _fractal_low(rng, (3, 8, 24))
    if rng.random() < 0.6:  # oil stains, tyre marks and repaired patches
        patch = np.clip((_fractal_low(rng, (5, 14, 40)) - rng.uniform(0.6, 1.2)) * 3.0, 0, 1)
        low *= 1.0 - rng.uniform(0.05, 0.2) * patch
    tone = _upscale(low)[..., 0]
    tone += np.float32(GROUND_GRAIN[kind]) * _grain(rng)[..., 0]
    if kind in ("tiles", "brick"):
        joints, cell_tone = _cells(kind, rng)
        tone *= 0.9 + 0.2 * cell_tone
        tone[joints] *= rng.uniform(0.6, 0.85)
    if kind in ("concrete", "asphalt") and rng.random() < 0.5:
        _slab_joints(tone, rng)
    albedo = tone[..., None] * color
    if kind == "grass":
        albedo *= 1.0 + 0.2 * _grain(rng, 3)
    return albedo


def _slab_joints(tone: np.ndarray, rng: np.random.Generator) -> None:
    """Thin dark joints between concrete slabs (or asphalt repairs), a few metres apart."""
    pitch = rng.uniform(150, 360)
    angle = rng.choice([0.0, np.pi / 2]) + rng.normal(0, 0.04)
    direction = np.array([np.cos(angle), np.sin(angle)])
    across = np.array([-direction[1], direction[0]])
    mask = np.zeros((SIZE, SIZE), np.uint8)
    for offset in np.arange(-2, 3) * pitch + rng.uniform(0, pitch):
        _line(mask, CENTRE + direction * offset - across * 900, CENTRE + direction * offset + across * 900,
              int(rng.integers(1, 3)))
    tone *= 1.0 - rng.uniform(0.2, 0.45) * mask.astype(np.float32) / 255.0


def _line(mask: np.ndarray, p: np.ndarray, q: np.ndarray, thickness: int) -> None:
    a, b = _pixels(p), _pixels(q)
    cv2.line(mask, (int(a[0]), int(a[1])), (int(b[0]), int(b[1])), 255, thickness, cv2.LINE_AA, SHIFT)


def _slot_markings(mask: np.ndarray, layout: Layout, rng: np.random.Generator, width: float) -> None:
    """Entrance lines and separators: each junction is where a separator meets its entrance line."""
    thickness = max(2, int(round(width)))
    for row in layout.rows:
        half = row.entrance * thickness / 2
        start = row.xy[0] - half if row.starts_here else row.xy[0] - row.entrance * 1000.0
        end = row.xy[-1] + half if row.ends_here else row.xy[-1] + row.entrance * 1000.0
        _line(mask, start, end, thickness)
        depth = SEPARATOR_LENGTH[row.kind] * rng.uniform(0.9, 1.05)
        for p, sep in zip(row.xy, row.separator):
            _line(mask, p, p + sep * depth, thickness)
        if row.kind != SLOT_PARALLEL and rng.random() < 0.3:  # the line closing the slots' far end
            back = row.xy + row.separator * depth
            _line(mask, back[0] - row.entrance * 1000.0, back[-1] + row.entrance * 1000.0, thickness)


def _painted_junctions(layout: Layout) -> np.ndarray:
    """Every painted junction (labelled or not), for distractors to keep their distance from."""
    return np.concatenate([row.xy for row in layout.rows])


def _painted_segments(layout: Layout) -> np.ndarray:
    """(S, 2, 2) every entrance line and separator as a segment."""
    segments = []
    for row in layout.rows:
        segments.append([row.xy[0] - row.entrance * 1000.0, row.xy[-1] + row.entrance * 1000.0])
        depth = SEPARATOR_LENGTH[row.kind]
        segments.extend([p, p + sep * depth] for p, sep in zip(row.xy, row.separator))
    return np.asarray(segments, dtype=np.float64).reshape(-1, 2, 2)


def _clear_of_lines(segments: np.ndarray, centre: np.ndarray, radius: float) -> bool:
    """No painted segment comes within `radius` of `centre`."""
    start, end = segments[:, 0], segments[:, 1]
    along = end - start
    t = np.clip(np.sum((centre - start) * along, axis=1) / np.maximum(np.sum(along**2, axis=1), 1e-9), 0, 1)
    distance = np.linalg.norm(start + t[:, None] * along - centre, axis=1)
    return bool(distance.min() > radius)


def _far_from(points: np.ndarray, centre: np.ndarray, radius: float) -> bool:
    return bool(len(points) == 0 or np.min(np.linalg.norm(points - centre, axis=1)) > radius)


def _text(mask: np.ndarray, text: str, centre: np.ndarray, angle: float, height: float) -> None:
    """Painted characters, rotated with the slot (cv2 text on a small canvas, then warped)."""
    font = cv2.FONT_HERSHEY_SIMPLEX
    scale = height / 22.0
    thickness = max(2, int(round(height / 7)))
    (w, h), base = cv2.getTextSize(text, font, scale, thickness)
    canvas = np.zeros((h + base + 8, w + 8), np.uint8)
    cv2.putText(canvas, text, (4, h + 4), font, scale, 255, thickness, cv2.LINE_AA)
    rotation = cv2.getRotationMatrix2D((canvas.shape[1] / 2, canvas.shape[0] / 2), -np.degrees(angle), 1.0)
    rotation[:, 2] += centre - 0.5 - np.array([canvas.shape[1] / 2, canvas.shape[0] / 2])
    warped = cv2.warpAffine(canvas, rotation, (SIZE, SIZE))
    np.maximum(mask, warped, out=mask)


def _arrow(mask: np.ndarray, centre: np.ndarray, direction: np.ndarray, length: float, width: float) -> None:
    side = np.array([direction[1], -direction[0]])
    tail, head = centre - direction * length / 2, centre + direction * length / 2
    neck = head - direction * length * 0.3
    shaft = np.array([tail + side * width / 2, neck + side * width / 2, neck - side * width / 2,
                      tail - side * width / 2])
    tip = np.array([neck + side * width * 1.4, head, neck - side * width * 1.4])
    cv2.fillPoly(mask, [_pixels(shaft), _pixels(tip)], 255, cv2.LINE_AA, SHIFT)


def _distractors(mask: np.ndarray, layout: Layout, rng: np.random.Generator, width: float) -> None:
    """Slot numbers, lane arrows and painted boxes, clear of every junction and line."""
    junctions = _painted_junctions(layout)
    lane = layout.lane_direction
    angle = np.arctan2(lane[1], lane[0])
    for row in layout.rows:
        if rng.random() < 0.45:
            prefix = "ABCDEF"[int(rng.integers(6))] if rng.random() < 0.6 else ""
            start = int(rng.integers(1, 300))
            height = rng.uniform(16, 30)
            inward = rng.choice([-1.0, 1.0]) * rng.uniform(25, 40)
            text_angle = np.arctan2(row.entrance[1], row.entrance[0]) + (np.pi if rng.random() < 0.5 else 0.0)
            for i, (p, q) in enumerate(zip(row.xy[:-1][row.is_slot], row.xy[1:][row.is_slot])):
                normal = np.array([row.entrance[1], -row.entrance[0]])
                centre = (p + q) / 2 + normal * inward
                if _far_from(junctions, centre, 45.0):
                    _text(mask, f"{prefix}{start + i:03d}", centre, text_angle, height)
    if rng.random() < 0.35:
        centre = CENTRE + lane * rng.choice([-1.0, 1.0]) * rng.uniform(205, 250)
        if _far_from(junctions, centre, 80.0):
            _arrow(mask, centre, lane * rng.choice([-1.0, 1.0]), rng.uniform(80, 120), rng.uniform(10, 18))
    if rng.random() < 0.2:  # a painted diamond or box (bus stop, no-parking or drain markings)
        centre = rng.uniform(60, 540, 2)
        r = rng.uniform(60, 100)
        if _clear_of_lines(_painted_segments(layout), centre, r * 1.5 + 15) and not _inside_ego(centre, r * 1.5):
            turn = angle + (np.pi / 4 if rng.random() < 0.5 else 0.0)
            corners = centre + r * np.stack([np.cos(turn + np.arange(4) * np.pi / 2),
                                             np.sin(turn + np.arange(4) * np.pi / 2)], axis=1)
            cv2.polylines(mask, [_pixels(corners)], True, 255, max(2, int(width * 0.8)), cv2.LINE_AA, SHIFT)


def _inside_ego(point: np.ndarray, margin: float) -> bool:
    x0, y0, x1, y1 = EGO_CAR
    return bool(x0 - margin < point[0] < x1 + margin and y0 - margin < point[1] < y1 + margin)


def _paint(albedo: np.ndarray, layout: Layout, rng: np.random.Generator) -> np.ndarray:
    """Slot lines and distractor markings, worn; the markings often in another colour (PS2.0's
    slot numbers are often yellow beside white lines)."""
    width = rng.uniform(6.0, 12.0)
    lines = np.zeros((SIZE, SIZE), np.uint8)
    marks = np.zeros((SIZE, SIZE), np.uint8)
    _slot_markings(lines, layout, rng, width)
    _distractors(marks, layout, rng, width)
    sigma = rng.uniform(0.6, 1.2)
    # Wear: paint thins in patches and scratches but never vanishes entirely.
    wear = np.clip(rng.uniform(0.85, 1.3) + 0.55 * _fractal(rng, (6, 20, 70))[..., 0], 0.35, 1.0)
    wear *= np.clip(1.0 + 0.35 * _grain(rng)[..., 0] * rng.uniform(0.2, 1.0), 0, 1)
    wear *= rng.uniform(0.75, 1.0)
    line_color = _paint_color(rng)
    mark_color = line_color if rng.random() < 0.6 else _paint_color(rng)
    for mask, color in ((lines, line_color), (marks, mark_color)):
        if not mask.any():
            continue
        alpha = (cv2.GaussianBlur(mask, (0, 0), sigma).astype(np.float32) * (wear / 255.0))[..., None]
        albedo = albedo + alpha * (color - albedo)
    return albedo


def _paint_color(rng: np.random.Generator) -> np.ndarray:
    if rng.random() < 0.78:
        return (np.array([0.90, 0.92, 0.93]) * rng.uniform(0.85, 1.05)).astype(np.float32)
    return (np.array([0.10, 0.70, 0.88]) * rng.uniform(0.8, 1.05)).astype(np.float32)


def _beyond(origin: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """Signed distance (px) of every pixel from the line through `origin` across `normal`,
    positive on the side `normal` points to."""
    return XX * float(normal[0]) + YY * float(normal[1]) - float(origin @ normal)


def _zone(albedo: np.ndarray, beyond: np.ndarray, other: np.ndarray, kerb_width: float,
          kerb_tone: float) -> np.ndarray:
    """`other` where `beyond` > 0, with a kerb band of `kerb_width` px along the edge."""
    albedo = np.where((beyond > 0)[..., None], other, albedo)
    if kerb_width > 0:
        albedo[(beyond > 0) & (beyond < kerb_width)] = kerb_tone
    return albedo


def _borders(albedo: np.ndarray, layout: Layout, rng: np.random.Generator, indoor: bool) -> np.ndarray:
    """Ground zones: behind parallel slots a kerb and the pavement or verge (a wall indoors);
    sometimes perpendicular slots paved apart from the lane; a verge on a side without slots."""
    for row in layout.rows:
        normal = np.array([row.entrance[1], -row.entrance[0]])
        if row.kind == SLOT_PARALLEL and rng.random() < 0.7:
            depth = SEPARATOR_LENGTH[row.kind] + rng.uniform(2, 30)
            kind = "kerb" if indoor else BORDERS[int(rng.integers(len(BORDERS)))]
            other = _ground(rng, kind) * (0.5 if indoor else 1.0)
            albedo = _zone(albedo, _beyond(row.xy[0] + normal * depth, normal), other, rng.uniform(10, 22),
                           rng.uniform(0.55, 0.8))
        elif row.kind != SLOT_PARALLEL and not indoor and rng.random() < 0.3:
            # The slots start a little beyond the painted entrance line.
            other = _ground(rng, ("tiles", "brick", "concrete")[int(rng.integers(3))])
            albedo = _zone(albedo, _beyond(row.xy[0] + normal * rng.uniform(8, 20), normal), other, 0.0, 0.0)
    if len(layout.rows) == 1 and not indoor and rng.random() < 0.5:
        row = layout.rows[0]
        away = -np.array([row.entrance[1], -row.entrance[0]])  # the side opposite the slots
        origin = CENTRE + away * rng.uniform(110, 240)
        other = _ground(rng, BORDERS[int(rng.integers(len(BORDERS)))])
        albedo = _zone(albedo, _beyond(origin, away), other, rng.uniform(8, 20), rng.uniform(0.5, 0.8))
    return albedo


CAR_COLORS = ((0.85, 0.86, 0.88), (0.08, 0.08, 0.09), (0.45, 0.46, 0.48), (0.15, 0.15, 0.55), (0.55, 0.25, 0.10),
              (0.70, 0.70, 0.72), (0.25, 0.50, 0.25), (0.20, 0.30, 0.45), (0.20, 0.65, 0.85))


def _stretched(footprint: np.ndarray, stretch: float) -> np.ndarray:
    """The around-view projection lays anything tall far out along the rays from the cameras:
    the hull of a footprint and its copy pushed outward (cv2 shifted points)."""
    return cv2.convexHull(_pixels(np.concatenate([footprint, CENTRE + (footprint - CENTRE) * stretch])))


def _hides_a_junction(hull: np.ndarray, labelled: np.ndarray, margin: float = 14.0) -> bool:
    contour = hull.astype(np.float32) / SCALE
    return any(cv2.pointPolygonTest(contour, (float(x), float(y)), True) > -margin for x, y in labelled)


def _parked_cars(albedo: np.ndarray, shade: np.ndarray, layout: Layout, rng: np.random.Generator,
                 sun: np.ndarray) -> None:
    """Cars in some slots, each its footprint stretched radially into a large blob; a car that
    would hide a labelled junction stays away."""
    labelled = layout.xy - 0.5
    occupancy = rng.uniform(0.1, 0.6)
    for row in layout.rows:
        normal = np.array([row.entrance[1], -row.entrance[0]])
        slot = row.is_slot
        for p, q, sep in zip(row.xy[:-1][slot], row.xy[1:][slot], row.separator[:-1][slot]):
            if rng.random() > occupancy or np.linalg.norm((p + q) / 2 - CENTRE) > 520:
                continue
            entrance_length = np.linalg.norm(q - p)
            if row.kind == SLOT_PARALLEL:
                length, width, axis = entrance_length * rng.uniform(0.6, 0.8), rng.uniform(100, 115), row.entrance
                centre = (p + q) / 2 + normal * (width / 2 + rng.uniform(10, 25))
            else:
                length, width, axis = rng.uniform(250, 290), min(rng.uniform(100, 115), entrance_length * 0.75), sep
                centre = (p + q) / 2 + sep * (length / 2 + rng.uniform(12, 35))
            side = np.array([axis[1], -axis[0]])
            footprint = centre + np.array([[0.5, 0.5], [0.5, -0.5], [-0.5, -0.5], [-0.5, 0.5]]) @ np.stack(
                [axis * length, side * width])
            hull = _stretched(footprint, rng.uniform(1.5, 2.8))
            if _hides_a_junction(hull, labelled):
                continue
            _car_shadow(shade, footprint, sun)
            _draw_car(albedo, hull, footprint, rng)


def _pillars(albedo: np.ndarray, layout: Layout, rng: np.random.Generator) -> None:
    """Indoor columns at the far corners of some slots, stretched like everything tall."""
    labelled = layout.xy - 0.5
    tone = rng.uniform(0.45, 0.8)
    for row in layout.rows:
        depth = SEPARATOR_LENGTH[row.kind] + rng.uniform(10, 40)
        for p, sep in zip(row.xy, row.separator):
            if rng.random() > 0.35:
                continue
            half = rng.uniform(25, 40)
            corner = p + sep * (depth + half)
            footprint = corner + half * np.array([[1, 1], [1, -1], [-1, -1], [-1, 1]], np.float64)
            hull = _stretched(footprint, rng.uniform(1.8, 3.0))
            if np.linalg.norm(corner - CENTRE) > 480 or _hides_a_junction(hull, labelled):
                continue
            mask = np.zeros((SIZE, SIZE), np.uint8)
            cv2.fillConvexPoly(mask, hull, 255, cv2.LINE_AA, SHIFT)
            alpha = cv2.GaussianBlur(mask, (0, 0), 1.2).astype(np.float32)[..., None] / 255.0
            # Painted columns often have a darker (yellow and black) foot.
            foot = np.float32(tone * 0.5) if rng.random() < 0.5 else np.float32(tone)
            color = np.where((np.hypot(XX - float(corner[0]), YY - float(corner[1])) < half * 1.6)[..., None],
                             foot, np.float32(tone))
            albedo += alpha * (color - albedo)


def _car_shadow(shade: np.ndarray, footprint: np.ndarray, sun: np.ndarray) -> None:
    """The footprint pushed along the sun direction, soft; darkest under the car."""
    mask = np.zeros((SIZE // 2, SIZE // 2), np.uint8)
    cast = footprint + sun * 40 + (footprint - footprint.mean(0)) * 0.1
    cv2.fillConvexPoly(mask, _pixels(cast / 2), 160, cv2.LINE_AA, SHIFT)
    cv2.fillConvexPoly(mask, _pixels(footprint / 2), 255, cv2.LINE_AA, SHIFT)
    soft = cv2.resize(cv2.blur(mask, (13, 13)), (SIZE, SIZE)).astype(np.float32) / 255.0
    shade *= 1.0 - 0.55 * soft


def _draw_car(albedo: np.ndarray, hull: np.ndarray, footprint: np.ndarray, rng: np.random.Generator) -> None:
    """Body paint with reflections, the dark window band further out, wheels at the footprint
    corners drawn long along the rays; soft edges."""
    x, y, w, h = cv2.boundingRect((hull // SCALE).astype(np.int32))
    x0, y0 = max(0, x - 3), max(0, y - 3)
    x1, y1 = min(SIZE, x + w + 4), min(SIZE, y + h + 4)
    if x1 - x0 < 4 or y1 - y0 < 4:
        return
    offset = np.array([x0, y0])
    mask = np.zeros((y1 - y0, x1 - x0), np.uint8)
    cv2.fillConvexPoly(mask, hull - offset * SCALE, 255, cv2.LINE_AA, SHIFT)
    alpha = cv2.GaussianBlur(mask, (0, 0), 1.5).astype(np.float32)[..., None] / 255.0
    color = np.array(CAR_COLORS[int(rng.integers(len(CAR_COLORS)))], np.float32) * rng.uniform(0.75, 1.1)
    yy, xx = YY[y0:y1, x0:x1], XX[y0:y1, x0:x1]
    r = np.hypot(xx - float(CENTRE[0]), yy - float(CENTRE[1]))
    r_near = np.min(np.linalg.norm(footprint - CENTRE, axis=1))
    t = (r - r_near) / max(1.0, 0.5 * (w + h))  # 0 at the car's nearest point, growing outward
    window = (t > rng.uniform(0.3, 0.45)) & (t < rng.uniform(0.6, 0.8))
    gloss = cv2.resize(rng.standard_normal((5, 5)).astype(np.float32), (x1 - x0, y1 - y0),
                       interpolation=cv2.INTER_CUBIC)
    paint = color * (0.85 + 0.25 * gloss + 0.15 * np.clip(1.0 - t, 0, 1))[..., None]
    glass = np.float32(0.1) + 0.15 * color * (1 + gloss[..., None])
    body = np.where(window[..., None], glass, paint)
    body *= np.clip(0.35 + 2.5 * t, 0.35, 1.0)[..., None]  # the sill and underbody are dark
    nearest = footprint[np.argsort(np.linalg.norm(footprint - CENTRE, axis=1))[:2]]
    for corner in nearest:  # the far wheels are hidden under the projected body
        c = corner - offset
        angle = np.degrees(np.arctan2(corner[1] - CENTRE[1], corner[0] - CENTRE[0]))
        radius = rng.uniform(8, 12)
        cv2.ellipse(body, (int(c[0]), int(c[1])), (int(radius * 2.0), int(radius)), angle, 0, 360,
                    (0.04, 0.04, 0.04), -1, cv2.LINE_AA)
    region = albedo[y0:y1, x0:x1]
    region[:] = region * (1 - alpha) + alpha * np.clip(body, 0, 1)


def _building_shadow(shade: np.ndarray, rng: np.random.Generator) -> None:
    """A soft shadow of a building or tree over a part of the image."""
    points = rng.uniform(-100, 700, (int(rng.integers(3, 6)), 2))
    mask = np.zeros((SIZE // 4, SIZE // 4), np.uint8)
    cv2.fillConvexPoly(mask, cv2.convexHull(_pixels(points / 4)), 255, cv2.LINE_AA, SHIFT)
    soft = cv2.resize(cv2.blur(mask, (9, 9)), (SIZE, SIZE)).astype(np.float32) / 255.0
    shade *= 1.0 - rng.uniform(0.3, 0.55) * soft


def _light_pools(rng: np.random.Generator, count: int, warm: bool) -> np.ndarray:
    """Additive light of street or ceiling lamps: soft round pools, (600, 600, 3)."""
    light = np.zeros((SIZE // 4, SIZE // 4, 3), np.float32)
    yy, xx = np.mgrid[0:SIZE // 4, 0:SIZE // 4].astype(np.float32)
    for _ in range(count):
        cx, cy = rng.uniform(-20, SIZE // 4 + 20, 2)
        radius = rng.uniform(25, 70)
        tone = np.array([0.55, 0.8, 1.0] if warm else [1.0, 0.97, 0.92], np.float32) * rng.uniform(0.6, 1.3)
        light += tone * np.exp(-((xx - cx) ** 2 + (yy - cy) ** 2) / (2 * radius**2))[..., None]
    return cv2.resize(light, (SIZE, SIZE), interpolation=cv2.INTER_LINEAR)


def _wet(image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Rain: darker, glossier ground, puddles mirroring a grey sky, lights streaking along rays."""
    image = image * rng.uniform(0.7, 0.9)
    puddles = np.clip((_fractal(rng, (4, 10, 30)) - rng.uniform(0.2, 0.8)) * 2.0, 0, 1)
    sky = np.array([0.55, 0.52, 0.48], np.float32) * rng.uniform(0.6, 1.1) * (1 + 0.2 * _smooth(rng, 5))
    image = image * (1 - 0.4 * puddles) + 0.4 * puddles * sky * (0.5 + 0.5 * image)
    streaks = np.zeros((SIZE // 4, SIZE // 4), np.uint8)  # soft anyway: drawn at quarter size
    for _ in range(int(rng.integers(1, 5))):
        angle = rng.uniform(0, 2 * np.pi)
        r0 = rng.uniform(150, 250)
        direction = np.array([np.cos(angle), np.sin(angle)])
        p, q = CENTRE + direction * r0, CENTRE + direction * (r0 + rng.uniform(150, 400))
        _line(streaks, p / 4, q / 4, max(1, int(rng.uniform(3, 10))))
    glow = cv2.resize(cv2.GaussianBlur(streaks, (0, 0), 3), (SIZE, SIZE)).astype(np.float32) / 255.0
    return image + rng.uniform(0.08, 0.25) * glow[..., None]


def _camera_rays() -> tuple[np.ndarray, np.ndarray]:
    """Per pixel, the vector from the camera whose region it lies in, times its length / 300:
    the fisheye's far field stretches with the square of the distance from the lens."""
    x0, y0, x1, y1 = EGO_CAR
    cameras = np.array([[(x0 + x1) / 2, y0], [x1, (y0 + y1) / 2], [(x0 + x1) / 2, y1], [x0, (y0 + y1) / 2]],
                       np.float32)
    dx = XX - cameras[REGIONS, 0]
    dy = YY - cameras[REGIONS, 1]
    length = np.hypot(dx, dy) / 300.0
    return dx * length, dy * length


RAY_X, RAY_Y = _camera_rays()


def _ground_warp(k: float = 1.0 / 1000.0) -> tuple[np.ndarray, np.ndarray]:
    """Sample positions that pull every pixel towards its camera by r -> r / (1 + k r): the
    texture appears magnified (1 + k r) across and (1 + k r)^2 along the rays."""
    ray_length = np.hypot(RAY_X, RAY_Y)  # |d|^2 / 300
    distance = np.sqrt(ray_length * 300.0)
    scale = 1.0 / (1.0 + k * distance)
    unit = 1.0 / np.maximum(distance, 1e-3)
    dx, dy = RAY_X * 300.0 * unit, RAY_Y * 300.0 * unit  # the plain vector from the camera
    return (XX - dx + dx * scale - 0.5).astype(np.float32), (YY - dy + dy * scale - 0.5).astype(np.float32)


GROUND_WARP_X, GROUND_WARP_Y = _ground_warp()
PIXEL_X, PIXEL_Y = XX - 0.5, YY - 0.5  # cv2 sample positions of the pixel centres
REGION_ONE_HOT = np.eye(4, dtype=np.float32)[REGIONS]
RADIUS_SQ = (((XX - CENTRE[0]) ** 2 + (YY - CENTRE[1]) ** 2) / SIZE**2).astype(np.float32)


def _smear(image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A blur along the camera rays that grows with the distance from the lens, as in the
    stretched far field of the mosaics; symmetric, so lines keep their centre. Two passes of
    three taps (the copy itself and one pushed either way, 3 u then u apart) give nine evenly
    spaced taps from four remaps."""
    unit = rng.uniform(0.004, 0.018)
    for step in (3 * unit, unit):
        total = image.copy()
        for sign in (-1.0, 1.0):
            map_x = cv2.scaleAdd(RAY_X, sign * step, PIXEL_X)
            map_y = cv2.scaleAdd(RAY_Y, sign * step, PIXEL_Y)
            cv2.add(total, cv2.remap(image, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT),
                    dst=total)
        image = total * np.float32(1.0 / 3.0)
    return image


def _camera(image: np.ndarray, rng: np.random.Generator, night: bool) -> np.ndarray:
    """Per-camera exposure and tint (seams at the region borders), vignetting, washed-out colour,
    blur and noise."""
    gains = (rng.uniform(0.85, 1.15, (4, 1)) * rng.uniform(0.97, 1.03, (4, 3))).astype(np.float32)
    # The mosaic is brightest near the car and falls off outward.
    vignette = 1.0 - np.float32(rng.uniform(0.0, 0.5)) * RADIUS_SQ
    image = image * (REGION_ONE_HOT @ gains) * vignette[..., None]
    grey = cv2.cvtColor(cv2.cvtColor(image, cv2.COLOR_BGR2GRAY), cv2.COLOR_GRAY2BGR)
    saturation = rng.uniform(0.55, 0.9)
    image = cv2.addWeighted(image, saturation, grey, 1.0 - saturation, 0.0)
    image = cv2.GaussianBlur(image, (0, 0), rng.uniform(0.3, 1.0))
    noise_level = rng.uniform(0.01, 0.03) * (2.0 if night else 1.0)
    image += np.float32(noise_level) * _grain(rng)
    # Colour speckle of the demosaicing, at half resolution.
    r, c = rng.integers(0, SIZE // 2, 2)
    chroma = NOISE_BANK[r:r + SIZE // 2, c:c + SIZE // 2 * 3].reshape(SIZE // 2, SIZE // 2, 3)
    image += np.float32(rng.uniform(0.0, 0.025)) * cv2.resize(chroma, (SIZE, SIZE),
                                                            interpolation=cv2.INTER_NEAREST)
    return image


def _ego_halo() -> np.ndarray:
    x0, y0, x1, y1 = EGO_CAR
    halo = np.zeros((SIZE, SIZE), np.uint8)
    cv2.rectangle(halo, (int(x0) - 8, int(y0) - 10), (int(x1) + 8, int(y1) + 10), 255, -1)
    return cv2.blur(halo, (41, 41)).astype(np.float32) / 255.0


EGO_HALO = _ego_halo()


def _ego_car(image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """The black rectangle, a soft shadow around it and often the dark rounded silhouette of the
    car's own bonnet just in front of it."""
    x0, y0, x1, y1 = (int(v) for v in EGO_CAR)
    image *= (1.0 - np.float32(rng.uniform(0.1, 0.45)) * EGO_HALO)[..., None]
    if rng.random() < 0.7:
        band = image[y0 - 30:y0, x0:x1]
        hood = np.zeros(band.shape[:2], np.uint8)
        cv2.ellipse(hood, ((x1 - x0) // 2, 30 + 4), ((x1 - x0) // 2 - 4, int(rng.uniform(8, 18))), 0, 180, 360, 255,
                    -1, cv2.LINE_AA)
        band *= (1.0 - 0.8 * hood.astype(np.float32) / 255.0)[..., None]
    image[y0:y1, x0:x1] = 0.0
    return image


def paint_scene(layout: Layout, rng: np.random.Generator) -> np.ndarray:
    """The BGR uint8 image of a layout."""
    indoor = rng.random() < 0.2
    if indoor:
        kind = INDOOR_GROUNDS[int(rng.integers(len(INDOOR_GROUNDS)))]
    else:
        kind = GROUNDS[int(rng.choice(len(GROUNDS), p=np.asarray(GROUND_WEIGHTS)))]
    albedo = _ground(rng, kind)
    albedo = _borders(albedo, layout, rng, indoor)
    # The ground's texture is magnified with the distance from each camera, as the fisheye
    # views are when they are unwarped onto the ground plane.
    albedo = cv2.remap(albedo, GROUND_WARP_X, GROUND_WARP_Y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    albedo = _paint(albedo, layout, rng)
    shade = np.ones((SIZE, SIZE), np.float32)
    sun_angle = rng.uniform(0, 2 * np.pi)
    sun = np.array([np.cos(sun_angle), np.sin(sun_angle)])
    _parked_cars(albedo, shade, layout, rng, sun)
    if indoor:
        _pillars(albedo, layout, rng)
    night = not indoor and rng.random() < 0.18
    if not indoor and not night and rng.random() < 0.35:
        _building_shadow(shade, rng)
    if night:
        light = rng.uniform(0.3, 0.5) + 0.7 * _light_pools(rng, int(rng.integers(1, 4)), warm=rng.random() < 0.6)
    elif indoor:
        light = rng.uniform(0.5, 0.8) + 0.3 * _light_pools(rng, int(rng.integers(2, 6)), warm=False)
    else:
        light = rng.uniform(0.85, 1.15) * (1.0 + 0.12 * _smooth(rng, 3))
    light = 1.3 * np.tanh(light / 1.3)  # the cameras' auto exposure keeps the pools from burning out
    white_balance = (1.0 + rng.normal(0.0, 0.03, 3)).astype(np.float32)
    image = albedo * shade[..., None] * (light * white_balance)
    if (not indoor and rng.random() < 0.15) or (indoor and kind == "epoxy" and rng.random() < 0.5):
        image = _wet(image, rng)
    image = _smear(image, rng)
    # Auto exposure lifts dark scenes (night, dark asphalt) and their noise with them.
    target = rng.uniform(0.22, 0.35)
    level = float(image[::8, ::8].mean())
    if level < target:
        image *= np.float32(min(3.0, target / max(level, 1e-3)))
    image = _camera(image, rng, night)
    image = _ego_car(image, rng)
    return np.clip(image * 255.0, 0, 255).astype(np.uint8)


def render_scene(rng: np.random.Generator, near_car: float = 0.0) -> Scene:
    """A random scene: layout, labels and its rendered image (`near_car`: see `sample_layout`)."""
    layout = sample_layout(rng, near_car)
    image = paint_scene(layout, rng)
    return Scene(image, layout.junctions(), layout.slots, layout.slot_angles)
