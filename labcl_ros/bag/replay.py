"""Offline replay: an image bag through the one `Detector`, into a bag of the node's own outputs.

No ROS graph is involved: frames come out of the bag with `rosbags`, the outputs are the rclpy
messages of `labcl_ros.ros.messages` (the node's builders) serialised with rclpy and written raw,
stamped with each input's header stamp and logged at its input's log time, so downstream code
cannot tell a replayed bag from a recording of the live node.

With tracking on (the params file's `tracking.*`, as the node reads them) the same tracker runs
over the frames in order, fed with the bag's nav_msgs/Odometry in the order the bag recorded it
(what a live node receives), and the `/tracks/*` topics are written beside the raw ones.

Every output is refused when it exists already. The bag is written under a temporary name and
moved into place when complete (see `BagWriter`); when the input bag breaks mid-way the frames
read before the break are finished and kept, and the summary says so.
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from builtin_interfaces.msg import Time
from rclpy.serialization import serialize_message
from std_msgs.msg import Header
from tqdm import tqdm

from labcl_ros.bag.odometry import OdometryFeed, OdometryTrack, read_odometry
from labcl_ros.bag.reader import BagError, BagTruncatedError, Frame, ImageBag, SkippedFrame, frame_name
from labcl_ros.bag.writer import BagWriter
from labcl_ros.config import DetectorConfig
from labcl_ros.data.labels import prediction_dict, write_json
from labcl_ros.detector import Detection, Detector
from labcl_ros.ros.messages import (
    TRACK_MESSAGES,
    junction_cloud,
    parking_slot_cloud,
    raw_image,
    slot_markers,
    slot_pose_array,
)
from labcl_ros.tracking.config import TrackingConfig
from labcl_ros.tracking.pipeline import FrameResult, TrackingPipeline, published_tracks
from labcl_ros.tracking.tracker import TrackedFrame
from labcl_ros.visualization import draw_detection

JUNCTIONS_TOPIC = "/junctions"
PARKING_SLOTS_TOPIC = "/parking_slots"
SLOT_POSES_TOPIC = "/slot_poses"
SLOTS_TOPIC = "/slots"
DEBUG_IMAGE_TOPIC = "/debug_image"
TRACK_JUNCTIONS_TOPIC = "/tracks/junctions"
TRACK_PARKING_SLOTS_TOPIC = "/tracks/parking_slots"
TRACK_SLOT_POSES_TOPIC = "/tracks/slot_poses"
TRACK_SLOTS_TOPIC = "/tracks/slots"
OUTPUT_TYPES = {  # in the node's publishing order
    JUNCTIONS_TOPIC: "sensor_msgs/msg/PointCloud2",
    PARKING_SLOTS_TOPIC: "sensor_msgs/msg/PointCloud2",
    SLOT_POSES_TOPIC: "geometry_msgs/msg/PoseArray",
    SLOTS_TOPIC: "visualization_msgs/msg/MarkerArray",
    TRACK_JUNCTIONS_TOPIC: "sensor_msgs/msg/PointCloud2",
    TRACK_PARKING_SLOTS_TOPIC: "sensor_msgs/msg/PointCloud2",
    TRACK_SLOT_POSES_TOPIC: "geometry_msgs/msg/PoseArray",
    TRACK_SLOTS_TOPIC: "visualization_msgs/msg/MarkerArray",
    DEBUG_IMAGE_TOPIC: "sensor_msgs/msg/Image",
}
TRACK_TOPICS = (TRACK_JUNCTIONS_TOPIC, TRACK_PARKING_SLOTS_TOPIC, TRACK_SLOT_POSES_TOPIC, TRACK_SLOTS_TOPIC)
DEFAULT_VIDEO_FPS = 10.0


class ReplayStoppedError(RuntimeError):
    """A stop was requested (Ctrl-C, SIGTERM) after `frames` frames; the output was discarded."""

    def __init__(self, frames: int) -> None:
        super().__init__(f"stopped after {frames} frames")
        self.frames = frames


@dataclass
class ReplayOptions:
    in_bag: Path
    out_bag: Path
    topic: str | None = None
    storage: str = "mcap"
    config: DetectorConfig = field(default_factory=DetectorConfig)
    tracking: TrackingConfig = field(default_factory=TrackingConfig)  # as the node's `tracking.*`
    odom_topic: str | None = None  # None: the bag's only nav_msgs/Odometry topic, if any
    frame_id: str = "base_link"  # of the outputs, as the node's `frame_id` parameter
    model: Path | None = None  # None: the shipped model
    device: str = "cpu"
    backend: str = "auto"  # as the node's `backend` parameter
    debug_image: bool = False
    frames_dir: Path | None = None  # annotated PNGs, <frame name>.png
    video: Path | None = None  # MP4 of the annotated frames
    pred_dir: Path | None = None  # DMPR predictions with scores, <frame name>.json
    track_pred_dir: Path | None = None  # the tracks inside each image, as DMPR predictions, <frame name>.json
    labels_dir: Path | None = None  # the bag's own labels, <frame name>.json (bags made from a folder)
    batch_size: int = 8
    progress: bool = True


@dataclass
class ReplaySummary:
    out_bag: Path
    topic: str
    frames: int = 0
    junctions: int = 0
    slots: int = 0
    labelled: int = 0
    seconds: float = 0.0
    skipped: list[SkippedFrame] = field(default_factory=list)
    broken: str | None = None  # why the input ended early, when it did
    odometry_topic: str | None = None
    tracks: int = 0  # distinct track IDs written
    track_resets: int = 0
    motion_sources: dict[str, int] = field(default_factory=dict)  # frames per ego-motion source or reason
    odometry_faults: dict[str, int] = field(default_factory=dict)
    tracks_unpublished: int = 0  # frames whose tracks could not be put in the odometry frame

    @property
    def frames_per_second(self) -> float:
        return self.frames / self.seconds if self.seconds > 0 else 0.0

    def describe(self) -> str:
        lines = [f"{self.frames} frames from {self.topic}: {self.junctions} junctions, {self.slots} slots, "
                 f"{self.seconds:.1f} s ({self.frames_per_second:.1f} frames/s); wrote {self.out_bag}"]
        if self.skipped:
            lines.append(f"skipped {len(self.skipped)} undecodable frames (first: frame "
                         f"{self.skipped[0].index}: {self.skipped[0].reason})")
        if self.motion_sources:
            sources = ", ".join(f"{name} {count}" for name, count in sorted(self.motion_sources.items()))
            faults = ", ".join(f"{name} {count}" for name, count in sorted(self.odometry_faults.items())) or "none"
            lines.append(f"tracking: {self.tracks} tracks, {self.track_resets} resets; ego-motion per frame: "
                         f"{sources}; odometry {self.odometry_topic or 'none'}, faults: {faults}")
        if self.tracks_unpublished:
            lines.append(f"{self.tracks_unpublished} frames without tracks: no odometry pose for output_frame odometry")
        if self.broken:
            lines.append(f"the input ended early: {self.broken}; the output holds the {self.frames} frames before it")
        return "\n".join(lines)


def check_outputs_free(options: ReplayOptions) -> None:
    """Refuse, before any work, every output that exists (a folder only when it is not empty)."""
    for path in (options.out_bag, options.video):
        if path is not None and (path.exists() or path.is_symlink()):
            raise BagError(f"{path} already exists; refusing to overwrite it (remove it or choose another name)")
    for folder in (options.frames_dir, options.pred_dir, options.track_pred_dir, options.labels_dir):
        if folder is not None and folder.exists() and (not folder.is_dir() or any(folder.iterdir())):
            raise BagError(f"{folder} already exists and is not an empty folder; refusing to overwrite it")
    if options.batch_size < 1:
        raise BagError(f"the batch size must be at least 1, got {options.batch_size}")
    if options.track_pred_dir is not None and not options.tracking.enabled:
        raise BagError("--track-pred-dir needs tracking (tracking.enabled is false in the params file)")


def replay(options: ReplayOptions, detector: Detector | None = None,
           stop_requested: Callable[[], bool] = lambda: False) -> ReplaySummary:
    """`stop_requested` is polled before every frame: signal handlers set a flag rather than raise
    into arbitrary code, so the half-written outputs are always removed (ReplayStoppedError)."""
    check_outputs_free(options)
    if detector is None:
        detector = Detector(options.model, options.config, options.device, backend=options.backend)
    else:
        detector.config = options.config
    tracking = options.tracking
    with ImageBag(options.in_bag, options.topic) as bag:
        summary = ReplaySummary(options.out_bag, bag.topic or "")
        odometry = read_odometry(options.in_bag, options.odom_topic) if tracking.enabled else None
        summary.odometry_topic = odometry.topic if odometry is not None else None
        start = time.perf_counter()
        outputs = _Outputs(options, bag.rate_hz)
        stream = _Stream(TrackingPipeline(options.config, tracking), odometry)
        try:
            with BagWriter(options.out_bag, options.storage) as out:
                for topic in OUTPUT_TYPES:
                    wanted = ((topic != DEBUG_IMAGE_TOPIC or options.debug_image)
                              and (topic not in TRACK_TOPICS or tracking.enabled))
                    if wanted:
                        out.add_topic(topic, OUTPUT_TYPES[topic])
                with tqdm(total=bag.frame_count, desc="replay", unit="frame", file=sys.stderr,
                          disable=not options.progress) as bar:
                    batch: list[Frame] = []
                    try:
                        for frame in bag.frames():
                            if stop_requested():
                                raise ReplayStoppedError(summary.frames)
                            batch.append(frame)
                            if len(batch) == options.batch_size:
                                _process(batch, detector, stream, out, outputs, summary, options)
                                bar.update(len(batch))
                                batch = []
                    except BagTruncatedError as exc:
                        summary.broken = str(exc)
                    _process(batch, detector, stream, out, outputs, summary, options)
                    bar.update(len(batch))
            outputs.finish()
        finally:
            outputs.discard()
        stream.summarise(summary)
        summary.skipped = list(bag.skipped)
        summary.seconds = time.perf_counter() - start
    return summary


class _Stream:
    """The tracker over the frames in order, with the odometry messages recorded up to each
    frame's log time handed in first, as a live node would have received them."""

    def __init__(self, pipeline: TrackingPipeline, odometry: OdometryTrack | None) -> None:
        self.pipeline = pipeline
        self.odometry = odometry
        self._feed = OdometryFeed(odometry, pipeline.add_odometry)
        self.track_ids: set[int] = set()
        self.unpublished = 0

    def step(self, frame: Frame, candidates: Detection) -> FrameResult:
        self._feed.until(frame.log_time)
        result = self.pipeline.step(candidates, frame.image, frame.stamp_ns)
        if result.tracks is not None:
            self.track_ids.update(result.tracks.junctions.track_id.tolist())
            self.track_ids.update(result.tracks.slots.track_id.tolist())
        return result

    def output_tracks(self, result: FrameResult) -> tuple[TrackedFrame, str | None] | None:
        """The tracks in the frame they are published in, with its frame_id (None: the node's
        `frame_id`); None when output_frame is odometry and this frame has no odometry pose."""
        output_frame = self.pipeline.tracking.output_frame
        tracks = published_tracks(result, output_frame)
        if tracks is None:
            self.unpublished += 1
            return None
        odometry_frame = self.odometry.frame_id if self.odometry is not None else None
        return tracks, odometry_frame if output_frame == "odometry" else None

    def summarise(self, summary: ReplaySummary) -> None:
        if not self.pipeline.tracking.enabled:
            return
        summary.tracks = len(self.track_ids)
        summary.track_resets = self.pipeline.tracker.resets
        summary.motion_sources = dict(self.pipeline.ego_motion.sources)
        summary.odometry_faults = dict(self.pipeline.ego_motion.odometry.faults)
        summary.tracks_unpublished = self.unpublished


