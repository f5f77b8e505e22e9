"""Two models on the same images: is the candidate better than the baseline by more than the
images' sampling noise?

Both are scored at one operating threshold. A paired bootstrap resamples the images with
replacement, the same draw for both models, and the spread of the F1 difference over the draws
gives its interval: a difference whose interval holds zero is not shown by these images. Frames of
one drive are consecutive video and not independent (the same junctions appear in neighbouring
frames), so the units drawn are blocks of `block` consecutive images within each group (a drive,
a category), and every group keeps its own number of units in every draw (a stratified bootstrap).
Pure numpy, no ROS imports.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from labcl_ros.config import ConfigError
from labcl_ros.evaluation.matching import MatchResult
from labcl_ros.evaluation.metrics import ImageResult, OperatingPoint, operating_point
from labcl_ros.evaluation.positions import PositionResult


@dataclass(frozen=True)
class BootstrapConfig:
    resamples: int = 2000
    block: int = 1  # consecutive images (in name order, within a group) drawn together
    confidence: float = 0.95  # of the two-sided interval
    seed: int = 0

    def validate(self) -> None:
        if self.resamples < 100:
            raise ConfigError(f"resamples = {self.resamples}: at least 100 are needed for an interval")
        if self.block < 1:
            raise ConfigError(f"block = {self.block} must be at least 1")
        if not 0.5 <= self.confidence < 1.0:
            raise ConfigError(f"confidence = {self.confidence} is outside [0.5, 1)")


@dataclass(frozen=True)
class ScoredImage:
    """One image's matches for one kind (junctions, slots, positions), with its group and name."""

    name: str
    group: str
    match: MatchResult


@dataclass
class Comparison:
    """One kind of the two models on the same images at one threshold."""

    kind: str
    num_images: int
    num_units: int  # the blocks the bootstrap drew
    baseline: OperatingPoint
    candidate: OperatingPoint
    f1_difference: float | None  # candidate minus baseline; None where nothing was labelled or predicted
    interval: tuple[float, float] | None  # of the difference, at the config's confidence
    candidate_better: float | None  # share of the draws where the candidate's F1 is higher

    def verdict(self) -> str:
        if self.interval is None:
            return "undefined"
        low, high = self.interval
        if low > 0:
            return "candidate better"
        if high < 0:
            return "baseline better"
        return "not shown"


def scored_images(results: Sequence[ImageResult], kind: str) -> list[ScoredImage]:
    """The PS2.0-protocol results of one kind ("junctions" or "slots"), grouped by category."""
    return [ScoredImage(r.name, r.category or "", getattr(r, kind)) for r in results]


def scored_strips(results: Sequence[PositionResult]) -> list[ScoredImage]:
    """Position-only results, grouped by drive."""
    return [ScoredImage(r.name, r.group, r.match) for r in results]


def counts_at(matches: Sequence[MatchResult], threshold: float) -> np.ndarray:
    """(N, 3) true positives, false positives and misses of each image at `threshold`."""
    points = [operating_point(match, threshold) for match in matches]
    return np.array([[p.true_positives, p.false_positives, p.false_negatives] for p in points],
                    dtype=np.int64).reshape(-1, 3)


