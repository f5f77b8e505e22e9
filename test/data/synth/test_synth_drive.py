"""Synthetic drives (labcl_ros/data/synth/drive.py): labels with world IDs that stay put in the
world, labels that follow PS2.0's conventions, a smooth trajectory, odometry with a known error."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from labcl_ros.config import SlotConfig
from labcl_ros.data.labels import parse_label
from labcl_ros.data.synth.drive import (
    METRES_PER_PIXEL,
    PATH_CLEARANCE_M,
    DriveConfig,
    _distance_to_quads,
    _quads,
    _view_directions,
    dead_reckoning,
    make_drive,
    view_to_world,
    world_to_view,
)
from labcl_ros.data.synth.layout import LABEL_MAX, LABEL_MIN
from labcl_ros.slots import infer_slots
from labcl_ros.structures import SHAPE_L

FRAMES = 40


@pytest.fixture(scope="module")
def drive():
    return make_drive(DriveConfig(frames=FRAMES, seed=3, turn="none"))


@pytest.fixture(scope="module")
def frames(drive):
    return list(drive.frames())


@pytest.fixture(scope="module")
def turning():
    """A faster drive that turns left into a second aisle."""
    return make_drive(DriveConfig(frames=80, seed=1, speed=8.0, turn="left"))


def test_frames_are_labelled_600_px_views_of_a_larger_world(drive, frames) -> None:
    assert min(drive.world.canvas.shape[:2]) > 600 and max(drive.world.canvas.shape[:2]) > 2 * 600
    for frame in frames:
        assert frame.image.shape == (600, 600, 3) and frame.image.dtype == np.uint8
        assert set(frame.label) == {"marks", "slots", "mark_ids", "slot_ids"}
    seen = set().union(*(f.label["mark_ids"] for f in frames))
    assert max(len(f.label["marks"]) for f in frames) < len(seen) < len(drive.world.junction_xy)


def test_same_seed_same_drive_other_seed_other_drive(frames) -> None:
    again = make_drive(DriveConfig(frames=FRAMES, seed=3, turn="none"))
    for index in (0, FRAMES - 1):
        frame = again.frame(index)
        np.testing.assert_array_equal(frame.image, frames[index].image)
        assert frame.label == frames[index].label
    other = make_drive(DriveConfig(frames=FRAMES, seed=4, turn="none")).frame(0)
    assert np.abs(other.image.astype(int) - frames[0].image).mean() > 10


def test_labels_parse_and_follow_the_slot_rules(frames) -> None:
    slots = 0
    for frame in frames:
        # Through JSON as the bag stores it; the extra keys are ignored by the parser.
        label = json.loads(json.dumps(frame.label))
        truth = parse_label(label)
        assert len(label["mark_ids"]) == len(truth.junctions) == len(set(label["mark_ids"]))
        assert len(label["slot_ids"]) == len(truth.slots) == len(set(label["slot_ids"]))
        xy = np.array([m[:2] for m in label["marks"]]).reshape(-1, 2) - 0.5
        assert np.all((xy >= LABEL_MIN) & (xy <= LABEL_MAX))
        # PS2.0's direction and order conventions, as the slot rules read them, find every slot.
        predicted = {tuple(p) for p in infer_slots(truth.junctions, SlotConfig()).pairs.tolist()}
        assert {tuple(p) for p in truth.slots.tolist()} <= predicted
        slots += len(truth.slots)
    assert slots > len(frames)


def test_a_junction_maps_to_one_world_point_through_the_true_poses(drive, frames) -> None:
    world = drive.world
    positions: dict[int, list[np.ndarray]] = {}
    for frame in frames:
        xy = np.array([m[:2] for m in frame.label["marks"]]).reshape(-1, 2) - 0.5
        for junction_id, point in zip(frame.label["mark_ids"], view_to_world(xy, frame.pose)):
            positions.setdefault(junction_id, []).append(point)
    repeated = {k: np.array(v) for k, v in positions.items() if len(v) > 3}
    assert len(repeated) > 5
    for junction_id, points in repeated.items():
        spread = np.linalg.norm(points - world.junction_xy[junction_id], axis=1).max()
        assert spread < METRES_PER_PIXEL, junction_id  # within one pixel


def test_world_ids_are_stable_and_never_reused(drive, frames) -> None:
    world = drive.world
    ends: dict[int, tuple[int, int]] = {}
    for frame in frames:
        ids = frame.label["mark_ids"]
        for (a, b, _, _), slot_id in zip(frame.label["slots"], frame.label["slot_ids"]):
            pair = (ids[a - 1], ids[b - 1])
            assert ends.setdefault(slot_id, pair) == pair
            assert pair == tuple(world.slot_junctions[slot_id])
        for mark, junction_id in zip(frame.label["marks"], ids):
            assert mark[4] == world.junction_shape[junction_id]
            angle = np.arctan2(mark[3] - mark[1], mark[2] - mark[0])
            expected = _view_directions(world.junction_direction[junction_id], frame.pose[2])
            assert abs(np.angle(np.exp(1j * (angle - expected)))) < 1e-6
    # Every world object is its own: no two junctions share a place, no two slots their ends.
    distance = np.linalg.norm(world.junction_xy[:, None] - world.junction_xy[None], axis=-1)
    np.fill_diagonal(distance, np.inf)
    assert distance.min() > 0.6
    assert len({tuple(p) for p in world.slot_junctions.tolist()}) == len(world.slot_junctions)
    assert len(ends) > 5


def test_labels_sit_on_the_painted_junctions(drive, frames) -> None:
    """In the frames as written, the colour at a labelled junction (white or yellow paint) stands
    out from the aisle's 0.4 m in front of it."""
    world = drive.world
    contrast = []
    for frame in frames:
        image = frame.image.astype(np.float64)
        for junction_id in frame.label["mark_ids"]:
            aisle = world.junction_xy[junction_id] - 0.4 * world.junction_direction[junction_id]
            if world.junction_shape[junction_id] == SHAPE_L:
                continue  # an L at b points along its entrance line, not away from it
            points = world_to_view(np.stack([world.junction_xy[junction_id], aisle]), frame.pose)
            (u, v), (ua, va) = np.clip(np.round(points - 0.5).astype(int), 2, 597)
            paint = image[v - 1:v + 2, u - 1:u + 2].mean((0, 1))
            contrast.append(np.linalg.norm(paint - image[va - 1:va + 2, ua - 1:ua + 2].mean((0, 1))))
    assert len(contrast) > 50 and np.mean(np.array(contrast) > 5.0) > 0.9


