"""The training loop: views, losses, Adam with step decays, validation, checkpoints, resume.

A checkpoint's `training_state` holds the optimiser, the epoch and step reached, the banks, the
running sums of the epoch, the history, the random states and, with `ema_decay`, the moving
average of the weights, all as tensors, numbers, strings, lists and dicts (it loads with
`torch.load(weights_only=True)`). Every augmentation and every sampled anchor is drawn from
generators seeded by (seed, epoch, image or step), so a resumed run, even one stopped mid-epoch,
continues exactly as the uninterrupted run would have. A run with a time budget that stops
mid-epoch validates there and logs a row for the part of the epoch it trained (its `epoch` a
fraction, `steps` the steps so far); the epoch stays open, so a resume finishes it exactly as well.
"""

from __future__ import annotations

import dataclasses
import math
import random
import signal
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.nn.parallel import DistributedDataParallel
from torch.utils.data import DataLoader
from tqdm import tqdm

from labcl_ros.config import ConfigError
from labcl_ros.cpu_features import cpu_name, cpu_supports_bf16
from labcl_ros.data.dataset import summarise_skipped
from labcl_ros.detector import resolve_device
from labcl_ros.model.backbones import added_blocks
from labcl_ros.model.checkpoint import load_checkpoint, save_checkpoint
from labcl_ros.model.network import TRAINING_ONLY_PREFIXES, LaBCLNet
from labcl_ros.training.averaging import WeightAverage
from labcl_ros.training.budget import TimeBudget
from labcl_ros.training.config import TrainConfig, recorded_train_config
from labcl_ros.training.data import (
    TARGET_NAMES,
    EpochSampler,
    MixedSampler,
    ViewDataset,
    class_frequencies,
    load_sources,
    load_splits,
    strip_directions,
    strips_per_drive,
    usable_cpus,
)
from labcl_ros.training.distributed import (
    DistContext,
    any_rank,
    barrier,
    context_from_environment,
    init_process_group,
)
from labcl_ros.training.history import plot_curves, write_csv
from labcl_ros.training.objective import LOSS_NAMES, Objective
from labcl_ros.training.validation import selection_score, validate, validate_strips

LAST, BEST = "last.pt", "best.pt"
# Validation images per set timed before a budgeted run, to estimate what validating them all costs.
CLOSING_PROBE_IMAGES = 8
PLOT_INTERVAL_S = 60.0  # drawing the curves costs seconds: redraw at most this often, and at the end


class ResumeError(ValueError):
    """A checkpoint that cannot continue this run; the message says why."""


