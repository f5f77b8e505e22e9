"""labcl_ros.tools.demo: a shortened demo against the real labcl_node process over DDS, and its
refusals (its scoring is test/harness/test_demo.py)."""

from __future__ import annotations

import dataclasses
import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from rosbags.highlevel import AnyReader

from labcl_ros.bag.replay import ReplayOptions, replay
from labcl_ros.model.checkpoint import save_checkpoint
from labcl_ros.model.network import LaBCLNet, ModelConfig
from labcl_ros.ros.parameters import load_params_file
from labcl_ros.tools.demo import main

REPO_ROOT = Path(__file__).resolve().parents[2]
FRAMES = 3


@pytest.fixture(scope="module")
def eager_checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tiny random network biased to see a junction in every cell, so the node has plenty to send."""
    torch.manual_seed(0)
    model = LaBCLNet(ModelConfig(backbone="light", input_size=128, output_stride=16, feature_channels=32,
                                 projector_hidden=64, projector_out=32, prototype_hidden=64)).eval()
    with torch.no_grad():
        model.cls_id.bias.copy_(torch.tensor([-3.0, 3.0]))
    return save_checkpoint(tmp_path_factory.mktemp("eager") / "eager.pt", model)


def _plain(value: object) -> object:
    """A rosbags message as plain Python values (CDR padding bytes may differ between serialisers)."""
    if dataclasses.is_dataclass(value):
        return {f.name: _plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, list):
        return [_plain(item) for item in value]
    return value


def _by_stamp(path: Path) -> dict[str, dict[int, object]]:
    """Messages per topic as plain values, keyed by their header stamp."""
    topics: dict[str, dict[int, object]] = {}
    with AnyReader([path]) as reader:
        for connection, _, raw in reader.messages():
            message = reader.deserialize(raw, connection.msgtype)
            header = message.markers[0].header if connection.topic.endswith("/slots") else message.header
            stamp = header.stamp.sec * 1_000_000_000 + header.stamp.nanosec
            topics.setdefault(connection.topic, {})[stamp] = _plain(message)
    return topics


def test_shortened_demo_against_the_node(tmp_path: Path, eager_checkpoint: Path) -> None:
    out = tmp_path / "demo"
    env = dict(os.environ, PYTHONPATH=str(REPO_ROOT))  # ROS_DOMAIN_ID: the session's own, from conftest
    result = subprocess.run([sys.executable, "-m", "labcl_ros.tools.demo", "--frames", str(FRAMES), "--rate", "4",
                             "--out", str(out), "--model", str(eager_checkpoint)],
                            capture_output=True, text=True, timeout=400, env=env, cwd=tmp_path)
    assert result.returncode == 0, result.stdout + result.stderr + (out / "node.log").read_text()
    lines = result.stdout.splitlines()
    frame_lines = [line for line in lines if re.match(r"frame +\d+/3", line)]
    assert len(frame_lines) == FRAMES
    answered = [line for line in frame_lines if "latency" in line]
    assert answered, result.stdout  # at 4 Hz the tiny model keeps up, but the node may drop under load
    assert "labcl_node stopped (exit code 0)" in result.stdout
    assert f"{FRAMES} frames played at 4 Hz, {len(answered)} answered" in result.stdout
    assert re.search(r"slots +\d+ of \d+ labelled found, \d+ predicted: precision", result.stdout)
    assert re.search(r"latency +publish -> slots received: median [\d.]+ ms, p95 [\d.]+ ms", result.stdout)
    # Reliable from the start, or (when the node came up before the player's publisher was seen)
    # best effort first and then resubscribed to follow the reliable player.
    node_log = (out / "node.log").read_text()
    assert ("subscribed to /image (Image, reliable)" in node_log
            or "image publishers on /image need reliable: resubscribing" in node_log), node_log

    # The node's recorded outputs are exactly what offline replay writes for the same frames.
    recorded = _by_stamp(out / "output_bag")
    assert len(recorded["/junctions"]) == len(recorded["/slots"]) == len(answered)
    settings = load_params_file(REPO_ROOT / "config" / "labcl.yaml")
    replay(ReplayOptions(out / "input_bag", tmp_path / "replayed", config=settings.detector,
                         frame_id=settings.frame_id, model=eager_checkpoint, batch_size=1, progress=False))
    replayed = _by_stamp(tmp_path / "replayed")
    assert set(recorded["/junctions"]) <= set(replayed["/junctions"])
    for topic in ("/junctions", "/slots"):
        for stamp, message in recorded[topic].items():
            assert message == replayed[topic][stamp], f"{topic} at {stamp} differs from replay"
    assert sum(int(line.split("junctions")[1].split()[0]) for line in answered) > 0
    stems = sorted(p.stem for p in (out / "scenes" / "training").glob("*.jpg"))
    pngs = sorted(p.stem for p in (out / "frames").glob("*.png"))
    assert len(pngs) == len(answered) and set(pngs) <= set(stems)

    # A rerun may replace the folder the demo made; a folder it did not make is refused.
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "thesis.tex").write_text("mine")
    assert main(["--out", str(foreign), "--model", str(eager_checkpoint)]) == 1
    assert (foreign / "thesis.tex").read_text() == "mine"


def test_a_node_that_cannot_start_is_one_clear_error(tmp_path: Path, eager_checkpoint: Path) -> None:
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(eager_checkpoint.read_bytes()[:1000])
    result = subprocess.run([sys.executable, "-m", "labcl_ros.tools.demo", "--frames", "1", "--out",
                             str(tmp_path / "demo"), "--model", str(corrupt)],
                            capture_output=True, text=True, timeout=300,
                            env=dict(os.environ, PYTHONPATH=str(REPO_ROOT)))
    assert result.returncode == 1
    assert "labcl_node exited with code 1" in result.stderr and "truncated or not a checkpoint" in result.stderr
    assert "Traceback" not in result.stderr
    assert not (tmp_path / "demo" / "output_bag").exists()


def test_sigterm_stops_the_node_too(tmp_path: Path, eager_checkpoint: Path) -> None:
    process = subprocess.Popen([sys.executable, "-m", "labcl_ros.tools.demo", "--frames", "8", "--rate", "2",
                                "--out", str(tmp_path / "demo"), "--model", str(eager_checkpoint)],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                               env=dict(os.environ, PYTHONPATH=str(REPO_ROOT)))
    node_pid = None
    for line in process.stdout:  # stop it while it plays
        node_pid = node_pid or next(iter(re.findall(r"started labcl_node \(pid (\d+)", line)), None)
        if line.startswith("frame"):
            break
    process.send_signal(signal.SIGTERM)
    _, err = process.communicate(timeout=60)
    assert process.returncode == 143, err
    assert "interrupted; the node was stopped" in err
    assert node_pid is not None
    with pytest.raises(ProcessLookupError):  # stopped and reaped by the demo
        os.kill(int(node_pid), 0)
    assert not (tmp_path / "demo" / "output_bag").exists()  # an unfinished recording is discarded


def test_missing_model_is_one_clear_error(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    assert main(["--out", str(tmp_path / "demo"), "--model", str(tmp_path / "none.pt")]) == 1
    err = capsys.readouterr().err
    assert "no model at" in err and "pass --model PATH" in err and "Traceback" not in err
    assert not (tmp_path / "demo").exists()


def test_help_lists_the_options(capsys: pytest.CaptureFixture) -> None:
    with pytest.raises(SystemExit) as done:
        main(["--help"])
    assert done.value.code == 0
    assert "--frames" in capsys.readouterr().out
