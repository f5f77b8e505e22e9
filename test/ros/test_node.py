"""LabclNode over real DDS (the session's isolated ROS_DOMAIN_ID from test/conftest.py): frames
from other processes and from this one, every encoding, bad input, parameters, drops, diagnostics,
slots for a planner.

The node runs with the tiny random checkpoint and `decode.score_threshold: 0.0`, so every grid
cell is a junction and the slot rules find slots: every output is checked against
`Detector.detect` on the same frame, which is what the node must reproduce.
"""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
import threading
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest
import rclpy
import torch
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseArray
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import CompressedImage, Image, PointCloud2
from visualization_msgs.msg import Marker, MarkerArray

from labcl_ros.config import DecodeConfig, DetectorConfig
from labcl_ros.detector import Detection, Detector, DeviceError, image_slots
from labcl_ros.imaging import SUPPORTED_ENCODINGS, decode_compressed, decode_raw, encode_compressed
from labcl_ros.model.checkpoint import CheckpointError
from labcl_ros.ros.diagnostics import StatisticsSnapshot
from labcl_ros.ros.messages import cloud_points, junction_cloud, slot_markers, slot_points
from labcl_ros.ros.node import LabclNode
from labcl_ros.ros.spinning import BackgroundSpin
from labcl_ros.structures import SHAPE_L, SHAPE_T, SLOT_PARALLEL, SLOT_PERPENDICULAR, Junctions, Slots
from labcl_ros.vehicle_frame import VehicleFrame
from labcl_ros.visualization import draw_detection

REPO_ROOT = Path(__file__).resolve().parents[2]
PUBLISHER_SCRIPT = Path(__file__).with_name("image_publisher.py")
LARGE_SHM_PROFILE = REPO_ROOT / "config" / "fastdds_large_shm.xml"
DEADLINE_S = 60.0  # only for failing instead of hanging on a busy machine; nothing asserts on time
TEST_CONFIG = DetectorConfig(decode=DecodeConfig(score_threshold=0.0))
NODE_OVERRIDES = {"decode.score_threshold": 0.0, "publish_debug_image": True}

_spec = importlib.util.spec_from_file_location("labcl_test_image_publisher", PUBLISHER_SCRIPT)
camera = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(camera)
_spec = importlib.util.spec_from_file_location("labcl_test_waiting", Path(__file__).with_name("waiting.py"))
waiting = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(waiting)
wait_for = waiting.wait_for
set_parameters = waiting.set_parameters


def diagnostic_values(status: DiagnosticStatus) -> dict[str, str]:
    return {kv.key: kv.value for kv in status.values}


