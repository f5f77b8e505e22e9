"""Stress runs against the real `labcl_node` process over DDS: overload, soak and fuzzing, as
`python -m labcl_ros.tools.stress` and the tests in test/hardening run them.

The node runs as its own process (`NodeProcess`); this process publishes images to it (`Driver`),
listens to its `junctions` and `/diagnostics`, and samples its resident memory from /proc. Latency
is measured from publishing a frame to receiving the junctions stamped with that frame's stamp.
"""

from __future__ import annotations

import os
import signal
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from labcl_ros.harness.frames import BadCase, bad_cases, good_message, scene_image
from labcl_ros.harness.node_process import NODE_NAME, NodeProcess

# How long to wait for an answer or a diagnostics message: only for failing instead of hanging,
# generous for a busy machine (every wait returns as soon as its condition holds).
ANSWER_TIMEOUT_S = 60.0


class StressError(RuntimeError):
    """The node could not be started or did not answer; the message says what happened."""


# --- this process's side of DDS --------------------------------------------------------------


def diagnostic_values(status: object) -> dict[str, str]:
    return {item.key: item.value for item in status.values}  # type: ignore[attr-defined]


class Driver:
    """An rclpy node that publishes frames to the node under test and collects its answers.

    Each frame gets a unique stamp; an answer (a `junctions` cloud) is matched to its frame by
    that stamp, which the node copies from the input header.
    """

    def __init__(self, namespace: str, compressed: bool = False, reliable: bool | None = True,
                 name: str = "labcl_stress_driver", depth: int = 1) -> None:
        """`reliable` None: no image publisher (another process publishes)."""
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import CompressedImage, Image, PointCloud2

        from labcl_ros.ros.spinning import BackgroundSpin

        self._owns_context = not rclpy.ok()
        if self._owns_context:
            rclpy.init(args=[])
        self.namespace = namespace
        self.compressed = compressed
        self.node = rclpy.create_node(name, namespace=namespace)
        self.image_type = CompressedImage if compressed else Image
        self.topic = "image/compressed" if compressed else "image"
        self._reliability = ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT
        self._depth = depth
        self.publisher = None if reliable is None else self._make_publisher()
        self.lock = threading.Lock()
        self.sent: dict[int, float] = {}  # stamp (ns) -> perf_counter at publishing
        self.sent_order: list[int] = []
        self.answers: dict[int, float] = {}  # stamp (ns) -> perf_counter at receiving
        self.answer_order: list[int] = []
        self.diagnostics: list[tuple[float, int, dict[str, str]]] = []  # (received, stamp in ns, values)
        self._last_stamp = 0
        self.node.create_subscription(PointCloud2, "junctions", self._on_junctions, QoSProfile(depth=100))
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, QoSProfile(depth=10))
        self.executor = SingleThreadedExecutor(context=self.node.context)
        self.executor.add_node(self.node)
        self._spinner = BackgroundSpin(self.executor).start()

    def _make_publisher(self) -> object:
        from rclpy.qos import QoSProfile

        return self.node.create_publisher(self.image_type, self.topic,
                                          QoSProfile(depth=self._depth, reliability=self._reliability))

    def set_publisher(self, reliable: bool | None) -> None:
        """Drop the image publisher (it disappears from the graph) and, unless `reliable` is None,
        create a new one with that reliability."""
        from rclpy.qos import ReliabilityPolicy

        if self.publisher is not None:
            self.node.destroy_publisher(self.publisher)
            self.publisher = None
        if reliable is not None:
            self._reliability = ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT
            self.publisher = self._make_publisher()

    def _on_junctions(self, cloud: object) -> None:
        now = time.perf_counter()
        stamp = cloud.header.stamp.sec * 1_000_000_000 + cloud.header.stamp.nanosec  # type: ignore[attr-defined]
        with self.lock:
            if stamp not in self.answers:
                self.answers[stamp] = now
                self.answer_order.append(stamp)

    def _on_diagnostics(self, array: object) -> None:
        now = time.perf_counter()
        stamp = array.header.stamp.sec * 1_000_000_000 + array.header.stamp.nanosec  # type: ignore[attr-defined]
        for status in array.status:  # type: ignore[attr-defined]
            values = diagnostic_values(status)
            if NODE_NAME in status.name or NODE_NAME in status.hardware_id or self.namespace in status.name:
                with self.lock:
                    self.diagnostics.append((now, stamp, values))

    def next_stamp(self) -> int:
        stamp = max(time.time_ns(), self._last_stamp + 1000)
        self._last_stamp = stamp
        return stamp

    def publish(self, message: object, track: bool = True) -> int:
        """Publish with a fresh stamp; returns the stamp."""
        stamp = self.next_stamp()
        message.header.stamp.sec, message.header.stamp.nanosec = divmod(stamp, 1_000_000_000)  # type: ignore
        if track:
            with self.lock:
                self.sent[stamp] = time.perf_counter()
                self.sent_order.append(stamp)
        self.publisher.publish(message)
        return stamp

    def wait_for(self, condition: Callable[[], bool], timeout: float, poll: float = 0.02) -> bool:
        deadline = time.perf_counter() + timeout
        while time.perf_counter() < deadline:
            if condition():
                return True
            time.sleep(poll)
        return condition()

    def answered(self, stamp: int) -> bool:
        with self.lock:
            return stamp in self.answers

    def latest_diagnostics(self) -> dict[str, str]:
        with self.lock:
            return dict(self.diagnostics[-1][2]) if self.diagnostics else {}

    def next_diagnostics(self, timeout: float = ANSWER_TIMEOUT_S) -> dict[str, str]:
        """The node's first /diagnostics values received after now (the node reports once a second)."""
        now = time.perf_counter()
        self.wait_for(lambda: bool(self.diagnostics) and self.diagnostics[-1][0] > now, timeout)
        return self.latest_diagnostics()

    def settled_diagnostics(self, after_ns: int, timeout: float = ANSWER_TIMEOUT_S) -> dict[str, str]:
        """The node's first /diagnostics values stamped after `after_ns` (wall clock, as the node's
        stamps) that account for every frame it received: none in hand or waiting. The latest
        values if none do within `timeout`."""
        def find() -> dict[str, str] | None:
            with self.lock:
                return next((dict(values) for _, stamp, values in self.diagnostics
                             if stamp > after_ns and accounted(counters(values))), None)

        self.wait_for(lambda: find() is not None, timeout)
        return find() or self.latest_diagnostics()

    def latencies_ms(self, stamps: Sequence[int]) -> np.ndarray:
        with self.lock:
            return np.array([(self.answers[s] - self.sent[s]) * 1e3 for s in stamps if s in self.answers and s in
                             self.sent])

    def reset(self) -> None:
        with self.lock:
            self.sent.clear()
            self.sent_order.clear()
            self.answers.clear()
            self.answer_order.clear()

    def close(self) -> None:
        import rclpy
        self._spinner.stop()
        self.node.destroy_node()
        if self._owns_context and rclpy.ok():
            rclpy.shutdown()


