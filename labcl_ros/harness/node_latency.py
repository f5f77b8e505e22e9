"""End to end through the real `labcl_node` process (`labcl_bench --node`): a frame published over
DDS on this host to its junctions and slots (and with tracking on, its track junctions and slots)
received back, closed loop and at a camera's rate."""

from __future__ import annotations

import importlib.util
import logging
import os
import tempfile
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from labcl_ros.backends import CACHE_DIR_ENV
from labcl_ros.harness.node_process import NodeProcess
from labcl_ros.harness.stages import RawImage, Timing
from labcl_ros.ros.fastdds import profile_environment

LOG = logging.getLogger(__name__)
NODE_NAMESPACE = "/labcl_bench"
NODE_START_TIMEOUT_S = 120.0
NODE_ANSWER_TIMEOUT_S = 60.0  # per frame, on a busy machine; each wait ends with the answer
STOP_TIMEOUT_S = 10.0
DIAGNOSTICS_TIMEOUT_S = 5.0  # the node reports once a second
NS = 1_000_000_000


class NodeLatencyError(RuntimeError):
    """The node did not start or did not answer; the message says which."""


def node_available() -> bool:
    return importlib.util.find_spec("labcl_ros.tools.node") is not None


def node_backend_parameter() -> bool:
    from labcl_ros.ros.parameters import PARAMETERS_BY_NAME

    return "backend" in PARAMETERS_BY_NAME


