"""The evaluation runs on tiny data written here: the node's slots at the operating threshold,
the detector decoding down to the floor, PS2.0 folders and PSDet strips detected by a stand-in
that finds the labels, the strip selection, and the paint-read directions (no model)."""

from __future__ import annotations

import math
import re
from pathlib import Path

import cv2
import numpy as np
import pytest

from labcl_ros.config import DetectorConfig
from labcl_ros.data.dataset import find_samples
from labcl_ros.data.labels import label_dict, read_prediction, write_json
from labcl_ros.data.psdet import DEFAULT_VAL_DRIVES, LEFT_OFFSET
from labcl_ros.detector import Detection, Detector, image_slots
from labcl_ros.evaluation import EvalConfig, summarise
from labcl_ros.evaluation.prediction_files import score_prediction_files
from labcl_ros.evaluation.runs import (
    DetectorOptions,
    EvalError,
    ShippedModelError,
    detect_and_score,
    detect_and_score_strips,
    make_detector,
    pseudo_direction_coverage,
    pseudo_directions_against_labels,
    sample_index,
    scored_slots,
    select_strips,
)
from labcl_ros.structures import SHAPE_T, Junctions

PX = 1.0 / 600.0
CONFIG = EvalConfig(score_threshold=0.5, sweep_floor=0.1)
PAINT = (235, 235, 235)
# Two T junctions 160 px apart on an entrance line at x = 150, their separators running right:
# one perpendicular slot at 600 x 600.
ENDS = [(150, 200), (150, 360)]


def t_junctions(points: list[tuple[float, float]], scores: list[float], direction: float = 0.0) -> Junctions:
    n = len(points)
    x, y = (np.array([p[k] for p in points], dtype=np.float64) * PX for k in (0, 1))
    return Junctions(x, y, np.full(n, direction), np.full(n, SHAPE_T), np.array(scores, dtype=np.float64))


def write_scene(folder: Path, stem: str, painted: bool) -> None:
    """A 600 x 600 image labelled with ENDS and their slot; `painted` draws their lines."""
    image = np.full((600, 600, 3), 90, np.uint8)
    if painted:
        cv2.line(image, (150, 100), (150, 460), PAINT, 7)
        for x, y in ENDS:
            cv2.line(image, (x, y), (x + 120, y), PAINT, 7)
    folder.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(folder / f"{stem}.jpg"), image)
    write_json(folder / f"{stem}.json", label_dict(t_junctions(ENDS, [1.0, 1.0]), np.array([[0, 1]])))


def write_strip(root: Path, drive: str, stem: str, points: list[tuple[float, float]], painted: bool) -> None:
    """A full-size PSDet strip (192 x 600) with its LabelMe key points; `painted` draws an
    entrance line at u = 150 and, from each point, a separator running left, away from the car."""
    image = np.full((600, 192, 3), 60, np.uint8)
    if painted:
        cv2.line(image, (150, 100), (150, 500), PAINT, 7)
        for u, v in points:
            cv2.line(image, (round(u), round(v)), (20, round(v)), PAINT, 7)
    category, name = drive.split("/")
    (root / category / name).mkdir(parents=True, exist_ok=True)
    (root / category / f"{name}_xml").mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(root / category / name / f"{stem}.jpg"), image)
    pts = "".join(f"<object><name>0{k} key_point</name><deleted>0</deleted><polygon><pt><x>{u}</x><y>{v}</y></pt>"
                  f"</polygon></object>" for k, (u, v) in enumerate(points))
    (root / category / f"{name}_xml" / f"{stem}.xml").write_text(f"<annotation>{pts}</annotation>")


def stand_in(monkeypatch: pytest.MonkeyPatch, found: Junctions) -> None:
    """Every image detects `found`, with the slots the Detector's rules infer from them."""
    def detect_batch(self: Detector, images: list[np.ndarray]) -> list[Detection]:
        return [Detection(found, image_slots(found, (600, 600), self.config), (600, 600)) for _ in images]

    monkeypatch.setattr(Detector, "detect_batch", detect_batch)


def test_scored_slots_are_the_nodes_above_the_threshold_and_the_floors_below() -> None:
    """A 0.3 junction between the two ends blocks their slot at the floor; the node, with only the
    junctions above 0.5, infers it. The floor's 0.4 slot stays for the low part of the curve."""
    config = DetectorConfig()
    found = t_junctions([*ENDS[:1], (150, 280), *ENDS[1:], (400, 200), (400, 360)], [0.9, 0.3, 0.95, 0.4, 0.45])
    detection = Detection(found, image_slots(found, (600, 600), config), (600, 600))
    assert detection.slots.pairs.tolist() == [[3, 4]]
    slots = scored_slots(detection, 0.5, config)
    assert slots.pairs.tolist() == [[0, 2], [3, 4]]  # indices into all decoded junctions
    assert slots.score.tolist() == [0.9, 0.4] and slots.polygon.shape == (2, 4, 2)


