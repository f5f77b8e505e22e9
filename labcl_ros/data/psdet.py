"""The PSDet benchmark's side strips (LabelMe XML key points), see ../shared/psdet/README.md.

A strip is one side of a bird's-eye around-view mosaic, 192 x 600 px (or a half-size 96 x 300
copy), cut beside the car: drives ending `_L` show the car's left side, `_R` its right side.
Labels are position-only junctions (DMPR-PS's marking points), always in the 192 x 600 frame.

Coordinates: LabelMe stores click positions on the image plane, 0 at the first pixel's outer
edge; the labels reach 192 and 600 exactly, which as 0-based pixel indices would lie outside the
image. So a point (u, v) is a continuous coordinate, the one `labcl_ros.geometry.to_pixels` gives
(normalised x * width), and it normalises as u / width with no half-pixel shift. DMPR's
`(x - 0.5) / size` in labels.py reaches the same continuous frame from 1-based pixel indices.

The detector squares any input, so strips are scored inside a 600 x 600 black canvas where an
around-view image would hold them (`to_canvas`): the strip's own black ego-car corner then lies
where PS2.0's ego car is (x 250..350). Training may instead take a strip at its own size
(`strip_truth`, a narrow grid).

No ROS imports; bad files are reported by name and skipped, as in labcl_ros.data.dataset.
"""

from __future__ import annotations

import logging
import math
import os
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from labcl_ros.data.dataset import IMAGE_SUFFIXES, ImageError, load_each, read_image
from labcl_ros.data.labels import GroundTruth, LabelError
from labcl_ros.geometry import direction_from_pixels
from labcl_ros.structures import SHAPE_UNKNOWN, Junctions

LOG = logging.getLogger(__name__)

STRIP_WIDTH = 192  # the label frame: 600 rows x 192 columns, also for the half-size images
STRIP_HEIGHT = 600
HALF_SIZE = (STRIP_WIDTH // 2, STRIP_HEIGHT // 2)  # (width, height) of the half-size copies
CANVAS = 600
# A left strip ends at x = 268 and a right strip starts at x = 332, so the strips' black
# ego-car corners fall on PS2.0's ego car (250..350) and the car's 64 px middle stays black.
LEFT_OFFSET = 268 - STRIP_WIDTH  # 76
RIGHT_OFFSET = 332
SIDES = {"_L": "left", "_R": "right"}
MAX_LABEL_BYTES = 1_000_000  # the real files are about 1 to 3 kB; refuse anything absurd
IMAGES_SUFFIX = "_images"  # Rectangular/20181203_guangqi/<drive>_images/
LABELS_SUFFIX = "_xml"

# A validation split with three categories and both sides, about 1,200 strips.
DEFAULT_VAL_DRIVES = (
    "Grass/parking_key_point0828_cd_L",
    "Oblique/parking_key_point0903_R",
    "Rectangular/parking_key_point1116_yq_L",
)


@dataclass(frozen=True)
class StripSample:
    image_path: Path
    label_path: Path
    drive: str  # e.g. "Oblique/parking_key_point0903_R": category/drive folder name, without _images
    category: str
    side: str  # "left" for drives ending _L, "right" for _R


@dataclass
class StripIndex:
    samples: list[StripSample]
    skipped: list[str] = field(default_factory=list)  # "path: reason" for every file left out


def drive_side(name: str) -> str | None:
    """'left' or 'right' from a drive folder name, None when it ends in neither _L nor _R."""
    for suffix, side in SIDES.items():
        if name.endswith(suffix):
            return side
    return None


def find_strips(root: str | Path) -> StripIndex:
    """Every labelled strip under `root`, sorted by drive and file name.

    A drive is any folder holding images; its labels are in the sibling `<drive>_xml/` folder or,
    failing that, beside the images. This covers `<Cat>/<drive>/N.jpg` with `<Cat>/<drive>_xml/`,
    `Rectangular/20181203_guangqi/<drive>_images/` with `<drive>_xml/`, and image and XML side
    by side. The category is the first folder under `root` (`root` itself may be a category or a
    drive folder). Images without a label, and drives named neither _L nor _R, are skipped by name.
    """
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"{root}: PSDet folder not found")
    index = StripIndex([])
    for folder, files in _image_folders(root):
        name = folder.name.removesuffix(IMAGES_SUFFIX)
        side = drive_side(name)
        if side is None:
            index.skipped.append(f"{folder}: drive name ends neither _L nor _R, so its side is unknown")
            continue
        parts = folder.relative_to(root).parts
        category = parts[0] if len(parts) >= 2 else (root.name if parts else root.parent.name)
        labels_dir = folder.parent / f"{name}{LABELS_SUFFIX}"
        if not labels_dir.is_dir():
            labels_dir = folder
        for image_name in files:
            image_path = folder / image_name
            label_path = labels_dir / f"{image_path.stem}.xml"
            if not label_path.is_file():
                index.skipped.append(f"{image_path}: no label file {label_path}")
                continue
            index.samples.append(StripSample(image_path, label_path, f"{category}/{name}", category, side))
    index.samples.sort(key=lambda s: (s.drive, s.image_path.name))
    for line in index.skipped:
        LOG.debug("skipped %s", line)
    return index


