"""labcl_ros.ros.diagnostics: counters, rates, latency percentiles and the DiagnosticArray."""

from __future__ import annotations

import math

from diagnostic_msgs.msg import DiagnosticStatus
from std_msgs.msg import Header

from labcl_ros.ros.diagnostics import FrameStatistics, diagnostic_array


class FakeClock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def test_counts_rates_and_percentiles() -> None:
    clock = FakeClock()
    statistics = FrameStatistics(clock=clock)
    first = statistics.snapshot()
    assert first.received == 0 and math.isnan(first.latency[0])
    for k in range(20):
        statistics.frame_received()
        statistics.frame_processed(latency_s=0.010 + 0.001 * k, detect_s=0.005)
    statistics.frame_received()
    statistics.frame_dropped()
    statistics.frame_rejected("zero_size")
    statistics.frame_rejected("zero_size")
    clock.now += 2.0
    snapshot = statistics.snapshot()
    assert (snapshot.received, snapshot.processed, snapshot.dropped) == (21, 20, 1)
    assert snapshot.rejected == {"zero_size": 2} and snapshot.rejected_since_last == 2
    assert snapshot.input_rate_hz == 10.5 and snapshot.processed_rate_hz == 10.0
    assert math.isclose(snapshot.latency[0], 0.0195) and math.isclose(snapshot.latency[1], 0.02805)
    assert snapshot.detect == (0.005, 0.005)
    clock.now += 1.0
    quiet = statistics.snapshot()
    assert quiet.input_rate_hz == 0.0 and quiet.rejected_since_last == 0 and quiet.rejected_total == 2
    latency, detect = statistics.samples()
    assert len(latency) == len(detect) == 20 and latency[0] == 0.010


def test_diagnostic_array_levels_and_values() -> None:
    statistics = FrameStatistics(clock=FakeClock())
    info = {"model": "tiny.pt", "device": "cpu"}
    waiting = diagnostic_array(statistics.snapshot(), Header(), "/labcl_node: test", info).status[0]
    assert waiting.level == DiagnosticStatus.OK and waiting.message == "waiting for images"
    statistics.frame_received()
    statistics.frame_rejected("unsupported_encoding")
    status = diagnostic_array(statistics.snapshot(), Header(), "/labcl_node: test", info).status[0]
    values = {kv.key: kv.value for kv in status.values}
    assert status.level == DiagnosticStatus.WARN and "1 frames rejected" in status.message
    assert status.hardware_id == "cpu" and values["model"] == "tiny.pt"
    assert values["rejected_unsupported_encoding"] == "1" and values["frames_rejected"] == "1"
    assert values["latency_median_ms"] == "nan"
    statistics.frame_received()
    statistics.frame_processed(0.02, 0.01)
    status = diagnostic_array(statistics.snapshot(), Header(), "n", info).status[0]
    assert status.level == DiagnosticStatus.OK and status.message == "running"
