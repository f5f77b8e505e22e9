"""labcl_ros.bag.writer: bags appear complete or not at all, and are never overwritten."""

from __future__ import annotations

from pathlib import Path

import pytest
from rosbags.highlevel import AnyReader

from labcl_ros.bag.reader import BagError
from labcl_ros.bag.writer import BagWriter


def _write_strings(bag: BagWriter, texts: list[str]) -> None:
    bag.add_topic("/chatter", "std_msgs/msg/String")
    for k, text in enumerate(texts):
        message = bag.typestore.types["std_msgs/msg/String"](data=text)
        bag.write("/chatter", 1000 + k, bag.serialize(message, "std_msgs/msg/String"))


@pytest.mark.parametrize("storage,name", [("mcap", "out"), ("sqlite3", "out"), ("ros1", "out.bag")])
def test_commit_moves_a_complete_bag_into_place(tmp_path: Path, storage: str, name: str) -> None:
    target = tmp_path / "sub" / name
    with BagWriter(target, storage) as bag:
        _write_strings(bag, ["a", "b"])
        assert not target.exists()  # nothing under the final name until the bag is complete
    assert sorted(p.name for p in target.parent.iterdir()) == [name]  # the staging folder is gone
    with AnyReader([target]) as reader:
        texts = [reader.deserialize(raw, c.msgtype).data for c, _, raw in reader.messages()]
        assert [t for _, t, _ in reader.messages()] == [1000, 1001]
    assert texts == ["a", "b"]
    assert bag.counts == {"/chatter": 2}


def test_an_exception_discards_the_bag(tmp_path: Path) -> None:
    with pytest.raises(KeyboardInterrupt), BagWriter(tmp_path / "out", "mcap") as bag:
        _write_strings(bag, ["a"])
        raise KeyboardInterrupt
    assert list(tmp_path.iterdir()) == []


def test_existing_targets_are_refused(tmp_path: Path) -> None:
    (tmp_path / "file").write_text("keep me")
    (tmp_path / "folder").mkdir()
    for name in ("file", "folder"):
        with pytest.raises(BagError, match="already exists; refusing to overwrite"):
            BagWriter(tmp_path / name, "mcap")
    assert (tmp_path / "file").read_text() == "keep me"
    with pytest.raises(BagError, match="unknown storage 'zip'"):
        BagWriter(tmp_path / "x", "zip")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file", "folder"]