class Harness:
    """A LabclNode and a listener node spinning on one executor in a background thread."""

    def __init__(self, context: Context, checkpoint: Path, **overrides) -> None:
        values = {"model_path": str(checkpoint), "device": "cpu", **NODE_OVERRIDES, **overrides}
        self.node = LabclNode(context=context,
                              parameter_overrides=[Parameter(k, value=v) for k, v in values.items()])
        self.listener = rclpy.create_node("labcl_test_listener", context=context)
        self.junctions: dict[tuple[int, int], PointCloud2] = {}
        self.slots: dict[tuple[int, int], MarkerArray] = {}
        self.parking_slots: dict[tuple[int, int], PointCloud2] = {}
        self.slot_poses: dict[tuple[int, int], PoseArray] = {}
        self.debug_images: dict[tuple[int, int], Image] = {}
        self.diagnostics: list[DiagnosticStatus] = []
        qos = QoSProfile(depth=20)
        self.listener.create_subscription(PointCloud2, "junctions", self._store(self.junctions), qos)
        self.listener.create_subscription(MarkerArray, "slots", self._store(self.slots), qos)
        self.listener.create_subscription(PointCloud2, "parking_slots", self._store(self.parking_slots), qos)
        self.listener.create_subscription(PoseArray, "slot_poses", self._store(self.slot_poses), qos)
        self.listener.create_subscription(Image, "debug_image", self._store(self.debug_images), qos)
        self.listener.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, qos)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.executor.add_node(self.listener)
        self._spinner = BackgroundSpin(self.executor).start()
        for publisher in (self.node._junctions, self.node._slots, self.node._parking_slots, self.node._slot_poses):
            wait_for(lambda publisher=publisher: publisher.get_subscription_count() > 0, "the listener to match")

    @staticmethod
    def _store(into: dict) -> Callable:
        def store(message) -> None:
            header = message.markers[0].header if isinstance(message, MarkerArray) else message.header
            into[(header.stamp.sec, header.stamp.nanosec)] = message

        return store

    def _on_diagnostics(self, message: DiagnosticArray) -> None:
        self.diagnostics += [s for s in message.status if s.name.startswith("/labcl_node")]

    def publisher(self, message_type: type, topic: str, reliability: ReliabilityPolicy = ReliabilityPolicy.RELIABLE):
        publisher = self.listener.create_publisher(message_type, topic, QoSProfile(depth=10, reliability=reliability))
        wait_for(lambda: publisher.get_subscription_count() > 0, f"the node to subscribe to {topic}")
        return publisher

    def send(self, publisher, message) -> PointCloud2:
        """Publish and wait for the node's junctions with the same stamp."""
        key = (message.header.stamp.sec, message.header.stamp.nanosec)
        publisher.publish(message)
        self.wait_answer(key)
        return self.junctions[key]

    def wait_answer(self, key: tuple[int, int], debug: bool = False) -> None:
        """Wait until every output of the frame stamped `key` has arrived."""
        outputs = [self.junctions, self.parking_slots, self.slot_poses, self.slots] + ([self.debug_images] * debug)
        wait_for(lambda: all(key in output for output in outputs), f"the answer to frame {key}")

    def wait_rejected(self, total: int) -> None:
        wait_for(lambda: self.node.statistics.snapshot().rejected_total >= total, f"{total} rejected frames")

    def diagnostics_when(self, condition: Callable[[dict[str, str]], bool], what: str) -> DiagnosticStatus:
        """The first diagnostics status whose values meet `condition`. The node reports once a
        second and counts a frame after publishing its outputs, so a report may lag an answer."""
        def find() -> DiagnosticStatus | None:
            return next((s for s in list(self.diagnostics) if condition(diagnostic_values(s))), None)

        wait_for(lambda: find() is not None, what)
        return find()

    def close(self) -> None:
        self._spinner.stop()
        self.node.destroy_node()
        self.listener.destroy_node()


@pytest.fixture
def harness_factory(context: Context, tiny_checkpoint: Path) -> Iterator[Callable[..., Harness]]:
    made: list[Harness] = []

    def make(**overrides) -> Harness:
        made.append(Harness(context, tiny_checkpoint, **overrides))
        return made[-1]

    yield make
    for harness in made:
        harness.close()


@pytest.fixture(scope="module")
def reference(tiny_checkpoint: Path) -> Detector:
    return Detector(tiny_checkpoint, TEST_CONFIG, device="cpu")


