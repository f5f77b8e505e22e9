"""The paired bootstrap comparison of two models on the same images, on hand-made match results."""

from __future__ import annotations

import numpy as np
import pytest

from labcl_ros.config import ConfigError
from labcl_ros.evaluation.compare import (
    BootstrapConfig,
    ScoredImage,
    block_units,
    compare_kind,
    comparison_dict,
    format_comparisons,
    resampled_f1,
)
from labcl_ros.evaluation.matching import MatchResult


def image(name: str, found: int, false: int, labels: int, group: str = "g", score: float = 0.99) -> ScoredImage:
    """`found` of `labels` matched and `false` false predictions, all at `score`."""
    matched = np.r_[np.arange(found), np.full(false, -1)].astype(np.int64)
    return ScoredImage(name, group, MatchResult(np.full(found + false, score), matched, labels))


def test_blocks_are_consecutive_images_by_name_within_each_group() -> None:
    names, groups = ["b", "a", "c", "x", "y", "d", "e"], ["g1", "g1", "g1", "g2", "g2", "g1", "g1"]
    unit_of, unit_group = block_units(names, groups, 2)
    # g1 in name order a b | c d | e, then g2 x y.
    assert unit_of.tolist() == [0, 0, 1, 3, 3, 1, 2]
    assert unit_group.tolist() == [0, 0, 0, 1]
    unit_of, unit_group = block_units(["a", "b"], ["g", "g"], 1)
    assert unit_of.tolist() == [0, 1] and unit_group.tolist() == [0, 0]


def test_identical_models_differ_by_exactly_nothing() -> None:
    images = [image(f"{k:03d}", found=k % 3, false=k % 2, labels=2) for k in range(40)]
    comparison = compare_kind("junctions", images, images, 0.98)
    assert comparison.f1_difference == 0.0
    assert comparison.interval == (0.0, 0.0)
    assert comparison.candidate_better == 0.0
    assert comparison.verdict() == "not shown"


def test_a_candidate_finding_every_label_is_shown_better() -> None:
    baseline = [image(f"{k:03d}", found=k % 2, false=0, labels=1) for k in range(200)]
    candidate = [image(f"{k:03d}", found=1, false=0, labels=1) for k in range(200)]
    comparison = compare_kind("junctions", baseline, candidate, 0.98)
    # Pooled: baseline 100 of 200 (F1 2/3), candidate 200 of 200 (F1 1).
    assert comparison.baseline.true_positives == 100 and comparison.candidate.true_positives == 200
    assert comparison.f1_difference == pytest.approx(1.0 - 2.0 / 3.0)
    low, high = comparison.interval
    assert 0.0 < low < comparison.f1_difference < high
    assert comparison.candidate_better == 1.0 and comparison.verdict() == "candidate better"
    reversed_ = compare_kind("junctions", candidate, baseline, 0.98)
    assert reversed_.verdict() == "baseline better" and reversed_.f1_difference == pytest.approx(-1.0 / 3.0)


def test_the_threshold_decides_what_counts() -> None:
    baseline = [image(f"{k:03d}", found=1, false=0, labels=1, score=0.9) for k in range(20)]
    candidate = [image(f"{k:03d}", found=1, false=0, labels=1, score=0.99) for k in range(20)]
    at_high = compare_kind("junctions", baseline, candidate, 0.98)
    assert at_high.baseline.true_positives == 0 and at_high.candidate.true_positives == 20
    assert compare_kind("junctions", baseline, candidate, 0.5).f1_difference == 0.0


def test_the_pairing_removes_the_noise_both_models_share() -> None:
    # Images vary a lot (some easy, some hopeless) and the candidate finds one more label on every
    # tenth image: alone each model's F1 spreads widely, their paired difference much less.
    rng = np.random.default_rng(3)
    labels = rng.integers(1, 8, size=300)
    found = np.minimum(labels, rng.integers(0, 8, size=300))
    baseline = [image(f"{k:03d}", int(found[k]), 1, int(labels[k])) for k in range(300)]
    extra = (np.arange(300) % 10 == 0) & (found < labels)
    candidate = [image(f"{k:03d}", int(found[k] + extra[k]), 1, int(labels[k])) for k in range(300)]
    config = BootstrapConfig()
    comparison = compare_kind("junctions", baseline, candidate, 0.98, config)
    low, high = comparison.interval
    counts = np.array([[int(found[k]), 1, int(labels[k] - found[k])] for k in range(300)])
    alone = resampled_f1(counts, np.arange(300), np.zeros(300, dtype=np.int64), config)
    assert high - low < 0.25 * (np.percentile(alone, 97.5) - np.percentile(alone, 2.5))
    assert comparison.verdict() == "candidate better"


