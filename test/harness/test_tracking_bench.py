"""The tracking benchmark's parts: the synthetic stream, the tracker alone, the pipeline without the
detector, and the node's tracking stages on a real (tiny) detector. Figures are checked for
structure and sense (positive, finite, counts that add up), never against a speed."""

from __future__ import annotations

import math

import numpy as np
import pytest

from labcl_ros.config import DetectorConfig
from labcl_ros.data.labels import parse_label
from labcl_ros.data.synth.drive import DriveConfig, make_drive
from labcl_ros.detector import Detector
from labcl_ros.harness.tracking import (
    VIEW,
    DetectorStandIn,
    TrackingBenchError,
    TrackingBenchOptions,
    drive_frames,
    node_tracking_stages,
    run_tracking_bench,
    synthetic_stream,
    tracker_alone,
)
from labcl_ros.tracking.config import TrackingConfig

TIMING_KEYS = {"median_ms", "p95_ms", "min_ms", "runs"}


def assert_timing(timing: dict, runs: int) -> None:
    assert set(timing) == TIMING_KEYS and timing["runs"] == runs
    assert all(math.isfinite(timing[k]) and timing[k] > 0 for k in ("median_ms", "p95_ms", "min_ms"))
    assert timing["min_ms"] <= timing["median_ms"] <= timing["p95_ms"]


@pytest.fixture(scope="module")
def drive():
    return make_drive(DriveConfig(frames=40, seed=3))


def test_a_perfect_stand_in_gives_the_labels_and_a_noisy_one_misses_and_adds(drive):
    config = DetectorConfig()
    perfect = synthetic_stream(drive, DetectorStandIn(recall=1.0, false_per_frame=0.0, scatter_px=0.0,
                                                      weak_share=0.0), config)
    assert len(perfect) == 40 and all(b.stamp_ns > a.stamp_ns for a, b in zip(perfect, perfect[1:]))
    for frame in perfect[::10]:
        truth = parse_label(drive.label(frame.pose), VIEW).junctions
        np.testing.assert_allclose(frame.detection.junctions.x, truth.x)
        np.testing.assert_allclose(frame.detection.junctions.y, truth.y)
        assert np.all(frame.detection.junctions.score == 0.99)
    assert sum(len(f.detection.slots) for f in perfect) > 0  # the slot rules find the drive's slots

    noisy = synthetic_stream(drive, DetectorStandIn(), config)
    found = sum(len(f.detection.junctions) for f in noisy)
    labelled = sum(len(f.detection.junctions) for f in perfect)
    scores = np.concatenate([f.detection.junctions.score for f in noisy])
    assert found != labelled and set(np.unique(scores)) == {0.7, 0.99}
    for frame in noisy:  # slots index the frame's junctions
        assert np.all(frame.detection.slots.a < len(frame.detection.junctions))
        assert np.all(frame.detection.slots.b < len(frame.detection.junctions))


def test_tracker_alone_counts_every_call_in_one_band(drive):
    stream = synthetic_stream(drive, DetectorStandIn(), DetectorConfig())
    figures = tracker_alone(stream, DetectorConfig(), TrackingConfig(), warmup=5)
    assert_timing(figures["update_ms"], 35)
    live = figures["live_tracks"]
    assert 0 < live["min"] <= live["median"] <= live["max"]
    assert sum(band["runs"] for band in figures["by_live_tracks"].values()) == 35
    for name, band in figures["by_live_tracks"].items():
        low, high = map(int, name.split("-"))
        assert low <= band["median_tracks"] <= high


def test_the_tracking_bench_at_a_tiny_size():
    report = run_tracking_bench(TrackingBenchOptions(frames=12, image_frames=6, warmup=1))
    assert_timing(report["tracker"]["update_ms"], 11)
    odometry, image = report["pipeline_odometry"], report["pipeline_image"]
    assert odometry["motion_from"] == {"odometry": 11}  # after the first frame, odometry covers every pair
    assert image["frames"] == 5 and sum(image["motion_from"].values()) == 5
    for run, runs in ((odometry, 11), (image, 5)):
        assert_timing(run["step_ms"], runs)
        assert set(run["stages_ms"]) == {"motion", "tracking"}
        for timing in run["stages_ms"].values():
            assert_timing(timing, runs)
    assert_timing(report["track_messages_ms"], 11)
    assert report["stream"]["drive_frames"] == 12 and report["machine"]["opencv_threads"] == 1


@pytest.mark.parametrize("options", [TrackingBenchOptions(frames=1), TrackingBenchOptions(frames=5, warmup=5)])
def test_too_short_a_stream_is_refused(options):
    with pytest.raises(TrackingBenchError):
        run_tracking_bench(options)


def test_the_node_tracking_stages_run_the_real_detector(tiny_checkpoint):
    frames = drive_frames(4, rate_hz=30.0)
    assert len(frames) == 4 and frames[0].shape == (*VIEW, 3)
    figures = node_tracking_stages(Detector(tiny_checkpoint), frames, rate_hz=30.0, runs=6, warmup=1)
    assert set(figures["stages_ms"]) == {"detect_candidates", "motion", "tracking"}
    for timing in figures["stages_ms"].values():
        assert_timing(timing, 6)
    assert_timing(figures["track_messages_ms"], 6)
    # No odometry: the motion comes from the images (or is unknown where the sequence starts over).
    assert sum(figures["motion_from"].values()) == 6 and set(figures["motion_from"]) <= {"image", "unknown"}
    assert figures["frames"] == 4
