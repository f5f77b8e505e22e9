"""labcl_ros.bag.replay: round trips through every input kind, read back with rosbags and checked
against `Detector.detect` on the same frames; the same bytes as the live node publishes; refusals,
interruption and broken inputs."""

from __future__ import annotations

import json
import shutil
import time
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import pytest
import rclpy
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseArray
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile
from rclpy.serialization import deserialize_message
from rosbags.highlevel import AnyReader
from sensor_msgs.msg import Image, PointCloud2
from std_msgs.msg import Header
from visualization_msgs.msg import MarkerArray

from labcl_ros.bag.reader import BagError, ImageBag
from labcl_ros.bag.replay import OUTPUT_TYPES, TRACK_TOPICS, ReplayOptions, replay
from labcl_ros.config import DetectorConfig
from labcl_ros.data.labels import prediction_dict
from labcl_ros.detector import Detector
from labcl_ros.ros.messages import raw_image
from labcl_ros.ros.node import LabclNode
from labcl_ros.ros.spinning import BackgroundSpin
from labcl_ros.tools.eval import main as eval_main
from labcl_ros.vehicle_frame import VehicleFrame
from labcl_ros.visualization import draw_detection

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


def _live_node_outputs(frames: list, checkpoint: Path, threshold: float) -> dict[str, dict[tuple[int, int], object]]:
    """The messages the live `LabclNode` publishes over DDS for `frames`, one frame at a time, by
    topic and input stamp."""
    context = Context()
    rclpy.init(context=context)
    overrides = {"model_path": str(checkpoint), "device": "cpu", "qos_reliability": "reliable",
                 "decode.score_threshold": threshold}
    node = LabclNode(context=context, parameter_overrides=[Parameter(k, value=v) for k, v in overrides.items()])
    listener = rclpy.create_node("labcl_test_replay_listener", context=context)
    executor = SingleThreadedExecutor(context=context)
    received: dict[str, dict[tuple[int, int], object]] = {topic: {} for topic in OUTPUT_TOPICS}

    def store(topic: str) -> Callable[[object], None]:
        def on_message(message) -> None:
            header = message.markers[0].header if topic == "/slots" else message.header
            received[topic][(header.stamp.sec, header.stamp.nanosec)] = message

        return on_message

    def wait_for(condition: Callable[[], bool], what: str) -> None:
        deadline = time.monotonic() + 20.0
        while not condition():
            assert time.monotonic() < deadline, f"timed out waiting for {what}"
            time.sleep(0.01)

    spinner = BackgroundSpin(executor)
    try:
        for topic in OUTPUT_TOPICS:
            listener.create_subscription(OUTPUT_CLASSES[topic], topic, store(topic), QoSProfile(depth=10))
        camera = listener.create_publisher(Image, "image", QoSProfile(depth=10))
        executor.add_node(node)
        executor.add_node(listener)
        spinner.start()
        wait_for(lambda: camera.get_subscription_count() > 0, "the node to subscribe")
        wait_for(lambda: all(node.count_subscribers(topic) > 0 for topic in OUTPUT_TOPICS), "the listener")
        for frame in frames:
            stamp = (frame.sec, frame.nanosec)
            camera.publish(raw_image(frame.image, Header(stamp=Time(sec=frame.sec, nanosec=frame.nanosec))))
            wait_for(lambda stamp=stamp: all(stamp in received[topic] for topic in OUTPUT_TOPICS), f"frame {stamp}")
    finally:
        spinner.stop()
        node.destroy_node()
        listener.destroy_node()
        rclpy.shutdown(context=context)
    return received


def test_replay_writes_what_the_live_node_publishes(tmp_path: Path, bag_of, tiny_checkpoint: Path,
                                                    low_threshold: DetectorConfig) -> None:
    """The same frames through the live node over DDS and through replay (one frame per batch, as
    the node runs them): equal messages, every field and every number, on every topic the node
    publishes. (Not equal bytes: CDR padding between fields is not zeroed.)"""
    source = bag_of("mcap", False)
    with ImageBag(source) as bag:
        frames = list(bag.frames())
    live = _live_node_outputs(frames, tiny_checkpoint, low_threshold.decode.score_threshold)
    replay(ReplayOptions(source, tmp_path / "out", config=low_threshold, batch_size=1, progress=False),
           Detector(tiny_checkpoint, low_threshold, "cpu"))
    with AnyReader([tmp_path / "out"]) as reader:
        assert {c.topic: c.msgtype for c in reader.connections} == {
            t: OUTPUT_TYPES[t] for t in (*OUTPUT_TOPICS, *TRACK_TOPICS)}
        replayed: dict[str, list] = {topic: [] for topic in OUTPUT_TOPICS}
        for connection, _, raw in reader.messages(connections=[c for c in reader.connections
                                                               if c.topic in OUTPUT_TOPICS]):
            replayed[connection.topic].append(deserialize_message(bytes(raw), OUTPUT_CLASSES[connection.topic]))
    for topic in OUTPUT_TOPICS:
        assert len(replayed[topic]) == len(frames)
        for frame, message in zip(frames, replayed[topic]):
            assert message == live[topic][(frame.sec, frame.nanosec)], (topic, frame.index)
    assert sum(cloud.width for cloud in replayed["/parking_slots"]) > 0  # the comparison compared slots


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
