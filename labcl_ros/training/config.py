"""Typed training configuration: the model, the augmentations, the losses and the schedule.

`config/train_ps2.yaml` is the paper's recipe and `config/train_cpu.yaml` the model we ship;
both are loaded strictly (unknown keys and wrong types are errors naming the key).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

from labcl_ros.config import ConfigError, from_dict, load_yaml
from labcl_ros.model.network import ModelConfig
from labcl_ros.training.losses import DENOMINATORS


@dataclass
class AugmentConfig:
    """Random view of an image: one affine warp (rotation + resized crop), then photometry."""

    rotation_deg: float = 180.0  # uniform in [-rotation_deg, rotation_deg]
    crop_scale: list[float] = field(default_factory=lambda: [0.7, 1.0])  # crop area / image area
    crop_ratio: list[float] = field(default_factory=lambda: [0.8, 1.25])  # crop width / height
    blur_prob: float = 0.3
    blur_sigma: list[float] = field(default_factory=lambda: [0.1, 1.5])  # pixels of the view
    erase_prob: float = 0.25
    erase_area: list[float] = field(default_factory=lambda: [0.02, 0.1])
    brightness: float = 0.3  # factors uniform in [1 - b, 1 + b]
    contrast: float = 0.3
    saturation: float = 0.3

    def validate(self) -> None:
        _check_pair("crop_scale", self.crop_scale, 0.05, 1.0)
        _check_pair("crop_ratio", self.crop_ratio, 0.1, 10.0)
        _check_pair("blur_sigma", self.blur_sigma, 0.0, 20.0)
        _check_pair("erase_area", self.erase_area, 0.0, 1.0)
        for name in ("blur_prob", "erase_prob", "brightness", "contrast", "saturation"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise ConfigError(f"augment.{name} = {value} is outside [0, 1]")
        if not 0.0 <= self.rotation_deg <= 180.0:
            raise ConfigError(f"augment.rotation_deg = {self.rotation_deg} is outside [0, 180]")


@dataclass
class LossWeights:
    cl_sh: float = 1.0
    cl_id: float = 1.0
    a_id: float = 10.0
    lc_sh: float = 1.0
    lc_id: float = 100.0
    reg: float = 1.0


@dataclass
class LossConfig:
    weights: LossWeights = field(default_factory=LossWeights)
    temperature: float = 0.1
    # The paper's ablation switches. Hard negatives and attraction act only with `contrastive`;
    # contrastive off is the baseline: one view, detection losses only.
    contrastive: bool = True
    hard_negatives: bool = True
    further_attraction: bool = True
    hard_negative_fraction: float = 0.02  # of the minibatch's background cells, into M_B
    bank_size: int = 256  # entries of M_J and of M_B
    # None contrasts every cell (the paper); a number samples that many background anchors per
    # minibatch (all junction cells are kept) when the similarity matrix does not fit.
    background_anchors: int | None = None
    # The contrastive denominator (see labcl_ros.training.losses): "bcl", BCL's reference code,
    # which leaves the anchor out of its own class's term, or "printed", eq. 1 and 2 as printed.
    denominator: str = "bcl"
    # L_LC_id weighs a junction cell this many times where its paint, as the view shows it, stands
    # fewer than `faint_paint_contrast` grey levels over the ground (labcl_ros.data.paint): worn,
    # faint paint is most of what the detector misses. 1 weighs every cell alike.
    faint_paint_weight: float = 1.0
    faint_paint_contrast: float = 20.0

    def validate(self) -> None:
        if self.denominator not in DENOMINATORS:
            raise ConfigError(f"loss.denominator must be one of {', '.join(DENOMINATORS)}, got {self.denominator!r}")
        if not self.temperature > 0:
            raise ConfigError(f"loss.temperature must be positive, got {self.temperature}")
        if not 0.0 <= self.hard_negative_fraction <= 1.0:
            raise ConfigError(f"loss.hard_negative_fraction = {self.hard_negative_fraction} is outside [0, 1]")
        if self.bank_size < 0:
            raise ConfigError(f"loss.bank_size must be >= 0, got {self.bank_size}")
        if not self.faint_paint_weight > 0:
            raise ConfigError(f"loss.faint_paint_weight must be positive, got {self.faint_paint_weight}")
        if self.background_anchors is not None and self.background_anchors < 1:
            raise ConfigError(f"loss.background_anchors must be >= 1 or null, got {self.background_anchors}")
        for name, value in dataclasses.asdict(self.weights).items():
            if value < 0:
                raise ConfigError(f"loss.weights.{name} must be >= 0, got {value}")


DATA_FORMATS = ("ps2", "psdet")
STRIP_LAYOUTS = ("canvas", "own_size")


@dataclass
class DataSource:
    """One training dataset of a mixture. "ps2": PS2.0's layout with DMPR labels (PS2.0 itself,
    the synthetic scenes, your own data); "psdet": PSDet strips with position-only labels."""

    path: str  # relative paths are taken from the working directory
    format: str = "ps2"
    weight: float = 1.0  # share of the training draws, against the other sources' weights
    # psdet: drives held out for validation (null: labcl_ros.data.psdet.DEFAULT_VAL_DRIVES).
    val_drives: list[str] | None = None
    max_images: int | None = None  # ps2: the first N by name; psdet: N spread evenly over the drives
    max_val_images: int | None = None  # ps2: the first N; psdet: N per validation drive, spread evenly
    # psdet: directions read from the paint (labcl_ros.data.pseudo_labels) for the training strips;
    # pseudo-labels, not truth, so off unless asked for. Shapes stay unknown either way.
    pseudo_directions: bool = False
    # psdet: "canvas" trains a strip inside the 600 x 600 black canvas it is detected in; "own_size"
    # at its own size, a narrow view and grid (a third of the pixels), in batches of strips only.
    strip_layout: str = "canvas"
    # ps2: the band along each edge, a fraction of the image, where the labels are silent: PS2.0
    # and the synthetic scenes paint junctions there but label none within 40 px of 600 (0.0667).
    # Cells of a view that reach into it, and hold no label, are left out of junction against
    # background and of the contrastive anchors: unlabelled there is not background. 0: off.
    unlabelled_border: float = 0.0
    # Folders read instead, the first that exists, when `path` does not: a data pack in the
    # checkout (labcl_ros.data.psdet_pack) first, the full copy it was made from after it.
    fallback_paths: list[str] = field(default_factory=list)
    # Left out of the run, with a line in the log, when no folder of it exists (the mixture's other
    # sources share its draws); a missing required source is an error.
    optional: bool = False

    @property
    def own_size(self) -> bool:
        return self.format == "psdet" and self.strip_layout == "own_size"

    def existing_path(self) -> str | None:
        """The first of `path` and `fallback_paths` that is a folder, or None."""
        return next((path for path in (self.path, *self.fallback_paths) if Path(path).is_dir()), None)

    def validate(self) -> None:
        if self.format not in DATA_FORMATS:
            raise ConfigError(f"data format must be one of {', '.join(DATA_FORMATS)}, got {self.format!r}")
        if self.strip_layout not in STRIP_LAYOUTS:
            raise ConfigError(f"data strip_layout must be one of {', '.join(STRIP_LAYOUTS)}, got "
                              f"{self.strip_layout!r} for {self.path}")
        if self.strip_layout != "canvas" and self.format != "psdet":
            raise ConfigError(f"data strip_layout {self.strip_layout!r} is for PSDet strips; "
                              f"{self.path} is {self.format}")
        if not self.weight > 0:
            raise ConfigError(f"data weight must be positive, got {self.weight} for {self.path}")
        if not 0.0 <= self.unlabelled_border < 0.5:
            raise ConfigError(f"data unlabelled_border must be in [0, 0.5), got {self.unlabelled_border} "
                              f"for {self.path}")
        if self.unlabelled_border and self.format != "ps2":
            raise ConfigError(f"data unlabelled_border is for PS2.0-format labels; {self.path} is {self.format}")
        for name in ("max_images", "max_val_images"):
            value = getattr(self, name)
            if value is not None and value < 1:
                raise ConfigError(f"data {name} must be >= 1 or null, got {value}")


@dataclass
class TrainConfig:
    model: ModelConfig = field(default_factory=ModelConfig)
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    backbone_weights: str | None = None  # a torchvision ResNet state dict file, or none
    epochs: int = 1000
    batch_size: int = 24  # per process
    lr: float = 1e-3
    # Learning rate x 0.1 at these fractions of the epochs (the paper: 800 and 900 of 1000).
    lr_decay_at: list[float] = field(default_factory=lambda: [0.8, 0.9])
    lr_decay_factor: float = 0.1
    # Learning-rate factors by parameter-name prefix, such as {"backbone.layer3.1.": 10.0} for a
    # block grown by --init, which starts as (near) identity inside a trained network and has
    # everything still to learn. The schedule scales every group alike.
    lr_factors: dict[str, float] = field(default_factory=dict)
    # The scale of a grown block's last batch norm when --init deepens the backbone: 0 starts the
    # network exactly as the model it grew from, but at 0 the scale gets no steady gradient.
    grown_block_scale: float = 0.0
    seed: int = 0
    workers: int = 0
    device: str = "auto"
    # The fast path, on CUDA and on CPUs with AMX: bfloat16 autocast of the network (channels-last
    # activations), the contrastive similarity matmuls from bfloat16 inputs; the rest of the
    # losses stays float32.
    amp: bool = False
    max_images: int | None = None  # first N training images (sorted by name)
    max_val_images: int | None = None
    # Held-out share of the training images when the data has no testing split.
    val_fraction: float = 0.1
    # Keep decoded images in memory, downscaled to `cache_scale` x input size (small datasets).
    cache_images: bool = True
    cache_scale: float = 1.25
    val_every: int = 1  # epochs
    # Datasets to mix; empty means the one folder given on the command line (--data).
    data: list[DataSource] = field(default_factory=list)
    # Steps per epoch when mixing (null: one pass over all training images, in expectation).
    steps_per_epoch: int | None = None
    # Every batch from one source, drawn by the weights batch by batch. Implied when strips train
    # at their own size (their views are narrow and cannot be stacked with square ones).
    batch_by_source: bool = False
    # Validate, keep as best.pt and ship an exponential moving average of the weights with this
    # decay per step (labcl_ros.training.averaging; 0.998 averages over about 500 steps); 0: off.
    ema_decay: float = 0.0

    @property
    def one_source_per_batch(self) -> bool:
        return self.batch_by_source or any(source.own_size for source in self.data)

    def validate(self) -> None:
        for source in self.data:
            source.validate()
        if self.steps_per_epoch is not None and self.steps_per_epoch < 1:
            raise ConfigError(f"steps_per_epoch must be >= 1 or null, got {self.steps_per_epoch}")
        self.model.validate()
        self.augment.validate()
        self.loss.validate()
        for name in ("epochs", "batch_size", "val_every"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name} must be >= 1, got {getattr(self, name)}")
        if not 0.0 <= self.ema_decay < 1.0:
            raise ConfigError(f"ema_decay = {self.ema_decay} is outside [0, 1)")
        if self.workers < 0:
            raise ConfigError(f"workers must be >= 0, got {self.workers}")
        if not self.lr > 0:
            raise ConfigError(f"lr must be positive, got {self.lr}")
        if self.grown_block_scale < 0:
            raise ConfigError(f"grown_block_scale must be >= 0, got {self.grown_block_scale}")
        for prefix, factor in self.lr_factors.items():
            if not factor > 0:
                raise ConfigError(f"lr_factors['{prefix}'] must be positive, got {factor}")
        if any(not 0.0 < f <= 1.0 for f in self.lr_decay_at):
            raise ConfigError(f"lr_decay_at must hold fractions in (0, 1], got {self.lr_decay_at}")
        if not 0.0 < self.val_fraction < 1.0:
            raise ConfigError(f"val_fraction = {self.val_fraction} is outside (0, 1)")
        if self.cache_scale < 1.0:
            raise ConfigError(f"cache_scale must be >= 1, got {self.cache_scale}")
        for name in ("max_images", "max_val_images"):
            value = getattr(self, name)
            if value is not None and value < 1:
                raise ConfigError(f"{name} must be >= 1 or null, got {value}")

    @property
    def decay_epochs(self) -> list[int]:
        """Epoch indices (0-based) after which the learning rate is multiplied by the factor."""
        return sorted({max(1, round(f * self.epochs)) for f in self.lr_decay_at})

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def _check_pair(name: str, value: list[float], lo: float, hi: float) -> None:
    if len(value) != 2 or not lo <= value[0] <= value[1] <= hi:
        raise ConfigError(f"augment.{name} must be [low, high] within [{lo}, {hi}], got {value}")


def train_config_from_dict(data: dict, source: str = "<dict>") -> TrainConfig:
    config = from_dict(TrainConfig, data, source)
    try:
        config.validate()
    except ValueError as exc:
        raise ConfigError(f"{source}: {exc}") from exc
    return config


def load_train_config(path: str | Path) -> TrainConfig:
    return train_config_from_dict(load_yaml(path), str(path))


def recorded_train_config(metadata: dict, source: str) -> TrainConfig:
    """The config a run trained with, as its checkpoint's metadata records it (overrides included)."""
    data = metadata.get("train_config")
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: the checkpoint records no training config; give --config")
    return train_config_from_dict(data, f"{source} (its recorded training config)")
