"""Turn a training checkpoint into a shipped model: inference weights only, stored as float16,
with metadata that says what it was trained on, how, and at which threshold it operates."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from labcl_ros.data.psdet import DEFAULT_VAL_DRIVES, find_strips
from labcl_ros.model.checkpoint import load_checkpoint, save_checkpoint

PSDET_SOURCE = ("PSDet benchmark (public GitHub repository wuzzh/Parking-slot-dataset, research data without "
                "a licence file): real around-view side strips with junction positions")


def _data_record(train_config: dict[str, Any], trained_strips: dict[str, int] | None) -> list[dict[str, Any]]:
    """Each training source of the run; PSDet sources list their training and validation drives:
    the drives that trained as the run recorded them (with their strip counts, after skipped files),
    or, for a run that predates that record, the drives on disk outside the validation set."""
    records = []
    for source in train_config.get("data") or []:
        record = {key: source[key] for key in ("path", "format", "weight")}
        if source["format"] == "psdet":
            held_out = list(source.get("val_drives") or DEFAULT_VAL_DRIVES)
            record.update(origin=PSDET_SOURCE, validation_drives=held_out,
                          strip_layout=source.get("strip_layout", "canvas"))
            if trained_strips:
                record.update(training_drives=list(trained_strips), training_strips=trained_strips)
            else:
                on_disk = (sorted({s.drive for s in find_strips(source["path"]).samples})
                           if Path(source["path"]).is_dir() else [])
                record.update(training_drives=[d for d in on_disk if d not in held_out])
        records.append(record)
    return records


def ship_model(checkpoint: str | Path, out: str | Path, threshold: float, name: str, trained_on: str,
               command: str) -> Path:
    """Write `out` from `checkpoint`; `threshold` becomes the model's recorded operating threshold."""
    source = load_checkpoint(checkpoint)
    meta = source.metadata
    train_config = meta.get("train_config") or {}
    metadata = {
        "name": name,
        "trained_on": trained_on,
        "data": _data_record(train_config, meta.get("psdet_training_strips")),
        "init": meta.get("init"),
        "training_command": command,
        "operating_threshold": threshold,
        "class_frequencies": meta.get("class_frequencies"),
        "train_config": train_config,
        "validation": meta.get("validation"),
        "epochs_completed": meta.get("epochs_completed"),
        "weights": meta.get("weights", "as trained"),
        "from_checkpoint": str(checkpoint),
    }
    return save_checkpoint(out, source.model, metadata, inference_only=True, half=True)
