"""The tracker on a point world (test/tracking/scene.py): a car driving along two rows of junctions,
with the detections' misses, scatter and false junctions drawn from seeded generators."""

from __future__ import annotations

import dataclasses
import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

from labcl_ros.config import ConfigError, DetectorConfig
from labcl_ros.tracking import se2
from labcl_ros.tracking.config import TrackingConfig
from labcl_ros.tracking.ego_motion import Motion
from labcl_ros.tracking.pipeline import FrameResult, TrackingPipeline
from labcl_ros.tracking.tracker import COASTING, CONFIRMED

_spec = importlib.util.spec_from_file_location("tracking_scene", Path(__file__).with_name("scene.py"))
scene = sys.modules[_spec.name] = importlib.util.module_from_spec(_spec)  # registered: it holds a dataclass
_spec.loader.exec_module(scene)

CONFIG = DetectorConfig()
MATCH_M = 0.15


def _run(frames, tracking: TrackingConfig | None = None, motion_of=None) -> tuple[TrackingPipeline, list[FrameResult]]:
    """Every frame through a pipeline fed with the true poses as odometry at 50 Hz, or with
    `motion_of(k)`'s Motion per frame instead."""
    pipeline = TrackingPipeline(CONFIG, tracking or TrackingConfig(motion_source="odometry", candidate_threshold=0.5))
    results, odometry_s = [], 0.0
    for k, frame in enumerate(frames):
        while odometry_s <= frame.stamp_ns / 1e9 + 0.05:
            x = np.interp(odometry_s, [f.stamp_ns / 1e9 for f in frames], [f.pose[0] for f in frames])
            pipeline.add_odometry(int(round(odometry_s * 1e9)), x, 0.0, 0.0)
            odometry_s += 0.02
        if motion_of is None:
            results.append(pipeline.step(frame.detection, None, frame.stamp_ns))
        else:
            results.append(_step_with(pipeline, frame, motion_of(k)))
    return pipeline, results


def _step_with(pipeline: TrackingPipeline, frame, motion: Motion) -> FrameResult:
    pipeline.ego_motion.motion = lambda stamp_ns, image: motion
    return pipeline.step(frame.detection, None, frame.stamp_ns)


def _world_id_of(frame, xy: np.ndarray) -> np.ndarray:
    """The world junction each vehicle-frame point lies on (-1: none within MATCH_M)."""
    points, _ = scene.world()
    local = se2.apply(se2.inverse(frame.pose), points)
    if len(xy) == 0:
        return np.zeros(0, np.int64)
    gap = np.linalg.norm(xy[:, None, :] - local[None, :, :], axis=2)
    return np.where(gap.min(axis=1) < MATCH_M, gap.argmin(axis=1), -1)


def _in_view(xy: np.ndarray) -> np.ndarray:
    half = 300 * CONFIG.geometry.metres_per_pixel * (1 - 2 * CONFIG.decode.boundary)
    return (np.abs(xy) < half).all(axis=1)


def test_clean_drive_keeps_one_id_per_junction():
    frames = scene.drive(80, np.random.default_rng(0), recall=1.0, false_rate=0.0, weak_share=0.0)
    _, results = _run(frames)
    ids_of: dict[int, set[int]] = {}
    for frame, result in zip(frames, results):
        world = _world_id_of(frame, result.tracks.frame.xy)
        assert (world >= 0).all(), "a track off every junction"
        for w, track_id in zip(world, result.tracks.junctions.track_id):
            ids_of.setdefault(int(w), set()).add(int(track_id))
    assert all(len(ids) == 1 for ids in ids_of.values())
    all_ids = [next(iter(ids)) for ids in ids_of.values()]
    assert len(set(all_ids)) == len(all_ids)


def test_the_tracked_output_never_loses_a_raw_junction():
    frames = scene.drive(60, np.random.default_rng(1))
    gate = TrackingConfig().gate_m
    for result in _run(frames)[1]:
        raw, tracked = result.vehicle.xy, result.tracks.frame.xy
        if len(raw):
            assert len(tracked)
            gap = np.linalg.norm(raw[:, None, :] - tracked[None, :, :], axis=2).min(axis=1)
            assert (gap <= gate).all()