def check_answer(harness: Harness, stamp: tuple[int, int], image_bgr: np.ndarray, reference: Detector,
                 debug: bool = False) -> None:
    """The node's messages for one frame against Detector.detect on the same image."""
    harness.wait_answer(stamp, debug)
    cloud, markers = harness.junctions[stamp], harness.slots[stamp]
    expected = reference.detect(image_bgr)
    assert len(expected.junctions) > 0 and len(expected.slots) > 0, "the test scene must produce detections"
    assert (cloud.header.stamp.sec, cloud.header.stamp.nanosec) == stamp and cloud.header.frame_id == "base_link"
    assert [f.name for f in cloud.fields] == ["x", "y", "z", "yaw", "score", "shape", "u", "v"]
    got = cloud_points(cloud)
    want = cloud_points(junction_cloud(VehicleFrame.from_detection(expected, TEST_CONFIG), cloud.header))
    assert len(got) == len(want)
    for name in want.dtype.names:
        np.testing.assert_allclose(got[name], want[name], rtol=1e-5, atol=1e-5, err_msg=name)
    # Metres and pixels agree with the PS2.0 mapping: x = (v0 - v) * 10 / 600 around the image centre.
    height, width = image_bgr.shape[:2]
    np.testing.assert_allclose(got["x"], (height / 2 - got["v"]) * 10 / 600, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(got["y"], (width / 2 - got["u"]) * 10 / 600, rtol=1e-4, atol=1e-4)

    assert markers.markers[0].action == Marker.DELETEALL
    want_markers = slot_markers(VehicleFrame.from_detection(expected, TEST_CONFIG), cloud.header).markers
    assert [(m.ns, m.id, m.type) for m in markers.markers] == [(m.ns, m.id, m.type) for m in want_markers]
    assert all(m.header.frame_id == "base_link" and m.header.stamp == cloud.header.stamp for m in markers.markers)
    for got_marker, want_marker in zip(markers.markers[1:], want_markers[1:]):
        np.testing.assert_allclose([(p.x, p.y) for p in got_marker.points],
                                   [(p.x, p.y) for p in want_marker.points], atol=1e-5)

    check_planner_slots(harness.parking_slots[stamp], harness.slot_poses[stamp], expected, TEST_CONFIG, cloud.header)

    if debug:
        debug = harness.debug_images[stamp]
        assert debug.encoding == "bgr8" and debug.header == cloud.header
        drawn = decode_raw(debug.encoding, debug.height, debug.width, debug.step, debug.data, False)
        # Equal up to a pixel rounded the other way by float noise in the last digit.
        assert np.mean(drawn != draw_detection(image_bgr, expected)) < 1e-3


def check_planner_slots(cloud: PointCloud2, poses: PoseArray, expected: Detection, config: DetectorConfig,
                        header) -> None:
    """`parking_slots` and `slot_poses` of one frame against the slots the Detector found: the same
    slots in the same order, with the input stamp and the configured frame."""
    assert cloud.header == header and poses.header == header
    points = slot_points(cloud)
    geometry = VehicleFrame.from_detection(expected, config).slots
    slots = expected.slots
    assert len(points) == len(poses.poses) == len(slots)
    np.testing.assert_allclose(np.stack([points["x"], points["y"]], axis=1), geometry.centre, atol=1e-5)
    np.testing.assert_allclose(np.stack([points["ax"], points["ay"]], axis=1), geometry.a, atol=1e-5)
    np.testing.assert_allclose(np.stack([points["bx"], points["by"]], axis=1), geometry.b, atol=1e-5)
    np.testing.assert_allclose(points["yaw"], geometry.yaw, atol=1e-5)
    np.testing.assert_allclose(points["width"], geometry.width, atol=1e-5)
    np.testing.assert_allclose(points["depth"], geometry.depth, atol=1e-5)
    np.testing.assert_array_equal(points["z"], 0.0)
    np.testing.assert_allclose(points["score"], slots.score, rtol=1e-6)
    assert points["kind"].tolist() == slots.kind.tolist()
    assert points["junction_a"].tolist() == slots.a.tolist() and points["junction_b"].tolist() == slots.b.tolist()
    # Pose k is slot k: at its centre on the ground, turned by its yaw about z.
    position = np.array([(p.position.x, p.position.y, p.position.z) for p in poses.poses]).reshape(-1, 3)
    rotation = np.array([(p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w)
                         for p in poses.poses]).reshape(-1, 4)
    np.testing.assert_allclose(position, np.column_stack([geometry.centre, np.zeros(len(slots))]), atol=1e-9)
    np.testing.assert_allclose(rotation[:, :2], 0.0)
    np.testing.assert_allclose(np.arctan2(2 * rotation[:, 3] * rotation[:, 2], 1 - 2 * rotation[:, 2] ** 2),
                               geometry.yaw, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(rotation, axis=1), 1.0)


# Frames from another process ------------------------------------------------------------

@pytest.mark.parametrize("size", [(600, 600), (1920, 1080)], ids=["600x600", "1920x1080"])
@pytest.mark.parametrize("reliability", ["reliable", "best_effort"])
def test_frames_from_another_process_are_all_answered(harness_factory, reference, size, reliability) -> None:
    harness = harness_factory()
    width, height = size
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO_ROOT), os.environ.get("PYTHONPATH", "")]))
    if reliability == "best_effort":
        # Best effort between processes needs the large shared-memory segment on the publishing
        # side (the default ~0.5 MB segment loses 1 MB frames): what a camera driver needs too.
        env["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(LARGE_SHM_PROFILE)
    count = 3
    result = subprocess.run(
        [sys.executable, str(PUBLISHER_SCRIPT), "--width", str(width), "--height", str(height),
         "--reliability", reliability, "--count", str(count)],
        env=env, capture_output=True, text=True, timeout=2 * DEADLINE_S)
    assert result.returncode == 0, result.stderr
    wanted = ReliabilityPolicy.RELIABLE if reliability == "reliable" else ReliabilityPolicy.BEST_EFFORT
    assert harness.node.reliability == wanted  # followed the publisher's reliability
    for index in range(count):
        stamp = (100 + index, 12345)
        check_answer(harness, stamp, camera.frame_image(index, width, height), reference, debug=True)
    assert harness.node.statistics.snapshot().dropped == 0


# Encodings and bad input ----------------------------------------------------------------

def test_every_encoding_with_padded_rows(harness_factory, reference) -> None:
    harness = harness_factory(qos_reliability="reliable")
    publisher = harness.publisher(Image, "image")
    index = 0
    for encoding in SUPPORTED_ENCODINGS:
        for padding in (0, 5):
            for big_endian in (False, True):
                message = camera.frame_message(index, 160, 120, encoding, padding, None)
                message.is_bigendian = big_endian
                message.header.stamp.sec = 200 + index
                harness.send(publisher, message)
                image = decode_raw(encoding, 120, 160, message.step, message.data, big_endian)
                check_answer(harness, (200 + index, 12345), image, reference)
                index += 1
    assert harness.node.statistics.snapshot().rejected_total == 0


@pytest.mark.parametrize("fmt", ["jpeg", "png"])
def test_compressed_input(harness_factory, reference, fmt) -> None:
    harness = harness_factory(compressed=True, qos_reliability="reliable")
    assert harness.node.input_topic == "/image/compressed"
    publisher = harness.publisher(CompressedImage, "image/compressed")
    message = camera.frame_message(0, 200, 160, "bgr8", 0, fmt)
    harness.send(publisher, message)
    image = decode_compressed(message.data, fmt)
    check_answer(harness, (100, 12345), image, reference)


def _bad_raw_frames() -> list[tuple[str, Image]]:
    good = camera.frame_message(0, 64, 48, "bgr8", 0, None)
    cases = []
    for reason, changes in [
        ("unsupported_encoding", {"encoding": "yuv422"}),
        ("unsupported_encoding", {"encoding": "16UC1"}),
        ("data_too_short", {"data": good.data[:-1]}),
        ("zero_size", {"width": 0, "step": 0, "data": good.data[:0]}),
        ("step_too_small", {"step": 64 * 3 - 1}),
    ]:
        message = camera.frame_message(0, 64, 48, "bgr8", 0, None)
        for name, value in changes.items():
            setattr(message, name, value)
        cases.append((reason, message))
    return cases


def test_bad_raw_input_is_counted_and_the_node_keeps_answering(harness_factory) -> None:
    harness = harness_factory(qos_reliability="reliable")
    publisher = harness.publisher(Image, "image")
    cases = _bad_raw_frames()
    for total, (_, message) in enumerate(cases, start=1):
        publisher.publish(message)
        harness.wait_rejected(total)
        good = camera.frame_message(1, 64, 48, "rgb8", 2, None)
        good.header.stamp.sec = 300 + total
        harness.send(publisher, good)  # still answering
    # The last good frame comes after every bad one: a report that counts it counts them all.
    status = harness.diagnostics_when(lambda v: v["frames_processed"] == str(len(cases)), "the last frame counted")
    values = diagnostic_values(status)
    assert values["frames_rejected"] == str(len(cases))
    assert values["rejected_unsupported_encoding"] == "2"
    for reason in ("data_too_short", "zero_size", "step_too_small"):
        assert values[f"rejected_{reason}"] == "1"
    assert status.level in (DiagnosticStatus.OK, DiagnosticStatus.WARN)


def test_bad_compressed_input_is_counted(harness_factory) -> None:
    harness = harness_factory(compressed=True, qos_reliability="reliable")
    publisher = harness.publisher(CompressedImage, "image/compressed")
    png = encode_compressed(camera.frame_image(0, 32, 32), "png")
    bad = [("undecodable", "jpeg", b"garbage that is no image"),
           ("undecodable", "png", png[:40]),
           ("unsupported_format", "tiff", png),
           ("format_mismatch", "jpeg", png)]
    for total, (_, fmt, data) in enumerate(bad, start=1):
        message = CompressedImage(format=fmt)
        message.data.frombytes(data)
        publisher.publish(message)
        harness.wait_rejected(total)
    good = camera.frame_message(0, 64, 48, "bgr8", 0, "png")
    harness.send(publisher, good)
    assert harness.node.statistics.snapshot().rejected == {"format_mismatch": 1, "undecodable": 2,
                                                           "unsupported_format": 1}


# Threading: only the newest frame -------------------------------------------------------

def _idle(snapshot: StatisticsSnapshot) -> bool:
    return snapshot.received == snapshot.processed + snapshot.dropped + snapshot.rejected_total


def test_only_the_newest_frame_is_kept_while_the_model_is_busy(harness_factory) -> None:
    harness = harness_factory(qos_reliability="reliable", publish_debug_image=False)
    publisher = harness.publisher(Image, "image")
    release, busy = threading.Event(), threading.Event()
    detect = harness.node.detector.detect

    def slow_detect(image, config=None):
        busy.set()
        release.wait(DEADLINE_S)
        return detect(image, config)

    harness.node.detector.detect = slow_detect
    frames = [camera.frame_message(k, 64, 48, "bgr8", 0, None) for k in range(6)]
    publisher.publish(frames[0])
    wait_for(busy.is_set, "the worker to start on frame 0")
    for frame in frames[1:]:
        publisher.publish(frame)
    wait_for(lambda: harness.node.statistics.snapshot().received == 6, "all frames to arrive")
    release.set()
    wait_for(lambda: (105, 12345) in harness.junctions, "the newest frame's answer")
    # Done once every frame received is processed or dropped: a queued frame would be processed first.
    wait_for(lambda: _idle(harness.node.statistics.snapshot()), "the node to finish its frames")
    assert list(harness.junctions) == [(100, 12345), (105, 12345)]  # in order of arrival: the newest last
    snapshot = harness.node.statistics.snapshot()
    assert snapshot.dropped == 4 and snapshot.processed == 2


# Parameters through the parameter services ----------------------------------------------

def test_run_time_parameters_applied_and_refused(harness_factory, reference) -> None:
    harness = harness_factory(qos_reliability="reliable", publish_debug_image=False)
    publisher = harness.publisher(Image, "image")
    client = AsyncParameterClient(harness.listener, "labcl_node")
    assert client.wait_for_services(timeout_sec=DEADLINE_S)

    # A valid change applies from the next frame: fewer junctions, and a new frame_id.
    (result,) = set_parameters(client, **{"decode.score_threshold": 0.5})
    assert result.successful
    (result,) = set_parameters(client, frame_id="odom")
    assert result.successful
    assert harness.node.settings.detector.decode.score_threshold == 0.5
    image = camera.frame_image(0, 600, 600)
    cloud = harness.send(publisher, camera.frame_message(0, 600, 600, "bgr8", 0, None))
    expected_config = DetectorConfig(decode=DecodeConfig(score_threshold=0.5))
    expected = Detector(reference.model_path, expected_config, device="cpu").detect(image)
    assert cloud.header.frame_id == "odom" and cloud.width == len(expected.junctions) < 64
    np.testing.assert_allclose(cloud_points(cloud)["score"], expected.junctions.score, rtol=1e-5)

    # Refused, with a reason, old value kept: min > max, out of range, wrong type, read only.
    refused = {
        "slots.parallel_min_sq": (0.5, "larger than parallel_max_sq"),
        "decode.score_threshold": (1.5, "out of range"),
        "geometry.metres_per_pixel": ("far", "type"),
        "model_path": ("/elsewhere.pt", "read-only"),
    }
    for name, (value, reason) in refused.items():
        before = harness.node.get_parameter(name).value
        (result,) = set_parameters(client, **{name: value})
        assert not result.successful and reason in result.reason.lower(), (name, result.reason)
        assert harness.node.get_parameter(name).value == before
    assert harness.node.settings.detector.slots.parallel_min_sq == DetectorConfig().slots.parallel_min_sq

    # rclpy's own parameter stays settable.
    (result,) = set_parameters(client, use_sim_time=False)
    assert result.successful, result.reason

    # Geometry is tunable too, and the debug image can be switched on.
    assert all(r.successful for r in set_parameters(client, **{"geometry.metres_per_pixel": 0.02,
                                                     "publish_debug_image": True}))
    message = camera.frame_message(1, 600, 600, "bgr8", 0, None)
    cloud = harness.send(publisher, message)
    wait_for(lambda: (101, 12345) in harness.debug_images, "the debug image after switching it on")
    points = cloud_points(cloud)
    np.testing.assert_allclose(points["x"], (300 - points["v"]) * 0.02, rtol=1e-4, atol=1e-4)


def test_descriptors_have_descriptions_ranges_and_read_only(harness_factory) -> None:
    harness = harness_factory(qos_reliability="reliable")
    client = AsyncParameterClient(harness.listener, "labcl_node")
    assert client.wait_for_services(timeout_sec=DEADLINE_S)
    names = ["decode.score_threshold", "slots.depth_parallel_m", "geometry.origin_u", "model_path", "device"]
    future = client.describe_parameters(names)
    wait_for(future.done, "describe_parameters")
    descriptors = {d.name: d for d in future.result().descriptors}
    assert all(descriptors[name].description for name in names)
    score = descriptors["decode.score_threshold"].floating_point_range[0]
    assert (score.from_value, score.to_value) == (0.0, 1.0)
    assert descriptors["model_path"].read_only and descriptors["device"].read_only
    assert not descriptors["decode.score_threshold"].read_only


# QoS follows the publisher ----------------------------------------------------------------

def test_subscription_follows_the_publishers_reliability(harness_factory) -> None:
    harness = harness_factory()
    assert harness.node.reliability == ReliabilityPolicy.BEST_EFFORT  # sensor-data QoS before any publisher
    reliable = harness.listener.create_publisher(Image, "image", QoSProfile(depth=1))
    wait_for(lambda: harness.node.reliability == ReliabilityPolicy.RELIABLE, "a reliable subscription")
    best_effort = harness.listener.create_publisher(
        Image, "image", QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))
    wait_for(lambda: harness.node.reliability == ReliabilityPolicy.BEST_EFFORT, "best effort for a mixed set")
    harness.listener.destroy_publisher(best_effort)
    wait_for(lambda: harness.node.reliability == ReliabilityPolicy.RELIABLE, "reliable again")
    harness.listener.destroy_publisher(reliable)


