"""PS2.0 dataset layouts and grid targets.

Layouts: `training/*.jpg|json`, `testing/all/*.jpg|json` with category sub-folders of
`testing/` (a stem found in `testing/<category>/` belongs to that category), or any flat folder
of images with labels beside them. A bad or missing file is reported by name and skipped.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TypeVar

import cv2
import numpy as np

from labcl_ros.data.labels import GroundTruth, LabelError, read_label
from labcl_ros.geometry import direction_to_pixels
from labcl_ros.structures import SHAPE_UNKNOWN, Junctions

LOG = logging.getLogger(__name__)
S = TypeVar("S")  # a sample description
L = TypeVar("L")  # its labels
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".webp")  # .webp: the PSDet data pack (labcl_train --make-pack)
SPLIT_DIRS = {"training": ("training",), "testing": ("testing", "all")}


class ImageError(ValueError):
    """An image file that cannot be decoded; the message names the file."""


@dataclass(frozen=True)
class Sample:
    image_path: Path
    label_path: Path
    category: str | None = None


@dataclass
class SampleIndex:
    samples: list[Sample]
    skipped: list[str] = field(default_factory=list)  # "path: reason" for every file left out


def split_dir(root: str | Path, split: str) -> Path:
    """The folder holding a split, or `root` itself when it is a flat folder of images."""
    root = Path(root)
    if split not in SPLIT_DIRS:
        raise ValueError(f"split must be one of {sorted(SPLIT_DIRS)}, got '{split}'")
    folder = root.joinpath(*SPLIT_DIRS[split])
    return folder if folder.is_dir() else root


def find_samples(root: str | Path, split: str = "testing") -> SampleIndex:
    """Every image with a label beside it; images without labels are listed as skipped."""
    folder = split_dir(root, split)
    if not folder.is_dir():
        raise FileNotFoundError(f"{folder}: dataset folder not found")
    categories = _categories(Path(root)) if split == "testing" else {}
    index = SampleIndex([])
    for image_path in sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES):
        label_path = image_path.with_suffix(".json")
        if not label_path.is_file():
            index.skipped.append(f"{image_path}: no label file {label_path.name}")
            continue
        index.samples.append(Sample(image_path, label_path, categories.get(image_path.stem)))
    for line in index.skipped:
        LOG.debug("skipped %s", line)
    return index


def _categories(root: Path) -> dict[str, str]:
    testing = root / "testing"
    if not testing.is_dir():
        return {}
    mapping = {}
    for sub in sorted(p for p in testing.iterdir() if p.is_dir() and p.name != "all"):
        for image in sub.iterdir():
            if image.suffix.lower() in IMAGE_SUFFIXES:
                mapping[image.stem] = sub.name
    return mapping


def read_image(path: str | Path) -> np.ndarray:
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None or image.size == 0:
        raise ImageError(f"{path}: unreadable or not an image")
    return image


def load_sample(sample: Sample) -> tuple[np.ndarray, GroundTruth]:
    """Image (BGR) and its ground truth in normalised coordinates; raises ImageError/LabelError."""
    image = read_image(sample.image_path)
    height, width = image.shape[:2]
    return image, read_label(sample.label_path, (width, height))


def load_each(samples: Sequence[S], load: Callable[[S], tuple[np.ndarray, L]]
              ) -> tuple[list[tuple[S, np.ndarray, L]], list[str]]:
    """Load many samples with `load`, keeping the good ones and reporting the bad ones by name."""
    loaded, skipped = [], []
    for sample in samples:
        try:
            image, truth = load(sample)
        except (ImageError, LabelError) as exc:
            LOG.debug("skipped %s", exc)
            skipped.append(str(exc))
            continue
        loaded.append((sample, image, truth))
    return loaded, skipped


def summarise_skipped(skipped: Sequence[str]) -> list[str]:
    """Lines for a person: the "path: reason" entries of skipped files, those of one folder with
    one reason as one line with their count and first and last name (a drive of 1,224 strips with
    painted labels is one line, not 1,224), in order of first appearance."""
    groups: dict[tuple[str, str], list[str]] = {}
    for line in skipped:
        path, _, reason = line.partition(": ")  # no ": " leaves the whole line as the path
        stem = Path(path).stem
        # A reason that names the file itself ("no label file 000003.xml") reads as "*.xml".
        groups.setdefault((str(Path(path).parent), reason.replace(stem, "*") if stem else reason), []).append(line)
    lines = []
    for (folder, reason), members in groups.items():
        if len(members) == 1:
            lines.append(members[0])
        else:
            first, last = (Path(m.partition(": ")[0]).name for m in (members[0], members[-1]))
            lines.append(f"{len(members)} files in {folder} ({first} to {last}): {reason}")
    return lines


def load_samples(samples: Sequence[Sample]) -> tuple[list[tuple[Sample, np.ndarray, GroundTruth]], list[str]]:
    return load_each(samples, load_sample)


@dataclass
class GridTargets:
    """Per-cell training targets on a grid of rows x columns (G x G for the square input; a PSDet
    strip trained at its own size has a narrow one), DMPR-PS: one junction per cell.

    `shape_known` and `direction_known` are 1 where the label says the shape or the direction;
    position-only labels (PSDet) leave them 0, and the losses that need them skip those cells.
    `labelled` is 1 where the label speaks for the cell at all; the training views set it to 0 in
    a band where the labels are silent (labcl_ros.training.augment.labelled_cells). `weight` scales
    a cell's junction-vs-background loss: 1 unless a view weighs faint junctions more
    (labcl_ros.training.data.faint_paint_weights)."""

    junction: np.ndarray  # (rows, columns) float32, 1 where a junction falls in the cell
    shape: np.ndarray  # (rows, columns) int64, 0 = T, 1 = L (valid where junction == 1 and shape_known)
    offset: np.ndarray  # (2, rows, columns) float32, x and y inside the cell in [0, 1)
    direction: np.ndarray  # (2, rows, columns) float32, cos and sin in pixels (valid where direction_known)
    shape_known: np.ndarray  # (rows, columns) float32
    direction_known: np.ndarray  # (rows, columns) float32
    labelled: np.ndarray  # (rows, columns) float32, 1 everywhere unless a view says otherwise
    weight: np.ndarray  # (rows, columns) float32, 1 everywhere unless a view says otherwise


def make_grid_targets(junctions: Junctions, grid_size: int | tuple[int, int],
                      weights: np.ndarray | None = None) -> GridTargets:
    """Targets on a G x G grid, or on (columns, rows) for a view that is not square.

    Junctions outside [0, 1) are dropped; of two junctions in one cell the first is kept.
    `weights` (one per junction) fill the `weight` target at their cells (default 1).
    Unknown shapes (SHAPE_UNKNOWN) and directions (NaN) get target 0 and a 0 in their mask.
    Directions are normalised-space angles in `junctions`; the targets hold them in pixels (cells
    are square), which is the same angle on a square grid and the true one on a narrow grid."""
    columns, rows = (grid_size, grid_size) if isinstance(grid_size, int) else grid_size
    inside = (junctions.x >= 0) & (junctions.x < 1) & (junctions.y >= 0) & (junctions.y < 1)
    kept = junctions.select(np.nonzero(inside)[0])
    col = np.floor(kept.x * columns).astype(np.int64)
    row = np.floor(kept.y * rows).astype(np.int64)
    # Reverse order so that, with repeated cells, numpy's last write is the first junction.
    order = np.arange(len(kept))[::-1]
    row, col = row[order], col[order]
    shape, direction = kept.shape[order], kept.direction[order]
    shape_known = shape != SHAPE_UNKNOWN
    direction_known = np.isfinite(direction)
    targets = GridTargets(
        junction=np.zeros((rows, columns), np.float32),
        shape=np.zeros((rows, columns), np.int64),
        offset=np.zeros((2, rows, columns), np.float32),
        direction=np.zeros((2, rows, columns), np.float32),
        shape_known=np.zeros((rows, columns), np.float32),
        direction_known=np.zeros((rows, columns), np.float32),
        labelled=np.ones((rows, columns), np.float32),
        weight=np.ones((rows, columns), np.float32),
    )
    targets.junction[row, col] = 1.0
    targets.shape[row, col] = np.where(shape_known, shape, 0)
    targets.shape_known[row, col] = shape_known
    targets.offset[0, row, col] = kept.x[order] * columns - col
    targets.offset[1, row, col] = kept.y[order] * rows - row
    safe = direction_to_pixels(np.where(direction_known, direction, 0.0), (columns, rows))
    targets.direction[0, row, col] = np.where(direction_known, np.cos(safe), 0.0)
    targets.direction[1, row, col] = np.where(direction_known, np.sin(safe), 0.0)
    targets.direction_known[row, col] = direction_known
    if weights is not None:
        targets.weight[row, col] = np.asarray(weights, np.float32)[inside][order]
    return targets
