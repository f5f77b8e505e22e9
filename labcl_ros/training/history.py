"""The per-epoch log: a CSV file and a PNG of the loss and validation curves."""

from __future__ import annotations

import csv
from pathlib import Path

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from labcl_ros.training.objective import LOSS_NAMES

COLUMNS = ("epoch", "steps", "lr", "loss", *LOSS_NAMES, "junction_precision", "junction_recall", "junction_f1",
           "slot_precision", "slot_recall", "slot_f1", "strip_precision", "strip_recall", "strip_f1",
           "score", "raw_score", "seconds")  # raw_score: the weights as trained, when an average validates


def write_csv(path: Path, history: list[dict]) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=COLUMNS, extrasaction="ignore")
        writer.writeheader()
        for row in history:
            writer.writerow({key: ("" if row.get(key) is None else row.get(key)) for key in COLUMNS})
    tmp.replace(path)


def plot_curves(path: Path, history: list[dict]) -> None:
    figure = Figure(figsize=(11, 4.2), dpi=110)
    FigureCanvasAgg(figure)
    losses, metrics = figure.add_subplot(1, 2, 1), figure.add_subplot(1, 2, 2)
    for name in ("loss", *LOSS_NAMES):
        points = [(row["epoch"], row[name]) for row in history if row.get(name) is not None]
        if points:
            losses.plot(*zip(*points), label=name)
    # Symmetric log: the attraction loss reaches 0, the others span decades.
    losses.set_yscale("symlog", linthresh=1e-3)
    losses.set_xlabel("epoch")
    losses.set_title("training losses (unweighted; loss = weighted total)")
    if losses.get_legend_handles_labels()[0]:
        losses.legend(fontsize=7)
    for name, style in (("junction_precision", "C0o-"), ("junction_recall", "C0s--"),
                        ("slot_precision", "C1o-"), ("slot_recall", "C1s--"),
                        ("strip_precision", "C2o-"), ("strip_recall", "C2s--")):
        points = [(row["epoch"], row[name]) for row in history if row.get(name) is not None]
        if points:
            metrics.plot(*zip(*points), style, markersize=3, label=name.replace("_", " "))
    metrics.set_ylim(0, 1.02)
    metrics.set_xlabel("epoch")
    metrics.set_title("validation (PS2.0 protocol; strip: PSDet positions)")
    if metrics.get_legend_handles_labels()[0]:
        metrics.legend(fontsize=7, loc="lower right")
    figure.tight_layout()
    tmp = path.with_name(path.stem + ".tmp.png")
    figure.savefig(tmp)
    tmp.replace(path)