def test_diagnostics_report_rates_latency_model_and_device(harness_factory, tiny_checkpoint) -> None:
    harness = harness_factory(qos_reliability="reliable", publish_debug_image=False)
    publisher = harness.publisher(Image, "image")
    for index in range(3):
        harness.send(publisher, camera.frame_message(index, 120, 120, "bgr8", 0, None))
    status = harness.diagnostics_when(lambda v: v["frames_processed"] == "3", "the third frame counted")
    values = diagnostic_values(status)
    assert status.name == "/labcl_node: parking slot detection" and status.hardware_id == "cpu"
    assert values["model"] == str(tiny_checkpoint) and values["device"] == "cpu"
    assert values["backend"] == harness.node.detector.backend.name == "onnx"
    assert values["frames_received"] == values["frames_processed"] == "3" and values["frames_dropped"] == "0"
    assert values["topic"] == "/image" and values["reliability"] == "reliable"
    for key in ("input_rate_hz", "processed_rate_hz", "latency_median_ms", "latency_p95_ms",
                "detect_median_ms", "detect_p95_ms"):
        assert float(values[key]) >= 0.0, key
    assert float(values["latency_p95_ms"]) >= float(values["latency_median_ms"]) > 0.0


def test_destroying_the_node_ends_its_worker(context, tiny_checkpoint) -> None:
    """What lets the node exit at once on Ctrl-C: the worker waiting for a frame wakes and ends
    (one left waiting would hold every exit for destroy_node's join timeout)."""
    node = LabclNode(context=context, parameter_overrides=[Parameter("model_path", value=str(tiny_checkpoint))])
    worker = node._worker
    assert worker.is_alive()
    node.destroy_node()
    assert not worker.is_alive()


