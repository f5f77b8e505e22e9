"""What tracking costs: the tracker alone on a synthetic stream (`labcl_bench --tracking`), and the
tracking stages of the node's per-frame work (motion estimate, association and fusion, the track
messages) for `labcl_bench`'s stage table.

The stream is a synthetic drive (`labcl_ros.data.synth.drive`): its labels, seen as a detector
sees them (misses, scatter, false junctions, some under the operating threshold), give the
detections; its true poses give the odometry; its rendered 600 x 600 views give the images the
image ego-motion runs on. Timings are per call, summarised by median and 95th percentile.
"""

from __future__ import annotations

import platform
import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace
from typing import Any

import cv2
import numpy as np

from labcl_ros.config import DetectorConfig
from labcl_ros.cpu_features import cpu_name
from labcl_ros.data.labels import parse_label
from labcl_ros.data.synth.drive import IMAGE_SIZE, Drive, DriveConfig, make_drive
from labcl_ros.detector import Detection, Detector, image_slots
from labcl_ros.harness.stages import Timing
from labcl_ros.structures import Junctions
from labcl_ros.tracking.config import TrackingConfig
from labcl_ros.tracking.ego_motion import Motion
from labcl_ros.tracking.pipeline import FrameResult, TrackingPipeline
from labcl_ros.tracking.se2 import between
from labcl_ros.tracking.tracker import TrackedFrame, Tracker
from labcl_ros.vehicle_frame import VehicleFrame

VIEW = (IMAGE_SIZE, IMAGE_SIZE)
NS = 1_000_000_000
# Live tracks (junctions and slots) are reported in bands of this width: the cost grows with them.
TRACK_BAND = 10
TARGET_TRACKER_MS = 1.0  # the issue's: the tracker within 1 ms at 30 tracks
TARGET_TRACKS = 30
DRIVE_SEED = 3  # a drive whose stream holds 18 to 35 live tracks (27 at the median)
# The node benchmark's frames: a drive this long at most, sent over and over.
MAX_NODE_FRAMES = 60
# A given image as timing frames: it moves this much a frame (pixels, pixels, rad), starting
# over every 10 frames (a jump, as PSDet's cuts).
TIMING_STEP = (3.0, 12.0, 0.01)
TIMING_RESTART = 10
TIMING_FRAMES = 60


class TrackingBenchError(RuntimeError):
    """A problem with the benchmark's input that ends the run with one message."""


@dataclass(frozen=True)
class DetectorStandIn:
    """How the synthetic detections differ from the labels, after what real drives show: about
    three junctions in four found, one in six false, a few pixels of scatter."""

    recall: float = 0.75
    false_per_frame: float = 1.5  # Poisson mean, anywhere in the view
    scatter_px: float = 3.0
    weak_share: float = 0.3  # found junctions scored under the operating threshold (0.98)
    strong_score: float = 0.99
    weak_score: float = 0.7


@dataclass(frozen=True)
class TrackingBenchOptions:
    frames: int = 300  # of the drive, for the tracker alone and the pipeline on odometry
    image_frames: int = 60  # rendered, for the pipeline on image motion
    warmup: int = 10
    seed: int = DRIVE_SEED
    rate_hz: float = 10.0
    speed: float = 3.0
    stand_in: DetectorStandIn = DetectorStandIn()

    def validate(self) -> TrackingBenchOptions:
        if self.frames < 2 or self.image_frames < 2:
            raise TrackingBenchError(f"frames and image frames must be at least 2, got {self.frames} and "
                                     f"{self.image_frames}")
        if not 0 <= self.warmup < min(self.frames, self.image_frames):
            raise TrackingBenchError(f"the warm-up ({self.warmup}) must be shorter than the stream")
        return self


@dataclass(frozen=True)
class StreamFrame:
    stamp_ns: int
    pose: np.ndarray  # true base_link in the drive's world: the odometry
    detection: Detection  # down to the candidate threshold, as the detector would give it


def drive_poses(drive: Drive) -> tuple[np.ndarray, np.ndarray]:
    """Stamps (ns) and true poses of every frame of `drive`."""
    times = drive.frame_times
    return np.round(times * NS).astype(np.int64), drive.trajectory.poses(times)


