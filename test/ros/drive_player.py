"""A recorded drive played into a live node over DDS, as a robot would send it: its images and its
/odom in the bag's log-time order, one frame at a time, every output of the node recorded by topic
and input stamp. Shared by the node's tracking tests and bag replay's comparison with the node.

Odometry sent before a frame is waited for until the node's odometry buffer has taken it in
(accepted or refused), and each frame until the node has answered it, so the node sees exactly the
order of the bag (what replay feeds its tracker) whatever the DDS timing.
"""

from __future__ import annotations

import importlib.util
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rclpy
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseArray
from nav_msgs.msg import Odometry
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile
from rclpy.serialization import deserialize_message
from rosbags.highlevel import AnyReader
from sensor_msgs.msg import Image, PointCloud2
from std_msgs.msg import Header
from visualization_msgs.msg import MarkerArray

from labcl_ros.bag.reader import Frame, ImageBag
from labcl_ros.ros.messages import raw_image
from labcl_ros.ros.node import SlotDetectionMixin
from labcl_ros.ros.spinning import BackgroundSpin

_spec = importlib.util.spec_from_file_location("labcl_test_waiting", Path(__file__).with_name("waiting.py"))
waiting = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(waiting)
wait_for = waiting.wait_for

RAW_OUTPUTS = {"junctions": PointCloud2, "parking_slots": PointCloud2, "slot_poses": PoseArray,
               "slots": MarkerArray}
TRACK_OUTPUTS = {"tracks/junctions": PointCloud2, "tracks/parking_slots": PointCloud2,
                 "tracks/slot_poses": PoseArray, "tracks/slots": MarkerArray}
ODOM_TOPIC = "/odom"

Stamp = tuple[int, int]


@dataclass(frozen=True)
class Recording:
    frames: list[Frame]
    odometry: list[tuple[int, Odometry]]  # (log time, message) of /odom, in log-time order

    def odometry_before(self, index: int) -> list[Odometry]:
        """The odometry logged after frame `index - 1` and up to frame `index`: what reaches a
        live node between those two frames (replay hands it in at the same point)."""
        start = self.frames[index - 1].log_time if index > 0 else -1
        end = self.frames[index].log_time
        return [message for log_time, message in self.odometry if start < log_time <= end]


def read_recording(path: Path) -> Recording:
    """The image frames (with labels) and the /odom messages of a bag (none when it has none)."""
    with ImageBag(path) as bag:
        frames = list(bag.frames())
    with AnyReader([path]) as reader:
        connections = [c for c in reader.connections if c.topic == ODOM_TOPIC]
        odometry = [(log_time, deserialize_message(bytes(raw), Odometry))
                    for _, log_time, raw in reader.messages(connections=connections)] if connections else []
    return Recording(frames, odometry)


def stamp_of(message) -> Stamp:
    header = message.markers[0].header if isinstance(message, MarkerArray) else message.header
    return header.stamp.sec, header.stamp.nanosec


def odometry_taken_in(node: SlotDetectionMixin) -> int:
    """Samples the node's odometry buffer has handled: accepted (a jump's new history included) or
    refused as not finite or out of order (the faults that do not start a new history)."""
    buffer = node.pipeline.ego_motion.odometry
    return buffer.accepted + buffer.faults["odometry_not_finite"] + buffer.faults["odometry_out_of_order"]


class DrivePlayer:
    """A player node beside `node` (a configured, active LabclNode) on one executor spinning in a
    background thread: publishes `image` and `odom`, records every output of the node."""

    def __init__(self, context: Context, node: SlotDetectionMixin) -> None:
        self.node = node
        self.listener = rclpy.create_node("labcl_test_drive_player", namespace=node.get_namespace(),
                                          context=context)
        self.received: dict[str, dict[Stamp, object]] = {topic: {} for topic in (*RAW_OUTPUTS, *TRACK_OUTPUTS)}
        for topic, message_type in (RAW_OUTPUTS | TRACK_OUTPUTS).items():
            self.listener.create_subscription(message_type, topic, self._store(topic), QoSProfile(depth=20))
        self.diagnostics: list[DiagnosticStatus] = []
        self.listener.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, QoSProfile(depth=20))
        self.images = self.listener.create_publisher(Image, "image", QoSProfile(depth=10))
        self.odometry = self.listener.create_publisher(Odometry, "odom", QoSProfile(depth=50))
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(node)
        self.executor.add_node(self.listener)
        self._spinner = BackgroundSpin(self.executor).start()
        wait_for(lambda: self.images.get_subscription_count() > 0, "the node to subscribe to image")
        wait_for(lambda: self.odometry.get_subscription_count() > 0, "the node to subscribe to odom")
        for topic in (*RAW_OUTPUTS, *TRACK_OUTPUTS):
            wait_for(lambda topic=topic: node.count_subscribers(f"{node.get_namespace().rstrip('/')}/{topic}") > 0,
                     f"the player to match {topic}")

    def _store(self, topic: str) -> Callable[[object], None]:
        def store(message) -> None:
            self.received[topic][stamp_of(message)] = message

        return store

    def _on_diagnostics(self, message: DiagnosticArray) -> None:
        name = self.node.get_fully_qualified_name()
        self.diagnostics += [status for status in message.status if status.name.startswith(f"{name}:")]

    def diagnostics_when(self, wanted: dict[str, str]) -> dict[str, str]:
        """The values of the first /diagnostics report of the node that holds all of `wanted`."""
        return waiting.diagnostics_when(self.diagnostics, wanted)

    def send_odometry(self, messages: Sequence[Odometry]) -> None:
        """Publish in order and wait until the node has taken every one in."""
        before = odometry_taken_in(self.node)
        for message in messages:
            self.odometry.publish(message)
        wait_for(lambda: odometry_taken_in(self.node) >= before + len(messages),
                 f"the node to take in {len(messages)} odometry messages")

    def play(self, frame: Frame, odometry: Sequence[Odometry] = (), image: np.ndarray | None = None,
             tracks: bool = True) -> Stamp:
        """Send `odometry`, then the frame (or `image` with the frame's stamp); wait for the raw
        answer and, with `tracks`, the tracks/* answer too."""
        self.send_odometry(odometry)
        header = Header(stamp=Time(sec=frame.sec, nanosec=frame.nanosec), frame_id=frame.frame_id)
        self.images.publish(raw_image(frame.image if image is None else image, header))
        stamp = (frame.sec, frame.nanosec)
        wanted = [*RAW_OUTPUTS, *(TRACK_OUTPUTS if tracks else ())]
        wait_for(lambda: all(stamp in self.received[topic] for topic in wanted), f"the answer to frame {stamp}")
        return stamp

    def close(self) -> None:
        """Stop spinning, then destroy the player and the node."""
        self._spinner.stop()
        self.listener.destroy_node()
        self.node.destroy_node()
