"""Raw against tracked, frame by frame, on consecutive frames: PSDet drives (image motion, since
PSDet has no odometry) and drive bags with odometry and world IDs (labcl_synth --sequence).

Both outputs of the one `TrackingPipeline` are scored alike per frame (the tracks inside each
image, as `labcl_replay --track-pred-dir` writes them), so the paired bootstrap of
labcl_ros.evaluation.compare tells whether tracking finds more than the frames' noise. On bags
whose labels carry world IDs, the tracked slots and junctions are also scored as multi-object
tracks with py-motmetrics (MOTA, MOTP, IDF1, ID switches). No ROS imports.
"""

from __future__ import annotations

import sys
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import motmetrics
import numpy as np
from tqdm import tqdm

from labcl_ros.config import DetectorConfig
from labcl_ros.data.labels import GroundTruth, LabelError, parse_label
from labcl_ros.data.psdet import StripSample, from_canvas, load_strips, to_canvas
from labcl_ros.evaluation.matching import EvalConfig, slot_ends
from labcl_ros.evaluation.metrics import ImageResult, evaluate_image
from labcl_ros.evaluation.positions import PositionConfig, PositionResult, match_positions
from labcl_ros.evaluation.runs import DetectorOptions, EvalError, ModelUsed, StripSelection, chunks, make_detector
from labcl_ros.tracking.config import TrackingConfig
from labcl_ros.tracking.pipeline import TrackingPipeline
from labcl_ros.tracking.tracker import TracksInImage

PSDET_FRAME_RATE_HZ = 10.0  # PSDet has no stamps; its drives are video at about this rate
NS = 1_000_000_000
MOT_MAX_DISTANCE_PX = 10.0  # the PS2.0 tolerance, at the 600 px scale
MOT_METRICS = ("mota", "motp", "idf1", "num_switches", "num_objects", "num_unique_objects", "num_false_positives",
               "num_misses", "mostly_tracked", "num_fragmentations")


@dataclass
class TrackedRun:
    """Per frame, the raw and the tracked results (the same frames in the same order), what the
    ego-motion was made of, and how often the tracks started again."""

    raw: list[ImageResult] | list[PositionResult]
    tracked: list[ImageResult] | list[PositionResult]
    skipped: list[str]
    model: ModelUsed
    motion_sources: Counter = field(default_factory=Counter)
    resets: int = 0
    mot: dict[str, dict[str, float]] = field(default_factory=dict)  # kind -> py-motmetrics summary
    position_config: PositionConfig | None = None


def consecutive_per_drive(samples: Sequence[StripSample], per_drive: int | None) -> list[StripSample]:
    """Each drive's strips in frame order, the first `per_drive` of each: tracking needs
    consecutive frames (labcl_eval's spread-out selection would make every step a cut)."""
    by_drive: dict[str, list[StripSample]] = {}
    for sample in samples:
        by_drive.setdefault(sample.drive, []).append(sample)
    ordered = []
    for drive in sorted(by_drive):
        frames = sorted(by_drive[drive], key=lambda s: s.image_path.name)
        ordered += frames[:per_drive] if per_drive is not None else frames
    return ordered


def _summarise_pipeline(run: TrackedRun, pipeline: TrackingPipeline) -> None:
    run.motion_sources.update(pipeline.ego_motion.sources)
    run.resets += pipeline.tracker.resets


def track_strips(selection: StripSelection, options: DetectorOptions, detector_config: DetectorConfig,
                 tracking: TrackingConfig, config: EvalConfig, per_drive: int | None = None) -> TrackedRun:
    """Each drive's consecutive strips, placed in the canvas as `detect_and_score_strips` places
    them, through one tracker per drive; raw and tracked junctions scored by position."""
    position_config = PositionConfig(boundary=detector_config.decode.boundary)
    position_config.validate()
    detector, _, model = make_detector(options, detector_config, config.sweep_floor)
    samples = consecutive_per_drive(selection.samples, per_drive)
    run = TrackedRun([], [], list(selection.skipped), model, position_config=position_config)
    drives = sorted({s.drive for s in samples})
    with tqdm(total=len(samples), desc="track", unit="strip", disable=None, file=sys.stderr) as progress:
        for drive in drives:
            pipeline = TrackingPipeline(detector_config, tracking)
            frames = [s for s in samples if s.drive == drive]
            for number, batch in enumerate(chunks(frames, options.batch_size)):
                loaded, bad = load_strips(list(batch))
                run.skipped.extend(bad)
                placed = [to_canvas(image, points, sample.side)[0] for sample, image, points in loaded]
                found = detector.detect_batch(placed, pipeline.candidate_config)
                for k, ((sample, _, points), canvas, candidates) in enumerate(zip(loaded, placed, found)):
                    stamp = int(round((number * options.batch_size + k) * NS / PSDET_FRAME_RATE_HZ))
                    result = pipeline.step(candidates, canvas, stamp)
                    name = f"{sample.drive}/{sample.image_path.stem}"
                    tracked = result.tracks.in_image(detector_config).junctions
                    for out, junctions in ((run.raw, result.detection.junctions), (run.tracked, tracked)):
                        u, v = from_canvas(junctions.x, junctions.y, sample.side)
                        out.append(match_positions(np.stack([u, v], axis=1), junctions.score, points,
                                                   position_config, name, sample.drive))
                progress.update(len(batch))
            _summarise_pipeline(run, pipeline)
    if not run.raw:
        raise EvalError(f"no strip could be scored ({len(run.skipped)} files skipped)")
    return run


