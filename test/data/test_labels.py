"""DMPR-PS label files: flat single-entry lists, missing keys, broken files, predictions."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from labcl_ros.data.labels import (
    LabelError,
    label_dict,
    parse_label,
    parse_prediction,
    prediction_dict,
    read_label,
    write_json,
)
from labcl_ros.structures import SHAPE_L, SHAPE_T, SLOT_PERPENDICULAR, Junctions, Slots

MARKS = [[100.5, 200.5, 100.5, 300.5, 0], [250.5, 200.5, 200.5, 200.5, 1]]


def write(tmp_path, name: str, content: str):
    path = tmp_path / name
    path.write_text(content)
    return path


def test_reads_marks_and_one_based_slots(tmp_path) -> None:
    path = write(tmp_path, "a.json", json.dumps({"marks": MARKS, "slots": [[2, 1, 1, 90]]}))
    truth = read_label(path)
    np.testing.assert_allclose(truth.junctions.x, [100 / 600, 250 / 600])  # (x - 0.5) / 600
    np.testing.assert_allclose(truth.junctions.y, [200 / 600, 200 / 600])
    np.testing.assert_allclose(truth.junctions.direction, [math.pi / 2, math.pi])
    assert truth.junctions.shape.tolist() == [SHAPE_T, SHAPE_L]
    assert truth.junctions.score.tolist() == [1.0, 1.0]
    assert truth.slots.tolist() == [[1, 0]]


def test_flat_single_entry_lists(tmp_path) -> None:
    path = write(tmp_path, "flat.json", json.dumps({"marks": MARKS, "slots": [1, 2, 1, 90]}))
    assert read_label(path).slots.tolist() == [[0, 1]]
    path = write(tmp_path, "one.json", json.dumps({"marks": MARKS[0], "slots": []}))
    truth = read_label(path)
    assert len(truth.junctions) == 1 and truth.slots.shape == (0, 2)


def test_real_sample_with_flat_slot_list(real_samples) -> None:
    truth = read_label(real_samples / "20160816-3-1066.json")
    assert len(truth.junctions) == 2
    assert truth.slots.tolist() == [[1, 0]]


@pytest.mark.parametrize("data", [{}, {"marks": []}, {"marks": [], "slots": []}, {"marks": None, "slots": None}])
def test_missing_or_empty_keys_mean_nothing_labelled(data: dict) -> None:
    truth = parse_label(data)
    assert len(truth.junctions) == 0 and truth.slots.shape == (0, 2)


def test_marks_without_slots() -> None:
    truth = parse_label({"marks": MARKS})
    assert len(truth.junctions) == 2 and len(truth.slots) == 0


def test_image_size_sets_the_normalisation() -> None:
    truth = parse_label({"marks": [[320.5, 120.5, 420.5, 220.5, 0]]}, image_size=(640, 480))
    assert truth.junctions.x[0] == pytest.approx(0.5)
    assert truth.junctions.y[0] == pytest.approx(0.25)
    assert truth.junctions.direction[0] == pytest.approx(math.atan2(100 / 480, 100 / 640))


@pytest.mark.parametrize(("content", "message"), [
    ("{not json", "not valid JSON"),
    ("", "not valid JSON"),
    ("[1, 2]", "top level must be an object"),
    (json.dumps({"marks": [[1, 2, 3]]}), "'marks' must hold rows of 5 numbers"),
    (json.dumps({"marks": [[1, 2, 3, 4, "T"]]}), "malformed marks or slots"),
    (json.dumps({"marks": [[1, 2, 3, 4, 2]]}), "neither 0 \\(T\\) nor 1 \\(L\\)"),
    (json.dumps({"marks": [[1, 2, 3, 4, 0], [1, 2]]}), "malformed marks or slots|rows of 5"),
    (json.dumps({"marks": MARKS, "slots": [[1, 3, 1, 90]]}), "refers to a mark that does not exist"),
    (json.dumps({"marks": MARKS, "slots": [[0, 1, 1, 90]]}), "refers to a mark that does not exist"),
    (json.dumps({"marks": MARKS, "slots": [[2, 2, 1, 90]]}), "refers to a mark that does not exist"),
    (json.dumps({"marks": [], "slots": [[1, 2, 1, 90]]}), "refers to a mark that does not exist"),
    (json.dumps({"marks": MARKS, "slots": [[1.5, 2, 1, 90]]}), "refers to a mark that does not exist"),
    (json.dumps({"marks": MARKS, "slots": [[1e300, 2, 1, 90]]}), "refers to a mark that does not exist"),
])
def test_broken_files_raise_label_error_naming_the_file(tmp_path, content: str, message: str) -> None:
    path = write(tmp_path, "broken-label.json", content)
    with pytest.raises(LabelError, match=message) as info:
        read_label(path)
    assert str(path) in str(info.value)


def test_non_finite_and_unreadable(tmp_path) -> None:
    path = write(tmp_path, "nan.json", '{"marks": [[NaN, 1, 2, 3, 0]]}')
    with pytest.raises(LabelError, match="non-finite"):
        read_label(path)
    with pytest.raises(LabelError, match="missing.json: cannot read"):
        read_label(tmp_path / "missing.json")
    binary = tmp_path / "binary.json"
    binary.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(LabelError, match="binary.json"):
        read_label(binary)


def test_label_dict_round_trip(tmp_path) -> None:
    junctions = Junctions([0.2, 0.7], [0.3, 0.6], [1.0, -2.5], [SHAPE_T, SHAPE_L], [1, 1])
    path = tmp_path / "out" / "gt.json"
    write_json(path, label_dict(junctions, np.array([[1, 0]])))
    truth = read_label(path)
    np.testing.assert_allclose(truth.junctions.x, junctions.x, atol=1e-12)
    np.testing.assert_allclose(truth.junctions.y, junctions.y, atol=1e-12)
    np.testing.assert_allclose(truth.junctions.direction, junctions.direction, atol=1e-12)
    assert truth.junctions.shape.tolist() == [SHAPE_T, SHAPE_L]
    assert truth.slots.tolist() == [[1, 0]]
    assert json.loads(path.read_text())["slots"] == [[2, 1, 1, 90.0]]
    assert not list(path.parent.glob("*.tmp"))


def test_prediction_format_has_trailing_scores() -> None:
    junctions = Junctions([0.2, 0.7], [0.3, 0.6], [1.0, -2.5], [SHAPE_T, SHAPE_L], [0.9, 0.4])
    slots = Slots([0], [1], [0.4], [SLOT_PERPENDICULAR], np.zeros((1, 4, 2)))
    data = prediction_dict(junctions, slots)
    assert [len(m) for m in data["marks"]] == [6, 6]
    assert data["slots"] == [[1, 2, 1, 90.0, 0.4]]
    read_junctions, pairs, slot_scores = parse_prediction(json.loads(json.dumps(data)))
    np.testing.assert_allclose(read_junctions.score, [0.9, 0.4])
    np.testing.assert_allclose(read_junctions.x, junctions.x, atol=1e-12)
    assert pairs.tolist() == [[0, 1]]
    np.testing.assert_allclose(slot_scores, [0.4])
    # A ground-truth file read as a prediction scores 1 everywhere.
    gt_junctions, _, gt_scores = parse_prediction({"marks": MARKS, "slots": [[1, 2, 1, 90]]})
    assert gt_junctions.score.tolist() == [1.0, 1.0] and gt_scores.tolist() == [1.0]
