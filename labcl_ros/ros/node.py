"""`LabclNode`: images in, junctions (PointCloud2), slots for a planner (PointCloud2 and
PoseArray) and for RViz (MarkerArray), a debug image and /diagnostics out; with tracking, odometry
in and the same outputs as tracks (`tracks/*`, with stable IDs). All detection is the `Detector`'s
and all tracking the `TrackingPipeline`'s; this file is conversion, QoS and threading.

The subscription callback only hands the newest message to a worker thread (an older one still
waiting is dropped and counted), so a slow model never builds a queue and latency stays bounded.

`SlotDetectionMixin` is all of it in four steps (configure, activate, deactivate, cleanup), shared
by `LabclNode`, which runs the first two in its constructor, and by the managed
`LabclLifecycleNode` (lifecycle_node.py), which runs them on lifecycle transitions.
"""

from __future__ import annotations

import gc
import threading
import time
from dataclasses import dataclass

import rclpy
import torch
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import SetParametersResult
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.publisher import Publisher
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import CompressedImage, Image, PointCloud2
from std_msgs.msg import Header
from visualization_msgs.msg import MarkerArray

from labcl_ros.bag.odometry import odometry_sample
from labcl_ros.config import ConfigError
from labcl_ros.detector import Detector
from labcl_ros.imaging import ImageDecodeError, decode_compressed, decode_raw
from labcl_ros.ros.diagnostics import FrameStatistics, diagnostic_array
from labcl_ros.ros.messages import (
    TRACK_MESSAGES,
    debug_image,
    junction_cloud,
    parking_slot_cloud,
    slot_markers,
    slot_pose_array,
)
from labcl_ros.ros.parameters import NODE_NAME, PARAMETERS, PARAMETERS_BY_NAME, NodeSettings, settings_from_values
from labcl_ros.tracking.pipeline import FrameResult, TrackingPipeline, published_tracks

DIAGNOSTICS_PERIOD_S = 1.0
QOS_CHECK_PERIOD_S = 0.5
LOG_THROTTLE_S = 5.0
OUTPUT_QOS = QoSProfile(depth=5)  # reliable, volatile: what RViz and recorders subscribe with
ODOMETRY_QOS = QoSProfile(depth=50)  # a second of 50 Hz odometry may wait while the executor is busy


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

    def close(self) -> bool:
        """Wake the worker to end; True when a frame it had not taken yet is discarded."""
        with self._ready:
            self._closed = True
            self._ready.notify_all()
            return self._frame is not None


