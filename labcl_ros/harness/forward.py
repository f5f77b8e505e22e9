"""The forward pass under each option of the inference backends (`labcl_bench --ablation`): eager
with and without autograd, batch norms fused, channels-last, bf16 autocast where the machine has
it, ONNX Runtime where it is installed, and the default on one thread."""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from labcl_ros.backends import BackendUnavailableError, OnnxBackend, TorchBackend, TorchOptions
from labcl_ros.cpu_features import cpu_supports_bf16
from labcl_ros.detector import Detector
from labcl_ros.harness.stages import time_call

LOG = logging.getLogger(__name__)


def ablation(detector: Detector, network: torch.nn.Module, image: np.ndarray, runs: int,
             warmup: int) -> list[dict[str, Any]]:
    """Forward latency of each backend option on the same batch, and its largest output
    difference from plain eager fp32 (as `Detector.forward` returns it)."""
    batch = detector.preprocess([image])
    plain = TorchBackend(network, detector.device, TorchOptions(fuse_batchnorm=False, channels_last=False))
    default = TorchBackend(network, detector.device, TorchOptions())
    reference = plain(batch)

    def autograd_on() -> np.ndarray:
        return plain.module(batch.to(detector.device)).detach().float().cpu().numpy()

    variants: list[tuple[str, Callable[[], np.ndarray]]] = [
        ("eager fp32, autograd on (no inference_mode)", autograd_on),
        ("eager fp32, inference_mode", lambda: plain(batch)),
    ]
    fused = TorchBackend(network, detector.device, TorchOptions(channels_last=False))
    variants.append(("+ BN fused", lambda: fused(batch)))
    variants.append(("+ BN fused + channels_last (default)", lambda: default(batch)))
    if detector.device.type == "cuda" or cpu_supports_bf16():
        bf16 = TorchBackend(network, detector.device, TorchOptions(precision="bf16"))
        variants.append(("+ BN fused + channels_last + bf16 autocast", lambda: bf16(batch)))
    try:
        onnx = OnnxBackend.from_network(network, detector.input_size, detector.device)
        variants.append(("onnxruntime", lambda: onnx(batch)))
    except BackendUnavailableError as exc:
        LOG.warning("ablation without onnxruntime: %s", exc)
    threads = torch.get_num_threads()
    rows = []
    for label, call in variants:
        timing = time_call(call, runs, warmup)
        rows.append({"variant": label, "threads": threads, **timing.as_dict(),
                     "max_abs_diff": float(np.abs(call() - reference).max())})
    if threads > 1:
        torch.set_num_threads(1)
        try:
            timing = time_call(lambda: default(batch), runs, warmup)
        finally:
            torch.set_num_threads(threads)
        rows.append({"variant": "default, 1 thread", "threads": 1, **timing.as_dict(),
                     "max_abs_diff": float(np.abs(default(batch) - reference).max())})
    return rows