def seen_by_detector(label: dict, stand_in: DetectorStandIn, rng: np.random.Generator,
                     config: DetectorConfig) -> Detection:
    """A drive label's junctions as the detector finds them, with the slots its rules infer."""
    truth = parse_label(label, VIEW).junctions
    found = np.nonzero(rng.random(len(truth)) < stand_in.recall)[0]
    false = int(rng.poisson(stand_in.false_per_frame))
    scatter = rng.normal(0.0, stand_in.scatter_px / IMAGE_SIZE, (2, len(found)))
    boundary = config.decode.boundary
    x = np.concatenate([truth.x[found] + scatter[0], rng.uniform(boundary, 1 - boundary, false)])
    y = np.concatenate([truth.y[found] + scatter[1], rng.uniform(boundary, 1 - boundary, false)])
    score = np.concatenate([np.where(rng.random(len(found)) < stand_in.weak_share, stand_in.weak_score,
                                     stand_in.strong_score), np.full(false, stand_in.strong_score)])
    junctions = Junctions(x, y, np.concatenate([truth.direction[found], rng.uniform(-np.pi, np.pi, false)]),
                          np.concatenate([truth.shape[found], rng.integers(0, 2, false)]), score)
    return Detection(junctions, image_slots(junctions, VIEW, config), VIEW)


def synthetic_stream(drive: Drive, stand_in: DetectorStandIn, config: DetectorConfig,
                     seed: int = 0) -> list[StreamFrame]:
    """Every frame of `drive` as detections (no images rendered)."""
    rng = np.random.default_rng(seed)
    stamps, poses = drive_poses(drive)
    return [StreamFrame(int(stamp), pose, seen_by_detector(drive.label(pose), stand_in, rng, config))
            for stamp, pose in zip(stamps, poses)]


def timing_summary(seconds: Sequence[float]) -> dict[str, float]:
    return Timing.of(seconds).as_dict()


def tracker_alone(stream: Sequence[StreamFrame], config: DetectorConfig, tracking: TrackingConfig,
                  warmup: int) -> dict[str, Any]:
    """`Tracker.update` per frame, the motion from the true poses: its time and the live tracks
    it held after each call, overall and per band of live tracks."""
    tracker = Tracker(tracking, config)
    threshold = config.decode.score_threshold
    inputs = []
    for frame in stream:
        vehicle = VehicleFrame.from_detection(frame.detection, config)
        confirming = frame.detection.junctions.score >= threshold
        inputs.append((vehicle, confirming, confirming[vehicle.slot_a] & confirming[vehicle.slot_b]))
    seconds, live = [], []
    previous = None
    for frame, (vehicle, confirming, confirming_slots) in zip(stream, inputs):
        motion = (Motion(None, "", reason="first_frame") if previous is None
                  else Motion(between(previous, frame.pose), "odometry"))
        previous = frame.pose
        started = time.perf_counter()
        tracker.update(vehicle, confirming, confirming_slots, frame.stamp_ns, motion)
        seconds.append(time.perf_counter() - started)
        live.append(tracker.live_tracks)
    seconds, live = np.array(seconds[warmup:]), np.array(live[warmup:])
    bands = {}
    for low in range(0, int(live.max()) + 1, TRACK_BAND):
        inside = (live >= low) & (live < low + TRACK_BAND)
        if inside.any():
            bands[f"{low}-{low + TRACK_BAND - 1}"] = {**timing_summary(seconds[inside]),
                                                      "median_tracks": float(np.median(live[inside]))}
    return {"update_ms": timing_summary(seconds), "live_tracks": _spread(live), "by_live_tracks": bands,
            "resets": tracker.resets}


def _spread(values: np.ndarray) -> dict[str, float]:
    return {"median": float(np.median(values)), "min": int(values.min()), "max": int(values.max())}


def pipeline_stream(stream: Sequence[StreamFrame], config: DetectorConfig, tracking: TrackingConfig,
                    images: Sequence[np.ndarray] | None, warmup: int) -> tuple[dict[str, Any], list[FrameResult]]:
    """`TrackingPipeline.step` per frame without the detector: on odometry from the true poses
    (`images` None), or on the image motion of `images`, one per frame. The figures, and the
    results after the warm-up."""
    source = "odometry" if images is None else "image"
    pipeline = TrackingPipeline(config, replace(tracking, motion_source=source))
    blank = np.zeros((*VIEW, 3), np.uint8)  # odometry: the image is held, never read
    steps, results, live = [], [], []
    for k, frame in enumerate(stream):
        if images is None:
            pipeline.add_odometry(frame.stamp_ns, *frame.pose)
        started = time.perf_counter()
        results.append(pipeline.step(frame.detection, blank if images is None else images[k], frame.stamp_ns))
        steps.append(time.perf_counter() - started)
        live.append(pipeline.tracker.live_tracks)
    kept = results[warmup:]
    return {"motion_source": source, "frames": len(kept), "step_ms": timing_summary(steps[warmup:]),
            "stages_ms": stage_timings(kept), "motion_from": motion_sources(kept),
            "live_tracks": _spread(np.array(live[warmup:])), "resets": pipeline.tracker.resets}, kept


def stage_timings(results: Sequence[FrameResult]) -> dict[str, dict[str, float]]:
    """The pipeline's own timings of the motion estimate and of the tracker, per frame."""
    return {name: timing_summary([r.timings[name] for r in results]) for name in ("motion", "tracking")}


