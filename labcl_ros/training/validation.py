"""Per-epoch validation with the Detector's own steps (input resize, `LaBCLNet.predict`,
`decode_junctions`, `infer_slots`) scored by the PS2.0 protocol of `labcl_ros.evaluation`, and
PSDet strips scored by junction position."""

from __future__ import annotations

import numpy as np
import torch

from labcl_ros.config import DetectorConfig
from labcl_ros.data.psdet import from_canvas
from labcl_ros.decoding import decode_junctions
from labcl_ros.detector import image_slots
from labcl_ros.evaluation import EvalConfig, PositionConfig, evaluate_image, match_positions, summarise
from labcl_ros.evaluation.positions import summarise_positions
from labcl_ros.evaluation.report import f1_score
from labcl_ros.model.network import LaBCLNet
from labcl_ros.training.data import LoadedSample


@torch.no_grad()
def validate(model: LaBCLNet, samples: list[LoadedSample], device: torch.device, batch_size: int = 16,
             detector_config: DetectorConfig | None = None, eval_config: EvalConfig | None = None
             ) -> dict[str, float | int | None]:
    """Precision, recall and F1 of junctions and slots at the detector's operating threshold.
    `samples` hold images already resized to the network input (RGB), as the Detector feeds them."""
    detector_config = detector_config or DetectorConfig()
    eval_config = eval_config or EvalConfig()
    results = []
    for item, prediction in zip(samples, _predict(model, samples, device, batch_size)):
        junctions = decode_junctions(prediction, detector_config.decode)
        slots = image_slots(junctions, item.image_size, detector_config)
        results.append(evaluate_image(item.sample.image_path.name, junctions, slots.pairs, slots.score,
                                      item.truth, eval_config, item.sample.category))
    summary = summarise(results, eval_config.score_threshold)
    metrics: dict[str, float | int | None] = {"val_images": len(results)}
    for kind, name in ((summary.junctions, "junction"), (summary.slots, "slot")):
        point = kind.operating
        metrics[f"{name}_precision"] = point.precision
        metrics[f"{name}_recall"] = point.recall
        metrics[f"{name}_f1"] = f1_score(point) or 0.0  # undefined counts as 0 for the best epoch
        metrics[f"{name}_labels"] = kind.num_labels
    return metrics


@torch.no_grad()
def validate_strips(model: LaBCLNet, samples: list[LoadedSample], device: torch.device, batch_size: int = 16,
                    detector_config: DetectorConfig | None = None) -> dict[str, float | int | None]:
    """Position-only precision, recall and F1 of PSDet strips (canvases at the network input),
    scored as `labcl_eval --psdet` scores them: 10 px in the strip's 600 px frame, band left out."""
    detector_config = detector_config or DetectorConfig()
    position_config = PositionConfig(boundary=detector_config.decode.boundary)
    results = []
    for item, prediction in zip(samples, _predict(model, samples, device, batch_size)):
        junctions = decode_junctions(prediction, detector_config.decode)
        side = item.sample.side
        predicted = np.stack(from_canvas(junctions.x, junctions.y, side), axis=1)
        labelled = np.stack(from_canvas(item.truth.junctions.x, item.truth.junctions.y, side), axis=1)
        results.append(match_positions(predicted, junctions.score, labelled, position_config,
                                       item.sample.image_path.name, item.sample.drive))
    point = summarise_positions(results, detector_config.decode.score_threshold).junctions.operating
    return {"strip_images": len(results), "strip_precision": point.precision, "strip_recall": point.recall,
            "strip_f1": f1_score(point) or 0.0}


def _predict(model: LaBCLNet, samples: list[LoadedSample], device: torch.device, batch_size: int
             ) -> list[np.ndarray]:
    """Packed maps of images already at the network input, in eval mode."""
    was_training = model.training
    model.eval()
    maps = []
    try:
        for start in range(0, len(samples), batch_size):
            chunk = samples[start:start + batch_size]
            batch = torch.from_numpy(np.stack([item.image_rgb for item in chunk])).permute(0, 3, 1, 2)
            maps.extend(model.predict(batch.to(device)).float().cpu().numpy())
    finally:
        model.train(was_training)
    return maps


def selection_score(metrics: dict) -> float:
    """The mean over the validation sets: slot F1 where PS2.0-format data has slots (junction F1
    where it has none), and the position F1 of PSDet strips."""
    scores = []
    if "junction_f1" in metrics:
        scores.append(metrics["slot_f1"] if metrics.get("slot_labels") else metrics["junction_f1"])
    if "strip_f1" in metrics:
        scores.append(metrics["strip_f1"])
    return float(np.mean(scores))
