"""Per-image matching pooled into precision, recall, PR curves and 11-point AP, overall and per category."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from labcl_ros.data.labels import GroundTruth
from labcl_ros.data.paint import paint_contrast
from labcl_ros.evaluation.errors import JunctionErrors, junction_errors
from labcl_ros.evaluation.matching import EvalConfig, MatchResult, match_junctions, match_slots, slot_ends
from labcl_ros.structures import Junctions

AP_RECALL_LEVELS = np.arange(11) / 10.0  # exact tenths, so a recall of 3/10 reaches the 0.3 level
_RECALL_TOLERANCE = 1e-9


@dataclass
class ImageResult:
    name: str
    category: str | None
    junctions: MatchResult
    slots: MatchResult
    junction_errors: JunctionErrors  # at the EvalConfig's score threshold


def evaluate_image(name: str, predicted: Junctions, predicted_slot_pairs: np.ndarray,
                   predicted_slot_scores: np.ndarray, truth: GroundTruth, config: EvalConfig,
                   category: str | None = None, image: np.ndarray | None = None) -> ImageResult:
    """Match one image's predictions (slots as 0-based ordered pairs into `predicted`); with the
    `image`, the misses are counted by the paint's contrast too."""
    junctions = match_junctions(predicted, truth.junctions, config)
    slots = match_slots(slot_ends(predicted, predicted_slot_pairs), predicted_slot_scores,
                        slot_ends(truth.junctions, truth.slots), config)
    contrast = None if image is None else paint_contrast(image, truth.junctions)
    return ImageResult(name, category, junctions, slots,
                       junction_errors(predicted, truth.junctions, junctions, config, contrast))


@dataclass
class OperatingPoint:
    threshold: float
    true_positives: int
    false_positives: int
    false_negatives: int

    @property
    def precision(self) -> float | None:
        """None when nothing was predicted (precision is undefined, not perfect)."""
        predicted = self.true_positives + self.false_positives
        return self.true_positives / predicted if predicted else None

    @property
    def recall(self) -> float | None:
        """None when there is nothing to find."""
        labelled = self.true_positives + self.false_negatives
        return self.true_positives / labelled if labelled else None


def operating_point(result: MatchResult, threshold: float) -> OperatingPoint:
    kept = result.scores >= threshold
    tp = int(np.count_nonzero(kept & result.true_positive))
    fp = int(np.count_nonzero(kept & ~result.true_positive))
    return OperatingPoint(float(threshold), tp, fp, result.num_labels - tp)


@dataclass
class PRCurve:
    """One point per distinct prediction score, from the highest threshold down."""

    thresholds: np.ndarray
    precision: np.ndarray
    recall: np.ndarray  # all zeros when there are no labels


def pr_curve(result: MatchResult) -> PRCurve:
    order = np.argsort(-result.scores, kind="stable")
    scores = result.scores[order]
    tp = np.cumsum(result.true_positive[order])
    fp = np.cumsum(~result.true_positive[order])
    # The last prediction of each run of equal scores closes that threshold's point.
    last = np.r_[scores[1:] != scores[:-1], True] if len(scores) else np.zeros(0, dtype=bool)
    tp, fp = tp[last].astype(np.float64), fp[last].astype(np.float64)
    recall = tp / result.num_labels if result.num_labels else np.zeros_like(tp)
    return PRCurve(scores[last], tp / np.maximum(tp + fp, 1.0), recall)


def average_precision(curve: PRCurve) -> float:
    """PASCAL VOC 11-point AP: the mean over recall levels 0, 0.1, ..., 1 of the best precision
    at that recall or above (0 where the level is never reached)."""
    reached = curve.recall[None, :] >= AP_RECALL_LEVELS[:, None] - _RECALL_TOLERANCE
    best = np.where(reached, curve.precision[None, :], 0.0).max(axis=1, initial=0.0)
    return float(best.mean())


@dataclass
class KindSummary:
    """Junctions or slots of a set of images."""

    operating: OperatingPoint
    curve: PRCurve
    average_precision: float | None  # None when there are no labels
    num_predictions: int
    num_labels: int


@dataclass
class Summary:
    num_images: int
    junctions: KindSummary
    slots: KindSummary


def summarise_kind(results: Sequence[MatchResult], threshold: float) -> KindSummary:
    pooled = MatchResult.pool(list(results))
    curve = pr_curve(pooled)
    ap = average_precision(curve) if pooled.num_labels else None
    return KindSummary(operating_point(pooled, threshold), curve, ap, len(pooled.scores), pooled.num_labels)


def summarise(images: Sequence[ImageResult], threshold: float) -> Summary:
    return Summary(
        len(images),
        summarise_kind([image.junctions for image in images], threshold),
        summarise_kind([image.slots for image in images], threshold),
    )


def summarise_by_category(images: Sequence[ImageResult], threshold: float) -> dict[str, Summary]:
    """One summary per category, sorted by name; images without a category are left out."""
    categories = sorted({image.category for image in images if image.category is not None})
    return {name: summarise([image for image in images if image.category == name], threshold)
            for name in categories}
