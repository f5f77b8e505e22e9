"""Stage timing helpers of the benchmark (their structure and what they time, never their speed)."""

from __future__ import annotations

import numpy as np
import pytest

from labcl_ros.detector import Detector
from labcl_ros.harness.stages import (
    RawImage,
    Timing,
    batch_throughput,
    compare_rules,
    compare_slot_rules,
    detector_stages,
    message_building,
    time_call,
)
from labcl_ros.slots.rules import SCALAR_UP_TO, slot_path


def test_timing_summary_is_median_and_95th_percentile():
    timing = Timing.of([0.001 * k for k in range(1, 101)])  # 1 .. 100 ms
    assert timing.median_ms == pytest.approx(50.5)
    assert timing.p95_ms == pytest.approx(95.05)
    assert timing.min_ms == pytest.approx(1.0)
    assert timing.runs == 100


def test_time_call_runs_warmup_then_timed_runs():
    calls = []
    timing = time_call(lambda: calls.append(1), runs=5, warmup=2)
    assert len(calls) == 7 and timing.runs == 5


def test_raw_image_round_trips_through_decode_raw():
    image = np.random.default_rng(0).integers(0, 256, (6, 5, 3), dtype=np.uint8)
    raw = RawImage.from_bgr(image)
    assert (raw.encoding, raw.height, raw.width, raw.step) == ("bgr8", 6, 5, 15)
    np.testing.assert_array_equal(raw.decode(), image)
    rgb = RawImage.from_bgr(image, "rgb8")
    np.testing.assert_array_equal(np.frombuffer(rgb.data, np.uint8).reshape(6, 5, 3), image[..., ::-1])
    np.testing.assert_array_equal(rgb.decode(), image)


def test_detector_stages_and_batches(tiny_checkpoint):
    detector = Detector(tiny_checkpoint, device="cpu")
    image = np.random.default_rng(0).integers(0, 256, (200, 200, 3), dtype=np.uint8)
    stages = detector_stages(detector, image, runs=2, warmup=1)
    assert set(stages) == {"image_conversion", "preprocess", "forward", "decode", "slots", "detect"}
    assert all(t.runs == 2 and 0 < t.min_ms <= t.median_ms <= t.p95_ms for t in stages.values())
    fps = batch_throughput(detector, image, [1, 3], runs=2, warmup=0)
    assert set(fps) == {1, 3} and all(v > 0 for v in fps.values())


def test_message_building_times_the_nodes_messages(tiny_checkpoint):
    detector = Detector(tiny_checkpoint, device="cpu")
    timing = message_building(detector, np.zeros((120, 120, 3), dtype=np.uint8), runs=3, warmup=1)
    assert isinstance(timing, Timing) and timing.runs == 3


def test_compare_rules_reports_both_implementations():
    rows = compare_rules([4, 20], grid=16, runs=2, warmup=0)
    assert [row["junctions"] for row in rows] == [4, 20]
    assert rows[1]["slots"] > rows[0]["slots"] > 0
    for row in rows:
        for stage in ("decode", "slots"):
            ratio = row[f"{stage}_reference_ms"] / row[f"{stage}_ms"]
            assert row[f"{stage}_speedup"] == pytest.approx(ratio)


def test_compare_slot_rules_reports_every_count_and_its_path():
    rows = compare_slot_rules(range(1, 6), runs=2, warmup=0)
    assert [row["junctions"] for row in rows] == [1, 2, 3, 4, 5]
    assert [row["path"] for row in rows] == ["none (fewer than 2)"] + ["scalar"] * 4
    assert rows[0]["slots"] == 0 and all(row["slots"] > 0 for row in rows[1:])
    for row in rows:
        assert row["speedup"] == pytest.approx(row["reference_ms"] / row["infer_slots_ms"])
        assert row["scalar_ms"] > 0 and row["vectorised_ms"] > 0


def test_slot_path_switches_to_vectorised_above_the_scalar_limit():
    assert slot_path(SCALAR_UP_TO) == "scalar" and slot_path(SCALAR_UP_TO + 1) == "vectorised"
