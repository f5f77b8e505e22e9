"""Inference backends: ONNX Runtime against torch, 'auto', the export cache, fused batch norm,
options and missing extras."""

from __future__ import annotations

import logging
import sys

import numpy as np
import onnx
import pytest
import torch
from torch import nn

from labcl_ros.backends import (
    CACHE_DIR_ENV,
    ONNX_INPUT,
    ONNX_TOLERANCE,
    BackendUnavailableError,
    OnnxBackend,
    TorchBackend,
    TorchOptions,
    export_onnx,
    fuse_batchnorm,
    make_backend,
    onnx_cache_file,
    resolve_backend,
)
from labcl_ros.detector import Detector
from labcl_ros.model.checkpoint import save_checkpoint
from labcl_ros.model.network import InferenceNet, LaBCLNet


def _images(count: int, size: int = 160, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [rng.integers(0, 256, (size, size, 3), dtype=np.uint8) for _ in range(count)]


def _trained_like(config) -> InferenceNet:
    """A network whose batch norms hold non-trivial statistics, so that fusing them is tested."""
    torch.manual_seed(1)
    net = LaBCLNet(config).eval()
    for module in net.modules():
        if isinstance(module, nn.BatchNorm2d):
            module.running_mean.uniform_(-0.5, 0.5)
            module.running_var.uniform_(0.5, 2.0)
            module.weight.data.uniform_(0.5, 1.5)
            module.bias.data.uniform_(-0.2, 0.2)
    return InferenceNet(net).eval()


def test_onnx_backend_matches_torch_within_tolerance(tiny_checkpoint):
    torch_detector = Detector(tiny_checkpoint, device="cpu", backend="torch")
    onnx_detector = Detector(tiny_checkpoint, device="cpu", backend="onnx")
    assert torch_detector.backend.name == "torch" and onnx_detector.backend.name == "onnx"
    batch = torch_detector.preprocess(_images(3))
    expected = torch_detector.forward(batch)
    actual = onnx_detector.forward(batch)
    assert actual.shape == expected.shape == (3, 6, 8, 8)
    assert actual.dtype == np.float32
    assert np.abs(actual - expected).max() <= ONNX_TOLERANCE
    # The whole pipeline runs on the ONNX backend too.
    detection = onnx_detector.detect(_images(1)[0])
    assert detection.image_size == (160, 160)


def test_exported_file_is_checked_has_metadata_and_a_dynamic_batch(tmp_path, tiny_model_config):
    network = _trained_like(tiny_model_config)
    path = tmp_path / "tiny.onnx"
    path.write_bytes(export_onnx(network, tiny_model_config.input_size, metadata={"labcl_ros.note": "test"}))
    model = onnx.load(path)
    onnx.checker.check_model(model, full_check=True)
    assert model.graph.input[0].name == ONNX_INPUT
    assert model.graph.input[0].type.tensor_type.elem_type == onnx.TensorProto.UINT8
    assert {p.key: p.value for p in model.metadata_props}["labcl_ros.note"] == "test"
    backend = OnnxBackend(path, torch.device("cpu"), threads=1)
    for count in (1, 4):
        images = torch.randint(0, 256, (count, 3, 128, 128), dtype=torch.uint8)
        with torch.inference_mode():
            expected = network(images).numpy()
        assert np.abs(backend(images) - expected).max() <= ONNX_TOLERANCE


def test_fixed_batch_export_rejects_another_batch_size(tiny_model_config):
    network = _trained_like(tiny_model_config)
    backend = OnnxBackend(export_onnx(network, 128, dynamic_batch=False, batch_size=1), torch.device("cpu"))
    assert backend(torch.zeros(1, 3, 128, 128, dtype=torch.uint8)).shape == (1, 6, 8, 8)
    with pytest.raises(Exception, match="(?i)dimension|shape"):
        backend(torch.zeros(2, 3, 128, 128, dtype=torch.uint8))


def test_batchnorm_fusion_preserves_outputs(tiny_model_config):
    network = _trained_like(tiny_model_config)
    fused = fuse_batchnorm(network)
    assert any(isinstance(m, nn.BatchNorm2d) for m in network.modules())
    assert not any(isinstance(m, nn.BatchNorm2d) for m in fused.modules())
    images = torch.randint(0, 256, (2, 3, 128, 128), dtype=torch.uint8)
    with torch.inference_mode():
        expected, actual = network(images), fused(images)
    assert torch.allclose(actual, expected, atol=1e-5)
    # Fusion works on a copy: the original network keeps its batch norms and outputs.
    with torch.inference_mode():
        assert torch.equal(network(images), expected)


def test_batchnorm_fusion_refuses_a_training_network(tiny_model_config):
    with pytest.raises(ValueError, match="eval-mode"):
        fuse_batchnorm(InferenceNet(LaBCLNet(tiny_model_config)).train())


@pytest.mark.parametrize("options", [TorchOptions(), TorchOptions(fuse_batchnorm=False, channels_last=False),
                                     TorchOptions(fuse_batchnorm=True, channels_last=False)])
def test_torch_backend_options_keep_the_outputs(tiny_model_config, options):
    network = _trained_like(tiny_model_config)
    images = torch.randint(0, 256, (2, 3, 128, 128), dtype=torch.uint8)
    with torch.inference_mode():
        expected = network(images).numpy()
    backend = TorchBackend(network, torch.device("cpu"), options)
    # The NHWC view that Detector.preprocess returns as well as a plain NCHW tensor.
    nhwc_view = images.permute(0, 2, 3, 1).contiguous().permute(0, 3, 1, 2)
    for batch in (images, nhwc_view):
        assert np.abs(backend(batch) - expected).max() < 1e-5
    assert backend.describe()["fuse_batchnorm"] == options.fuse_batchnorm


def test_bf16_backend_is_close_to_fp32(tiny_model_config):
    network = _trained_like(tiny_model_config)
    images = torch.randint(0, 256, (1, 3, 128, 128), dtype=torch.uint8)
    fp32 = TorchBackend(network, torch.device("cpu"))(images)
    bf16 = TorchBackend(network, torch.device("cpu"), TorchOptions(precision="bf16"))(images)
    assert bf16.dtype == np.float32
    assert 0 < np.abs(bf16 - fp32).max() < 0.1


def test_bad_options_are_refused(tiny_model_config):
    network = InferenceNet(LaBCLNet(tiny_model_config)).eval()
    with pytest.raises(ValueError, match="precision"):
        TorchBackend(network, torch.device("cpu"), TorchOptions(precision="int4"))
    with pytest.raises(ValueError, match="CUDA"):
        TorchBackend(network, torch.device("cpu"), TorchOptions(precision="fp16"))
    with pytest.raises(ValueError, match="backend must be one of"):
        make_backend("tensorrt", network, 128, torch.device("cpu"))


def test_missing_onnxruntime_gives_a_clear_error(tiny_checkpoint, monkeypatch):
    monkeypatch.setitem(sys.modules, "onnxruntime", None)  # makes `import onnxruntime` fail
    with pytest.raises(BackendUnavailableError, match="pip install"):
        Detector(tiny_checkpoint, device="cpu", backend="onnx")
    # The torch backend does not need it, and 'auto' falls back to it.
    assert Detector(tiny_checkpoint, device="cpu", backend="torch").backend.name == "torch"
    assert Detector(tiny_checkpoint, device="cpu").backend.name == "torch"


def test_auto_is_onnx_runtime_on_the_cpu_and_torch_on_cuda(tiny_checkpoint):
    assert resolve_backend("auto", torch.device("cpu")) == "onnx"
    assert resolve_backend("auto", torch.device("cuda")) == "torch"
    assert resolve_backend("torch", torch.device("cpu")) == "torch"
    assert resolve_backend("onnx", torch.device("cuda")) == "onnx"
    with pytest.raises(ValueError, match="backend must be one of"):
        resolve_backend("tensorrt", torch.device("cpu"))
    assert Detector(tiny_checkpoint, device="cpu").backend.name == "onnx"


def _cached_detector(checkpoint) -> Detector:
    return Detector(checkpoint, device="cpu", backend="onnx")


def test_the_onnx_export_is_cached_by_content(tiny_checkpoint, tmp_path, monkeypatch, tiny_model_config):
    monkeypatch.setenv(CACHE_DIR_ENV, str(tmp_path / "cache"))
    cache = onnx_cache_file(tiny_checkpoint, 128)
    assert cache.parent == tmp_path / "cache" and not cache.exists()
    first = _cached_detector(tiny_checkpoint)
    assert cache.is_file()
    written = cache.stat().st_mtime_ns
    second = _cached_detector(tiny_checkpoint)
    assert cache.stat().st_mtime_ns == written  # read, not written again
    batch = first.preprocess(_images(2))
    assert np.array_equal(first.forward(batch), second.forward(batch))
    # Another model under the same file name gets a cache file of its own.
    other = tmp_path / "models" / tiny_checkpoint.name
    other.parent.mkdir()
    torch.manual_seed(5)
    save_checkpoint(other, LaBCLNet(tiny_model_config).eval())
    assert onnx_cache_file(other, 128) != cache


def test_a_damaged_or_stale_cache_is_exported_again(tiny_checkpoint, tmp_path, monkeypatch, caplog,
                                                     tiny_model_config):
    monkeypatch.setenv(CACHE_DIR_ENV, str(tmp_path))
    cache = onnx_cache_file(tiny_checkpoint, 128)
    reference = Detector(tiny_checkpoint, device="cpu", backend="torch")
    batch = reference.preprocess(_images(2))
    expected = reference.forward(batch)
    torch.manual_seed(9)
    stale = export_onnx(InferenceNet(LaBCLNet(tiny_model_config)).eval(), 128)
    for content, complaint in ((b"not an onnx model", "cannot be loaded"), (stale, "does not match")):
        cache.write_bytes(content)
        with caplog.at_level(logging.WARNING, logger="labcl_ros.backends"):
            detector = _cached_detector(tiny_checkpoint)
        assert complaint in caplog.text
        caplog.clear()
        assert np.abs(detector.forward(batch) - expected).max() <= ONNX_TOLERANCE
        assert cache.read_bytes() != content  # replaced by a good export


def test_an_unwritable_cache_costs_only_the_export(tiny_checkpoint, tmp_path, monkeypatch, caplog):
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    monkeypatch.setenv(CACHE_DIR_ENV, str(blocker / "cache"))  # cannot be made: its parent is a file
    with caplog.at_level(logging.WARNING, logger="labcl_ros.backends"):
        detector = _cached_detector(tiny_checkpoint)
    assert "cannot cache the ONNX export" in caplog.text
    assert detector.detect(_images(1)[0]).image_size == (160, 160)
