"""Label statistics of a dataset in PS2.0 layout, side by side with the PS2.0 training figures."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from labcl_ros.data.dataset import find_samples
from labcl_ros.data.labels import PS2_IMAGE_SIZE, read_label
from labcl_ros.structures import SHAPE_L, SHAPE_T

LENGTH_EDGES = (120, 140, 160, 180, 200, 230, 300, 340, 360, 380, 400)
ORIENTATION_EDGES = tuple(range(0, 181, 15))
GRID_SIZE = 16

# PS2.0 training split, from ps2_label_stats.md.
PS2_REFERENCE = {
    "images": 7844,
    "junctions per image": {1: 2700, 2: 3656, 3: 619, 4: 741, 5: 58, 6: 52, 7: 11, 8: 3, 10: 4},
    "mean junctions per image": 1.99,
    "T : L": 13715 / 1861,
    "mean slots per image": 0.88,
    "junctions in no slot": 3333 / 15576,
    "entrance length histogram": (155, 2486, 764, 80, 0, 168, 187, 1417, 1406, 235),
    "entrance orientation histogram": (172, 49, 58, 47, 76, 2519, 3411, 188, 136, 78, 55, 110),
    "x quartiles": (183.0, 428.0),
    "closest pair min": 40.0,
    "images with closest pair >= 60 px": 0.99,
    "slot end shapes": {"TT": 5657, "TL": 680, "LT": 500, "LL": 62},
    "junction : background cells": 128.0,
    "L : T cells": 7.0,
}


@dataclass
class DatasetStats:
    images: int = 0
    junction_counts: list[int] = field(default_factory=list)
    slot_counts: list[int] = field(default_factory=list)
    shapes: list[np.ndarray] = field(default_factory=list)
    xy: list[np.ndarray] = field(default_factory=list)
    lengths: list[float] = field(default_factory=list)
    orientations: list[float] = field(default_factory=list)
    closest: list[float] = field(default_factory=list)
    unpaired: int = 0
    end_shapes: dict[str, int] = field(default_factory=lambda: {"TT": 0, "TL": 0, "LT": 0, "LL": 0})
    junction_cells: int = 0
    l_cells: int = 0


def collect_stats(root: str | Path, split: str = "training") -> DatasetStats:
    stats = DatasetStats()
    for sample in find_samples(root, split).samples:
        truth = read_label(sample.label_path)
        junctions = truth.junctions
        xy = junctions.xy * PS2_IMAGE_SIZE + 0.5  # back to label pixels
        stats.images += 1
        stats.junction_counts.append(len(junctions))
        stats.slot_counts.append(len(truth.slots))
        stats.shapes.append(junctions.shape)
        stats.xy.append(xy)
        if len(xy) > 1:
            d = np.linalg.norm(xy[:, None] - xy[None], axis=-1)
            stats.closest.append(float(d[np.triu_indices(len(xy), 1)].min()))
        in_slot = np.zeros(len(xy), bool)
        for a, b in truth.slots:
            in_slot[[a, b]] = True
            e = xy[b] - xy[a]
            stats.lengths.append(float(np.hypot(*e)))
            stats.orientations.append(float(np.degrees(np.arctan2(e[1], e[0])) % 180.0))
            key = "TL"[junctions.shape[a]] + "TL"[junctions.shape[b]]
            stats.end_shapes[key] += 1
        stats.unpaired += int((~in_slot).sum())
        cells = np.unique(np.floor(junctions.xy * GRID_SIZE).astype(np.int64).clip(0, GRID_SIZE - 1), axis=0,
                          return_index=True)[1] if len(xy) else np.zeros(0, np.int64)
        stats.junction_cells += len(cells)
        stats.l_cells += int((junctions.shape[cells] == SHAPE_L).sum())
    return stats


def _histogram(values: list[float], edges: tuple[int, ...]) -> list[int]:
    return np.histogram(np.asarray(values, np.float64), bins=np.asarray(edges, np.float64))[0].tolist()


def _share(counts: list[int] | tuple[int, ...]) -> str:
    total = max(1, sum(counts))
    return " ".join(f"{100.0 * c / total:4.1f}" for c in counts)


def format_stats(stats: DatasetStats) -> str:
    """A side-by-side text report (shares in percent where the totals differ)."""
    ref = PS2_REFERENCE
    lines = [f"{'statistic':<34} {'this dataset':<52} PS2.0 training"]

    def row(name: str, ours: str, theirs: str) -> None:
        lines.append(f"{name:<34} {ours:<52} {theirs}")

    counts = np.asarray(stats.junction_counts, np.int64)
    shapes = np.concatenate(stats.shapes) if stats.shapes else np.zeros(0, np.int64)
    xy = np.concatenate(stats.xy) if stats.xy else np.zeros((0, 2))
    keys = sorted(set(ref["junctions per image"]) | set(counts.tolist()))
    ours_hist = [int((counts == k).sum()) for k in keys]
    theirs_hist = [ref["junctions per image"].get(k, 0) for k in keys]
    row("images", str(stats.images), str(ref["images"]))
    row("junctions per image: counts", " ".join(map(str, keys)), "")
    row("  share (%)", _share(ours_hist), _share(theirs_hist))
    row("mean junctions per image", f"{counts.mean() if len(counts) else 0:.2f}", f"{ref['mean junctions per image']}")
    t, l_count = int((shapes == SHAPE_T).sum()), int((shapes == SHAPE_L).sum())
    row("T : L", f"{t} : {l_count} = {t / max(1, l_count):.2f} : 1", f"{ref['T : L']:.2f} : 1")
    row("mean slots per image", f"{np.mean(stats.slot_counts) if stats.slot_counts else 0:.2f}",
        f"{ref['mean slots per image']}")
    row("junctions in no slot", f"{stats.unpaired / max(1, len(shapes)):.3f}", f"{ref['junctions in no slot']:.3f}")
    row("entrance length (%), edges", ",".join(map(str, LENGTH_EDGES)), "")
    row("  share (%)", _share(_histogram(stats.lengths, LENGTH_EDGES)), _share(ref["entrance length histogram"]))
    row("entrance orientation (%), 15 deg", _share(_histogram(stats.orientations, ORIENTATION_EDGES)),
        _share(ref["entrance orientation histogram"]))
    if len(xy):
        qx = np.percentile(xy[:, 0], [25, 50, 75])
        qy = np.percentile(xy[:, 1], [25, 50, 75])
        row("junction x quartiles (px)", " ".join(f"{v:.0f}" for v in qx), "183 - 428")
        row("junction y quartiles (px)", " ".join(f"{v:.0f}" for v in qy), "n/a")
        row("junction x / y range (px)", f"{xy[:, 0].min():.0f}..{xy[:, 0].max():.0f} / "
            f"{xy[:, 1].min():.0f}..{xy[:, 1].max():.0f}", "41..559 / 41..559")
    closest = np.asarray(stats.closest)
    if len(closest):
        row("closest pair min (px)", f"{closest.min():.1f}", f"{ref['closest pair min']:.0f}")
        row("images with closest pair >= 60 px", f"{(closest >= 60).mean():.3f}",
            f"{ref['images with closest pair >= 60 px']:.2f}")
    ends = stats.end_shapes
    row("slot end shapes TT TL LT LL (%)", _share(list(ends.values())), _share(list(ref["slot end shapes"].values())))
    background = stats.images * GRID_SIZE * GRID_SIZE - stats.junction_cells
    row(f"junction : background cells (G {GRID_SIZE})", f"1 : {background / max(1, stats.junction_cells):.0f}",
        f"1 : {ref['junction : background cells']:.0f}")
    row("L : T cells", f"1 : {(stats.junction_cells - stats.l_cells) / max(1, stats.l_cells):.1f}",
        f"1 : {ref['L : T cells']:.0f}")
    return "\n".join(lines)
