"""How well each image-motion method measures the car's motion on real PSDet drives, behind
`labcl_bench --image-motion`.

PSDet has no odometry, so the reference is the labels: a junction is a fixed point on the
ground, so the motion between two consecutive labelled strips is the rigid motion that best
aligns their label points (every translation that puts one point on another and every rotation
and translation that puts two on two, each refined by a least-squares fit on the points it
matches). Slots repeat, so the labels fix
the motion only up to a whole slot spacing: where they fit several motions about equally well,
the one nearest the methods' consensus (the median of where their answers put the points) is the
reference. A pair whose labels and consensus disagree by more than LABEL_AGREEMENT_PX is
"disputed" and left out, and counted; a pair whose labels cannot be aligned at all is a cut.

A method's error on a continuous pair is the mean distance, over the matched label points,
between where its motion and the labels' motion put them. Labels scatter by a pixel or two from
frame to frame, which the fit averages but does not remove: that is the floor of these errors.

Each method runs as the tracker runs it: one `ImageMotionEstimator` per drive, fed the strips in
file order (the 192 x 600 frame the labels are in), with the pairs' times taken around `update`.
"""

from __future__ import annotations

import platform
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace
from itertools import combinations, permutations
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from labcl_ros.cpu_features import cpu_name
from labcl_ros.data.psdet import DEFAULT_VAL_DRIVES, STRIP_HEIGHT, STRIP_WIDTH, find_strips, load_strips, split_by_drive
from labcl_ros.harness.inference import bench_image
from labcl_ros.harness.tracking import timing_frames
from labcl_ros.tracking.image_motion import (
    METHODS,
    ImageMotion,
    ImageMotionConfig,
    ImageMotionEstimator,
    fit_rigid,
)

# Labels of one junction in two frames lie this close once aligned.
LABEL_GATE_PX = 12.0
# Largest motion of the strip's centre between consecutive strips the label search considers:
# the validation drives move up to about 110 px a frame (Grass/..._cd_L, the end of Oblique/..._R).
LABEL_MAX_SHIFT_PX = 150.0
LABEL_MAX_TURN = 0.35  # rad between consecutive strips (the drives turn up to about 0.1)
# The label alignment nearest the methods' consensus must be this close to it: alignments a
# slot spacing apart are 90 px or more apart.
LABEL_AGREEMENT_PX = 30.0
# A pair whose labels cannot be aligned is a cut only when both frames have this many points.
MIN_CUT_POINTS = 3
# Label points this close to the top or bottom edge may leave the view in the next frame.
EDGE_MARGIN_PX = 10.0
ERROR_BOUNDS_PX = (3.0, 5.0)
OTHER_DRIVE = "other drive"  # PairResult.kind of a constructed jump to another drive
JUMP_STRIDE = 10


class ImageMotionBenchError(RuntimeError):
    """A problem with the benchmark's input that ends the run with one message."""


@dataclass(frozen=True)
class LabelMotion:
    """The labels' motion between two strips."""

    kind: str  # "continuous", "cut", "ambiguous", "disputed" or "unlabelled": see label_motion
    matrix: np.ndarray | None = None  # continuous: 2 x 3, [u_prev, v_prev] = matrix @ [u_curr, v_curr, 1]
    matched: np.ndarray | None = None  # continuous: (K, 2) current-frame points it matched
    residual_px: float = float("nan")  # continuous: median distance of the matched points after the fit