def test_missing_or_corrupt_model_stops_the_node_at_start(context, tmp_path) -> None:
    with pytest.raises(CheckpointError, match="not found"):
        LabclNode(context=context, parameter_overrides=[Parameter("model_path", value=str(tmp_path / "no.pt"))])
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(b"PK\x03\x04 this is not a checkpoint")
    with pytest.raises(CheckpointError, match="corrupt.pt"):
        LabclNode(context=context, parameter_overrides=[Parameter("model_path", value=str(corrupt))])


@pytest.mark.skipif(torch.cuda.is_available(), reason="CUDA is present here")
def test_cuda_missing_falls_back_or_refuses_when_required(context, tiny_checkpoint) -> None:
    def node(**values) -> LabclNode:
        values = {"model_path": str(tiny_checkpoint), **values}
        return LabclNode(context=context, parameter_overrides=[Parameter(k, value=v) for k, v in values.items()])

    fallback = node(device="cuda")
    try:
        assert fallback.detector.device.type == "cpu"
    finally:
        fallback.destroy_node()
    with pytest.raises(DeviceError, match="CUDA is not available"):
        node(device="cuda", require_device=True)


def test_known_slot_values_in_metres_and_pixels_through_dds(harness_factory) -> None:
    """A scene whose junctions and slot are known (the detector returns them, as a trained model
    would): the node's messages carry exactly those numbers, with the geometry parameters."""
    harness = harness_factory(qos_reliability="reliable", publish_debug_image=False,
                              **{"geometry.metres_per_pixel": 0.02, "geometry.origin_u": 300.0,
                                 "geometry.origin_v": 450.0})
    junctions = Junctions(x=[0.35, 0.65], y=[0.5, 0.5], direction=[np.pi / 2, np.pi / 2],
                          shape=[SHAPE_T, SHAPE_L], score=[0.9, 0.75])
    slots = Slots(a=[0], b=[1], score=[0.75], kind=[SLOT_PERPENDICULAR],
                  polygon=[[[0.35, 0.5], [0.65, 0.5], [0.65, 0.8], [0.35, 0.8]]])
    harness.node.detector.detect = lambda image, config=None: Detection(junctions, slots,
                                                                         (image.shape[1], image.shape[0]))
    publisher = harness.publisher(Image, "image")
    cloud = harness.send(publisher, camera.frame_message(0, 600, 600, "bgr8", 0, None))
    points = cloud_points(cloud)
    # Pixels (210, 300) and (390, 300); origin pixel (300, 450) at 0.02 m / px.
    np.testing.assert_allclose(points["u"], [210, 390], rtol=1e-6)
    np.testing.assert_allclose(points["v"], [300, 300], rtol=1e-6)
    np.testing.assert_allclose(points["x"], [3.0, 3.0], rtol=1e-6)
    np.testing.assert_allclose(points["y"], [1.8, -1.8], rtol=1e-6)
    np.testing.assert_allclose(np.abs(points["yaw"]), [np.pi, np.pi], rtol=1e-6)  # pointing backwards
    assert points["shape"].tolist() == [0, 1]
    (slot,) = [m for m in harness.slots[(100, 12345)].markers if m.ns == "slots"]
    np.testing.assert_allclose([(p.x, p.y) for p in slot.points],
                               [(3.0, 1.8), (3.0, -1.8), (-0.6, -1.8), (-0.6, 1.8), (3.0, 1.8)], atol=1e-6)


