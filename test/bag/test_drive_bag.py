"""labcl_ros.bag.drive_bag and `labcl_synth --sequence`: synthetic drives as real bags, read back
with the project's ImageBag and with rosbags' own reader."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from labcl_ros.bag.drive_bag import ODOM_TOPIC, TRUTH_TOPIC, DriveBagConfig, drive_stem, write_drive_bag
from labcl_ros.bag.reader import BagError, ImageBag
from labcl_ros.data.labels import parse_label
from labcl_ros.data.synth.drive import DriveConfig, make_drive
from labcl_ros.geometry import quaternion_yaw
from labcl_ros.tools.synth import main

FRAMES = 12
DRIVE = DriveConfig(frames=FRAMES, seed=4, turn="none")


@pytest.fixture(scope="module")
def bags(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The same drive with exact and with 2 % odometry (mcap), and exact in sqlite3."""
    root = tmp_path_factory.mktemp("drives")
    made = {}
    for name, config in (("exact", DriveBagConfig()), ("noisy", DriveBagConfig(odom_noise=0.02)),
                         ("sqlite3", DriveBagConfig(storage="sqlite3"))):
        made[name] = write_drive_bag(root / name, DRIVE, config).path
    return made


def _odometry(path: Path, topic: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, list]:
    """(stamps ns, poses x y yaw, twists forward yaw-rate, messages) of an Odometry topic."""
    with AnyReader([path]) as reader:
        connections = [c for c in reader.connections if c.topic == topic]
        assert [c.msgtype for c in connections] == ["nav_msgs/msg/Odometry"]
        messages = [(t, reader.deserialize(raw, c.msgtype)) for c, t, raw in reader.messages(connections)]
    stamps = np.array([m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec for _, m in messages])
    assert [t for t, _ in messages] == stamps.tolist()  # logged at their stamps
    poses = np.array([[m.pose.pose.position.x, m.pose.pose.position.y, quaternion_yaw(
        m.pose.pose.orientation.x, m.pose.pose.orientation.y, m.pose.pose.orientation.z, m.pose.pose.orientation.w)]
        for _, m in messages])
    twists = np.array([[m.twist.twist.linear.x, m.twist.twist.angular.z] for _, m in messages])
    return stamps, poses, twists, [m for _, m in messages]


def _interpolate(stamps: np.ndarray, poses: np.ndarray, at: np.ndarray) -> np.ndarray:
    yaw = np.unwrap(poses[:, 2])
    return np.stack([np.interp(at, stamps, poses[:, 0]), np.interp(at, stamps, poses[:, 1]),
                     np.interp(at, stamps, yaw)], axis=1)


@pytest.mark.parametrize("name", ["exact", "sqlite3"])
def test_image_bag_reads_the_frames_labels_and_stems(bags: dict[str, Path], name: str) -> None:
    drive = make_drive(DRIVE)
    with ImageBag(bags[name]) as bag:  # the image topic is found among the odometry topics
        assert (bag.topic, bag.frame_count, bag.has_labels) == ("/image", FRAMES, True)
        frames = list(bag.frames())
    assert np.all(np.diff([f.stamp_ns for f in frames]) == 100_000_000)  # 10 Hz
    assert [f.stem for f in frames] == [drive_stem(4, i) for i in range(FRAMES)]
    for frame in frames[::5]:
        expected = drive.frame(frame.index)
        np.testing.assert_array_equal(frame.image, expected.image)
        assert frame.label == expected.label and frame.frame_id == "avm"
        parse_label(frame.label)


def test_odometry_is_between_the_images_and_the_truth_at_them(bags: dict[str, Path]) -> None:
    drive = make_drive(DRIVE)
    with ImageBag(bags["exact"]) as bag:
        image_stamps = np.array([f.stamp_ns for f in bag.frames()])
    stamps, poses, twists, messages = _odometry(bags["exact"], ODOM_TOPIC)
    assert np.all(np.diff(stamps) == 20_000_000)  # 50 Hz
    assert not set(stamps.tolist()) & set(image_stamps.tolist())
    assert stamps[0] < image_stamps[0] and stamps[-1] > image_stamps[-1]
    assert {(m.header.frame_id, m.child_frame_id) for m in messages} == {("odom", "base_link")}
    assert all(m.pose.pose.position.z == 0 and m.pose.pose.orientation.x == m.pose.pose.orientation.y == 0
               for m in messages)
    truth_stamps, truth, truth_twists, _ = _odometry(bags["exact"], TRUTH_TOPIC)
    np.testing.assert_array_equal(truth_stamps, image_stamps)
    np.testing.assert_allclose(truth, drive.trajectory.poses(drive.frame_times), atol=1e-9)
    np.testing.assert_allclose(truth_twists, drive.trajectory.twists(drive.frame_times), atol=1e-9)
    # Exact odometry interpolated at the image stamps is the truth there.
    between = _interpolate(stamps, poses, image_stamps)
    np.testing.assert_allclose(between[:, :2], truth[:, :2], atol=2e-3)
    assert np.abs(np.angle(np.exp(1j * (between[:, 2] - truth[:, 2])))).max() < 1e-3
    assert np.all((twists[:, 0] > 2.0) & (twists[:, 0] < 4.0))


