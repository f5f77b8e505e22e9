"""`labcl_replay IN --out OUT` against broken input: truncated and corrupted sqlite3 and mcap bags,
no image topic, an unknown message type, a wrong path, an existing output, a bad params file and
an interrupted run. Each gives one clear error and no traceback; frames computed before a break
are kept; nothing that exists is overwritten; no half bag is left behind."""

from __future__ import annotations

import hashlib
import os
import re
import shutil
import signal
import subprocess
from pathlib import Path

import cv2
import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from labcl_ros.bag.make_bag import make_bag
from labcl_ros.tools.replay import main as replay_main

FRAMES = 30
REPO_ROOT = Path(__file__).resolve().parents[2]
SUBPROCESS_TIMEOUT_S = 180.0  # importing torch on a busy machine; only for failing instead of hanging


@pytest.fixture(scope="module")
def image_folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("images")
    rng = np.random.default_rng(0)
    for index in range(FRAMES):
        cv2.imwrite(str(folder / f"frame_{index:03d}.png"), rng.integers(0, 255, (96, 96, 3), dtype=np.uint8))
    return folder


@pytest.fixture(scope="module")
def bags(image_folder: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A good raw-image bag of FRAMES frames per storage, with fixed stamps (so fixed bytes)."""
    root = tmp_path_factory.mktemp("bags")
    names = {"mcap": "mcap", "sqlite3": "sqlite3", "ros1": "ros1.bag"}
    return {storage: make_bag(image_folder, root / name, storage, 10.0, start_ns=1_000_000_000).path
            for storage, name in names.items()}


def _replay(capsys: pytest.CaptureFixture, in_bag: Path, out: Path, checkpoint: Path, *extra: str) -> tuple[int, str]:
    """Exit code and everything printed (errors on stderr; the summary, with why an input ended
    early, on stdout)."""
    code = replay_main([str(in_bag), "--out", str(out), "--model", str(checkpoint), "--no-progress", *extra])
    captured = capsys.readouterr()
    return code, captured.err + captured.out


def _error_lines(stderr: str) -> list[str]:
    return [line for line in stderr.splitlines() if "error" in line.lower()]


def _frames_in(bag: Path, topic: str = "/junctions") -> int:
    with AnyReader([bag]) as reader:
        return sum(1 for c in reader.connections if c.topic == topic for _ in reader.messages(connections=[c]))


def _tree_digest(path: Path) -> str:
    digest = hashlib.sha256()
    if path.is_symlink():
        digest.update(os.readlink(path).encode())
    elif path.is_file():
        digest.update(path.read_bytes())
    elif path.is_dir():
        for item in sorted(path.rglob("*")):
            digest.update(str(item.relative_to(path)).encode())
            if item.is_file():
                digest.update(item.read_bytes())
    return digest.hexdigest()


def _no_leftovers(folder: Path) -> bool:
    return not [p for p in folder.iterdir() if ".partial" in p.name or p.name.endswith(".tmp")]


def _data_file(bag: Path) -> Path:
    """The file holding the messages: a ROS 1 bag itself, or the .mcap / .db3 of a ROS 2 bag folder."""
    return bag if bag.is_file() else next(p for p in bag.iterdir() if p.suffix in (".mcap", ".db3"))


def _copy(bag: Path, to: Path) -> Path:
    if bag.is_file():
        to = to.with_suffix(bag.suffix)
        shutil.copy(bag, to)
    else:
        shutil.copytree(bag, to)
    return to


def test_a_good_bag_replays(bags: dict[str, Path], tiny_checkpoint: Path, tmp_path: Path,
                            capsys: pytest.CaptureFixture) -> None:
    # The reference for the broken variants below.
    code, err = _replay(capsys, bags["mcap"], tmp_path / "out", tiny_checkpoint)
    assert code == 0, err
    assert _frames_in(tmp_path / "out") == FRAMES


def test_a_wrong_path_is_one_clear_error(tiny_checkpoint: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    code, err = _replay(capsys, tmp_path / "no_such_bag", tmp_path / "out", tiny_checkpoint)
    assert code == 1
    assert _error_lines(err) == [f"labcl_replay: error: {tmp_path / 'no_such_bag'}: no such bag"], err
    assert not (tmp_path / "out").exists() and _no_leftovers(tmp_path)


@pytest.mark.parametrize("kind", ["bag", "file", "empty_folder", "dangling_symlink"])
def test_an_existing_output_is_never_overwritten(bags: dict[str, Path], tiny_checkpoint: Path, tmp_path: Path,
                                                 capsys: pytest.CaptureFixture, kind: str) -> None:
    out = tmp_path / "out"
    if kind == "bag":
        shutil.copytree(bags["sqlite3"], out)
    elif kind == "file":
        out.write_bytes(b"a night of recorded results")
    elif kind == "empty_folder":
        out.mkdir()
    else:
        out.symlink_to(tmp_path / "elsewhere")
    before = _tree_digest(out)
    code, err = _replay(capsys, bags["mcap"], out, tiny_checkpoint)
    assert code == 1
    assert len(_error_lines(err)) == 1 and "already exists; refusing to overwrite" in err, err
    assert _tree_digest(out) == before
    assert _no_leftovers(tmp_path)


@pytest.mark.parametrize("option", ["--pred-dir", "--frames-dir", "--labels-dir", "--video"])
def test_existing_side_outputs_are_never_overwritten(bags: dict[str, Path], tiny_checkpoint: Path, tmp_path: Path,
                                                     capsys: pytest.CaptureFixture, option: str) -> None:
    side = tmp_path / "side"
    if option == "--video":
        side.write_bytes(b"yesterday's video")
    else:
        side.mkdir()
        (side / "frame_000.json").write_text('{"marks": [], "slots": []}')
    before = _tree_digest(side)
    code, err = _replay(capsys, bags["mcap"], tmp_path / "out", tiny_checkpoint, option, str(side))
    assert code == 1 and "refusing to overwrite" in err, err
    assert _tree_digest(side) == before
    assert not (tmp_path / "out").exists()


def _custom_bag(path: Path, topics: dict[str, str], storage: StoragePlugin = StoragePlugin.MCAP) -> Path:
    """A bag with the given topics (name -> type), one message each; secret_msgs/msg/Payload is a
    type no ROS distribution knows."""
    store = get_typestore(Stores.ROS2_JAZZY)
    store.register(get_types_from_msg("string secret\nuint8[] blob\n", "secret_msgs/msg/Payload"))
    with Writer(path, version=9, storage_plugin=storage) as writer:
        for index, (topic, msgtype) in enumerate(topics.items()):
            connection = writer.add_connection(topic, msgtype, typestore=store)
            cls = store.types[msgtype]
            if msgtype == "std_msgs/msg/String":
                message = cls(data="hello")
            else:
                message = cls(secret="x", blob=np.zeros(4, np.uint8))
            writer.write(connection, 1_000 + index, store.serialize_cdr(message, msgtype))
    return path


def test_undecodable_frames_are_skipped_and_reported(tiny_checkpoint: Path, tmp_path: Path,
                                                      capsys: pytest.CaptureFixture) -> None:
    """A CompressedImage bag with garbage, a truncated JPEG header and a 20000 x 20000 header among
    good frames: the good ones replay, the others are counted in the summary."""
    store = get_typestore(Stores.ROS2_JAZZY)
    cls, msgtype = store.types["sensor_msgs/msg/CompressedImage"], "sensor_msgs/msg/CompressedImage"
    good = cv2.imencode(".jpg", np.full((64, 64, 3), 128, np.uint8))[1].tobytes()
    bomb = bytearray(good)
    sof = bomb.find(b"\xff\xc0")
    bomb[sof + 5:sof + 9] = (20000).to_bytes(2, "big") * 2
    payloads = [good, b"garbage", good, good[:20], good, bytes(bomb), good]
    bag = tmp_path / "mixed"
    with Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        connection = writer.add_connection("/image/compressed", msgtype, typestore=store)
        for index, data in enumerate(payloads):
            stamp = store.types["builtin_interfaces/msg/Time"](sec=1, nanosec=index)
            header = store.types["std_msgs/msg/Header"](stamp=stamp, frame_id="avm")
            message = cls(header=header, format="jpeg", data=np.frombuffer(data, np.uint8))
            writer.write(connection, 1_000 + index, store.serialize_cdr(message, msgtype))
    code, out = _replay(capsys, bag, tmp_path / "out", tiny_checkpoint)
    assert code == 0, out
    assert _frames_in(tmp_path / "out") == 4
    assert "skipped 3 undecodable frames" in out, out


@pytest.mark.parametrize("storage", [StoragePlugin.MCAP, StoragePlugin.SQLITE3], ids=["mcap", "sqlite3"])
def test_a_bag_without_an_image_topic(tiny_checkpoint: Path, tmp_path: Path, capsys: pytest.CaptureFixture,
                                      storage: StoragePlugin) -> None:
    bag = _custom_bag(tmp_path / "chatter", {"/chatter": "std_msgs/msg/String"}, storage)
    code, err = _replay(capsys, bag, tmp_path / "out", tiny_checkpoint)
    assert code == 1
    assert len(_error_lines(err)) == 1 and "no sensor_msgs/Image or sensor_msgs/CompressedImage topic" in err, err
    assert "/chatter (std_msgs/msg/String)" in err
    assert not (tmp_path / "out").exists() and _no_leftovers(tmp_path)


def test_an_unknown_message_type(tiny_checkpoint: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    bag = _custom_bag(tmp_path / "secret", {"/secret": "secret_msgs/msg/Payload"})
    code, err = _replay(capsys, bag, tmp_path / "out", tiny_checkpoint)
    assert code == 1 and "/secret (secret_msgs/msg/Payload)" in err, err
    code, err = _replay(capsys, bag, tmp_path / "out", tiny_checkpoint, "--topic", "/secret")
    assert code == 1
    assert len(_error_lines(err)) == 1 and "has type secret_msgs/msg/Payload; supported" in err, err
    code, err = _replay(capsys, bag, tmp_path / "out", tiny_checkpoint, "--topic", "/camera/image")
    assert code == 1 and "topic '/camera/image' is not in the bag" in err, err
    assert not (tmp_path / "out").exists() and _no_leftovers(tmp_path)


@pytest.mark.parametrize("storage", ["mcap", "sqlite3", "ros1"])
@pytest.mark.parametrize("fraction", [0.0, 0.3, 0.9, 0.999])
def test_a_truncated_bag(bags: dict[str, Path], tiny_checkpoint: Path, tmp_path: Path, capsys: pytest.CaptureFixture,
                         storage: str, fraction: float) -> None:
    bag = _copy(bags[storage], tmp_path / "truncated")
    data_file = _data_file(bag)
    data = data_file.read_bytes()
    data_file.write_bytes(data[: int(len(data) * fraction)])
    code, err = _replay(capsys, bag, tmp_path / "out", tiny_checkpoint)
    assert code == 1, err
    assert len(_error_lines(err)) == 1 and str(bag) in err and "truncated" in err and "corrupt" in err, err
    if (tmp_path / "out").exists():  # frames read before the break are kept, in a complete bag
        assert 0 < _frames_in(tmp_path / "out") < FRAMES
    assert _no_leftovers(tmp_path)


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_corruption_anywhere_gives_a_clear_error_or_every_frame(bags: dict[str, Path], tiny_checkpoint: Path,
                                                                tmp_path: Path, capsys: pytest.CaptureFixture,
                                                                storage: str) -> None:
    """A 4 KB block of zeros at 12 places in the file: replay either succeeds with every frame the
    bag's index lists, or exits 1 with one error naming the bag and keeps what it had computed."""
    data = _data_file(bags[storage]).read_bytes()
    outcomes = []
    for step in range(12):
        bag = tmp_path / f"corrupt_{step}"
        shutil.copytree(bags[storage], bag)
        damaged = bytearray(data)
        at = len(damaged) * step // 12
        damaged[at:at + 4096] = bytes(min(4096, len(damaged) - at))
        _data_file(bag).write_bytes(bytes(damaged))
        out = tmp_path / f"out_{step}"
        code, err = _replay(capsys, bag, out, tiny_checkpoint)
        assert code in (0, 1) and "Traceback" not in err, (step, err)
        skipped = re.search(r"skipped (\d+) undecodable", err)
        skipped = int(skipped.group(1)) if skipped else 0
        if code == 0:
            assert _frames_in(out) + skipped == FRAMES, (step, err)
            outcomes.append(f"complete, {skipped} skipped" if skipped else "complete")
        else:
            assert str(bag) in err and "corrupt" in err, (step, err)
            kept = _frames_in(out) if out.exists() else 0
            assert kept + skipped < FRAMES, (step, err)
            if kept:  # a complete bag of the frames before the break, and the summary says so
                assert f"the output holds the {kept} frames before it" in err, (step, err)
            outcomes.append(f"kept {kept}" if kept else "refused")
        assert _no_leftovers(tmp_path), step
    print(storage, outcomes)
    assert "complete" in outcomes  # damage inside pixel data alone still replays


@pytest.mark.parametrize("lost_from", [0, 3, 20])
def test_a_bag_that_silently_loses_frames_is_not_a_success(bags: dict[str, Path], tiny_checkpoint: Path,
                                                           tmp_path: Path, capsys: pytest.CaptureFixture,
                                                           lost_from: int) -> None:
    """Zeros over the mcap record of frame `lost_from`: the summary at the end of the file still
    lists every frame, but rosbags stops parsing the chunk there and yields the frames before it
    without an error. A replay reporting success would have lost the rest of the drive."""
    bag = tmp_path / "zeroed"
    shutil.copytree(bags["mcap"], bag)
    data = bytearray(_data_file(bag).read_bytes())
    if lost_from == 0:
        at = 8 + 1 + 8 + int.from_bytes(data[9:17], "little")  # the first record after the header
    else:  # the message record (opcode, length, channel, sequence) before the frame's log time
        at = data.find((1_000_000_000 + lost_from * 100_000_000).to_bytes(8, "little")) - 15
        assert data[at] == 0x05
    data[at:at + 4096] = bytes(4096)
    _data_file(bag).write_bytes(bytes(data))
    code, out = _replay(capsys, bag, tmp_path / "out", tiny_checkpoint)
    assert code == 1, out
    assert str(bag) in out and f"after {lost_from} of {FRAMES} frames" in out, out
    if lost_from:
        assert _frames_in(tmp_path / "out") == lost_from  # what was computed is kept
    assert _no_leftovers(tmp_path)


@pytest.mark.parametrize("text, expected", [
    ("labcl_node:\n  ros__parameters:\n    decode: {score_threshold: 0.5\n", "malformed YAML"),
    ("labcl_node:\n  ros__parameters:\n    decode:\n      scor_threshold: 0.5\n", "decode.scor_threshold"),
    ("labcl_node:\n  ros__parameters:\n    decode:\n      score_threshold: high\n", "decode.score_threshold"),
    ("labcl_node:\n  ros__parameters:\n    decode:\n      score_threshold: 7.0\n", "decode.score_threshold"),
    ("other_node:\n  ros__parameters: {}\n", "no 'labcl_node:'"),
])
def test_a_bad_params_file_names_the_file_and_key(bags: dict[str, Path], tiny_checkpoint: Path, tmp_path: Path,
                                                  capsys: pytest.CaptureFixture, text: str, expected: str) -> None:
    params = tmp_path / "labcl.yaml"
    params.write_text(text)
    code, err = _replay(capsys, bags["mcap"], tmp_path / "out", tiny_checkpoint, "--params", str(params))
    assert code == 1
    assert len(_error_lines(err)) == 1 and str(params) in err and expected in err, err
    assert not (tmp_path / "out").exists()


def test_an_interrupted_replay_leaves_no_half_bag(bags: dict[str, Path], tiny_checkpoint: Path, forward_gate,
                                                  tmp_path: Path) -> None:
    """SIGINT while frame 4 is inside the model (held there by the test), three frames already
    written: the frame finishes, replay stops before the next, exit 130, no output bag, no
    staging folder."""
    gate = forward_gate("replay")
    gate.allow(3)
    out = tmp_path / "out"
    command = gate.command(["-m", "labcl_ros.tools.replay", str(bags["mcap"]), "--out", str(out), "--model",
                            str(tiny_checkpoint), "--batch-size", "1", "--no-progress"])
    process = subprocess.Popen(command, cwd=REPO_ROOT, stderr=subprocess.PIPE, text=True)
    try:
        assert gate.wait_entered(4, SUBPROCESS_TIMEOUT_S) and process.poll() is None, process.poll()
        staging = [p for p in tmp_path.iterdir() if ".partial" in p.name]
        assert staging, "the replay writes into a staging folder"
        process.send_signal(signal.SIGINT)
        gate.release()
        err = process.communicate(timeout=SUBPROCESS_TIMEOUT_S)[1]
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
    assert process.returncode == 130, err
    assert "SIGINT after 4 frames: interrupted; no output bag was written" in err and "Traceback" not in err, err
    assert not out.exists() and _no_leftovers(tmp_path)


class _CreatesMarker:
    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (open, (str(self.marker), "w"))


def test_a_malicious_model_is_refused_before_any_output(bags: dict[str, Path], tiny_checkpoint: Path, tmp_path: Path,
                                                        capsys: pytest.CaptureFixture) -> None:
    import torch

    marker = tmp_path / "pwned"
    payload = torch.load(tiny_checkpoint, weights_only=True)
    payload["metadata"]["note"] = _CreatesMarker(marker)
    evil = tmp_path / "evil.pt"
    torch.save(payload, evil)
    code, out = _replay(capsys, bags["mcap"], tmp_path / "out", evil)
    assert code == 1
    errors = _error_lines(out)
    assert len(errors) == 1 and errors[0].startswith(f"labcl_replay: error: {evil}: refused, it holds pickled"), out
    assert not marker.exists() and not (tmp_path / "out").exists() and _no_leftovers(tmp_path)