class _MotAccumulators:
    """py-motmetrics accumulators of the tracked junctions and slots against the labels' world IDs."""

    def __init__(self) -> None:
        self.junctions = motmetrics.MOTAccumulator(auto_id=True)
        self.slots = motmetrics.MOTAccumulator(auto_id=True)

    def add(self, label: dict, truth: GroundTruth, tracks: TracksInImage, image_size: tuple[int, int]) -> None:
        scale = np.array(image_size, dtype=np.float64)
        self.junctions.update(list(label["mark_ids"]), tracks.junction_ids.tolist(),
                              _distances(truth.junctions.xy * scale, tracks.junctions.xy * scale))
        truth_ends = slot_ends(truth.junctions, truth.slots).reshape(-1, 2, 2) * scale
        track_ends = slot_ends(tracks.junctions, tracks.slots.pairs).reshape(-1, 2, 2) * scale
        # A slot's distance is its farther entrance end's: both ends must be within the tolerance.
        gap = (np.linalg.norm(truth_ends[:, None] - track_ends[None], axis=3).max(axis=2)
               if len(truth_ends) and len(track_ends) else np.zeros((len(truth_ends), len(track_ends))))
        self.slots.update(list(label["slot_ids"]), tracks.slot_ids.tolist(),
                          np.where(gap <= MOT_MAX_DISTANCE_PX, gap, np.nan))

    def summary(self) -> dict[str, dict[str, float]]:
        metrics = motmetrics.metrics.create()
        out = {}
        for kind, accumulator in (("junctions", self.junctions), ("slots", self.slots)):
            frame = metrics.compute(accumulator, metrics=list(MOT_METRICS), name=kind)
            out[kind] = {name: float(frame[name].iloc[0]) for name in MOT_METRICS}
        return out


def _distances(truth: np.ndarray, predicted: np.ndarray) -> np.ndarray:
    gap = np.linalg.norm(truth[:, None, :] - predicted[None, :, :], axis=2) if len(truth) and len(predicted) \
        else np.zeros((len(truth), len(predicted)))
    return np.where(gap <= MOT_MAX_DISTANCE_PX, gap, np.nan)


def track_bag(bag_path: Path, options: DetectorOptions, detector_config: DetectorConfig,
              tracking: TrackingConfig, config: EvalConfig, odom_topic: str | None = None) -> TrackedRun:
    """A bag's frames in order through the tracker, its odometry fed in recorded order (as
    labcl_replay does); each labelled frame scored raw and tracked by the PS2.0 protocol, and,
    where its labels carry world IDs (`mark_ids`, `slot_ids`), the tracks by py-motmetrics."""
    from labcl_ros.bag.odometry import OdometryFeed, read_odometry
    from labcl_ros.bag.reader import BagError, ImageBag

    detector, _, model = make_detector(options, detector_config, config.sweep_floor)
    try:
        odometry = read_odometry(bag_path, odom_topic) if tracking.enabled else None
    except BagError as exc:
        raise EvalError(str(exc)) from exc
    pipeline = TrackingPipeline(detector_config, tracking)
    run = TrackedRun([], [], [], model)
    mot = _MotAccumulators()
    with_ids = True
    feed = OdometryFeed(odometry, pipeline.add_odometry)
    try:
        with ImageBag(bag_path) as bag:
            for frame in tqdm(bag.frames(), total=bag.frame_count, desc="track", unit="frame", disable=None,
                              file=sys.stderr):
                feed.until(frame.log_time)
                candidates = detector.detect(frame.image, pipeline.candidate_config)
                result = pipeline.step(candidates, frame.image, frame.stamp_ns)
                if frame.label is None:
                    continue
                height, width = frame.image.shape[:2]
                name = frame.stem or f"{frame.sec}_{frame.nanosec:09d}"
                try:
                    truth = parse_label(frame.label, (width, height), name)
                except LabelError as exc:
                    run.skipped.append(f"{name}: {exc}")
                    continue
                raw = result.detection
                tracked = result.tracks.in_image(detector_config)
                run.raw.append(evaluate_image(name, raw.junctions, raw.slots.pairs, raw.slots.score, truth, config,
                                              bag_path.name))
                run.tracked.append(evaluate_image(name, tracked.junctions, tracked.slots.pairs, tracked.slots.score,
                                                  truth, config, bag_path.name))
                with_ids &= "mark_ids" in frame.label and "slot_ids" in frame.label
                if with_ids:
                    mot.add(frame.label, truth, tracked, (width, height))
    except BagError as exc:
        raise EvalError(str(exc)) from exc
    if not run.raw:
        raise EvalError(f"{bag_path}: no labelled frame could be scored ({len(run.skipped)} skipped)")
    _summarise_pipeline(run, pipeline)
    if with_ids:
        run.mot = mot.summary()
    return run

