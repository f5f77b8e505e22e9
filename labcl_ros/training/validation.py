"""Per-epoch validation with the Detector's own steps (input resize, `LaBCLNet.predict`,
`decode_junctions`, `infer_slots`) scored by the PS2.0 protocol of `labcl_ros.evaluation`."""

from __future__ import annotations

import numpy as np
import torch

from labcl_ros.config import DetectorConfig
from labcl_ros.decoding import decode_junctions
from labcl_ros.evaluation import EvalConfig, evaluate_image, summarise
from labcl_ros.model.network import LaBCLNet
from labcl_ros.slots import infer_slots
from labcl_ros.training.data import LoadedSample

METRIC_NAMES = ("junction_precision", "junction_recall", "junction_f1", "slot_precision", "slot_recall", "slot_f1")


def _f1(precision: float | None, recall: float | None) -> float:
    p, r = precision or 0.0, recall or 0.0
    return 2 * p * r / (p + r) if p + r > 0 else 0.0


@torch.no_grad()
def validate(model: LaBCLNet, samples: list[LoadedSample], device: torch.device, batch_size: int = 16,
             detector_config: DetectorConfig | None = None, eval_config: EvalConfig | None = None
             ) -> dict[str, float | int | None]:
    """Precision, recall and F1 of junctions and slots at the detector's operating threshold.
    `samples` hold images already resized to the network input (RGB), as the Detector feeds them."""
    detector_config = detector_config or DetectorConfig()
    eval_config = eval_config or EvalConfig()
    was_training = model.training
    model.eval()
    results = []
    try:
        for start in range(0, len(samples), batch_size):
            chunk = samples[start:start + batch_size]
            batch = torch.from_numpy(np.stack([item.image_rgb for item in chunk])).permute(0, 3, 1, 2)
            predictions = model.predict(batch.to(device)).float().cpu().numpy()
            for item, prediction in zip(chunk, predictions):
                junctions = decode_junctions(prediction, detector_config.decode)
                width, height = item.image_size
                metres_per_unit = detector_config.geometry.metres_per_pixel * (width + height) / 2.0
                slots = infer_slots(junctions, detector_config.slots, metres_per_unit)
                results.append(evaluate_image(item.sample.image_path.name, junctions, slots.pairs, slots.score,
                                              item.truth, eval_config, item.sample.category))
    finally:
        model.train(was_training)
    summary = summarise(results, eval_config.score_threshold)
    metrics: dict[str, float | int | None] = {"val_images": len(results)}
    for kind, name in ((summary.junctions, "junction"), (summary.slots, "slot")):
        point = kind.operating
        metrics[f"{name}_precision"] = point.precision
        metrics[f"{name}_recall"] = point.recall
        metrics[f"{name}_f1"] = _f1(point.precision, point.recall)
        metrics[f"{name}_labels"] = kind.num_labels
    return metrics


def selection_score(metrics: dict) -> float:
    """Slot F1 when the validation data has slots, junction F1 otherwise."""
    return float(metrics["slot_f1"] if metrics.get("slot_labels") else metrics["junction_f1"])