# --- runs --------------------------------------------------------------------------------------


def percentiles(values: np.ndarray) -> dict[str, float | None]:
    if len(values) == 0:
        return {"p50": None, "p95": None, "p99": None, "max": None}
    p50, p95, p99 = np.percentile(values, [50, 95, 99])
    return {"p50": round(float(p50), 2), "p95": round(float(p95), 2), "p99": round(float(p99), 2),
            "max": round(float(values.max()), 2)}


# Counters of the node's /diagnostics status (labcl_ros.ros.diagnostics); rejects also per reason.
COUNTERS = ("frames_received", "frames_processed", "frames_dropped", "frames_rejected")


def counters(values: dict[str, str]) -> dict[str, int]:
    return {key: int(value) for key, value in values.items() if key in COUNTERS or key.startswith("rejected_")}


def counter_change(before: dict[str, str], after: dict[str, str]) -> dict[str, int]:
    old, new = counters(before), counters(after)
    return {key: value - old.get(key, 0) for key, value in new.items()}


def accounted(counts: dict[str, int]) -> bool:
    """Every frame the node received was processed, dropped for a newer one, or rejected."""
    return bool(counts) and counts["frames_received"] == (counts["frames_processed"] + counts["frames_dropped"]
                                                          + counts["frames_rejected"])


def settle(driver: Driver, last_stamp: int, timeout: float = ANSWER_TIMEOUT_S) -> dict[str, str]:
    """The node's /diagnostics values once it is done with every frame up to `last_stamp`: that
    frame's answer (nothing newer supersedes it, and the frames before it arrived first), then the
    first values stamped later that account for every frame received. A frame lost on the way
    (best effort) is waited for until `timeout`."""
    driver.wait_for(lambda: driver.answered(last_stamp), timeout)
    return driver.settled_diagnostics(time.time_ns(), timeout)


@dataclass
class RunOptions:
    command: list[str]
    model: str | None
    size: int = 600
    compressed: bool = False
    reliable: bool = True
    device: str = "cpu"
    extra_parameters: dict[str, object] = field(default_factory=dict)
    startup_timeout: float = 120.0
    warmup_s: float = 2.0
    log_dir: Path | None = None
    env: dict[str, str] | None = None  # the node's environment (default: this one's)
    depth: int = 1  # history depth of the image publisher (KEEP_LAST)


