"""labcl_ros.bag.make_bag: image folders into bags, read back with rosbags' own reader."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from labcl_ros.bag.make_bag import make_bag
from labcl_ros.bag.reader import BagError
from labcl_ros.tools.replay import main as replay_main


def _messages(path: Path) -> tuple[bool, dict[str, list[tuple[int, object]]]]:
    with AnyReader([path]) as reader:
        topics: dict[str, list[tuple[int, object]]] = {}
        for connection, log_time, raw in reader.messages():
            topics.setdefault(connection.topic, []).append((log_time, reader.deserialize(raw, connection.msgtype)))
        return reader.is2, topics


@pytest.mark.parametrize("storage", ["mcap", "sqlite3", "ros1"])
def test_raw_images_labels_and_stamps(bag_of, bag_timing, scene_folder: Path, storage: str) -> None:
    start_ns, rate_hz = bag_timing
    is2, topics = _messages(bag_of(storage, False))
    assert is2 == (storage != "ros1")
    files = sorted(scene_folder.glob("*.jpg"))
    images, labels = topics["/image"], topics["/labels"]
    assert len(images) == len(labels) == len(files)
    period = round(1e9 / rate_hz)
    for k, (path, (log_time, image), (label_time, label)) in enumerate(zip(files, images, labels)):
        assert log_time == label_time == start_ns + k * period
        assert image.header.stamp.sec * 1_000_000_000 + image.header.stamp.nanosec == log_time
        assert image.header.frame_id == "avm"
        assert (image.encoding, image.step) == ("bgr8", image.width * 3)
        pixels = image.data.reshape(image.height, image.width, 3)
        np.testing.assert_array_equal(pixels, cv2.imread(str(path)))
        data = json.loads(label.data)
        assert data["stem"] == path.stem
        assert data["stamp"] == [image.header.stamp.sec, image.header.stamp.nanosec]
        assert data["label"] == json.loads(path.with_suffix(".json").read_text())
    if storage == "ros1":
        assert [image.header.seq for _, image in images] == list(range(len(files)))


def test_compressed_keeps_the_jpeg_bytes(bag_of, scene_folder: Path) -> None:
    _, topics = _messages(bag_of("mcap", True))
    files = sorted(scene_folder.glob("*.jpg"))
    assert "/image" not in topics
    for path, (_, message) in zip(files, topics["/image/compressed"]):
        assert message.format == "bgr8; jpeg compressed bgr8"
        assert message.data.tobytes() == path.read_bytes()


def test_unlabelled_and_png_images(tmp_path: Path, scene_folder: Path) -> None:
    folder = tmp_path / "images"
    folder.mkdir()
    image = cv2.imread(str(sorted(scene_folder.glob("*.jpg"))[0]))
    cv2.imwrite(str(folder / "b.png"), image)
    cv2.imwrite(str(folder / "a.bmp"), image)
    (folder / "notes.txt").write_text("not an image")
    summary = make_bag(folder, tmp_path / "bag", "sqlite3", compressed=True, start_ns=0)
    assert (summary.frames, summary.labelled, summary.topic) == (2, 0, "/image/compressed")
    _, topics = _messages(tmp_path / "bag")
    (_, bmp), (_, png) = topics["/image/compressed"]
    assert bmp.format == png.format == "bgr8; png compressed bgr8"  # BMP is re-encoded losslessly
    assert png.data.tobytes() == (folder / "b.png").read_bytes()
    np.testing.assert_array_equal(cv2.imdecode(bmp.data, cv2.IMREAD_COLOR), image)
    assert [json.loads(m.data)["stem"] for _, m in topics["/labels"]] == ["a", "b"]
    assert all(json.loads(m.data)["label"] is None for _, m in topics["/labels"])


def test_refusals_leave_nothing_behind(tmp_path: Path, scene_folder: Path) -> None:
    with pytest.raises(BagError, match="no images"):
        make_bag(tmp_path, tmp_path / "empty_bag")
    with pytest.raises(BagError, match="not a folder"):
        make_bag(tmp_path / "missing", tmp_path / "bag")
    existing = tmp_path / "existing"
    existing.mkdir()
    with pytest.raises(BagError, match="refusing to overwrite"):
        make_bag(scene_folder, existing)
    broken = tmp_path / "broken"
    shutil.copytree(scene_folder, broken)
    sorted(broken.glob("*.json"))[-1].write_text('{"marks": [[1, 2, 3]]}')
    with pytest.raises(BagError, match="bad label"):
        make_bag(broken, tmp_path / "bag")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["broken", "existing"]


def test_command_line(tmp_path: Path, scene_folder: Path, capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "cli.bag"
    assert replay_main(["--make-bag", str(scene_folder), "--out", str(out), "--ros1", "--rate", "2"]) == 0
    assert "4 images (4 with labels)" in capsys.readouterr().out
    is2, topics = _messages(out)
    assert not is2
    times = [t for t, _ in topics["/image"]]
    assert np.diff(times).tolist() == [500_000_000] * 3
    assert replay_main(["--make-bag", str(scene_folder), "--out", str(tmp_path / "x"), "--ros1"]) == 1
    assert "must end in .bag" in capsys.readouterr().err
    assert replay_main(["--make-bag", str(scene_folder), "--out", str(out)]) == 1
    assert "refusing to overwrite" in capsys.readouterr().err
