"""The inference benchmark behind `labcl_bench`: the model to time (a checkpoint, a training
config's architecture or a backbone, with random weights: speed does not depend on them), the
Detector's stages, replay batches, memory, FLOPs against the measured matmul rate, the slot rules
against their per-pair reference, optionally the torch options and the real node; and the
training-step benchmark behind `labcl_bench --train`. Both return a JSON-ready report."""

from __future__ import annotations

import platform
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch

from labcl_ros.backends import TorchBackend, TorchOptions
from labcl_ros.cpu_features import cpu_name, cpu_supports_bf16
from labcl_ros.data.synth import render_scene
from labcl_ros.detector import Detector, default_model_path
from labcl_ros.harness.flops import count_cost
from labcl_ros.harness.forward import ablation
from labcl_ros.harness.hardware import matmul_rate, peak_resident_mb
from labcl_ros.harness.models import model_config_from_yaml, random_checkpoint
from labcl_ros.harness.node_latency import node_available, node_latency
from labcl_ros.harness.stages import (
    Timing,
    batch_throughput,
    compare_rules,
    compare_slot_rules,
    detector_stages,
    message_building,
)
from labcl_ros.harness.tracking import MAX_NODE_FRAMES, drive_frames, node_tracking_stages, timing_frames
from labcl_ros.model.checkpoint import load_checkpoint
from labcl_ros.model.network import InferenceNet, ModelConfig
from labcl_ros.ros.fastdds import large_shm_profile

RULE_JUNCTION_COUNTS = (2, 5, 10, 20)
# The slot rules alone at every count up to 30 (a PS2.0 image has 1 to 5 junctions, 2 at the median).
SLOT_RULE_COUNTS = tuple(range(1, 31))
# LaB-CL's reported inference time for ResNet-50 at 512 px on an RTX 4090 (the paper's table).
PAPER_RESNET50_512_MS = 9.16
ISSUE_TARGETS = {"node_fps": 30.0, "forward_vs_matmul_bound": 1.3, "node_added_median_ms": 2.0,
                 "train_speedup": 2.5}
NODE_TRACKING = ("on", "off", "both")
PRELIMINARY = "timings on a shared machine; rerun on a quiet one for final figures"


class BenchError(RuntimeError):
    """A problem with the benchmark's input that ends the run with one message."""


@dataclass
class InferenceBenchOptions:
    """What to time and how; the model is the first of `model`, `config`, `backbone`/`input_size`
    that is given, else the shipped one."""

    model: str | None = None
    config: str | None = None
    backbone: str | None = None
    input_size: int | None = None
    backend: str = "auto"
    torch_options: TorchOptions = field(default_factory=TorchOptions)
    device: str = "cpu"
    threads: int | None = None  # torch intra-op threads; None keeps torch's
    runs: int = 100
    warmup: int = 10
    batch_sizes: list[int] = field(default_factory=lambda: [1, 2, 4, 8])
    encoding: str = "bgr8"
    image: str | None = None  # a BGR image file; None: a synthetic 600 x 600 scene
    ablation: bool = False
    node: bool = False
    node_tracking: str = "both"  # one of NODE_TRACKING: the node's runs, tracking on, off or both
    fastdds_profile: Path | None = field(default_factory=large_shm_profile)
    node_rate: float = 30.0


@dataclass
class ModelChoice:
    checkpoint: Path
    weights: str  # what the figures were measured with, for the output


def choose_model(options: InferenceBenchOptions, folder: Path) -> ModelChoice:
    """The checkpoint to time; a random-weight one is written into `folder`."""
    if options.model:
        return ModelChoice(Path(options.model), f"checkpoint {options.model}")
    if options.config:
        config = model_config_from_yaml(Path(options.config))
        return ModelChoice(random_checkpoint(config, folder), f"random weights, architecture of {options.config}")
    if options.backbone or options.input_size:
        try:
            config = ModelConfig(backbone=options.backbone or ModelConfig.backbone,
                                 input_size=options.input_size or ModelConfig.input_size)
            config.validate()
        except ValueError as exc:
            raise BenchError(str(exc)) from exc
        return ModelChoice(random_checkpoint(config, folder),
                           f"random weights, {config.backbone} at {config.input_size} px")
    shipped = default_model_path()
    return ModelChoice(shipped, f"shipped model {shipped.name}")