def node_latency(checkpoint: Path, frames: Sequence[np.ndarray], encoding: str, backend: str, runs: int, warmup: int,
                 rate_hz: float, threads: int, profile: Path | None = None, export_cache: Path | None = None,
                 tracking: bool = True) -> dict[str, Any]:
    """End to end through the real `labcl_node` in its own process: a frame published
    (reliable, over DDS on this host) to its outputs received back: junctions and slots, and
    with `tracking` (the node's default) its track junctions and slots too.

    `frames` are sent in turn, over and over, stamped at `rate_hz` (a drive, so that the
    tracker sees the car move; where the sequence starts again, the car jumps back).
    Closed loop first (the next frame goes out when the last one is answered: pure latency),
    then open loop at `rate_hz` (camera-like: how many frames are answered, and how late).
    Topics live under /labcl_bench, so a live node in the same ROS domain is never fed. Both
    processes get the Fast DDS `profile` (the launch file's large shared-memory one by default),
    this one only when it starts its first participant here: Fast DDS reads it once per process.
    `export_cache` replaces the node's ONNX export cache folder."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Image, PointCloud2
    from visualization_msgs.msg import MarkerArray

    from labcl_ros.ros.spinning import BackgroundSpin

    answers = ("junctions", "slots", *(("tracks/junctions", "tracks/slots") if tracking else ()))
    topics = {name: f"{NODE_NAMESPACE}/{name}" for name in ("image", "odom", "diagnostics", *answers)}
    transport = profile_environment(profile)
    env = dict(os.environ, OMP_NUM_THREADS=str(threads), **transport)
    if export_cache is not None:
        env[CACHE_DIR_ENV] = str(export_cache)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    # Reliable, as this publisher: following it would resubscribe once, losing a frame if mid-run.
    parameters = {"model_path": checkpoint, "device": "cpu", "qos_reliability": "reliable",
                  "tracking.enabled": tracking}
    if node_backend_parameter():
        parameters["backend"] = backend
    elif backend != "torch":
        LOG.warning("labcl_node has no 'backend' parameter: it runs the torch backend")
        backend = "torch"
    remaps = {**{name: topics[name] for name in ("image", "odom", *answers)}, "/diagnostics": topics["diagnostics"]}
    context = rclpy.Context()
    saved = {name: os.environ.get(name) for name in transport}
    os.environ.update(transport)
    try:
        rclpy.init(context=context)
        node = rclpy.create_node("labcl_bench", context=context)
    finally:  # this process's environment is the caller's again (the node has its own)
        for name, value in saved.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value
    answered: dict[int, list[float]] = {}
    lock = threading.Condition()

    def on_output(message: PointCloud2 | MarkerArray) -> None:
        stamp = message.header.stamp if isinstance(message, PointCloud2) else message.markers[0].header.stamp
        with lock:
            answered.setdefault(stamp.sec * NS + stamp.nanosec, []).append(time.perf_counter())
            lock.notify_all()

    diagnostics: list[tuple[float, dict[str, str]]] = []  # (received, the node's key/values)

    def on_diagnostics(message: DiagnosticArray) -> None:
        with lock:
            diagnostics.extend((time.perf_counter(), {v.key: v.value for v in status.values})
                               for status in message.status)
            lock.notify_all()

    qos = QoSProfile(depth=5, reliability=ReliabilityPolicy.RELIABLE)
    node.create_subscription(DiagnosticArray, topics["diagnostics"], on_diagnostics, QoSProfile(depth=10))
    publisher = node.create_publisher(Image, topics["image"], QoSProfile(depth=1,
                                                                         reliability=ReliabilityPolicy.RELIABLE))
    for name in answers:
        node.create_subscription(PointCloud2 if name.endswith("junctions") else MarkerArray, topics[name], on_output,
                                 qos)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    spinner = BackgroundSpin(executor).start()
    raws = [RawImage.from_bgr(image, encoding) for image in frames]
    sent: dict[int, float] = {}

    def stamp_ns(index: int) -> int:
        return round(index * NS / rate_hz)

    def publish(index: int) -> None:
        raw = raws[index % len(raws)]
        message = Image(height=raw.height, width=raw.width, encoding=raw.encoding, step=raw.step, data=raw.data)
        message.header.stamp.sec, message.header.stamp.nanosec = divmod(stamp_ns(index), NS)
        sent[index] = time.perf_counter()
        publisher.publish(message)

    def complete(index: int) -> bool:
        return len(answered.get(stamp_ns(index), ())) >= len(answers)

    def latency(index: int) -> float:
        return max(answered[stamp_ns(index)]) - sent[index]

    # The node's log lives only as long as the measurement: it is read only for an error at start.
    with tempfile.TemporaryDirectory(prefix="labcl_bench_node_") as logs:
        process = NodeProcess(parameters=parameters, log_path=Path(logs) / "node.log", env=env, remaps=remaps,
                              own_session=False).start()
        try:
            deadline = time.monotonic() + NODE_START_TIMEOUT_S
            # Probe with frame 0 until the node answers: matching is only complete on both sides then.
            while not complete(0):
                if not process.alive():
                    raise NodeLatencyError(f"labcl_node exited with {process.returncode} at start: "
                                           f"{process.log().strip()[-500:]}")
                if time.monotonic() > deadline:
                    raise NodeLatencyError(f"labcl_node did not answer on {topics['junctions']} within "
                                           f"{NODE_START_TIMEOUT_S} s")
                if publisher.get_subscription_count() > 0:
                    publish(0)
                with lock:
                    lock.wait_for(lambda: complete(0), 1.0)
            closed = []
            for index in range(1, warmup + runs + 1):
                publish(index)
                with lock:
                    if not lock.wait_for(lambda index=index: complete(index), NODE_ANSWER_TIMEOUT_S):
                        raise NodeLatencyError(f"labcl_node did not answer frame {index} within "
                                               f"{NODE_ANSWER_TIMEOUT_S} s")
                if index > warmup:
                    closed.append(latency(index))
            # The node's own figures over its last frames (the probes, the warm-up and the closed
            # loop): from a report made after the closed loop ended.
            ended = time.perf_counter()
            with lock:
                lock.wait_for(lambda: any(at > ended for at, _ in diagnostics), DIAGNOSTICS_TIMEOUT_S)
                in_node = next((values for at, values in diagnostics if at > ended), None)
            first = warmup + runs + 1
            period = 1.0 / rate_hz
            start = time.perf_counter()
            for k in range(runs):
                index = first + k
                time.sleep(max(0.0, start + k * period - time.perf_counter()))
                publish(index)
            with lock:
                lock.wait_for(lambda: complete(first + runs - 1), NODE_ANSWER_TIMEOUT_S)
                finished = time.perf_counter()
                open_loop = [latency(i) for i in range(first, first + runs) if complete(i)]
        finally:
            process.stop(timeout=STOP_TIMEOUT_S)
            spinner.stop()
            node.destroy_node()
            context.try_shutdown()
    closed_timing = Timing.of(closed)
    return {
        "closed_loop_ms": closed_timing.as_dict(),
        "closed_loop_fps": 1e3 / closed_timing.median_ms,
        "in_node_median_ms": _in_node(in_node),
        "open_loop": {"rate_hz": rate_hz, "sent": runs, "answered": len(open_loop),
                      "answered_per_second": len(open_loop) / (finished - start),
                      **({"latency_ms": Timing.of(open_loop).as_dict()} if open_loop else {})},
        "image": f"{raws[0].width} x {raws[0].height} {raws[0].encoding}, reliable",
        "frames": len(raws),
        "tracking": tracking,
        "answers": list(answers),
        "backend": backend,
        "fastdds_profile": str(profile) if transport else "Fast DDS defaults",
    }


def _in_node(values: dict[str, str] | None) -> dict[str, float] | str:
    """The node's medians from its /diagnostics: receipt of a frame to its last output published,
    and Detector.detect alone."""
    if values is None:
        return f"not reported within {DIAGNOSTICS_TIMEOUT_S:.0f} s"
    try:
        return {"frame": float(values["latency_median_ms"]), "detect": float(values["detect_median_ms"])}
    except (KeyError, ValueError) as exc:
        return f"not in the node's diagnostics ({exc})"
