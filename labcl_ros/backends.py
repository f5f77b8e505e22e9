"""Inference backends for the `Detector`'s forward pass: torch and ONNX Runtime, and 'auto' to choose.

A backend takes the uint8 RGB NCHW batch that `Detector.preprocess` makes and returns the
packed float32 (B, 6, G, G) map of `LaBCLNet.predict` as numpy. What each CPU option buys is
measured by `labcl_bench --ablation`. Left out after measuring: torch.compile (no gain on the
light model, 30 s of compilation at start) and TorchScript freeze + optimize_for_inference
(within 10 % of fused BN + channels_last, and TorchScript is deprecated in torch 2.13).

'auto' (the default) runs ONNX Runtime on the CPU: in fp32 it beat torch's best fp32 options on
both CPUs measured (docs/speed.md). The export it needs is cached between starts (`onnx_cache_file`)
and checked against torch before use, so a stale or damaged file is exported again, never run.
"""

from __future__ import annotations

import hashlib
import importlib.util
import io
import json
import logging
import os
import warnings
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch
from torch import nn
from torch.fx.experimental.optimization import fuse as fx_fuse_conv_bn

from labcl_ros.config import BACKENDS

LOG = logging.getLogger(__name__)
PRECISIONS = ("fp32", "bf16", "fp16")
# Largest absolute difference between the ONNX Runtime and torch fp32 outputs that the export
# check, the cache check and test/test_backends.py accept; every channel of the map lies in [-1, 1].
ONNX_TOLERANCE = 1e-4
ONNX_OPSET = 17
ONNX_INPUT = "images"
ONNX_OUTPUT = "prediction"
# Where cached ONNX exports live; default $XDG_CACHE_HOME/labcl_ros (~/.cache/labcl_ros).
CACHE_DIR_ENV = "LABCL_CACHE_DIR"


class Backend(Protocol):
    name: str

    def __call__(self, batch: torch.Tensor) -> np.ndarray: ...

    def describe(self) -> dict[str, Any]: ...


class BackendUnavailableError(RuntimeError):
    """An optional dependency of the chosen backend is not installed."""


@dataclass
class TorchOptions:
    """Each default is on because `labcl_bench --ablation` showed it helps on the CPU."""

    # Fold every BatchNorm into the convolution before it (inference only, same outputs).
    fuse_batchnorm: bool = True
    # NHWC activations: oneDNN's fast convolution layout; `Detector.preprocess` already
    # returns an NHWC buffer viewed as NCHW, so the input needs no copy.
    channels_last: bool = True
    # Autocast precision. bf16 on CPUs with AVX512-BF16/AMX is much faster but changes the
    # outputs (about 1e-2 on the light model), so it is opt-in; fp16 is for CUDA only.
    precision: str = "fp32"

    def validate(self) -> None:
        if self.precision not in PRECISIONS:
            raise ValueError(f"precision must be one of {', '.join(PRECISIONS)}, got '{self.precision}'")


def fuse_batchnorm(network: nn.Module) -> nn.Module:
    """A copy of an eval-mode network with each Conv2d -> BatchNorm2d pair folded into one conv."""
    if network.training:
        raise ValueError("batch norm can only be fused into an eval-mode network")
    return fx_fuse_conv_bn(network)


class TorchBackend:
    name = "torch"

    def __init__(self, network: nn.Module, device: torch.device, options: TorchOptions | None = None) -> None:
        self.options = options or TorchOptions()
        self.options.validate()
        self.device = device
        if self.options.precision == "fp16" and device.type != "cuda":
            raise ValueError("fp16 needs a CUDA device; use bf16 on the CPU")
        network = network.eval().to(device)
        if self.options.fuse_batchnorm:
            network = fuse_batchnorm(network)
        if self.options.channels_last:
            network = network.to(memory_format=torch.channels_last)
        self.module = network
        self._autocast_dtype = {"bf16": torch.bfloat16, "fp16": torch.float16}.get(self.options.precision)

    @torch.inference_mode()
    def __call__(self, batch: torch.Tensor) -> np.ndarray:
        batch = batch.to(self.device, non_blocking=True)
        if self._autocast_dtype is None:
            out = self.module(batch)
        else:
            # Untested on a GPU (none on the development machines); on the CPU measured.
            with torch.autocast(self.device.type, dtype=self._autocast_dtype):
                out = self.module(batch)
        return out.float().cpu().numpy()

    def describe(self) -> dict[str, Any]:
        return {"name": self.name, "device": str(self.device), **asdict(self.options)}


