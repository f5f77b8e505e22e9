"""`labcl_eval` end to end: scoring prediction folders, detecting with a tiny checkpoint, params files."""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from labcl_ros.config import ConfigError, DetectorConfig
from labcl_ros.data.labels import label_dict, prediction_dict, read_label, write_json
from labcl_ros.structures import SHAPE_T, Junctions, Slots
from labcl_ros.tools.eval import load_detector_params, main

PX = 1.0 / 600.0


def junctions(points: list[tuple[float, float, float, float]]) -> Junctions:
    """(x px, y px, direction deg, score) T junctions at 600 x 600."""
    x, y, deg, score = (np.array(c, dtype=np.float64) for c in zip(*points))
    return Junctions(x * PX, y * PX, np.radians(deg), np.full(len(x), SHAPE_T), score)


# One perpendicular slot (a above b, the slot to the right of the entrance).
LABEL_POINTS = [(150, 200, 0, 1.0), (150, 360, 0, 1.0)]


def write_image(path: Path, size: int = 600) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), np.full((size, size, 3), 90, np.uint8))


def make_dataset(root: Path, categories: dict[str, list[str]]) -> None:
    """testing/all plus category sub-folders, every image labelled with LABEL_POINTS."""
    for category, stems in categories.items():
        for stem in stems:
            for folder in ("all", category):
                write_image(root / "testing" / folder / f"{stem}.jpg")
                write_json(root / "testing" / folder / f"{stem}.json",
                           label_dict(junctions(LABEL_POINTS), np.array([[0, 1]])))


def write_prediction(folder: Path, stem: str, points: list[tuple[float, float, float, float]],
                     pairs: list[tuple[int, int]], slot_scores: list[float]) -> None:
    predicted = junctions(points)
    a, b = (np.array(c, dtype=np.int64) for c in zip(*pairs)) if pairs else (np.zeros(0), np.zeros(0))
    slots = Slots(a, b, np.array(slot_scores), np.zeros(len(slot_scores)))
    write_json(folder / f"{stem}.json", prediction_dict(predicted, slots))