def _profile_centre(grey: np.ndarray, points: np.ndarray, across: np.ndarray) -> np.ndarray:
    """Where the paint's brightness across a line peaks (px along `across`) at each of `points`."""
    offsets = np.arange(-16.0, 16.5, 0.5)
    samples = points[:, None] + offsets[None, :, None] * across[:, None]
    values = cv2.remap(grey, samples[..., 0].astype(np.float32) - 0.5, samples[..., 1].astype(np.float32) - 0.5,
                       cv2.INTER_LINEAR).astype(np.float64)
    # The ground's own shading (a stain, a light pool) as a straight line through the outer samples.
    outer = np.abs(offsets) >= 10.0
    slope, level = np.polyfit(offsets[outer], values[:, outer].T, 1)
    paint = np.clip(values - (slope[:, None] * offsets + level[:, None]), 0, None) * ~outer
    return (paint * offsets).sum(axis=1) / np.maximum(paint.sum(axis=1), 1e-9)


def test_the_paint_is_centred_on_the_labels(drive, frames) -> None:
    """In the warped world canvas, every separator and entrance line runs through its label:
    the paint's profile across each line, 0.3 m from the junction, is centred within a pixel."""
    world = drive.world
    errors = []
    for frame in frames[::4]:
        grey = cv2.cvtColor(drive.canvas_view(frame.pose), cv2.COLOR_BGR2GRAY).astype(np.float32)
        ids = np.array(frame.label["mark_ids"], int)
        t_shaped = world.junction_shape[ids] != SHAPE_L
        xy = (np.array([m[:2] for m in frame.label["marks"]]).reshape(-1, 2) - 0.5)[t_shaped]
        ids = ids[t_shaped]
        along = np.array([[m[2] - m[0], m[3] - m[1]] for m in frame.label["marks"]]).reshape(-1, 2)[t_shaped]
        along /= np.linalg.norm(along, axis=1, keepdims=True)
        across = np.stack([-along[:, 1], along[:, 0]], axis=1)
        errors.append(_profile_centre(grey, xy + 18.0 * along, across))  # the separator
        row_of = {j: row for row in world.rows for j in range(row.first_junction, row.first_junction + len(row.xy))}
        entrance = world_to_view(np.array([world.junction_xy[j] + row_of[j].entrance for j in ids]).reshape(-1, 2),
                                 frame.pose) - world_to_view(world.junction_xy[ids], frame.pose)
        entrance /= np.linalg.norm(entrance, axis=1, keepdims=True)
        normal = np.stack([-entrance[:, 1], entrance[:, 0]], axis=1)
        errors.append(_profile_centre(grey, xy + 18.0 * entrance, normal))  # the entrance line
    errors = np.abs(np.concatenate(errors))
    assert len(errors) > 40
    assert np.median(errors) < 0.5 and np.mean(errors < 1.0) > 0.9


