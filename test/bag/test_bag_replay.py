"""labcl_ros.bag.replay: round trips through every input kind, read back with rosbags and checked
against `Detector.detect` on the same frames; the same messages as the live node publishes (the
tracks too, with a drive's odometry); refusals, interruption and broken inputs."""

from __future__ import annotations

import importlib.util
import json
import shutil
import sys
from collections import Counter
from pathlib import Path

import cv2
import numpy as np
import pytest
import rclpy
from geometry_msgs.msg import PoseArray
from rclpy.context import Context
from rclpy.parameter import Parameter
from rclpy.serialization import deserialize_message
from rosbags.highlevel import AnyReader
from sensor_msgs.msg import PointCloud2
from visualization_msgs.msg import MarkerArray

from labcl_ros.bag.drive_bag import write_drive_bag
from labcl_ros.bag.reader import BagError
from labcl_ros.bag.replay import OUTPUT_TYPES, TRACK_TOPICS, ReplayOptions, replay
from labcl_ros.config import DetectorConfig
from labcl_ros.data.labels import prediction_dict
from labcl_ros.data.synth.drive import DriveConfig
from labcl_ros.detector import Detector
from labcl_ros.ros.messages import TRACK_JUNCTION_DTYPE, cloud_points
from labcl_ros.ros.node import LabclNode
from labcl_ros.tools.eval import main as eval_main
from labcl_ros.vehicle_frame import VehicleFrame
from labcl_ros.visualization import draw_detection

# Plays a bag into the live node over DDS (test/ros/drive_player.py).
_spec = importlib.util.spec_from_file_location(
    "labcl_test_drive_player", Path(__file__).resolve().parents[1] / "ros" / "drive_player.py")
drive_player = importlib.util.module_from_spec(_spec)
sys.modules[_spec.name] = drive_player  # its dataclasses look their module up
_spec.loader.exec_module(drive_player)

# PointField datatypes: UINT8 = 2, UINT32 = 6, FLOAT32 = 7.
EXPECTED_FIELDS = [("x", 0, 7), ("y", 4, 7), ("z", 8, 7), ("yaw", 12, 7), ("score", 16, 7), ("shape", 20, 2),
                   ("u", 24, 7), ("v", 28, 7)]
EXPECTED_SLOT_FIELDS = [("x", 0, 7), ("y", 4, 7), ("z", 8, 7), ("yaw", 12, 7), ("width", 16, 7), ("depth", 20, 7),
                        ("ax", 24, 7), ("ay", 28, 7), ("bx", 32, 7), ("by", 36, 7), ("kind", 40, 2),
                        ("score", 44, 7), ("junction_a", 48, 6), ("junction_b", 52, 6)]
NUMPY_TYPES = {2: "<u1", 6: "<u4", 7: "<f4"}
OUTPUT_TOPICS = ["/junctions", "/parking_slots", "/slot_poses", "/slots"]
OUTPUT_CLASSES = {"/junctions": PointCloud2, "/parking_slots": PointCloud2, "/slot_poses": PoseArray,
                  "/slots": MarkerArray}


@pytest.fixture(scope="module")
def low_threshold() -> DetectorConfig:
    """A random tiny model scores low everywhere: a low threshold gives it junctions and slots to check."""
    config = DetectorConfig()
    config.decode.score_threshold = 0.05
    return config


@pytest.fixture(scope="module")
def detector(tiny_checkpoint: Path, low_threshold: DetectorConfig) -> Detector:
    return Detector(tiny_checkpoint, low_threshold, "cpu")


def _read_back(path: Path) -> dict[str, list[tuple[int, object]]]:
    with AnyReader([path]) as reader:
        topics: dict[str, list[tuple[int, object]]] = {}
        for connection, log_time, raw in reader.messages():
            topics.setdefault(connection.topic, []).append((log_time, reader.deserialize(raw, connection.msgtype)))
    return topics


def _cloud_points(cloud, fields: list[tuple[str, int, int]] = EXPECTED_FIELDS, point_step: int = 32) -> np.ndarray:
    assert [(f.name, f.offset, f.datatype, f.count) for f in cloud.fields] == [f + (1,) for f in fields]
    assert (cloud.height, cloud.point_step, cloud.is_bigendian) == (1, point_step, False)
    dtype = np.dtype({"names": [f[0] for f in fields], "formats": [NUMPY_TYPES[f[2]] for f in fields],
                      "offsets": [f[1] for f in fields], "itemsize": point_step})
    return np.frombuffer(cloud.data.tobytes(), dtype=dtype, count=cloud.width)


