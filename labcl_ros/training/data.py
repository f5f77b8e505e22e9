"""Training and validation data: PS2.0 samples, three random views per image with grid targets,
class frequencies q_k, and an epoch-aware sampler that makes every view a function of
(seed, epoch, image) alone, so runs repeat exactly and resume mid-epoch with any worker count.
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import TypeVar

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset, DistributedSampler, Sampler

from labcl_ros.data.dataset import Sample, find_samples, load_sample, load_samples, make_grid_targets
from labcl_ros.data.labels import GroundTruth
from labcl_ros.data.paint import paint_contrast
from labcl_ros.data.psdet import (
    CANVAS,
    DEFAULT_VAL_DRIVES,
    STRIP_HEIGHT,
    STRIP_WIDTH,
    StripSample,
    find_strips,
    load_strips,
    split_by_drive,
    spread_evenly,
    spread_per_drive,
    strip_offset,
    strip_truth,
    to_canvas,
)
from labcl_ros.data.pseudo_labels import paint_directions, side_normal
from labcl_ros.model.network import ModelConfig
from labcl_ros.structures import SHAPE_L, Junctions
from labcl_ros.training.augment import labelled_cells, photometric, random_strip_view, random_view, view_affine
from labcl_ros.training.config import DataSource, LossConfig, TrainConfig

S = TypeVar("S", Sample, StripSample)


@dataclass
class LoadedSample:
    sample: Sample | StripSample
    image_rgb: np.ndarray | None  # cached (downscaled) image, or None to read it each time
    truth: GroundTruth
    image_size: tuple[int, int]  # (width, height) of the original file, or of the canvas
    # A PSDet strip is cached as the canvas columns it covers: the band's first column in the
    # cached canvas (the rest of the canvas is black and rebuilt on use).
    band: int | None = None
    own_size: bool = False  # a PSDet strip cached and trained at its own size, not in a canvas
    # (x0, y0, x1, y1), normalised: where the labels speak; outside it an unlabelled cell is unknown.
    label_window: tuple[float, float, float, float] | None = None


def strip_view_width(model: ModelConfig) -> int:
    """Width of a strip's own-size view: the strip at the canvas's scale, rounded up to whole cells."""
    cells = math.ceil(model.input_size * STRIP_WIDTH / CANVAS / model.output_stride)
    return cells * model.output_stride


def view_size(item: LoadedSample, model: ModelConfig) -> tuple[int, int]:
    """(width, height) of the item's training views: the square input, or a strip's narrow view."""
    width = strip_view_width(model) if item.own_size else model.input_size
    return width, model.input_size


def view_grid(item: LoadedSample, model: ModelConfig) -> tuple[int, int]:
    """(columns, rows) of the item's training grid."""
    width, height = view_size(item, model)
    return width // model.output_stride, height // model.output_stride


@dataclass
class DataSplits:
    train: list[LoadedSample]  # every source's images, source after source
    val: list[LoadedSample]  # PS2.0-format validation images (PS2.0 protocol)
    skipped: list[str]  # "path: reason" of every file left out
    val_source: str  # where the validation images come from
    source_sizes: list[int] = field(default_factory=list)  # training images per source, in order
    val_strips: list[LoadedSample] = field(default_factory=list)  # PSDet validation canvases (positions)
    # The sources that loaded, in order, each with the folder it was read from as its path.
    sources: list[DataSource] = field(default_factory=list)
    left_out: list[str] = field(default_factory=list)  # one line per optional source not found


def strips_per_drive(items: list[LoadedSample]) -> dict[str, int]:
    """How many strips of each PSDet drive loaded: what trained, after the skipped files."""
    counts: dict[str, int] = {}
    for item in items:
        if isinstance(item.sample, StripSample):
            counts[item.sample.drive] = counts.get(item.sample.drive, 0) + 1
    return dict(sorted(counts.items()))


