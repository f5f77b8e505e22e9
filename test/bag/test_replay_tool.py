"""`labcl_replay` on the command line: the node's params file, summaries and one-line errors."""

from __future__ import annotations

import shutil
import signal
import subprocess
from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from labcl_ros.bag.writer import BagWriter
from labcl_ros.tools.replay import main

REPO_ROOT = Path(__file__).resolve().parents[2]
SUBPROCESS_TIMEOUT_S = 180.0  # importing torch on a busy machine; only for failing instead of hanging
PARAMS = """\
labcl_node:
  ros__parameters:
    frame_id: odom
    publish_debug_image: true
    decode:
      score_threshold: {threshold}
    tracking:
      enabled: {tracking}
"""


def _junction_counts(path: Path) -> tuple[list[int], set[str], set[str]]:
    with AnyReader([path]) as reader:
        counts, frames = [], set()
        for connection, _, raw in reader.messages():
            message = reader.deserialize(raw, connection.msgtype)
            headers = [m.header for m in message.markers] if connection.topic.endswith("/slots") else [message.header]
            frames.update(header.frame_id for header in headers)
            if connection.topic == "/junctions":
                counts.append(int(message.width))
        return counts, frames, set(reader.topics)


def test_params_file_sets_thresholds_frame_and_debug_image(tmp_path: Path, bag_of, tiny_checkpoint: Path,
                                                           capsys: pytest.CaptureFixture) -> None:
    counts = {}
    tracks = {"/tracks/junctions", "/tracks/parking_slots", "/tracks/slot_poses", "/tracks/slots"}
    for threshold, tracking in ((0.05, "true"), (0.999, "false")):
        params = tmp_path / f"params_{threshold}.yaml"
        params.write_text(PARAMS.format(threshold=threshold, tracking=tracking))
        out = tmp_path / f"out_{threshold}"
        assert main([str(bag_of("mcap", False)), "--out", str(out), "--params", str(params), "--model",
                     str(tiny_checkpoint), "--no-progress", "--batch-size", "3"]) == 0
        assert "4 frames from /image" in capsys.readouterr().out
        counts[threshold], frames, topics = _junction_counts(out)
        assert frames == {"odom"}
        raw = {"/junctions", "/parking_slots", "/slot_poses", "/slots", "/debug_image"}
        assert topics == (raw | tracks if tracking == "true" else raw)
    assert sum(counts[0.05]) > 0 and sum(counts[0.999]) == 0
    assert np.all(np.array(counts[0.05]) >= np.array(counts[0.999]))


def _fails(argv: list[str], message: str, capsys: pytest.CaptureFixture) -> None:
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert err.count("\n") == 1, err  # one line


def test_errors_are_one_line(tmp_path: Path, bag_of, tiny_checkpoint: Path, capsys: pytest.CaptureFixture) -> None:
    model = ["--model", str(tiny_checkpoint), "--no-progress"]
    source = str(bag_of("sqlite3", True))
    _fails([str(tmp_path / "missing"), "--out", str(tmp_path / "o"), *model], "no such bag", capsys)
    _fails([source, "--out", str(tmp_path / "o"), "--topic", "/camera", *model],
           "topic '/camera' is not in the bag", capsys)
    _fails([source, "--out", str(tmp_path / "o"), "--topic", "/labels", *model],
           "'/labels' has type std_msgs/msg/String", capsys)
    _fails([source, "--out", str(tmp_path / "o"), "--model", str(tmp_path / "none.pt")],
           "checkpoint file not found", capsys)
    bad_params = tmp_path / "bad.yaml"
    bad_params.write_text("labcl_node:\n  ros__parameters:\n    decode:\n      score_treshold: 0.3\n")
    _fails([source, "--out", str(tmp_path / "o"), "--params", str(bad_params), *model],
           "unknown parameter 'decode.score_treshold'", capsys)
    (tmp_path / "taken").mkdir()
    _fails([source, "--out", str(tmp_path / "taken"), *model], "refusing to overwrite", capsys)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.yaml", "taken"]
    with pytest.raises(SystemExit) as usage:
        main(["--out", str(tmp_path / "o")])
    assert usage.value.code == 2