@pytest.mark.parametrize("storage,compressed,out_storage", [
    ("mcap", False, "mcap"), ("mcap", True, "sqlite3"), ("sqlite3", False, "sqlite3"),
    ("sqlite3", True, "mcap"), ("ros1", False, "mcap"), ("ros1", True, "sqlite3"),
])
def test_round_trip_matches_detect(tmp_path: Path, bag_of, scene_folder: Path, detector: Detector,
                                   low_threshold: DetectorConfig, storage: str, compressed: bool,
                                   out_storage: str) -> None:
    source = bag_of(storage, compressed)
    options = ReplayOptions(source, tmp_path / "out", storage=out_storage, config=low_threshold,
                            frame_id="base_link", debug_image=True, batch_size=3, progress=False)
    summary = replay(options, detector)
    topics = _read_back(tmp_path / "out")
    assert sorted(topics) == sorted(["/debug_image", *OUTPUT_TOPICS, *TRACK_TOPICS])
    inputs = {name: messages for name, messages in _read_back(source).items() if name.startswith("/image")}
    (image_topic, image_messages), = inputs.items()
    assert summary.topic == image_topic and summary.frames == len(image_messages) == 4
    # JPEG bytes are stored as they are, so these are the bag's frames.
    images = [cv2.imread(str(path)) for path in sorted(scene_folder.glob("*.jpg"))]
    # The same batches as the replay (3 + 1): batched and single forward passes differ in the last bits.
    detections = detector.detect_batch(images[:3]) + detector.detect_batch(images[3:])
    total_junctions = total_slots = 0
    for k, (image, expected) in enumerate(zip(images, detections)):
        log_time, source_message = image_messages[k]
        for name in (*OUTPUT_TOPICS, "/debug_image"):
            assert topics[name][k][0] == log_time
        cloud, markers, debug = topics["/junctions"][k][1], topics["/slots"][k][1], topics["/debug_image"][k][1]
        parking, poses = topics["/parking_slots"][k][1], topics["/slot_poses"][k][1]
        for header in (cloud.header, debug.header, parking.header, poses.header, *(m.header for m in markers.markers)):
            assert (header.stamp.sec, header.stamp.nanosec) == (source_message.header.stamp.sec,
                                                                source_message.header.stamp.nanosec)
            assert header.frame_id == "base_link"
        points = _cloud_points(cloud)
        vehicle = VehicleFrame.from_detection(expected, low_threshold)
        (x, y), yaw = vehicle.xy.T, vehicle.yaw
        u, v, _ = expected.junction_pixels()
        np.testing.assert_allclose(points["x"], x, atol=1e-5)  # float32 of metres
        np.testing.assert_allclose(points["y"], y, atol=1e-5)
        np.testing.assert_allclose(points["yaw"], yaw, atol=1e-6)
        np.testing.assert_allclose(points["u"], u, atol=1e-3)
        np.testing.assert_allclose(points["v"], v, atol=1e-3)
        np.testing.assert_allclose(points["score"], expected.junctions.score, atol=1e-6)
        np.testing.assert_array_equal(points["shape"], expected.junctions.shape)
        assert np.all(points["z"] == 0)
        assert markers.markers[0].action == 3  # DELETEALL
        polygons = [m for m in markers.markers if m.ns == "slots"]
        assert len(polygons) == len(expected.slots)
        for marker, corners in zip(polygons, vehicle.corners):
            assert marker.type == 4  # LINE_STRIP, closed
            drawn = np.array([[p.x, p.y] for p in marker.points])
            np.testing.assert_allclose(drawn, np.vstack([corners, corners[:1]]), atol=1e-9)
        assert sum(m.ns == "junctions" for m in markers.markers) == len(expected.junctions)
        slots = _cloud_points(parking, EXPECTED_SLOT_FIELDS, 56)
        geometry = vehicle.slots
        np.testing.assert_allclose(np.stack([slots["x"], slots["y"]], axis=1), geometry.centre, atol=1e-5)
        np.testing.assert_allclose(np.stack([slots["ax"], slots["ay"], slots["bx"], slots["by"]], axis=1),
                                   np.hstack([geometry.a, geometry.b]), atol=1e-5)
        np.testing.assert_allclose(slots["yaw"], geometry.yaw, atol=1e-6)
        np.testing.assert_array_equal(slots["kind"], expected.slots.kind)
        np.testing.assert_array_equal(slots["junction_a"], expected.slots.a)
        np.testing.assert_array_equal(slots["junction_b"], expected.slots.b)
        np.testing.assert_allclose([(p.position.x, p.position.y) for p in poses.poses],
                                   geometry.centre.reshape(-1, 2), atol=1e-9)
        assert (debug.encoding, debug.height, debug.width) == ("bgr8", 600, 600)
        np.testing.assert_array_equal(debug.data.reshape(600, 600, 3), draw_detection(image, expected))
        total_junctions += len(expected.junctions)
        total_slots += len(expected.slots)
    assert total_junctions > 0 and total_slots > 0  # the comparisons above compared something
    assert (summary.junctions, summary.slots, summary.labelled) == (total_junctions, total_slots, 4)


