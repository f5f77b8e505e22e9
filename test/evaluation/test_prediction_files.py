"""Scoring prediction files against labels on tiny folders written here: files paired by stem,
the unpaired and unreadable ones skipped by name, the image's own size, categories, the cap."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from labcl_ros.data.labels import label_dict, prediction_dict, write_json
from labcl_ros.evaluation import EvalConfig
from labcl_ros.evaluation.prediction_files import score_prediction_files
from labcl_ros.evaluation.runs import EvalError
from labcl_ros.structures import SHAPE_T, Junctions, Slots

CONFIG = EvalConfig(score_threshold=0.5)


def points(xy: list[tuple[float, float]], size: int) -> Junctions:
    """T junctions pointing right at pixel positions of a `size` x `size` image, score 0.9."""
    n = len(xy)
    x, y = (np.array([p[k] for p in xy], dtype=np.float64) / size for k in (0, 1))
    return Junctions(x, y, np.zeros(n), np.full(n, SHAPE_T), np.full(n, 0.9))


def write_pair(labels: Path, predictions: Path, stem: str, shift_px: float, size: int = 600) -> None:
    """A label of two junctions, and a prediction of the same two `shift_px` to the right."""
    labelled = [(100.0, 150.0), (100.0, 400.0)]
    write_json(labels / f"{stem}.json", label_dict(points(labelled, size), np.zeros((0, 2)), (size, size)))
    moved = points([(x + shift_px, y) for x, y in labelled], size)
    write_json(predictions / f"{stem}.json", prediction_dict(moved, Slots.empty(), (size, size)))


def test_files_pair_by_stem_and_the_rest_are_skipped_by_name(tmp_path: Path) -> None:
    labels, predictions = tmp_path / "labels", tmp_path / "predictions"
    write_pair(labels, predictions, "a", 3.0)
    write_pair(labels, predictions, "b", 15.0)  # beyond 10 px: both missed, both false
    write_json(labels / "c.json", {"marks": [], "slots": []})  # no prediction
    write_json(predictions / "stray.json", {"marks": [], "slots": []})  # no label
    (predictions / "d.json").write_text("{\"marks\": [[1")
    write_json(labels / "d.json", {"marks": [], "slots": []})
    results, skipped = score_prediction_files(labels, predictions, "testing", CONFIG)
    assert [r.name for r in results] == ["a", "b"] and [r.category for r in results] == [None, None]
    assert skipped[:2] == [f"{predictions / 'stray.json'}: no label stray.json in {labels}",
                           f"{labels / 'c.json'}: no prediction c.json in {predictions}"]
    assert len(skipped) == 3 and "d.json" in skipped[2] and "not valid JSON" in skipped[2]
    assert results[0].junctions.num_labels == 2 and (results[0].junctions.matched_label >= 0).all()
    assert (results[1].junctions.matched_label == -1).all()
    capped, _ = score_prediction_files(labels, predictions, "testing", CONFIG, max_images=1)
    assert [r.name for r in capped] == ["a"]


def test_coordinates_are_normalised_with_the_image_beside_the_label(tmp_path: Path) -> None:
    """6 px in a 300 px image are 12 px at the protocol's 600 px: no match once the image says so."""
    labels, predictions = tmp_path / "labels", tmp_path / "predictions"
    write_pair(labels, predictions, "small", 6.0, size=300)
    assert (score_prediction_files(labels, predictions, "testing", CONFIG)[0][0].junctions.matched_label >= 0).all()
    assert cv2.imwrite(str(labels / "small.jpg"), np.full((300, 300, 3), 90, np.uint8))
    results, _ = score_prediction_files(labels, predictions, "testing", CONFIG)
    assert (results[0].junctions.matched_label == -1).all()


def test_categories_come_from_the_testing_sub_folders(tmp_path: Path) -> None:
    root, predictions = tmp_path / "ps", tmp_path / "predictions"
    write_pair(root / "testing" / "all", predictions, "i1", 0.0)
    (root / "testing" / "indoor").mkdir()
    for folder in ("all", "indoor"):
        assert cv2.imwrite(str(root / "testing" / folder / "i1.jpg"), np.full((600, 600, 3), 90, np.uint8))
    results, skipped = score_prediction_files(root, predictions, "testing", CONFIG)
    assert [r.category for r in results] == ["indoor"] and skipped == []


def test_missing_folders_and_no_labels_are_clear_errors(tmp_path: Path) -> None:
    (tmp_path / "empty").mkdir()
    with pytest.raises(EvalError, match="absent: prediction folder not found"):
        score_prediction_files(tmp_path, tmp_path / "absent", "testing", CONFIG)
    with pytest.raises(EvalError, match="absent: label folder not found"):
        score_prediction_files(tmp_path / "absent", tmp_path / "empty", "testing", CONFIG)
    with pytest.raises(EvalError, match="empty: no label files found"):
        score_prediction_files(tmp_path / "empty", tmp_path / "empty", "testing", CONFIG)
