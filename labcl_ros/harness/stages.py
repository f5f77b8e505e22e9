"""Latency of each stage of detection (and of building its ROS messages), and decoding and the slot
rules against the per-pair reference.

Each stage is timed on its own over many runs after a warm-up and summarised by its median and
95th percentile; stages run back to back in one process, so a busy machine shows up as a long
95th percentile rather than a shifted median.
"""

from __future__ import annotations

import array
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from functools import partial
from typing import Any

import numpy as np

from labcl_ros.config import DecodeConfig, DetectorConfig, SlotConfig
from labcl_ros.decoding import decode_junctions
from labcl_ros.detector import Detector
from labcl_ros.harness.reference_rules import decode_junctions_reference, infer_slots_reference
from labcl_ros.imaging import decode_raw, encode_raw
from labcl_ros.model.network import PRED_COS, PRED_SCORE, PRED_SHAPE, PRED_SIN, PRED_X, PRED_Y
from labcl_ros.slots import infer_slots
from labcl_ros.slots.rules import infer_slots_scalar, infer_slots_vectorised, slot_path
from labcl_ros.structures import SHAPE_L, SHAPE_T, Junctions
from labcl_ros.vehicle_frame import VehicleFrame


@dataclass
class Timing:
    median_ms: float
    p95_ms: float
    # The fastest run: on a shared machine the closest figure to what a quiet one gives.
    min_ms: float
    runs: int

    @classmethod
    def of(cls, seconds: Sequence[float]) -> Timing:
        values = np.asarray(seconds, dtype=np.float64) * 1e3
        return cls(float(np.median(values)), float(np.percentile(values, 95)), float(values.min()), len(values))

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


def time_call(call: Callable[[], Any], runs: int, warmup: int) -> Timing:
    for _ in range(warmup):
        call()
    seconds = []
    for _ in range(runs):
        start = time.perf_counter()
        call()
        seconds.append(time.perf_counter() - start)
    return Timing.of(seconds)


@dataclass
class RawImage:
    """The fields of a sensor_msgs/Image that `decode_raw` reads, as rclpy delivers them."""

    encoding: str
    height: int
    width: int
    step: int
    data: array.array
    is_bigendian: bool = False

    @classmethod
    def from_bgr(cls, image: np.ndarray, encoding: str = "bgr8") -> RawImage:
        height, width = image.shape[:2]
        step, payload = encode_raw(image, encoding)
        data = array.array("B")
        data.frombytes(payload)
        return cls(encoding, height, width, step, data)

    def decode(self) -> np.ndarray:
        return decode_raw(self.encoding, self.height, self.width, self.step, self.data, self.is_bigendian)


def detector_stages(detector: Detector, image: np.ndarray, runs: int, warmup: int,
                    encoding: str = "bgr8") -> dict[str, Timing]:
    """Image conversion (a sensor_msgs/Image buffer in `encoding` to BGR), preprocessing,
    forward, decoding, slot inference and the whole `Detector.detect`, on the same image."""
    config: DetectorConfig = detector.config
    raw = RawImage.from_bgr(image, encoding)
    batch = detector.preprocess([image])
    prediction = detector.forward(batch)[0]
    junctions = decode_junctions(prediction, config.decode)
    height, width = image.shape[:2]
    metres_per_unit = config.geometry.metres_per_pixel * (width + height) / 2.0
    return {
        "image_conversion": time_call(raw.decode, runs, warmup),
        "preprocess": time_call(lambda: detector.preprocess([image]), runs, warmup),
        "forward": time_call(lambda: detector.forward(batch), runs, warmup),
        "decode": time_call(lambda: decode_junctions(prediction, config.decode), runs, warmup),
        "slots": time_call(lambda: infer_slots(junctions, config.slots, metres_per_unit), runs, warmup),
        "detect": time_call(lambda: detector.detect(image), runs, warmup),
    }


def batch_throughput(detector: Detector, image: np.ndarray, batch_sizes: Sequence[int], runs: int,
                     warmup: int) -> dict[int, float]:
    """Frames per second of `detect_batch` (preprocessing to slots) at each batch size."""
    fps = {}
    for size in batch_sizes:
        images = [image] * size
        timing = time_call(lambda images=images: detector.detect_batch(images), runs, warmup)
        fps[size] = size / (timing.median_ms / 1e3)
    return fps


def message_building(detector: Detector, image: np.ndarray, runs: int, warmup: int) -> Timing | str:
    """The vehicle frame, PointCloud2 and MarkerArray of one detection, as the node and replay build them."""
    try:
        from std_msgs.msg import Header

        from labcl_ros.ros.messages import junction_cloud, slot_markers
    except ImportError as exc:
        return f"not measured: ROS messages cannot be imported ({exc})"
    detection = detector.detect(image)
    header = Header(frame_id="base_link")

    def build() -> None:  # the node converts the detection once, then builds every message from it
        frame = VehicleFrame.from_detection(detection, detector.config)
        junction_cloud(frame, header)
        slot_markers(frame, header)

    return time_call(build, runs, warmup)


