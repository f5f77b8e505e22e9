"""The car's motion between consecutive frames, from odometry or from the images.

`tracking.motion_source` chooses: `odometry`, `image`, `none` (the car stands still), or `auto`:
odometry whenever it covers both frames' stamps, the images otherwise. Every frame's answer says
where it came from, and when there is none, why; a cut (the images show another place) tells the
tracker to start again rather than carry its tracks into a new scene.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

import numpy as np

from labcl_ros.config import GeometryConfig
from labcl_ros.geometry import pixels_to_vehicle, vehicle_to_pixels
from labcl_ros.tracking.config import TrackingConfig
from labcl_ros.tracking.image_motion import ImageMotion, ImageMotionConfig, ImageMotionEstimator
from labcl_ros.tracking.odometry import OdometryBuffer, OdometryPose
from labcl_ros.tracking.se2 import IDENTITY, between

# Image-motion refusals that blame one frame (black, uniform, too small): the motion is unknown
# for a moment. Every other refusal (no estimate, a jump, low confidence, a new image size) means
# the two views do not show the same ground: a cut.
BAD_FRAME_REASONS = ("too little ground", "uniform frame", "image too small")


@dataclass(frozen=True)
class Motion:
    """The pose of this frame's vehicle frame in the previous frame's (None: unknown)."""

    delta: np.ndarray | None
    source: str  # "odometry", "image", "none", or "" when unknown
    cut: bool = False  # the scene changed: the tracks must start again
    reason: str = ""  # why the motion is unknown (or the cut)
    odometry_pose: np.ndarray | None = None  # the car in the odometry frame at this stamp, when known


def image_to_vehicle_motion(matrix: np.ndarray, geometry: GeometryConfig, image_size: tuple[int, int]) -> np.ndarray:
    """An image motion ([u, v]_prev = matrix [u, v, 1]_curr, pixels) as the pose of the current
    vehicle frame in the previous one: where the current frame's origin and x axis lie in the
    previous frame, through the node's own pixel conversions."""
    axes = np.array([[0.0, 0.0], [1.0, 0.0]])  # the current origin, and 1 m along its x
    u, v = vehicle_to_pixels(axes[:, 0], axes[:, 1], geometry, image_size)
    matrix = np.asarray(matrix, dtype=np.float64).reshape(2, 3)
    previous = np.stack([u, v], axis=1) @ matrix[:, :2].T + matrix[:, 2]
    x, y = pixels_to_vehicle(previous[:, 0], previous[:, 1], geometry, image_size)
    return np.array([x[0], y[0], float(np.arctan2(y[1] - y[0], x[1] - x[0]))])


class EgoMotion:
    """Per frame, in stamp order: `motion(stamp_ns, image)`. Odometry arrives by `add_odometry`
    at its own rate, from another thread if need be."""

    def __init__(self, config: TrackingConfig, geometry: GeometryConfig,
                 image_config: ImageMotionConfig | None = None) -> None:
        self.config = config
        self.geometry = geometry
        self.odometry = OdometryBuffer(config)
        self._images = ImageMotionEstimator(image_config)
        self._images_hold_previous = False  # the estimator's last image is the previous frame's
        self._previous_image: np.ndarray | None = None
        self._previous_pose: OdometryPose | None = None
        self.sources: Counter[str] = Counter()  # frames per source, and unknown motion per reason

    def add_odometry(self, stamp_ns: int, x: float, y: float, yaw: float) -> str:
        return self.odometry.add(stamp_ns, x, y, yaw)

    def reset(self) -> None:
        """Forget the previous frame (the next one starts afresh); the odometry stays buffered."""
        self._images.reset()
        self._images_hold_previous = False
        self._previous_image = None
        self._previous_pose = None

    def motion(self, stamp_ns: int, image: np.ndarray) -> Motion:
        source = self.config.motion_source
        pose = self.odometry.pose_at(stamp_ns) if source in ("auto", "odometry") else "odometry_unused"
        previous_pose, self._previous_pose = self._previous_pose, pose if isinstance(pose, OdometryPose) else None
        previous_image, self._previous_image = self._previous_image, image
        odometry_pose = pose.pose if isinstance(pose, OdometryPose) else None
        if source == "none":
            return self._count(Motion(IDENTITY.copy(), "none"))
        if isinstance(pose, OdometryPose) and previous_pose is not None and previous_pose.epoch == pose.epoch:
            self._images_hold_previous = False
            return self._count(Motion(between(previous_pose.pose, pose.pose), "odometry",
                                      odometry_pose=odometry_pose))
        if source == "odometry":
            reason = pose if isinstance(pose, str) else "odometry_reset" if previous_pose else "first_frame"
            return self._count(Motion(None, "", reason=reason, odometry_pose=odometry_pose))
        return self._count(self._from_images(image, previous_image, odometry_pose))

    def _from_images(self, image: np.ndarray, previous: np.ndarray | None,
                     odometry_pose: np.ndarray | None) -> Motion:
        if previous is None:
            self._images.reset()
            self._images.update(image)
            self._images_hold_previous = True
            return Motion(None, "", reason="first_frame", odometry_pose=odometry_pose)
        if not self._images_hold_previous:  # auto, after frames that odometry covered
            self._images.reset()
            self._images.update(previous)
        self._images_hold_previous = True
        estimate: ImageMotion = self._images.update(image)  # it holds the previous frame: never None
        if not estimate.ok or estimate.confidence < self.config.image_min_confidence:
            reason = estimate.reason or "low confidence"
            bad_frame = reason.removeprefix("previous frame: ") in BAD_FRAME_REASONS
            return Motion(None, "", cut=not bad_frame, reason=f"image: {reason}", odometry_pose=odometry_pose)
        height, width = image.shape[:2]
        return Motion(image_to_vehicle_motion(estimate.matrix, self.geometry, (width, height)), "image",
                      odometry_pose=odometry_pose)

    def _count(self, motion: Motion) -> Motion:
        self.sources[motion.source or f"unknown: {motion.reason}"] += 1
        return motion