def test_planner_slots_of_a_known_scene_through_dds(harness_factory) -> None:
    """Four junctions that the slot rules pair into a perpendicular slot ahead and a parallel slot
    on the right: `parking_slots` and `slot_poses` carry their geometry, kind, score and junction
    indices, in the configured frame with the input stamp."""
    harness = harness_factory(qos_reliability="reliable", publish_debug_image=False, frame_id="odom",
                              **{"geometry.metres_per_pixel": 0.02, "geometry.origin_u": 300.0,
                                 "geometry.origin_v": 450.0, "slots.depth_perpendicular_m": 4.8})
    junctions = Junctions(x=[0.35, 0.65, 0.8, 0.8], y=[0.4, 0.4, 0.25, 0.75],
                          direction=[-np.pi / 2, -np.pi / 2, 0.0, 0.0],
                          shape=[SHAPE_T, SHAPE_T, SHAPE_T, SHAPE_L], score=[0.9, 0.8, 0.7, 0.95])
    found: list[Detection] = []

    def detect(image: np.ndarray, config=None) -> Detection:  # the Detector's slot rules on known junctions
        size = (image.shape[1], image.shape[0])
        found.append(Detection(junctions, image_slots(junctions, size, harness.node.detector.config), size))
        return found[-1]

    harness.node.detector.detect = detect
    publisher = harness.publisher(Image, "image")
    message = camera.frame_message(0, 600, 600, "bgr8", 0, None)
    message.header.stamp.sec, message.header.stamp.nanosec = 1_700_000_123, 456_789
    junction_cloud_message = harness.send(publisher, message)
    stamp = (1_700_000_123, 456_789)
    cloud, poses = harness.parking_slots[stamp], harness.slot_poses[stamp]
    assert (cloud.header.stamp.sec, cloud.header.stamp.nanosec) == stamp and cloud.header.frame_id == "odom"
    (detection,) = found
    assert detection.slots.pairs.tolist() == [[0, 1], [2, 3]]
    check_planner_slots(cloud, poses, detection, harness.node.settings.detector, cloud.header)
    points = slot_points(cloud)
    # Pixels (210, 240) and (390, 240) are 4.2 m ahead of the origin pixel (300, 450), 1.8 m to
    # each side; the parallel slot's entrance runs from 6 m ahead to level with the origin, 3.6 m to
    # the right.
    np.testing.assert_allclose(np.stack([points["ax"], points["ay"], points["bx"], points["by"]], axis=1),
                               [[4.2, 1.8, 4.2, -1.8], [6.0, -3.6, 0.0, -3.6]], atol=1e-5)
    np.testing.assert_allclose(np.stack([points["x"], points["y"]], axis=1), [[4.2 + 2.4, 0.0], [3.0, -3.6 - 1.1]],
                               atol=1e-5)
    np.testing.assert_allclose(points["yaw"], [0.0, -np.pi / 2], atol=1e-6)
    np.testing.assert_allclose(points["width"], [3.6, 6.0], rtol=1e-6)
    np.testing.assert_allclose(points["depth"], [4.8, 2.2], rtol=1e-6)
    assert points["kind"].tolist() == [SLOT_PERPENDICULAR, SLOT_PARALLEL]
    np.testing.assert_allclose(points["score"], [0.8, 0.7], rtol=1e-6)
    assert points["junction_a"].tolist() == [0, 2] and points["junction_b"].tolist() == [1, 3]
    ends = cloud_points(junction_cloud_message)
    np.testing.assert_allclose(ends["x"][points["junction_b"]], points["bx"], atol=1e-6)
    np.testing.assert_allclose(ends["y"][points["junction_b"]], points["by"], atol=1e-6)
    np.testing.assert_allclose([(p.position.x, p.position.y) for p in poses.poses], [(6.6, 0.0), (3.0, -4.7)],
                               atol=1e-9)
    np.testing.assert_allclose([(p.orientation.z, p.orientation.w) for p in poses.poses],
                               [(0.0, 1.0), (-np.sqrt(0.5), np.sqrt(0.5))], atol=1e-12)


