"""The PSDet data pack: every training strip that loads and the validation strips a run takes, in the
copy's layout, at half size as WebP with exact labels; what training leaves out stays out; a pack
over its size is refused; a folder that is no pack is never overwritten."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from labcl_ros.data.psdet import (
    HALF_SIZE,
    find_strips,
    load_strip,
    read_strip_label,
    split_by_drive,
    spread_per_drive,
)
from labcl_ros.data.psdet_pack import MANIFEST, PackError, make_pack

TRAIN_DRIVES = ("Open/drive_a_L", "Grass/drive_b_R")
VAL_DRIVES = ("Oblique/drive_c_R",)


def write_strip(root: Path, drive: str, frame: int, points: list[tuple[float, float]], full_size: bool = False,
                painted: bool = False) -> None:
    """A textured strip with a white line under each point (green dots on the points if
    `painted`, as the copy's Brick drive shows its labels), and its LabelMe XML."""
    rng = np.random.default_rng(frame)
    image = rng.integers(50, 110, (600, 192, 3), dtype=np.uint8)
    for u, v in points:
        image[int(v) - 2:int(v) + 2, :int(u)] = 235
        if painted:
            cv2.circle(image, (int(u), int(v)), 4, (0, 255, 0), -1)
    if not full_size:
        image = cv2.resize(image, HALF_SIZE, interpolation=cv2.INTER_AREA)
    category, name = drive.split("/")
    (root / drive).mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(root / drive / f"{frame:06d}.jpg"), image, [cv2.IMWRITE_JPEG_QUALITY, 75])
    xml = root / category / f"{name}_xml"
    xml.mkdir(exist_ok=True)
    objects = "".join(f"<object><name>0{k} key_point</name><deleted>0</deleted><verified>0</verified><polygon>"
                      f"<username>anonymous</username><pt><x>{u}</x><y>{v}</y></pt></polygon></object>"
                      for k, (u, v) in enumerate(points))
    (xml / f"{frame:06d}.xml").write_text(f"<annotation><filename>{frame:06d}.jpg</filename>{objects}"
                                          "<imagesize><nrows>600</nrows><ncols>192</ncols></imagesize></annotation>")


@pytest.fixture
def copy(tmp_path: Path) -> Path:
    root = tmp_path / "psdet"
    for drive in (*TRAIN_DRIVES, *VAL_DRIVES):
        for frame in range(4):
            write_strip(root, drive, frame, [(120.5, 100 + 40 * frame), (118, 420.25)], full_size=frame == 0)
    for frame in range(2):
        write_strip(root, "Brick/drive_d_R", frame, [(100, 200), (100, 400)], full_size=True, painted=True)
    return root


def test_the_pack_holds_what_training_reads_in_the_copys_layout(copy: Path, tmp_path: Path) -> None:
    out = tmp_path / "pack"
    report = make_pack(copy, out, VAL_DRIVES, val_per_drive=2)
    assert report.train_strips == {"Grass/drive_b_R": 4, "Open/drive_a_L": 4}  # Brick's painted labels left out
    assert report.val_strips == {"Oblique/drive_c_R": 2}
    assert len(report.skipped) == 1 and "2 files in" in report.skipped[0] and "painted" in report.skipped[0]
    manifest = json.loads((out / MANIFEST).read_text())
    assert manifest["val_per_drive"] == 2 and manifest["bytes"] == report.bytes
    assert report.bytes == sum(p.stat().st_size for p in out.rglob("*") if p.is_file() and p.name != MANIFEST)

    packed = find_strips(out)
    original = find_strips(copy)
    train, val = split_by_drive(original.samples, VAL_DRIVES)
    wanted = [s for s in train if not s.drive.startswith("Brick")] + spread_per_drive(val, 2)
    # The same drives and frames, so a run that spreads N per drive over the pack takes the copy's strips.
    assert ([(s.drive, s.image_path.stem, s.side) for s in packed.samples]
            == sorted((s.drive, s.image_path.stem, s.side) for s in wanted))
    assert packed.skipped == []
    by_name = {(s.drive, s.image_path.stem): s for s in original.samples}
    for sample in packed.samples:
        assert sample.image_path.suffix == ".webp"
        assert cv2.imread(str(sample.image_path)).shape[:2] == (HALF_SIZE[1], HALF_SIZE[0])
        source = by_name[(sample.drive, sample.image_path.stem)]
        assert np.array_equal(read_strip_label(sample.label_path), read_strip_label(source.label_path))
        image, _ = load_strip(sample)  # the trainer's reader, up to the label frame
        reference, _ = load_strip(source)
        reference = cv2.resize(cv2.resize(reference, HALF_SIZE, interpolation=cv2.INTER_AREA), (192, 600))
        assert np.abs(image.astype(float) - reference).mean() < 4.0  # grey levels, the WebP loss

    # Made again, the pack is replaced; a pack over its size is refused and leaves nothing behind.
    assert make_pack(copy, out, VAL_DRIVES, val_per_drive=None).val_strips == {"Oblique/drive_c_R": 4}
    with pytest.raises(PackError, match="over its"):
        make_pack(copy, tmp_path / "big", VAL_DRIVES, max_bytes=1000)
    assert not (tmp_path / "big").exists() and not (tmp_path / ".big.partial").exists()


def test_a_folder_that_is_no_pack_is_never_overwritten(copy: Path, tmp_path: Path) -> None:
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("keep")
    with pytest.raises(PackError, match="no data pack"):
        make_pack(copy, tmp_path / "mine", VAL_DRIVES)
    assert (tmp_path / "mine" / "notes.txt").read_text() == "keep"
    with pytest.raises(PackError, match="quality"):
        make_pack(copy, tmp_path / "pack", VAL_DRIVES, quality=101)