def strip_directions(items: list[LoadedSample]) -> dict[str, int]:
    """How many PSDet training junctions carry a (pseudo-labelled) direction, of how many."""
    strips = [item for item in items if isinstance(item.sample, StripSample)]
    return {"with_direction": sum(int(np.isfinite(item.truth.junctions.direction).sum()) for item in strips),
            "junctions": sum(len(item.truth.junctions) for item in strips)}


def _cache(image_bgr: np.ndarray, side: int | None) -> np.ndarray:
    """RGB, resized to side x side as the Detector resizes (labels are normalised, so they hold)."""
    rgb = image_bgr[..., ::-1]
    if side is not None and rgb.shape[:2] != (side, side):
        rgb = cv2.resize(rgb, (side, side), interpolation=cv2.INTER_AREA)
    return np.ascontiguousarray(rgb)


def usable_cpus() -> int:
    """The cores this process may run on (its affinity, where the system has one)."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def _load_in_threads(samples: Sequence[S], load_one: Callable[[S], tuple[list[LoadedSample], list[str]]]
                     ) -> tuple[list[LoadedSample], list[str]]:
    """`load_one` of every sample on the usable cores, in the samples' order: decoding, resizing and
    the array work release the GIL. Each keeps only its (downscaled) cache, never the full image."""
    items: list[LoadedSample] = []
    skipped: list[str] = []
    with ThreadPoolExecutor(max_workers=usable_cpus()) as pool:
        for loaded, bad in pool.map(load_one, samples):
            items += loaded
            skipped += bad
    return items, skipped


def _load(samples: list[Sample], side: int | None, keep_images: bool) -> tuple[list[LoadedSample], list[str]]:
    def load_one(sample: Sample) -> tuple[list[LoadedSample], list[str]]:
        loaded, bad = load_samples([sample])
        return [LoadedSample(s, _cache(image, side) if keep_images else None, truth, (image.shape[1], image.shape[0]))
                for s, image, truth in loaded], bad

    return _load_in_threads(samples, load_one)


def _load_strips(samples: list[StripSample], side: int, layout: str, pseudo_directions: bool = False
                 ) -> tuple[list[LoadedSample], list[str]]:
    """Strips cached by `layout`: "canvas", in their canvas resized to side x side; "band", the
    same keeping only the covered columns (a third of the memory), which `canvas_image` puts back
    in place; "own_size", the strip alone, `side` rows tall. With `pseudo_directions` the
    junctions get the directions read from the paint (NaN where unsure)."""
    def load_one(sample: StripSample) -> tuple[list[LoadedSample], list[str]]:
        loaded, bad = load_strips([sample])
        items = []
        for s, image, points in loaded:
            directions = paint_directions(image, points, side_normal(s.side)) if pseudo_directions else None
            if layout == "own_size":
                width = round(STRIP_WIDTH * side / STRIP_HEIGHT)
                strip = cv2.resize(image[..., ::-1], (width, side), interpolation=cv2.INTER_AREA)
                items.append(LoadedSample(s, np.ascontiguousarray(strip), strip_truth(points, directions),
                                          (STRIP_WIDTH, STRIP_HEIGHT), own_size=True))
                continue
            canvas, truth = to_canvas(image, points, s.side, directions)
            cached = _cache(canvas, side)
            band = None
            if layout == "band":
                # One column of margin each side keeps the pixels that INTER_AREA blends with black.
                offset = strip_offset(s.side)
                band = max(0, math.floor(offset * side / CANVAS) - 1)
                stop = min(side, math.ceil((offset + STRIP_WIDTH) * side / CANVAS) + 1)
                cached = np.ascontiguousarray(cached[:, band:stop])
            items.append(LoadedSample(s, cached, truth, (CANVAS, CANVAS), band))
        return items, bad

    return _load_in_threads(samples, load_one)


def canvas_image(item: LoadedSample, side: int) -> np.ndarray:
    """The cached image, with a strip's band put back into its black side x side canvas."""
    if item.band is None:
        return item.image_rgb
    canvas = np.zeros((side, side, 3), dtype=np.uint8)
    canvas[:, item.band:item.band + item.image_rgb.shape[1]] = item.image_rgb
    return canvas