@pytest.fixture(scope="module")
def drive_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A short synthetic drive with /odom (and /ground_truth/odom) beside its images."""
    return write_drive_bag(tmp_path_factory.mktemp("drive") / "drive", DriveConfig(frames=20, seed=3, turn="none")).path


def _live_node_outputs(recording, checkpoint: Path | None, threshold: float
                       ) -> dict[str, dict[tuple[int, int], object]]:
    """The messages the live `LabclNode` publishes over DDS for the recording's frames, by topic and
    input stamp: one frame at a time, each after the odometry logged before it (drive_player.py)."""
    context = Context()
    rclpy.init(context=context)
    overrides = {"model_path": str(checkpoint or ""), "device": "cpu", "qos_reliability": "reliable",
                 "decode.score_threshold": threshold}
    node = LabclNode(context=context, parameter_overrides=[Parameter(k, value=v) for k, v in overrides.items()])
    try:
        player = drive_player.DrivePlayer(context, node)
    except BaseException:
        node.destroy_node()
        rclpy.shutdown(context=context)
        raise
    try:
        for index, frame in enumerate(recording.frames):
            player.play(frame, recording.odometry_before(index))
    finally:
        player.close()
        rclpy.shutdown(context=context)
    return {f"/{topic}": messages for topic, messages in player.received.items()}


@pytest.mark.parametrize("source", ["scenes", "drive"])
def test_replay_writes_what_the_live_node_publishes(tmp_path: Path, bag_of, drive_bag: Path, tiny_checkpoint: Path,
                                                    low_threshold: DetectorConfig, source: str) -> None:
    """The same bag through the live node over DDS and through replay (one frame per batch, as
    the node runs them): equal messages, every field and every number, on every topic the node
    publishes, the tracks included. (Not equal bytes: CDR padding between fields is not zeroed.)
    scenes: four unrelated scenes, the tiny random model at a low threshold, no odometry (the
    images' motion, cuts between them). drive: the shipped model on a drive with its /odom, which
    the node receives before each frame exactly as replay hands it in (by log time): the live node
    is fed one frame at a time, each once it has taken in that odometry and answered the frame
    before, so both see one order and compute the same floats."""
    path, checkpoint, config = ((bag_of("mcap", False), tiny_checkpoint, low_threshold) if source == "scenes"
                                else (drive_bag, None, DetectorConfig()))
    recording = drive_player.read_recording(path)
    frames = recording.frames
    assert bool(recording.odometry) == (source == "drive")
    live = _live_node_outputs(recording, checkpoint, config.decode.score_threshold)
    replay(ReplayOptions(path, tmp_path / "out", config=config, odom_topic="/odom" if recording.odometry else None,
                         batch_size=1, progress=False), Detector(checkpoint, config, "cpu"))
    topics = (*OUTPUT_TOPICS, *TRACK_TOPICS)
    with AnyReader([tmp_path / "out"]) as reader:
        assert {c.topic: c.msgtype for c in reader.connections} == {t: OUTPUT_TYPES[t] for t in topics}
        replayed: dict[str, list] = {topic: [] for topic in topics}
        for connection, _, raw in reader.messages():
            message_type = OUTPUT_CLASSES[connection.topic.removeprefix("/tracks")]
            replayed[connection.topic].append(deserialize_message(bytes(raw), message_type))
    for topic in topics:
        assert len(replayed[topic]) == len(frames)
        for frame, message in zip(frames, replayed[topic]):
            assert message == live[topic][(frame.sec, frame.nanosec)], (topic, frame.index)
    assert sum(cloud.width for cloud in replayed["/parking_slots"]) > 0  # the comparison compared slots
    track_ids = [cloud_points(cloud, TRACK_JUNCTION_DTYPE)["track_id"] for cloud in replayed["/tracks/junctions"]]
    assert all(len(ids) for ids in track_ids)
    if source == "drive":  # tracks that lived through the drive, not new ones every frame
        lifetimes = Counter(np.concatenate(track_ids).tolist())
        assert sum(frames_seen >= 10 for frames_seen in lifetimes.values()) >= 4


def test_files_beside_the_bag(tmp_path: Path, bag_of, scene_folder: Path, detector: Detector,
                              low_threshold: DetectorConfig, capsys: pytest.CaptureFixture) -> None:
    options = ReplayOptions(bag_of("mcap", True), tmp_path / "out", config=low_threshold, progress=False, batch_size=4,
                            frames_dir=tmp_path / "frames", video=tmp_path / "video.mp4",
                            pred_dir=tmp_path / "pred", labels_dir=tmp_path / "gt")
    replay(options, detector)
    files = sorted(scene_folder.glob("*.jpg"))
    stems = [p.stem for p in files]
    for folder, suffix in (("frames", ".png"), ("pred", ".json"), ("gt", ".json")):
        assert sorted(p.name for p in (tmp_path / folder).iterdir()) == [s + suffix for s in stems]
    images = [cv2.imread(str(path)) for path in files]
    for path, image, expected in zip(files, images, detector.detect_batch(images)):
        np.testing.assert_array_equal(cv2.imread(str(tmp_path / "frames" / f"{path.stem}.png")),
                                      draw_detection(image, expected))
        written = json.loads((tmp_path / "pred" / f"{path.stem}.json").read_text())
        wanted = prediction_dict(expected.junctions, expected.slots, expected.image_size)
        assert written == json.loads(json.dumps(wanted))
        assert json.loads((tmp_path / "gt" / f"{path.stem}.json").read_text()) == json.loads(
            path.with_suffix(".json").read_text())
    video = cv2.VideoCapture(str(tmp_path / "video.mp4"))
    assert int(video.get(cv2.CAP_PROP_FRAME_COUNT)) == len(files)
    assert video.get(cv2.CAP_PROP_FPS) == pytest.approx(5.0)
    video.release()
    assert not list(tmp_path.glob(".*"))  # no staging left
    capsys.readouterr()
    assert eval_main(["--gt", str(tmp_path / "gt"), "--pred", str(tmp_path / "pred")]) == 0
    assert "4 images" in capsys.readouterr().out


def test_existing_outputs_are_refused_before_any_work(tmp_path: Path, bag_of, detector: Detector) -> None:
    source = bag_of("mcap", False)
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "keep").write_text("mine")
    with pytest.raises(BagError, match="out already exists; refusing to overwrite"):
        replay(ReplayOptions(source, tmp_path / "out", progress=False), detector)
    assert (tmp_path / "out" / "keep").read_text() == "mine"
    (tmp_path / "pred").mkdir()
    (tmp_path / "pred" / "x.json").write_text("{}")
    with pytest.raises(BagError, match="pred already exists and is not an empty folder"):
        replay(ReplayOptions(source, tmp_path / "new", pred_dir=tmp_path / "pred", progress=False), detector)
    (tmp_path / "video.mp4").write_text("")
    with pytest.raises(BagError, match="video.mp4 already exists"):
        replay(ReplayOptions(source, tmp_path / "new", video=tmp_path / "video.mp4", progress=False), detector)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out", "pred", "video.mp4"]


class _InterruptedDetector(Detector):
    """Ctrl-C arrives during the second batch."""

    calls = 0

    def detect_batch(self, images, config=None):
        self.calls += 1
        if self.calls == 2:
            raise KeyboardInterrupt
        return super().detect_batch(images, config)


def test_an_interrupted_run_leaves_no_half_bag(tmp_path: Path, bag_of, tiny_checkpoint: Path) -> None:
    detector = _InterruptedDetector(tiny_checkpoint, device="cpu")
    options = ReplayOptions(bag_of("sqlite3", False), tmp_path / "out", batch_size=2, progress=False,
                            video=tmp_path / "video.mp4")
    with pytest.raises(KeyboardInterrupt):
        replay(options, detector)
    assert detector.calls == 2
    assert list(tmp_path.iterdir()) == []


def test_input_broken_mid_way_keeps_the_frames_before(tmp_path: Path, bag_of, detector: Detector,
                                                      low_threshold: DetectorConfig) -> None:
    broken = tmp_path / "broken"
    shutil.copytree(bag_of("sqlite3", False), broken)
    database = next(broken.glob("*.db3"))
    with database.open("r+b") as stream:
        stream.seek(database.stat().st_size * 6 // 10)
        stream.write(b"\xff" * 300_000)
    summary = replay(ReplayOptions(broken, tmp_path / "out", config=low_threshold, progress=False), detector)
    assert summary.broken is not None and "the bag breaks after" in summary.broken
    assert 0 < summary.frames < 4
    assert f"the output holds the {summary.frames} frames before it" in summary.describe()
    topics = _read_back(tmp_path / "out")
    assert all(len(topics[name]) == summary.frames for name in OUTPUT_TOPICS)


def test_truncated_input_is_refused_without_output(tmp_path: Path, bag_of, detector: Detector) -> None:
    truncated = tmp_path / "truncated"
    shutil.copytree(bag_of("mcap", False), truncated)
    data = next(truncated.glob("*.mcap"))
    data.write_bytes(data.read_bytes()[: data.stat().st_size // 3])
    with pytest.raises(BagError, match="cannot open the bag, it is truncated"):
        replay(ReplayOptions(truncated, tmp_path / "out", progress=False), detector)
    assert not (tmp_path / "out").exists()