def test_tracking_finds_more_of_a_noisy_drive_at_no_lower_precision():
    frames = scene.drive(120, np.random.default_rng(2), recall=0.7, false_rate=0.3)
    _, results = _run(frames)
    counts = {"raw": np.zeros(3), "tracked": np.zeros(3)}  # true, predicted, labelled
    for frame, result in zip(frames, results):
        labelled = len(frame.visible_ids)
        for name, xy in (("raw", result.vehicle.xy), ("tracked", result.tracks.frame.xy)):
            xy = xy[_in_view(xy)]
            world = _world_id_of(frame, xy)
            counts[name] += [len(set(world[world >= 0].tolist())), len(xy), labelled]
    recall = {name: c[0] / c[2] for name, c in counts.items()}
    precision = {name: c[0] / c[1] for name, c in counts.items()}
    assert recall["tracked"] >= recall["raw"] + 0.2
    assert precision["tracked"] >= precision["raw"] - 0.01


@pytest.mark.parametrize(("drift_per_m", "gain"), [(0.01, 0.7), (TrackingConfig.drift_per_m, 1.0)])
def test_fused_positions_are_closer_than_single_detections(drift_per_m: float, gain: float):
    """Exact odometry: a small drift lets the filter average many detections; the default drift
    (set for image motion) still never does worse than a single detection."""
    frames = scene.drive(60, np.random.default_rng(3), recall=1.0, false_rate=0.0, scatter_m=0.05)
    errors = {"raw": [], "tracked": []}
    points, _ = scene.world()
    tracking = TrackingConfig(motion_source="odometry", candidate_threshold=0.5, drift_per_m=drift_per_m)
    for frame, result in zip(frames, _run(frames, tracking)[1]):
        local = se2.apply(se2.inverse(frame.pose), points)
        for name, xy in (("raw", result.vehicle.xy), ("tracked", result.tracks.frame.xy)):
            errors[name] += np.linalg.norm(xy[:, None] - local[None], axis=2).min(axis=1).tolist()
    assert np.mean(errors["tracked"]) < gain * np.mean(errors["raw"])


def _single_junction_frames(scores: list[float | None]):
    """A car standing still before one junction, detected with the given score per frame (None: missed)."""
    frames = scene.drive(len(scores), np.random.default_rng(0), speed=0.0, recall=1.0, false_rate=0.0,
                         weak_share=0.0)
    out = []
    for frame, score in zip(frames, scores):
        keep = np.nonzero(frame.world_id == frame.world_id[0])[0] if score is not None else np.zeros(0, np.int64)
        junctions = frame.detection.junctions.select(keep)
        junctions.score[:] = score if score is not None else 0.0
        detection = dataclasses.replace(frame.detection, junctions=junctions,
                                        slots=type(frame.detection.slots).empty())
        out.append(dataclasses.replace(frame, detection=detection, world_id=frame.world_id[keep]))
    return out


def test_a_strong_detection_seen_once_is_shown_once():
    _, results = _run(_single_junction_frames([0.99, None, None]))
    assert [len(r.tracks.frame) for r in results] == [1, 0, 0]


def test_weak_detections_need_m_of_n_and_then_coast():
    tracking = TrackingConfig(motion_source="odometry", candidate_threshold=0.5, confirm_hits=3, confirm_window=5,
                              coast_s=1.0)
    scores = [0.7, 0.7, 0.7, 0.7, None, None, None, None, None]
    _, results = _run(_single_junction_frames(scores), tracking)
    shown = [len(r.tracks.frame) for r in results]
    assert shown[:2] == [0, 0] and shown[2:4] == [1, 1]  # confirmed at the third hit
    states = [int(r.tracks.junctions.state[0]) for r in results if len(r.tracks.frame)]
    assert states[:2] == [CONFIRMED, CONFIRMED] and set(states[2:]) == {COASTING}
    # Missed, it coasts while it holds 3 detections in its last 5 frames: two frames, then deleted.
    assert shown[4:8] == [1, 1, 0, 0]
    ages = [float(r.tracks.junctions.age_s[0]) for r in results[4:6]]
    assert ages == pytest.approx([0.1, 0.2])
    ids = {int(r.tracks.junctions.track_id[0]) for r in results if len(r.tracks.frame)}
    assert len(ids) == 1


def test_weak_detections_too_rarely_are_never_confirmed():
    scores = [0.7, None, None, 0.7, None, None, 0.7, None, None]
    _, results = _run(_single_junction_frames(scores))
    assert all(len(r.tracks.frame) == 0 for r in results)