def test_noisy_odometry_drifts_and_the_truth_stays(bags: dict[str, Path]) -> None:
    exact_stamps, exact, _, _ = _odometry(bags["exact"], ODOM_TOPIC)
    stamps, noisy, noisy_twists, _ = _odometry(bags["noisy"], ODOM_TOPIC)
    np.testing.assert_array_equal(stamps, exact_stamps)
    np.testing.assert_array_equal(_odometry(bags["noisy"], TRUTH_TOPIC)[1], _odometry(bags["exact"], TRUTH_TOPIC)[1])
    distance = np.linalg.norm(np.diff(exact[:, :2], axis=0), axis=1).sum()
    drift = np.linalg.norm(noisy[-1, :2] - exact[-1, :2])
    assert 0.01 * distance < drift < 0.04 * distance
    exact_twists = _odometry(bags["exact"], ODOM_TOPIC)[2]
    np.testing.assert_allclose(np.abs(noisy_twists[:, 0] / exact_twists[:, 0] - 1), 0.02, atol=1e-9)
    with ImageBag(bags["noisy"]) as noisy_bag, ImageBag(bags["exact"]) as exact_bag:
        for a, b in zip(noisy_bag.frames(), exact_bag.frames()):  # the images follow the truth
            np.testing.assert_array_equal(a.image, b.image)
            assert a.label == b.label


def _messages(path: Path) -> list[tuple[str, int, bytes]]:
    with AnyReader([path]) as reader:
        return [(c.topic, t, bytes(raw)) for c, t, raw in reader.messages()]


def test_same_arguments_same_bag(bags: dict[str, Path], tmp_path: Path) -> None:
    again = write_drive_bag(tmp_path / "again", DRIVE, DriveBagConfig(odom_noise=0.02))
    assert (again.frames, again.odometry) == (FRAMES, len(_odometry(again.path, ODOM_TOPIC)[0]))
    assert 0 < again.seen_slots <= again.world_slots and 0 < again.seen_junctions <= again.world_junctions
    assert again.metres == pytest.approx(3.0 * (FRAMES - 1) / 10.0, rel=0.25)
    assert _messages(again.path) == _messages(bags["noisy"])
    other = write_drive_bag(tmp_path / "other", DriveConfig(frames=2, seed=5, turn="none"))
    with AnyReader([other.path]) as reader:
        assert set(reader.topics) == {"/image", "/labels", ODOM_TOPIC, TRUTH_TOPIC}
        labels = [json.loads(reader.deserialize(raw, c.msgtype).data)
                  for c, _, raw in reader.messages([c for c in reader.connections if c.topic == "/labels"])]
    assert [label["stem"] for label in labels] == ["drive_5_000000", "drive_5_000001"]
    first_image = {path: next(raw for topic, _, raw in _messages(path) if topic == "/image")
                   for path in (other.path, bags["noisy"])}
    assert first_image[other.path] != first_image[bags["noisy"]]


def test_an_existing_path_is_refused(tmp_path: Path) -> None:
    (tmp_path / "taken").mkdir()
    with pytest.raises(BagError, match="already exists"):
        write_drive_bag(tmp_path / "taken", DriveConfig(frames=1))


def test_the_cli_writes_a_drive_and_refuses_to_overwrite_it(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                                            ) -> None:
    out = tmp_path / "drive"
    argv = ["--sequence", str(out), "--frames", "3", "--seed", "2", "--odom-noise", "0.02", "--rate", "5",
            "--odom-rate", "40", "--speed", "2.5", "--turn", "none", "--storage", "sqlite3"]
    assert main(argv) == 0
    report = capsys.readouterr().out
    assert report.startswith("wrote 3 frames and ") and "junctions" in report and "m driven" in report
    with ImageBag(out) as bag:
        assert bag.frame_count == 3
        assert np.all(np.diff([f.stamp_ns for f in bag.frames()]) == 200_000_000)  # 5 Hz
    assert np.all(np.diff(_odometry(out, ODOM_TOPIC)[0]) == 25_000_000)
    before = sorted((p.name, p.stat().st_size) for p in out.iterdir())
    assert main(argv) == 2
    assert "already exists" in capsys.readouterr().err
    assert sorted((p.name, p.stat().st_size) for p in out.iterdir()) == before


@pytest.mark.parametrize("extra, message", [
    (["--frames", "0"], "at least 1 frame"),
    ([], "--frames"),
    (["--frames", "2", "--odom-noise", "-0.1"], "odometry noise"),
    (["--frames", "2", "--rate", "0"], "frame rate"),
    (["--frames", "2", "--odom-rate", "-5"], "odometry rate"),
    (["--frames", "2", "--speed", "0"], "speed"),
    (["--frames", "5000", "--speed", "20"], "drive fewer frames"),  # a world too large for one canvas
])
def test_bad_drive_arguments_exit_2_with_one_message(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                     extra: list[str], message: str) -> None:
    assert main(["--sequence", str(tmp_path / "drive"), *extra]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert not (tmp_path / "drive").exists()