@contextmanager
def running_node(options: RunOptions, compressed: bool | None = None, namespace: str | None = None,
                 depth: int = 1) -> Iterator[tuple[NodeProcess, Driver]]:
    """The node process and a driver talking to it, with the node answering its first frame."""
    compressed = options.compressed if compressed is None else compressed
    namespace = namespace or f"/stress_{os.getpid()}_{int(time.time() * 1000) % 100000}"
    parameters: dict[str, object] = {"device": options.device, "compressed": compressed}
    if options.model:
        parameters["model_path"] = options.model
    parameters.update(options.extra_parameters)
    log_path = None
    if options.log_dir is not None:
        options.log_dir.mkdir(parents=True, exist_ok=True)
        log_path = options.log_dir / f"node{namespace.replace('/', '_')}.log"
    node = NodeProcess(options.command, namespace, parameters, log_path, options.env, sample_rss=True).start()
    driver = Driver(namespace, compressed=compressed, reliable=options.reliable, depth=depth)
    try:
        message = good_message(scene_image(options.size), compressed)
        wait_until_answering(node, driver, message, options.startup_timeout)
        if options.reliable:
            # The node may have answered on its first (best-effort) subscription and resubscribe
            # to follow us, losing a frame sent meanwhile: wait for that, then for an answer
            # through the reliable subscription.
            driver.wait_for(lambda: driver.latest_diagnostics().get("reliability") == "reliable",
                            options.startup_timeout)
            wait_until_answering(node, driver, message, options.startup_timeout)
        yield node, driver
    finally:
        driver.close()
        if node.alive():
            node.stop(signal.SIGINT)


def wait_until_answering(node: NodeProcess, driver: Driver, message: object, timeout: float) -> None:
    """Publish a frame every quarter second until the node answers one (it is loading its model,
    or a new publisher is being matched); returns once the node is done with all of them."""
    deadline = time.perf_counter() + timeout
    while time.perf_counter() < deadline:
        if not node.alive():
            raise StressError(f"the node exited with code {node.process.returncode} during start-up:\n"
                              f"{node.log()[-3000:]}")
        stamp = driver.publish(message, track=False)
        if driver.wait_for(lambda s=stamp: driver.answered(s), 0.25):
            settle(driver, stamp)  # no earlier frame still in hand: counters taken now are exact
            driver.reset()
            return
    raise StressError(f"the node did not answer within {timeout:.0f} s:\n{node.log()[-3000:]}")


def publish_at_rate(driver: Driver, messages: Sequence[object], rate_hz: float, count: int | None = None,
                    duration: float | None = None, node: NodeProcess | None = None) -> list[int]:
    """Publish cycling through `messages` at `rate_hz` for `count` frames or `duration` seconds."""
    period = 1.0 / rate_hz
    stamps: list[int] = []
    start = time.perf_counter()
    k = 0
    while (count is None or k < count) and (duration is None or time.perf_counter() - start < duration):
        target = start + k * period
        delay = target - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
        stamps.append(driver.publish(messages[k % len(messages)]))
        k += 1
        if node is not None and k % 50 == 0 and not node.alive():
            raise StressError(f"the node died after {k} frames:\n{node.log()[-3000:]}")
    return stamps


