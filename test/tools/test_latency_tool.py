"""python -m labcl_ros.tools.latency: the command around the added-latency measurement."""

from __future__ import annotations

from pathlib import Path

from labcl_ros.tools.latency import main


def test_prints_the_report(tiny_checkpoint: Path, capsys) -> None:
    assert main(["--model", str(tiny_checkpoint), "--frames", "3", "--size", "120", "--score-threshold", "0"]) == 0
    out = capsys.readouterr().out
    assert "labcl_node latency at" in out and "Detector.detect alone" in out


def test_a_missing_model_is_a_clear_error(tmp_path: Path, capsys) -> None:
    assert main(["--model", str(tmp_path / "missing.pt"), "--frames", "3"]) == 1
    err = capsys.readouterr().err
    assert "latency: error:" in err and "missing.pt" in err