def _image_folders(root: Path) -> list[tuple[Path, list[str]]]:
    """(folder, sorted image names) of every folder under `root` (itself included) with images."""
    found = []
    for dirpath, dirnames, filenames in os.walk(root):
        dirnames.sort()
        images = sorted(f for f in filenames if os.path.splitext(f)[1].lower() in IMAGE_SUFFIXES)
        if images:
            found.append((Path(dirpath), images))
    return sorted(found)


def read_strip_label(path: str | Path) -> np.ndarray:
    """(N, 2) float64 points (u, v) in the 192 x 600 frame; raises LabelError naming the file.

    Every `<polygon><pt>` of every `<object>` is one junction whatever the object's name
    (`01 key_point`, `02_key_point`, ...: the number is no class). A few objects hold two clicks,
    mostly of two different junctions, so every point counts (51,181 over the shared copy, the
    README's count). Objects with `<deleted>1</deleted>` and objects without a point are left out.
    """
    path = Path(path)
    root = _parse_xml(path)
    size = root.find("imagesize")
    if size is not None:
        rows, cols = size.findtext("nrows"), size.findtext("ncols")
        if _number(rows) != STRIP_HEIGHT or _number(cols) != STRIP_WIDTH:
            raise LabelError(f"{path}: <imagesize> is {rows} rows x {cols} columns, "
                             f"not the strip frame of {STRIP_HEIGHT} x {STRIP_WIDTH}")
    texts = []
    for obj in root.iter("object"):
        if (obj.findtext("deleted") or "0").strip() == "1":
            continue
        texts.extend((pt.findtext("x"), pt.findtext("y")) for pt in obj.iterfind("polygon/pt"))
    try:
        points = np.array([[float(x), float(y)] for x, y in texts], dtype=np.float64).reshape(-1, 2)
    except (TypeError, ValueError) as exc:  # None (a missing <x>/<y>) or text that is no number
        raise LabelError(f"{path}: a point has a missing or non-numeric coordinate ({exc})") from exc
    inside = (np.isfinite(points).all(axis=1) & (points[:, 0] >= 0) & (points[:, 0] <= STRIP_WIDTH)
              & (points[:, 1] >= 0) & (points[:, 1] <= STRIP_HEIGHT))
    if not inside.all():
        u, v = points[np.argmin(inside)]
        raise LabelError(f"{path}: point ({u:g}, {v:g}) lies outside the {STRIP_WIDTH} x {STRIP_HEIGHT} frame")
    return points


