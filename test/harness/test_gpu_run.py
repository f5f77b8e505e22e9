"""The prepared GPU-machine run, run whole on the CPU at a tiny budget, without the packages the
machine lacks (ROS 2, rosbags, the tracking metrics): it renders its scenes, passes its checks,
trains under a time budget and leaves what the device tool brings back."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from labcl_ros.harness import gpu_run
from labcl_ros.model.checkpoint import load_checkpoint
from labcl_ros.training.config import AugmentConfig, DataSource, LossConfig, TrainConfig

REPO = Path(__file__).resolve().parents[2]
# Not on the GPU machine's image (docs/gpu.md): importing any of them must not be needed.
MISSING_THERE = ("rclpy", "rosbags", "sensor_msgs", "std_msgs", "visualization_msgs", "nav_msgs",
                 "lifecycle_msgs", "ament_index_python", "motmetrics", "xmltodict")


@pytest.mark.slow
def test_the_whole_run_on_the_cpu_leaves_checkpoints_log_and_smoke_results(tiny_model_config, tmp_path) -> None:
    blocked = tmp_path / "blocked"
    for name in MISSING_THERE:
        (blocked / name).mkdir(parents=True)
        (blocked / name / "__init__.py").write_text(f"raise ImportError('{name} is not on the GPU machine')\n")
    synth = tmp_path / "data_synth"
    config = TrainConfig(model=tiny_model_config, loss=LossConfig(bank_size=32), augment=AugmentConfig(rotation_deg=15),
                         epochs=1000, batch_size=2, steps_per_epoch=2, ema_decay=0.9, workers=2, amp=True,
                         data=[DataSource(str(synth), "ps2", 1.0, optional=True)])
    config_file = tmp_path / "tiny_gpu.yaml"
    config_file.write_text(yaml.safe_dump(config.to_dict()))
    out = tmp_path / "OUT"
    environment = {**os.environ, "PYTHONPATH": os.pathsep.join([str(blocked), str(REPO)])}
    done = subprocess.run([sys.executable, "-m", "labcl_ros.harness.gpu_run", "--out", str(out), "--minutes", "1",
                           "--config", str(config_file), "--init", "", "--synth", str(synth), "--synth-count", "40",
                           "--work", str(tmp_path / "work"), "--compare-images", "2", "--latency-runs", "1"],
                          cwd=REPO, env=environment, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stdout[-4000:] + done.stderr[-4000:]

    files = sorted(path.name for path in out.iterdir())
    assert files == ["best.pt", "curves.png", "gpu_run.log", "last.pt", "log.csv", "smoke.json"], files
    assert all((out / name).stat().st_size <= gpu_run.MAX_FILE_BYTES for name in files)
    smoke = json.loads((out / "smoke.json").read_text())
    assert smoke["device"].startswith("cpu") and smoke["failed"] == []
    assert smoke["synthetic_scenes"]["testing"] >= 1  # the validation images, so a best.pt
    agreement = smoke["detector_agreement"]
    assert agreement["agree"] and agreement["compared"] == "torch on cpu against onnx on cpu"
    assert len(agreement["scenes"]) == 2 and agreement["scenes"][0]["cpu_junctions"] > 0
    step = smoke["training_step"]
    assert step["steps"] == 1 and step["loss_finite"] and step["checkpoint_equal"]
    latency = smoke["forward_latency"]
    assert latency["paper_resnet50_512_rtx4090_ms"] == 9.16
    assert latency["shipped"]["forward_fp32_ms"] > 0 and latency["resnet50_512"]["forward_fp32_ms"] > 0
    assert smoke["training"] == {"returncode": 0, "files": ["best.pt", "last.pt", "log.csv", "curves.png"]}

    with (out / "log.csv").open() as handle:
        rows = list(csv.DictReader(handle))
    assert rows and int(rows[-1]["steps"]) >= 1 and rows[-1]["score"] != ""
    trained = load_checkpoint(out / "last.pt")
    assert trained.training_state["global_step"] >= 1 and trained.metadata["init"] is None
    log = (out / "gpu_run.log").read_text()
    assert "--budget-min" in log and "time budget" in log and "failed: nothing" in log


def test_a_checkpoint_over_the_tools_limit_comes_back_in_parts(tmp_path, monkeypatch) -> None:
    run, out = tmp_path / "run", tmp_path / "out"
    run.mkdir()
    out.mkdir()
    data = os.urandom(2500)
    (run / "last.pt").write_bytes(data)
    (run / "log.csv").write_text("epoch\n1\n")
    monkeypatch.setattr(gpu_run, "MAX_FILE_BYTES", 1000)
    assert gpu_run.copy_back(run, out) == ["last.pt.part0", "last.pt.part1", "last.pt.part2", "log.csv"]
    assert b"".join((out / f"last.pt.part{k}").read_bytes() for k in range(3)) == data
