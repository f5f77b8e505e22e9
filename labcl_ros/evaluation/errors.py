"""Why junctions were missed and why detections were false, at the operating threshold.

Precision and recall say how many; retraining or tuning needs to know what kind. Each missed
label is put in one class by its nearest detection at or above the threshold: none within twice
the match distance (20 px at 600 px: not found), between one and two match distances (found but
placed too far), within the match distance but its direction off by the protocol's angle or more,
within it with the direction right but the other shape, or all of that right but taken by another
label (one to one). Each false detection is classed by its nearest label in the same way: none
within two match distances, one between one and two, or one within the match distance (wrong
direction or shape, or the label already taken).

The misses are also counted by the label's distance from the nearest image border (under 60 px,
60 to 100 px, 100 px and more, at 600 px): PS2.0 labels no junction within 40 px of the border
though junctions are painted there, and a model that learned those cells as background shows it
as misses that grow towards the edge.

Where the image is at hand, the misses are counted by the paint's contrast at the label too
(`labcl_ros.data.paint.paint_contrast`: under 20, 20 to 40, 40 grey levels and more): worn, faint
paint is where the shipped model loses most of its synthetic test junctions, and a user's own data shows whether
that is what limits recall there.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from labcl_ros.data.labels import PS2_IMAGE_SIZE
from labcl_ros.evaluation.matching import EvalConfig, MatchResult, junction_match_matrix
from labcl_ros.slots.rules import angle_diff
from labcl_ros.structures import Junctions

NEAR_FACTOR = 2.0  # "near" reaches this many match distances
# Edges of the border-distance bands in pixels of a 600 px image; the border_* fields name them.
BORDER_BANDS_PX = (60.0, 100.0)
BORDER_BAND_NAMES = (f"under {BORDER_BANDS_PX[0]:.0f} px", f"{BORDER_BANDS_PX[0]:.0f} to {BORDER_BANDS_PX[1]:.0f} px",
                     f"{BORDER_BANDS_PX[1]:.0f} px and more")
# Edges of the paint-contrast bands in grey levels; the contrast_* fields name them.
CONTRAST_BANDS = (20.0, 40.0)
CONTRAST_BAND_NAMES = (f"under {CONTRAST_BANDS[0]:.0f}", f"{CONTRAST_BANDS[0]:.0f} to {CONTRAST_BANDS[1]:.0f}",
                       f"{CONTRAST_BANDS[1]:.0f} and more")


@dataclass
class JunctionErrors:
    missed_not_found: int = 0  # no detection within two match distances
    missed_misplaced: int = 0  # the nearest detection one to two match distances away
    missed_direction: int = 0  # within the match distance, direction off by the protocol's angle or more
    missed_shape: int = 0  # within it, direction right, the other shape
    missed_taken: int = 0  # a matching detection went to another label
    false_no_label_near: int = 0  # no label within two match distances
    false_misplaced: int = 0  # the nearest label one to two match distances away
    false_at_a_label: int = 0  # within the match distance of a label: wrong direction or shape, or taken
    # Labels and misses by the label's distance from the nearest border (BORDER_BANDS_PX).
    border_under_60px_labels: int = 0
    border_under_60px_missed: int = 0
    border_60_to_100px_labels: int = 0
    border_60_to_100px_missed: int = 0
    border_over_100px_labels: int = 0
    border_over_100px_missed: int = 0
    # Labels and misses by the paint's contrast at the label (CONTRAST_BANDS); 0 without the image.
    contrast_under_20_labels: int = 0
    contrast_under_20_missed: int = 0
    contrast_20_to_40_labels: int = 0
    contrast_20_to_40_missed: int = 0
    contrast_over_40_labels: int = 0
    contrast_over_40_missed: int = 0

    def __add__(self, other: JunctionErrors) -> JunctionErrors:
        return JunctionErrors(*(a + b for a, b in zip(dataclasses.astuple(self), dataclasses.astuple(other))))

    @property
    def by_border(self) -> tuple[tuple[int, int], tuple[int, int], tuple[int, int]]:
        """(labels, missed) of each border band, nearest the border first."""
        return ((self.border_under_60px_labels, self.border_under_60px_missed),
                (self.border_60_to_100px_labels, self.border_60_to_100px_missed),
                (self.border_over_100px_labels, self.border_over_100px_missed))

    @property
    def by_contrast(self) -> tuple[tuple[int, int], tuple[int, int], tuple[int, int]]:
        """(labels, missed) of each paint-contrast band, faintest first."""
        return ((self.contrast_under_20_labels, self.contrast_under_20_missed),
                (self.contrast_20_to_40_labels, self.contrast_20_to_40_missed),
                (self.contrast_over_40_labels, self.contrast_over_40_missed))

    @property
    def missed(self) -> int:
        return (self.missed_not_found + self.missed_misplaced + self.missed_direction + self.missed_shape
                + self.missed_taken)

    @property
    def false(self) -> int:
        return self.false_no_label_near + self.false_misplaced + self.false_at_a_label


def junction_errors(predicted: Junctions, labelled: Junctions, match: MatchResult, config: EvalConfig,
                    contrast: np.ndarray | None = None) -> JunctionErrors:
    """The classes of one image's misses and false detections at `config.score_threshold`;
    `match` is `match_junctions(predicted, labelled, config)`, `contrast` the labels'
    `paint_contrast` when the image is at hand."""
    kept = predicted.score >= config.score_threshold
    matched_labels = np.zeros(len(labelled), dtype=bool)
    matched_labels[match.matched_label[kept & match.true_positive]] = True
    near = config.max_squared_distance * NEAR_FACTOR ** 2
    _, squared = junction_match_matrix(predicted.select(np.flatnonzero(kept)), labelled, config)
    errors = JunctionErrors()

    missed = ~matched_labels
    band = border_band(labelled)
    (errors.border_under_60px_labels, errors.border_60_to_100px_labels,
     errors.border_over_100px_labels) = (int(n) for n in np.bincount(band, minlength=3))
    (errors.border_under_60px_missed, errors.border_60_to_100px_missed,
     errors.border_over_100px_missed) = (int(n) for n in np.bincount(band[missed], minlength=3))
    if contrast is not None:
        faint = np.searchsorted(np.asarray(CONTRAST_BANDS), contrast, side="right")
        (errors.contrast_under_20_labels, errors.contrast_20_to_40_labels,
         errors.contrast_over_40_labels) = (int(n) for n in np.bincount(faint, minlength=3))
        (errors.contrast_under_20_missed, errors.contrast_20_to_40_missed,
         errors.contrast_over_40_missed) = (int(n) for n in np.bincount(faint[missed], minlength=3))
    if missed.any():
        if squared.shape[0] == 0:
            errors.missed_not_found = int(missed.sum())
        else:
            nearest = np.argmin(squared, axis=0)
            distance = squared[nearest, np.arange(len(labelled))]
            close = distance < config.max_squared_distance
            nearby = predicted.select(np.flatnonzero(kept)[nearest])
            wrong_direction = angle_diff(nearby.direction, labelled.direction) >= config.max_direction_angle
            wrong_shape = nearby.shape != labelled.shape
            errors.missed_not_found = int(np.sum(missed & (distance >= near)))
            errors.missed_misplaced = int(np.sum(missed & (distance < near) & ~close))
            errors.missed_direction = int(np.sum(missed & close & wrong_direction))
            errors.missed_shape = int(np.sum(missed & close & ~wrong_direction & wrong_shape))
            errors.missed_taken = int(np.sum(missed & close & ~wrong_direction & ~wrong_shape))

    false = ~match.true_positive[kept]
    if false.any():
        if squared.shape[1] == 0:
            errors.false_no_label_near = int(false.sum())
        else:
            distance = squared.min(axis=1)
            errors.false_no_label_near = int(np.sum(false & (distance >= near)))
            errors.false_misplaced = int(np.sum(false & (distance < near) & (distance >= config.max_squared_distance)))
            errors.false_at_a_label = int(np.sum(false & (distance < config.max_squared_distance)))
    return errors


def border_band(junctions: Junctions) -> np.ndarray:
    """Each junction's border-distance band: 0, 1 or 2 for under, between and over BORDER_BANDS_PX."""
    distance = np.minimum.reduce([junctions.x, junctions.y, 1.0 - junctions.x, 1.0 - junctions.y]) * PS2_IMAGE_SIZE
    return np.searchsorted(np.asarray(BORDER_BANDS_PX), distance, side="right")


