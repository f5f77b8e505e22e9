"""Evaluation runs over a dataset, behind `labcl_eval`: detect a PS2.0-layout folder with the
`Detector` and score every image with the PS2.0 protocol; detect PSDet strips in the canvas and
score junction positions only; read junction directions from the paint (no model) and score them
against the labels or count their coverage.

Detection decodes down to the sweep floor so one pass serves the whole precision-recall curve;
at and above the operating threshold the scored slots are the node's (`scored_slots`). Bad or
missing files are reported as "path: reason" and skipped; a run that cannot start, or scores
nothing, raises `EvalError` with one message.

The detector module (torch) is imported only where a run detects, so that scoring prediction
files (labcl_ros.evaluation.prediction_files) never loads torch. No ROS imports.
"""

from __future__ import annotations

import dataclasses
import sys
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, TypeVar

import numpy as np
from tqdm import tqdm

from labcl_ros.config import DetectorConfig
from labcl_ros.data.dataset import SampleIndex, find_samples, load_samples, split_dir
from labcl_ros.data.labels import prediction_dict, write_json
from labcl_ros.data.psdet import (
    DEFAULT_VAL_DRIVES,
    StripSample,
    find_strips,
    from_canvas,
    load_strips,
    split_by_drive,
    spread_per_drive,
    to_canvas,
)
from labcl_ros.data.pseudo_labels import paint_directions, side_normal
from labcl_ros.evaluation.matching import EvalConfig
from labcl_ros.evaluation.metrics import ImageResult, evaluate_image
from labcl_ros.evaluation.positions import PositionConfig, PositionResult, match_positions
from labcl_ros.evaluation.pseudo_labels import (
    DirectionLabelScore,
    labelled_directions,
    matched_against_pseudo_labels,
)
from labcl_ros.structures import Slots

if TYPE_CHECKING:
    from labcl_ros.detector import Detection, Detector

T = TypeVar("T")


class EvalError(RuntimeError):
    """A problem with an evaluation's input that ends the run with one message."""


class ShippedModelError(EvalError):
    """The shipped model, taken because no checkpoint was named, cannot be loaded; a command can
    say how to name another."""


@dataclass(frozen=True)
class DetectorOptions:
    """The Detector a run detects with: `checkpoint` None is the shipped model; `device` and
    `backend` as the node's parameters; `batch_size` images per forward pass."""

    checkpoint: Path | None = None
    device: str = "auto"
    backend: str = "auto"
    batch_size: int = 8


@dataclass(frozen=True)
class ModelUsed:
    """What a run detected with, as its summary names it."""

    checkpoint: Path
    device: str
    backend: str


@dataclass
class ImageRun:
    """A detected PS2.0-layout dataset: a result per scored image, the skipped files ("path: reason")."""

    results: list[ImageResult]
    skipped: list[str]
    model: ModelUsed


@dataclass
class StripSelection:
    """The PSDet strips to score, the files skipped while finding them, the drives asked for (sorted)."""

    samples: list[StripSample]
    skipped: list[str]
    drives: list[str]


@dataclass
class StripRun:
    """Detected PSDet strips: a position result per strip, the directions of the matched junctions
    against the paint's ('all' first, then a row per drive), the skipped files, the band used."""

    results: list[PositionResult]
    directions: list[DirectionLabelScore]
    skipped: list[str]
    model: ModelUsed
    position_config: PositionConfig


def chunks(items: Sequence[T], size: int) -> Iterator[Sequence[T]]:
    for start in range(0, len(items), size):
        yield items[start:start + size]


def _all_first(groups: dict[str | None, DirectionLabelScore]) -> list[DirectionLabelScore]:
    """The 'all' row, then a row per named group (images without a category have none)."""
    return [groups.pop("all")] + [groups[name] for name in sorted(name for name in groups if name)]


def sample_index(root: Path, split: str, max_images: int | None = None) -> SampleIndex:
    """The labelled images of a PS2.0-layout split, the first `max_images` by name when capped."""
    index = find_samples(root, split)
    if max_images is not None:
        index.samples = index.samples[:max_images]
    if not index.samples:
        raise EvalError(f"{split_dir(root, split)}: no images with labels found")
    return index


