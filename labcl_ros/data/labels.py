"""DMPR-PS label files: `{"marks": [[x, y, x2, y2, shape], ...], "slots": [[a, b, type, angle], ...]}`.

Pixel coordinates are 1-based as in the original MATLAB labels, which is why DMPR-PS
normalises with `(x - 0.5) / size`; writing inverts that exactly. Predictions use the same
format with a trailing score on every mark and slot.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from labcl_ros.structures import SLOT_KIND_NAMES, Junctions, Slots

PS2_IMAGE_SIZE = 600
# Length of the direction segment (x, y) -> (x2, y2) written for predictions, in pixels.
DIRECTION_SEGMENT_PX = 50.0


class LabelError(ValueError):
    """A label file that cannot be read; the message names the file and the problem."""


@dataclass
class GroundTruth:
    junctions: Junctions  # normalised coordinates, score 1
    slots: np.ndarray  # (M, 2) int, 0-based ordered pairs (a, b)


def _rows(value: object, width: int, what: str, path: Path) -> np.ndarray:
    array = np.asarray(value if value is not None else [], dtype=np.float64)
    if array.size == 0:
        return np.zeros((0, width))
    if array.ndim == 1:  # a single entry may be stored flat
        array = array[None, :]
    if array.ndim != 2 or array.shape[1] < width:
        raise LabelError(f"{path}: '{what}' must hold rows of {width} numbers, got shape {array.shape}")
    if not np.all(np.isfinite(array)):
        raise LabelError(f"{path}: '{what}' holds a non-finite number")
    return array


def parse_label(data: object, image_size: tuple[int, int] = (PS2_IMAGE_SIZE, PS2_IMAGE_SIZE),
                path: Path | str = "<label>") -> GroundTruth:
    """Parse a decoded label JSON object; `image_size` is (width, height) in pixels."""
    path = Path(path)
    if not isinstance(data, dict):
        raise LabelError(f"{path}: the top level must be an object with 'marks' and 'slots'")
    try:
        marks = _rows(data.get("marks"), 5, "marks", path)
        slots = _rows(data.get("slots"), 2, "slots", path)
    except (TypeError, ValueError) as exc:
        if isinstance(exc, LabelError):
            raise
        raise LabelError(f"{path}: malformed marks or slots ({exc})") from exc
    width, height = image_size
    dx, dy = marks[:, 2] - marks[:, 0], marks[:, 3] - marks[:, 1]
    shape = marks[:, 4]
    if np.any((shape != 0) & (shape != 1)):
        raise LabelError(f"{path}: a mark shape is neither 0 (T) nor 1 (L)")
    junctions = Junctions(
        x=(marks[:, 0] - 0.5) / width,
        y=(marks[:, 1] - 0.5) / height,
        # The direction is measured in pixels, so anisotropic images keep true angles.
        direction=np.arctan2(dy / height, dx / width),
        shape=shape.astype(np.int64),
        score=np.ones(len(marks)),
    )
    ends = slots[:, :2]
    # Checked as floats: a huge number would overflow the integer cast, and 1.5 would truncate.
    if np.any((ends != np.round(ends)) | (ends < 1) | (ends > len(marks))) or np.any(ends[:, 0] == ends[:, 1]):
        raise LabelError(f"{path}: a slot refers to a mark that does not exist")
    pairs = ends.astype(np.int64) - 1
    return GroundTruth(junctions, pairs.reshape(-1, 2))


def _read_json(path: Path) -> object:
    try:
        return json.loads(path.read_text())
    except OSError as exc:
        raise LabelError(f"{path}: cannot read ({exc.strerror or exc})") from exc
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise LabelError(f"{path}: not valid JSON ({exc})") from exc


def read_label(path: str | Path, image_size: tuple[int, int] = (PS2_IMAGE_SIZE, PS2_IMAGE_SIZE)) -> GroundTruth:
    path = Path(path)
    return parse_label(_read_json(path), image_size, path)


def read_prediction(path: str | Path, image_size: tuple[int, int] = (PS2_IMAGE_SIZE, PS2_IMAGE_SIZE)
                    ) -> tuple[Junctions, np.ndarray, np.ndarray]:
    """A prediction file: junctions with scores, slot pairs (0-based) and slot scores."""
    path = Path(path)
    return parse_prediction(_read_json(path), image_size, path)


def _mark_rows(junctions: Junctions, image_size: tuple[int, int]) -> list[list[float]]:
    width, height = image_size
    x = junctions.x * width + 0.5
    y = junctions.y * height + 0.5
    x2 = x + DIRECTION_SEGMENT_PX * np.cos(junctions.direction)
    y2 = y + DIRECTION_SEGMENT_PX * np.sin(junctions.direction)
    return [[float(a), float(b), float(c), float(d), int(s)]
            for a, b, c, d, s in zip(x, y, x2, y2, junctions.shape)]


def label_dict(junctions: Junctions, slot_pairs: np.ndarray,
               image_size: tuple[int, int] = (PS2_IMAGE_SIZE, PS2_IMAGE_SIZE),
               slot_angles: np.ndarray | None = None) -> dict:
    """A ground-truth label in DMPR format (1-based slot indices, type 1)."""
    pairs = np.asarray(slot_pairs, dtype=np.int64).reshape(-1, 2)
    angles = np.full(len(pairs), 90.0) if slot_angles is None else np.asarray(slot_angles)
    return {
        "marks": _mark_rows(junctions, image_size),
        "slots": [[int(a) + 1, int(b) + 1, 1, float(g)] for (a, b), g in zip(pairs, angles)],
    }


def prediction_dict(junctions: Junctions, slots: Slots,
                    image_size: tuple[int, int] = (PS2_IMAGE_SIZE, PS2_IMAGE_SIZE)) -> dict:
    """A prediction in DMPR format with a trailing score: marks [x, y, x2, y2, shape, score]."""
    marks = [row + [float(s)] for row, s in zip(_mark_rows(junctions, image_size), junctions.score)]
    slot_rows = []
    for a, b, score, kind in zip(slots.a, slots.b, slots.score, slots.kind):
        angle = 90.0 if SLOT_KIND_NAMES[kind] != "slanted" else _entrance_angle(junctions, a, b, slots)
        slot_rows.append([int(a) + 1, int(b) + 1, 1, angle, float(score)])
    return {"marks": marks, "slots": slot_rows}


def _entrance_angle(junctions: Junctions, a: int, b: int, slots: Slots) -> float:
    """Angle in degrees between the entrance and a's separator (90 for an upright slot)."""
    entrance = math.atan2(junctions.y[b] - junctions.y[a], junctions.x[b] - junctions.x[a])
    diff = abs((junctions.direction[a] - entrance + math.pi) % (2 * math.pi) - math.pi)
    return float(math.degrees(diff))


def parse_prediction(data: object, image_size: tuple[int, int] = (PS2_IMAGE_SIZE, PS2_IMAGE_SIZE),
                     path: Path | str = "<prediction>") -> tuple[Junctions, np.ndarray, np.ndarray]:
    """Read a prediction file: junctions with scores, slot pairs (0-based) and slot scores."""
    truth = parse_label(data, image_size, path)
    marks = _rows(data.get("marks"), 5, "marks", Path(path))  # type: ignore[union-attr]
    slots = _rows(data.get("slots"), 2, "slots", Path(path))  # type: ignore[union-attr]
    junction_scores = marks[:, 5] if marks.shape[1] > 5 else np.ones(len(marks))
    slot_scores = slots[:, 4] if slots.shape[1] > 4 else np.ones(len(slots))
    truth.junctions.score = junction_scores.astype(np.float64)
    return truth.junctions, truth.slots, slot_scores.astype(np.float64)


def write_json(path: str | Path, data: dict) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(data))
    tmp.replace(path)