def test_the_trajectory_is_smooth_and_points_where_it_goes(drive) -> None:
    trajectory = drive.trajectory
    t = np.linspace(0.0, trajectory.duration_s, 2001)
    poses, twists = trajectory.poses(t), trajectory.twists(t)
    velocity = np.gradient(poses[:, :2], t, axis=0)
    np.testing.assert_allclose(np.linalg.norm(velocity, axis=1)[1:-1], twists[1:-1, 0], rtol=1e-3)
    heading = np.arctan2(velocity[:, 1], velocity[:, 0])
    assert np.abs(np.angle(np.exp(1j * (heading - poses[:, 2]))))[1:-1].max() < 1e-3
    yaw_rate = np.gradient(np.unwrap(poses[:, 2]), t)
    np.testing.assert_allclose(yaw_rate[1:-1], twists[1:-1, 1], atol=1e-3)
    assert 0.75 * 3.0 < twists[:, 0].min() and twists[:, 0].max() < 1.25 * 3.0
    assert np.abs(np.diff(twists[:, 0])).max() < 0.01  # no jumps in speed (dt = 1.6 ms)
    assert abs(trajectory.distance(0.0, trajectory.duration_s) - np.trapezoid(twists[:, 0], t)) < 1e-3


def test_a_turn_leads_into_a_second_aisle_and_no_slot_lies_on_the_path(turning) -> None:
    trajectory = turning.trajectory
    end = trajectory.poses(np.array([trajectory.duration_s]))[0]
    assert abs(end[2] - np.pi / 2) < 0.25
    path = trajectory.poses(np.linspace(0.0, trajectory.duration_s, 500))[:, :2]
    quads = np.concatenate([_quads(row.xy, row.separator, row.depth) for row in turning.world.rows])
    assert _distance_to_quads(path, quads).min() > PATH_CLEARANCE_M
    # Slots line both aisles: some face the first aisle's direction, some the second's.
    entrances = np.array([row.entrance for row in turning.world.rows])
    assert np.any(np.abs(entrances[:, 0]) > 0.9) and np.any(np.abs(entrances[:, 1]) > 0.9)
    labelled = [len(turning.label(pose)["marks"]) for pose in trajectory.poses(turning.frame_times[::10])]
    assert sum(labelled) > 0


def test_odometry_noise_drifts_by_about_its_share_of_the_distance(drive) -> None:
    trajectory = drive.trajectory
    t = np.arange(0.0, trajectory.duration_s, 0.02)
    truth = trajectory.poses(t)
    exact = dead_reckoning(truth, 0.0, np.random.default_rng(0))
    np.testing.assert_array_equal(exact.poses, truth)
    assert (exact.translation_scale, exact.heading_scale) == (1.0, 1.0)
    distance = trajectory.distance(0.0, t[-1])
    for seed in range(4):
        noisy = dead_reckoning(truth, 0.02, np.random.default_rng(seed))
        assert {round(noisy.translation_scale, 9), round(noisy.heading_scale, 9)} <= {0.98, 1.02}
        drift = np.linalg.norm(noisy.poses[-1, :2] - truth[-1, :2])
        assert 0.01 * distance < drift < 0.04 * distance
    with pytest.raises(ValueError, match="noise"):
        dead_reckoning(truth, -0.1, np.random.default_rng(0))


@pytest.mark.parametrize("kwargs, message", [
    ({"frames": 0}, "at least 1 frame"),
    ({"frames": 3, "rate_hz": 0.0}, "frame rate"),
    ({"frames": 3, "speed": -1.0}, "speed"),
    ({"frames": 3, "turn": "around"}, "turn"),
])
def test_bad_drive_settings_are_refused(kwargs: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        DriveConfig(**kwargs)