def test_every_draw_keeps_each_groups_number_of_units() -> None:
    # One group all found, one all missed: stratified, every draw has 10 of each, so one F1.
    counts = np.array([[1, 0, 0]] * 10 + [[0, 0, 1]] * 10)
    groups = np.r_[np.zeros(10), np.ones(10)].astype(np.int64)
    f1 = resampled_f1(counts, np.arange(20), groups, BootstrapConfig(resamples=500))
    assert np.allclose(f1, 2 * 10 / (2 * 10 + 10))
    # A block as long as the group is one unit: every draw is the whole set.
    unit_of, unit_group = block_units([f"{k:02d}" for k in range(20)], ["a"] * 7 + ["b"] * 13, 13)
    varied = np.array([[k % 3, k % 2, 1] for k in range(20)])
    whole = resampled_f1(varied, unit_of, unit_group, BootstrapConfig(resamples=200))
    tp, fp, fn = varied.sum(axis=0)
    assert np.allclose(whole, 2 * tp / (2 * tp + fp + fn))


def test_the_draws_are_seeded_and_the_seed_changes_them() -> None:
    baseline = [image(f"{k:03d}", found=k % 2, false=int(k % 3 == 0), labels=1) for k in range(100)]
    candidate = [image(f"{k:03d}", found=int(k % 3 != 1), false=0, labels=1) for k in range(100)]
    first = compare_kind("junctions", baseline, candidate, 0.98, BootstrapConfig(seed=1))
    assert compare_kind("junctions", baseline, candidate, 0.98, BootstrapConfig(seed=1)).interval == first.interval
    assert compare_kind("junctions", baseline, candidate, 0.98, BootstrapConfig(seed=2)).interval != first.interval


def test_nothing_labelled_or_predicted_is_undefined_not_a_crash() -> None:
    empty = [image("a", 0, 0, 0), image("b", 0, 0, 0)]
    comparison = compare_kind("slots", empty, empty, 0.98)
    assert comparison.f1_difference is None and comparison.interval is None
    assert comparison.verdict() == "undefined"
    assert "n/a" in format_comparisons([comparison], BootstrapConfig(), "category")


def test_different_images_are_refused() -> None:
    with pytest.raises(ValueError, match="different images"):
        compare_kind("junctions", [image("a", 1, 0, 1)], [image("b", 1, 0, 1)], 0.98)
    with pytest.raises(ValueError, match="different images"):
        compare_kind("junctions", [image("a", 1, 0, 1), image("a", 1, 0, 1)], [image("a", 1, 0, 1)], 0.98)


@pytest.mark.parametrize("config", [BootstrapConfig(resamples=10), BootstrapConfig(block=0),
                                    BootstrapConfig(confidence=1.0), BootstrapConfig(confidence=0.2)])
def test_bad_bootstrap_configs_are_refused(config: BootstrapConfig) -> None:
    with pytest.raises(ConfigError):
        compare_kind("junctions", [image("a", 1, 0, 1)], [image("a", 1, 0, 1)], 0.98, config)


def test_the_table_and_the_dict_say_the_same() -> None:
    baseline = [image(f"{k:03d}", found=k % 2, false=0, labels=1, group=f"d{k % 3}") for k in range(60)]
    candidate = [image(f"{k:03d}", found=1, false=0, labels=1, group=f"d{k % 3}") for k in range(60)]
    config = BootstrapConfig(block=5)
    comparison = compare_kind("positions", baseline, candidate, 0.98, config)
    assert comparison.num_units == 12  # 20 images a drive in blocks of 5
    data = comparison_dict(comparison, config)
    assert data["baseline"]["true_positives"] == 30 and data["candidate"]["true_positives"] == 60
    assert data["verdict"] == comparison.verdict() and data["block"] == 5
    text = format_comparisons([comparison], config, "drive")
    assert "12 blocks of 5 consecutive images by drive" in text
    row = next(line for line in text.splitlines() if line.startswith("positions"))
    assert f"{comparison.f1_difference:+.4f}" in row and comparison.verdict() in row


def test_a_model_that_predicts_nothing_has_f1_zero_not_undefined() -> None:
    baseline = [image(f"{k:03d}", found=1, false=0, labels=1) for k in range(50)]
    silent = [image(f"{k:03d}", found=0, false=0, labels=1) for k in range(50)]
    comparison = compare_kind("junctions", baseline, silent, 0.98)
    assert comparison.candidate.precision is None  # nothing predicted: precision undefined
    assert comparison.f1_difference == -1.0 and comparison.verdict() == "baseline better"
    assert comparison_dict(comparison, BootstrapConfig())["candidate"]["f1"] == 0.0