def make_detector(options: DetectorOptions, detector_config: DetectorConfig, sweep_floor: float
                  ) -> tuple[Detector, DetectorConfig, ModelUsed]:
    """The Detector decoding down to `sweep_floor` (so the curve reaches below the operating
    threshold), that config, and what it runs."""
    from labcl_ros.detector import Detector, default_model_path  # torch only where a run detects
    from labcl_ros.model.checkpoint import CheckpointError

    checkpoint = options.checkpoint or default_model_path()
    sweep_config = dataclasses.replace(
        detector_config, decode=dataclasses.replace(detector_config.decode, score_threshold=sweep_floor))
    try:
        detector = Detector(checkpoint, sweep_config, device=options.device, backend=options.backend)
    except CheckpointError as exc:
        if options.checkpoint is None:
            raise ShippedModelError(str(exc)) from exc
        raise EvalError(str(exc)) from exc
    except ValueError as exc:  # a bad device
        raise EvalError(str(exc)) from exc
    return detector, sweep_config, ModelUsed(checkpoint, str(detector.device), detector.backend.name)


def scored_slots(detection: Detection, threshold: float, config: DetectorConfig) -> Slots:
    """The node's slots at the operating threshold (indices into all decoded junctions), then the
    floor's slots scoring below it, for the lower part of the curve. The node's are inferred again
    from the junctions above the threshold: a low-scoring junction between two ends would
    otherwise block a slot that the node publishes."""
    from labcl_ros.detector import above_threshold  # torch only where a run detects

    keep = np.nonzero(detection.junctions.score >= threshold)[0]
    node = above_threshold(detection, threshold, config).slots
    low = detection.slots.score < threshold
    return Slots(a=np.concatenate([keep[node.a], detection.slots.a[low]]),
                 b=np.concatenate([keep[node.b], detection.slots.b[low]]),
                 score=np.concatenate([node.score, detection.slots.score[low]]),
                 kind=np.concatenate([node.kind, detection.slots.kind[low]]),
                 polygon=np.concatenate([node.polygon, detection.slots.polygon[low]]))


def detect_and_score(index: SampleIndex, options: DetectorOptions, detector_config: DetectorConfig,
                     config: EvalConfig, predictions_dir: Path) -> ImageRun:
    """Detect every image of `index` in batches and score it against its label. Each image's
    predictions go to `predictions_dir/<stem>.json` as DMPR label JSON with a trailing score, so
    scoring that folder as prediction files gives the same numbers."""
    detector, sweep_config, model = make_detector(options, detector_config, config.sweep_floor)
    predictions_dir.mkdir(parents=True, exist_ok=True)
    skipped = list(index.skipped)
    results: list[ImageResult] = []
    with tqdm(total=len(index.samples), desc="detect", unit="img", disable=None, file=sys.stderr) as progress:
        for batch in chunks(index.samples, options.batch_size):
            loaded, bad = load_samples(list(batch))
            skipped.extend(bad)
            detections = detector.detect_batch([image for _, image, _ in loaded])
            for (sample, image, truth), detection in zip(loaded, detections):
                stem = sample.image_path.stem
                slots = scored_slots(detection, config.score_threshold, sweep_config)
                write_json(predictions_dir / f"{stem}.json",
                           prediction_dict(detection.junctions, slots, detection.image_size))
                results.append(evaluate_image(stem, detection.junctions, slots.pairs, slots.score, truth, config,
                                              sample.category, image))
            progress.update(len(batch))
    return ImageRun(results, skipped, model)