def _parse_xml(path: Path) -> ET.Element:
    try:
        with path.open("rb") as handle:
            data = handle.read(MAX_LABEL_BYTES + 1)
    except OSError as exc:
        raise LabelError(f"{path}: cannot read ({exc.strerror or exc})") from exc
    if len(data) > MAX_LABEL_BYTES:
        raise LabelError(f"{path}: larger than {MAX_LABEL_BYTES} bytes, not a LabelMe key-point file")
    # LabelMe files declare no entities; refusing them rules out entity-expansion bombs.
    if b"<!ENTITY" in data or b"<!DOCTYPE" in data:
        raise LabelError(f"{path}: declares a DTD or entities, which LabelMe files never do")
    try:
        root = ET.fromstring(data)
    except ET.ParseError as exc:
        raise LabelError(f"{path}: not valid XML ({exc})") from exc
    if root.tag != "annotation":
        raise LabelError(f"{path}: the top element is <{root.tag}>, not a LabelMe <annotation>")
    return root


def _number(text: str | None) -> float | None:
    try:
        return float(text) if text is not None else None
    except ValueError:
        return None


def load_strip(sample: StripSample) -> tuple[np.ndarray, np.ndarray]:
    """The strip as 600 x 192 BGR (half-size copies resized up to the label frame) and its points;
    raises ImageError or LabelError naming the file."""
    points = read_strip_label(sample.label_path)
    image = read_image(sample.image_path)
    height, width = image.shape[:2]
    if (width, height) == HALF_SIZE:
        image = cv2.resize(image, (STRIP_WIDTH, STRIP_HEIGHT), interpolation=cv2.INTER_LINEAR)
    elif (width, height) != (STRIP_WIDTH, STRIP_HEIGHT):
        raise ImageError(f"{sample.image_path}: {width} x {height} px, expected a strip of "
                         f"{STRIP_WIDTH} x {STRIP_HEIGHT} or {HALF_SIZE[0]} x {HALF_SIZE[1]}")
    if labels_painted(image, points):
        # A model trained on these would learn the dots, and scoring on them measures nothing.
        raise ImageError(f"{sample.image_path}: its labels are painted into the image (green dots at the "
                         "labelled points)")
    return image, points


def labels_painted(image_bgr: np.ndarray, points: np.ndarray) -> bool:
    """True when most labelled points sit on saturated green, the annotation tool's dots: the
    whole Brick drive of the shared copy shows its labels this way."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    if len(points) == 0:
        return False
    u = np.clip(np.round(points[:, 0]).astype(np.int64), 2, image_bgr.shape[1] - 3)
    v = np.clip(np.round(points[:, 1]).astype(np.int64), 2, image_bgr.shape[0] - 3)
    offsets = np.arange(-2, 3)
    patches = image_bgr[v[:, None, None] + offsets[None, :, None], u[:, None, None] + offsets[None, None, :]]
    blue, green, red = patches.reshape(len(points), -1, 3).astype(np.float64).mean(axis=1).T
    dotted = (green > 150) & (green - np.maximum(blue, red) > 60)
    return bool(dotted.mean() >= 0.5)


def load_strips(samples: Sequence[StripSample]
                ) -> tuple[list[tuple[StripSample, np.ndarray, np.ndarray]], list[str]]:
    """Load many strips, keeping the good ones and reporting the bad ones by name."""
    return load_each(samples, load_strip)


def strip_offset(side: str) -> int:
    """Canvas column of the strip's first column: 76 on the left side, 332 on the right."""
    if side == "left":
        return LEFT_OFFSET
    if side == "right":
        return RIGHT_OFFSET
    raise ValueError(f"side must be 'left' or 'right', got {side!r}")


