"""nav_msgs/Odometry out of a bag, for the tracker's ego-motion in replay.

The topic is the one given, or the bag's only nav_msgs/msg/Odometry topic; a bag with none has no
odometry (None), one with several needs the choice. Messages that do not deserialise are skipped
and counted; what they hold is checked by the tracker's odometry buffer, as live.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from labcl_ros.bag.reader import BagError
from labcl_ros.geometry import quaternion_yaw

LOG = logging.getLogger(__name__)
ODOMETRY_TYPE = "nav_msgs/msg/Odometry"


@dataclass(frozen=True)
class OdometryTrack:
    topic: str
    frame_id: str  # the odometry frame (the first message's header.frame_id)
    log_time: np.ndarray  # (K,) int64 ns, when the bag recorded each message: the order they arrive live
    stamp_ns: np.ndarray  # (K,) int64 header stamps
    pose: np.ndarray  # (K, 3) x, y, yaw of the car in the odometry frame
    skipped: int = 0  # messages that did not deserialise

    def __len__(self) -> int:
        return len(self.stamp_ns)


def odometry_sample(message: Any) -> tuple[int, float, float, float]:
    """(stamp ns, x, y, yaw) of a nav_msgs/Odometry message, an rclpy one or a rosbags one alike."""
    pose, stamp = message.pose.pose, message.header.stamp
    q = pose.orientation
    return (int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec), float(pose.position.x), float(pose.position.y),
            quaternion_yaw(q.x, q.y, q.z, q.w))


class OdometryFeed:
    """A bag's odometry handed to `add(stamp_ns, x, y, yaw)` in the order the bag recorded it,
    up to each frame's log time: what a live node would have received before that frame."""

    def __init__(self, track: OdometryTrack | None, add: Callable[[int, float, float, float], str]) -> None:
        self.track = track
        self._add = add
        self._next = 0

    def until(self, log_time: int) -> None:
        if self.track is None:
            return
        end = int(np.searchsorted(self.track.log_time, log_time, side="right"))
        for k in range(self._next, end):
            self._add(int(self.track.stamp_ns[k]), *self.track.pose[k])
        self._next = max(self._next, end)


def odometry_topic(topics: dict, wanted: str | None, path: Path) -> str | None:
    """The odometry topic to read: `wanted` (which must be there), else the only one, else None."""
    found = sorted(name for name, info in topics.items() if info.msgtype == ODOMETRY_TYPE)
    if wanted is not None:
        name = wanted if wanted in topics else "/" + wanted.lstrip("/")
        if name not in topics:
            raise BagError(f"{path}: odometry topic '{wanted}' is not in the bag (odometry topics: "
                           f"{', '.join(found) or 'none'})")
        if topics[name].msgtype != ODOMETRY_TYPE:
            raise BagError(f"{path}: topic '{name}' has type {topics[name].msgtype}, not {ODOMETRY_TYPE}")
        return name
    if len(found) > 1:
        raise BagError(f"{path}: several odometry topics ({', '.join(found)}); choose one with --odom-topic")
    return found[0] if found else None


def read_odometry(path: str | Path, topic: str | None = None) -> OdometryTrack | None:
    path = Path(path)
    if not path.exists():
        raise BagError(f"{path}: no such bag")
    reader = AnyReader([path], default_typestore=get_typestore(Stores.ROS2_JAZZY))
    try:
        reader.open()
    except Exception as exc:  # noqa: BLE001 - rosbags raises many types for a damaged file
        raise BagError(f"{path}: cannot open the bag ({type(exc).__name__}: {exc})") from None
    try:
        name = odometry_topic(reader.topics, topic, path)
        if name is None:
            return None
        log_times, stamps, poses, frame_id, skipped = [], [], [], "", 0
        for connection, log_time, raw in reader.messages(connections=reader.topics[name].connections):
            try:
                message = reader.deserialize(raw, connection.msgtype)
            except Exception as exc:  # noqa: BLE001 - one bad record, not a broken bag
                skipped += 1
                LOG.warning("%s: skipping an odometry message that does not deserialise (%s)", path, exc)
                continue
            stamp_ns, *pose = odometry_sample(message)
            log_times.append(log_time)
            stamps.append(stamp_ns)
            poses.append(pose)
            frame_id = frame_id or message.header.frame_id
        return OdometryTrack(name, frame_id, np.array(log_times, dtype=np.int64), np.array(stamps, dtype=np.int64),
                             np.array(poses, dtype=np.float64).reshape(-1, 3), skipped)
    finally:
        reader.close()
