"""The paper's Table 2: five trainings on the same data with the same budget, one table.

Rows: the baseline (detection losses only, one view), contrastive learning (CL), CL with hard
negatives (M_B), CL with further attraction (L_A_id), and all three. Each row trains in
OUT/<row>/ (a finished row is reused, an interrupted one resumed), and the table reports the
last epoch's validation precision and recall of slots and junctions.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

from labcl_ros.model.checkpoint import load_checkpoint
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


def _finished(path: Path, config: TrainConfig) -> dict | None:
    """The last validation of a finished earlier run of this row, None when there is none yet."""
    if not path.is_file():
        return None
    metadata = load_checkpoint(path).metadata
    if metadata.get("train_config") != config.to_dict():
        raise ValueError(f"{path}: an earlier run with another config (budget, data or switches); "
                         "choose a new --out for this ablation")
    return metadata["validation"] if metadata.get("epochs_completed", 0) >= config.epochs else None


def _fmt(value: float | None) -> str:
    return "  n/a" if value is None else f"{value:.3f}"


def format_table(results: dict[str, dict]) -> str:
    lines = ["| model | slot P | slot R | junction P | junction R |", "|---|---|---|---|---|"]
    for name, row in results.items():
        lines.append(f"| {LABELS[name]} | {_fmt(row.get('slot_precision'))} | {_fmt(row.get('slot_recall'))} | "
                     f"{_fmt(row.get('junction_precision'))} | {_fmt(row.get('junction_recall'))} |")
    return "\n".join(lines)


def run_ablation(config: TrainConfig, data_root: str | Path, out_dir: str | Path, progress: bool = True) -> str:
    """Train (or reuse) the five rows and return the table; it is also written to OUT/ablation.md."""
    out_dir = Path(out_dir)
    results: dict[str, dict] = {}
    for name in ROWS:
        row_dir = out_dir / name
        row = row_config(config, name)
        done = _finished(row_dir / LAST, row)
        if done is None:
            resume = row_dir / LAST if (row_dir / LAST).is_file() else None
            trainer = Trainer(row, data_root, row_dir, resume=resume, progress=progress)
            if trainer.fit() == "interrupted":
                raise KeyboardInterrupt
            done = trainer.history[-1]
        results[name] = done
    table = format_table(results)
    header = (f"Table 2 ablation: {config.epochs} epochs, batch {config.batch_size}, seed {config.seed}, "
              f"data {data_root}\n\n")
    (out_dir / "ablation.md").write_text(header + table + "\n")
    (out_dir / "ablation.json").write_text(json.dumps(results, indent=2))
    return header + table