def motion_sources(results: Sequence[FrameResult]) -> dict[str, int]:
    """Frames per motion source ('unknown' where there was none)."""
    return dict(Counter(result.motion.source or "unknown" for result in results))


def track_message_builder() -> Callable[[TrackedFrame], None] | str:
    """The four track messages of one frame as the node builds them, or why they cannot be built."""
    try:
        from std_msgs.msg import Header

        from labcl_ros.ros.messages import TRACK_MESSAGES
    except ImportError as exc:
        return f"not measured: ROS messages cannot be imported ({exc})"
    header = Header(frame_id="base_link")

    def build(tracks: TrackedFrame) -> None:
        for _, _, make in TRACK_MESSAGES:
            make(tracks, header)

    return build


def time_track_messages(results: Sequence[FrameResult]) -> dict[str, float] | str:
    build = track_message_builder()
    if isinstance(build, str):
        return build
    seconds = []
    for result in results:
        started = time.perf_counter()
        build(result.tracks)
        seconds.append(time.perf_counter() - started)
    return timing_summary(seconds)


def rendered_images(drive: Drive, count: int) -> list[np.ndarray]:
    return [drive.frame(index).image for index in range(count)]


def drive_frames(count: int, rate_hz: float, seed: int = DRIVE_SEED) -> list[np.ndarray]:
    """`count` consecutive 600 x 600 views of a synthetic drive at `rate_hz`."""
    return rendered_images(make_drive(DriveConfig(frames=count, seed=seed, rate_hz=rate_hz)), count)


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


def node_tracking_stages(detector: Detector, frames: Sequence[np.ndarray], rate_hz: float, runs: int,
                         warmup: int) -> dict[str, Any]:
    """The node's per-frame work with tracking on (its default), in this process as its worker
    does it: detection down to the candidate threshold, the motion estimate (image motion: the
    node without odometry), association and fusion, and the four track messages. `frames` are
    taken in turn, over and over, stamped at `rate_hz`."""
    pipeline = TrackingPipeline(detector.config, TrackingConfig())
    build = track_message_builder()
    detect, results, messages, live = [], [], [], []
    for k in range(warmup + runs):
        image = frames[k % len(frames)]
        started = time.perf_counter()
        candidates = detector.detect(image, pipeline.candidate_config)
        detected = time.perf_counter()
        result = pipeline.step(candidates, image, round(k * NS / rate_hz))
        built = time.perf_counter()
        if not isinstance(build, str):
            build(result.tracks)
        if k >= warmup:
            detect.append(detected - started)
            messages.append(time.perf_counter() - built)
            results.append(result)
            live.append(pipeline.tracker.live_tracks)
    return {"stages_ms": {"detect_candidates": timing_summary(detect), **stage_timings(results)},
            "track_messages_ms": build if isinstance(build, str) else timing_summary(messages),
            "frames": len(frames), "live_tracks": _spread(np.array(live)), "motion_from": motion_sources(results),
            "resets": pipeline.tracker.resets}


def run_tracking_bench(options: TrackingBenchOptions | None = None) -> dict[str, Any]:
    """Every figure of `labcl_bench --tracking`."""
    options = (options or TrackingBenchOptions()).validate()
    config, tracking = DetectorConfig(), TrackingConfig()
    try:
        drive = make_drive(DriveConfig(frames=max(options.frames, options.image_frames), seed=options.seed,
                                       rate_hz=options.rate_hz, speed=options.speed))
    except ValueError as exc:
        raise TrackingBenchError(str(exc)) from exc
    stream = synthetic_stream(drive, options.stand_in, config, options.seed)
    images = rendered_images(drive, options.image_frames)
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)  # one core's figure, as the node's worker thread gives it
    try:
        alone = tracker_alone(stream[:options.frames], config, tracking, options.warmup)
        on_odometry, results = pipeline_stream(stream[:options.frames], config, tracking, None, options.warmup)
        on_images, _ = pipeline_stream(stream[:options.image_frames], config, tracking, images, options.warmup)
    finally:
        cv2.setNumThreads(threads)
    found = [len(f.detection.junctions) for f in stream[:options.frames]]
    return {
        "stream": {"drive_frames": options.frames, "image_frames": options.image_frames, "seed": options.seed,
                   "rate_hz": options.rate_hz, "speed_m_s": options.speed, "warmup": options.warmup,
                   "stand_in": asdict(options.stand_in),
                   "detections_per_frame": _spread(np.array(found))},
        "tracker": alone,
        "pipeline_odometry": on_odometry,
        "pipeline_image": on_images,
        "track_messages_ms": time_track_messages(results),
        "targets": {"tracker_ms": TARGET_TRACKER_MS, "tracks": TARGET_TRACKS},
        "machine": {"cpu": cpu_name(), "platform": platform.platform(), "opencv": cv2.__version__,
                    "opencv_threads": 1, "numpy": np.__version__},
    }
