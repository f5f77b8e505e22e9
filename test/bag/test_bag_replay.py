"""labcl_ros.bag.replay: round trips through every input kind, read back with rosbags and checked
against `Detector.detect` on the same frames; refusals, interruption and broken inputs."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from labcl_ros.bag.reader import BagError
from labcl_ros.bag.replay import ReplayOptions, replay
from labcl_ros.config import DetectorConfig
from labcl_ros.data.labels import prediction_dict
from labcl_ros.detector import Detector, vehicle_junctions, vehicle_polygons
from labcl_ros.tools.eval import main as eval_main
from labcl_ros.visualization import draw_detection

# PointField datatypes: UINT8 = 2, FLOAT32 = 7.
EXPECTED_FIELDS = [("x", 0, 7), ("y", 4, 7), ("z", 8, 7), ("yaw", 12, 7), ("score", 16, 7), ("shape", 20, 2),
                   ("u", 24, 7), ("v", 28, 7)]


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


def _cloud_points(cloud) -> np.ndarray:
    assert [(f.name, f.offset, f.datatype, f.count) for f in cloud.fields] == [f + (1,) for f in EXPECTED_FIELDS]
    assert (cloud.height, cloud.point_step, cloud.is_bigendian) == (1, 32, False)
    dtype = np.dtype({"names": [f[0] for f in EXPECTED_FIELDS],
                      "formats": ["<u1" if f[2] == 2 else "<f4" for f in EXPECTED_FIELDS],
                      "offsets": [f[1] for f in EXPECTED_FIELDS], "itemsize": 32})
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
    assert sorted(topics) == ["/debug_image", "/junctions", "/slots"]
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
        for name in ("/junctions", "/slots", "/debug_image"):
            assert topics[name][k][0] == log_time
        cloud, markers, debug = topics["/junctions"][k][1], topics["/slots"][k][1], topics["/debug_image"][k][1]
        for header in (cloud.header, debug.header, *(m.header for m in markers.markers)):
            assert (header.stamp.sec, header.stamp.nanosec) == (source_message.header.stamp.sec,
                                                                source_message.header.stamp.nanosec)
            assert header.frame_id == "base_link"
        points = _cloud_points(cloud)
        x, y, yaw = vehicle_junctions(expected, low_threshold)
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
        for marker, corners in zip(polygons, vehicle_polygons(expected, low_threshold)):
            assert marker.type == 4  # LINE_STRIP, closed
            drawn = np.array([[p.x, p.y] for p in marker.points])
            np.testing.assert_allclose(drawn, np.vstack([corners, corners[:1]]), atol=1e-9)
        assert sum(m.ns == "junctions" for m in markers.markers) == len(expected.junctions)
        assert (debug.encoding, debug.height, debug.width) == ("bgr8", 600, 600)
        np.testing.assert_array_equal(debug.data.reshape(600, 600, 3), draw_detection(image, expected))
        total_junctions += len(expected.junctions)
        total_slots += len(expected.slots)
    assert total_junctions > 0 and total_slots > 0  # the comparisons above compared something
    assert (summary.junctions, summary.slots, summary.labelled) == (total_junctions, total_slots, 4)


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

    def detect_batch(self, images):
        self.calls += 1
        if self.calls == 2:
            raise KeyboardInterrupt
        return super().detect_batch(images)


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
    assert len(topics["/junctions"]) == len(topics["/slots"]) == summary.frames


def test_truncated_input_is_refused_without_output(tmp_path: Path, bag_of, detector: Detector) -> None:
    truncated = tmp_path / "truncated"
    shutil.copytree(bag_of("mcap", False), truncated)
    data = next(truncated.glob("*.mcap"))
    data.write_bytes(data.read_bytes()[: data.stat().st_size // 3])
    with pytest.raises(BagError, match="cannot open the bag, it is truncated"):
        replay(ReplayOptions(truncated, tmp_path / "out", progress=False), detector)
    assert not (tmp_path / "out").exists()