def has_testing_split(root: str | Path) -> bool:
    return (Path(root) / "testing" / "all").is_dir()


def load_splits(root: str | Path, config: TrainConfig, with_validation: bool = True) -> DataSplits:
    """Training images (first `max_images` by name) and validation images of one PS2.0-layout
    folder: the testing split, or a seeded held-out share of the training images when the data
    has none. Without `with_validation` (DDP ranks other than 0) the validation images are not loaded."""
    source = DataSource(str(root), max_images=config.max_images, max_val_images=config.max_val_images)
    return load_sources([source], config, with_validation)


def load_sources(sources: list[DataSource], config: TrainConfig, with_validation: bool = True) -> DataSplits:
    """Every source's training and validation images, each read from the first of its folders that
    exists; a source without usable training images, or a required one with no folder, is an error."""
    train: list[LoadedSample] = []
    val: list[LoadedSample] = []
    val_strips: list[LoadedSample] = []
    skipped: list[str] = []
    sizes, described, used, left_out = [], [], [], []
    for source in sources:
        path = source.existing_path()
        tried = ", ".join((source.path, *source.fallback_paths))
        if path is None and source.optional:
            left_out.append(f"data: left out the optional source {tried} (no such folder)")
            continue
        if path is None:
            raise FileNotFoundError(f"data: no folder of the source {tried} exists")
        source = dataclasses.replace(source, path=path, fallback_paths=[])
        if source.format == "psdet":
            part, part_val, bad = _psdet_source(source, config, with_validation)
            val_strips += part_val
            described.append(f"{len(part_val)} PSDet strips of {source.path}")
        else:
            part, part_val, bad, where = _ps2_source(source, config, with_validation)
            val += part_val
            described.append(f"{len(part_val)} {where} images of {source.path}")
        skipped += bad
        if not part:
            raise ValueError(f"{source.path}: no usable training images ({len(bad)} skipped)")
        train += part
        sizes.append(len(part))
        used.append(source)
    if not used:
        raise FileNotFoundError(f"data: none of the sources exists ({'; '.join(left_out)})")
    return DataSplits(train, val, skipped, "; ".join(described), sizes, val_strips, used, left_out)


def _ps2_source(source: DataSource, config: TrainConfig, with_validation: bool
                ) -> tuple[list[LoadedSample], list[LoadedSample], list[str], str]:
    root = source.path
    train_index = find_samples(root, "training")
    skipped = list(train_index.skipped)
    samples = train_index.samples
    if has_testing_split(root):
        val_index = find_samples(root, "testing")
        val_samples, val_source = val_index.samples, "testing"
        skipped += val_index.skipped
    else:
        order = np.random.default_rng(config.seed).permutation(len(samples))
        held = max(1, round(config.val_fraction * len(samples))) if len(samples) > 1 else 0
        val_samples = [samples[i] for i in sorted(order[:held])]
        samples = [samples[i] for i in sorted(order[held:])]
        val_source = "held-out training"
    if source.max_images is not None:
        samples = samples[: source.max_images]
    if source.max_val_images is not None:
        val_samples = val_samples[: source.max_val_images]
    side = round(config.model.input_size * config.cache_scale)
    train, bad = _load(samples, side, config.cache_images)
    skipped += bad
    if source.unlabelled_border:
        border = source.unlabelled_border
        for item in train:
            item.label_window = (border, border, 1.0 - border, 1.0 - border)
    # Validation images are always kept, at the network's input size as the Detector feeds them.
    val, bad = _load(val_samples if with_validation else [], config.model.input_size, True)
    skipped += bad
    return train, val, skipped, val_source


