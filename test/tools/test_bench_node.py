"""`labcl_bench --node`: frames through the real labcl_node process over DDS (isolated domain)."""

from __future__ import annotations

import json
import math

import pytest

from labcl_ros.harness.node_latency import node_available
from labcl_ros.tools import bench

pytestmark = pytest.mark.skipif(not node_available(), reason="labcl_ros.tools.node is not in this checkout")


def test_node_round_trip_is_measured(tiny_checkpoint, tmp_path, capsys):
    out = tmp_path / "bench.json"
    assert bench.main(["--model", str(tiny_checkpoint), "--node", "--runs", "3", "--warmup", "1", "--threads", "1",
                       "--batch-sizes", "1", "--node-rate", "20", "--json", str(out)]) == 0
    node = json.loads(out.read_text())["node"]
    assert node["closed_loop_ms"]["runs"] == 3 and node["closed_loop_ms"]["median_ms"] > 0
    assert node["open_loop"]["sent"] == 3 and 1 <= node["open_loop"]["answered"] <= 3
    assert node["backend"] == "onnx" and isinstance(node["added_over_detector_median_ms"], float)
    assert node["fastdds_profile"].endswith("config/fastdds_large_shm.xml")  # as the launch file runs the node
    assert "closed loop" in capsys.readouterr().out


def test_node_round_trip_with_fast_dds_defaults_and_a_missing_profile(tiny_checkpoint, tmp_path, capsys):
    out = tmp_path / "bench.json"
    assert bench.main(["--model", str(tiny_checkpoint), "--node", "--runs", "2", "--warmup", "0", "--threads", "1",
                       "--batch-sizes", "1", "--fastdds-profile", "none", "--json", str(out)]) == 0
    node = json.loads(out.read_text())["node"]
    assert node["fastdds_profile"] == "Fast DDS defaults" and node["closed_loop_ms"]["runs"] == 2
    assert "Fast DDS profile: Fast DDS defaults" in capsys.readouterr().out
    assert bench.main(["--model", str(tiny_checkpoint), "--node", "--runs", "2", "--batch-sizes", "1",
                       "--fastdds-profile", str(tmp_path / "missing.xml")]) == 2
    assert "missing.xml: Fast DDS profile not found" in capsys.readouterr().err


def test_node_runs_with_tracking_on_and_off(tiny_checkpoint, tmp_path, capsys):
    out = tmp_path / "bench.json"
    assert bench.main(["--model", str(tiny_checkpoint), "--node", "--runs", "3", "--warmup", "1", "--threads", "1",
                       "--batch-sizes", "1", "--json", str(out)]) == 0
    node = json.loads(out.read_text())["node"]
    runs = node["by_tracking"]
    assert list(runs) == ["on", "off"] and node["tracking"] is True  # the node's default first
    assert runs["on"]["answers"] == ["junctions", "slots", "tracks/junctions", "tracks/slots"]
    assert runs["off"]["answers"] == ["junctions", "slots"] and runs["off"]["tracking"] is False
    for run in runs.values():
        assert run["closed_loop_ms"]["runs"] == 3 and run["closed_loop_fps"] > 0
        assert 1 <= run["open_loop"]["answered"] <= 3 and isinstance(run["added_over_detector_median_ms"], float)
        assert run["frames"] == 4  # a drive as long as warm-up and runs, sent in turn
        in_node = run["in_node_median_ms"]  # from the node's /diagnostics
        assert 0 < in_node["detect"] <= in_node["frame"] and math.isfinite(in_node["frame"])
    lines = capsys.readouterr().out.splitlines()
    on = next(k for k, line in enumerate(lines) if line.startswith("  tracking on "))
    off = next(k for k, line in enumerate(lines) if line.startswith("  tracking off"))
    assert off > on and "closed loop" in lines[on + 1] and "closed loop" in lines[off + 1]


def test_node_runs_with_tracking_off_only(tiny_checkpoint, tmp_path):
    out = tmp_path / "bench.json"
    assert bench.main(["--model", str(tiny_checkpoint), "--node", "--node-tracking", "off", "--runs", "2",
                       "--warmup", "0", "--threads", "1", "--batch-sizes", "1", "--json", str(out)]) == 0
    node = json.loads(out.read_text())["node"]
    assert list(node["by_tracking"]) == ["off"] and node["answers"] == ["junctions", "slots"]
