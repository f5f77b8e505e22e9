"""What the node adds to `Detector.detect`: decoding the image message, building and publishing
PointCloud2 and MarkerArray (and the debug image), and the hand-over to the worker thread (the
command is `python -m labcl_ros.tools.latency`).

Runs a `LabclNode` in this process under the namespace /labcl_latency (so no live node is fed)
and a camera stand-in that publishes bgr8 frames over DDS, one at a time, each when the previous
one was answered. Per frame it takes the node's own timings (callback to last publish, and
detect alone) and the camera's (publish to slots received), and reports median and 95th
percentile of each minus detect, plus the conversion alone without DDS.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile
from sensor_msgs.msg import Image, PointCloud2
from std_msgs.msg import Header
from visualization_msgs.msg import MarkerArray

from labcl_ros.imaging import decode_raw
from labcl_ros.ros.diagnostics import LATENCY_WINDOW
from labcl_ros.ros.messages import debug_image, junction_cloud, raw_image, slot_markers
from labcl_ros.ros.node import LabclNode
from labcl_ros.ros.spinning import BackgroundSpin
from labcl_ros.vehicle_frame import VehicleFrame

NAMESPACE = "/labcl_latency"
ANSWER_TIMEOUT_S = 30.0


def _median_p95_ms(seconds: np.ndarray) -> dict[str, float]:
    median, p95 = np.percentile(seconds, [50, 95]) * 1e3
    return {"median_ms": float(median), "p95_ms": float(p95)}


def test_frame(size: int, seed: int = 0) -> np.ndarray:
    """A bird's-eye-like frame: grey asphalt with white lines."""
    rng = np.random.default_rng(seed)
    image = rng.integers(70, 110, (size, size, 3), dtype=np.uint8)
    for k in range(1, 5):
        image[:, k * size // 5 - 2:k * size // 5 + 2] = 230
    image[size // 2 - 2:size // 2 + 2] = 230
    return image


def measure_added_latency(model_path: str | Path, frames: int = 100, warmup: int = 10, size: int = 600,
                          device: str = "cpu", debug: bool = False, score_threshold: float | None = None,
                          ) -> dict[str, Any]:
    """Median and 95th percentile (ms) of Detector.detect and of what the node adds to it."""
    frames = min(frames, LATENCY_WINDOW - warmup)
    image = test_frame(size)
    overrides = {"model_path": str(model_path), "device": device, "publish_debug_image": debug,
                 "qos_reliability": "reliable"}
    if score_threshold is not None:
        overrides["decode.score_threshold"] = score_threshold
    context = rclpy.Context()
    rclpy.init(context=context)
    node = LabclNode(context=context, namespace=NAMESPACE,
                     cli_args=["--ros-args", "-r", f"/diagnostics:={NAMESPACE}/diagnostics"],
                     parameter_overrides=[Parameter(k, value=v) for k, v in overrides.items()])
    camera = rclpy.create_node("camera", namespace=NAMESPACE, context=context)
    answered: dict[int, list[float]] = {}
    ready = threading.Condition()

    def on_output(message: PointCloud2 | MarkerArray) -> None:
        header = message.header if isinstance(message, PointCloud2) else message.markers[0].header
        with ready:
            answered.setdefault(header.stamp.sec, []).append(time.perf_counter())
            ready.notify_all()

    publisher = camera.create_publisher(Image, "image", QoSProfile(depth=1))
    camera.create_subscription(PointCloud2, "junctions", on_output, QoSProfile(depth=5))
    camera.create_subscription(MarkerArray, "slots", on_output, QoSProfile(depth=5))
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    executor.add_node(camera)
    spinner = BackgroundSpin(executor).start()
    sent: dict[int, float] = {}
    try:
        deadline = time.monotonic() + ANSWER_TIMEOUT_S
        while publisher.get_subscription_count() == 0 or node._junctions.get_subscription_count() == 0:
            if time.monotonic() > deadline:
                raise RuntimeError("the camera and the node did not discover each other")
            time.sleep(0.01)
        for index in range(warmup + frames):
            message = raw_image(image, Header())
            message.header.stamp.sec = index
            sent[index] = time.perf_counter()
            publisher.publish(message)
            with ready:
                if not ready.wait_for(lambda index=index: len(answered.get(index, ())) >= 2,
                                      ANSWER_TIMEOUT_S):
                    raise RuntimeError(f"frame {index} was not answered within {ANSWER_TIMEOUT_S} s")
        # The node keeps a frame's timings just after publishing its outputs: wait for the last
        # frame's, or its samples would pair with the camera's times one frame off.
        deadline = time.monotonic() + ANSWER_TIMEOUT_S
        while len(node.statistics.samples()[0]) < warmup + frames:
            if time.monotonic() > deadline:
                raise RuntimeError(f"the node did not count its last frame within {ANSWER_TIMEOUT_S} s")
            time.sleep(0.001)
        latency, detect = (a[-frames:] for a in node.statistics.samples())
        end_to_end = np.array([max(answered[i]) - sent[i] for i in range(warmup, warmup + frames)])
        detection = node.detector.detect(image)
        config = node.settings.detector
    finally:
        spinner.stop()
        node.destroy_node()
        camera.destroy_node()
        context.try_shutdown()

    message = raw_image(image, Header())
    conversion = []
    for _ in range(warmup + frames):
        started = time.perf_counter()
        decoded = decode_raw(message.encoding, message.height, message.width, message.step, message.data, False)
        frame = VehicleFrame.from_detection(detection, config)
        junction_cloud(frame, Header())
        slot_markers(frame, Header())
        if debug:
            debug_image(decoded, detection, Header())
        conversion.append(time.perf_counter() - started)
    return {
        "image": f"{size} x {size} bgr8", "frames": frames, "debug_image": debug,
        "junctions": len(detection.junctions), "slots": len(detection.slots),
        "detect": _median_p95_ms(detect),
        "node_added": _median_p95_ms(latency - detect),
        "end_to_end_added": _median_p95_ms(end_to_end - detect),
        "conversion_only": _median_p95_ms(np.array(conversion[warmup:])),
    }


def format_report(report: dict[str, Any], model: str) -> str:
    rows = [
        ("Detector.detect alone", report["detect"]),
        ("node: image callback -> outputs published, minus detect", report["node_added"]),
        ("end to end: camera publish -> slots received, minus detect", report["end_to_end_added"]),
        ("conversion only: decode + PointCloud2 + MarkerArray" + (" + debug image" if report["debug_image"] else ""),
         report["conversion_only"]),
    ]
    lines = [f"labcl_node latency at {report['image']}, {report['frames']} frames, model {model}, debug image "
             f"{'on' if report['debug_image'] else 'off'}; {report['junctions']} junctions, {report['slots']} slots "
             "per frame", f"{'':62} median    p95 (ms)"]
    lines += [f"{name:62} {t['median_ms']:6.2f} {t['p95_ms']:6.2f}" for name, t in rows]
    return "\n".join(lines)