def format_errors(errors: JunctionErrors, config: EvalConfig, image_px: float = 600.0) -> str:
    """Three lines for the report, four when the paint contrast was measured; match distances in
    pixels of an `image_px` image."""
    match_px = float(np.sqrt(config.max_squared_distance)) * image_px
    near_px = match_px * NEAR_FACTOR
    lines = (f"missed junctions {errors.missed}: {errors.missed_not_found} with no detection within {near_px:.0f} px, "
             f"{errors.missed_misplaced} found {match_px:.0f} to {near_px:.0f} px away, "
             f"{errors.missed_direction} with the direction off, {errors.missed_shape} with the other shape, "
             f"{errors.missed_taken} whose detection matched another label\n"
             f"false junctions {errors.false}: {errors.false_no_label_near} with no label within {near_px:.0f} px, "
             f"{errors.false_misplaced} {match_px:.0f} to {near_px:.0f} px from one, "
             f"{errors.false_at_a_label} at a label (direction, shape, or the label taken)\n"
             f"missed by distance from the border: "
             + _bands(BORDER_BAND_NAMES, errors.by_border))
    if any(labels for labels, _ in errors.by_contrast):
        lines += "\nmissed by paint contrast (grey levels): " + _bands(CONTRAST_BAND_NAMES, errors.by_contrast)
    return lines


def _bands(names: tuple[str, ...], counts: tuple[tuple[int, int], ...]) -> str:
    return ", ".join(f"{name} {missed} of {labels}" + (f" ({100 * missed / labels:.1f} %)" if labels else "")
                     for name, (labels, missed) in zip(names, counts))
