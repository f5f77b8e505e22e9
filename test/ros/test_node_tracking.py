"""LabclNode's tracks over real DDS, fed from a real synthetic drive bag (labcl_ros.bag.drive_bag):
its images and its /odom played in the bag's log-time order (drive_player.py), with the shipped
model, which finds the painted junctions of these scenes.

Each published junction track is matched to the drive's world junctions by its pixel position
(the labels' marks and their `mark_ids`, within MATCH_PX): a world junction keeps one track ID
in every frame it is seen in, and no track ID ever stands for two world junctions. Then: the
tracks in the odometry frame, every odometry fault counted and recovered from, the ego-motion
from the images alone (a drive with a black frame, a turning view), and the tracking.*
parameters refused with a reason or taken at run time.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import sys
from collections import defaultdict
from collections.abc import Callable, Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest
from nav_msgs.msg import Odometry
from rclpy.context import Context
from rclpy.exceptions import InvalidParameterValueException
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from rclpy.serialization import deserialize_message, serialize_message
from visualization_msgs.msg import Marker

from labcl_ros.bag.drive_bag import write_drive_bag
from labcl_ros.bag.reader import Frame
from labcl_ros.config import ConfigError, DetectorConfig
from labcl_ros.data.synth.drive import DriveConfig, make_drive
from labcl_ros.ros.messages import (
    JUNCTION_DTYPE,
    TRACK_JUNCTION_DTYPE,
    TRACK_JUNCTION_FIELDS,
    TRACK_SLOT_DTYPE,
    TRACK_SLOT_FIELDS,
    cloud_points,
)
from labcl_ros.ros.node import LabclNode
from labcl_ros.tracking.tracker import COASTING, CONFIRMED

_spec = importlib.util.spec_from_file_location("labcl_test_drive_player", Path(__file__).with_name("drive_player.py"))
player_module = importlib.util.module_from_spec(_spec)
sys.modules[_spec.name] = player_module  # its dataclasses look their module up
_spec.loader.exec_module(player_module)
DrivePlayer, Recording = player_module.DrivePlayer, player_module.Recording
read_recording = player_module.read_recording
waiting, wait_for = player_module.waiting, player_module.wait_for

DRIVE = DriveConfig(frames=30, seed=3, turn="none")  # 3 m/s at 10 Hz: about 18 px a frame
MATCH_PX = 10.0
NODE_PARAMETERS = {"device": "cpu", "qos_reliability": "reliable"}  # model_path empty: the shipped model
NS = 1_000_000_000


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Recording:
    return read_recording(write_drive_bag(tmp_path_factory.mktemp("drive") / "drive", DRIVE).path)


@pytest.fixture
def player_factory(context: Context) -> Iterator[Callable[..., DrivePlayer]]:
    """`player_factory(**parameters)`: a LabclNode with these parameters and its DrivePlayer."""
    made: list[DrivePlayer] = []

    def make(**parameters) -> DrivePlayer:
        values = NODE_PARAMETERS | parameters
        node = LabclNode(context=context, parameter_overrides=[Parameter(k, value=v) for k, v in values.items()])
        made.append(DrivePlayer(context, node))
        return made[-1]

    yield make
    for player in made:
        player.close()


# What the answers hold ------------------------------------------------------------------

def world_ids(label: dict, uv: np.ndarray) -> np.ndarray:
    """The world ID of the labelled junction within MATCH_PX of each pixel position, -1 for none."""
    marks = np.array(label["marks"], dtype=np.float64).reshape(-1, 5)[:, :2]
    ids = np.full(len(uv), -1, dtype=np.int64)
    if len(marks) == 0 or len(uv) == 0:
        return ids
    gap = np.linalg.norm(uv[:, None, :] - marks[None, :, :], axis=2)
    nearest = gap.argmin(axis=1)
    close = gap[np.arange(len(uv)), nearest] <= MATCH_PX
    ids[close] = np.array(label["mark_ids"])[nearest[close]]
    return ids


def world_slot_ids(label: dict) -> dict[tuple[int, int], int]:
    """World slot ID by the world IDs of its two junctions (either order)."""
    marks = label["mark_ids"]
    found = {}
    for (a, b, *_), slot_id in zip(label["slots"], label["slot_ids"]):
        pair = (marks[int(a) - 1], marks[int(b) - 1])  # DMPR slot rows count marks from 1
        found[pair] = found[pair[::-1]] = slot_id
    return found


class Identities:
    """Which track ID stood for which world junction (and slot) in which frame."""

    def __init__(self) -> None:
        self.junctions: list[tuple[int, int, int]] = []  # (frame, world ID, track ID)
        self.slots: list[tuple[int, int, int]] = []
        self.junction_ids_by_frame: dict[int, set[int]] = {}
        self.slot_track_ids: set[int] = set()
        self.raw_missed: list[tuple[int, tuple[float, float]]] = []  # (frame, u v) of raw junctions without a track

    def add(self, index: int, label: dict, tracks: np.ndarray, slots: np.ndarray, raw: np.ndarray) -> None:
        world = world_ids(label, np.stack([tracks["u"], tracks["v"]], axis=1))
        self.junctions += [(index, int(w), int(t)) for w, t in zip(world, tracks["track_id"]) if w >= 0]
        self.junction_ids_by_frame[index] = set(tracks["track_id"].tolist())
        slot_of = world_slot_ids(label)
        for a, b, track_id in zip(slots["junction_a"], slots["junction_b"], slots["track_id"]):
            pair = (int(world[a]), int(world[b]))
            if pair in slot_of:
                self.slots.append((index, slot_of[pair], int(track_id)))
        self.slot_track_ids |= set(slots["track_id"].tolist())
        track_uv, raw_uv = np.stack([tracks["u"], tracks["v"]], axis=1), np.stack([raw["u"], raw["v"]], axis=1)
        gap = np.linalg.norm(raw_uv[:, None, :] - track_uv[None, :, :], axis=2).reshape(len(raw), len(tracks))
        lost = ~(gap <= MATCH_PX).any(axis=1)
        self.raw_missed += [(index, (float(u), float(v))) for u, v in raw_uv[lost]]

    @staticmethod
    def _one_to_one(pairs: list[tuple[int, int, int]], what: str, from_frame: int) -> None:
        tracks_of, worlds_of = defaultdict(set), defaultdict(set)
        for frame, world, track in pairs:
            if frame >= from_frame:
                tracks_of[world].add(track)
            worlds_of[track].add(world)
        split = {world: tracks for world, tracks in tracks_of.items() if len(tracks) > 1}
        reused = {track: worlds for track, worlds in worlds_of.items() if len(worlds) > 1}
        assert not split, f"world {what}s with several track IDs: {split}"
        assert not reused, f"track IDs standing for several world {what}s: {reused}"

    def check(self, from_frame: int = 0) -> None:
        """From `from_frame` on, one track ID per world junction and slot; in every frame, no track
        ID for a second world junction or slot, no ID both a junction's and a slot's, and a track
        within MATCH_PX of every raw junction (the tracked output never loses what the raw output has)."""
        self._one_to_one(self.junctions, "junction", from_frame)
        self._one_to_one(self.slots, "slot", from_frame)
        assert not self.slot_track_ids & set().union(*self.junction_ids_by_frame.values())  # one ID counter
        assert not self.raw_missed, f"junctions in the raw output but not in the tracks: {self.raw_missed}"

    def tracked_world_junctions(self) -> dict[int, int]:
        """Frames in which each world junction was tracked."""
        frames: dict[int, int] = defaultdict(int)
        for _, world, _ in self.junctions:
            frames[world] += 1
        return dict(frames)


def check_track_messages(player: DrivePlayer, stamp: tuple[int, int], frame_id: str = "base_link"
                         ) -> tuple[np.ndarray, np.ndarray]:
    """tracks/* of one frame: the input stamp, `frame_id`, the clouds' fields, slot_poses in the
    slot cloud's order, markers with id = track id; returns the junction and slot track points."""
    received = player.received
    junctions, slots = received["tracks/junctions"][stamp], received["tracks/parking_slots"][stamp]
    poses, markers = received["tracks/slot_poses"][stamp], received["tracks/slots"][stamp]
    raw_header = received["junctions"][stamp].header
    assert (raw_header.stamp.sec, raw_header.stamp.nanosec) == stamp and raw_header.frame_id == "base_link"
    for header in (junctions.header, slots.header, poses.header, *(m.header for m in markers.markers)):
        assert header.stamp == raw_header.stamp and header.frame_id == frame_id
    assert list(junctions.fields) == TRACK_JUNCTION_FIELDS and list(slots.fields) == TRACK_SLOT_FIELDS
    assert [f.name for f in junctions.fields][-4:] == ["track_id", "hits", "age_s", "state"]
    assert (junctions.point_step, slots.point_step) == (TRACK_JUNCTION_DTYPE.itemsize, TRACK_SLOT_DTYPE.itemsize)
    points, slot_points = cloud_points(junctions, TRACK_JUNCTION_DTYPE), cloud_points(slots, TRACK_SLOT_DTYPE)
    for tracks in (points, slot_points):
        assert set(tracks["state"].tolist()) <= {CONFIRMED, COASTING}  # tentative ones are not published
        assert np.all(tracks["hits"] >= 1) and np.all(tracks["age_s"] >= 0)
        assert len(set(tracks["track_id"].tolist())) == len(tracks) and np.all(tracks["track_id"] > 0)
    assert np.all(slot_points["junction_a"] < len(points)) and np.all(slot_points["junction_b"] < len(points))
    assert len(poses.poses) == len(slot_points)
    np.testing.assert_allclose([(p.position.x, p.position.y) for p in poses.poses],
                               np.stack([slot_points["x"], slot_points["y"]], axis=1).reshape(-1, 2), atol=1e-5)
    assert markers.markers[0].action == Marker.DELETEALL
    by_ns = defaultdict(list)
    for marker in markers.markers[1:]:
        by_ns[marker.ns].append(marker)
    assert [m.id for m in by_ns["slots"]] == slot_points["track_id"].tolist()
    assert [(m.id, m.text) for m in by_ns["slot_ids"]] == [(int(i), str(i)) for i in slot_points["track_id"]]
    assert [m.id for m in by_ns["junctions"]] == points["track_id"].tolist()
    return points, slot_points


def raw_junctions(player: DrivePlayer, stamp: tuple[int, int]) -> np.ndarray:
    return cloud_points(player.received["junctions"][stamp], JUNCTION_DTYPE)


# A drive with odometry ------------------------------------------------------------------

def test_a_drive_with_odometry_keeps_one_id_per_world_junction(player_factory, recording: Recording) -> None:
    player = player_factory()
    identities = Identities()
    for index, frame in enumerate(recording.frames):
        stamp = player.play(frame, recording.odometry_before(index))
        tracks, slots = check_track_messages(player, stamp)
        identities.add(index, frame.label, tracks, slots, raw_junctions(player, stamp))
    identities.check()
    seen = identities.tracked_world_junctions()
    # The drive passes a dozen junctions, most of them for many frames: a real test of the IDs.
    assert len(seen) >= 10 and sum(count >= 10 for count in seen.values()) >= 6, seen
    assert len({slot for _, slot, _ in identities.slots}) >= 4
    frames = len(recording.frames)
    values = player.diagnostics_when({"frames_processed": str(frames)})
    assert values["motion_odometry"] == str(frames - 1)  # every frame after the first
    assert values["motion_unknown: first_frame"] == "1" and values["track_resets"] == "0"
    assert int(values["odometry_accepted"]) == len(recording.odometry_before(frames - 1)) + sum(
        len(recording.odometry_before(k)) for k in range(frames - 1))
    assert not [key for key in values if key.startswith("odometry_") and key != "odometry_accepted"]
    assert values["tracks_unpublished"] == "0" and int(values["tracks"]) > 0


def test_tracks_in_the_odometry_frame_lie_on_the_world_junctions(player_factory, recording: Recording) -> None:
    """tracking.output_frame odometry: tracks/* in the odometry's frame ("odom", the drive's world
    frame, exact odometry here), so each track lies where its world junction is, in every frame."""
    player = player_factory(**{"tracking.output_frame": "odometry"})
    world_xy = make_drive(DRIVE).world.junction_xy
    identities = Identities()
    for index, frame in enumerate(recording.frames):
        stamp = player.play(frame, recording.odometry_before(index))
        tracks, slots = check_track_messages(player, stamp, frame_id="odom")
        identities.add(index, frame.label, tracks, slots, raw_junctions(player, stamp))
        world = world_ids(frame.label, np.stack([tracks["u"], tracks["v"]], axis=1))
        matched = world >= 0
        assert matched.sum() >= 4
        np.testing.assert_allclose(np.stack([tracks["x"], tracks["y"]], axis=1)[matched], world_xy[world[matched]],
                                   atol=MATCH_PX * DetectorConfig().geometry.metres_per_pixel)
    identities.check()
    player.diagnostics_when({"frames_processed": str(len(recording.frames)), "tracks_unpublished": "0"})


# Odometry faults ------------------------------------------------------------------------

def changed(message: Odometry, stamp_ns: int | None = None, dx: float = 0.0) -> Odometry:
    """A copy of an odometry message, restamped and/or moved along x by `dx` (NaN: not finite)."""
    copy = deserialize_message(serialize_message(message), Odometry)
    if stamp_ns is not None:
        copy.header.stamp.sec, copy.header.stamp.nanosec = divmod(stamp_ns, NS)
    copy.pose.pose.position.x += dx
    return copy


def stamp_ns(message: Odometry) -> int:
    return message.header.stamp.sec * NS + message.header.stamp.nanosec


MISSING = range(0, 3)  # no odometry has arrived yet
HELD = range(8, 12)  # its odometry stops; it all arrives late, with frame 12's
NOT_FINITE_AT, OUT_OF_ORDER_AT, JUMP_BACK_AT, JUMP_AT = 15, 17, 20, 23


def faulty_odometry(recording: Recording, index: int, held: list[Odometry]) -> list[Odometry]:
    """What reaches the node before frame `index`: the bag's odometry with the faults above."""
    own = recording.odometry_before(index)
    if index in MISSING:
        return []
    if index in HELD:
        held += own
        return []
    if index == HELD.stop:
        return [*held, *own]
    if index == NOT_FINITE_AT:
        return [*own[:2], changed(own[1], stamp_ns(own[1]) + 1, dx=float("nan")), *own[2:]]
    if index == OUT_OF_ORDER_AT:
        return [*own[:3], changed(own[1]), *own[3:]]  # a sample again, after a newer one
    if index == JUMP_BACK_AT:
        return [changed(own[0], stamp_ns(own[0]) - 10 * NS), *own]  # a stamp 10 s back: a new history
    if index == JUMP_AT:  # 100 m away and back within 20 ms: two new histories
        return [own[0], changed(own[0], stamp_ns(own[0]) + NS // 100, dx=100.0), *own[1:]]
    return own


def test_odometry_faults_are_counted_and_recovered_from(player_factory, recording: Recording) -> None:
    """motion_source odometry, so that every frame without odometry motion shows as unknown motion
    with its reason (auto would fall back to the images). The counts are exact: the node sees the
    odometry and the frames in the order sent."""
    player = player_factory(**{"tracking.motion_source": "odometry"})
    identities = Identities()
    held: list[Odometry] = []
    seen_ids: set[int] = set()
    sent = 0
    for index, frame in enumerate(recording.frames):
        odometry = faulty_odometry(recording, index, held)
        sent += len(odometry)
        stamp = player.play(frame, odometry)  # every frame is answered, with tracks
        tracks, slots = check_track_messages(player, stamp)
        identities.add(index, frame.label, tracks, slots, raw_junctions(player, stamp))
        ids = set(tracks["track_id"].tolist())
        values = player.node.pipeline.diagnostics()  # what /diagnostics reports, after this frame
        if index in MISSING[1:] or index == MISSING.stop:  # motion unknown, nothing to carry it: new tracks
            assert values["track_resets"] == str(index) and min(ids) > max(seen_ids), index
        seen_ids |= ids
        if index == MISSING.stop - 1:
            assert values["motion_unknown: odometry_missing"] == str(len(MISSING)) and "motion_odometry" not in values
        if index == MISSING.stop + 1:
            assert values["motion_odometry"] == "1"  # the second frame with odometry has its motion
        if index == HELD.stop - 1:
            assert values["motion_unknown: odometry_late"] == "2"  # the first two extrapolate within 0.25 s
        if index in (NOT_FINITE_AT, OUT_OF_ORDER_AT):  # a bad sample refused, the others used
            # Odometry motion in frames 4 to 9 (8 and 9 extrapolated within 0.25 s), and 13 on.
            assert values.get("odometry_not_finite") == "1" and values["motion_odometry"] == str(6 + index - HELD.stop)
        if index == OUT_OF_ORDER_AT:
            assert values["odometry_out_of_order"] == "1"
        if index == JUMP_BACK_AT:
            assert values["odometry_time_jump_back"] == "1" and values["motion_unknown: odometry_reset"] == "1"
        if index == JUMP_AT:
            assert values["odometry_jump"] == "2" and values["motion_unknown: odometry_reset"] == "2"
    # After the start without odometry, the tracks kept their IDs through every later fault: the
    # last velocity and the junctions carried them over the frames without odometry motion.
    identities.check(from_frame=MISSING.stop)
    frames = len(recording.frames)
    expected = {"frames_processed": str(frames), "track_resets": str(len(MISSING)),
                "motion_unknown: odometry_missing": "3", "motion_unknown: first_frame": "2",
                "motion_unknown: odometry_late": "2", "motion_unknown: odometry_reset": "2",
                "motion_odometry": str(frames - 3 - 2 - 2 - 2),
                "odometry_not_finite": "1", "odometry_out_of_order": "1", "odometry_time_jump_back": "1",
                "odometry_jump": "2", "odometry_accepted": str(sent - 2)}
    player.diagnostics_when(expected)  # the same over DDS


# Image motion ---------------------------------------------------------------------------

BLACK_AT, UNIFORM_AT = 6, 10


def test_image_motion_carries_the_tracks_without_odometry(player_factory, recording: Recording) -> None:
    """tracking.motion_source image and no odometry at all: the motion between the drive's frames
    comes from the images; a black frame (a camera glitch) and a uniform one (no ground in view)
    leave the motion unknown for them and the next frame, and the tracks coast over them on the
    last velocity instead of starting again."""
    player = player_factory(**{"tracking.motion_source": "image"})
    identities = Identities()
    frames = recording.frames[:16]
    for index, frame in enumerate(frames):
        glitch = {BLACK_AT: 0, UNIFORM_AT: 128}.get(index)
        stamp = player.play(frame, image=None if glitch is None else np.full_like(frame.image, glitch))
        tracks, slots = check_track_messages(player, stamp)
        identities.add(index, frame.label, tracks, slots, raw_junctions(player, stamp))
    identities.check()  # one ID per world junction, over both bad frames too
    assert sum(count >= 10 for count in identities.tracked_world_junctions().values()) >= 4
    # Every pair of real frames gave image motion; each bad frame and the one after it none.
    player.diagnostics_when({"frames_processed": str(len(frames)), "motion_image": str(len(frames) - 5),
                             "motion_unknown: first_frame": "1", "motion_unknown: image: too little ground": "1",
                             "motion_unknown: image: previous frame: too little ground": "1",
                             "motion_unknown: image: uniform frame": "1",
                             "motion_unknown: image: previous frame: uniform frame": "1",
                             "track_resets": "0", "odometry_accepted": "0"})


TURN_DEG, AHEAD_PX = 2.0, 8.0  # per frame: 10 px at the middle of the border, plus 8 px ahead


def turned(frame: Frame, step: int) -> Frame:
    """The frame's view as the car would see it after turning by TURN_DEG and moving ahead by
    AHEAD_PX `step` times (about base_link at the image centre), with its label's marks moved the
    same way; the corners the view leaves are black."""
    height, width = frame.image.shape[:2]
    matrix = cv2.getRotationMatrix2D((width / 2, height / 2), step * TURN_DEG, 1.0)
    matrix[1, 2] += step * AHEAD_PX
    image = cv2.warpAffine(frame.image, matrix, (width, height), flags=cv2.INTER_LINEAR, borderValue=(0, 0, 0))
    marks = np.array(frame.label["marks"], dtype=np.float64).reshape(-1, 5)
    moved = marks.copy()
    moved[:, :2] = marks[:, :2] @ matrix[:, :2].T + matrix[:, 2]
    label = dict(frame.label, marks=moved.tolist())
    return dataclasses.replace(frame, image=image, label=label)


def test_image_motion_follows_a_turning_and_moving_view(player_factory, recording: Recording) -> None:
    """One view of the drive turned and moved a little more in every frame: the image motion
    follows the turn (no correction by the junctions was needed here), so the tracks keep their
    IDs on the junctions."""
    player = player_factory(**{"tracking.motion_source": "image"})
    identities = Identities()
    steps = 10
    for step in range(steps):
        frame = turned(dataclasses.replace(recording.frames[4], sec=recording.frames[step].sec,
                                           nanosec=recording.frames[step].nanosec), step)
        stamp = player.play(frame, image=frame.image)
        tracks, slots = check_track_messages(player, stamp)
        identities.add(step, frame.label, tracks, slots, raw_junctions(player, stamp))
    identities.check()
    assert sum(count >= steps - 1 for count in identities.tracked_world_junctions().values()) >= 4
    player.diagnostics_when({"frames_processed": str(steps), "motion_image": str(steps - 1), "track_resets": "0",
                             "motion_corrected_by_junctions": "0", "motion_from_junctions_only": "0"})


# Parameters -----------------------------------------------------------------------------

def test_tracking_parameters_refused_with_a_reason_or_taken_at_run_time(player_factory,
                                                                         recording: Recording) -> None:
    player = player_factory()
    client = AsyncParameterClient(player.listener, "labcl_node")
    assert client.wait_for_services(timeout_sec=waiting.DEADLINE_S)
    frames = recording.frames
    for index in range(3):
        player.play(frames[index], recording.odometry_before(index))
    before_ids = set(cloud_points(player.received["tracks/junctions"][player.play(
        frames[3], recording.odometry_before(3))], TRACK_JUNCTION_DTYPE)["track_id"].tolist())
    assert before_ids

    settings = player.node.settings.tracking
    refused = {
        "tracking.motion_source": ("gps", "motion_source must be one of auto, odometry, image, none"),
        "tracking.output_frame": ("map", "output_frame must be one of vehicle, odometry"),
        "tracking.confirm_hits": (6, "confirm_hits (6) is larger than confirm_window (5)"),
        "tracking.confirm_window": (2, "confirm_hits (3) is larger than confirm_window (2)"),
        "tracking.gate_m": (20.0, "out of range"),
        "tracking.coast_s": (-1.0, "out of range"),
        "tracking.enabled": ("yes", "type"),
    }
    for name, (value, reason) in refused.items():
        old = player.node.get_parameter(name).value
        (result,) = waiting.set_parameters(client, **{name: value})
        assert not result.successful and reason in result.reason, (name, result.reason)
        assert player.node.get_parameter(name).value == old
    assert player.node.settings.tracking == settings

    # Off: the frames are answered on the raw topics only (the odometry is not read: none sent).
    (result,) = waiting.set_parameters(client, **{"tracking.enabled": False})
    assert result.successful
    untracked = [player.play(frames[index], tracks=False) for index in (4, 5)]
    # On again: tracks from the next frame, started afresh (new IDs), none for the frames between.
    (result,) = waiting.set_parameters(client, **{"tracking.enabled": True})
    assert result.successful
    stamp = player.play(frames[6], recording.odometry_before(6))
    tracks, _ = check_track_messages(player, stamp)
    assert len(tracks) and min(tracks["track_id"]) > max(before_ids)
    for topic in player_module.TRACK_OUTPUTS:  # published in order, so those would have come first
        assert not set(untracked) & set(player.received[topic]), topic

    # Another motion source takes effect from the next frame.
    results = waiting.set_parameters(client, **{"tracking.motion_source": "none", "tracking.gate_m": 0.3})
    assert all(r.successful for r in results)
    assert player.node.settings.tracking.gate_m == 0.3
    player.play(frames[7], recording.odometry_before(7))
    player.diagnostics_when({"tracking_motion_source": "none", "motion_none": "1"})


@pytest.mark.parametrize(("name", "value", "error", "reason"), [
    ("tracking.motion_source", "gps", ConfigError, "tracking.motion_source must be one of"),
    ("tracking.confirm_hits", 9, ConfigError, "tracking.confirm_hits (9) is larger than confirm_window (5)"),
    ("tracking.output_frame", "map", ConfigError, "tracking.output_frame must be one of"),
    ("tracking.gate_m", 50.0, InvalidParameterValueException, "tracking.gate_m out of range"),  # the descriptor's
])
def test_bad_tracking_values_stop_the_node_at_start(context: Context, name: str, value, error: type,
                                                    reason: str) -> None:
    overrides = [Parameter(k, value=v) for k, v in (NODE_PARAMETERS | {name: value}).items()]
    with pytest.raises(error) as raised:
        LabclNode(context=context, parameter_overrides=overrides)
    assert reason in str(raised.value)
