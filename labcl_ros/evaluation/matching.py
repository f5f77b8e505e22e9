"""The PS2.0 matching rules of DMPR-PS and LaB-CL, one to one and vectorised over all pairs.

A predicted junction matches a labelled one when their squared normalised distance is below
0.000277778 (10 px at 600 px), their directions differ by less than 30 degrees and their shapes
agree; a predicted slot matches a labelled one when its ordered ends a and b are each within
that distance of the label's a and b. Unlike DMPR-PS, where one prediction may count for
several labels, predictions take labels greedily by descending score, each label at most once.
Taken in that order, the matches of the predictions above any threshold are a prefix of the
whole, so one matching serves every point of the precision-recall curve.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from labcl_ros.config import ConfigError
from labcl_ros.slots.rules import angle_diff
from labcl_ros.structures import Junctions


@dataclass(frozen=True)
class EvalConfig:
    """Matching tolerances and the score thresholds of the protocol."""

    max_squared_distance: float = 0.000277778  # normalised units: (10 / 600) ** 2
    max_direction_angle: float = math.radians(30.0)
    # Precision and recall are reported at this score (the detector's operating threshold).
    score_threshold: float = 0.5
    # Detections for the curve are decoded down to this score, then swept.
    sweep_floor: float = 0.05

    def validate(self) -> None:
        if not 0.0 < self.max_squared_distance <= 2.0:
            raise ConfigError(f"max_squared_distance = {self.max_squared_distance} is outside (0, 2]")
        if not 0.0 < self.max_direction_angle <= math.pi:
            raise ConfigError(f"max_direction_angle = {self.max_direction_angle} is outside (0, pi]")
        for name in ("score_threshold", "sweep_floor"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ConfigError(f"{name} = {getattr(self, name)} is outside [0, 1]")


@dataclass
class MatchResult:
    """The predictions of one image (or many, pooled) against their labels."""

    scores: np.ndarray  # (N,) prediction scores
    matched_label: np.ndarray  # (N,) index of the matched label, -1 for a false positive
    num_labels: int

    @property
    def true_positive(self) -> np.ndarray:
        return self.matched_label >= 0

    @classmethod
    def pool(cls, results: list[MatchResult]) -> MatchResult:
        """All predictions of several images as one set (label indices stay per image)."""
        if not results:
            return cls(np.zeros(0), np.zeros(0, np.int64), 0)
        return cls(
            np.concatenate([r.scores for r in results]),
            np.concatenate([r.matched_label for r in results]),
            sum(r.num_labels for r in results),
        )


def greedy_match(valid: np.ndarray, cost: np.ndarray, scores: np.ndarray) -> np.ndarray:
    """For each prediction (rows) in descending score, the cheapest label (columns) still free
    among those it may match; -1 where none is left. Ties in score keep the input order."""
    num_predictions, num_labels = valid.shape
    matched = np.full(num_predictions, -1, dtype=np.int64)
    if num_predictions == 0 or num_labels == 0:
        return matched
    free = np.ones(num_labels, dtype=bool)
    masked_cost = np.where(valid, cost, np.inf)
    for i in np.argsort(-np.asarray(scores), kind="stable"):
        row = np.where(free, masked_cost[i], np.inf)
        j = int(np.argmin(row))
        if np.isfinite(row[j]):
            matched[i] = j
            free[j] = False
    return matched


def junction_match_matrix(predicted: Junctions, labelled: Junctions,
                          config: EvalConfig) -> tuple[np.ndarray, np.ndarray]:
    """(N, M) which prediction may match which label, and their squared normalised distance."""
    squared = (predicted.x[:, None] - labelled.x[None, :]) ** 2 + (predicted.y[:, None] - labelled.y[None, :]) ** 2
    angle = angle_diff(predicted.direction[:, None], labelled.direction[None, :])
    same_shape = predicted.shape[:, None] == labelled.shape[None, :]
    valid = (squared < config.max_squared_distance) & (angle < config.max_direction_angle) & same_shape
    return valid, squared


def match_junctions(predicted: Junctions, labelled: Junctions, config: EvalConfig) -> MatchResult:
    valid, squared = junction_match_matrix(predicted, labelled, config)
    return MatchResult(predicted.score.copy(), greedy_match(valid, squared, predicted.score), len(labelled))


def slot_ends(junctions: Junctions, pairs: np.ndarray) -> np.ndarray:
    """(M, 4) slot entrances [ax, ay, bx, by] from ordered 0-based junction pairs (a, b)."""
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    xy = junctions.xy
    return np.concatenate([xy[pairs[:, 0]], xy[pairs[:, 1]]], axis=1).reshape(-1, 4)


def match_slots(predicted_ends: np.ndarray, predicted_scores: np.ndarray, labelled_ends: np.ndarray,
                config: EvalConfig) -> MatchResult:
    """Ends are (N, 4) and (M, 4) [ax, ay, bx, by]; a must meet a and b must meet b."""
    predicted_ends = np.asarray(predicted_ends, dtype=np.float64).reshape(-1, 4)
    labelled_ends = np.asarray(labelled_ends, dtype=np.float64).reshape(-1, 4)
    scores = np.asarray(predicted_scores, dtype=np.float64).reshape(-1)
    if len(scores) != len(predicted_ends):
        raise ValueError(f"{len(predicted_ends)} predicted slots but {len(scores)} scores")
    delta = predicted_ends[:, None, :] - labelled_ends[None, :, :]  # (N, M, 4)
    squared_a = delta[..., 0] ** 2 + delta[..., 1] ** 2
    squared_b = delta[..., 2] ** 2 + delta[..., 3] ** 2
    valid = (squared_a < config.max_squared_distance) & (squared_b < config.max_squared_distance)
    return MatchResult(scores.copy(), greedy_match(valid, squared_a + squared_b, scores), len(labelled_ends))
