"""`labcl_export`: a checked ONNX file with the model's metadata that runs like torch."""

from __future__ import annotations

import json

import numpy as np
import onnx
import torch

from labcl_ros.backends import ONNX_TOLERANCE, OnnxBackend
from labcl_ros.detector import Detector
from labcl_ros.tools import export


def test_export_dynamic_batch_runs_like_the_torch_detector(tiny_checkpoint, tmp_path, capsys):
    out = tmp_path / "sub" / "tiny.onnx"
    assert export.main([str(tiny_checkpoint), "--out", str(out), "--batch", "dynamic"]) == 0
    assert "ONNX Runtime matches torch" in capsys.readouterr().out
    model = onnx.load(out)
    onnx.checker.check_model(model, full_check=True)
    metadata = {p.key: p.value for p in model.metadata_props}
    assert json.loads(metadata["labcl_ros.model_config"])["input_size"] == 128
    assert metadata["labcl_ros.source"] == "tiny.pt"
    detector = Detector(tiny_checkpoint, device="cpu")
    images = [np.random.default_rng(k).integers(0, 256, (90, 120, 3), dtype=np.uint8) for k in range(3)]
    batch = detector.preprocess(images)
    assert np.abs(OnnxBackend(out, torch.device("cpu"))(batch) - detector.forward(batch)).max() <= ONNX_TOLERANCE
    assert not list(out.parent.glob("*.tmp"))


def test_fixed_batch_export_declares_its_batch(tiny_checkpoint, tmp_path):
    out = tmp_path / "tiny.onnx"
    assert export.main([str(tiny_checkpoint), "--out", str(out), "--batch", "2"]) == 0
    dims = onnx.load(out).graph.input[0].type.tensor_type.shape.dim
    assert [d.dim_value for d in dims] == [2, 3, 128, 128]


def test_bad_checkpoint_gives_one_clear_error(tmp_path, capsys):
    broken = tmp_path / "broken.pt"
    broken.write_bytes(b"not a checkpoint")
    assert export.main([str(broken), "--out", str(tmp_path / "x.onnx")]) == 2
    err = capsys.readouterr().err
    assert "broken.pt" in err and "Traceback" not in err
    assert not (tmp_path / "x.onnx").exists()