class SlotDetectionMixin:
    """What labcl_node and labcl_lifecycle_node share, mixed into an rclpy Node or LifecycleNode.

    The constructor declares the parameters and starts /diagnostics (in every state). Then:
    `_configure` checks the parameters, loads the model and creates the outputs; `_activate`
    starts the worker and subscribes; `_deactivate` unsubscribes and stops the worker;
    `_cleanup` destroys the outputs and releases the model. Inputs are made in `_create_inputs`
    and outputs in `_create_outputs` only, so a lifecycle node's outputs are lifecycle publishers.
    """

    # The lifecycle node lets read-only parameters (model_path, device, backend, ...) change while
    # unconfigured; labcl_node declares them read only.
    SETTABLE_WHILE_UNCONFIGURED = False

    def __init__(self, **kwargs) -> None:
        super().__init__(NODE_NAME, **kwargs)
        try:
            for spec in PARAMETERS:
                self.declare_parameter(spec.name, spec.default, spec.descriptor(self.SETTABLE_WHILE_UNCONFIGURED))
            # A misspelt name in a params file would otherwise be ignored without a word.
            unknown = sorted(name for name in self._parameter_overrides if not self.has_parameter(name))
            if unknown:
                raise ConfigError(f"unknown parameter '{unknown[0]}' for {NODE_NAME} (from --params-file or -p; "
                                  f"known: {', '.join(spec.name for spec in PARAMETERS)})")
        except Exception:
            super().destroy_node()  # no half-made node left in the graph (its parameter services)
            raise
        self.add_on_set_parameters_callback(self._check_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)

        self.detector: Detector | None = None  # loaded by _configure, released by _cleanup
        self.pipeline: TrackingPipeline | None = None  # likewise: the tracks, the ego-motion
        self._odometry = None  # the odometry subscription, while active
        self._odometry_frame = ""  # frame_id of the odometry last received
        self._tracks_unpublished = 0  # frames without an odometry pose for output_frame odometry
        self._settings: NodeSettings | None = None
        self.statistics = FrameStatistics()
        self._message_type: type = Image
        self._topic = ""
        self._outputs: list[Publisher] = []
        self._subscription = None
        self._reliability: ReliabilityPolicy | None = None
        self._qos_timer = None
        self._frames: LatestFrame | None = None
        self._worker: threading.Thread | None = None  # runs while active

        self._diagnostics = self.create_publisher(DiagnosticArray, "/diagnostics", QoSProfile(depth=10))
        self.create_timer(DIAGNOSTICS_PERIOD_S, self._publish_diagnostics)

    @property
    def lifecycle_state(self) -> str:
        return "active"

    # Lifecycle steps ----------------------------------------------------------------------

    def _configure(self) -> None:
        """Check the parameters, load the model, create the outputs. Raises what stops it
        (ConfigError, CheckpointError, DeviceError, ValueError, InvalidTopicNameException) with
        nothing changed."""
        settings = settings_from_values(self._parameter_values())
        topic = self._input_topic(settings.compressed)
        # CheckpointError / DeviceError: a node without its model must not run.
        detector = Detector(settings.model_path or None, settings.detector, settings.device, settings.require_device,
                            settings.backend)
        self._settings, self.detector, self._topic = settings, detector, topic
        self.pipeline = TrackingPipeline(settings.detector, settings.tracking)
        self._message_type = CompressedImage if settings.compressed else Image
        self.statistics = FrameStatistics()  # a new model, new figures
        self._create_outputs()
        self.get_logger().info(f"model {detector.model_path} on {detector.device} ({detector.backend.name})")

    def _create_outputs(self) -> None:
        """Every output publisher (the lifecycle node's are lifecycle publishers); `_cleanup`
        destroys what `_output` made."""
        self._junctions = self._output(PointCloud2, "junctions", OUTPUT_QOS)
        self._parking_slots = self._output(PointCloud2, "parking_slots", OUTPUT_QOS)
        self._slot_poses = self._output(PoseArray, "slot_poses", OUTPUT_QOS)
        self._slots = self._output(MarkerArray, "slots", OUTPUT_QOS)
        self._track_outputs = [(self._output(message_type, topic, OUTPUT_QOS), build)
                               for topic, message_type, build in TRACK_MESSAGES]
        self._debug_image = self._output(Image, "debug_image", QoSProfile(depth=1))

    def _output(self, message_type: type, topic: str, qos: QoSProfile) -> Publisher:
        self._outputs.append(self._create_output_publisher(message_type, topic, qos))
        return self._outputs[-1]

    def _create_output_publisher(self, message_type: type, topic: str, qos: QoSProfile) -> Publisher:
        return self.create_publisher(message_type, topic, qos)

    def _destroy_output_publisher(self, publisher: Publisher) -> None:
        self.destroy_publisher(publisher)

    def _activate(self) -> None:
        """Start the worker, then subscribe."""
        self._frames = LatestFrame()
        self._worker = threading.Thread(target=self._work, args=(self._frames,), name="labcl_inference",
                                        daemon=True)
        self._worker.start()
        self._create_inputs()
        self.get_logger().info(f"subscribed to {self._topic} "
                               f"({self._message_type.__name__}, {self._reliability.name.lower()})")

    def _create_inputs(self) -> None:
        """Every subscription, and the timer that follows the image publishers' QoS; `_destroy_inputs`
        undoes it."""
        self._subscribe(self._wanted_reliability() or qos_profile_sensor_data.reliability)
        self._qos_timer = self.create_timer(QOS_CHECK_PERIOD_S, self._follow_publisher_reliability)
        self._odometry = self.create_subscription(Odometry, "odom", self._on_odometry, ODOMETRY_QOS)

    def _destroy_inputs(self) -> None:
        if self._odometry is not None:
            self.destroy_subscription(self._odometry)
            self._odometry = None
        if self._qos_timer is not None:
            self.destroy_timer(self._qos_timer)
            self._qos_timer = None
        if self._subscription is not None:
            self.destroy_subscription(self._subscription)
            self._subscription, self._reliability = None, None

    def _deactivate(self) -> None:
        """Unsubscribe (no image is received, decoded or run any more), then stop the worker; the
        tracks are cleared unless `tracking.keep_on_deactivate`."""
        self._destroy_inputs()
        self._stop_worker()
        if self.pipeline is not None and not self._settings.tracking.keep_on_deactivate:
            self.pipeline.reset()

    def _stop_worker(self) -> None:
        """The worker finishes the frame in hand; one still waiting is dropped (and counted)."""
        if self._worker is None:
            return
        if self._frames.close():
            self.statistics.frame_dropped()
        self._worker.join(timeout=5.0)
        self._frames, self._worker = None, None

    def _cleanup(self) -> None:
        """Destroy the outputs and release the model and its memory."""
        for publisher in self._outputs:
            self._destroy_output_publisher(publisher)
        self._outputs.clear()
        on_cuda = self.detector is not None and self.detector.device.type == "cuda"
        self.detector, self.pipeline, self._settings = None, None, None
        gc.collect()  # the model's tensors and ONNX Runtime session go with the last reference
        if on_cuda:
            torch.cuda.empty_cache()  # hand torch's cached GPU memory back to the driver

    def _release(self) -> None:
        """Back to nothing loaded from any state (shutdown, an error in a transition)."""
        self._deactivate()
        self._cleanup()

    # Parameters ---------------------------------------------------------------------------

    def _parameter_values(self) -> dict:
        return {spec.name: self.get_parameter(spec.name).value for spec in PARAMETERS}

    def _check_parameters(self, parameters: list[Parameter]) -> SetParametersResult:
        """Refuse a change that makes the configuration invalid (ranges and types are already
        checked by the descriptors; this adds what spans fields, such as min <= max), and one of a
        read-only parameter while a model is loaded (the lifecycle node declares them settable)."""
        ours = {p.name: p.value for p in parameters if p.name in PARAMETERS_BY_NAME}  # not use_sim_time
        fixed = [name for name in ours if PARAMETERS_BY_NAME[name].read_only]
        if fixed and self.detector is not None:
            return SetParametersResult(successful=False, reason=f"'{fixed[0]}' can only be changed while "
                                       "unconfigured: clean the node up first")
        values = self._parameter_values() | ours
        try:
            settings_from_values(values)
        except ConfigError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _apply_parameters(self, parameters: list[Parameter]) -> None:
        if self.detector is not None:  # unconfigured, the next configure reads them
            settings = settings_from_values(self._parameter_values())
            self.detector.config = settings.detector
            self.pipeline.configure(settings.detector, settings.tracking)
            if not settings.tracking.enabled:
                self.pipeline.reset()
            self._settings = settings  # one reference swap: a frame in flight sees old or new settings
        changed = ", ".join(f"{p.name}={p.value}" for p in parameters)
        self.get_logger().info(f"parameters changed: {changed}")

    @property
    def settings(self) -> NodeSettings | None:
        """The checked parameter values in use; None while unconfigured."""
        return self._settings

    # Subscription and QoS -----------------------------------------------------------------

    def _input_topic(self, compressed: bool) -> str:
        """`image`, or with `compressed` the base topic's `/compressed` (image_transport's
        convention, so `-r image:=/camera/image_raw` also moves the compressed topic), unless
        `image/compressed` is remapped itself."""
        if not compressed:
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
    def reliability(self) -> ReliabilityPolicy | None:
        """The image subscription's reliability; None while not subscribed."""
        return self._reliability

    # Frames -------------------------------------------------------------------------------

    def _on_image(self, message: Image | CompressedImage) -> None:
        self.statistics.frame_received()
        if self._frames.put(PendingFrame(message, time.perf_counter())):
            self.statistics.frame_dropped()

    def _on_odometry(self, message: Odometry) -> None:
        """Into the ego-motion's buffer (thread-safe); what it refuses is counted there."""
        pipeline = self.pipeline
        if pipeline is None or not self._settings.tracking.enabled:
            return
        self._odometry_frame = message.header.frame_id
        pipeline.add_odometry(*odometry_sample(message))

    def _work(self, frames: LatestFrame) -> None:
        while (frame := frames.take()) is not None:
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
        settings, pipeline = self._settings, self.pipeline
        started = time.perf_counter()
        candidates = self.detector.detect(image, pipeline.candidate_config)
        detect_s = time.perf_counter() - started
        stamp = message.header.stamp
        result = pipeline.step(candidates, image, stamp.sec * 1_000_000_000 + stamp.nanosec)
        header = Header(stamp=stamp, frame_id=settings.frame_id)
        raw = result.vehicle
        self._junctions.publish(junction_cloud(raw, header))
        self._parking_slots.publish(parking_slot_cloud(raw, header))
        self._slot_poses.publish(slot_pose_array(raw, header))
        self._slots.publish(slot_markers(raw, header))
        if result.tracks is not None:
            self._publish_tracks(result, header)
        if settings.publish_debug_image:
            self._debug_image.publish(debug_image(image, result.detection, header))
        self.statistics.frame_processed(time.perf_counter() - frame.received, detect_s)

    def _publish_tracks(self, result: FrameResult, header: Header) -> None:
        """The tracks at the image's stamp, in `frame_id`, or with `tracking.output_frame`
        odometry in the odometry's frame (a frame without an odometry pose publishes no tracks)."""
        output_frame = self._settings.tracking.output_frame
        tracks = published_tracks(result, output_frame)
        if tracks is None:
            self._tracks_unpublished += 1
            return
        if output_frame == "odometry":
            header = Header(stamp=header.stamp, frame_id=self._odometry_frame)
        for publisher, build in self._track_outputs:
            publisher.publish(build(tracks, header))

    # Diagnostics and shutdown -------------------------------------------------------------

    def _publish_diagnostics(self) -> None:
        header = Header(stamp=self.get_clock().now().to_msg())
        info = {}
        if self.detector is not None:
            info |= {"model": str(self.detector.model_path), "device": str(self.detector.device),
                     "backend": self.detector.backend.name}
        if self.pipeline is not None and self._settings.tracking.enabled:
            info |= self.pipeline.diagnostics() | {"tracks_unpublished": str(self._tracks_unpublished)}
        if self._subscription is not None:
            info |= {"topic": self._topic, "reliability": self._reliability.name.lower()}
        name = f"{self.get_fully_qualified_name()}: parking slot detection"
        self._diagnostics.publish(diagnostic_array(self.statistics.snapshot(), header, name, info,
                                                   self.lifecycle_state))

    def destroy_node(self) -> None:
        """Stop the worker (it finishes the frame in hand) before the publishers go away."""
        self._stop_worker()
        super().destroy_node()


class LabclNode(SlotDetectionMixin, Node):
    """`labcl_node`: configured and active from its constructor until it is destroyed."""

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        try:
            self._configure()
        except Exception:
            Node.destroy_node(self)  # no half-made node left in the graph (its parameter services)
            raise
        self._activate()


def spin(node: Node) -> None:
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
