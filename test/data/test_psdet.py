"""The PSDet strip reader: the three folder layouts, both image sizes, odd and deleted objects, bad
files skipped by name, the canvas round trip, the own-size labels, the split by drive, and the shared copy's counts."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from labcl_ros.data.dataset import ImageError
from labcl_ros.data.labels import LabelError
from labcl_ros.data.psdet import (
    CANVAS,
    DEFAULT_VAL_DRIVES,
    MAX_LABEL_BYTES,
    StripSample,
    find_strips,
    from_canvas,
    labels_painted,
    load_strip,
    load_strips,
    read_strip_label,
    split_by_drive,
    strip_offset,
    strip_truth,
    to_canvas,
)
from labcl_ros.geometry import direction_to_pixels
from labcl_ros.structures import SHAPE_UNKNOWN

SHARED_PSDET = Path(__file__).resolve().parents[2].parent / "shared" / "psdet"


def label_xml(points: list[tuple[object, object]], names: list[str] | None = None,
              deleted: list[int] | None = None, imagesize: tuple[int, int] | None = (600, 192)) -> str:
    """A LabelMe annotation as the PSDet files write it: one object per point."""
    names = names or ["01 key_point"] * len(points)
    deleted = deleted or [0] * len(points)
    objects = "".join(
        f"<object><name>{name}</name><deleted>{gone}</deleted><verified>0</verified><id>{k}</id>"
        f"<polygon><username>anonymous</username><pt><x>{x}</x><y>{y}</y></pt></polygon></object>"
        for k, ((x, y), name, gone) in enumerate(zip(points, names, deleted)))
    size = ("" if imagesize is None else
            f"<imagesize><nrows>{imagesize[0]}</nrows><ncols>{imagesize[1]}</ncols></imagesize>")
    return f"<annotation><filename>x.jpg</filename><folder>f</folder>{objects}{size}</annotation>"


def write_strip(image_path: Path, label_path: Path | None, points: list[tuple[object, object]],
                half: bool = True, **xml: object) -> None:
    """A tiny strip (96 x 300 or 192 x 600) with a bright dot under each point, and its XML."""
    scale = 0.5 if half else 1.0
    image = np.full((int(600 * scale), int(192 * scale), 3), 70, np.uint8)
    for x, y in points:
        try:
            cv2.circle(image, (int(float(x) * scale), int(float(y) * scale)), 3, (255, 255, 255), -1)
        except ValueError:
            pass
    image_path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(image_path), image)
    if label_path is not None:
        label_path.parent.mkdir(parents=True, exist_ok=True)
        label_path.write_text(label_xml(points, **xml))  # type: ignore[arg-type]


def make_tree(root: Path) -> None:
    """All three layouts: <Cat>/<drive>/ + <drive>_xml/, the guangqi _images/ + _xml/, side by side."""
    write_strip(root / "Oblique" / "d0903_R" / "000001.jpg", root / "Oblique" / "d0903_R_xml" / "000001.xml",
                [(40, 100), (50, 300)], half=True)
    write_strip(root / "Oblique" / "d0903_R" / "000000.jpg", root / "Oblique" / "d0903_R_xml" / "000000.xml",
                [(40, 120)], half=False)
    write_strip(root / "Rectangular" / "20181203_guangqi" / "gq_L_images" / "000005.jpg",
                root / "Rectangular" / "20181203_guangqi" / "gq_L_xml" / "000005.xml", [(150, 200)])
    write_strip(root / "Brick" / "zd_R" / "000002.jpg", root / "Brick" / "zd_R" / "000002.xml", [(60, 400)])
    write_strip(root / "Brick" / "zd_R" / "000003.jpg", None, [])  # no label: skipped by name


def test_find_strips_reads_all_three_layouts_in_sorted_order(tmp_path: Path) -> None:
    make_tree(tmp_path)
    index = find_strips(tmp_path)
    assert [(s.drive, s.image_path.name) for s in index.samples] == [
        ("Brick/zd_R", "000002.jpg"),
        ("Oblique/d0903_R", "000000.jpg"),
        ("Oblique/d0903_R", "000001.jpg"),
        ("Rectangular/gq_L", "000005.jpg"),
    ]
    guangqi = index.samples[-1]
    assert guangqi.category == "Rectangular" and guangqi.side == "left"
    assert guangqi.label_path == tmp_path / "Rectangular" / "20181203_guangqi" / "gq_L_xml" / "000005.xml"
    assert index.samples[0].label_path == tmp_path / "Brick" / "zd_R" / "000002.xml"
    assert {s.side for s in index.samples[:3]} == {"right"}
    assert len(index.skipped) == 1 and "000003.jpg" in index.skipped[0] and "no label" in index.skipped[0]
    assert find_strips(tmp_path).samples == index.samples  # deterministic
    # A category folder or a drive folder as the root works too.
    assert [s.drive for s in find_strips(tmp_path / "Oblique").samples] == ["Oblique/d0903_R"] * 2
    assert [s.drive for s in find_strips(tmp_path / "Oblique" / "d0903_R").samples] == ["Oblique/d0903_R"] * 2


def test_a_drive_without_side_is_skipped_by_name_and_a_missing_root_is_an_error(tmp_path: Path) -> None:
    write_strip(tmp_path / "Open" / "mystery" / "1.jpg", tmp_path / "Open" / "mystery_xml" / "1.xml", [(9, 99)])
    index = find_strips(tmp_path)
    assert index.samples == [] and "mystery" in index.skipped[0] and "_L nor _R" in index.skipped[0]
    with pytest.raises(FileNotFoundError, match="absent"):
        find_strips(tmp_path / "absent")


def test_both_image_sizes_load_at_the_label_frame(tmp_path: Path) -> None:
    make_tree(tmp_path)
    samples = {s.image_path.name: s for s in find_strips(tmp_path).samples}
    half_image, half_points = load_strip(samples["000001.jpg"])
    full_image, full_points = load_strip(samples["000000.jpg"])
    assert half_image.shape == full_image.shape == (600, 192, 3)
    assert half_image.dtype == np.uint8
    np.testing.assert_array_equal(half_points, [[40, 100], [50, 300]])
    np.testing.assert_array_equal(full_points, [[40, 120]])
    # The drawn dots sit under the labelled points in both (the half-size one after resizing up).
    assert half_image[100, 40].mean() > 200 and half_image[300, 50].mean() > 200
    assert full_image[120, 40].mean() > 200 and full_image[300, 100].mean() < 100


def test_other_image_sizes_are_an_image_error(tmp_path: Path) -> None:
    image, label = tmp_path / "d_L" / "1.jpg", tmp_path / "d_L_xml" / "1.xml"
    write_strip(image, label, [(10, 50)])
    assert cv2.imwrite(str(image), np.zeros((600, 600, 3), np.uint8))
    sample = StripSample(image, label, "x/d_L", "x", "left")
    with pytest.raises(ImageError, match=r"1\.jpg: 600 x 600 px"):
        load_strip(sample)


def test_odd_object_names_and_deleted_objects(tmp_path: Path) -> None:
    path = tmp_path / "a.xml"
    path.write_text(label_xml([(1, 2), (3.5, 4), (5, 6), (7, 8), (192, 600)],
                              names=["01 key_point", "02_key_point", "07_key_point", "02_key_point1", "whatever"],
                              deleted=[0, 0, 1, 0, 0]))
    points = read_strip_label(path)
    assert points.dtype == np.float64
    np.testing.assert_array_equal(points, [[1, 2], [3.5, 4], [7, 8], [192, 600]])  # the frame's far edge is in


def test_every_point_of_a_multi_click_object_counts_and_pointless_objects_are_ignored(tmp_path: Path) -> None:
    path = tmp_path / "multi.xml"
    path.write_text("<annotation><object><name>04_key_point</name><deleted>0</deleted><polygon>"
                    "<pt><x>95</x><y>217</y></pt><pt><x>97</x><y>500</y></pt></polygon></object>"
                    "<object><name>01 key_point</name><polygon></polygon></object>"
                    "<object><name>no polygon</name></object></annotation>")
    np.testing.assert_array_equal(read_strip_label(path), [[95, 217], [97, 500]])
    path.write_text("<annotation></annotation>")
    assert read_strip_label(path).shape == (0, 2)


@pytest.mark.parametrize("content, message", [
    ("<annotation><object><polygon><pt><x>1</x>", "not valid XML"),
    (label_xml([("abc", 5)]), "non-numeric"),
    ("<annotation><object><polygon><pt><x>4</x></pt></polygon></object></annotation>", "missing"),
    (label_xml([(-1, 5)]), "outside"),
    (label_xml([(10, 600.5)]), "outside"),
    (label_xml([(193, 5)]), "outside"),
    (label_xml([("nan", 5)]), "outside"),
    (label_xml([(10, 5)], imagesize=(300, 96)), "imagesize"),
    ("<annotation><imagesize><nrows>600</nrows></imagesize></annotation>", "imagesize"),
    ("<labels/>", "LabelMe"),
    ('<?xml version="1.0"?><!DOCTYPE a [<!ENTITY x "y">]><annotation>&x;</annotation>', "entities"),
    ("", "not valid XML"),
])
def test_bad_labels_are_a_label_error_naming_the_file(tmp_path: Path, content: str, message: str) -> None:
    path = tmp_path / "bad_label.xml"
    path.write_text(content)
    with pytest.raises(LabelError, match=message) as info:
        read_strip_label(path)
    assert str(path) in str(info.value)


def test_huge_and_unreadable_label_files_are_refused(tmp_path: Path) -> None:
    huge = tmp_path / "huge.xml"
    huge.write_bytes(b"<annotation>" + b" " * MAX_LABEL_BYTES + b"</annotation>")
    with pytest.raises(LabelError, match="huge.xml: larger than"):
        read_strip_label(huge)
    with pytest.raises(LabelError, match="gone.xml: cannot read"):
        read_strip_label(tmp_path / "gone.xml")


def test_load_strips_skips_bad_files_by_name(tmp_path: Path) -> None:
    make_tree(tmp_path)
    (tmp_path / "Oblique" / "d0903_R_xml" / "000001.xml").write_text("<annotation><object>")  # malformed
    (tmp_path / "Brick" / "zd_R" / "000002.jpg").write_bytes(b"not a jpeg")
    loaded, skipped = load_strips(find_strips(tmp_path).samples)
    assert [s.image_path.name for s, _, _ in loaded] == ["000000.jpg", "000005.jpg"]
    assert len(skipped) == 2
    assert any("000001.xml" in line and "not valid XML" in line for line in skipped)
    assert any("000002.jpg" in line for line in skipped)


@pytest.mark.parametrize("side, offset", [("left", 76), ("right", 332)])
def test_canvas_places_the_strip_beside_the_ego_car_and_round_trips(side: str, offset: int) -> None:
    assert strip_offset(side) == offset
    strip = np.full((600, 192, 3), 200, np.uint8)
    strip[:, 0] = (1, 2, 3)  # mark the strip's first column
    points = np.array([[0.0, 0.0], [40.5, 100.25], [191.0, 599.0], [192.0, 600.0]])
    canvas, truth = to_canvas(strip, points, side)
    assert canvas.shape == (CANVAS, CANVAS, 3) and canvas.dtype == np.uint8
    np.testing.assert_array_equal(canvas[:, offset], np.tile([1, 2, 3], (600, 1)))
    assert canvas[:, offset + 1:offset + 192].min() == 200
    assert canvas[:, :offset].max() == 0 and canvas[:, offset + 192:].max() == 0
    # The left strip ends at 268, the right one starts at 332: the car's middle stays black.
    assert canvas[:, 268:332].max() == 0
    junctions = truth.junctions
    np.testing.assert_allclose(junctions.x, (points[:, 0] + offset) / 600)
    np.testing.assert_allclose(junctions.y, points[:, 1] / 600)
    assert np.all(junctions.shape == SHAPE_UNKNOWN) and np.all(np.isnan(junctions.direction))
    assert np.all(junctions.score == 1)
    assert truth.slots.shape == (0, 2) and truth.slots.dtype == np.int64
    u, v = from_canvas(junctions.x, junctions.y, side)
    np.testing.assert_allclose(np.stack([u, v], axis=1), points, atol=1e-9)


def test_strip_truth_normalises_in_the_strips_own_frame_and_keeps_pixel_directions() -> None:
    points = np.array([[48.0, 150.0], [96.0, 300.0], [0.0, 600.0]])
    directions = np.array([math.pi, math.pi / 3, math.nan])
    junctions = strip_truth(points, directions).junctions
    np.testing.assert_allclose(junctions.x, points[:, 0] / 192)
    np.testing.assert_allclose(junctions.y, points[:, 1] / 600)
    np.testing.assert_allclose(direction_to_pixels(junctions.direction[:2], (192, 600)), directions[:2], atol=1e-12)
    assert np.isnan(junctions.direction[2]) and np.all(junctions.shape == SHAPE_UNKNOWN)
    assert np.isnan(strip_truth(points).junctions.direction).all()


def test_canvas_refuses_wrong_sizes_and_sides() -> None:
    with pytest.raises(ValueError, match="600 x 192"):
        to_canvas(np.zeros((300, 96, 3), np.uint8), np.zeros((0, 2)), "left")
    with pytest.raises(ValueError, match="side"):
        strip_offset("middle")
    canvas, truth = to_canvas(np.zeros((600, 192, 3), np.uint8), np.zeros((0, 2)), "right")
    assert len(truth.junctions) == 0


def test_split_by_drive_puts_every_drive_on_one_side(tmp_path: Path) -> None:
    samples = [StripSample(tmp_path / f"{d}{k}.jpg", tmp_path / f"{d}{k}.xml", f"Cat{d}/drive{d}_L", f"Cat{d}", "left")
               for d in range(4) for k in range(3)]
    train, val = split_by_drive(samples, ["Cat1/drive1_L", "Cat3/drive3_L"])
    assert {s.drive for s in val} == {"Cat1/drive1_L", "Cat3/drive3_L"}
    assert {s.drive for s in train} == {"Cat0/drive0_L", "Cat2/drive2_L"}
    assert not {s.drive for s in train} & {s.drive for s in val}
    assert len(train) + len(val) == len(samples)
    with pytest.raises(ValueError, match=r"unknown drive\(s\) Cat9/x_L; known drives: Cat0/drive0_L"):
        split_by_drive(samples, ["Cat1/drive1_L", "Cat9/x_L"])


@pytest.fixture
def shared_psdet() -> Path:
    if not SHARED_PSDET.is_dir():
        pytest.skip(f"the shared PSDet copy is not at {SHARED_PSDET}")
    return SHARED_PSDET


def test_the_shared_copy_has_the_readme_counts(shared_psdet: Path) -> None:
    index = find_strips(shared_psdet)
    assert index.skipped == []
    assert len(index.samples) == 12_377
    drives = {s.drive for s in index.samples}
    assert len(drives) == 20
    assert set(DEFAULT_VAL_DRIVES) <= drives
    assert "Rectangular/parking_key_point1130_gq_L" in drives
    assert {s.category for s in index.samples} == {"Brick", "Curve", "Grass", "Oblique", "Open", "Rectangular",
                                                   "Trapezoidal"}
    assert all(s.side == ("left" if s.drive.endswith("_L") else "right") for s in index.samples)
    points = [read_strip_label(s.label_path) for s in index.samples]
    assert sum(len(p) for p in points) == 51_181
    v = np.concatenate(points)[:, 1]
    assert np.count_nonzero((v < 30) | (v > 570)) == 2_996  # the README's count near the edges
    train, val = split_by_drive(index.samples, DEFAULT_VAL_DRIVES)
    assert len({s.category for s in val}) == 3 and len(train) + len(val) == 12_377


def test_strips_with_their_labels_painted_in_are_skipped_by_name(tmp_path: Path) -> None:
    folder = tmp_path / "Brick" / "drive_R"
    points = [(60, 100), (60, 300), (70, 450)]
    write_strip(folder / "000000.jpg", tmp_path / "Brick" / "drive_R_xml" / "000000.xml", points, half=False)
    image = cv2.imread(str(folder / "000000.jpg"))
    assert not labels_painted(image, np.array(points, dtype=float))
    for x, y in points:  # the annotation tool's dots, as in the shared copy's Brick drive
        cv2.circle(image, (x, y), 3, (0, 255, 0), -1)
    assert labels_painted(image, np.array(points, dtype=float))
    assert cv2.imwrite(str(folder / "000001.jpg"), image)
    (tmp_path / "Brick" / "drive_R_xml" / "000001.xml").write_text(label_xml(points))
    loaded, skipped = load_strips(find_strips(tmp_path).samples)
    assert [sample.image_path.name for sample, _, _ in loaded] == ["000000.jpg"]
    assert len(skipped) == 1 and "000001.jpg" in skipped[0] and "painted" in skipped[0]
    assert not labels_painted(image, np.zeros((0, 2)))
