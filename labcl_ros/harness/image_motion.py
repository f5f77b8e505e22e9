"""How well each image-motion method measures the car's motion on real PSDet drives, behind
`labcl_bench --image-motion`.

PSDet has no odometry, so the reference is the labels: a junction is a fixed point on the
ground, so the motion between two consecutive labelled strips is the rigid motion that best
aligns their label points (a search over the translations that pair any two points, then a
least-squares rotation and translation on the points it matches). A pair whose labels cannot be
aligned that way is a cut to another place. A method's error on a continuous pair is the mean
distance, over the matched label points, between where its motion and the labels' motion put
them; labels scatter by a few pixels from frame to frame, which the fit averages but does not
remove, so a few pixels of error is the floor this reference can show.

Each method runs as the tracker runs it: one `ImageMotionEstimator` per drive, fed the strips in
file order (the 192 x 600 frame the labels are in), with the pairs' times taken around `update`.
"""

from __future__ import annotations

import platform
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from labcl_ros.cpu_features import cpu_name
from labcl_ros.data.psdet import DEFAULT_VAL_DRIVES, STRIP_HEIGHT, find_strips, load_strip, split_by_drive
from labcl_ros.harness.inference import bench_image
from labcl_ros.tracking.image_motion import METHODS, ImageMotionConfig, ImageMotionEstimator

# Labels of one junction in two frames lie this close once aligned.
LABEL_GATE_PX = 12.0
# Largest motion between consecutive strips the label search considers: the validation drives
# move up to about 95 px a frame (Grass/..._cd_L).
LABEL_MAX_SHIFT_PX = 120.0
# A pair whose labels cannot be aligned is a cut only when both frames have this many points.
MIN_CUT_POINTS = 3
# Label points this close to the top or bottom edge may leave the view in the next frame.
EDGE_MARGIN_PX = 10.0
ERROR_BOUNDS_PX = (3.0, 5.0)
# The 600 x 600 timing frames: the scene moves this much a frame (pixels, pixels, rad), starting
# over every 10 frames (a jump, as PSDet's cuts).
TIMING_STEP = (3.0, 12.0, 0.01)
TIMING_RESTART = 10
TIMING_FRAMES = 60


class ImageMotionBenchError(RuntimeError):
    """A problem with the benchmark's input that ends the run with one message."""


@dataclass(frozen=True)
class LabelMotion:
    """The labels' motion between two strips."""

    kind: str  # "continuous", "cut" (cannot be aligned), "ambiguous" or "unlabelled" (fewer than two points)
    matrix: np.ndarray | None = None  # continuous: 2 x 3, [u_prev, v_prev] = matrix @ [u_curr, v_curr, 1]
    matched: np.ndarray | None = None  # continuous: (K, 2) current-frame points it matched
    residual_px: float = float("nan")  # continuous: median distance of the matched points after the fit


def _rigid_least_squares(curr: np.ndarray, prev: np.ndarray) -> np.ndarray:
    """Rotation + translation taking `curr` onto `prev` in the least-squares sense (2-D Kabsch)."""
    mean_c, mean_p = curr.mean(axis=0), prev.mean(axis=0)
    a, b = curr - mean_c, prev - mean_p
    angle = np.arctan2((a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]).sum(), (a * b).sum())
    rotation = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    return np.hstack([rotation, (mean_p - rotation @ mean_c)[:, None]])