def rng_state() -> dict[str, Any]:
    """Global random states of torch, numpy and Python as checkpoint-safe values."""
    _, keys, pos, has_gauss, cached = np.random.get_state()
    version, internal, gauss = random.getstate()
    state: dict[str, Any] = {
        "torch": torch.get_rng_state(),
        "numpy": {"keys": torch.from_numpy(keys.astype(np.int64)), "pos": int(pos), "has_gauss": int(has_gauss),
                  "cached_gaussian": float(cached)},
        "python": {"version": version, "internal": list(internal), "gauss": gauss},
    }
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict[str, Any]) -> None:
    torch.set_rng_state(state["torch"])
    numpy = state["numpy"]
    np.random.set_state(("MT19937", numpy["keys"].numpy().astype(np.uint32), numpy["pos"], numpy["has_gauss"],
                         numpy["cached_gaussian"]))
    python = state["python"]
    random.setstate((python["version"], tuple(python["internal"]), python["gauss"]))
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def _ignore_interrupts(_: int) -> None:
    """Data-loader workers leave Ctrl-C to the main process, which finishes its step and saves."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def parameter_groups(model: torch.nn.Module, lr: float, factors: dict[str, float]) -> list[dict[str, Any]]:
    """Optimiser groups: the parameters under each prefix of `factors` at lr x its factor (the
    longest matching prefix wins), the rest at lr; a prefix that names no parameter is an error."""
    by_factor: dict[str, list[torch.nn.Parameter]] = {"": []}
    for name, parameter in model.named_parameters():
        prefix = max((p for p in factors if name.startswith(p)), key=len, default="")
        by_factor.setdefault(prefix, []).append(parameter)
    unused = sorted(p for p in factors if p not in by_factor)
    if unused:
        raise ConfigError(f"lr_factors: no parameter falls under {', '.join(map(repr, unused))}")
    return [{"params": params, "lr": lr * factors.get(prefix, 1.0), "lr_factor": factors.get(prefix, 1.0)}
            for prefix, params in by_factor.items() if params]


def _step_generator(seed: int, epoch: int, step: int) -> torch.Generator:
    value = int(np.random.SeedSequence([seed, epoch, step]).generate_state(1, dtype=np.uint64)[0] >> 1)
    return torch.Generator().manual_seed(value)


class Trainer:
    def __init__(self, config: TrainConfig, data_root: str | Path | None, out_dir: str | Path,
                 resume: str | Path | None = None, context: DistContext | None = None,
                 progress: bool = True, init_method: str | None = None,
                 log: Callable[[str], None] | None = None,
                 step_callback: Callable[[Trainer], None] | None = None,
                 init: str | Path | None = None, continue_hint: str | None = None,
                 budget: TimeBudget | None = None) -> None:
        """`data_root`: one PS2.0-layout folder, or None for the config's `data` mixture.
        `init`: start from a model's weights (a fresh run; training-only parts the file lacks
        start from scratch); `resume`: continue a run exactly. `continue_hint`: what the
        interrupted line tells the user to run (a caller that resumes by itself, such as the
        ablation, names its own command); default `--resume` of the checkpoint written.
        `budget`: the wall-clock end of the run (labcl_ros.training.budget); its clock may have
        started before this call, so that loading the data counts."""
        config.validate()
        self.config = config
        self.context = context or context_from_environment()
        self.device = self._device(config.device)
        init_process_group(self.context, self.device, init_method)
        self.out_dir = Path(out_dir)
        self.progress = progress and self.context.is_main
        self._log = log or (lambda text: print(text, file=sys.stderr, flush=True))
        self.step_callback = step_callback
        self.continue_hint = continue_hint
        self.stop_requested = False
        self.budget = budget
        self.steps_this_run = 0
        self._epoch_steps = 0  # steps in the current epoch when it is complete
        self._last_plot = -math.inf

        if data_root is not None:
            self.splits = load_splits(data_root, config, with_validation=self.context.is_main)
            self.data_description = str(data_root)
        elif config.data:
            self.splits = load_sources(config.data, config, with_validation=self.context.is_main)
            self.data_description = ", ".join(f"{s.path} ({s.format}, weight {s.weight:g})"
                                              for s in self.splits.sources)
        else:
            raise ValueError("no training data: give a dataset folder or list sources under 'data' in the config")
        for line in self.splits.left_out:
            self.log(line)
        if self.splits.skipped and self.context.is_main:
            self.out_dir.mkdir(parents=True, exist_ok=True)
            (self.out_dir / "skipped.txt").write_text("".join(f"{line}\n" for line in self.splits.skipped))
            for line in summarise_skipped(self.splits.skipped):
                self.log(f"skipped {line}")
            self.log(f"skipped {len(self.splits.skipped)} files in all, each listed in {self.out_dir / 'skipped.txt'}")
        if any(source.pseudo_directions for source in config.data):
            directions = strip_directions(self.splits.train)
            self.log(f"pseudo-directions: {directions['with_direction']} of {directions['junctions']} PSDet training "
                     "junctions have a direction read from the paint")
        checkpoint = load_checkpoint(resume) if resume else None
        if checkpoint is not None and checkpoint.training_state is None:
            raise ResumeError(f"{resume}: holds no training state (an inference-only model cannot be resumed)")
        if checkpoint is not None and checkpoint.model.config != config.model:
            raise ResumeError(f"{resume}: its model config {checkpoint.model.config} differs from {config.model}")
        # q_k is counted once over the training set and then travels with the checkpoint.
        self.frequencies = (checkpoint.metadata["class_frequencies"] if checkpoint is not None
                            else class_frequencies(self.splits.train, config.model))

        torch.manual_seed(config.seed)
        self.model = LaBCLNet(config.model, config.backbone_weights).to(self.device)
        # bf16 autocast where the hardware does bf16: a CPU without AVX512-BF16 or AMX emulates it,
        # and an AVX2 EPYC ran the light network's step about 10x slower than fp32 (convolution
        # backward falls to a scalar bf16 GEMM). There the rest of the fast path runs in fp32.
        self.bf16 = config.amp and (self.device.type != "cpu" or cpu_supports_bf16())
        if config.amp and not self.bf16:
            self.log(f"amp: {cpu_name()} has no native bf16 (AVX512-BF16 or AMX); the network and the "
                     "contrastive similarities train in fp32")
        if self.bf16:
            # oneDNN's bf16 convolutions run NHWC; on the AMX Xeon the network's step is 1.4x faster.
            self.model.to(memory_format=torch.channels_last)
        # A resumed run keeps the starting model its first part recorded.
        self.init_from = str(init) if init else (checkpoint.metadata.get("init") if checkpoint is not None else None)
        if init and checkpoint is None:
            self._initialise(init)
        # One fused kernel over the parameter tensors instead of a dozen small ops for each: the
        # update of the light network ran 13x faster (1 thread of a busy 2-core EPYC: 32 ms against 2.4).
        self.fused_adam = self.device.type in ("cpu", "cuda")
        self.optimizer = torch.optim.Adam(parameter_groups(self.model, config.lr, config.lr_factors),
                                          fused=self.fused_adam)
        self.objective = Objective(config.loss, self.frequencies, config.model.projector_out, self.device,
                                   self.context, bf16=self.bf16)
        self.dataset = ViewDataset(self.splits.train, config, self.objective.views)
        # A recipe's loader workers are for the machine it was written for: on fewer cores they
        # only compete with the step. Views do not depend on the worker count.
        self.workers = min(config.workers, max(usable_cpus() - 1, 0))
        if self.workers < config.workers:
            self.log(f"data loader: {self.workers} worker processes instead of the config's {config.workers} "
                     f"on {usable_cpus()} usable cores")
        self.sampler = self._sampler()
        self.epoch = 0  # epochs completed
        self.step = 0  # steps completed within the current epoch
        self.global_step = 0
        self.sums: dict[str, float] = {}
        self.history: list[dict[str, Any]] = []
        self.best_score = -1.0
        # Created after --init, so that a fine-tuning run averages from its starting model.
        self.average = WeightAverage(self.model, config.ema_decay) if config.ema_decay else None
        if checkpoint is not None:
            self._restore(checkpoint.model, checkpoint.training_state)
            self.log(f"resumed from {resume} at epoch {self.epoch + 1}, step {self.step}")
            try:  # read as a config: keys added since the run began take the defaults it ran with
                before = recorded_train_config(checkpoint.metadata, str(resume)).to_dict()
            except ConfigError:
                before = checkpoint.metadata.get("train_config") or {}
            changed = sorted(k for k, v in config.to_dict().items() if k in before and before[k] != v)
            if changed:
                self.log(f"note: the resumed run changes {', '.join(changed)}; it no longer repeats the original")
        self.network: torch.nn.Module = self.model
        if self.context.enabled:
            device_ids = [self.device.index] if self.device.type == "cuda" else None
            self.network = DistributedDataParallel(self.model, device_ids=device_ids,
                                                   find_unused_parameters=not config.loss.contrastive)

    def _sampler(self) -> EpochSampler:
        config, context = self.config, self.context
        sizes = self.splits.source_sizes
        if len(sizes) <= 1 and config.steps_per_epoch is None:
            return EpochSampler(len(self.dataset), config.seed, context.rank, context.world_size)
        weights = [source.weight for source in self.splits.sources] if self.splits.sources else [1.0] * len(sizes)
        draws = (config.steps_per_epoch * config.batch_size * context.world_size if config.steps_per_epoch
                 else sum(sizes))
        group = config.batch_size * context.world_size if config.one_source_per_batch else 1
        return MixedSampler(sizes, weights, draws, config.seed, context.rank, context.world_size, group)

    def _initialise(self, path: str | Path) -> None:
        """Weights of another model (the shipped one included) as the starting point."""
        source = load_checkpoint(path)
        wanted, given = self.config.model, source.model.config
        # The network is convolutional: the same weights run at another input size (and grid).
        # A deeper backbone keeps every weight and starts its added blocks at (or, with
        # grown_block_scale, near) identities, so the grown network begins as its source model.
        if dataclasses.replace(given, input_size=wanted.input_size, backbone=wanted.backbone) != wanted:
            raise ResumeError(f"{path}: its model config {given} differs from {wanted}")
        try:
            added = added_blocks(given.backbone, wanted.backbone)
        except ValueError as exc:
            raise ResumeError(f"{path}: {exc}") from exc
        state = {name: value for name, value in source.model.state_dict().items()
                 if source.has_training_parts or not name.startswith(TRAINING_ONLY_PREFIXES)}
        self.model.load_state_dict(state, strict=False)
        self.model.backbone.scale_residuals(added, self.config.grown_block_scale)
        changes = ["all parts" if source.has_training_parts
                   else "inference parts; projectors and prototype makers fresh"]
        if given.input_size != wanted.input_size:
            changes.append(f"input {given.input_size} px -> {wanted.input_size} px, "
                           f"G {given.grid_size} -> {wanted.grid_size}")
        if added:
            start = ("as identity" if not self.config.grown_block_scale
                     else f"near identity (last batch norm at {self.config.grown_block_scale:g})")
            changes.append(f"backbone {given.backbone} -> {wanted.backbone}, {', '.join(added)} added {start}")
        self.log(f"initialised from {path} ({'; '.join(changes)})")

    @staticmethod
    def _device(requested: str) -> torch.device:
        device = resolve_device(requested)
        context = context_from_environment()
        if device.type == "cuda" and context.enabled:
            torch.cuda.set_device(context.local_rank)
            return torch.device("cuda", context.local_rank)
        return device

    def log(self, text: str) -> None:
        if self.context.is_main:
            self._log(text)

    # -- checkpoints ------------------------------------------------------------------------

    def training_state(self) -> dict[str, Any]:
        return {
            "optimizer": self.optimizer.state_dict(),
            "banks": self.objective.state_dict(),
            "epoch": self.epoch,
            "step": self.step,
            "global_step": self.global_step,
            "sums": dict(self.sums),
            "history": list(self.history),
            "best_score": self.best_score,
            "rng": rng_state(),
            **({"average": self.average.state_dict()} if self.average is not None else {}),
        }

    def metadata(self, averaged: bool = False) -> dict[str, Any]:
        return {
            "class_frequencies": self.frequencies,
            "train_config": self.config.to_dict(),
            "epochs_completed": self.epoch,
            "validation": self.history[-1] if self.history else None,
            # With averaging the row's figures are the average's, also in last.pt, which holds the
            # weights as trained: their own selection score is the row's raw_score.
            "validation_weights": "exponential moving average" if self.average is not None else "as trained",
            "data": self.data_description,
            "init": self.init_from,
            "train_images": len(self.splits.train),
            "psdet_training_strips": strips_per_drive(self.splits.train),
            "psdet_training_directions": strip_directions(self.splits.train),
            "val_images": len(self.splits.val),
            "val_source": self.splits.val_source,
            "weights": (f"exponential moving average (decay {self.config.ema_decay:g}, {self.average.updates} steps)"
                        if averaged and self.average is not None else "as trained"),
        }

    @property
    def scored_model(self) -> LaBCLNet:
        """The weights that validate, become best.pt and ship: the average when there is one."""
        return self.average.model if self.average is not None else self.model

    def save(self, name: str) -> Path | None:
        if not self.context.is_main:
            return None
        if name == BEST and self.average is not None:
            # The averaged weights alone: for shipping, --init and evaluation; a run resumes from last.pt.
            return save_checkpoint(self.out_dir / name, self.average.model, self.metadata(averaged=True))
        return save_checkpoint(self.out_dir / name, self.model, self.metadata(), self.training_state())

    def _restore(self, model: LaBCLNet, state: dict[str, Any]) -> None:
        self.model.load_state_dict(model.state_dict())
        factors = [group["lr_factor"] for group in self.optimizer.param_groups]
        try:
            self.optimizer.load_state_dict(state["optimizer"])
        except ValueError as exc:  # another grouping: lr_factors changed since the run began
            raise ResumeError(f"the optimiser state does not fit this config's lr_factors ({exc})") from exc
        # The saved groups carry their run's kernel choice, and those of older runs no factor.
        for group, factor in zip(self.optimizer.param_groups, factors):
            group.update(fused=self.fused_adam, lr_factor=factor)
        self.objective.load_state_dict(state["banks"])
        self.epoch, self.step, self.global_step = int(state["epoch"]), int(state["step"]), int(state["global_step"])
        self.sums = dict(state["sums"])
        self.history = list(state["history"])
        self.best_score = float(state["best_score"])
        set_rng_state(state["rng"])
        if self.average is not None:
            if "average" in state:
                self.average.load_state_dict(state["average"])
            else:  # a run that did not average until now starts its average at the resumed weights
                self.average = WeightAverage(self.model, self.config.ema_decay)

    # -- the loop ---------------------------------------------------------------------------

    def learning_rate(self, epoch: int) -> float:
        decays = sum(1 for milestone in self.config.decay_epochs if epoch >= milestone)
        return self.config.lr * self.config.lr_decay_factor ** decays

    def fit(self) -> str:
        """Train to the configured epochs; 'finished', 'interrupted' after Ctrl-C (checkpoint
        written), or 'budget' when the time budget ended it (validated, checkpoints written)."""
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.log(f"training on {len(self.splits.train)} images ({self.data_description}), validating on "
                 f"{self.splits.val_source}; device {self.device}, world size {self.context.world_size}; "
                 f"q_id {self.frequencies['id'][1]:.5f}, q_L {self.frequencies['shape'][1]:.4f}")
        if self.budget is not None:
            self._measure_closing()
        previous = self._install_signal_handlers()
        try:
            while self.epoch < self.config.epochs:
                # At an epoch's end, already validated and written.
                if any_rank(self._out_of_time(), self.context, self.device):
                    return self._budget_spent(stopped_mid_epoch=False)
                epoch_start = time.perf_counter() - self.sums.get("seconds", 0.0)
                if not self._train_epoch(self.epoch, epoch_start):
                    if self.budget is not None and not self.stop_requested:
                        return self._budget_spent(stopped_mid_epoch=True)
                    self.save(LAST)
                    self.plot()
                    self.log(f"interrupted: wrote {self.out_dir / LAST} (epoch {self.epoch + 1}, step {self.step}); "
                             f"continue with {self.continue_hint or f'--resume {self.out_dir / LAST}'}")
                    return "interrupted"
                self._end_epoch(time.perf_counter() - epoch_start)
                if any_rank(self.stop_requested, self.context, self.device):
                    self.plot()
                    self.log(f"interrupted after epoch {self.epoch}: wrote {self.out_dir / LAST}")
                    return "interrupted"
        finally:
            self._restore_signal_handlers(previous)
        best = (f"best validation score (mean F1 of the validation sets) {self.best_score:.3f} in "
                f"{self.out_dir / BEST}" if self.best_score >= 0 else "no validation images")
        self.log(f"finished {self.config.epochs} epochs: {best}; {self.out_dir / LAST}, "
                 f"{self.out_dir / 'log.csv'}, {self.out_dir / 'curves.png'}")
        return "finished"

    def _train_epoch(self, epoch: int, epoch_start: float) -> bool:
        config = self.config
        for group in self.optimizer.param_groups:
            group["lr"] = self.learning_rate(epoch) * group["lr_factor"]
        self.model.train()
        self.sampler.set_epoch(epoch, self.step * config.batch_size)
        loader = DataLoader(self.dataset, batch_size=config.batch_size, sampler=self.sampler,
                            num_workers=self.workers, pin_memory=self.device.type == "cuda",
                            worker_init_fn=_ignore_interrupts if self.workers else None)
        self._epoch_steps = self.step + math.ceil(len(self.sampler) / config.batch_size)
        bar = tqdm(total=self._epoch_steps, initial=self.step, desc=f"epoch {epoch + 1}/{config.epochs}",
                   disable=not self.progress, dynamic_ncols=True, leave=True)
        step_start = time.perf_counter()
        try:
            for batch in loader:
                parts, total = self._train_step(batch, epoch)
                self.sums["count"] = self.sums.get("count", 0.0) + 1
                self.sums["loss"] = self.sums.get("loss", 0.0) + total
                for name, value in parts.items():
                    self.sums[name] = self.sums.get(name, 0.0) + value
                self.sums["seconds"] = time.perf_counter() - epoch_start
                self.step += 1
                self.global_step += 1
                self.steps_this_run += 1
                if self.budget is not None:
                    now = time.perf_counter()
                    self.budget.note_step(now - step_start)
                    step_start = now
                bar.update(1)
                count = self.sums["count"]
                bar.set_postfix({name: f"{self.sums[name] / count:.3g}" for name in ("loss", *LOSS_NAMES)
                                 if name in self.sums}, refresh=False)
                if self.step_callback is not None:
                    self.step_callback(self)
                # The epoch's last step is followed by its own validation: no early stop there.
                last_step = self.step >= self._epoch_steps
                if any_rank(self.stop_requested or (not last_step and self._out_of_time()), self.context, self.device):
                    return False
        finally:
            bar.close()
        return True

    def _train_step(self, batch: dict[str, torch.Tensor], epoch: int) -> tuple[dict[str, float], float]:
        images = batch["images"]
        b, views = images.shape[:2]

        def view_major(tensor: torch.Tensor) -> torch.Tensor:
            return tensor.transpose(0, 1).reshape(views * b, *tensor.shape[2:]).to(self.device, non_blocking=True)

        targets = {key: view_major(batch[key]) for key in TARGET_NAMES}
        images = view_major(images)
        if self.bf16:
            images = images.contiguous(memory_format=torch.channels_last)
        with torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=self.bf16):
            out = self.network(images, contrastive=self.config.loss.contrastive)
        result = self.objective(out, targets, b, _step_generator(self.config.seed, epoch, self.step))
        self.optimizer.zero_grad(set_to_none=True)
        result.total.backward()
        self.optimizer.step()
        if self.average is not None:
            self.average.update(self.model)
        return result.parts, float(result.total.detach())

    def _epoch_row(self, epoch: float, seconds: float) -> dict[str, Any]:
        """The log row of the steps since the epoch began: their mean losses and how long they took."""
        count = max(self.sums.get("count", 1.0), 1.0)
        row: dict[str, Any] = {"epoch": epoch, "steps": int(self.sums.get("count", 0)),
                               "lr": self.learning_rate(self.epoch), "seconds": round(seconds, 2)}
        row.update({name: self.sums[name] / count for name in ("loss", *LOSS_NAMES) if name in self.sums})
        return row

    def _score(self, row: dict[str, Any]) -> bool:
        """Validate into `row` (main process, where there are validation images); True when the
        score is the best so far."""
        if not (self.context.is_main and (self.splits.val or self.splits.val_strips)):
            return False
        metrics = self._validate(self.scored_model)
        score = selection_score(metrics)
        row.update(metrics, score=score)
        if self.average is not None:  # the weights as trained, beside their average
            row["raw_score"] = selection_score(self._validate(self.model))
        self.log(self._summary_line(row))
        improved = score > self.best_score
        if improved:
            self.best_score = score
        return improved

    def _write(self, improved: bool, final: bool) -> None:
        if self.context.is_main:
            self.save(LAST)
            if improved:
                self.save(BEST)
            write_csv(self.out_dir / "log.csv", self.history)
            if final or time.monotonic() - self._last_plot >= PLOT_INTERVAL_S:
                self.plot()
        barrier(self.context)

    def _end_epoch(self, seconds: float) -> None:
        epoch = self.epoch
        row = self._epoch_row(epoch + 1, seconds)
        validate_now = (epoch + 1) % self.config.val_every == 0 or epoch + 1 == self.config.epochs
        improved = self._score(row) if validate_now else False
        self.history.append(row)
        self.epoch, self.step, self.sums = epoch + 1, 0, {}
        self._write(improved, final=self.epoch == self.config.epochs)

    # -- the time budget --------------------------------------------------------------------

    def _out_of_time(self) -> bool:
        return self.budget is not None and self.steps_this_run > 0 and self.budget.spent()

    def _measure_closing(self) -> None:
        """What closing the run costs on this machine: validating every validation image, timed
        on a few of each set (twice with an average: it and the weights as trained validate), and
        writing the checkpoints, timed by writing last.pt now (so a killed run leaves one too)."""
        started = time.perf_counter()
        self.save(LAST)
        seconds = 2 * (time.perf_counter() - started)  # last.pt and best.pt
        if self.context.is_main:
            passes = 2 if self.average is not None else 1
            for samples, check in ((self.splits.val, validate), (self.splits.val_strips, validate_strips)):
                if samples:
                    probe = samples[:CLOSING_PROBE_IMAGES]
                    started = time.perf_counter()
                    check(self.scored_model, probe, self.device, self.config.batch_size)
                    seconds += passes * (time.perf_counter() - started) * len(samples) / len(probe)
        self.budget.closing_s = seconds
        self.log(f"time budget: {max(self.budget.left(), 0.0) / 60:.1f} min left after loading; closing "
                 f"(validation and checkpoints) estimated at {seconds:.1f} s")

    def _budget_spent(self, stopped_mid_epoch: bool) -> str:
        """End a budgeted run: mid-epoch, validate and write where training stopped (the epoch stays
        open for a resume); at an epoch's end, its own validation and checkpoints already stand."""
        if stopped_mid_epoch:
            fraction = self.step / max(self._epoch_steps, 1)
            row = self._epoch_row(round(self.epoch + fraction, 3), self.sums.get("seconds", 0.0))
            improved = self._score(row)
            self.history.append(row)
            self._write(improved, final=True)
        else:
            self.plot()
        where = f"epoch {self.epoch + 1}, step {self.step}" if stopped_mid_epoch else f"after epoch {self.epoch}"
        best = f"best score {self.best_score:.3f} in {self.out_dir / BEST}" if self.best_score >= 0 else "no validation"
        self.log(f"time budget spent ({where}, {self.steps_this_run} steps this run, "
                 f"{self.budget.left():+.0f} s to the deadline): {best}; wrote {self.out_dir / LAST} and "
                 f"{self.out_dir / 'log.csv'}; continue with {self.continue_hint or f'--resume {self.out_dir / LAST}'}")
        return "budget"

    def _validate(self, model: LaBCLNet) -> dict[str, Any]:
        metrics: dict[str, Any] = {}
        if self.splits.val:
            metrics.update(validate(model, self.splits.val, self.device, self.config.batch_size))
        if self.splits.val_strips:
            metrics.update(validate_strips(model, self.splits.val_strips, self.device, self.config.batch_size))
        return metrics

    def plot(self) -> None:
        if self.context.is_main and self.history:
            plot_curves(self.out_dir / "curves.png", self.history)
            self._last_plot = time.monotonic()

    @staticmethod
    def _summary_line(row: dict[str, Any]) -> str:
        def fmt(value: Any) -> str:
            return "n/a" if value is None else f"{value:.3f}"

        parts = [f"epoch {row['epoch']}: loss {row.get('loss', float('nan')):.4f}"]
        if "junction_precision" in row:
            parts.append(f"junctions P {fmt(row['junction_precision'])} R {fmt(row['junction_recall'])}")
            parts.append(f"slots P {fmt(row['slot_precision'])} R {fmt(row['slot_recall'])}")
        if "strip_precision" in row:
            parts.append(f"PSDet positions P {fmt(row['strip_precision'])} R {fmt(row['strip_recall'])}")
        if "raw_score" in row:
            parts.append(f"score {fmt(row['score'])} averaged, {fmt(row['raw_score'])} as trained")
        return " | ".join(parts + [f"{row['seconds']:.0f} s"])

    # -- Ctrl-C -----------------------------------------------------------------------------

    def _install_signal_handlers(self) -> dict[int, Any]:
        import threading

        if threading.current_thread() is not threading.main_thread():
            return {}

        def handler(signum: int, frame: Any) -> None:
            if self.stop_requested:
                raise KeyboardInterrupt
            self.stop_requested = True
            self._log("stopping after this step and writing a checkpoint (press Ctrl-C again to abort)")

        previous = {}
        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, handler)
        return previous

    @staticmethod
    def _restore_signal_handlers(previous: dict[int, Any]) -> None:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