def _shifted(frame, offset_m: float):
    """The frame's detections moved along the aisle: another stretch of the same kind of rows."""
    junctions = frame.detection.junctions
    moved = dataclasses.replace(junctions, y=junctions.y - offset_m / (600 * CONFIG.geometry.metres_per_pixel))
    return dataclasses.replace(frame, detection=dataclasses.replace(frame.detection, junctions=moved))


def _known(k: int) -> Motion:
    return Motion(np.array([0.3, 0.0, 0.0]) if k else None, "odometry")


def test_a_cut_to_another_place_resets_the_tracks_and_ids_are_never_reused():
    frames = scene.drive(20, np.random.default_rng(4), recall=1.0, false_rate=0.0)
    cut_at = 10
    frames[cut_at:] = [_shifted(f, scene.SPACING / 2) for f in frames[cut_at:]]  # half a slot along: elsewhere

    def motion(k: int) -> Motion:
        return Motion(None, "", cut=True, reason="image: jump") if k == cut_at else _known(k)

    pipeline, results = _run(frames, motion_of=motion)
    before = set().union(*(r.tracks.junctions.track_id.tolist() for r in results[:cut_at]))
    after = set().union(*(r.tracks.junctions.track_id.tolist() for r in results[cut_at:]))
    assert results[cut_at].tracks.reset and before and after
    assert min(after) > max(before)
    assert pipeline.tracker.resets == 1


def test_a_cut_the_junctions_contradict_is_no_cut():
    frames = scene.drive(20, np.random.default_rng(4), recall=1.0, false_rate=0.0, weak_share=0.0)

    def motion(k: int) -> Motion:
        return Motion(None, "", cut=True, reason="image: low confidence") if k == 10 else _known(k)

    pipeline, results = _run(frames, motion_of=motion)
    assert not any(r.tracks.reset for r in results) and pipeline.tracker.recovered == 1
    ids = [set(r.tracks.junctions.track_id.tolist()) for r in results]
    assert ids[9] & ids[10]  # the same tracks go on


def test_the_junctions_correct_a_wrong_motion():
    frames = scene.drive(30, np.random.default_rng(10), recall=1.0, false_rate=0.0, weak_share=0.0)

    def motion(k: int) -> Motion:  # the odometry says 0.5 m where the car drove 0.3 m
        return Motion(np.array([0.5, 0.0, 0.0]) if k else None, "odometry")

    pipeline, results = _run(frames, motion_of=motion)
    for frame, result in zip(frames[3:], results[3:]):
        assert (_world_id_of(frame, result.tracks.frame.xy) >= 0).all()
    assert pipeline.tracker.corrected >= 25
    without = TrackingConfig(motion_source="odometry", candidate_threshold=0.5, correction_m=0.0)
    _, uncorrected = _run(frames, without, motion)
    assert any((_world_id_of(f, r.tracks.frame.xy) < 0).any() for f, r in zip(frames, uncorrected))


def test_unknown_motion_coasts_on_the_last_velocity_then_resets():
    frames = scene.drive(20, np.random.default_rng(5), recall=1.0, false_rate=0.0, weak_share=0.0)
    tracking = TrackingConfig(motion_source="odometry", candidate_threshold=0.5, unknown_motion_s=0.25)
    unseen = range(8, 12)  # nothing detected: black frames, say
    for k in unseen:
        frames[k] = _single_junction_frames([None])[0]
        frames[k] = dataclasses.replace(frames[k], stamp_ns=int(k * 1e8))

    def motion(k: int) -> Motion:
        return Motion(None, "", reason="odometry_late") if k in unseen else _known(k)

    _, results = _run(frames, tracking, motion)
    assert not any(r.tracks.reset for r in results[:10])
    carried = results[9].tracks.frame.xy  # carried by the last velocity: still over the junctions
    assert len(carried) and (_world_id_of(frames[7], carried + [0.6, 0.0]) >= 0).all()
    assert results[10].tracks.reset  # 0.3 s without a motion: started again


def test_time_running_backwards_resets():
    frames = scene.drive(6, np.random.default_rng(6), recall=1.0, false_rate=0.0)
    frames[4] = dataclasses.replace(frames[4], stamp_ns=frames[1].stamp_ns)
    _, results = _run(frames, TrackingConfig(motion_source="none"))
    assert results[4].tracks.reset