def test_make_detector_decodes_down_to_the_floor_and_names_what_it_runs(tiny_checkpoint: Path) -> None:
    config = DetectorConfig()
    options = DetectorOptions(checkpoint=tiny_checkpoint, device="cpu", backend="torch")
    detector, sweep_config, model = make_detector(options, config, 0.05)
    assert detector.config == sweep_config and sweep_config.decode.score_threshold == 0.05
    assert sweep_config.slots == config.slots and sweep_config.decode.nms_distance == config.decode.nms_distance
    assert (model.checkpoint, model.device, model.backend) == (tiny_checkpoint, "cpu", detector.backend.name)


def test_make_detector_errors_say_whether_the_shipped_model_failed(tmp_path: Path, tiny_checkpoint: Path,
                                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    broken = tmp_path / "broken.pt"
    broken.write_bytes(b"not a checkpoint")
    with pytest.raises(EvalError, match="broken.pt") as named:
        make_detector(DetectorOptions(checkpoint=broken, device="cpu"), DetectorConfig(), 0.1)
    assert not isinstance(named.value, ShippedModelError)
    monkeypatch.setattr("labcl_ros.detector.default_model_path", lambda: broken)
    with pytest.raises(ShippedModelError, match="broken.pt"):
        make_detector(DetectorOptions(device="cpu"), DetectorConfig(), 0.1)
    with pytest.raises(EvalError, match="device must be"):
        make_detector(DetectorOptions(checkpoint=tiny_checkpoint, device="tpu"), DetectorConfig(), 0.1)


def test_sample_index_caps_by_name_and_refuses_an_empty_split(tmp_path: Path) -> None:
    for stem in ("c", "a", "b"):
        write_scene(tmp_path / "flat", stem, painted=False)
    assert [s.image_path.stem for s in sample_index(tmp_path / "flat", "testing", 2).samples] == ["a", "b"]
    (tmp_path / "empty").mkdir()
    with pytest.raises(EvalError, match="empty: no images with labels found"):
        sample_index(tmp_path / "empty", "testing")


def test_detect_and_score_writes_predictions_that_score_the_same_as_files(
        tmp_path: Path, tiny_checkpoint: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    root, predictions = tmp_path / "ps", tmp_path / "predictions"
    for category, stem in (("indoor", "i1"), ("outdoor", "o1")):
        for folder in ("all", category):
            write_scene(root / "testing" / folder, stem, painted=False)
    (root / "testing" / "all" / "broken.jpg").write_bytes(b"not an image")
    write_json(root / "testing" / "all" / "broken.json", {"marks": [], "slots": []})
    # Both ends found, the second below the threshold; one false junction far from them.
    found = t_junctions([*ENDS, (450, 100)], [0.9, 0.3, 0.8])
    stand_in(monkeypatch, found)
    run = detect_and_score(find_samples(root, "testing"), DetectorOptions(tiny_checkpoint, "cpu", "torch", 2),
                           DetectorConfig(), CONFIG, predictions)
    assert [r.name for r in run.results] == ["i1", "o1"] and [r.category for r in run.results] == ["indoor", "outdoor"]
    assert len(run.skipped) == 1 and "broken.jpg" in run.skipped[0]
    assert run.model.checkpoint == tiny_checkpoint
    summary = summarise(run.results, CONFIG.score_threshold)
    point = summary.junctions.operating
    assert (point.true_positives, point.false_positives, point.false_negatives) == (2, 2, 2)
    assert summary.slots.operating.true_positives == 0  # its second end is below the threshold
    assert summary.slots.num_predictions == 2  # each image's floor slot (0.3), for the curve
    junctions, pairs, slot_scores = read_prediction(predictions / "i1.json")
    assert np.allclose(junctions.x, found.x) and np.allclose(junctions.score, found.score)
    assert pairs.tolist() == [[0, 1]] and slot_scores.tolist() == [0.3]
    rescored, skipped = score_prediction_files(root, predictions, "testing", CONFIG)
    assert skipped == [f"{root / 'testing' / 'all' / 'broken.json'}: no prediction broken.json in {predictions}"]
    again = summarise(rescored, CONFIG.score_threshold)
    # Both read the image, so both count every label by its paint contrast, alike.
    assert [sum(labels for labels, _ in r.junction_errors.by_contrast) for r in run.results] == [2, 2]
    assert [r.junction_errors for r in rescored] == [r.junction_errors for r in run.results]
    for kind in ("junctions", "slots"):
        assert getattr(again, kind).operating == getattr(summary, kind).operating
        assert getattr(again, kind).average_precision == pytest.approx(getattr(summary, kind).average_precision)


def make_strips(root: Path) -> None:
    for drive in ("Grass/a_L", "Grass/b_L"):
        for stem in ("000001", "000002", "000003"):
            write_strip(root, drive, stem, [(150.0, 200.0), (150.0, 400.0)], painted=True)
    (root / "Grass" / "b_L" / "000004.jpg").write_bytes(b"no label beside it")


def test_select_strips_takes_the_drives_asked_for_spread_over_each(tmp_path: Path) -> None:
    make_strips(tmp_path)
    every = select_strips(tmp_path, ["all"])
    assert every.drives == ["Grass/a_L", "Grass/b_L"] and len(every.samples) == 6
    assert len(every.skipped) == 1 and "000004.jpg" in every.skipped[0]
    capped = select_strips(tmp_path, ["Grass/b_L"], max_per_drive=2)
    assert [(s.drive, s.image_path.stem) for s in capped.samples] == [("Grass/b_L", "000001"), ("Grass/b_L", "000003")]
    with pytest.raises(EvalError, match=f"unknown drive.*{re.escape(DEFAULT_VAL_DRIVES[0])}.*known drives: Grass/a_L"):
        select_strips(tmp_path)
    (tmp_path / "none").mkdir()
    with pytest.raises(EvalError, match="no labelled PSDet strips found"):
        select_strips(tmp_path / "none")


def test_strips_are_scored_by_position_in_their_own_frame(tmp_path: Path, tiny_checkpoint: Path,
                                                          monkeypatch: pytest.MonkeyPatch) -> None:
    """The stand-in finds both labels in the canvas, pointing left as the paint does, plus one
    junction far from any label and one in the top band, which is left out."""
    make_strips(tmp_path)
    canvas = [(u + LEFT_OFFSET, v) for u, v in ((150.0, 200.0), (150.0, 400.0), (40.0, 300.0), (150.0, 10.0))]
    stand_in(monkeypatch, t_junctions(canvas, [0.9, 0.9, 0.9, 0.9], direction=math.pi))
    options = DetectorOptions(tiny_checkpoint, "cpu", "torch", 4)
    run = detect_and_score_strips(select_strips(tmp_path, ["all"]), options, DetectorConfig(), CONFIG)
    assert len(run.results) == 6 and run.position_config.boundary == DetectorConfig().decode.boundary
    for result in run.results:
        assert result.match.matched_label.tolist() == [0, 1, -1] and result.excluded_scores.tolist() == [0.9]
    assert [row.group for row in run.directions] == ["all", "Grass/a_L", "Grass/b_L"]
    overall = run.directions[0].as_dict()
    assert overall["junctions"] == overall["labelled"] == 12 and overall["within_10_deg"] == 1.0
    assert len(run.skipped) == 1


def test_a_run_that_reads_no_strip_is_an_error(tmp_path: Path, tiny_checkpoint: Path) -> None:
    write_strip(tmp_path, "Grass/a_L", "000001", [(150.0, 200.0)], painted=False)
    (tmp_path / "Grass" / "a_L" / "000001.jpg").write_bytes(b"not an image")
    with pytest.raises(EvalError, match=r"no strip could be scored \(1 files skipped\)"):
        detect_and_score_strips(select_strips(tmp_path, ["all"]), DetectorOptions(tiny_checkpoint, "cpu", "torch"),
                                DetectorConfig(), CONFIG)


def test_pseudo_directions_against_labels_per_category(tmp_path: Path) -> None:
    for category, stem, painted in (("painted", "p1", True), ("bare", "b1", False)):
        for folder in ("all", category):
            write_scene(tmp_path / "testing" / folder, stem, painted)
    rows, skipped = pseudo_directions_against_labels(sample_index(tmp_path, "testing"))
    assert [row.group for row in rows] == ["all", "bare", "painted"] and skipped == []
    painted = rows[2].as_dict()
    assert painted["junctions"] == painted["labelled"] == 2 and painted["within_10_deg"] == 1.0
    assert rows[1].as_dict()["labelled"] == 0 and rows[0].as_dict()["labelled_share"] == 0.5
    write_scene(tmp_path / "testing" / "all", "u1", painted=True)  # in no category folder
    rows, _ = pseudo_directions_against_labels(sample_index(tmp_path, "testing"))
    assert [row.group for row in rows] == ["all", "bare", "painted"] and rows[0].as_dict()["junctions"] == 6
    for path in (tmp_path / "testing" / "all").glob("u1.*"):
        path.unlink()
    (tmp_path / "testing" / "all" / "p1.jpg").write_bytes(b"not an image")
    (tmp_path / "testing" / "all" / "b1.jpg").write_bytes(b"not an image")
    with pytest.raises(EvalError, match=r"no image could be read \(2 files skipped\)"):
        pseudo_directions_against_labels(sample_index(tmp_path, "testing"))


def test_pseudo_direction_coverage_per_drive(tmp_path: Path) -> None:
    write_strip(tmp_path, "Grass/a_L", "000001", [(150.0, 300.0)], painted=True)
    write_strip(tmp_path, "Grass/b_L", "000001", [(150.0, 300.0), (150.0, 450.0)], painted=False)
    rows, skipped = pseudo_direction_coverage(select_strips(tmp_path, ["all"]))
    assert [(row.group, row.junctions, row.labelled) for row in rows] == [
        ("all", 3, 1), ("Grass/a_L", 1, 1), ("Grass/b_L", 2, 0)]
    assert all(row.errors_deg is None for row in rows) and skipped == []