def bench_image(path: str | None) -> np.ndarray:
    if path is None:
        return render_scene(np.random.default_rng(0)).image
    image = cv2.imread(path, cv2.IMREAD_COLOR)
    if image is None:
        raise BenchError(f"{path}: cannot read the image")
    return image


def run_inference_bench(options: InferenceBenchOptions) -> dict[str, Any]:
    """Every figure of `labcl_bench` (without --train)."""
    if options.threads:
        torch.set_num_threads(options.threads)
    threads = torch.get_num_threads()
    image = bench_image(options.image)
    with tempfile.TemporaryDirectory(prefix="labcl_bench_") as folder:
        choice = choose_model(options, Path(folder))
        # Torch's own options ask for torch when the backend is left to 'auto'.
        tuned = options.torch_options != TorchOptions()
        requested = "torch" if options.backend == "auto" and tuned else options.backend
        # A random-weight model lives in the temporary folder: its export is not worth caching, and
        # the node's goes to that folder too.
        throwaway = choice.checkpoint.is_relative_to(folder)
        detector = Detector(choice.checkpoint, device=options.device, require_device=options.device != "auto",
                            backend=requested, cache_export=not throwaway)
        backend = detector.backend.name
        # The Detector keeps only its backend's copy; options and counts start from the plain network.
        network = InferenceNet(load_checkpoint(choice.checkpoint).model).eval().to(detector.device)
        if backend == "torch" and tuned:
            detector.backend = TorchBackend(network, detector.device, options.torch_options)
        config = detector.model_config
        example = detector.preprocess([image]).to(detector.device)
        cost = count_cost(network, example)
        stages = detector_stages(detector, image, options.runs, options.warmup, options.encoding)
        peak_mb = {"after_batch_1": peak_resident_mb()}
        fps = batch_throughput(detector, image, options.batch_sizes, max(3, options.runs // 4), options.warmup)
        peak_mb[f"after_batch_{max(options.batch_sizes)}"] = peak_resident_mb()
        messages = message_building(detector, image, options.runs, options.warmup)
        matmul = matmul_rate(device=detector.device)
        low_precision = {"bf16": torch.bfloat16, "fp16": torch.float16}.get(options.torch_options.precision)
        if backend == "torch" and low_precision is not None:
            matmul = matmul_rate(device=detector.device, dtype=low_precision)
        rules = compare_rules(RULE_JUNCTION_COUNTS, config.grid_size, options.runs, options.warmup)
        slot_rules = compare_slot_rules(SLOT_RULE_COUNTS, options.runs, options.warmup)
        ablation_rows = ablation(detector, network, image, options.runs, options.warmup) if options.ablation else None
        # A drive (or the given image moved along), for the tracker to see the car move.
        count = min(MAX_NODE_FRAMES, max(2, options.warmup + options.runs))
        frames = (drive_frames(count, options.node_rate) if options.image is None
                  else timing_frames(image, count))
        tracking = node_tracking_stages(detector, frames, options.node_rate, options.runs, options.warmup)
        if options.node and not node_available():
            raise BenchError("--node is not available: the perception node (labcl_ros.tools.node) is not in this "
                             "installation")
        modes = {"on": (True,), "off": (False,), "both": (True, False)}[options.node_tracking] if options.node else ()
        node_runs = {("on" if enabled else "off"): node_latency(
            choice.checkpoint, frames, options.encoding, backend, options.runs, options.warmup, options.node_rate,
            threads, options.fastdds_profile, Path(folder) if throwaway else None, tracking=enabled)
            for enabled in modes}
    junctions = len(detector.detect(image).junctions)
    node = None
    if node_runs:
        # What the node adds over the same work in this process (conversion, detection, and with
        # tracking on the motion estimate and the tracker); both sides ran on the same cores, the
        # node's in another process, so on a busy machine this is rough.
        in_process = stages["image_conversion"].median_ms + stages["detect"].median_ms
        tracked = stages["image_conversion"].median_ms + sum(
            tracking["stages_ms"][name]["median_ms"] for name in ("detect_candidates", "motion", "tracking"))
        for mode, run in node_runs.items():
            run["added_over_detector_median_ms"] = (
                run["closed_loop_ms"]["median_ms"] - (tracked if mode == "on" else in_process)
                if run["backend"] == backend else None)
            run["targets"] = {"fps": ISSUE_TARGETS["node_fps"],
                              "added_median_ms": ISSUE_TARGETS["node_added_median_ms"]}
        # The first run's figures at the top (tracking on, as the node runs by default), every run's by mode.
        node = {**next(iter(node_runs.values())), "by_tracking": node_runs}
    best_batch = max(fps, key=fps.get)
    matmul_precision = options.torch_options.precision if backend == "torch" else "fp32"
    report = {
        "preliminary": PRELIMINARY,
        "model": {"weights": choice.weights, "backbone": config.backbone, "input_size": config.input_size,
                  "grid_size": config.grid_size, "parameters": cost.parameters, "macs": cost.macs,
                  "flops": cost.flops, "gflops": cost.flops / 1e9},
        "backend": detector.backend.describe(),
        "machine": {"cpu": cpu_name(), "platform": platform.platform(), "torch": torch.__version__,
                    "device": str(detector.device), "threads": threads, "cpu_bf16": cpu_supports_bf16(),
                    f"matmul_gflops_{matmul_precision}": matmul.median / 1e9,
                    f"matmul_gflops_{matmul_precision}_best": matmul.best / 1e9},
        "image": {"size": [image.shape[1], image.shape[0]], "encoding": options.encoding,
                  "source": options.image or "synthetic scene (seed 0)",
                  "junctions_found": junctions},
        "stages_ms": {name: timing.as_dict() for name, timing in stages.items()},
        "message_building_ms": messages.as_dict() if isinstance(messages, Timing) else messages,
        "tracking_stages": tracking,
        "fps": {"batch_1": 1e3 / stages["detect"].median_ms, "by_batch": {str(k): v for k, v in fps.items()},
                "best_batch": best_batch, "best_batch_fps": fps[best_batch]},
        "forward_vs_matmul_bound": {
            "precision": matmul_precision,
            "bound_ms": cost.flops / matmul.median * 1e3,
            "forward_median_ms": stages["forward"].median_ms,
            "ratio": stages["forward"].median_ms / (cost.flops / matmul.median * 1e3),
            # Fastest forward against the fastest matmul: the estimate for a quiet machine.
            "ratio_best_runs": stages["forward"].min_ms / (cost.flops / matmul.best * 1e3),
            "target": ISSUE_TARGETS["forward_vs_matmul_bound"],
        },
        "rules_vs_reference": rules,
        "slot_rules": slot_rules,
        "ablation": ablation_rows,
        "node": node if node is not None else "not run (pass --node)",
        # ru_maxrss only grows: the first figure is the model and detection at batch 1 alone.
        "peak_resident_mb": {**peak_mb, "end_of_benchmark": peak_resident_mb()},
    }
    if detector.device.type == "cuda" and (config.backbone, config.input_size) == ("resnet50", 512):
        report["paper_rtx4090_ms"] = {"paper": PAPER_RESNET50_512_MS, "detect_median_ms": stages["detect"].median_ms}
    return report


def run_training_bench(config_path: Path, steps: int, warmup: int, threads: int | None = None) -> dict[str, Any]:
    """The training step of `config_path`, its fast path against the fp32 reference step."""
    from labcl_ros.harness.training import time_training_steps
    from labcl_ros.training.config import load_train_config

    if threads:
        torch.set_num_threads(threads)
    if not config_path.is_file():
        raise BenchError(f"{config_path}: training config not found (run from the repository root, "
                         "or pass --train-config)")
    timing = time_training_steps(load_train_config(config_path), steps=steps, warmup=warmup)
    return {
        "preliminary": PRELIMINARY,
        "machine": {"cpu": cpu_name(), "threads": torch.get_num_threads(), "cpu_bf16": cpu_supports_bf16()},
        "train": {"config": str(config_path), **timing.summary(), "target_speedup": ISSUE_TARGETS["train_speedup"]},
    }