def block_units(names: Sequence[str], groups: Sequence[str], block: int) -> tuple[np.ndarray, np.ndarray]:
    """Each image's unit (a block of `block` consecutive images by name within its group) and each
    unit's group index: (N,) and (U,) ints."""
    group_ids = np.unique(np.asarray(groups, dtype=str), return_inverse=True)[1].reshape(-1)
    order = np.lexsort((np.asarray(names, dtype=str), group_ids))
    sorted_groups = group_ids[order]
    position = np.arange(len(order)) - np.searchsorted(sorted_groups, sorted_groups, side="left")
    keys, unit_sorted = np.unique(np.stack([sorted_groups, position // block], axis=1), axis=0, return_inverse=True)
    unit_of = np.empty(len(order), dtype=np.int64)
    unit_of[order] = unit_sorted.reshape(-1)
    return unit_of, keys[:, 0].astype(np.int64)


def _f1(counts: np.ndarray) -> np.ndarray:
    """F1 of (..., 3) summed counts, 2 TP / (2 TP + FP + FN); NaN where nothing was labelled or predicted."""
    tp, fp, fn = counts[..., 0], counts[..., 1], counts[..., 2]
    denominator = 2 * tp + fp + fn
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(denominator > 0, 2.0 * tp / np.maximum(denominator, 1), np.nan)


def resampled_f1(counts: np.ndarray, unit_of: np.ndarray, unit_group: np.ndarray,
                 config: BootstrapConfig) -> np.ndarray:
    """(R,) F1 of each bootstrap draw. The draws depend only on the units and the seed, so two
    models' counts on the same images are resampled alike (the pairing)."""
    unit_counts = np.zeros((len(unit_group), 3), dtype=np.int64)
    np.add.at(unit_counts, unit_of, counts)
    rng = np.random.default_rng(config.seed)
    totals = np.zeros((config.resamples, 3), dtype=np.int64)
    for g in np.unique(unit_group):
        members = np.nonzero(unit_group == g)[0]
        # How often each unit of the group is drawn, the group's number of draws per resample.
        times = rng.multinomial(len(members), np.full(len(members), 1.0 / len(members)), size=config.resamples)
        totals += times @ unit_counts[members]
    return _f1(totals)


def compare_kind(kind: str, baseline: Sequence[ScoredImage], candidate: Sequence[ScoredImage], threshold: float,
                 config: BootstrapConfig = BootstrapConfig()) -> Comparison:
    """The two models' operating points on the images both scored, the F1 difference and its interval.
    Raises ValueError when the two were scored on different images."""
    config.validate()
    by_name = {image.name: image for image in candidate}
    if sorted(by_name) != sorted(image.name for image in baseline) or len(by_name) != len(baseline):
        raise ValueError(f"{kind}: the baseline and the candidate were scored on different images")
    pairs = [(image, by_name[image.name]) for image in baseline]
    names = [a.name for a, _ in pairs]
    unit_of, unit_group = block_units(names, [a.group for a, _ in pairs], config.block)
    counts_a = counts_at([a.match for a, _ in pairs], threshold)
    counts_b = counts_at([b.match for _, b in pairs], threshold)
    point_a = operating_point(MatchResult.pool([a.match for a, _ in pairs]), threshold)
    point_b = operating_point(MatchResult.pool([b.match for _, b in pairs]), threshold)
    # From the counts, as the draws: a model that predicts nothing where there are labels has F1 0.
    difference = float(_f1(counts_b.sum(axis=0)) - _f1(counts_a.sum(axis=0)))
    difference = difference if math.isfinite(difference) else None
    interval, better = None, None
    if difference is not None:
        draws = (resampled_f1(counts_b, unit_of, unit_group, config)
                 - resampled_f1(counts_a, unit_of, unit_group, config))
        draws = draws[np.isfinite(draws)]
        if len(draws):
            tail = 100.0 * (1.0 - config.confidence) / 2.0
            interval = (float(np.percentile(draws, tail)), float(np.percentile(draws, 100.0 - tail)))
            better = float(np.mean(draws > 0))
    return Comparison(kind, len(pairs), len(unit_group), point_a, point_b, difference, interval, better)


def comparison_dict(comparison: Comparison, config: BootstrapConfig) -> dict:
    def point(p: OperatingPoint) -> dict:
        return {"precision": p.precision, "recall": p.recall, "f1": point_f1(p), "true_positives": p.true_positives,
                "false_positives": p.false_positives, "false_negatives": p.false_negatives}

    return {"kind": comparison.kind, "images": comparison.num_images, "units": comparison.num_units,
            "threshold": comparison.baseline.threshold, "baseline": point(comparison.baseline),
            "candidate": point(comparison.candidate), "f1_difference": comparison.f1_difference,
            "interval": comparison.interval, "candidate_better": comparison.candidate_better,
            "verdict": comparison.verdict(), "resamples": config.resamples, "block": config.block,
            "confidence": config.confidence, "seed": config.seed}


def point_f1(point: OperatingPoint) -> float | None:
    """2 TP / (2 TP + FP + FN): 0 for a model that predicts nothing where there are labels; None
    where nothing was labelled or predicted."""
    value = float(_f1(np.array([point.true_positives, point.false_positives, point.false_negatives])))
    return value if math.isfinite(value) else None


def _signed(value: float | None) -> str:
    return "n/a" if value is None else f"{value:+.4f}"


def _prf(point: OperatingPoint) -> str:
    cells = [point.precision, point.recall, point_f1(point)]
    return " / ".join("n/a" if c is None else f"{c:.3f}" for c in cells)


def format_comparisons(comparisons: Sequence[Comparison], config: BootstrapConfig, group_title: str) -> str:
    """A header saying how the bootstrap drew, then a row per kind."""
    first = comparisons[0]
    units = (f"the {first.num_images} images" if config.block == 1
             else f"{first.num_units} blocks of {config.block} consecutive images")
    lines = [
        f"candidate against baseline on the same {first.num_images} images at score >= {first.baseline.threshold:g}: "
        f"paired bootstrap, {config.resamples} draws of {units} by {group_title}, "
        f"{100 * config.confidence:g} % interval of the F1 difference",
    ]
    header = (f"{'kind':<10}  {'baseline P / R / F1':<21}  {'candidate P / R / F1':<21}  {'F1 diff':>8}  "
              f"{'interval':<19}  {'better in':>9}  verdict")
    lines += [header, "-" * len(header)]
    for c in comparisons:
        interval = "n/a" if c.interval is None else f"[{c.interval[0]:+.4f}, {c.interval[1]:+.4f}]"
        better = "n/a" if c.candidate_better is None else f"{100 * c.candidate_better:.1f} %"
        lines.append(f"{c.kind:<10}  {_prf(c.baseline):<21}  {_prf(c.candidate):<21}  {_signed(c.f1_difference):>8}  "
                     f"{interval:<19}  {better:>9}  {c.verdict()}")
    return "\n".join(lines)