def _onnxruntime() -> Any:
    try:
        import onnxruntime
    except ImportError as exc:
        raise BackendUnavailableError(
            "the 'onnx' backend needs onnxruntime (and onnx for export): pip install onnx onnxruntime"
        ) from exc
    return onnxruntime


def _onnx() -> Any:
    try:
        import onnx
    except ImportError as exc:
        raise BackendUnavailableError("ONNX export needs the onnx package: pip install onnx") from exc
    return onnx


def export_onnx(network: nn.Module, input_size: int, dynamic_batch: bool = True, batch_size: int = 1,
                metadata: dict[str, Any] | None = None) -> bytes:
    """The inference network as a checked ONNX model: uint8 RGB NCHW `images` in, packed
    float32 (B, 6, G, G) `prediction` out. `metadata` goes into the model's metadata_props."""
    onnx = _onnx()
    network = network.eval()
    device = next(network.parameters()).device
    example = torch.zeros(batch_size, 3, input_size, input_size, dtype=torch.uint8, device=device)
    axes = {ONNX_INPUT: {0: "batch"}, ONNX_OUTPUT: {0: "batch"}} if dynamic_batch else None
    buffer = io.BytesIO()
    with warnings.catch_warnings():
        # torch 2.13's default exporter needs onnxscript; the TorchScript one warns it is legacy.
        warnings.simplefilter("ignore")
        torch.onnx.export(network, (example,), buffer, dynamo=False, opset_version=ONNX_OPSET,
                          input_names=[ONNX_INPUT], output_names=[ONNX_OUTPUT], dynamic_axes=axes)
    model = onnx.load_from_string(buffer.getvalue())
    for key, value in (metadata or {}).items():
        model.metadata_props.add(key=key, value=value if isinstance(value, str) else json.dumps(value))
    try:
        onnx.checker.check_model(model, full_check=True)
    except onnx.checker.ValidationError as exc:
        raise ValueError(f"the exported ONNX model fails the ONNX checker: {exc}") from exc
    return model.SerializeToString()


class OnnxBackend:
    name = "onnx"

    def __init__(self, model: bytes | str | Path, device: torch.device, threads: int | None = None) -> None:
        ort = _onnxruntime()
        options = ort.SessionOptions()
        options.intra_op_num_threads = threads or torch.get_num_threads()
        options.inter_op_num_threads = 1
        options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        providers = ["CPUExecutionProvider"]
        if device.type == "cuda":
            # Untested on a GPU: needs the onnxruntime-gpu build.
            if "CUDAExecutionProvider" in ort.get_available_providers():
                providers.insert(0, "CUDAExecutionProvider")
            else:
                LOG.warning("onnxruntime has no CUDA provider; the 'onnx' backend runs on the CPU")
        source = model if isinstance(model, bytes) else str(model)
        self.session = ort.InferenceSession(source, options, providers=providers)
        self.threads = options.intra_op_num_threads

    @classmethod
    def from_network(cls, network: nn.Module, input_size: int, device: torch.device,
                     threads: int | None = None) -> OnnxBackend:
        return cls(export_onnx(network, input_size), device, threads)

    def __call__(self, batch: torch.Tensor) -> np.ndarray:
        images = np.ascontiguousarray(batch.cpu().numpy())
        return self.session.run([ONNX_OUTPUT], {ONNX_INPUT: images})[0]

    def describe(self) -> dict[str, Any]:
        return {"name": self.name, "providers": self.session.get_providers(), "threads": self.threads}


