"""The paper's Table 2: five trainings on the same data with the same budget, one table.

Rows: the baseline (detection losses only, one view), contrastive learning (CL), CL with hard
negatives (M_B), CL with further attraction (L_A_id), and all three. The baseline and the full
method train once per seed of `repeat_seeds`, so their difference can be set against the spread
between seeds. Each run trains in OUT/<row>[_seedS]/ (an interrupted one is resumed from its
last.pt), and the table reports the last epoch's validation: slots and junctions under the
PS2.0 protocol, and PSDet junction positions when the data has strips. A finished run leaves
OUT/<row>/result.json (its config and last validation), which is all a later call reuses, so a
table that takes several sessions keeps only a few kilobytes per finished row and the running
row's last.pt.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

from labcl_ros.data.labels import write_json
from labcl_ros.training.config import TrainConfig
from labcl_ros.training.trainer import LAST, Trainer

# name: (contrastive, hard negatives, further attraction)
ROWS: dict[str, tuple[bool, bool, bool]] = {
    "baseline": (False, False, False),
    "cl": (True, False, False),
    "cl_hard_negatives": (True, True, False),
    "cl_attraction": (True, False, True),
    "cl_hard_negatives_attraction": (True, True, True),
}
REPEATED = ("baseline", "cl_hard_negatives_attraction")  # the rows run once per seed
LABELS = {
    "baseline": "baseline",
    "cl": "CL",
    "cl_hard_negatives": "CL + hard negatives",
    "cl_attraction": "CL + attraction",
    "cl_hard_negatives_attraction": "CL + hard negatives + attraction",
}


def row_config(config: TrainConfig, name: str) -> TrainConfig:
    contrastive, hard, attraction = ROWS[name]
    loss = dataclasses.replace(config.loss, contrastive=contrastive, hard_negatives=hard,
                               further_attraction=attraction)
    return dataclasses.replace(config, loss=loss)


RESULT = "result.json"


def _finished(row_dir: Path, config: TrainConfig) -> dict | None:
    """The last validation of a finished earlier run of this row, None when there is none yet."""
    path = row_dir / RESULT
    if not path.is_file():
        return None
    try:
        result = json.loads(path.read_text())
        recorded, validation = result["train_config"], result["validation"]
    except (ValueError, KeyError, TypeError) as exc:
        raise ValueError(f"{path}: not an ablation result ({exc}); delete it to train the row again") from exc
    if recorded != config.to_dict():
        raise ValueError(f"{path}: an earlier run with another config (budget, data or switches); "
                         "choose a new --out for this ablation")
    return validation


def _fmt(value: float | None) -> str:
    return "  n/a" if value is None else f"{value:.3f}"


COLUMNS = (("slot P", "slot_precision"), ("slot R", "slot_recall"), ("junction P", "junction_precision"),
           ("junction R", "junction_recall"), ("PSDet P", "strip_precision"), ("PSDet R", "strip_recall"))


def format_table(results: dict[str, dict]) -> str:
    """One line per run; keys are run names, `<row>` or `<row>_seed<S>`."""
    shown = [(title, key) for title, key in COLUMNS if any(key in row for row in results.values())]
    lines = ["| model | seed | " + " | ".join(title for title, _ in shown) + " |",
             "|---|---|" + "---|" * len(shown)]
    for run, row in results.items():
        name, _, seed = run.partition("_seed")
        values = " | ".join(_fmt(row.get(key)) for _, key in shown)
        lines.append(f"| {LABELS[name]} | {seed or row.get('seed', '')} | {values} |")
    return "\n".join(lines)


def runs(config: TrainConfig, repeat_seeds: tuple[int, ...]) -> dict[str, TrainConfig]:
    """Every run of the table by name: each row once, the repeated rows once per seed."""
    planned = {}
    for name in ROWS:
        row = row_config(config, name)
        if name in REPEATED and len(repeat_seeds) > 1:
            for seed in repeat_seeds:
                planned[f"{name}_seed{seed}"] = dataclasses.replace(row, seed=seed)
        else:
            planned[name] = row
    return planned


def run_ablation(config: TrainConfig, data_root: str | Path | None, out_dir: str | Path, progress: bool = True,
                 repeat_seeds: tuple[int, ...] | None = None) -> str:
    """Train (or reuse) every run and return the table. OUT/ablation.md and ablation.json are
    written after each finished run, with the runs still to train named, so a table that takes
    several sessions shows its rows so far. `data_root` None trains on the config's `data`
    mixture; `repeat_seeds` defaults to the config's seed and the next one."""
    out_dir = Path(out_dir)
    seeds = repeat_seeds if repeat_seeds is not None else (config.seed, config.seed + 1)
    planned = runs(config, seeds)
    data = data_root if data_root is not None else ", ".join(source.path for source in config.data)
    steps = f", {config.steps_per_epoch} steps each" if config.steps_per_epoch else ""
    header = (f"Table 2 ablation: {config.epochs} epochs{steps}, batch {config.batch_size}, seeds {list(seeds)} "
              f"for {', '.join(REPEATED)}, seed {config.seed} otherwise, data {data}\n\n")
    results: dict[str, dict] = {}
    for name, row in planned.items():
        row_dir = out_dir / name
        done = _finished(row_dir, row)
        if done is None:
            resume = row_dir / LAST if (row_dir / LAST).is_file() else None
            trainer = Trainer(row, data_root, row_dir, resume=resume, progress=progress,
                              continue_hint="the same labcl_train --ablation command (it resumes this run)")
            if trainer.fit() == "interrupted":
                raise KeyboardInterrupt
            done = trainer.history[-1]
            write_json(row_dir / RESULT, {"train_config": row.to_dict(), "validation": done})
        results[name] = {**done, "seed": row.seed}
        remaining = [run for run in planned if run not in results]
        footer = f"\n\nstill to train: {', '.join(remaining)}" if remaining else ""
        (out_dir / "ablation.md").write_text(header + format_table(results) + footer + "\n")
        write_json(out_dir / "ablation.json", results)
    return header + format_table(results)