def _process(batch: Sequence[Frame], detector: Detector, stream: _Stream, out: BagWriter, outputs: _Outputs,
             summary: ReplaySummary, options: ReplayOptions) -> None:
    if not batch:
        return
    candidates = detector.detect_batch([frame.image for frame in batch], stream.pipeline.candidate_config)
    for frame, found in zip(batch, candidates):
        result = stream.step(frame, found)
        detection = result.detection
        header = Header(stamp=Time(sec=frame.sec, nanosec=frame.nanosec), frame_id=options.frame_id)
        for topic, build in ((JUNCTIONS_TOPIC, junction_cloud), (PARKING_SLOTS_TOPIC, parking_slot_cloud),
                             (SLOT_POSES_TOPIC, slot_pose_array), (SLOTS_TOPIC, slot_markers)):
            out.write(topic, frame.log_time, serialize_message(build(result.vehicle, header)))
        published = stream.output_tracks(result) if result.tracks is not None else None
        if published is not None:
            tracks, frame_id = published
            track_header = Header(stamp=header.stamp, frame_id=frame_id or options.frame_id)
            for topic, _, build_tracks in TRACK_MESSAGES:
                out.write(f"/{topic}", frame.log_time, serialize_message(build_tracks(tracks, track_header)))
        annotated = draw_detection(frame.image, detection) if outputs.wants_drawing else None
        if options.debug_image:
            out.write(DEBUG_IMAGE_TOPIC, frame.log_time, serialize_message(raw_image(annotated, header, "bgr8")))
        outputs.add(frame, result, annotated)
        summary.frames += 1
        summary.junctions += len(detection.junctions)
        summary.slots += len(detection.slots)
        summary.labelled += frame.label is not None