def onnx_available() -> bool:
    return all(importlib.util.find_spec(name) is not None for name in ("onnx", "onnxruntime"))


def resolve_backend(name: str, device: torch.device) -> str:
    """The backend 'auto' stands for: ONNX Runtime on the CPU when it is installed; torch otherwise
    (on CUDA, where ONNX Runtime's GPU build is untested here)."""
    if name not in BACKENDS:
        raise ValueError(f"backend must be one of {', '.join(BACKENDS)}, got '{name}'")
    if name != "auto":
        return name
    return "onnx" if device.type == "cpu" and onnx_available() else "torch"


def cache_dir() -> Path:
    if os.environ.get(CACHE_DIR_ENV):
        return Path(os.environ[CACHE_DIR_ENV])
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "labcl_ros"


def onnx_cache_file(checkpoint: Path, input_size: int) -> Path:
    """The cached export of this checkpoint: named by the file's content, so a retrained model
    never meets the export of an older one under the same name."""
    digest = hashlib.sha256(checkpoint.read_bytes()).hexdigest()[:16]
    return cache_dir() / f"{checkpoint.stem}-{digest}-{input_size}px-opset{ONNX_OPSET}.onnx"


def max_difference_from_torch(backend: OnnxBackend, network: nn.Module, input_size: int,
                              batch_size: int = 1) -> float:
    """Largest |ONNX Runtime - torch| on one fixed random uint8 batch."""
    generator = torch.Generator().manual_seed(0)
    batch = torch.randint(0, 256, (batch_size, 3, input_size, input_size), dtype=torch.uint8, generator=generator)
    device = next(network.parameters()).device
    with torch.inference_mode():
        expected = network(batch.to(device)).float().cpu().numpy()
    got = backend(batch)
    if got.shape != expected.shape:
        return float("inf")
    return float(np.abs(got - expected).max())


def cached_onnx_backend(network: nn.Module, input_size: int, device: torch.device, cache_file: Path) -> OnnxBackend:
    """ONNX Runtime on the export kept in `cache_file`, made and stored first when it is missing,
    damaged or out of date. A cache that cannot be written costs the export at every start, nothing else."""
    network = network.eval()
    if cache_file.is_file():
        try:
            backend = OnnxBackend(cache_file, device)
            # The cache key cannot see a change in the network's code: one batch must agree.
            if max_difference_from_torch(backend, network, input_size) <= ONNX_TOLERANCE:
                return backend
            LOG.warning("the cached ONNX export %s does not match the network; exporting again", cache_file)
        except BackendUnavailableError:
            raise
        except Exception as exc:  # onnxruntime raises its own exception types for an unreadable file
            LOG.warning("the cached ONNX export %s cannot be loaded (%s); exporting again", cache_file, exc)
    model = export_onnx(network, input_size)
    try:
        cache_file.parent.mkdir(parents=True, exist_ok=True)
        partial = cache_file.with_name(f".{cache_file.name}.{os.getpid()}")
        partial.write_bytes(model)
        os.replace(partial, cache_file)  # a concurrent start reads the old file or the new, never half of one
    except OSError as exc:
        LOG.warning("cannot cache the ONNX export in %s (%s); it is made again at every start",
                    cache_file.parent, exc.strerror or exc)
    return OnnxBackend(model, device)


def make_backend(name: str, network: nn.Module, input_size: int, device: torch.device,
                 torch_options: TorchOptions | None = None, checkpoint: Path | None = None) -> Backend:
    """`name` 'auto' is resolved first (resolve_backend). ONNX Runtime's export of `checkpoint`'s
    network is cached (onnx_cache_file); without a checkpoint it is made afresh and kept in memory."""
    name = resolve_backend(name, device)
    if name == "torch":
        return TorchBackend(network, device, torch_options)
    if checkpoint is not None:
        return cached_onnx_backend(network, input_size, device, onnx_cache_file(checkpoint, input_size))
    return OnnxBackend.from_network(network, input_size, device)