def _psdet_source(source: DataSource, config: TrainConfig, with_validation: bool
                  ) -> tuple[list[LoadedSample], list[LoadedSample], list[str]]:
    """Split by drive, never by frame: whole drives are held out for validation."""
    index = find_strips(source.path)
    train_samples, val_samples = split_by_drive(index.samples, source.val_drives or DEFAULT_VAL_DRIVES)
    train_samples = spread_evenly(train_samples, source.max_images)
    val_samples = spread_per_drive(val_samples, source.max_val_images)
    train, bad = _load_strips(train_samples, round(config.model.input_size * config.cache_scale),
                              "own_size" if source.own_size else "band", source.pseudo_directions)
    skipped = list(index.skipped) + bad
    val, bad = _load_strips(val_samples if with_validation else [], config.model.input_size, "canvas")
    return train, val, skipped + bad


def class_frequencies(samples: list[LoadedSample], model: ModelConfig) -> dict[str, list[float]]:
    """q_k counted once over the training set on the grid each image trains on: background vs
    junction over the cells that teach it (all but an unlabelled border's, counted on the whole
    image), T vs L over the junction cells whose label gives the shape (a class never seen is given
    one cell so log q stays finite)."""
    junction_cells = shaped_cells = l_cells = cells = 0
    for item in samples:
        grid = view_grid(item, model)
        targets = make_grid_targets(item.truth.junctions, grid)
        mask = targets.junction > 0
        if item.label_window is None:
            cells += grid[0] * grid[1]
        else:
            size = view_size(item, model)
            whole = view_affine(item.image_size, size, 0.0, (0.0, 0.0, *item.image_size))
            labelled = labelled_cells(whole, item.image_size, size, grid, item.label_window) > 0
            cells += int((labelled | mask).sum())  # a labelled junction always teaches
        junction_cells += int(mask.sum())
        with_shape = mask & (targets.shape_known > 0)
        shaped_cells += int(with_shape.sum())
        l_cells += int((targets.shape[with_shape] == SHAPE_L).sum())
    junction_cells = min(max(junction_cells, 1), cells - 1)
    shaped_cells = max(shaped_cells, 2)
    l_cells = min(max(l_cells, 1), shaped_cells - 1)
    q_id = junction_cells / cells
    q_l = l_cells / shaped_cells
    return {"id": [1.0 - q_id, q_id], "shape": [1.0 - q_l, q_l]}


TARGET_NAMES = ("junction", "shape", "offset", "direction", "shape_known", "direction_known", "labelled", "weight")


def faint_paint_weights(image: np.ndarray, junctions: Junctions, loss: LossConfig) -> np.ndarray | None:
    """Per-junction loss weights of a view: `loss.faint_paint_weight` where the paint contrast in
    the view (as the network sees it, after the colour jitter and blur) is under
    `loss.faint_paint_contrast` grey levels, 1 elsewhere; None when the option is off."""
    if loss.faint_paint_weight == 1.0:
        return None
    faint = paint_contrast(image, junctions) < loss.faint_paint_contrast
    return np.where(faint, loss.faint_paint_weight, 1.0)


class ViewDataset(Dataset):
    """Indexed by (epoch, image); yields `views` augmented views with their grid targets."""

    def __init__(self, samples: list[LoadedSample], config: TrainConfig, views: int) -> None:
        self.samples = samples
        self.config = config
        self.views = views
        self.side = round(config.model.input_size * config.cache_scale)
        self.colour = photometric  # swappable, as `Objective.contrastive_loss` is, for labcl_bench --train

    def __len__(self) -> int:
        return len(self.samples)

    def image(self, item: LoadedSample) -> np.ndarray:
        if item.image_rgb is not None:
            return canvas_image(item, self.side)
        image, _ = load_sample(item.sample)
        return _cache(image, self.side)

    def __getitem__(self, key: tuple[int, int]) -> dict[str, torch.Tensor]:
        epoch, index = key
        rng = np.random.default_rng([self.config.seed, epoch, index])
        item = self.samples[index]
        image = self.image(item)
        model = self.config.model
        width, height = view_size(item, model)
        grid = view_grid(item, model)
        images, targets = [], []
        for _ in range(self.views):
            if item.own_size:
                view = random_strip_view(image, item.truth.junctions, (width, height), rng, self.config.augment,
                                         self.colour)
            else:
                view = random_view(image, item.truth.junctions, width, rng, self.config.augment, self.colour)
            target = make_grid_targets(view.junctions, grid,
                                       faint_paint_weights(view.image, view.junctions, self.config.loss))
            if item.label_window is not None:
                window = labelled_cells(view.affine, (image.shape[1], image.shape[0]), (width, height), grid,
                                        item.label_window)
                target.labelled = np.maximum(window, target.junction)  # a labelled junction always teaches
            images.append(view.image)
            targets.append(target)
        batch = {"images": torch.from_numpy(np.stack(images)).permute(0, 3, 1, 2)}  # (V, 3, H, W) uint8 RGB
        for name in TARGET_NAMES:
            batch[name] = torch.from_numpy(np.stack([getattr(t, name) for t in targets]))
        return batch


