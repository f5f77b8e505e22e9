"""`labcl_bench` end to end on the tiny model, and its errors."""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest

from labcl_ros.backends import CACHE_DIR_ENV
from labcl_ros.harness.inference import RULE_JUNCTION_COUNTS
from labcl_ros.tools import bench


def test_bench_writes_every_figure_to_json(tiny_checkpoint, tmp_path, capsys):
    out = tmp_path / "bench.json"
    code = bench.main(["--model", str(tiny_checkpoint), "--runs", "3", "--warmup", "1", "--threads", "1",
                       "--batch-sizes", "1,2", "--json", str(out)])
    assert code == 0
    report = json.loads(out.read_text())
    for key in ("preliminary", "command", "model", "backend", "machine", "image", "stages_ms", "message_building_ms",
                "fps", "forward_vs_matmul_bound", "rules_vs_reference", "slot_rules", "node", "peak_resident_mb"):
        assert key in report, key
    assert set(report["stages_ms"]) == {"image_conversion", "preprocess", "forward", "decode", "slots", "detect"}
    assert report["stages_ms"]["forward"]["runs"] == 3
    assert report["model"]["weights"] == f"checkpoint {tiny_checkpoint}"
    assert report["model"]["grid_size"] == 8 and report["model"]["flops"] == 2 * report["model"]["macs"] > 0
    assert report["machine"]["threads"] == 1 and report["machine"]["matmul_gflops_fp32"] > 0
    assert set(report["fps"]["by_batch"]) == {"1", "2"} and report["fps"]["best_batch"] in (1, 2)
    assert [row["junctions"] for row in report["rules_vs_reference"]] == list(RULE_JUNCTION_COUNTS)
    assert [row["junctions"] for row in report["slot_rules"]] == list(range(1, 31))
    assert {"infer_slots_ms", "scalar_ms", "vectorised_ms", "reference_ms", "speedup", "path"} <= set(
        report["slot_rules"][0])
    assert report["backend"]["name"] == "onnx"  # 'auto' on the CPU, as the node runs by default
    assert report["command"].startswith("labcl_bench --model")
    assert "forward vs matmul" in capsys.readouterr().out


def test_torch_options_choose_the_torch_backend(tiny_checkpoint, tmp_path):
    out = tmp_path / "bench.json"
    assert bench.main(["--model", str(tiny_checkpoint), "--no-channels-last", "--runs", "2", "--warmup", "0",
                       "--threads", "1", "--batch-sizes", "1", "--json", str(out)]) == 0
    backend = json.loads(out.read_text())["backend"]
    assert backend["name"] == "torch" and backend["channels_last"] is False and backend["fuse_batchnorm"] is True


def test_bench_ablation_on_the_onnx_backend(tiny_checkpoint, tmp_path):
    out = tmp_path / "bench.json"
    assert bench.main(["--model", str(tiny_checkpoint), "--backend", "onnx", "--runs", "2", "--warmup", "0",
                       "--threads", "1", "--batch-sizes", "1", "--ablation", "--json", str(out)]) == 0
    report = json.loads(out.read_text())
    assert report["backend"]["name"] == "onnx"
    variants = {row["variant"]: row for row in report["ablation"]}
    assert "onnxruntime" in variants and "+ BN fused + channels_last (default)" in variants
    assert variants["eager fp32, inference_mode"]["max_abs_diff"] == 0.0
    assert variants["onnxruntime"]["max_abs_diff"] < 1e-4


def test_a_random_weight_model_leaves_no_cached_export(tmp_path, monkeypatch):
    monkeypatch.setenv(CACHE_DIR_ENV, str(tmp_path / "cache"))
    out = tmp_path / "bench.json"
    assert bench.main(["--backbone", "light", "--input-size", "128", "--runs", "2", "--warmup", "0", "--threads", "1",
                       "--batch-sizes", "1", "--json", str(out)]) == 0
    assert json.loads(out.read_text())["backend"]["name"] == "onnx"  # an export was made, but kept in memory
    assert not (tmp_path / "cache").exists()