def test_gt_pred_end_to_end_with_categories_and_skipped_files(tmp_path: Path, capsys: pytest.CaptureFixture,
                                                             caplog: pytest.LogCaptureFixture) -> None:
    data, pred, out = tmp_path / "ps", tmp_path / "pred", tmp_path / "out"
    make_dataset(data, {"indoor": ["i1", "i2"], "outdoor": ["o1"]})
    # i1: both junctions and the slot found; a low-score extra junction is a false positive below 0.5.
    write_prediction(pred, "i1", [(153, 200, 5, 0.9), (150, 358, -5, 0.8), (400, 400, 0, 0.3)], [(0, 1)], [0.8])
    # i2: the first junction 20 px off, so its slot is missed as well; a spurious slot scores 0.6.
    write_prediction(pred, "i2", [(170, 200, 0, 0.9), (150, 360, 0, 0.7)], [(0, 1)], [0.6])
    # o1: slot predicted with its ends swapped (b, a), so it does not match.
    write_prediction(pred, "o1", [(150, 200, 0, 0.9), (150, 360, 0, 0.9)], [(1, 0)], [0.9])
    (pred / "stray.json").write_text("{}")  # a prediction with no label
    (data / "testing" / "all" / "broken.jpg").write_bytes(b"not an image")
    (data / "testing" / "all" / "broken.json").write_text("{\"marks\": [[1, 2")  # bad JSON and bad image

    assert main(["--gt", str(data), "--pred", str(pred), "--out", str(out), "--threshold", "0.5"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["images"] == 3
    j, s = summary["junctions"], summary["slots"]
    assert (j["true_positives"], j["false_positives"], j["false_negatives"]) == (5, 1, 1)
    assert j["predictions"] == 7 and j["labels"] == 6
    assert j["precision"] == pytest.approx(5 / 6) and j["recall"] == pytest.approx(5 / 6)
    assert (s["true_positives"], s["false_positives"], s["false_negatives"]) == (1, 2, 2)
    assert s["average_precision"] is not None and 0 < s["average_precision"] < 1
    assert set(summary["categories"]) == {"indoor", "outdoor"}
    assert summary["categories"]["indoor"]["images"] == 2
    assert summary["categories"]["indoor"]["slots"]["precision"] == pytest.approx(0.5)
    assert summary["categories"]["outdoor"]["slots"]["true_positives"] == 0
    assert summary["pred"] == str(pred)
    # broken: no prediction for it (reported), stray: no label (reported).
    assert len(summary["skipped"]) == 2
    assert any("stray.json" in line for line in summary["skipped"])
    assert any("broken.json" in line for line in summary["skipped"])
    assert "stray.json" in caplog.text
    assert (out / "pr_curve.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    printed = capsys.readouterr().out
    assert "junctions  precision 0.8333  recall 0.8333" in printed
    assert "slots      precision 0.3333  recall 0.3333" in printed
    assert "indoor" in printed and "outdoor" in printed
    assert "skipped 2 files" in printed

    # Now give the broken label a prediction: the bad label is reported by name, the rest still scored.
    (pred / "broken.json").write_text("{}")
    assert main(["--gt", str(data), "--pred", str(pred), "--out", str(out), "--threshold", "0.5"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["images"] == 3 and len(summary["skipped"]) == 2
    assert any("broken" in line and ("not an image" in line or "not valid JSON" in line)
               for line in summary["skipped"])


def test_params_threshold_sets_the_operating_point(tmp_path: Path) -> None:
    data, pred, out = tmp_path / "ps", tmp_path / "pred", tmp_path / "out"
    make_dataset(data, {"indoor": ["i1"]})
    write_prediction(pred, "i1", [(150, 200, 0, 0.9), (150, 360, 0, 0.4)], [(0, 1)], [0.4])
    params = tmp_path / "labcl.yaml"
    params.write_text("labcl_node:\n  ros__parameters:\n    frame_id: map\n    decode:\n"
                      "      score_threshold: 0.3\n")
    assert main(["--gt", str(data), "--pred", str(pred), "--out", str(out), "--params", str(params)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["junctions"]["threshold"] == 0.3
    assert summary["slots"]["true_positives"] == 1
    assert main(["--gt", str(data), "--pred", str(pred), "--out", str(out), "--threshold", "0.5"]) == 0  # default 0.5
    assert json.loads((out / "summary.json").read_text())["slots"]["true_positives"] == 0


def test_detect_and_score_end_to_end_with_a_tiny_checkpoint(tmp_path: Path, tiny_checkpoint: Path,
                                                          capsys: pytest.CaptureFixture) -> None:
    data, out = tmp_path / "ps", tmp_path / "out"
    make_dataset(data, {"indoor": ["i1", "i2"], "outdoor": ["o1"]})
    for folder in ("all", "outdoor"):  # a second size: predictions are normalised per image
        write_image(data / "testing" / folder / "o2.jpg", size=320)
        write_json(data / "testing" / folder / "o2.json",
                   label_dict(junctions(LABEL_POINTS), np.array([[0, 1]]), image_size=(320, 320)))
    (data / "testing" / "all" / "corrupt.jpg").write_bytes(b"\xff\xd8 truncated")
    write_json(data / "testing" / "all" / "corrupt.json", {"marks": [], "slots": []})
    write_image(data / "testing" / "all" / "unlabelled.jpg", size=64)

    code = main(["--data", str(data), "--checkpoint", str(tiny_checkpoint), "--out", str(out),
                 "--device", "cpu", "--batch-size", "2"])
    assert code == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["checkpoint"] == str(tiny_checkpoint) and summary["data"] == str(data)
    assert summary["images"] == 4
    assert len(summary["skipped"]) == 2  # the corrupt image and the image without a label
    assert set(summary["categories"]) == {"indoor", "outdoor"}
    assert summary["categories"]["outdoor"]["images"] == 2
    written = sorted(p.stem for p in (out / "predictions").glob("*.json"))
    assert written == ["i1", "i2", "o1", "o2"]
    # Every prediction carries its score; the count matches what was scored.
    marks = [json.loads((out / "predictions" / f"{stem}.json").read_text())["marks"] for stem in written]
    assert summary["junctions"]["predictions"] > 0  # a random model still scores above the 0.05 floor
    assert sum(len(m) for m in marks) == summary["junctions"]["predictions"]
    assert all(len(row) == 6 and 0.05 <= row[5] <= 1 for m in marks for row in m)
    assert summary["junctions"]["labels"] == 8 and summary["slots"]["labels"] == 4
    assert (out / "pr_curve.png").is_file()
    printed = capsys.readouterr().out
    assert "junctions  precision" in printed and "slots      precision" in printed

    # Scoring the written predictions reproduces the numbers.
    rescored = tmp_path / "rescored"
    assert main(["--gt", str(data), "--pred", str(out / "predictions"), "--out", str(rescored)]) == 0
    again = json.loads((rescored / "summary.json").read_text())
    for kind in ("junctions", "slots"):
        for key in ("true_positives", "false_positives", "false_negatives", "predictions", "average_precision"):
            assert again[kind][key] == pytest.approx(summary[kind][key]), (kind, key)

    assert main(["--data", str(data), "--checkpoint", str(tiny_checkpoint), "--out", str(tmp_path / "few"),
                 "--device", "cpu", "--max-images", "3"]) == 0
    few = json.loads((tmp_path / "few" / "summary.json").read_text())
    assert few["images"] == 2 and len(few["skipped"]) == 2  # sorted: corrupt, i1, i2


def test_real_samples_scored_against_themselves_are_perfect(real_samples: Path, tmp_path: Path,
                                                           capsys: pytest.CaptureFixture) -> None:
    pred = tmp_path / "pred"
    for label_path in sorted(real_samples.glob("*.json")):
        truth = read_label(label_path)
        slots = Slots(truth.slots[:, 0], truth.slots[:, 1], np.ones(len(truth.slots)), np.zeros(len(truth.slots)))
        write_json(pred / label_path.name, prediction_dict(truth.junctions, slots))
    assert main(["--gt", str(real_samples), "--pred", str(pred), "--out", str(tmp_path / "out")]) == 0
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["images"] == 3 and summary["skipped"] == []
    for kind in ("junctions", "slots"):
        assert summary[kind]["labels"] > 0
        assert summary[kind]["precision"] == 1.0 and summary[kind]["recall"] == 1.0
        assert summary[kind]["average_precision"] == pytest.approx(1.0)


def test_missing_checkpoint_is_one_clear_error(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    make_dataset(tmp_path / "ps", {"indoor": ["i1"]})
    missing = tmp_path / "nope.pt"
    assert main(["--data", str(tmp_path / "ps"), "--checkpoint", str(missing), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("labcl_eval: error:") and "nope.pt" in err and "Traceback" not in err


def test_no_labels_or_missing_folders_are_clear_errors(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    (tmp_path / "empty").mkdir()
    assert main(["--gt", str(tmp_path / "empty"), "--pred", str(tmp_path / "empty")]) == 2
    assert "no label files" in capsys.readouterr().err
    assert main(["--gt", str(tmp_path / "absent"), "--pred", str(tmp_path / "empty")]) == 2
    assert "absent" in capsys.readouterr().err


@pytest.mark.parametrize("argv", [
    [],
    ["--gt", "a"],
    ["--gt", "a", "--pred", "b", "--data", "c", "--out", "d"],
    ["--data", "c"],
    ["--data", "c", "--out", "d", "--batch-size", "0"],
])
def test_bad_argument_combinations_exit_with_usage(argv: list[str], capsys: pytest.CaptureFixture) -> None:
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == 2
    assert "labcl_eval: error:" in capsys.readouterr().err


REPO_PARAMS = Path(__file__).resolve().parents[2] / "config" / "labcl.yaml"


def test_the_node_params_file_gives_the_default_detector_config() -> None:
    assert load_detector_params(REPO_PARAMS) == DetectorConfig()


def test_load_detector_params_from_ros_params_files(tmp_path: Path) -> None:
    nested = tmp_path / "nested.yaml"
    nested.write_text("labcl_node:\n  ros__parameters:\n    frame_id: map\n"
                      "    decode:\n      score_threshold: 0.4\n    slots:\n      depth_parallel_m: 2.5\n")
    config = load_detector_params(nested)
    assert config.decode.score_threshold == 0.4 and config.slots.depth_parallel_m == 2.5
    assert config.decode.nms_distance == DetectorConfig().decode.nms_distance  # the rest keep their defaults
    flat = tmp_path / "flat.yaml"
    flat.write_text("/**:\n  ros__parameters:\n    decode.nms_distance: 0.05\n    geometry.metres_per_pixel: 0.02\n")
    config = load_detector_params(flat)
    assert config.decode.nms_distance == 0.05 and config.geometry.metres_per_pixel == 0.02
    typo = tmp_path / "typo.yaml"
    typo.write_text("labcl_node:\n  ros__parameters:\n    decode.score_treshold: 0.4\n")
    with pytest.raises(ConfigError, match="decode.score_treshold"):
        load_detector_params(typo)
    out_of_range = tmp_path / "range.yaml"
    out_of_range.write_text("labcl_node:\n  ros__parameters:\n    decode:\n      score_threshold: 1.5\n")
    with pytest.raises(ConfigError, match="score_threshold"):
        load_detector_params(out_of_range)


def test_load_detector_params_from_a_plain_mapping(tmp_path: Path) -> None:
    plain = tmp_path / "plain.yaml"
    plain.write_text(f"decode:\n  score_threshold: 0.25\nslots:\n  bridge_angle: {math.radians(10)}\n")
    config = load_detector_params(plain)
    assert config.decode.score_threshold == 0.25 and config.slots.bridge_angle == pytest.approx(math.radians(10))
    plain.write_text("decode:\n  unknown: 1\n")
    with pytest.raises(ConfigError, match="unknown"):
        load_detector_params(plain)
    plain.write_text("slots:\n  parallel_min_sq: 0.5\n  parallel_max_sq: 0.2\n")
    with pytest.raises(ConfigError, match="plain.yaml.*parallel_min_sq"):
        load_detector_params(plain)


def test_bad_params_file_exits_with_a_message(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("decode: [1, 2\n")
    assert main(["--gt", str(tmp_path), "--pred", str(tmp_path), "--params", str(bad)]) == 2
    assert "bad.yaml" in capsys.readouterr().err