class EpochSampler(Sampler):
    """This rank's share of a DistributedSampler permutation, as (epoch, index) keys, starting
    `start` samples into the epoch (to resume mid-epoch)."""

    def __init__(self, size: int, seed: int, rank: int = 0, world_size: int = 1) -> None:
        self.size, self.seed, self.rank, self.world_size = size, seed, rank, world_size
        self.epoch = 0
        self.start = 0

    def set_epoch(self, epoch: int, start: int = 0) -> None:
        self.epoch, self.start = epoch, start

    def indices(self) -> list[int]:
        sampler = DistributedSampler(range(self.size), num_replicas=self.world_size, rank=self.rank,
                                     shuffle=True, seed=self.seed)
        sampler.set_epoch(self.epoch)
        return list(sampler)

    def __len__(self) -> int:
        return len(self.indices()) - self.start

    def __iter__(self) -> Iterator[tuple[int, int]]:
        return iter([(self.epoch, i) for i in self.indices()[self.start:]])


class MixedSampler(EpochSampler):
    """Draws from several sources by weight: each draw picks a source with probability weight /
    sum of weights, then that source's next image in a per-epoch permutation (so a source's images
    come round evenly). With `group` > 1 a source is picked for `group` consecutive draws at a
    time: batch size x world size makes every rank's batch one source's. Keys are (epoch, index
    into the concatenated sources); the whole epoch is a function of (seed, epoch), so resuming
    mid-epoch repeats it exactly."""

    def __init__(self, sizes: list[int], weights: list[float], draws: int, seed: int, rank: int = 0,
                 world_size: int = 1, group: int = 1) -> None:
        super().__init__(sum(sizes), seed, rank, world_size)
        if len(sizes) != len(weights) or not sizes or min(sizes) < 1:
            raise ValueError(f"one positive size per weight needed, got sizes {sizes} and weights {weights}")
        self.sizes = list(sizes)
        self.weights = np.asarray(weights, dtype=np.float64) / float(np.sum(weights))
        self.group = max(1, group)
        self.draws = -(-draws // self.group) * self.group  # whole groups, so no batch mixes sources
        self.offsets = np.concatenate([[0], np.cumsum(sizes)[:-1]])

    def indices(self) -> list[int]:
        rng = np.random.default_rng([self.seed, self.epoch])
        groups = -(-self.draws // self.group)
        per_draw = np.repeat(rng.choice(len(self.sizes), size=groups, p=self.weights), self.group)[: self.draws]
        keys = np.empty(self.draws, dtype=np.int64)
        for source, size in enumerate(self.sizes):
            where = np.nonzero(per_draw == source)[0]
            rounds = -(-len(where) // size)  # whole permutations needed
            order = np.concatenate([rng.permutation(size) for _ in range(max(rounds, 1))])[: len(where)]
            keys[where] = self.offsets[source] + order
        # This rank's share, padded as DistributedSampler pads, so every rank steps alike.
        per_rank = -(-self.draws // self.world_size)
        keys = np.resize(keys, per_rank * self.world_size)
        return keys[self.rank::self.world_size].tolist()