def _rss_summary(node: NodeProcess, start: float, end: float) -> dict[str, float | None]:
    window = [rss for t, rss in node.rss_samples if start <= t <= end]
    if not window:
        return {"rss_start_mb": None, "rss_end_mb": None, "rss_max_mb": None, "rss_growth_mb": None}
    head = window[: max(1, len(window) // 10)]
    tail = window[-max(1, len(window) // 10):]
    start_kb, end_kb = float(np.median(head)), float(np.median(tail))
    return {"rss_start_mb": round(start_kb / 1024, 1), "rss_end_mb": round(end_kb / 1024, 1),
            "rss_max_mb": round(max(window) / 1024, 1), "rss_growth_mb": round((end_kb - start_kb) / 1024, 1)}


def stream(options: RunOptions, rate_hz: float, count: int | None, duration: float | None) -> dict:
    """Publish good frames at `rate_hz`; latency, answers, drops and memory, start against end."""
    frames = [good_message(scene_image(options.size, seed), options.compressed) for seed in range(4)]
    with running_node(options, depth=options.depth) as (node, driver):
        warmup = publish_at_rate(driver, frames, rate_hz, duration=options.warmup_s, node=node)  # caches, allocator
        before = settle(driver, warmup[-1]) if warmup else driver.latest_diagnostics()
        driver.reset()
        start = time.perf_counter()
        stamps = publish_at_rate(driver, frames, rate_hz, count=count, duration=duration, node=node)
        end = time.perf_counter()
        # Answers still arriving after the last frame show what was queued (a queue answers the
        # last frame last, so settling waits for all of them).
        after = settle(driver, stamps[-1])
        with driver.lock:
            answered = [s for s in stamps if s in driver.answers]
            after_last = sum(1 for s in answered if driver.answers[s] > end)
            order = [s for s in driver.answer_order if s in driver.sent]
            last = order[-1] if order else None
        tenth = max(1, len(stamps) // 10)
        return {
            "rate_hz": rate_hz,
            "duration_s": round(end - start, 2),
            "image_size": options.size,
            "transport": "compressed" if options.compressed else "raw",
            "frames_sent": len(stamps),
            "frames_answered": len(answered),
            "answered_after_publishing_stopped": after_last,
            # 0 when the very last frame sent was answered: the newest frame won.
            "last_answer_frames_before_end": len(stamps) - 1 - stamps.index(last) if last in stamps else None,
            "answers_in_stamp_order": order == sorted(order),
            "node_counters": counter_change(before, after),
            "latency_ms": percentiles(driver.latencies_ms(answered)),
            "latency_first_tenth_ms": percentiles(driver.latencies_ms(stamps[:tenth])),
            "latency_last_tenth_ms": percentiles(driver.latencies_ms(stamps[-tenth:])),
            **_rss_summary(node, start, end),
            "node_alive": node.alive(),
            "node_diagnostics": after,
        }


def reject_reason(driver: Driver, case: BadCase, timeout: float = ANSWER_TIMEOUT_S) -> str | None:
    """Send `case` alone to an idle node and wait until its counters show the frame handled: the
    reject reason they count it under ('rejected_...'), None if it was not rejected."""
    before = counters(driver.latest_diagnostics())
    driver.publish(case.message(), track=False)

    def handled(values: dict[str, str]) -> bool:
        now = counters(values)
        return now["frames_received"] > before["frames_received"] and accounted(now)

    driver.wait_for(lambda: handled(driver.latest_diagnostics()), timeout)
    after = counters(driver.latest_diagnostics())
    return next((key for key in sorted(after) if key.startswith("rejected_") and after[key] > before.get(key, 0)),
                None)


def fuzz(options: RunOptions, cases: int, rate_hz: float, good_after: int = 5, seed: int = 0) -> dict:
    """Publish `cases` malformed messages (of `options.compressed`'s type) with a good frame every
    100, then `good_after` (at least 1) good frames one by one; report what was answered and
    counted. Then one case of each kind alone, each handled before the next (a flood lets the node
    drop any of them for a newer one): the reason the node rejected each kind for."""
    generated = bad_cases(cases, options.compressed, seed)
    good = good_message(scene_image(options.size), options.compressed)
    with running_node(options, depth=50) as (node, driver):
        before = driver.latest_diagnostics()
        good_during: list[int] = []
        start = time.perf_counter()
        for k, case in enumerate(generated):
            if k % 100 == 50:
                good_during.append(driver.publish(good))
            driver.publish(case.message(), track=False)
            delay = start + (k + 1) / rate_hz - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
            if k % 200 == 0 and not node.alive():
                break
        alive_after_fuzz = node.alive()
        good_after_stamps = []
        for _ in range(good_after):
            stamp = driver.publish(good)
            driver.wait_for(lambda s=stamp: driver.answered(s), ANSWER_TIMEOUT_S)
            good_after_stamps.append(stamp)
        after = settle(driver, good_after_stamps[-1])
        first_of_kind: dict[str, BadCase] = {}
        for case in generated:
            first_of_kind.setdefault(case.kind, case)
        reasons = {kind: reject_reason(driver, first_of_kind[kind]) for kind in sorted(first_of_kind)
                   if node.alive()}
        with driver.lock:
            answers_to_bad = sum(1 for stamp in driver.answer_order if stamp not in driver.sent)
        return {
            "transport": "compressed" if options.compressed else "raw",
            "bad_sent": len(generated),
            "kinds": sorted({c.kind for c in generated}),
            "node_alive_after_fuzz": alive_after_fuzz and node.alive(),
            "good_sent_during": len(good_during),
            "good_answered_during": sum(driver.answered(s) for s in good_during),
            "good_sent_after": good_after,
            "good_answered_after": sum(driver.answered(s) for s in good_after_stamps),
            "answers_to_bad_frames": answers_to_bad,
            "node_counters": counter_change(before, after),
            "node_diagnostics": after,
            "reject_reason_by_kind": reasons,
        }


def publish_forever(namespace: str, size: int, rate_hz: float, compressed: bool, reliable: bool,
                    frames: int | None) -> int:
    """Play synthetic frames into `namespace`/image at `rate_hz` (a stand-in camera driver); how
    many were published."""
    driver = Driver(namespace, compressed=compressed, reliable=reliable, name="labcl_stress_camera")
    try:
        messages = [good_message(scene_image(size, seed), compressed) for seed in range(4)]
        return len(publish_at_rate(driver, messages, rate_hz, count=frames))
    finally:
        driver.close()