def test_a_frame_without_slots_gives_empty_planner_messages(harness_factory) -> None:
    harness = harness_factory(qos_reliability="reliable", publish_debug_image=False)
    lone = Junctions(x=[0.4], y=[0.4], direction=[0.0], shape=[SHAPE_T], score=[0.9])
    harness.node.detector.detect = lambda image, config=None: Detection(lone, Slots.empty(),
                                                                         (image.shape[1], image.shape[0]))
    publisher = harness.publisher(Image, "image")
    harness.send(publisher, camera.frame_message(0, 160, 120, "bgr8", 0, None))
    stamp = (100, 12345)
    cloud, poses = harness.parking_slots[stamp], harness.slot_poses[stamp]
    assert harness.junctions[stamp].width == 1
    for header in (cloud.header, poses.header):
        assert (header.stamp.sec, header.stamp.nanosec) == stamp and header.frame_id == "base_link"
    assert (cloud.width, cloud.height, len(cloud.data), cloud.point_step) == (0, 1, 0, 56)
    assert [f.name for f in cloud.fields] == ["x", "y", "z", "yaw", "width", "depth", "ax", "ay", "bx", "by",
                                              "kind", "score", "junction_a", "junction_b"]
    assert len(slot_points(cloud)) == 0 and len(poses.poses) == 0


