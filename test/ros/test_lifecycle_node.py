"""LabclLifecycleNode over real DDS, driven only through the `lifecycle_msgs` services a lifecycle
manager calls (change_state, get_state, get_available_transitions) and the parameter services:
nothing before activate, answers with the input stamp while active, no image callback after
deactivate, a model swap in the running node, a bad model that fails configure and is fixed, the
tracks kept or cleared on deactivate, and shutdown and SIGINT in every state.

One node (with the tiny random checkpoint, every grid cell a junction at threshold 0.0) runs
through the first tests in order, as a manager would drive it; the tracks, shutdown and SIGINT
tests need nodes of their own, since finalized is the end.
"""

from __future__ import annotations

import importlib.util
import signal
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import rclpy
import torch
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rcl_interfaces.msg import Log
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from rclpy.qos import QoSProfile
from sensor_msgs.msg import Image, PointCloud2

from labcl_ros.config import DecodeConfig, DetectorConfig
from labcl_ros.detector import Detector
from labcl_ros.harness.node_process import NodeProcess
from labcl_ros.model.checkpoint import load_checkpoint, save_checkpoint
from labcl_ros.model.network import LaBCLNet
from labcl_ros.ros.lifecycle_node import LabclLifecycleNode
from labcl_ros.ros.messages import TRACK_JUNCTION_DTYPE, cloud_points, junction_cloud
from labcl_ros.ros.spinning import BackgroundSpin
from labcl_ros.vehicle_frame import VehicleFrame


def _load(name: str, file: str):
    spec = importlib.util.spec_from_file_location(name, Path(__file__).with_name(file))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


camera = _load("labcl_test_image_publisher", "image_publisher.py")
lifecycle = _load("labcl_test_lifecycle_client", "lifecycle_client.py")
wait_for = lifecycle.wait_for

TEST_CONFIG = DetectorConfig(decode=DecodeConfig(score_threshold=0.0))
NODE_PARAMETERS = {"device": "cpu", "decode.score_threshold": 0.0, "qos_reliability": "reliable"}
EXIT_WITHIN_S = 60.0  # a node that ignores SIGINT would hang for ever; a busy machine takes seconds
START_TIMEOUT_S = 180.0  # processes importing torch side by side on a busy machine
# A namespace of this file's own: test_node.py looks nodes up by the name labcl_node in /, and a
# node of a context shut down here can linger in the graph for a moment.
NAMESPACE = "/lifecycle_test"


def stamp_of(message) -> tuple[int, int]:
    return message.header.stamp.sec, message.header.stamp.nanosec


class Manager:
    """A lifecycle node in this process and a second node that manages it (lifecycle and parameter
    services), feeds it frames and listens to its junctions, /diagnostics and /rosout, spinning
    on one executor in a background thread."""

    def __init__(self, context: Context, checkpoint: Path, namespace: str = NAMESPACE) -> None:
        values = {"model_path": str(checkpoint), **NODE_PARAMETERS}
        self.node = LabclLifecycleNode(context=context, namespace=namespace,
                                       parameter_overrides=[Parameter(k, value=v) for k, v in values.items()])
        self.manager = rclpy.create_node("labcl_test_manager", namespace=namespace, context=context)
        self.junctions: dict[tuple[int, int], PointCloud2] = {}
        self.diagnostics: list[DiagnosticStatus] = []
        self.log: list[str] = []
        self.manager.create_subscription(PointCloud2, "junctions",
                                         lambda m: self.junctions.setdefault(stamp_of(m), m), QoSProfile(depth=20))
        self.manager.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, QoSProfile(depth=20))
        self.manager.create_subscription(Log, "/rosout", lambda m: self.log.append(m.msg), QoSProfile(depth=100))
        self.images = self.manager.create_publisher(Image, "image", QoSProfile(depth=10))
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.executor.add_node(self.manager)
        self._spinner = BackgroundSpin(self.executor).start()
        target = self.node.get_fully_qualified_name()
        self.lifecycle = lifecycle.LifecycleClient(self.manager, target)
        self.parameters = AsyncParameterClient(self.manager, target)
        assert self.parameters.wait_for_services(timeout_sec=lifecycle.DEADLINE_S)

    def _on_diagnostics(self, message: DiagnosticArray) -> None:
        self.diagnostics += [s for s in message.status if s.name.startswith(self.node.get_fully_qualified_name())]

    def set(self, **values) -> list:
        return lifecycle.waiting.set_parameters(self.parameters, **values)

    def subscribed(self) -> bool:
        """Whether the node has a subscription to `image` (the graph, as any other node sees it)."""
        return self.images.get_subscription_count() > 0

    def topics(self) -> set[str]:
        """The topics the node publishes or subscribes to (from the graph), less those every
        lifecycle node has in every state."""
        name, namespace = self.node.get_name(), self.node.get_namespace()
        always = {"/diagnostics", "/rosout", "/parameter_events",
                  f"{self.node.get_fully_qualified_name()}/transition_event"}
        return {topic for topic, _ in self.node.get_publisher_names_and_types_by_node(name, namespace)
                + self.node.get_subscriber_names_and_types_by_node(name, namespace)} - always

    def send(self, index: int, sec: int) -> tuple[int, int]:
        """Publish frame `index` stamped `sec` (the node must be subscribed); its stamp."""
        message = camera.frame_message(index, 160, 120, "bgr8", 0, None)
        message.header.stamp.sec = sec
        self.images.publish(message)
        return stamp_of(message)

    def answer(self, index: int, sec: int) -> PointCloud2:
        """Send a frame and wait for the node's junctions with its stamp."""
        stamp = self.send(index, sec)
        wait_for(lambda: stamp in self.junctions, f"the answer to frame {stamp}")
        return self.junctions[stamp]

    def diagnostics_when(self, state: str, **values: str) -> dict[str, str]:
        """The values of the first diagnostics status in `state` with these values."""
        return lifecycle.waiting.diagnostics_when(self.diagnostics, {"state": state, **values})

    def close(self) -> None:
        self._spinner.stop()
        self.node.destroy_node()
        self.manager.destroy_node()