def test_slot_tracks_reference_their_junction_tracks_and_keep_their_ids():
    frames = scene.drive(60, np.random.default_rng(7), recall=0.9, false_rate=0.0, weak_share=0.0)
    _, results = _run(frames)
    slot_ids: dict[tuple[int, int], set[int]] = {}
    for frame, result in zip(frames, results):
        tracks = result.tracks
        assert len(tracks.slots.track_id) == tracks.frame.slot_count
        ends = np.concatenate([tracks.frame.slot_a, tracks.frame.slot_b])
        assert ends.size == 0 or ends.max() < len(tracks.frame)
        world = _world_id_of(frame, tracks.frame.xy)
        for a, b, slot_id in zip(tracks.frame.slot_a, tracks.frame.slot_b, tracks.slots.track_id):
            slot_ids.setdefault((int(world[a]), int(world[b])), set()).add(int(slot_id))
        # The entrance ends are the junction tracks' own positions.
        assert np.allclose(tracks.frame.corners[:, 0], tracks.frame.xy[tracks.frame.slot_a])
    assert slot_ids and all(len(ids) == 1 for ids in slot_ids.values())
    assert all(-1 not in key for key in slot_ids)


def test_tracking_off_gives_the_raw_result_alone():
    frame = scene.drive(1, np.random.default_rng(8))[0]
    pipeline = TrackingPipeline(CONFIG, TrackingConfig(enabled=False))
    assert pipeline.candidate_config is CONFIG
    result = pipeline.step(frame.detection, None, frame.stamp_ns)
    assert result.tracks is None and result.motion is None


def test_the_raw_result_is_the_detection_at_the_operating_threshold():
    frame = scene.drive(1, np.random.default_rng(9), weak_share=0.5)[0]
    pipeline = TrackingPipeline(CONFIG, TrackingConfig(motion_source="none", candidate_threshold=0.5))
    assert pipeline.candidate_config.decode.score_threshold == 0.5
    result = pipeline.step(frame.detection, None, frame.stamp_ns)
    assert (result.detection.junctions.score >= CONFIG.decode.score_threshold).all()
    assert len(result.detection.junctions) == int((frame.detection.junctions.score >= 0.98).sum())


@pytest.mark.parametrize(("change", "message"), [
    ({"motion_source": "gps"}, "motion_source"), ({"confirm_hits": 6, "confirm_window": 5}, "confirm_hits"),
    ({"gate_m": 0.0}, "gate_m"), ({"candidate_threshold": 1.5}, "candidate_threshold"),
    ({"output_frame": "map"}, "output_frame"), ({"confirm_window": 0}, "confirm_window"),
    ({"coast_s": float("nan")}, "coast_s"),
])
def test_bad_settings_are_refused_with_their_name(change, message):
    with pytest.raises(ConfigError, match=message):
        TrackingConfig(**change).validate()


def test_a_slot_never_seen_whole_in_one_frame_is_found_from_its_junction_tracks():
    """Each frame sees only one end of each slot (the ends take turns): the raw output has no slot,
    the rules on the junction tracks find them, with stable IDs. (2 of 4 frames keeps every
    junction track shown while its end is not seen.)"""
    frames = scene.drive(16, np.random.default_rng(11), speed=0.0, recall=1.0, false_rate=0.0, weak_share=0.0)
    for k, frame in enumerate(frames):
        keep = np.nonzero(frame.world_id % 2 == k % 2)[0]  # even world IDs in even frames, odd in odd
        detection = dataclasses.replace(frame.detection, junctions=frame.detection.junctions.select(keep),
                                        slots=type(frame.detection.slots).empty())
        frames[k] = dataclasses.replace(frame, detection=detection, world_id=frame.world_id[keep])
    tracking = TrackingConfig(motion_source="odometry", candidate_threshold=0.5, confirm_hits=2, confirm_window=4)
    _, results = _run(frames, tracking)
    assert all(len(r.detection.slots) == 0 for r in results)
    last = results[-1].tracks
    assert last.frame.slot_count >= 2
    world = _world_id_of(frames[-1], last.frame.xy)
    pairs = {(int(world[a]), int(world[b])) for a, b in zip(last.frame.slot_a, last.frame.slot_b)}
    assert all(abs(a - b) == 1 for a, b in pairs)  # neighbours in a row, as the rules pair them
    ids = [set(r.tracks.slots.track_id.tolist()) for r in results[-4:]]
    assert ids[0] == ids[1] == ids[2] == ids[3]