@pytest.mark.parametrize(("argv", "message"), [
    (["--model", "/nonexistent/model.pt"], "checkpoint file not found"),
    (["--backbone", "resnet99"], "unknown backbone"),
    (["--backbone", "light", "--input-size", "100"], "not a multiple"),
])
def test_bad_input_gives_one_clear_error(argv, message, capsys):
    assert bench.main([*argv, "--runs", "1", "--warmup", "0"]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


def test_conflicting_options_are_refused(tiny_checkpoint):
    with pytest.raises(SystemExit):
        bench.main(["--model", str(tiny_checkpoint), "--backbone", "light"])
    with pytest.raises(SystemExit):
        bench.main(["--backend", "onnx", "--precision", "bf16"])


TINY_TRAIN_CONFIG = """\
model: {backbone: light, input_size: 128, output_stride: 16, feature_channels: 32, projector_hidden: 64,
        projector_out: 32, prototype_hidden: 64}
batch_size: 2
device: cpu
loss: {bank_size: 32}
"""


def test_bench_train_times_both_paths_and_records_their_loss_curves(tmp_path, capsys):
    config = tmp_path / "tiny.yaml"
    config.write_text(TINY_TRAIN_CONFIG)
    out = tmp_path / "train.json"
    assert bench.main(["--train", "--train-config", str(config), "--train-steps", "3", "--warmup", "1",
                       "--threads", "1", "--json", str(out)]) == 0
    train = json.loads(out.read_text())["train"]
    assert train["batch_size"] == 2 and train["views"] == 3 and train["steps"] == 4
    assert train["speedup"] == pytest.approx(train["reference_step_ms"] / train["fast_step_ms"])
    assert train["images_per_s"] == pytest.approx(2 / train["fast_step_ms"] * 1e3)
    assert len(train["reference_loss"]) == len(train["fast_loss"]) == 4
    # Same weights, same first batch: the two paths start from the same loss, up to bf16 rounding.
    assert train["fast_loss"][0] == pytest.approx(train["reference_loss"][0], rel=0.05)
    assert "speedup" in capsys.readouterr().out


def test_bench_train_names_a_missing_config(tmp_path, capsys):
    assert bench.main(["--train", "--train-config", str(tmp_path / "none.yaml")]) == 2
    assert "training config not found" in capsys.readouterr().err


def _write_strip_drive(root, shifts, name="synthetic_L", seed=0):
    """A PSDet drive `Open/<name>` of 192 x 600 strips of one textured ground moving down the strip
    by `shifts` (px per frame), with the junctions in view labelled as LabelMe XML in `<name>_xml`."""
    rng = np.random.default_rng(seed)
    ground = cv2.GaussianBlur(rng.uniform(0, 255, (1000, 192)).astype(np.float32), (0, 0), 2.5)
    ground = cv2.normalize(ground, None, 50, 200, cv2.NORM_MINMAX).astype(np.uint8)
    images, labels = root / "Open" / name, root / "Open" / f"{name}_xml"
    images.mkdir(parents=True)
    labels.mkdir()
    top = 300
    for k, shift in enumerate([0, *shifts]):
        top -= shift  # the ground moves down: the strip looks at a row further up
        strip = cv2.cvtColor(ground[top:top + 600], cv2.COLOR_GRAY2BGR)
        strip[200:400, 170:] = 0  # the ego car's black area at the right edge
        cv2.imwrite(str(images / f"{k:06d}.jpg"), strip)
        points = "".join(f"<object><name>01 key_point</name><polygon><pt><x>100</x><y>{v - top}</y></pt></polygon>"
                         "</object>" for v in (420, 540, 660) if 0 <= v - top <= 600)
        (labels / f"{k:06d}.xml").write_text(f"<annotation><imagesize><nrows>600</nrows><ncols>192</ncols>"
                                             f"</imagesize>{points}</annotation>")


def test_bench_image_motion_compares_every_method_on_a_drive(tmp_path, capsys):
    _write_strip_drive(tmp_path / "psdet", [12, 15, 18, 20, 22])
    _write_strip_drive(tmp_path / "psdet", [10] * 5, name="elsewhere_L", seed=1)
    out = tmp_path / "motion.json"
    assert bench.main(["--image-motion", "--psdet", str(tmp_path / "psdet"), "--drives", "Open/synthetic_L",
                       "Open/elsewhere_L", "--max-pairs", "4", "--json", str(out)]) == 0
    report = json.loads(out.read_text())
    assert report["drives"] == [{"name": "Open/synthetic_L", "strips": 5}, {"name": "Open/elsewhere_L", "strips": 5}]
    assert set(report["methods"]) == {"klt", "ecc", "orb", "phase"} and report["default_method"] == "klt"
    assert report["machine"]["opencv_threads"] == 1 and report["command"].startswith("labcl_bench --image-motion")
    assert report["labels"]["continuous"] == 8
    for row in report["methods"].values():
        assert row["pairs"] == 8 and row["continuous"] == 8 and row["cuts"] == 0
        assert row["jumps"] == 2 and row["drives"]["Open/synthetic_L"]["continuous"] == 4
        assert row["ms_per_frame"] > 0 and row["ms_per_600px_frame"] > 0
    # Pure translation of one ground: the default method finds it to the label's pixel.
    klt = report["methods"]["klt"]
    assert klt["within_3px"] == 1.0 and klt["continuous_refused"] == 0.0 and klt["median_error_px"] < 1.0
    assert klt["jumps_refused"] == 1.0  # a strip of one ground, then one of another
    printed = capsys.readouterr().out
    assert "--image-motion" in printed and "Open/synthetic_L" in printed


def test_bench_image_motion_needs_psdet_and_names_unknown_drives(tmp_path, capsys):
    with pytest.raises(SystemExit):
        bench.main(["--image-motion"])
    _write_strip_drive(tmp_path / "psdet", [10])
    assert bench.main(["--image-motion", "--psdet", str(tmp_path / "psdet"), "--drives", "Open/none_L"]) == 2
    assert "unknown drive(s) Open/none_L" in capsys.readouterr().err


def _timing_columns(line: str, count: int = 3) -> list[float]:
    """The median, p95 and min columns that follow a row's name."""
    return [float(value) for value in line.split()[-count:]]


def test_bench_tracking_prints_the_tracker_per_call_by_live_tracks(tmp_path, capsys):
    out = tmp_path / "tracking.json"
    assert bench.main(["--tracking", "--tracking-frames", "12", "--warmup", "1", "--json", str(out)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("labcl_bench --tracking (target: the tracker <= 1 ms at 30 tracks)")
    assert lines[1].startswith("machine ") and "1 thread" in lines[1]
    header = next(k for k, line in enumerate(lines) if line.startswith("per call"))
    rows = {line.split("  ")[0].strip(): line for line in lines[header + 1:] if line and line[0] != " "
            and not line.startswith(("live tracks:", "motion per frame"))}
    assert set(rows) == {"Tracker.update", "TrackingPipeline.step, odometry motion",
                         "TrackingPipeline.step, image motion", "track messages (4, as the node builds them)"}
    update = rows["Tracker.update"].split()
    median, p95, fastest, calls = float(update[1]), float(update[2]), float(update[3]), int(update[4])
    assert 0 < fastest <= median <= p95 and math.isfinite(p95) and calls == 11
    bands = [line for line in lines if line.startswith("  with ") and "live tracks" in line]
    assert bands and sum(int(line.split()[-2]) for line in bands) == 11
    assert any(line.startswith("  motion (600 x 600 view)") for line in lines)
    report = json.loads(out.read_text())
    assert report["command"].startswith("labcl_bench --tracking --tracking-frames 12 --warmup 1")
    assert report["pipeline_image"]["stages_ms"]["motion"]["median_ms"] > 0


def test_bench_stage_table_has_the_node_tracking_stages(tiny_checkpoint, tmp_path, capsys):
    out = tmp_path / "bench.json"
    assert bench.main(["--model", str(tiny_checkpoint), "--runs", "3", "--warmup", "1", "--threads", "1",
                       "--batch-sizes", "1", "--json", str(out)]) == 0
    lines = capsys.readouterr().out.splitlines()
    start = next(k for k, line in enumerate(lines) if line.startswith("with tracking (the node's default)"))
    names = [line.split()[0] for line in lines[start + 1:start + 5]]
    assert names == ["detect_candidates", "motion", "tracking", "track_message_building"]
    for line in lines[start + 1:start + 5]:
        median, p95, fastest = _timing_columns(line)
        assert 0 < fastest <= median <= p95 and math.isfinite(p95)
    tracking = json.loads(out.read_text())["tracking_stages"]
    assert tracking["stages_ms"]["motion"]["runs"] == 3 and tracking["frames"] == 4  # warm-up and runs
    assert sum(tracking["motion_from"].values()) == 3
