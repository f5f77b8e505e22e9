"""Position-only junction scoring, for labels that say where a junction is and nothing else (PSDet).

A prediction matches a label within `max_distance_px` (10 px at the 600 px scale, the PS2.0
tolerance; a PSDet strip's 192 x 600 frame already is that scale); shape and direction are not
compared. Matching is one to one, predictions taking the nearest free label greedily by
descending score (the PS2.0 matching of labcl_ros.evaluation.matching), so the matches above any
threshold are a prefix of the whole and one matching serves the whole precision-recall curve.

The boundary band: the decoder drops junctions within `decode.boundary` (40 px of the 600 px
canvas) of the top and bottom edge, where PS2.0 labels none. Those labels cannot be
found by design, so labels in the band are left out of recall and predictions in the band out of
precision; both are counted and reported. A strip placed in the canvas (labcl_ros.data.psdet)
spans x 76..524, inside the side bands, so only the top and bottom bands apply.

Points are (u, v) continuous pixel coordinates of a frame `frame_height` px tall (v down).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from labcl_ros.config import ConfigError, DecodeConfig
from labcl_ros.evaluation.matching import MatchResult, greedy_match
from labcl_ros.evaluation.metrics import KindSummary, summarise_kind


@dataclass(frozen=True)
class PositionConfig:
    max_distance_px: float = 10.0  # at the 600 px scale, inclusive
    boundary: float = DecodeConfig.boundary  # the decoder's band: fraction of the frame height
    frame_height: float = 600.0

    def validate(self) -> None:
        if not self.max_distance_px > 0:
            raise ConfigError(f"max_distance_px = {self.max_distance_px} must be positive")
        if not 0.0 <= self.boundary < 0.5:
            raise ConfigError(f"boundary = {self.boundary} is outside [0, 0.5)")
        if not self.frame_height > 0:
            raise ConfigError(f"frame_height = {self.frame_height} must be positive")

    @property
    def band_px(self) -> float:
        return self.boundary * self.frame_height


@dataclass
class PositionResult:
    """One image: its predictions outside the band matched against its labels outside the band."""

    name: str
    group: str  # e.g. the drive
    match: MatchResult  # scores and matched label index (-1: false positive) of the counted predictions
    excluded_labels: int  # labels in the boundary band, left out of recall
    excluded_scores: np.ndarray  # scores of the predictions in the band, left out of precision


def in_band(v: np.ndarray, config: PositionConfig) -> np.ndarray:
    """True where a point is in the top or bottom band (the decoder's own test: y < b or y > 1 - b)."""
    y = np.asarray(v, dtype=np.float64) / config.frame_height
    return (y < config.boundary) | (y > 1.0 - config.boundary)


def match_positions(predicted: np.ndarray, scores: np.ndarray, labelled: np.ndarray,
                    config: PositionConfig = PositionConfig(), name: str = "", group: str = "") -> PositionResult:
    """`predicted` (N, 2) and `labelled` (M, 2) points (u, v) in pixels, `scores` (N,)."""
    predicted = np.asarray(predicted, dtype=np.float64).reshape(-1, 2)
    labelled = np.asarray(labelled, dtype=np.float64).reshape(-1, 2)
    scores = np.asarray(scores, dtype=np.float64).reshape(-1)
    if len(scores) != len(predicted):
        raise ValueError(f"{len(predicted)} predicted points but {len(scores)} scores")
    keep_pred = ~in_band(predicted[:, 1], config)
    keep_label = ~in_band(labelled[:, 1], config)
    all_scores = scores
    predicted, scores, labelled = predicted[keep_pred], scores[keep_pred], labelled[keep_label]
    squared = ((predicted[:, None, :] - labelled[None, :, :]) ** 2).sum(axis=2)  # (N, M)
    valid = squared <= config.max_distance_px ** 2
    matched = greedy_match(valid, squared, scores)
    return PositionResult(name, group, MatchResult(scores.copy(), matched, len(labelled)),
                          int(np.count_nonzero(~keep_label)), all_scores[~keep_pred])


@dataclass
class PositionSummary:
    num_images: int
    junctions: KindSummary  # operating point, PR curve and AP of the counted points
    excluded_labels: int  # labels in the band
    excluded_predictions: int  # predictions in the band scoring at or above the threshold


def summarise_positions(results: Sequence[PositionResult], threshold: float) -> PositionSummary:
    band_predictions = sum(int(np.count_nonzero(r.excluded_scores >= threshold)) for r in results)
    return PositionSummary(len(results), summarise_kind([r.match for r in results], threshold),
                           sum(r.excluded_labels for r in results), band_predictions)


def summarise_positions_by_group(results: Sequence[PositionResult], threshold: float) -> dict[str, PositionSummary]:
    """One summary per group (drive), sorted by name."""
    groups = sorted({r.group for r in results})
    return {g: summarise_positions([r for r in results if r.group == g], threshold) for g in groups}


def position_dict(summary: PositionSummary) -> dict:
    point = summary.junctions.operating
    return {
        "images": summary.num_images,
        "precision": point.precision,
        "recall": point.recall,
        "average_precision": summary.junctions.average_precision,
        "threshold": point.threshold,
        "true_positives": point.true_positives,
        "false_positives": point.false_positives,
        "false_negatives": point.false_negatives,
        "predictions": point.true_positives + point.false_positives,  # counted, at the threshold
        "predictions_above_floor": summary.junctions.num_predictions,  # all matched, for the curve
        "labels": summary.junctions.num_labels,
        "excluded_labels": summary.excluded_labels,
        "excluded_predictions": summary.excluded_predictions,
    }


def position_summary_dict(overall: PositionSummary, by_group: dict[str, PositionSummary],
                          config: PositionConfig) -> dict:
    return {
        "protocol": "position-only junctions",
        "max_distance_px": config.max_distance_px,
        "boundary": config.boundary,
        "band_px": config.band_px,
        "frame_height": config.frame_height,
        "overall": position_dict(overall),
        "groups": {name: position_dict(summary) for name, summary in by_group.items()},
    }


def _cell(value: float | None, width: int = 6) -> str:
    return f"{'n/a' if value is None else f'{value:.3f}':>{width}}"


def format_positions(overall: PositionSummary, by_group: dict[str, PositionSummary], config: PositionConfig,
                     group_title: str = "drive") -> str:
    """A header naming the protocol and the band, then a row per group and an overall row."""
    threshold = overall.junctions.operating.threshold
    lines = [
        f"position-only junctions: a prediction matches a label within {config.max_distance_px:g} px, one to one, "
        f"greedy by score; shape and direction not compared; at score >= {threshold:g}",
        f"labels and predictions within {config.band_px:g} px of the top or bottom edge (decode.boundary "
        f"{config.boundary:g}) are left out: the decoder drops junctions there by design",
    ]
    width = max(len(group_title), len("overall"), *(len(name) for name in by_group))
    header = (f"{group_title:<{width}}  images  labels  preds     TP     FP     FN  junc P  junc R  junc AP  "
              f"band labels  band preds")
    lines += [header, "-" * len(header)]
    rows = [*by_group.items(), ("overall", overall)]
    for k, (name, summary) in enumerate(rows):
        if k == len(rows) - 1:
            lines.append("-" * len(header))
        j = summary.junctions
        p = j.operating
        lines.append(
            f"{name:<{width}}  {summary.num_images:>6}  {j.num_labels:>6}  {p.true_positives + p.false_positives:>5}  "
            f"{p.true_positives:>5}  {p.false_positives:>5}  {p.false_negatives:>5}  {_cell(p.precision)}  "
            f"{_cell(p.recall)}  {_cell(j.average_precision, 7)}  {summary.excluded_labels:>11}  "
            f"{summary.excluded_predictions:>10}")
    return "\n".join(lines)