def to_canvas(image_bgr: np.ndarray, points: np.ndarray, side: str, directions: np.ndarray | None = None
              ) -> tuple[np.ndarray, GroundTruth]:
    """The strip placed in a black 600 x 600 canvas, and its points as position-only ground truth
    in normalised canvas coordinates (shape SHAPE_UNKNOWN, no slots; direction NaN unless
    `directions` gives pseudo-labels, NaN where unknown: the canvas only shifts, so angles hold)."""
    if image_bgr.shape != (STRIP_HEIGHT, STRIP_WIDTH, 3):
        raise ValueError(f"a strip must be {STRIP_HEIGHT} x {STRIP_WIDTH} x 3 (load_strip resizes half-size "
                         f"copies), got {image_bgr.shape}")
    offset = strip_offset(side)
    canvas = np.zeros((CANVAS, CANVAS, 3), dtype=np.uint8)
    canvas[:, offset:offset + STRIP_WIDTH] = image_bgr
    return canvas, _position_only(np.asarray(points, dtype=np.float64).reshape(-1, 2) + [offset, 0],
                                  (CANVAS, CANVAS), directions)


def strip_truth(points: np.ndarray, directions: np.ndarray | None = None) -> GroundTruth:
    """The points as position-only ground truth normalised in the strip's own 192 x 600 frame, for
    training at the strip's own size; `directions` as for `to_canvas`."""
    return _position_only(points, (STRIP_WIDTH, STRIP_HEIGHT), directions)


def _position_only(points: np.ndarray, frame: tuple[int, int], directions: np.ndarray | None) -> GroundTruth:
    """Points (u, v) of a frame (width, height) as normalised junctions of unknown shape, no slots;
    directions are pixel angles (NaN where unknown), held in normalised space as `Junctions` holds them."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    n = len(points)
    pixel = np.full(n, math.nan) if directions is None else np.asarray(directions, dtype=np.float64)
    junctions = Junctions(x=points[:, 0] / frame[0], y=points[:, 1] / frame[1],
                          direction=direction_from_pixels(pixel, frame), shape=np.full(n, SHAPE_UNKNOWN),
                          score=np.ones(n))
    return GroundTruth(junctions, np.zeros((0, 2), dtype=np.int64))


def from_canvas(x_norm: np.ndarray, y_norm: np.ndarray, side: str) -> tuple[np.ndarray, np.ndarray]:
    """Normalised canvas coordinates back to strip points (u, v) in the 192 x 600 frame."""
    u = np.asarray(x_norm, dtype=np.float64) * CANVAS - strip_offset(side)
    v = np.asarray(y_norm, dtype=np.float64) * CANVAS
    return u, v


def split_by_drive(samples: Sequence[StripSample], val_drives: Sequence[str]
                   ) -> tuple[list[StripSample], list[StripSample]]:
    """(train, val): the strips of `val_drives` go to validation, all others to training.

    Frames of one drive are consecutive video frames, so a split by frame would let validation
    measure memory; every drive lands on exactly one side."""
    known = sorted({s.drive for s in samples})
    unknown = sorted(set(val_drives) - set(known))
    if unknown:
        raise ValueError(f"unknown drive(s) {', '.join(unknown)}; known drives: {', '.join(known)}")
    wanted = set(val_drives)
    train = [s for s in samples if s.drive not in wanted]
    val = [s for s in samples if s.drive in wanted]
    return train, val


def spread_evenly(samples: Sequence[StripSample], count: int | None) -> list[StripSample]:
    """At most `count` of `samples`, spread evenly over them: consecutive frames are near
    duplicates, so the first N would see one stretch of road."""
    if count is None or len(samples) <= count:
        return list(samples)
    picks = np.unique(np.linspace(0, len(samples) - 1, count).round().astype(np.int64))
    return [samples[k] for k in picks]


def spread_per_drive(samples: Sequence[StripSample], per_drive: int | None) -> list[StripSample]:
    """At most `per_drive` strips of each drive, spread evenly over it."""
    return [strip for drive in sorted({s.drive for s in samples})
            for strip in spread_evenly([s for s in samples if s.drive == drive], per_drive)]
