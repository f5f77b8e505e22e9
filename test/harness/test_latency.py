"""labcl_ros.harness.latency: the added-latency measurement runs end to end over DDS (few frames)."""

from __future__ import annotations

from pathlib import Path

from labcl_ros.harness.latency import format_report, measure_added_latency


def test_measure_added_latency_reports_every_figure(tiny_checkpoint: Path) -> None:
    report = measure_added_latency(tiny_checkpoint, frames=4, warmup=1, size=120, score_threshold=0.0)
    assert report["frames"] == 4 and report["junctions"] > 0
    for key in ("detect", "node_added", "end_to_end_added", "conversion_only"):
        assert 0.0 <= report[key]["median_ms"] <= report[key]["p95_ms"], key
    text = format_report(report, "tiny")
    assert "Detector.detect alone" in text and "minus detect" in text
