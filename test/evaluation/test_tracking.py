"""Raw against tracked on consecutive frames: a real synthetic drive bag through the shipped model
and the tracker, scored frame by frame and as multi-object tracks (py-motmetrics)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from labcl_ros.bag.drive_bag import DriveBagConfig, write_drive_bag
from labcl_ros.config import DetectorConfig
from labcl_ros.data.psdet import StripSample
from labcl_ros.data.synth.drive import DriveConfig
from labcl_ros.detector import default_model_path
from labcl_ros.evaluation.matching import EvalConfig
from labcl_ros.evaluation.metrics import summarise
from labcl_ros.evaluation.runs import DetectorOptions, EvalError
from labcl_ros.evaluation.tracking import MOT_METRICS, consecutive_per_drive, track_bag
from labcl_ros.tracking.config import TrackingConfig

FRAMES = 14
EVAL = EvalConfig(score_threshold=DetectorConfig().decode.score_threshold, sweep_floor=0.5)
OPTIONS = DetectorOptions(checkpoint=default_model_path(), device="cpu", batch_size=4)


@pytest.fixture(scope="module")
def drive_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("drive") / "bag"
    write_drive_bag(path, DriveConfig(frames=FRAMES, seed=3, turn="none"), DriveBagConfig(odom_noise=0.02))
    return path


def _sample(drive: str, stem: str) -> StripSample:
    return StripSample(Path(f"{drive}/{stem}.jpg"), Path(f"{drive}_xml/{stem}.xml"), drive, drive.split("/")[0],
                       "left")


def test_strips_are_taken_in_frame_order_per_drive():
    samples = [_sample("B/b_L", "000003"), _sample("A/a_L", "000002"), _sample("B/b_L", "000001"),
               _sample("A/a_L", "000001"), _sample("B/b_L", "000002")]
    ordered = consecutive_per_drive(samples, None)
    assert [(s.drive, s.image_path.stem) for s in ordered] == [
        ("A/a_L", "000001"), ("A/a_L", "000002"), ("B/b_L", "000001"), ("B/b_L", "000002"), ("B/b_L", "000003")]
    assert [s.image_path.stem for s in consecutive_per_drive(samples, 2)] == ["000001", "000002"] * 2


@pytest.mark.parametrize("odom_topic", ["/ground_truth/odom", "/odom"])
def test_a_drive_bag_is_scored_raw_and_tracked_frame_by_frame_and_as_tracks(drive_bag: Path, odom_topic: str):
    run = track_bag(drive_bag, OPTIONS, DetectorConfig(), TrackingConfig(), EVAL, odom_topic)
    assert len(run.raw) == len(run.tracked) == FRAMES
    assert [r.name for r in run.raw] == [r.name for r in run.tracked]
    assert run.motion_sources["odometry"] == FRAMES - 1 and run.resets == 0
    raw, tracked = summarise(run.raw, EVAL.score_threshold), summarise(run.tracked, EVAL.score_threshold)
    labelled = raw.junctions.operating.true_positives + raw.junctions.operating.false_negatives
    assert labelled == tracked.junctions.operating.true_positives + tracked.junctions.operating.false_negatives
    assert set(run.mot) == {"junctions", "slots"}
    for kind in ("junctions", "slots"):
        assert set(run.mot[kind]) == set(MOT_METRICS)
    assert run.mot["junctions"]["num_objects"] == labelled  # every labelled appearance is an object
    # On these clean scenes the shipped model finds the junctions and the tracker keeps their IDs.
    assert run.mot["slots"]["num_switches"] == 0 and run.mot["junctions"]["num_switches"] == 0
    assert run.mot["slots"]["idf1"] > 0.8 and np.isfinite(run.mot["slots"]["motp"])


def test_a_bag_without_labels_or_with_a_wrong_odometry_topic_is_a_clear_error(drive_bag: Path, tmp_path: Path):
    with pytest.raises(EvalError, match="odometry topic '/nowhere' is not in the bag"):
        track_bag(drive_bag, OPTIONS, DetectorConfig(), TrackingConfig(), EVAL, "/nowhere")
    with pytest.raises(EvalError, match="no such bag"):
        track_bag(tmp_path / "missing", OPTIONS, DetectorConfig(), TrackingConfig(), EVAL)