def slot_row_junctions(count: int, rng: np.random.Generator) -> Junctions:
    """`count` junctions as PS2.0 scenes place them: rows of perpendicular slot entrances above
    and below the car (T junctions, separators pointing away from the car), jittered, so the
    rules find real slots rather than rejecting every pair on length."""
    spacing = 0.27  # entrance length inside DMPR-PS's perpendicular range
    rows = [(0.1, -np.pi / 2), (0.9, np.pi / 2), (0.3, -np.pi / 2), (0.7, np.pi / 2), (0.5, np.pi / 2)]
    x, y, direction = [], [], []
    for k in range(count):
        row_y, row_direction = rows[(k // 4) % len(rows)]
        x.append(0.1 + spacing * (k % 4))
        y.append(row_y)
        direction.append(row_direction)
    shape = np.where(rng.random(count) < 0.15, SHAPE_L, SHAPE_T)
    return Junctions(np.array(x) + rng.normal(0, 0.005, count), np.array(y) + rng.normal(0, 0.005, count),
                     np.array(direction) + rng.normal(0, 0.03, count), shape, rng.uniform(0.6, 1.0, count))


def prediction_map(junctions: Junctions, grid: int, rng: np.random.Generator) -> np.ndarray:
    """A packed (6, G, G) map whose cells above threshold are exactly `junctions`; the others
    get low scores, as a trained network gives."""
    prediction = rng.uniform(0.0, 0.3, (6, grid, grid)).astype(np.float32)
    cols = np.clip((junctions.x * grid).astype(int), 0, grid - 1)
    rows = np.clip((junctions.y * grid).astype(int), 0, grid - 1)
    prediction[PRED_SCORE, rows, cols] = junctions.score
    prediction[PRED_SHAPE, rows, cols] = np.where(junctions.shape == SHAPE_L, 0.9, 0.1)
    prediction[PRED_X, rows, cols] = junctions.x * grid - cols
    prediction[PRED_Y, rows, cols] = junctions.y * grid - rows
    prediction[PRED_COS, rows, cols] = np.cos(junctions.direction)
    prediction[PRED_SIN, rows, cols] = np.sin(junctions.direction)
    return prediction


def compare_rules(counts: Sequence[int], grid: int, runs: int, warmup: int, seed: int = 0) -> list[dict[str, float]]:
    """Decoding and slot inference (`infer_slots`, whichever path it takes) against the per-pair
    Python reference, for each junction count, in this run; checks on the way that both give the
    same slots."""
    rng = np.random.default_rng(seed)
    # Junction cells of the synthetic map score at least 0.5, the other cells at most 0.3.
    decode_config, slot_config = DecodeConfig(score_threshold=0.5), SlotConfig()
    rows = []
    for count in counts:
        junctions = slot_row_junctions(count, rng)
        prediction = prediction_map(junctions, grid, rng)
        decoded = decode_junctions(prediction, decode_config)
        slots = infer_slots(decoded, slot_config)
        reference = infer_slots_reference(decode_junctions_reference(prediction, decode_config), slot_config)
        if not (np.array_equal(slots.pairs, reference.pairs) and np.array_equal(slots.kind, reference.kind)):
            raise AssertionError(f"infer_slots and the reference disagree on {count} junctions")
        row: dict[str, float] = {"junctions": len(decoded), "slots": len(slots)}
        row.update(_versus("decode", partial(decode_junctions, prediction, decode_config),
                           partial(decode_junctions_reference, prediction, decode_config), runs, warmup))
        row.update(_versus("slots", partial(infer_slots, decoded, slot_config),
                           partial(infer_slots_reference, decoded, slot_config), runs, warmup))
        rows.append(row)
    return rows


def compare_slot_rules(counts: Sequence[int], runs: int, warmup: int, seed: int = 0,
                       config: SlotConfig | None = None) -> list[dict[str, Any]]:
    """`infer_slots`, and each of its two paths, against the per-pair reference on slot rows of
    each junction count (PS2.0's counts are 1 to 5, 2 at the median); checks on the way that all
    give the same slots. `speedup` is the reference's time over `infer_slots`'."""
    rng = np.random.default_rng(seed)
    config = config or SlotConfig()
    rows = []
    for count in counts:
        junctions = slot_row_junctions(count, rng)
        reference = infer_slots_reference(junctions, config)
        implementations = {"infer_slots": infer_slots, "scalar": infer_slots_scalar,
                           "vectorised": infer_slots_vectorised}
        for name, implementation in implementations.items():
            slots = implementation(junctions, config)
            if not (np.array_equal(slots.pairs, reference.pairs) and np.array_equal(slots.kind, reference.kind)
                    and np.allclose(slots.polygon, reference.polygon, rtol=0.0, atol=1e-12)):
                raise AssertionError(f"{name} and the reference disagree on {count} junctions")
        row: dict[str, Any] = {"junctions": count, "slots": len(reference), "path": slot_path(count)}
        for name, implementation in implementations.items():
            row[f"{name}_ms"] = time_call(partial(implementation, junctions, config), runs, warmup).median_ms
        row["reference_ms"] = time_call(partial(infer_slots_reference, junctions, config), runs, warmup).median_ms
        row["speedup"] = row["reference_ms"] / row["infer_slots_ms"]
        rows.append(row)
    return rows


def _versus(stage: str, vectorised: Callable[[], Any], reference: Callable[[], Any], runs: int,
            warmup: int) -> dict[str, float]:
    fast, slow = time_call(vectorised, runs, warmup), time_call(reference, runs, warmup)
    return {f"{stage}_ms": fast.median_ms, f"{stage}_reference_ms": slow.median_ms,
            f"{stage}_speedup": slow.median_ms / fast.median_ms}
