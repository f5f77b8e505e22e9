"""Odometry poses, buffered and interpolated at image stamps, with every fault counted.

A sample is refused when it holds NaN or infinity, or arrives out of order. A sample that jumps
(faster than the car can move, or a stamp far back: an odometry reset, a bag that loops) starts
a new history, an *epoch*: motion is only known between two stamps of the same epoch.
"""

from __future__ import annotations

import bisect
import threading
from collections import Counter
from dataclasses import dataclass

import numpy as np

from labcl_ros.tracking.config import TrackingConfig
from labcl_ros.tracking.se2 import interpolate, wrap

NS = 1_000_000_000
HORIZON_S = 5.0  # how much history is kept: images are never older than this
TIME_JUMP_BACK_S = 1.0  # a stamp this far back is a new history, not a late sample
MAX_GAP_S = 1.0  # samples further apart than this are not interpolated between


@dataclass(frozen=True)
class OdometryPose:
    pose: np.ndarray  # (x, y, yaw) of the car in the odometry frame
    epoch: int  # which unbroken history it comes from


class OdometryBuffer:
    """Thread-safe: the node adds samples from its executor and reads poses from its worker."""

    def __init__(self, config: TrackingConfig) -> None:
        self.config = config
        self.faults: Counter[str] = Counter()
        self.accepted = 0
        self._stamps: list[int] = []
        self._poses: list[np.ndarray] = []
        self._epoch = 0
        self._lock = threading.Lock()

    @property
    def epoch(self) -> int:
        return self._epoch

    def add(self, stamp_ns: int, x: float, y: float, yaw: float) -> str:
        """Buffer one sample; returns '' when accepted as it is, else the fault it counted."""
        pose = np.array([x, y, yaw], dtype=np.float64)
        with self._lock:
            if not np.all(np.isfinite(pose)):
                return self._fault("odometry_not_finite")
            if self._stamps:
                last_stamp, last_pose = self._stamps[-1], self._poses[-1]
                if stamp_ns <= last_stamp:
                    if last_stamp - stamp_ns <= TIME_JUMP_BACK_S * NS:
                        return self._fault("odometry_out_of_order")
                    self._restart(stamp_ns, pose)
                    return self._fault("odometry_time_jump_back")
                dt = (stamp_ns - last_stamp) / NS
                step = np.hypot(*(pose[:2] - last_pose[:2]))
                turn = abs(float(wrap(pose[2] - last_pose[2])))
                if step > self.config.max_speed_m_s * dt or turn > self.config.max_yaw_rate * dt:
                    self._restart(stamp_ns, pose)
                    return self._fault("odometry_jump")
            pose[2] = float(wrap(pose[2]))
            self._stamps.append(stamp_ns)
            self._poses.append(pose)
            self.accepted += 1
            horizon = stamp_ns - int(HORIZON_S * NS)
            drop = bisect.bisect_left(self._stamps, horizon)
            if drop:
                del self._stamps[:drop], self._poses[:drop]
            return ""

    def pose_at(self, stamp_ns: int) -> OdometryPose | str:
        """The pose at `stamp_ns`, interpolated (or extrapolated up to `odometry_max_age_s` past
        the newest sample), or why there is none."""
        with self._lock:
            if not self._stamps:
                return "odometry_missing"
            stamps, poses = self._stamps, self._poses
            if stamp_ns < stamps[0]:
                return "odometry_too_old"
            late = (stamp_ns - stamps[-1]) / NS
            if late > self.config.odometry_max_age_s:
                return "odometry_late"
            if late >= 0 and len(stamps) == 1:
                return OdometryPose(poses[-1].copy(), self._epoch)
            index = min(max(bisect.bisect_left(stamps, stamp_ns), 1), len(stamps) - 1)
            t0, t1 = stamps[index - 1], stamps[index]
            if (t1 - t0) / NS > MAX_GAP_S:
                return "odometry_gap"
            return OdometryPose(interpolate(poses[index - 1], poses[index], (stamp_ns - t0) / (t1 - t0)), self._epoch)

    def clear(self) -> None:
        with self._lock:
            self._stamps, self._poses = [], []
            self._epoch += 1

    def _restart(self, stamp_ns: int, pose: np.ndarray) -> None:
        pose[2] = float(wrap(pose[2]))
        self._stamps, self._poses = [stamp_ns], [pose]
        self._epoch += 1
        self.accepted += 1

    def _fault(self, name: str) -> str:
        self.faults[name] += 1
        return name