class _Outputs:
    """The optional files: annotated PNGs, the video (written aside, renamed when complete),
    prediction and label JSONs named after each frame (see `frame_name`)."""

    def __init__(self, options: ReplayOptions, rate_hz: float | None) -> None:
        self.options = options
        self.fps = rate_hz if rate_hz and rate_hz > 0 else DEFAULT_VIDEO_FPS
        self.wants_drawing = bool(options.debug_image or options.frames_dir or options.video)
        self._video: cv2.VideoWriter | None = None
        self._video_size: tuple[int, int] = (0, 0)
        self._video_tmp = (options.video.with_name(f".{options.video.stem}.partial-{os.getpid()}.mp4")
                           if options.video else None)
        self._names: set[str] = set()
        for folder in (options.frames_dir, options.pred_dir, options.track_pred_dir, options.labels_dir):
            if folder is not None:
                folder.mkdir(parents=True, exist_ok=True)

    def add(self, frame: Frame, result: FrameResult, annotated: np.ndarray | None) -> None:
        detection = result.detection
        name = frame_name(frame)
        if name in self._names:  # two frames with one stamp or stem keep both files
            name = f"{name}_{frame.index:06d}"
        self._names.add(name)
        options = self.options
        if options.frames_dir is not None:
            cv2.imwrite(str(options.frames_dir / f"{name}.png"), annotated)
        if options.pred_dir is not None:
            write_json(options.pred_dir / f"{name}.json",
                       prediction_dict(detection.junctions, detection.slots, detection.image_size))
        if options.track_pred_dir is not None:
            inside = result.tracks.in_image(options.config)
            write_json(options.track_pred_dir / f"{name}.json",
                       prediction_dict(inside.junctions, inside.slots, detection.image_size))
        if options.labels_dir is not None and frame.label is not None:
            write_json(options.labels_dir / f"{name}.json", frame.label)
        if self._video_tmp is not None:
            self._write_video(annotated)

    def _write_video(self, annotated: np.ndarray) -> None:
        if self._video is None:
            height, width = annotated.shape[:2]
            self._video_size = (width, height)
            self._video_tmp.parent.mkdir(parents=True, exist_ok=True)
            self._video = cv2.VideoWriter(str(self._video_tmp), cv2.VideoWriter_fourcc(*"mp4v"), self.fps,
                                          self._video_size)
            if not self._video.isOpened():
                raise BagError(f"{self.options.video}: OpenCV cannot write an mp4v video here")
        if annotated.shape[1::-1] != self._video_size:  # a video has one size; later frames are scaled to it
            annotated = cv2.resize(annotated, self._video_size, interpolation=cv2.INTER_AREA)
        self._video.write(annotated)

    def finish(self) -> None:
        if self._video is not None:
            self._video.release()
            self._video = None
            os.replace(self._video_tmp, self.options.video)

    def discard(self) -> None:
        if self._video is not None:
            self._video.release()
            self._video = None
        if self._video_tmp is not None and self._video_tmp.exists():
            self._video_tmp.unlink()