def _matches(matrix: np.ndarray, prev: np.ndarray, curr: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(hit mask over curr, index of each curr point's nearest prev point, its distance)."""
    mapped = curr @ matrix[:, :2].T + matrix[:, 2]
    distances = np.linalg.norm(mapped[:, None, :] - prev[None, :, :], axis=2)
    distance = distances.min(axis=1)
    return distance <= LABEL_GATE_PX, distances.argmin(axis=1), distance


def _fit(prev: np.ndarray, curr: np.ndarray, shift: np.ndarray) -> np.ndarray | None:
    """From a translation, the rigid fit on the points it matches, twice; None when it keeps
    fewer than two matches or fewer than half the current points that stay in view."""
    matrix = np.array([[1.0, 0.0, shift[0]], [0.0, 1.0, shift[1]]])
    for _ in range(2):
        hits, index, _ = _matches(matrix, prev, curr)
        if hits.sum() < 2:
            return None
        matrix = _rigid_least_squares(curr[hits], prev[index[hits]])
    hits, _, _ = _matches(matrix, prev, curr)
    mapped_v = curr[:, 0] * matrix[1, 0] + curr[:, 1] * matrix[1, 1] + matrix[1, 2]
    in_view = (mapped_v >= EDGE_MARGIN_PX) & (mapped_v <= STRIP_HEIGHT - EDGE_MARGIN_PX)
    return matrix if hits.sum() >= max(2, 0.5 * in_view.sum()) else None


def label_motion(prev: np.ndarray, curr: np.ndarray) -> LabelMotion:
    """The rigid motion aligning `curr`'s label points with `prev`'s.

    Every translation (up to LABEL_MAX_SHIFT_PX) that puts one current point on one previous
    point is a candidate, refined by a rigid fit on the points it matches. Slots repeat, so a
    motion and the motion one slot spacing away fit alike; only motions shorter than half the
    spacing (less the gate) are unambiguous. Verdicts: "continuous" (one best alignment in that
    range), "ambiguous" (alignments only beyond it, or rivals within one match of the best),
    "cut" (no alignment at all, with MIN_CUT_POINTS in each frame), "unlabelled" (fewer than two
    points in either frame)."""
    if len(prev) < 2 or len(curr) < 2:
        return LabelMotion("unlabelled")
    shifts = (prev[None, :, :] - curr[:, None, :]).reshape(-1, 2)
    shifts = shifts[np.linalg.norm(shifts, axis=1) <= LABEL_MAX_SHIFT_PX]
    fits = [m for m in (_fit(prev, curr, shift) for shift in shifts) if m is not None]
    if not fits:
        # Two points, one leaving the view, cannot tell a cut from the next frame.
        return LabelMotion("cut" if min(len(prev), len(curr)) >= MIN_CUT_POINTS else "ambiguous")
    gaps = np.linalg.norm(prev[:, None, :] - prev[None, :, :], axis=2) + np.diag(np.full(len(prev), np.inf))
    reach = float(np.median(gaps.min(axis=1))) / 2.0 - LABEL_GATE_PX
    fits = [m for m in fits if np.linalg.norm(m[:, 2]) <= reach]
    counts = [int(_matches(m, prev, curr)[0].sum()) for m in fits]
    # Alignments that match all but one of the best one's points are rivals: at the edges a
    # point leaving the view decides by one match.
    distinct: list[np.ndarray] = []
    for k in np.argsort(counts, kind="stable")[::-1]:
        if counts[k] >= max(counts) - 1 and all(np.linalg.norm(fits[k][:, 2] - d[:, 2]) > LABEL_GATE_PX
                                                for d in distinct):
            distinct.append(fits[k])
    if len(distinct) != 1:
        return LabelMotion("ambiguous")
    matrix = distinct[0]
    hits, _, distance = _matches(matrix, prev, curr)
    return LabelMotion("continuous", matrix, curr[hits], float(np.median(distance[hits])))


def drive_label_motions(points: Sequence[np.ndarray]) -> list[LabelMotion]:
    """The labels' motion of every consecutive pair of a drive."""
    return [label_motion(points[k - 1], points[k]) for k in range(1, len(points))]


def motion_error(matrix: np.ndarray, reference: LabelMotion) -> float:
    """Mean distance between where `matrix` and the labels' motion put the matched points."""
    points = reference.matched
    ours = points @ matrix[:, :2].T + matrix[:, 2]
    theirs = points @ reference.matrix[:, :2].T + reference.matrix[:, 2]
    return float(np.linalg.norm(ours - theirs, axis=1).mean())


@dataclass
class PairResult:
    kind: str  # the labels' verdict: LabelMotion.kind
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
        if max_pairs is not None:
            samples = samples[:max_pairs + 1]
        drive = Drive(name, [], [])
        for sample in samples:
            try:
                image, points = load_strip(sample)
            except (OSError, ValueError) as exc:  # ImageError and LabelError are ValueErrors
                skipped.append(str(exc))
                continue
            drive.strips.append(image)
            drive.points.append(points)
        loaded.append(drive)
    return loaded, skipped


def measure_drive(drive: Drive, config: ImageMotionConfig) -> list[PairResult]:
    """Every consecutive pair of one drive, through one estimator as the tracker would run it."""
    references = drive_label_motions(drive.points)
    estimator = ImageMotionEstimator(config)
    estimator.update(drive.strips[0])
    results = []
    for k in range(1, len(drive.strips)):
        start = time.perf_counter()
        motion = estimator.update(drive.strips[k])
        seconds = time.perf_counter() - start
        reference = references[k - 1]
        error = motion_error(motion.matrix, reference) if motion.ok and reference.kind == "continuous" else None
        results.append(PairResult(reference.kind, error, motion.ok, motion.confidence, motion.reason, seconds))
    return results


def summarise(results: Sequence[PairResult]) -> dict[str, Any]:
    """The table row of one method: accuracy on continuous pairs (a refused pair counts as not
    within any bound), how its refusals separate cuts from continuous pairs, and its time."""
    continuous = [r for r in results if r.kind == "continuous"]
    cuts = [r for r in results if r.kind == "cut"]
    errors = np.array([r.error_px if r.error_px is not None else np.inf for r in continuous])
    answered = errors[np.isfinite(errors)]
    row: dict[str, Any] = {
        "pairs": len(results), "continuous": len(continuous), "cuts": len(cuts),
        "ambiguous": sum(r.kind == "ambiguous" for r in results),
        "unlabelled": sum(r.kind == "unlabelled" for r in results),
        "median_error_px": float(np.median(errors)) if len(errors) else None,
        "median_error_answered_px": float(np.median(answered)) if len(answered) else None,
        "cuts_refused": sum(not r.ok for r in cuts) / len(cuts) if cuts else None,
        "continuous_refused": sum(not r.ok for r in continuous) / len(continuous) if continuous else None,
        "ms_per_frame": float(np.median([r.seconds for r in results]) * 1e3) if results else None,
        "reasons": {},
    }
    for bound in ERROR_BOUNDS_PX:
        row[f"within_{bound:g}px"] = float((errors <= bound).mean()) if len(errors) else None
    for r in results:
        if r.reason:
            row["reasons"][r.reason] = row["reasons"].get(r.reason, 0) + 1
    return row


def reference_scatter(drives: Sequence[Drive]) -> dict[str, float | int]:
    """How far the labels themselves scatter once aligned: the floor of the error figures."""
    residuals = [m.residual_px for drive in drives for m in drive_label_motions(drive.points)
                 if m.kind == "continuous"]
    return {"pairs": len(residuals), "median_residual_px": float(np.median(residuals)) if residuals else float("nan")}


def timing_frames(image: np.ndarray, count: int = TIMING_FRAMES) -> list[np.ndarray]:
    """`image` moved a little further each frame (rotation about its centre and a shift), the
    way a 600 x 600 around-view moves while the car drives; uncovered corners stay black."""
    height, width = image.shape[:2]
    dx, dy, angle = TIMING_STEP
    frames = []
    for k in range(count):
        step = k % TIMING_RESTART
        matrix = cv2.getRotationMatrix2D(((width - 1) / 2, (height - 1) / 2), np.degrees(angle * step), 1.0)
        matrix[:, 2] += (dx * step, dy * step)
        frames.append(cv2.warpAffine(image, matrix, (width, height)))
    return frames


def time_full_frames(config: ImageMotionConfig, frames: Sequence[np.ndarray]) -> float:
    """Median ms of `update` over consecutive timing frames."""
    estimator = ImageMotionEstimator(config)
    estimator.update(frames[0])
    seconds = []
    for frame in frames[1:]:
        start = time.perf_counter()
        estimator.update(frame)
        seconds.append(time.perf_counter() - start)
    return float(np.median(seconds) * 1e3)


def run_image_motion_bench(root: Path, drives: Sequence[str] | None = None, max_pairs: int | None = None,
                           methods: Sequence[str] = METHODS, image: str | None = None,
                           base: ImageMotionConfig | None = None) -> dict[str, Any]:
    """Every figure of `labcl_bench --image-motion`: one table row per method (and `base`'s
    settings otherwise), the labels' own scatter and the machine."""
    base = (base or ImageMotionConfig()).validate()
    loaded, skipped = load_drives(root, drives, max_pairs)
    usable = [d for d in loaded if len(d.strips) >= 2]
    if not usable:
        raise ImageMotionBenchError("no drive has two consecutive strips to compare")
    full = timing_frames(bench_image(image))
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)  # the figure asked for is one core's
    try:
        rows = _rows(usable, methods, base, full)
    finally:
        cv2.setNumThreads(threads)
    return {
        "drives": [{"name": d.name, "strips": len(d.strips)} for d in loaded],
        "skipped": skipped,
        "config": {k: v for k, v in vars(base).items() if k != "method"},
        "default_method": ImageMotionConfig().method,
        "label_scatter": reference_scatter(usable),
        "methods": rows,
        "machine": {"cpu": cpu_name(), "platform": platform.platform(), "opencv": cv2.__version__,
                    "opencv_threads": 1},
    }


def _rows(drives: Sequence[Drive], methods: Sequence[str], base: ImageMotionConfig,
          full: Sequence[np.ndarray]) -> dict[str, Any]:
    """Each method's table row (`base` otherwise), overall and per drive."""
    rows = {}
    for method in methods:
        config = replace(base, method=method).validate()
        by_drive = {drive.name: measure_drive(drive, config) for drive in drives}
        rows[method] = {**summarise([r for results in by_drive.values() for r in results]),
                        "ms_per_600px_frame": time_full_frames(config, full),
                        "drives": {name: summarise(results) for name, results in by_drive.items()}}
    return rows