def _matches(matrix: np.ndarray, prev: np.ndarray, curr: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(hit mask over curr, index of each curr point's nearest prev point, its distance)."""
    mapped = curr @ matrix[:, :2].T + matrix[:, 2]
    distances = np.linalg.norm(mapped[:, None, :] - prev[None, :, :], axis=2)
    distance = distances.min(axis=1)
    return distance <= LABEL_GATE_PX, distances.argmin(axis=1), distance


def _fit(prev: np.ndarray, curr: np.ndarray, seed: np.ndarray) -> np.ndarray | None:
    """From a seed motion, the rigid fit on the points it matches, twice; None when it keeps
    fewer than two matches or fewer than half the current points that stay in view."""
    matrix = seed
    for _ in range(2):
        hits, index, _ = _matches(matrix, prev, curr)
        if hits.sum() < 2:
            return None
        matrix = fit_rigid(curr[hits], prev[index[hits]])
    hits, _, _ = _matches(matrix, prev, curr)
    mapped_v = curr[:, 0] * matrix[1, 0] + curr[:, 1] * matrix[1, 1] + matrix[1, 2]
    in_view = (mapped_v >= EDGE_MARGIN_PX) & (mapped_v <= STRIP_HEIGHT - EDGE_MARGIN_PX)
    return matrix if hits.sum() >= max(2, 0.5 * in_view.sum()) else None


def _centre_shift(matrix: np.ndarray) -> np.ndarray:
    """How far a motion moves the strip's centre: a turn about a far origin moves that a lot."""
    centre = np.array([STRIP_WIDTH / 2.0, STRIP_HEIGHT / 2.0])
    return matrix[:, :2] @ centre + matrix[:, 2] - centre


def _seeds(prev: np.ndarray, curr: np.ndarray) -> list[np.ndarray]:
    """Candidate motions: the translations putting one current point on one previous point, and
    the rigid motions putting two on two at the same distance (the car turns)."""
    seeds = [np.array([[1.0, 0.0, dx], [0.0, 1.0, dy]]) for dx, dy in (prev[None] - curr[:, None]).reshape(-1, 2)]
    for i, j in combinations(range(len(curr)), 2):
        for k, m in permutations(range(len(prev)), 2):
            if abs(np.linalg.norm(curr[i] - curr[j]) - np.linalg.norm(prev[k] - prev[m])) <= LABEL_GATE_PX:
                seeds.append(fit_rigid(curr[[i, j]], prev[[k, m]]))
    return [m for m in seeds if np.linalg.norm(_centre_shift(m)) <= LABEL_MAX_SHIFT_PX
            and abs(np.arctan2(m[1, 0], m[0, 0])) <= LABEL_MAX_TURN]


def label_motion(prev: np.ndarray, curr: np.ndarray, images_say: np.ndarray | None = None) -> LabelMotion:
    """The rigid motion aligning `curr`'s label points with `prev`'s.

    The candidates are the distinct alignments that match all but at most one of the points the
    best one matches (at the edges a point leaving the view decides by one match).
    `images_say`: where the methods' consensus puts the current points' centroid in the
    previous frame, None when fewer than two methods answered; it picks among the candidates.
    Verdicts: "continuous", "ambiguous" (several candidates and no consensus), "disputed" (no
    candidate within LABEL_AGREEMENT_PX of the consensus), "cut" (no alignment at all, with
    MIN_CUT_POINTS in each frame), "unlabelled" (fewer than two points in either frame)."""
    if len(prev) < 2 or len(curr) < 2:
        return LabelMotion("unlabelled")
    fits = [m for m in (_fit(prev, curr, seed) for seed in _seeds(prev, curr)) if m is not None]
    fits = [m for m in fits if np.linalg.norm(_centre_shift(m)) <= LABEL_MAX_SHIFT_PX]
    if not fits:
        # Two points, one leaving the view, cannot tell a cut from the next frame.
        return LabelMotion("cut" if min(len(prev), len(curr)) >= MIN_CUT_POINTS else "ambiguous")
    counts = [int(_matches(m, prev, curr)[0].sum()) for m in fits]
    candidates: list[np.ndarray] = []
    for k in np.argsort(counts, kind="stable")[::-1]:
        if counts[k] >= max(counts) - 1 and all(
                np.linalg.norm(_centre_shift(fits[k]) - _centre_shift(c)) > LABEL_GATE_PX for c in candidates):
            candidates.append(fits[k])
    if images_say is not None:
        centroid = curr.mean(axis=0)
        offsets = [float(np.linalg.norm(m[:, :2] @ centroid + m[:, 2] - images_say)) for m in candidates]
        if min(offsets) > LABEL_AGREEMENT_PX:
            return LabelMotion("disputed")
        matrix = candidates[int(np.argmin(offsets))]
    elif len(candidates) == 1:
        matrix = candidates[0]
    else:
        return LabelMotion("ambiguous")
    hits, _, distance = _matches(matrix, prev, curr)
    return LabelMotion("continuous", matrix, curr[hits], float(np.median(distance[hits])))


def consensus(motions: Sequence[ImageMotion], points: np.ndarray) -> np.ndarray | None:
    """The median of where the usable motions put the centroid of `points`; None for fewer than two."""
    usable = [m.matrix for m in motions if m.ok]
    if len(usable) < 2 or len(points) == 0:
        return None
    centroid = points.mean(axis=0)
    return np.median([m[:, :2] @ centroid + m[:, 2] for m in usable], axis=0)


def motion_error(matrix: np.ndarray, reference: LabelMotion) -> float:
    """Mean distance between where `matrix` and the labels' motion put the matched points."""
    points = reference.matched
    ours = points @ matrix[:, :2].T + matrix[:, 2]
    theirs = points @ reference.matrix[:, :2].T + reference.matrix[:, 2]
    return float(np.linalg.norm(ours - theirs, axis=1).mean())


@dataclass
class PairResult:
    kind: str  # the labels' verdict (LabelMotion.kind), or OTHER_DRIVE
    error_px: float | None  # continuous pairs the method answered ok: its error against the labels
    ok: bool
    confidence: float
    reason: str
    seconds: float


@dataclass
class Drive:
    name: str
    strips: list[np.ndarray]
    points: list[np.ndarray]


def load_drives(root: Path, drives: Sequence[str] | None, max_pairs: int | None) -> tuple[list[Drive], list[str]]:
    """The strips of `drives` (None: the validation drives of the training split) in file order,
    at most `max_pairs + 1` consecutive strips from each drive's start; also the files skipped."""
    index = find_strips(root)
    if not index.samples:
        raise ImageMotionBenchError(f"{root}: no labelled PSDet strips found ({len(index.skipped)} files skipped)")
    wanted = list(drives) if drives else list(DEFAULT_VAL_DRIVES)
    try:
        _, selected = split_by_drive(index.samples, wanted)
    except ValueError as exc:
        raise ImageMotionBenchError(str(exc)) from exc
    loaded, skipped = [], []
    for name in wanted:
        samples = [s for s in selected if s.drive == name]
        strips, bad = load_strips(samples if max_pairs is None else samples[:max_pairs + 1])
        loaded.append(Drive(name, [image for _, image, _ in strips], [points for _, _, points in strips]))
        skipped += bad
    return loaded, skipped


def run_estimator(frames: Sequence[np.ndarray], config: ImageMotionConfig) -> list[tuple[ImageMotion, float]]:
    """(motion, seconds of `update`) of every consecutive pair of `frames`, through one
    estimator as the tracker would run it."""
    estimator = ImageMotionEstimator(config)
    estimator.update(frames[0])
    answers = []
    for frame in frames[1:]:
        start = time.perf_counter()
        motion = estimator.update(frame)
        answers.append((motion, time.perf_counter() - start))
    return answers


def measure_drive(drive: Drive, configs: dict[str, ImageMotionConfig]) -> tuple[dict[str, list[PairResult]],
                                                                                 list[LabelMotion]]:
    """Every method's results on one drive, scored against the labels' motion, and that motion."""
    answers = {name: run_estimator(drive.strips, config) for name, config in configs.items()}
    references = []
    for k in range(1, len(drive.strips)):
        said = consensus([answers[name][k - 1][0] for name in configs], drive.points[k])
        references.append(label_motion(drive.points[k - 1], drive.points[k], said))
    results = {}
    for name, pairs in answers.items():
        results[name] = [
            PairResult(reference.kind,
                       motion_error(motion.matrix, reference) if motion.ok and reference.kind == "continuous" else None,
                       motion.ok, motion.confidence, motion.reason, seconds)
            for (motion, seconds), reference in zip(pairs, references, strict=True)]
    return results, references


def summarise(results: Sequence[PairResult]) -> dict[str, Any]:
    """The table row of one method: accuracy on continuous pairs (a refused pair counts as not
    within any bound), how its refusals separate cuts and jumps to another drive from
    continuous pairs, and its time per frame within a drive."""
    continuous = [r for r in results if r.kind == "continuous"]
    cuts = [r for r in results if r.kind == "cut"]
    jumps = [r for r in results if r.kind == OTHER_DRIVE]
    in_drive = [r for r in results if r.kind != OTHER_DRIVE]
    errors = np.array([r.error_px if r.error_px is not None else np.inf for r in continuous])
    answered = errors[np.isfinite(errors)]
    row: dict[str, Any] = {
        "pairs": len(in_drive), "continuous": len(continuous), "cuts": len(cuts), "jumps": len(jumps),
        "ambiguous": sum(r.kind == "ambiguous" for r in results),
        "disputed": sum(r.kind == "disputed" for r in results),
        "unlabelled": sum(r.kind == "unlabelled" for r in results),
        "median_error_px": float(np.median(errors)) if len(errors) else None,
        "median_error_answered_px": float(np.median(answered)) if len(answered) else None,
        "cuts_refused": sum(not r.ok for r in cuts) / len(cuts) if cuts else None,
        "jumps_refused": sum(not r.ok for r in jumps) / len(jumps) if jumps else None,
        "continuous_refused": sum(not r.ok for r in continuous) / len(continuous) if continuous else None,
        "ms_per_frame": float(np.median([r.seconds for r in in_drive]) * 1e3) if in_drive else None,
        "reasons": {},
        "continuous_reasons": {},
    }
    for bound in ERROR_BOUNDS_PX:
        row[f"within_{bound:g}px"] = float((errors <= bound).mean()) if len(errors) else None
    for r in results:
        if r.reason:
            row["reasons"][r.reason] = row["reasons"].get(r.reason, 0) + 1
            if r.kind == "continuous":
                row["continuous_reasons"][r.reason] = row["continuous_reasons"].get(r.reason, 0) + 1
    return row


def other_drive_jumps(drives: Sequence[Drive], config: ImageMotionConfig) -> list[PairResult]:
    """A jump to another place for certain: a strip of one drive, then one of another drive
    (every JUMP_STRIDE-th of each ordered pair of drives, from a fresh start each time)."""
    estimator = ImageMotionEstimator(config)
    results = []
    for first, second in permutations(drives, 2):
        for k in range(0, min(len(first.strips), len(second.strips)), JUMP_STRIDE):
            estimator.reset()
            estimator.update(first.strips[k])
            start = time.perf_counter()
            motion = estimator.update(second.strips[k])
            results.append(PairResult(OTHER_DRIVE, None, motion.ok, motion.confidence, motion.reason,
                                      time.perf_counter() - start))
    return results


def reference_figures(references: Sequence[LabelMotion]) -> dict[str, Any]:
    """How the labels judged the pairs, and how far they scatter once aligned: the floor of the
    error figures."""
    residuals = [m.residual_px for m in references if m.kind == "continuous"]
    kinds = ("continuous", "cut", "ambiguous", "disputed", "unlabelled")
    return {**{kind: sum(m.kind == kind for m in references) for kind in kinds},
            "median_residual_px": float(np.median(residuals)) if residuals else None}


def time_full_frames(config: ImageMotionConfig, frames: Sequence[np.ndarray]) -> dict[str, float]:
    """`update` over consecutive timing frames: median and fastest ms (on a shared machine the
    fastest is the closest to what a quiet core gives)."""
    seconds = [seconds for _, seconds in run_estimator(frames, config)]
    return {"median_ms": float(np.median(seconds) * 1e3), "min_ms": float(np.min(seconds) * 1e3)}


def run_image_motion_bench(root: Path, drives: Sequence[str] | None = None, max_pairs: int | None = None,
                           methods: Sequence[str] = METHODS, image: str | None = None,
                           base: ImageMotionConfig | None = None) -> dict[str, Any]:
    """Every figure of `labcl_bench --image-motion`: one table row per method (with `base`'s
    other settings), overall and per drive, the labels' verdicts and scatter, and the machine."""
    base = (base or ImageMotionConfig()).validate()
    configs = {method: replace(base, method=method).validate() for method in methods}
    loaded, skipped = load_drives(root, drives, max_pairs)
    usable = [d for d in loaded if len(d.strips) >= 2]
    if not usable:
        raise ImageMotionBenchError("no drive has two consecutive strips to compare")
    full = timing_frames(bench_image(image))
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)  # the figure asked for is one core's
    try:
        measured = {drive.name: measure_drive(drive, configs) for drive in usable}
        jumps = {method: other_drive_jumps(usable, config) for method, config in configs.items()}
        full_ms = {method: time_full_frames(config, full) for method, config in configs.items()}
    finally:
        cv2.setNumThreads(threads)
    rows = {}
    for method in methods:
        by_drive = {name: results[method] for name, (results, _) in measured.items()}
        rows[method] = {**summarise([r for results in by_drive.values() for r in results] + jumps[method]),
                        "ms_per_600px_frame": full_ms[method]["median_ms"],
                        "ms_per_600px_frame_min": full_ms[method]["min_ms"],
                        "drives": {name: summarise(results) for name, results in by_drive.items()}}
    return {
        "drives": [{"name": d.name, "strips": len(d.strips)} for d in loaded],
        "skipped": skipped,
        "config": {k: v for k, v in vars(base).items() if k != "method"},
        "default_method": ImageMotionConfig().method,
        "labels": reference_figures([m for _, references in measured.values() for m in references]),
        "methods": rows,
        "machine": {"cpu": cpu_name(), "platform": platform.platform(), "opencv": cv2.__version__,
                    "opencv_threads": 1},
    }