@pytest.mark.parametrize(
    ("compressed", "remaps", "topic"),
    [
        (False, ["image:=/cam/avm/image_raw"], "/cam/avm/image_raw"),
        (True, ["image:=/cam/avm/image_raw"], "/cam/avm/image_raw/compressed"),  # image_transport's way
        (True, ["image/compressed:=/cam/jpeg"], "/cam/jpeg"),
        (True, [], "/image/compressed"),
    ],
)
def test_input_topic_follows_remapping(context, tiny_checkpoint, compressed, remaps, topic) -> None:
    cli_args = ["--ros-args", *[arg for remap in remaps for arg in ("-r", remap)]]
    node = LabclNode(context=context, cli_args=cli_args, parameter_overrides=[
        Parameter("model_path", value=str(tiny_checkpoint)), Parameter("compressed", value=compressed)])
    try:
        assert node.input_topic == topic
        assert any(name == topic for name, _ in node.get_subscriber_names_and_types_by_node("labcl_node", "/"))
    finally:
        node.destroy_node()


def test_backend_parameter_defaults_to_auto_which_is_onnx_runtime_on_the_cpu(context, tiny_checkpoint) -> None:
    model = Parameter("model_path", value=str(tiny_checkpoint))
    for overrides, expected in (([], "onnx"), ([Parameter("backend", value="torch")], "torch")):
        node = LabclNode(context=context, parameter_overrides=[model, *overrides])
        try:
            assert node.detector.backend.name == expected
            assert node.get_parameter("backend").value == (overrides[0].value if overrides else "auto")
        finally:
            node.destroy_node()
