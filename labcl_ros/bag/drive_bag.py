"""A synthetic drive (`labcl_ros.data.synth.drive`) as a bag, for measuring trackers.

Topics (ROS 2, mcap or sqlite3):
  /image                sensor_msgs/Image, bgr8, frame_id "avm", at `rate_hz`
  /labels               std_msgs/String per image, `label_message(sec, nanosec, stem, label)`: the DMPR
                        label with "mark_ids" and "slot_ids", the world IDs of its marks and slots
  /odom                 nav_msgs/Odometry at `odom_rate_hz`, frame "odom", child "base_link": the pose
                        of base_link in odom (z 0, a yaw quaternion) and its twist in base_link, with
                        `odom_noise` (see `drive.dead_reckoning`); its stamps fall between the images'
  /ground_truth/odom    nav_msgs/Odometry at each image's stamp: the true pose and twist
The images and labels always follow the true trajectory; odom and truth share the "odom" frame,
which is the drive's world frame. Every message is logged at its header stamp, and the stamps
start at a fixed time, so the same arguments write the same bag.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from labcl_ros.bag.make_bag import RAW_TOPIC
from labcl_ros.bag.reader import LABEL_TOPIC, LABEL_TYPE, RAW_IMAGE, BagError, label_message
from labcl_ros.bag.writer import BagWriter
from labcl_ros.data.synth.drive import DriveConfig, dead_reckoning, make_drive, odometry_rng
from labcl_ros.geometry import yaw_quaternions

ODOMETRY = "nav_msgs/msg/Odometry"
ODOM_TOPIC = "/odom"
TRUTH_TOPIC = "/ground_truth/odom"
DRIVE_STORAGES = ("mcap", "sqlite3")
# 2023-11-14T22:13:20Z: a fixed start, so a bag depends on its arguments only.
START_NS = 1_700_000_000_000_000_000
# The odometry's stamps are offset from the images' by this share of its period: never aligned.
ODOM_PHASE = 0.37


@dataclass(frozen=True)
class DriveBagConfig:
    odom_rate_hz: float = 50.0
    odom_noise: float = 0.0  # relative odometry error, 0.02 = 2 % of the distance travelled
    storage: str = "mcap"
    frame_id: str = "avm"
    odom_frame: str = "odom"
    base_frame: str = "base_link"

    def __post_init__(self) -> None:
        if not 0.0 < self.odom_rate_hz <= 1000.0:
            raise ValueError(f"the odometry rate must be in (0, 1000] Hz, got {self.odom_rate_hz}")
        if not 0.0 <= self.odom_noise <= 0.5:
            raise ValueError(f"the odometry noise must be in [0, 0.5], got {self.odom_noise}")
        if self.storage not in DRIVE_STORAGES:
            raise ValueError(f"unknown storage '{self.storage}' (choose from {', '.join(DRIVE_STORAGES)})")


@dataclass
class DriveBagSummary:
    path: Path
    frames: int
    odometry: int  # /odom messages
    world_junctions: int
    world_slots: int
    seen_junctions: int  # distinct world IDs in the labels
    seen_slots: int
    metres: float  # driven between the first and the last image


def _stamp_ns(time_s: np.ndarray) -> np.ndarray:
    return START_NS + np.round(np.asarray(time_s) * 1e9).astype(np.int64)


def write_drive_bag(out: str | Path, drive_config: DriveConfig, config: DriveBagConfig = DriveBagConfig()
                    ) -> DriveBagSummary:
    """Render the drive of `drive_config` into a new bag `out` (refused if it exists)."""
    out = Path(out)
    if out.exists() or out.is_symlink():
        raise BagError(f"{out} already exists; refusing to overwrite it (remove it or choose another name)")
    drive = make_drive(drive_config)
    trajectory = drive.trajectory
    frame_times = drive.frame_times
    odom_times = np.arange(ODOM_PHASE, trajectory.duration_s * config.odom_rate_hz) / config.odom_rate_hz
    odometry_run = dead_reckoning(trajectory.poses(odom_times), config.odom_noise, odometry_rng(drive_config.seed))
    odom_poses = odometry_run.poses
    # The twists carry the run's scale errors (not its white noise), as wheel odometry's would.
    odom_twists = trajectory.twists(odom_times) * [odometry_run.translation_scale, odometry_run.heading_scale]
    truth_poses, truth_twists = trajectory.poses(frame_times), trajectory.twists(frame_times)
    odom_stamps, frame_stamps = _stamp_ns(odom_times), _stamp_ns(frame_times)
    seen_junctions: set[int] = set()
    seen_slots: set[int] = set()
    with BagWriter(out, config.storage) as bag:
        types = bag.typestore.types

        def header(stamp: int, frame_id: str) -> object:
            sec, nanosec = divmod(int(stamp), 1_000_000_000)
            return types["std_msgs/msg/Header"](stamp=types["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec),
                                                frame_id=frame_id)

        def odometry(stamp: int, pose: np.ndarray, twist: np.ndarray) -> bytes:
            qx, qy, qz, qw = yaw_quaternions(pose[2:3])[0]
            message = types[ODOMETRY](
                header=header(stamp, config.odom_frame),
                child_frame_id=config.base_frame,
                pose=types["geometry_msgs/msg/PoseWithCovariance"](
                    pose=types["geometry_msgs/msg/Pose"](
                        position=types["geometry_msgs/msg/Point"](x=float(pose[0]), y=float(pose[1]), z=0.0),
                        orientation=types["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw)),
                    covariance=np.zeros(36)),
                twist=types["geometry_msgs/msg/TwistWithCovariance"](
                    twist=types["geometry_msgs/msg/Twist"](
                        linear=types["geometry_msgs/msg/Vector3"](x=float(twist[0]), y=0.0, z=0.0),
                        angular=types["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=float(twist[1]))),
                    covariance=np.zeros(36)))
            return bag.serialize(message, ODOMETRY)

        for topic, msgtype in ((RAW_TOPIC, RAW_IMAGE), (LABEL_TOPIC, LABEL_TYPE), (ODOM_TOPIC, ODOMETRY),
                               (TRUTH_TOPIC, ODOMETRY)):
            bag.add_topic(topic, msgtype)
        next_odom = 0
        for frame in drive.frames():
            stamp = int(frame_stamps[frame.index])
            while next_odom < len(odom_times) and odom_stamps[next_odom] < stamp:  # in log-time order
                bag.write(ODOM_TOPIC, int(odom_stamps[next_odom]),
                          odometry(odom_stamps[next_odom], odom_poses[next_odom], odom_twists[next_odom]))
                next_odom += 1
            sec, nanosec = divmod(stamp, 1_000_000_000)
            height, width = frame.image.shape[:2]
            image = types[RAW_IMAGE](header=header(stamp, config.frame_id), height=height, width=width,
                                     encoding="bgr8", is_bigendian=0, step=width * 3, data=frame.image.reshape(-1))
            bag.write(RAW_TOPIC, stamp, bag.serialize(image, RAW_IMAGE))
            text = label_message(sec, nanosec, drive_stem(drive_config.seed, frame.index), frame.label)
            bag.write(LABEL_TOPIC, stamp, bag.serialize(types[LABEL_TYPE](data=text), LABEL_TYPE))
            bag.write(TRUTH_TOPIC, stamp, odometry(stamp, truth_poses[frame.index], truth_twists[frame.index]))
            seen_junctions.update(frame.label["mark_ids"])
            seen_slots.update(frame.label["slot_ids"])
        for k in range(next_odom, len(odom_times)):
            bag.write(ODOM_TOPIC, int(odom_stamps[k]), odometry(odom_stamps[k], odom_poses[k], odom_twists[k]))
    return DriveBagSummary(out, drive_config.frames, len(odom_times), len(drive.world.junction_xy),
                           len(drive.world.slot_junctions), len(seen_junctions), len(seen_slots),
                           trajectory.distance(float(frame_times[0]), float(frame_times[-1])))


def drive_stem(seed: int, index: int) -> str:
    return f"drive_{seed}_{index:06d}"