def test_no_decodable_frame_is_an_error(tmp_path: Path, tiny_checkpoint: Path,
                                        capsys: pytest.CaptureFixture) -> None:
    with BagWriter(tmp_path / "mono16", "mcap") as bag:
        types = bag.typestore.types
        bag.add_topic("/image", "sensor_msgs/msg/Image")
        for k in range(2):
            header = types["std_msgs/msg/Header"](stamp=types["builtin_interfaces/msg/Time"](sec=k, nanosec=0),
                                                  frame_id="cam")
            message = types["sensor_msgs/msg/Image"](header=header, height=4, width=4, encoding="mono16",
                                                     is_bigendian=0, step=8, data=np.zeros(32, np.uint8))
            bag.write("/image", k + 1, bag.serialize(message, "sensor_msgs/msg/Image"))
    assert main([str(tmp_path / "mono16"), "--out", str(tmp_path / "out"), "--model", str(tiny_checkpoint),
                 "--no-progress"]) == 1
    captured = capsys.readouterr()
    assert "skipped 2 undecodable frames (first: frame 0: unsupported encoding 'mono16'" in captured.out
    assert "no frame of /image could be decoded" in captured.err


def test_broken_input_keeps_the_frames_and_says_so(tmp_path: Path, bag_of, tiny_checkpoint: Path,
                                                   capsys: pytest.CaptureFixture) -> None:
    broken = tmp_path / "broken"
    shutil.copytree(bag_of("sqlite3", False), broken)
    database = next(broken.glob("*.db3"))
    with database.open("r+b") as stream:
        stream.seek(database.stat().st_size * 6 // 10)
        stream.write(b"\xff" * 300_000)
    assert main([str(broken), "--out", str(tmp_path / "out"), "--model", str(tiny_checkpoint), "--no-progress"]) == 1
    out = capsys.readouterr().out
    assert "the input ended early" in out and "the output holds the" in out
    counts, _, _ = _junction_counts(tmp_path / "out")
    assert 0 < len(counts) < 4


@pytest.fixture(scope="module")
def five_batch_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Five batches (of replay's default 8) of small frames."""
    source = tmp_path_factory.mktemp("five_batches") / "five_batches"
    with BagWriter(source, "mcap") as bag:
        types = bag.typestore.types
        bag.add_topic("/image", "sensor_msgs/msg/Image")
        pixels = np.zeros(48 * 48 * 3, np.uint8)
        for k in range(5 * 8):
            header = types["std_msgs/msg/Header"](stamp=types["builtin_interfaces/msg/Time"](sec=k, nanosec=0),
                                                  frame_id="cam")
            message = types["sensor_msgs/msg/Image"](header=header, height=48, width=48, encoding="bgr8",
                                                     is_bigendian=0, step=144, data=pixels)
            bag.write("/image", (k + 1) * 1_000_000, bag.serialize(message, "sensor_msgs/msg/Image"))
    return source


@pytest.mark.parametrize("signum,code", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_a_signal_leaves_no_half_bag(tmp_path: Path, five_batch_bag: Path, tiny_checkpoint: Path, forward_gate,
                                     signum: int, code: int) -> None:
    """The signal lands while the third batch is inside the model (held there by the test), two
    written: that batch finishes, replay stops before the next and leaves nothing behind."""
    gate = forward_gate("replay")
    gate.allow(2)
    out = tmp_path / "out"
    process = subprocess.Popen(gate.command(["-m", "labcl_ros.tools.replay", str(five_batch_bag), "--out", str(out),
                                             "--model", str(tiny_checkpoint), "--no-progress"]),
                               stderr=subprocess.PIPE, text=True, cwd=REPO_ROOT)
    try:
        assert gate.wait_entered(3, SUBPROCESS_TIMEOUT_S) and process.poll() is None, process.poll()
        assert list(tmp_path.glob(".out.partial-*")), "the replay writes into a staging folder"
        process.send_signal(signum)
        gate.release()
        _, err = process.communicate(timeout=SUBPROCESS_TIMEOUT_S)
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
    assert process.returncode == code, err
    assert f"{signal.Signals(signum).name} after 24 frames: interrupted; no output bag was written" in err, err
    assert list(tmp_path.iterdir()) == []