def select_strips(root: Path, drives: list[str] | None = None, max_per_drive: int | None = None
                  ) -> StripSelection:
    """The strips of `drives` (None: the validation drives, ["all"]: every drive found), at most
    `max_per_drive` of each spread evenly over it, since a drive's frames are consecutive."""
    index = find_strips(root)
    if not index.samples:
        raise EvalError(f"{root}: no labelled PSDet strips found ({len(index.skipped)} files skipped)")
    if drives is None:
        wanted = list(DEFAULT_VAL_DRIVES)
    elif drives == ["all"]:
        wanted = sorted({s.drive for s in index.samples})
    else:
        wanted = list(drives)
    try:
        _, selected = split_by_drive(index.samples, wanted)
    except ValueError as exc:
        raise EvalError(str(exc)) from exc
    return StripSelection(spread_per_drive(selected, max_per_drive), list(index.skipped), sorted(set(wanted)))


def detect_and_score_strips(selection: StripSelection, options: DetectorOptions, detector_config: DetectorConfig,
                            config: EvalConfig) -> StripRun:
    """Place each strip in the 600 x 600 canvas beside the ego car, detect there, map the junctions
    back to the strip and score them by position only, the decoder's top and bottom band left
    out; the matched junctions' directions are compared with those read from the paint."""
    position_config = PositionConfig(boundary=detector_config.decode.boundary)
    position_config.validate()
    detector, _, model = make_detector(options, detector_config, config.sweep_floor)
    skipped = list(selection.skipped)
    results: list[PositionResult] = []
    directions: dict[str | None, DirectionLabelScore] = {}
    with tqdm(total=len(selection.samples), desc="detect", unit="strip", disable=None, file=sys.stderr) as progress:
        for batch in chunks(selection.samples, options.batch_size):
            loaded, bad = load_strips(list(batch))
            skipped.extend(bad)
            placed = [to_canvas(image, points, sample.side)[0] for sample, image, points in loaded]
            for (sample, image, points), detection in zip(loaded, detector.detect_batch(placed)):
                u, v = from_canvas(detection.junctions.x, detection.junctions.y, sample.side)
                result = match_positions(np.stack([u, v], axis=1), detection.junctions.score, points,
                                         position_config, f"{sample.drive}/{sample.image_path.stem}", sample.drive)
                results.append(result)
                predicted, pseudo = matched_against_pseudo_labels(
                    result, v, detection.junctions.direction, points[:, 1],
                    paint_directions(image, points, side_normal(sample.side)), position_config,
                    config.score_threshold)
                for group in ("all", sample.drive):
                    directions.setdefault(group, DirectionLabelScore(group)).add(pseudo, predicted)
            progress.update(len(batch))
    if not results:
        raise EvalError(f"no strip could be scored ({len(skipped)} files skipped)")
    return StripRun(results, _all_first(directions), skipped, model, position_config)


def pseudo_directions_against_labels(index: SampleIndex) -> tuple[list[DirectionLabelScore], list[str]]:
    """Directions read from the paint at the labelled junctions against the labels' own, overall
    and per category; and the skipped files. Runs no model."""
    skipped, groups = list(index.skipped), {}
    for sample in index.samples:
        loaded, bad = load_samples([sample])
        skipped += bad
        for _, image, truth in loaded:
            directions = labelled_directions(image, truth.junctions)
            for group in ("all", sample.category):
                groups.setdefault(group, DirectionLabelScore(group)).add(directions, truth.junctions.direction)
    if not groups:
        raise EvalError(f"no image could be read ({len(skipped)} files skipped)")
    return _all_first(groups), skipped


def pseudo_direction_coverage(selection: StripSelection) -> tuple[list[DirectionLabelScore], list[str]]:
    """How many labelled strip junctions get a direction from the paint, overall and per drive
    (PSDet labels carry none to compare with); and the skipped files. Runs no model."""
    skipped, groups = list(selection.skipped), {}
    for sample in selection.samples:
        loaded, bad = load_strips([sample])
        skipped += bad
        for _, image, points in loaded:
            directions = paint_directions(image, points, side_normal(sample.side))
            for group in ("all", sample.drive):
                groups.setdefault(group, DirectionLabelScore(group)).add(directions)
    if not groups:
        raise EvalError(f"no image could be read ({len(skipped)} files skipped)")
    return _all_first(groups), skipped