def expected_junctions(detector: Detector, index: int, cloud: PointCloud2) -> np.ndarray:
    image = camera.frame_image(index, 160, 120)
    return cloud_points(junction_cloud(VehicleFrame.from_detection(detector.detect(image), TEST_CONFIG), cloud.header))


def assert_same_points(got: PointCloud2, want: np.ndarray) -> None:
    points = cloud_points(got)
    assert len(points) == len(want) > 0
    for name in want.dtype.names:
        np.testing.assert_allclose(points[name], want[name], rtol=1e-5, atol=1e-5, err_msg=name)


@pytest.fixture(scope="module")
def stack(context: Context, tiny_checkpoint: Path) -> Iterator[Manager]:
    """The node the tests from here to the shutdown tests drive in turn, in this file's order."""
    manager = Manager(context, tiny_checkpoint)
    yield manager
    manager.close()


@pytest.fixture(scope="module")
def other_checkpoint(tiny_checkpoint: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The tiny network with other random weights: other scores for the same frame."""
    torch.manual_seed(1)
    model = LaBCLNet(load_checkpoint(tiny_checkpoint).model.config).eval()
    return save_checkpoint(tmp_path_factory.mktemp("other") / "other.pt", model, metadata={"note": "other weights"})


def test_it_starts_unconfigured_with_nothing_loaded(stack: Manager) -> None:
    assert stack.lifecycle.state() == "unconfigured"
    assert stack.lifecycle.available_transitions() == ["configure", "shutdown"]
    assert stack.node.detector is None and stack.node.settings is None and stack.node.get_name() == "labcl_node"
    assert not stack.subscribed()
    assert stack.topics() == set()  # no image, no outputs
    values = stack.diagnostics_when("unconfigured")
    assert "model" not in values and "topic" not in values


def test_outputs_only_while_active_and_no_image_callback_after_deactivate(stack: Manager, tiny_checkpoint) -> None:
    reference = Detector(tiny_checkpoint, TEST_CONFIG, device="cpu")
    stack.lifecycle.walk("configure")
    assert stack.lifecycle.state() == "inactive"
    assert stack.node.detector is not None and stack.node.detector.model_path == tiny_checkpoint
    assert not stack.subscribed() and f"{NAMESPACE}/junctions" in stack.topics()  # loaded, outputs, no input
    assert stack.diagnostics_when("inactive", model=str(tiny_checkpoint))
    stack.send(0, 50)  # taken in by nobody: never answered (see the end)

    stack.lifecycle.walk("activate")
    assert stack.lifecycle.state() == "active"
    wait_for(stack.subscribed, "the image subscription")
    first = stack.answer(0, 100)
    assert stamp_of(first) == (100, 12345) and first.header.frame_id == "base_link"
    assert_same_points(first, expected_junctions(reference, 0, first))
    stack.diagnostics_when("active", frames_processed="1", topic=f"{NAMESPACE}/image")

    stack.lifecycle.walk("deactivate")
    assert stack.lifecycle.state() == "inactive" and not stack.subscribed()
    assert stack.node.statistics.snapshot().received == 1
    # Nobody subscribes now, so these reach no callback (a volatile reader that joins later never
    # gets them): the next activation's answer shows they were never taken in.
    for index in range(3):
        stack.send(index, 200 + index)
    stack.diagnostics_when("inactive", frames_received="1", frames_processed="1")
    assert stack.lifecycle.available_transitions() == ["activate", "cleanup", "shutdown"]

    stack.lifecycle.walk("activate")
    wait_for(stack.subscribed, "the image subscription again")
    stack.answer(1, 300)
    assert sorted(stack.junctions) == [(100, 12345), (300, 12345)]
    assert stack.node.statistics.snapshot().received == 2  # image callbacks: one per active frame


def test_read_only_parameters_wait_for_cleanup_then_the_model_is_swapped(stack: Manager, tiny_checkpoint,
                                                                         other_checkpoint) -> None:
    assert stack.lifecycle.state() == "active"
    for name, value in (("model_path", str(other_checkpoint)), ("backend", "torch")):
        (result,) = stack.set(**{name: value})
        assert not result.successful and "unconfigured" in result.reason, result.reason
    stack.lifecycle.walk("deactivate", "cleanup")
    assert stack.lifecycle.state() == "unconfigured" and stack.node.detector is None
    assert stack.topics() == set()  # outputs destroyed with the model
    # A run-time parameter set meanwhile is read by the next configure, with the others.
    assert all(r.successful for r in stack.set(model_path=str(other_checkpoint), backend="torch", frame_id="odom"))

    stack.lifecycle.walk("configure", "activate")
    assert stack.node.detector.model_path == other_checkpoint and stack.node.detector.backend.name == "torch"
    assert stack.node.settings.model_path == str(other_checkpoint)
    wait_for(stack.subscribed, "the image subscription")
    cloud = stack.answer(2, 400)
    assert cloud.header.frame_id == "odom"
    assert_same_points(cloud, expected_junctions(Detector(other_checkpoint, TEST_CONFIG, device="cpu"), 2, cloud))
    old = expected_junctions(Detector(tiny_checkpoint, TEST_CONFIG, device="cpu"), 2, cloud)
    new = cloud_points(cloud)
    assert len(new) != len(old) or not np.allclose(new["score"], old["score"], atol=1e-3)  # another model's
    stack.diagnostics_when("active", model=str(other_checkpoint), backend="torch")


def test_a_model_that_cannot_be_loaded_fails_configure_and_the_node_recovers(stack: Manager, tiny_checkpoint,
                                                                              tmp_path: Path) -> None:
    stack.lifecycle.walk("deactivate", "cleanup")
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(b"PK\x03\x04 this is not a checkpoint")
    for path, reason in ((tmp_path / "missing.pt", f"{tmp_path / 'missing.pt'}: checkpoint file not found"),
                         (corrupt, str(corrupt))):
        assert all(r.successful for r in stack.set(model_path=str(path)))
        assert not stack.lifecycle.change("configure")
        assert stack.lifecycle.state() == "unconfigured" and stack.node.detector is None
        assert stack.lifecycle.available_transitions() == ["configure", "shutdown"]
        wait_for(lambda reason=reason: any("configure failed" in line and reason in line for line in stack.log),
                 f"the reason in the log: {reason}")
    assert all(r.successful for r in stack.set(model_path=str(tiny_checkpoint), backend="auto"))
    stack.lifecycle.walk("configure", "activate")
    wait_for(stack.subscribed, "the image subscription")
    cloud = stack.answer(3, 500)
    assert_same_points(cloud, expected_junctions(Detector(tiny_checkpoint, TEST_CONFIG, device="cpu"), 3, cloud))


# Nodes of their own from here: finalized is the end of a node. ----------------------------

def test_tracks_are_kept_over_deactivate_only_with_keep_on_deactivate(context: Context, tiny_checkpoint: Path) -> None:
    """The same frame before and after a deactivate and activate, the car standing still
    (motion_source none): with tracking.keep_on_deactivate its tracks go on (same IDs, one more
    hit); without it, set at run time, they start again with new IDs."""
    manager = Manager(context, tiny_checkpoint, namespace="/keep_tracks")
    tracks: dict[tuple[int, int], PointCloud2] = {}
    manager.manager.create_subscription(PointCloud2, "tracks/junctions", lambda m: tracks.setdefault(stamp_of(m), m),
                                        QoSProfile(depth=20))

    def tracked(sec: int) -> np.ndarray:
        stamp = stamp_of(manager.answer(0, sec))
        wait_for(lambda: stamp in tracks, f"the tracks of frame {stamp}")
        return cloud_points(tracks[stamp], TRACK_JUNCTION_DTYPE)

    def restart() -> None:
        manager.lifecycle.walk("deactivate", "activate")
        wait_for(manager.subscribed, "the image subscription")

    try:
        assert all(r.successful for r in manager.set(**{"tracking.motion_source": "none",
                                                        "tracking.keep_on_deactivate": True}))
        manager.lifecycle.walk("configure", "activate")
        wait_for(manager.subscribed, "the image subscription")
        wait_for(lambda: manager.node.count_subscribers("/keep_tracks/tracks/junctions") > 0, "the tracks listener")
        first = tracked(100)
        assert len(first) > 0 and np.all(first["hits"] == 1)
        restart()
        kept = tracked(101)
        assert kept["track_id"].tolist() == first["track_id"].tolist() and np.all(kept["hits"] == 2)

        assert all(r.successful for r in manager.set(**{"tracking.keep_on_deactivate": False}))
        restart()
        fresh = tracked(102)
        assert len(fresh) == len(first) and np.all(fresh["hits"] == 1)
        assert fresh["track_id"].min() > first["track_id"].max()  # new tracks, IDs never reused
    finally:
        manager.close()


BEFORE_SHUTDOWN = {"unconfigured": (), "inactive": ("configure",), "active": ("configure", "activate")}


@pytest.mark.parametrize("state", list(BEFORE_SHUTDOWN))
def test_shutdown_from_each_state_releases_everything(context: Context, tiny_checkpoint: Path, state: str) -> None:
    manager = Manager(context, tiny_checkpoint, namespace=f"/shutdown_{state}")
    try:
        manager.lifecycle.walk(*BEFORE_SHUTDOWN[state])
        assert manager.lifecycle.state() == state
        worker = manager.node._worker
        assert manager.lifecycle.change(f"shutdown_from_{state}")
        assert manager.lifecycle.state() == "finalized"
        assert manager.lifecycle.available_transitions() == []
        assert manager.node.detector is None and manager.node._worker is None
        assert worker is None or not worker.is_alive()
        assert not manager.subscribed()
        assert manager.topics() == set()
        manager.diagnostics_when("finalized")
    finally:
        manager.close()


def test_sigint_in_each_state_exits_0(tiny_checkpoint: Path, ros_node) -> None:
    """The real `labcl_lifecycle_node` process, one per state (started side by side), each brought
    to its state over the lifecycle services, the active one answering a frame, then Ctrl-C."""
    processes = {
        state: NodeProcess(command=[sys.executable, "-m", "labcl_ros.tools.lifecycle_node"],
                           namespace=f"/sigint_{state}",
                           parameters={"model_path": str(tiny_checkpoint), **NODE_PARAMETERS}).start()
        for state in ("unconfigured", "inactive", "active", "finalized")
    }
    walks = {**BEFORE_SHUTDOWN, "finalized": ("configure", "shutdown_from_inactive")}
    node, context = ros_node("labcl_test_sigint_manager")
    answers: list[PointCloud2] = []
    node.create_subscription(PointCloud2, "/sigint_active/junctions", answers.append, QoSProfile(depth=10))
    images = node.create_publisher(Image, "/sigint_active/image", QoSProfile(depth=10))
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    try:
        with BackgroundSpin(executor):
            for state, process in processes.items():
                client = lifecycle.LifecycleClient(node, f"/sigint_{state}/labcl_node", START_TIMEOUT_S)
                process.check_alive()
                client.walk(*walks[state])
                assert client.state() == state
            wait_for(lambda: images.get_subscription_count() > 0, "the active node's subscription")
            images.publish(camera.frame_message(0, 160, 120, "bgr8", 0, None))
            wait_for(lambda: len(answers) == 1, "the active node's answer")
            assert stamp_of(answers[0]) == (100, 12345)
        for state, process in processes.items():
            code, _ = process.stop(signal.SIGINT, timeout=EXIT_WITHIN_S)
            log = process.log()
            assert code == 0, f"{state}: exit code {code}\n{log}"
            assert "Traceback" not in log, f"{state}:\n{log}"
    finally:
        for process in processes.values():
            process.stop(signal.SIGKILL)
