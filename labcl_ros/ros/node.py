"""`LabclNode`: images in, junctions (PointCloud2), slots for a planner (PointCloud2 and
PoseArray) and for RViz (MarkerArray), a debug image and /diagnostics out. All detection is the
`Detector`'s; this file is conversion, QoS and threading.

The subscription callback only hands the newest message to a worker thread (an older one still
waiting is dropped and counted), so a slow model never builds a queue and latency stays bounded.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray
from rcl_interfaces.msg import SetParametersResult
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import CompressedImage, Image, PointCloud2
from std_msgs.msg import Header
from visualization_msgs.msg import MarkerArray

from labcl_ros.config import ConfigError
from labcl_ros.detector import Detector
from labcl_ros.imaging import ImageDecodeError, decode_compressed, decode_raw
from labcl_ros.ros.diagnostics import FrameStatistics, diagnostic_array
from labcl_ros.ros.messages import debug_image, junction_cloud, parking_slot_cloud, slot_markers, slot_pose_array
from labcl_ros.ros.parameters import NODE_NAME, PARAMETERS, PARAMETERS_BY_NAME, NodeSettings, settings_from_values

DIAGNOSTICS_PERIOD_S = 1.0
QOS_CHECK_PERIOD_S = 0.5
LOG_THROTTLE_S = 5.0
OUTPUT_QOS = QoSProfile(depth=5)  # reliable, volatile: what RViz and recorders subscribe with


@dataclass
class PendingFrame:
    message: Image | CompressedImage
    received: float  # time.perf_counter() at the callback


class LatestFrame:
    """A one-slot mailbox between the subscription callback and the worker: put() replaces."""

    def __init__(self) -> None:
        self._frame: PendingFrame | None = None
        self._closed = False
        self._ready = threading.Condition()

    def put(self, frame: PendingFrame) -> bool:
        """Store `frame`; True when it replaced a frame the worker had not taken yet."""
        with self._ready:
            replaced = self._frame is not None
            self._frame = frame
            self._ready.notify()
        return replaced

    def take(self) -> PendingFrame | None:
        """The newest frame, waiting for one; None once closed."""
        with self._ready:
            while self._frame is None and not self._closed:
                self._ready.wait()
            frame, self._frame = self._frame, None
            return None if self._closed else frame

    def close(self) -> None:
        with self._ready:
            self._closed = True
            self._ready.notify_all()


class LabclNode(Node):
    def __init__(self, **kwargs) -> None:
        super().__init__(NODE_NAME, **kwargs)
        for spec in PARAMETERS:
            self.declare_parameter(spec.name, spec.default, spec.descriptor())
        try:
            # A misspelt name in a params file would otherwise be ignored without a word.
            unknown = sorted(name for name in self._parameter_overrides if not self.has_parameter(name))
            if unknown:
                raise ConfigError(f"unknown parameter '{unknown[0]}' for {NODE_NAME} (from --params-file or -p; "
                                  f"known: {', '.join(spec.name for spec in PARAMETERS)})")
            self._settings = settings_from_values(self._parameter_values())
            # CheckpointError / DeviceError at start: a node without its model must not run.
            self.detector = Detector(self._settings.model_path or None, self._settings.detector,
                                     self._settings.device, self._settings.require_device,
                                     self._settings.backend)
        except Exception:
            super().destroy_node()  # no half-made node left in the graph (its parameter services)
            raise
        self.add_on_set_parameters_callback(self._check_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)

        self.statistics = FrameStatistics()
        self._frames = LatestFrame()
        self._message_type = CompressedImage if self._settings.compressed else Image
        self._topic = self._input_topic()
        self._subscription = None
        self._reliability: ReliabilityPolicy | None = None
        self._subscribe(self._wanted_reliability() or qos_profile_sensor_data.reliability)

        self._junctions = self.create_publisher(PointCloud2, "junctions", OUTPUT_QOS)
        self._parking_slots = self.create_publisher(PointCloud2, "parking_slots", OUTPUT_QOS)
        self._slot_poses = self.create_publisher(PoseArray, "slot_poses", OUTPUT_QOS)
        self._slots = self.create_publisher(MarkerArray, "slots", OUTPUT_QOS)
        self._debug_image = self.create_publisher(Image, "debug_image", QoSProfile(depth=1))
        self._diagnostics = self.create_publisher(DiagnosticArray, "/diagnostics", QoSProfile(depth=10))
        self.create_timer(DIAGNOSTICS_PERIOD_S, self._publish_diagnostics)
        self.create_timer(QOS_CHECK_PERIOD_S, self._follow_publisher_reliability)

        self._worker = threading.Thread(target=self._work, name="labcl_inference", daemon=True)
        self._worker.start()
        self.get_logger().info(
            f"model {self.detector.model_path} on {self.detector.device} ({self.detector.backend.name}); "
            f"subscribed to {self._topic} "
            f"({self._message_type.__name__}, {self._reliability.name.lower()})"
        )

    # Parameters ---------------------------------------------------------------------------

    def _parameter_values(self) -> dict:
        return {spec.name: self.get_parameter(spec.name).value for spec in PARAMETERS}

    def _check_parameters(self, parameters: list[Parameter]) -> SetParametersResult:
        """Refuse a change that makes the configuration invalid (ranges and types are already
        checked by the descriptors; this adds what spans fields, such as min <= max)."""
        ours = {p.name: p.value for p in parameters if p.name in PARAMETERS_BY_NAME}  # not use_sim_time
        values = self._parameter_values() | ours
        try:
            settings_from_values(values)
        except ConfigError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _apply_parameters(self, parameters: list[Parameter]) -> None:
        settings = settings_from_values(self._parameter_values())
        self.detector.config = settings.detector
        self._settings = settings  # one reference swap: a frame in flight sees old or new settings
        changed = ", ".join(f"{p.name}={p.value}" for p in parameters)
        self.get_logger().info(f"parameters changed: {changed}")

    @property
    def settings(self) -> NodeSettings:
        return self._settings

    # Subscription and QoS -----------------------------------------------------------------

    def _input_topic(self) -> str:
        """`image`, or with `compressed` the base topic's `/compressed` (image_transport's
        convention, so `-r image:=/camera/image_raw` also moves the compressed topic), unless
        `image/compressed` is remapped itself."""
        if not self._settings.compressed:
            return self.resolve_topic_name("image")
        remapped = self.resolve_topic_name("image/compressed")
        if remapped != self.resolve_topic_name("image/compressed", only_expand=True):
            return remapped
        return self.resolve_topic_name("image") + "/compressed"

    def _wanted_reliability(self) -> ReliabilityPolicy | None:
        """The parameter's choice, else what the publishers need (reliable only when they all
        are, as image_proc does); None while there is no publisher to follow."""
        choice = self._settings.qos_reliability
        if choice != "auto":
            return ReliabilityPolicy.RELIABLE if choice == "reliable" else ReliabilityPolicy.BEST_EFFORT
        publishers = self.get_publishers_info_by_topic(self._topic)
        if not publishers:
            return None
        if all(p.qos_profile.reliability == ReliabilityPolicy.RELIABLE for p in publishers):
            return ReliabilityPolicy.RELIABLE
        return ReliabilityPolicy.BEST_EFFORT

    def _subscribe(self, reliability: ReliabilityPolicy) -> None:
        if self._subscription is not None:
            self.destroy_subscription(self._subscription)
        qos = QoSProfile(depth=qos_profile_sensor_data.depth, reliability=reliability)
        self._subscription = self.create_subscription(self._message_type, self._topic, self._on_image, qos)
        self._reliability = reliability

    def _follow_publisher_reliability(self) -> None:
        wanted = self._wanted_reliability()
        if wanted is not None and wanted != self._reliability:
            self.get_logger().info(f"image publishers on {self._topic} need {wanted.name.lower()}: resubscribing")
            self._subscribe(wanted)

    @property
    def input_topic(self) -> str:
        return self._topic

    @property
    def reliability(self) -> ReliabilityPolicy:
        return self._reliability

    # Frames -------------------------------------------------------------------------------

    def _on_image(self, message: Image | CompressedImage) -> None:
        self.statistics.frame_received()
        if self._frames.put(PendingFrame(message, time.perf_counter())):
            self.statistics.frame_dropped()

    def _work(self) -> None:
        while (frame := self._frames.take()) is not None:
            try:
                self._process(frame)
            except Exception as exc:  # noqa: BLE001 - one bad frame must never stop the node
                if not self.context.ok():
                    return  # Ctrl-C or SIGTERM shut the context down mid-frame: nowhere to publish it
                self.statistics.frame_rejected("processing_error")
                self.get_logger().error(f"frame failed: {type(exc).__name__}: {exc}",
                                        throttle_duration_sec=LOG_THROTTLE_S)

    def _process(self, frame: PendingFrame) -> None:
        message = frame.message
        try:
            if isinstance(message, CompressedImage):
                image = decode_compressed(message.data, message.format)
            else:
                image = decode_raw(message.encoding, message.height, message.width, message.step, message.data,
                                   bool(message.is_bigendian))
        except ImageDecodeError as exc:
            self.statistics.frame_rejected(exc.reason)
            self.get_logger().warning(f"rejected a frame on {self._topic}: {exc}", throttle_duration_sec=LOG_THROTTLE_S)
            return
        settings = self._settings
        started = time.perf_counter()
        detection = self.detector.detect(image)
        detect_s = time.perf_counter() - started
        header = Header(stamp=message.header.stamp, frame_id=settings.frame_id)
        self._junctions.publish(junction_cloud(detection, settings.detector, header))
        self._parking_slots.publish(parking_slot_cloud(detection, settings.detector, header))
        self._slot_poses.publish(slot_pose_array(detection, settings.detector, header))
        self._slots.publish(slot_markers(detection, settings.detector, header))
        if settings.publish_debug_image:
            self._debug_image.publish(debug_image(image, detection, header))
        self.statistics.frame_processed(time.perf_counter() - frame.received, detect_s)

    # Diagnostics and shutdown -------------------------------------------------------------

    def _publish_diagnostics(self) -> None:
        header = Header(stamp=self.get_clock().now().to_msg())
        info = {"model": str(self.detector.model_path), "device": str(self.detector.device),
                "backend": self.detector.backend.name, "topic": self._topic,
                "reliability": self._reliability.name.lower()}
        name = f"{self.get_fully_qualified_name()}: parking slot detection"
        self._diagnostics.publish(diagnostic_array(self.statistics.snapshot(), header, name, info))

    def destroy_node(self) -> None:
        """Stop the worker (it finishes the frame in hand) before the publishers go away."""
        self._frames.close()
        self._worker.join(timeout=5.0)
        super().destroy_node()


def spin(node: LabclNode) -> None:
    """Spin until Ctrl-C, SIGTERM or rclpy shutdown."""
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:  # noqa: BLE001 - re-raised unless it is the shutdown itself
        # A signal shut the context down while a callback ran (the diagnostics timer's publish
        # fails) or as rclpy set up its next wait: that is the shutdown, not an error.
        if node.context.ok():
            raise
