"""Frame counters and latency statistics of the node, and the /diagnostics message built from them."""

from __future__ import annotations

import threading
import time
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from std_msgs.msg import Header

LATENCY_WINDOW = 200  # frames in the median and 95th percentile


@dataclass(frozen=True)
class StatisticsSnapshot:
    received: int
    processed: int
    dropped: int
    rejected: dict[str, int]  # by reason
    rejected_since_last: int
    input_rate_hz: float  # since the previous snapshot
    processed_rate_hz: float
    # Receipt of a frame to its last output published, and Detector.detect alone (seconds,
    # median and 95th percentile of the last LATENCY_WINDOW frames; NaN before the first frame).
    latency: tuple[float, float] = (float("nan"), float("nan"))
    detect: tuple[float, float] = (float("nan"), float("nan"))

    @property
    def rejected_total(self) -> int:
        return sum(self.rejected.values())


@dataclass
class FrameStatistics:
    """Thread-safe counters: the subscription callback, the worker and the timer all write or read."""

    clock: Callable[[], float] = time.monotonic
    _received: int = 0
    _processed: int = 0
    _dropped: int = 0
    _rejected: Counter = field(default_factory=Counter)
    _latency: deque = field(default_factory=lambda: deque(maxlen=LATENCY_WINDOW))
    _detect: deque = field(default_factory=lambda: deque(maxlen=LATENCY_WINDOW))
    _lock: threading.Lock = field(default_factory=threading.Lock)
    _last: tuple[float, int, int, int] | None = None  # time, received, processed, rejected at the last snapshot

    def frame_received(self) -> None:
        with self._lock:
            self._received += 1

    def frame_dropped(self) -> None:
        with self._lock:
            self._dropped += 1

    def frame_rejected(self, reason: str) -> None:
        with self._lock:
            self._rejected[reason] += 1

    def frame_processed(self, latency_s: float, detect_s: float) -> None:
        with self._lock:
            self._processed += 1
            self._latency.append(latency_s)
            self._detect.append(detect_s)

    def samples(self) -> tuple[np.ndarray, np.ndarray]:
        """Latency and Detector.detect seconds of the last LATENCY_WINDOW processed frames, in order."""
        with self._lock:
            return np.array(self._latency, dtype=np.float64), np.array(self._detect, dtype=np.float64)

    def snapshot(self) -> StatisticsSnapshot:
        now = self.clock()
        with self._lock:
            rejected_total = sum(self._rejected.values())
            last_time, last_received, last_processed, last_rejected = self._last or (now, 0, 0, 0)
            elapsed = now - last_time
            snapshot = StatisticsSnapshot(
                received=self._received, processed=self._processed, dropped=self._dropped,
                rejected=dict(sorted(self._rejected.items())), rejected_since_last=rejected_total - last_rejected,
                input_rate_hz=(self._received - last_received) / elapsed if elapsed > 0 else 0.0,
                processed_rate_hz=(self._processed - last_processed) / elapsed if elapsed > 0 else 0.0,
                latency=_median_p95(self._latency), detect=_median_p95(self._detect),
            )
            self._last = (now, self._received, self._processed, rejected_total)
        return snapshot


def _median_p95(values: deque) -> tuple[float, float]:
    if not values:
        return float("nan"), float("nan")
    median, p95 = np.percentile(np.fromiter(values, dtype=np.float64), [50, 95])
    return float(median), float(p95)


# What a node that is not active is doing (lifecycle states; labcl_node is always active).
STATE_MESSAGES = {
    "unconfigured": "unconfigured: no model loaded",
    "inactive": "inactive: model loaded, not subscribed to images",
    "finalized": "finalized: shut down",
}


def diagnostic_array(snapshot: StatisticsSnapshot, header: Header, name: str, info: dict[str, str],
                     state: str = "active") -> DiagnosticArray:
    """One status: the lifecycle `state` (a value too) when it is not active; while active WARN
    when frames were rejected since the last report, else OK. `info` adds fixed key/values
    (model, device, backend, topic, reliability)."""
    if state != "active":
        level, message = DiagnosticStatus.OK, STATE_MESSAGES.get(state, state)
    elif snapshot.rejected_since_last:
        level, message = DiagnosticStatus.WARN, f"{snapshot.rejected_since_last} frames rejected since the last report"
    elif snapshot.received == 0:
        level, message = DiagnosticStatus.OK, "waiting for images"
    else:
        level, message = DiagnosticStatus.OK, "running"
    values = {
        "state": state,
        "input_rate_hz": f"{snapshot.input_rate_hz:.2f}",
        "processed_rate_hz": f"{snapshot.processed_rate_hz:.2f}",
        "frames_received": str(snapshot.received),
        "frames_processed": str(snapshot.processed),
        "frames_dropped": str(snapshot.dropped),
        "frames_rejected": str(snapshot.rejected_total),
        **{f"rejected_{reason}": str(count) for reason, count in snapshot.rejected.items()},
        "latency_median_ms": f"{snapshot.latency[0] * 1e3:.2f}",
        "latency_p95_ms": f"{snapshot.latency[1] * 1e3:.2f}",
        "detect_median_ms": f"{snapshot.detect[0] * 1e3:.2f}",
        "detect_p95_ms": f"{snapshot.detect[1] * 1e3:.2f}",
        **info,
    }
    status = DiagnosticStatus(level=level, name=name, message=message, hardware_id=info.get("device", ""),
                              values=[KeyValue(key=key, value=value) for key, value in values.items()])
    return DiagnosticArray(header=header, status=[status])
