"""One stream's frames, in order, into the raw result and the tracks: the node, bag replay and
evaluation all run this, so that they cannot disagree.

The detector decodes down to the tracker's candidate threshold (`candidate_config`); the raw
result is exactly what it gives at the operating threshold (`above_threshold`), and the tracker
sees the candidates, with the raw junctions and slots marked as confirming.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field

import numpy as np

from labcl_ros.config import DetectorConfig
from labcl_ros.detector import Detection, above_threshold
from labcl_ros.structures import Slots
from labcl_ros.tracking.config import TrackingConfig
from labcl_ros.tracking.ego_motion import EgoMotion, Motion
from labcl_ros.tracking.image_motion import ImageMotionConfig
from labcl_ros.tracking.tracker import TrackedFrame, Tracker
from labcl_ros.vehicle_frame import VehicleFrame


@dataclass(frozen=True)
class FrameResult:
    detection: Detection  # the raw result at the operating threshold
    vehicle: VehicleFrame  # the same in the vehicle frame
    tracks: TrackedFrame | None  # None with tracking off
    motion: Motion | None
    timings: dict[str, float] = field(default_factory=dict)  # seconds: motion, tracking


def published_tracks(result: FrameResult, output_frame: str) -> TrackedFrame | None:
    """The tracks in the frame they are published in: this frame's vehicle frame, or with
    output_frame "odometry" the odometry's (None when this stamp has no odometry pose)."""
    if output_frame == "vehicle":
        return result.tracks
    if result.motion is None or result.motion.odometry_pose is None:
        return None
    return dataclasses.replace(result.tracks, frame=result.tracks.frame.transformed(result.motion.odometry_pose))


def candidate_config(config: DetectorConfig, tracking: TrackingConfig) -> DetectorConfig:
    """The detector configuration that decodes every junction the tracker may use."""
    if not tracking.enabled or tracking.candidate_threshold >= config.decode.score_threshold:
        return config
    return dataclasses.replace(config, decode=dataclasses.replace(
        config.decode, score_threshold=tracking.candidate_threshold))


def _with_raw_slots(candidates: Detection, raw: Detection, kept: np.ndarray) -> tuple[Detection, np.ndarray]:
    """The candidates with every raw slot among their slots (a candidate below the threshold can
    block a slot of two raw junctions), and which of those slots are raw."""
    raw_pairs = np.stack([kept[raw.slots.a], kept[raw.slots.b]], axis=1)
    candidate_pairs = candidates.slots.pairs
    same = (candidate_pairs[:, None, :] == raw_pairs[None, :, :]).all(axis=2)
    missing = ~same.any(axis=0)
    slots = candidates.slots
    merged = Slots(np.concatenate([slots.a, raw_pairs[missing, 0]]), np.concatenate([slots.b, raw_pairs[missing, 1]]),
                   np.concatenate([slots.score, raw.slots.score[missing]]),
                   np.concatenate([slots.kind, raw.slots.kind[missing]]),
                   np.concatenate([slots.polygon, raw.slots.polygon[missing]]))
    confirming = np.concatenate([same.any(axis=1), np.ones(int(missing.sum()), bool)])
    return dataclasses.replace(candidates, slots=merged), confirming


class TrackingPipeline:
    """Settings may be swapped between frames (node parameters at run time)."""

    def __init__(self, detector: DetectorConfig, tracking: TrackingConfig,
                 image_motion: ImageMotionConfig | None = None) -> None:
        tracking.validate()
        self.detector_config = detector
        self.ego_motion = EgoMotion(tracking, detector.geometry, image_motion)
        self.tracker = Tracker(tracking, detector)

    @property
    def tracking(self) -> TrackingConfig:
        return self.tracker.config

    def configure(self, detector: DetectorConfig, tracking: TrackingConfig) -> None:
        """New settings from the next frame on; the tracks are kept."""
        tracking.validate()
        self.detector_config = detector
        self.tracker.config, self.tracker.detector = tracking, detector
        self.ego_motion.config, self.ego_motion.odometry.config = tracking, tracking
        self.ego_motion.geometry = detector.geometry

    @property
    def candidate_config(self) -> DetectorConfig:
        return candidate_config(self.detector_config, self.tracking)

    def add_odometry(self, stamp_ns: int, x: float, y: float, yaw: float) -> str:
        return self.ego_motion.add_odometry(stamp_ns, x, y, yaw)

    def reset(self) -> None:
        """Tracks and the previous frame forgotten (IDs go on counting)."""
        self.tracker.reset()
        self.ego_motion.reset()

    def diagnostics(self) -> dict[str, str]:
        """What the tracking has done so far, as /diagnostics key/values."""
        tracker, motion = self.tracker, self.ego_motion
        values = {"tracking_motion_source": self.tracking.motion_source,
                  "tracks": str(tracker.live_tracks), "track_resets": str(tracker.resets),
                  "motion_corrected_by_junctions": str(tracker.corrected),
                  "motion_from_junctions_only": str(tracker.recovered),
                  "odometry_accepted": str(motion.odometry.accepted)}
        values |= {f"motion_{name}": str(count) for name, count in sorted(motion.sources.items())}
        values |= {name: str(count) for name, count in sorted(motion.odometry.faults.items())}
        return values

    def step(self, candidates: Detection, image: np.ndarray, stamp_ns: int) -> FrameResult:
        """`candidates`: the detection of `image` with `candidate_config`."""
        config, tracking = self.detector_config, self.tracking
        threshold = config.decode.score_threshold
        kept = np.nonzero(candidates.junctions.score >= threshold)[0]
        raw = candidates if len(kept) == len(candidates.junctions) else above_threshold(candidates, threshold, config)
        vehicle = VehicleFrame.from_detection(raw, config)
        if not tracking.enabled:
            return FrameResult(raw, vehicle, None, None)
        started = time.perf_counter()
        motion = self.ego_motion.motion(stamp_ns, image)
        moved = time.perf_counter()
        observed, confirming_slots = _with_raw_slots(candidates, raw, kept)
        confirming = candidates.junctions.score >= threshold
        tracks = self.tracker.update(VehicleFrame.from_detection(observed, config), confirming, confirming_slots,
                                     stamp_ns, motion)
        timings = {"motion": moved - started, "tracking": time.perf_counter() - moved}
        return FrameResult(raw, vehicle, tracks, motion, timings)
