"""labcl_ros.bag.reader: frames, labels, topic choice and broken bags."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from labcl_ros.bag.reader import BagError, BagTruncatedError, ImageBag, frame_name
from labcl_ros.bag.writer import BagWriter
from labcl_ros.imaging import encode_raw


@pytest.mark.parametrize("storage", ["mcap", "sqlite3", "ros1"])
@pytest.mark.parametrize("compressed", [False, True])
def test_frames_with_labels(bag_of, bag_timing, scene_folder: Path, storage: str, compressed: bool) -> None:
    start_ns, rate_hz = bag_timing
    files = sorted(scene_folder.glob("*.jpg"))
    with ImageBag(bag_of(storage, compressed)) as bag:
        assert bag.topic == ("/image/compressed" if compressed else "/image")
        assert bag.frame_count == len(files) and bag.has_labels
        assert bag.rate_hz == pytest.approx(rate_hz)
        frames = list(bag.frames())
    assert [f.index for f in frames] == list(range(len(files)))
    for k, (path, frame) in enumerate(zip(files, frames)):
        assert frame.log_time == frame.stamp_ns == start_ns + k * round(1e9 / rate_hz)
        assert frame.stem == frame_name(frame) == path.stem
        assert frame.label is not None and len(frame.label["marks"]) > 0
        np.testing.assert_array_equal(frame.image, cv2.imread(str(path)))


def _write_images(path: Path, images: list[tuple[str, np.ndarray, int]], topic: str = "/cam/image",
                  extra_topic: tuple[str, str] | None = None) -> None:
    """A bag of raw images given as (encoding, BGR image, row padding), stamped 1 s apart."""
    with BagWriter(path, "mcap") as bag:
        types = bag.typestore.types
        bag.add_topic(topic, "sensor_msgs/msg/Image")
        if extra_topic:
            bag.add_topic(*extra_topic)
        for k, (encoding, image, padding) in enumerate(images):
            # Encodings the node cannot read are stored as bgr8 bytes under the foreign name.
            known = encoding in ("mono8", "bgr8", "rgb8", "bgra8", "rgba8") and image.size
            step, data = encode_raw(image, encoding, padding) if known else (image.shape[1] * 3, image.tobytes())
            header = types["std_msgs/msg/Header"](stamp=types["builtin_interfaces/msg/Time"](sec=k + 1, nanosec=5),
                                                  frame_id="cam")
            height, width = image.shape[:2]
            message = types["sensor_msgs/msg/Image"](header=header, height=height, width=width, encoding=encoding,
                                                     is_bigendian=0, step=step, data=np.frombuffer(data, np.uint8))
            bag.write(topic, (k + 1) * 1_000_000_000, bag.serialize(message, "sensor_msgs/msg/Image"))


def test_encodings_padding_and_undecodable_frames(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    image = rng.integers(0, 256, (6, 5, 3), dtype=np.uint8)
    _write_images(tmp_path / "bag", [("rgb8", image, 3), ("bayer_rggb16", image, 0), ("bgra8", image, 0),
                                     ("bgr8", np.zeros((0, 0, 3), np.uint8), 0)])
    with ImageBag(tmp_path / "bag") as bag:
        frames = list(bag.frames())
    assert [f.index for f in frames] == [0, 2]
    for frame in frames:
        np.testing.assert_array_equal(frame.image, image)
        assert frame.stem is None and frame.frame_id == "cam"
    assert frame_name(frames[1]) == "3_000000005"  # no labels topic: named by the header stamp
    assert [s.index for s in bag.skipped] == [1, 3]
    assert "unsupported encoding 'bayer_rggb16'" in bag.skipped[0].reason
    assert "zero size" in bag.skipped[1].reason


def test_a_message_that_does_not_deserialise_is_skipped(tmp_path: Path) -> None:
    image = np.full((4, 4, 3), 7, np.uint8)
    with BagWriter(tmp_path / "bag", "sqlite3") as bag:
        bag.add_topic("/image", "sensor_msgs/msg/Image")
        good = bag.typestore.types["sensor_msgs/msg/Image"](
            header=bag.typestore.types["std_msgs/msg/Header"](
                stamp=bag.typestore.types["builtin_interfaces/msg/Time"](sec=2, nanosec=0), frame_id="cam"),
            height=4, width=4, encoding="bgr8", is_bigendian=0, step=12, data=image.reshape(-1))
        bag.write("/image", 1, b"\x00\x01\x00\x00garbage")
        bag.write("/image", 2, bag.serialize(good, "sensor_msgs/msg/Image"))
    with ImageBag(tmp_path / "bag") as reader:
        frames = list(reader.frames())
    assert [f.index for f in frames] == [1] and frames[0].sec == 2
    assert [s.index for s in reader.skipped] == [0] and "Could not deserialize" in reader.skipped[0].reason


def test_topic_choice(tmp_path: Path) -> None:
    image = np.zeros((4, 4, 3), np.uint8)
    _write_images(tmp_path / "two", [("bgr8", image, 0)], extra_topic=("/other/image", "sensor_msgs/msg/Image"))
    with pytest.raises(BagError, match="several image topics .*choose one with --topic"):
        ImageBag(tmp_path / "two").open()
    with ImageBag(tmp_path / "two", topic="cam/image") as bag:  # the leading slash is optional
        assert bag.topic == "/cam/image" and len(list(bag.frames())) == 1
    with pytest.raises(BagError, match="topic '/nothing' is not in the bag .*/cam/image"):
        ImageBag(tmp_path / "two", topic="/nothing").open()
    _write_images(tmp_path / "text", [("bgr8", image, 0)], extra_topic=("/chatter", "std_msgs/msg/String"))
    with pytest.raises(BagError, match="'/chatter' has type std_msgs/msg/String; supported: sensor_msgs/msg/Image"):
        ImageBag(tmp_path / "text", topic="/chatter").open()
    with BagWriter(tmp_path / "none", "sqlite3") as bag:
        bag.add_topic("/chatter", "std_msgs/msg/String")
    with pytest.raises(BagError, match="no sensor_msgs/Image or sensor_msgs/CompressedImage topic"):
        ImageBag(tmp_path / "none").open()
    with BagWriter(tmp_path / "empty", "mcap") as bag:
        bag.add_topic("/image", "sensor_msgs/msg/Image")
    with pytest.raises(BagError, match="topic '/image' has no messages"):
        ImageBag(tmp_path / "empty").open()


@pytest.mark.parametrize("storage", ["mcap", "sqlite3", "ros1"])
def test_truncated_bag_is_one_clear_error(tmp_path: Path, bag_of, storage: str) -> None:
    source = bag_of(storage, False)
    copy = tmp_path / source.name
    if source.is_dir():
        shutil.copytree(source, copy)
        data = next(p for p in copy.iterdir() if p.suffix in (".mcap", ".db3"))
    else:
        shutil.copy(source, copy)
        data = copy
    os.truncate(data, data.stat().st_size // 2)
    with pytest.raises(BagError, match="cannot open the bag, it is truncated, corrupt or not a bag"):
        ImageBag(copy).open()
    with pytest.raises(BagError, match="no such bag"):
        ImageBag(tmp_path / "missing").open()


def test_corruption_mid_way_keeps_the_frames_before(tmp_path: Path, bag_of) -> None:
    copy = tmp_path / "bag"
    shutil.copytree(bag_of("sqlite3", False), copy)
    database = next(copy.glob("*.db3"))
    with database.open("r+b") as stream:  # wipe the pages of the last frames, keep the file's size
        stream.seek(database.stat().st_size * 6 // 10)
        stream.write(b"\xff" * 300_000)
    frames = []
    with ImageBag(copy) as bag, pytest.raises(BagTruncatedError) as caught:
        for frame in bag.frames():
            frames.append(frame)
    assert 0 < len(frames) == caught.value.frames_read < bag.frame_count
    assert f"breaks after {len(frames)} of 4 frames on /image" in str(caught.value)
