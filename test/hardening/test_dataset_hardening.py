"""Datasets: unreadable images and malformed labels are skipped, each reported by name, and the
good samples still load; no label content makes the loader raise anything but LabelError."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from labcl_ros.data.dataset import find_samples, load_samples
from labcl_ros.data.labels import LabelError, parse_label, read_label

GOOD_LABEL = {"marks": [[100.0, 100.0, 100.0, 150.0, 0], [100.0, 250.0, 100.0, 300.0, 0]], "slots": [[1, 2, 1, 90]]}


def _good_image(path: Path) -> None:
    image = np.full((64, 64, 3), 90, np.uint8)
    cv2.line(image, (10, 10), (50, 50), (255, 255, 255), 2)
    assert cv2.imwrite(str(path), image)


def _dataset(root: Path) -> dict[str, str]:
    """A flat folder with good samples and one of every kind of bad file; the expected skips."""
    root.mkdir()
    for stem in ("good_a", "good_b"):
        _good_image(root / f"{stem}.jpg")
        (root / f"{stem}.json").write_text(json.dumps(GOOD_LABEL))
    bad_images = {
        "garbage.jpg": b"this is not a jpeg",
        "empty.png": b"",
        "fake_magic.jpg": b"\xff\xd8\xff" + bytes(200),
    }
    for name, content in bad_images.items():
        (root / name).write_bytes(content)
        (root / name).with_suffix(".json").write_text(json.dumps(GOOD_LABEL))
    bad_labels = {
        "not_json": "{marks: nope",
        "not_object": "[1, 2, 3]",
        "short_rows": json.dumps({"marks": [[1, 2, 3]], "slots": []}),
        "ragged": json.dumps({"marks": [[1, 2, 3, 4, 0], [1, 2]], "slots": []}),
        "bad_shape": json.dumps({"marks": [[1, 2, 3, 4, 7]], "slots": []}),
        "dangling_slot": json.dumps({"marks": [[1, 2, 3, 4, 0]], "slots": [[1, 5, 1, 90]]}),
        "text_marks": json.dumps({"marks": "ten marks", "slots": []}),
        "nan": '{"marks": [[NaN, 2, 3, 4, 0]], "slots": []}',
        "binary": b"\xff\xfe\x00garbage",
    }
    for stem, content in bad_labels.items():
        _good_image(root / f"{stem}.jpg")
        label = root / f"{stem}.json"
        label.write_bytes(content if isinstance(content, bytes) else content.encode())
    _good_image(root / "unlabelled.jpg")
    _good_image(root / "folder_label.jpg")
    (root / "folder_label.json").mkdir()  # a "label" that is a folder counts as missing
    expected = {name: "unreadable" for name in bad_images}
    expected.update({f"{stem}.json": "" for stem in bad_labels})
    return expected


def test_bad_files_are_skipped_by_name_and_good_samples_load(tmp_path: Path) -> None:
    root = tmp_path / "dataset"
    expected = _dataset(root)
    index = find_samples(root)
    for stem in ("unlabelled", "folder_label"):
        assert [line for line in index.skipped if f"{stem}.jpg: no label file" in line], index.skipped
    loaded, skipped = load_samples(index.samples)

    assert sorted(sample.image_path.stem for sample, _, _ in loaded) == ["good_a", "good_b"]
    assert len(skipped) == len(expected), skipped
    for name, reason in expected.items():
        lines = [line for line in skipped if str(root / name) in line]
        assert len(lines) == 1, f"{name} not reported once in {skipped}"
        assert reason in lines[0]
    for _, image, truth in loaded:
        assert image.shape == (64, 64, 3) and len(truth.junctions) == 2


def test_a_missing_dataset_folder_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match=str(tmp_path / "nowhere")):
        find_samples(tmp_path / "nowhere")


_json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-10**6, 10**6) | st.floats(allow_nan=True) | st.text(max_size=5),
    lambda inner: st.lists(inner, max_size=6) | st.dictionaries(st.sampled_from(["marks", "slots", "x"]), inner,
                                                                max_size=3),
    max_leaves=30,
)


@settings(max_examples=300, deadline=None)
@given(data=_json_values)
def test_any_json_is_a_label_or_a_label_error(data: object) -> None:
    try:
        truth = parse_label(data, (600, 600), "fuzz.json")
    except LabelError as exc:
        assert "fuzz.json" in str(exc)
        return
    assert len(truth.slots) == 0 or truth.slots.max() < len(truth.junctions)


@settings(max_examples=200, deadline=None)
@given(marks=st.lists(st.lists(st.floats(allow_nan=True, allow_infinity=True) | st.integers(-5, 5),
                               min_size=0, max_size=7), max_size=5),
       slots=st.lists(st.lists(st.integers(-3, 8) | st.floats(-3, 8), min_size=0, max_size=5), max_size=4))
def test_malformed_rows_are_a_label_or_a_label_error(marks: list, slots: list) -> None:
    try:
        truth = parse_label({"marks": marks, "slots": slots}, (600, 600), "rows.json")
    except LabelError as exc:
        assert "rows.json" in str(exc)
        return
    assert np.all(np.isfinite(truth.junctions.x)) and np.all(np.isin(truth.junctions.shape, (0, 1)))


def test_read_label_of_a_missing_file_names_it(tmp_path: Path) -> None:
    with pytest.raises(LabelError, match="cannot read") as info:
        read_label(tmp_path / "absent.json")
    assert str(tmp_path / "absent.json") in str(info.value)
