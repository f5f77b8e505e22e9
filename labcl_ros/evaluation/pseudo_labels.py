"""How good the paint-read direction pseudo-labels are (labcl_ros.data.pseudo_labels).

On labels that carry a direction (PS2.0's, the synthetic scenes') each junction's direction is
read from the paint as for a PSDet strip and compared with the label. A strip's side tells the
reader which way is away from the car; a PS2.0 image has no side, so the check gives it the
side the slot lies on: the label's direction rounded to the nearest image axis. The reader still
has to find the stripe within +-70 degrees of that. On PSDet strips, which carry no direction,
only the share of junctions that get one is counted.

No ROS imports.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from labcl_ros.data.pseudo_labels import DEFAULT_PAINT_DIRECTIONS, PaintDirectionConfig, paint_directions
from labcl_ros.evaluation.positions import PositionConfig, PositionResult, in_band
from labcl_ros.slots.rules import angle_diff
from labcl_ros.structures import Junctions


@dataclass
class DirectionLabelScore:
    """Pseudo-label coverage and, where the truth is known, error of one group of junctions."""

    group: str
    junctions: int = 0
    labelled: int = 0
    errors_deg: list[float] | None = None  # of the labelled junctions; None where no truth exists

    def add(self, directions: np.ndarray, truth: np.ndarray | None = None) -> None:
        labelled = np.isfinite(directions)
        self.junctions += len(directions)
        self.labelled += int(labelled.sum())
        if truth is not None:
            errors = np.degrees(angle_diff(directions[labelled], truth[labelled]))
            self.errors_deg = (self.errors_deg or []) + errors.tolist()

    def as_dict(self) -> dict[str, float | int | str | None]:
        row: dict[str, float | int | str | None] = {
            "group": self.group, "junctions": self.junctions, "labelled": self.labelled,
            "labelled_share": self.labelled / self.junctions if self.junctions else None}
        if self.errors_deg is not None:
            errors = np.array(self.errors_deg)
            row.update({
                "median_error_deg": float(np.median(errors)) if len(errors) else None,
                "within_10_deg": float((errors <= 10).mean()) if len(errors) else None,
                "within_30_deg": float((errors <= 30).mean()) if len(errors) else None})
        return row


def slot_side_normal(direction: np.ndarray) -> np.ndarray:
    """The image axis nearest each direction: the side of the car a labelled slot lies on."""
    quarter = math.pi / 2
    return np.round(np.asarray(direction, dtype=np.float64) / quarter) * quarter


def labelled_directions(image_bgr: np.ndarray, junctions: Junctions,
                        config: PaintDirectionConfig = DEFAULT_PAINT_DIRECTIONS) -> np.ndarray:
    """Directions read from the paint at labelled junctions, with the side from their labels."""
    known = np.isfinite(junctions.direction)
    height, width = image_bgr.shape[:2]
    points = np.stack([junctions.x * width, junctions.y * height], axis=1)[known]
    directions = np.full(len(junctions), math.nan)
    directions[known] = paint_directions(image_bgr, points, slot_side_normal(junctions.direction[known]), config)
    return directions


def matched_against_pseudo_labels(result: PositionResult, predicted_v: np.ndarray, predicted_directions: np.ndarray,
                                  labelled_v: np.ndarray, pseudo_directions: np.ndarray, config: PositionConfig,
                                  threshold: float) -> tuple[np.ndarray, np.ndarray]:
    """For the predictions at or above `threshold` that matched a label by position: (their
    directions, the paint-read directions of their labels, NaN where none was read). The band
    filter is `match_positions`'s, so the indices line up."""
    predicted = np.asarray(predicted_directions, dtype=np.float64)[~in_band(predicted_v, config)]
    pseudo = np.asarray(pseudo_directions, dtype=np.float64)[~in_band(labelled_v, config)]
    match = result.match
    chosen = (match.matched_label >= 0) & (match.scores >= threshold)
    return predicted[chosen], pseudo[match.matched_label[chosen]]


def _cell(value: object, digits: str) -> str:
    return "-" if value is None else format(value, digits)


def format_direction_scores(rows: list[DirectionLabelScore]) -> str:
    """A table: junctions, labelled share and, where the truth is known, the error."""
    with_truth = any(row.errors_deg is not None for row in rows)
    header = f"{'group':44} {'junctions':>9} {'labelled':>9}"
    if with_truth:
        header += f" {'median err':>10} {'<= 10 deg':>9} {'<= 30 deg':>9}"
    lines = [header]
    for row in rows:
        d = row.as_dict()
        line = f"{row.group:44} {row.junctions:9d} {_cell(d['labelled_share'], '.3f'):>9}"
        if with_truth:
            line += (f" {_cell(d.get('median_error_deg'), '.1f'):>10} {_cell(d.get('within_10_deg'), '.3f'):>9}"
                     f" {_cell(d.get('within_30_deg'), '.3f'):>9}")
        lines.append(line)
    return "\n".join(lines)
