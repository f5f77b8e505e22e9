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
from labcl_ros.detector import default_model_path
from labcl_ros.structures import SHAPE_T, Junctions, Slots
from labcl_ros.tools.eval import load_detector_params, main

PX = 1.0 / 600.0
SHIPPED_MODEL = default_model_path()
DEFAULT_THRESHOLD = DetectorConfig().decode.score_threshold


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


def test_gt_pred_end_to_end_with_categories_and_skipped_files(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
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
    assert (out / "pr_curve.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    printed = capsys.readouterr().out
    assert "junctions  precision 0.8333  recall 0.8333" in printed
    assert "slots      precision 0.3333  recall 0.3333" in printed
    assert "indoor" in printed and "outdoor" in printed
    assert "skipped 2 files (each listed in" in printed
    # The classes of the errors add up to the operating point: i2's first junction, 20 px off, is
    # both the miss and the false detection.
    errors = summary["junction_errors"]
    assert sum(v for k, v in errors.items() if k.startswith("missed_")) == j["false_negatives"] == 1
    assert sum(v for k, v in errors.items() if k.startswith("false_")) == j["false_positives"] == 1
    assert "missed junctions 1:" in printed and "false junctions 1:" in printed
    # The images are beside the labels, so the misses are counted by paint contrast: flat grey, no paint.
    labels = j["true_positives"] + j["false_negatives"]
    assert (errors["contrast_under_20_labels"], errors["contrast_under_20_missed"]) == (labels, 1)
    assert errors["contrast_20_to_40_labels"] == errors["contrast_over_40_labels"] == 0
    assert f"missed by paint contrast (grey levels): under 20 1 of {labels}" in printed
    assert any(line.startswith("skipped ") and "stray.json" in line for line in printed.splitlines())

    # Now give the broken label a prediction: the bad label is reported by name, the rest still scored.
    (pred / "broken.json").write_text("{}")
    assert main(["--gt", str(data), "--pred", str(pred), "--out", str(out), "--threshold", "0.5"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["images"] == 3 and len(summary["skipped"]) == 2
    assert any("broken" in line and ("not an image" in line or "not valid JSON" in line)
               for line in summary["skipped"])


def test_gt_pred_scores_every_prediction_without_a_threshold(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """A foreign detector's scores need not live on the shipped model's scale."""
    data, pred, out = tmp_path / "ps", tmp_path / "pred", tmp_path / "out"
    make_dataset(data, {"indoor": ["i1", "i2"]})
    write_prediction(pred, "i1", [(150, 200, 0, 0.3), (150, 360, 0, 0.55)], [(0, 1)], [0.3])
    write_prediction(pred, "i2", [(151, 201, 0, 0.7), (150, 361, 0, 1.0)], [(0, 1)], [0.7])
    assert main(["--gt", str(data), "--pred", str(pred), "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    for kind in ("junctions", "slots"):
        assert summary[kind]["threshold"] == 0.0
        assert summary[kind]["recall"] == 1.0 and summary[kind]["precision"] == 1.0
    assert summary["threshold_source"].startswith("every prediction given")
    printed = capsys.readouterr().out
    assert "operating threshold: score >= 0 (every prediction given" in printed
    # Told otherwise, it filters: at 0.5 the 0.3 junction and slot are left out.
    assert main(["--gt", str(data), "--pred", str(pred), "--out", str(out), "--threshold", "0.5"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["junctions"]["recall"] == pytest.approx(3 / 4) and summary["slots"]["recall"] == 0.5
    assert "operating threshold: score >= 0.5 (--threshold)" in capsys.readouterr().out


def test_sweep_reports_each_threshold_from_the_same_predictions(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    data, pred, out = tmp_path / "ps", tmp_path / "pred", tmp_path / "out"
    make_dataset(data, {"indoor": ["i1", "i2"]})
    write_prediction(pred, "i1", [(150, 200, 0, 0.3), (150, 360, 0, 0.55)], [(0, 1)], [0.3])
    write_prediction(pred, "i2", [(151, 201, 0, 0.7), (150, 361, 0, 1.0)], [(0, 1)], [0.7])
    assert main(["--gt", str(data), "--pred", str(pred), "--out", str(out), "--sweep", "0.5", "0.8"]) == 0
    sweep = json.loads((out / "summary.json").read_text())["sweep"]
    assert [row["threshold"] for row in sweep] == [0.5, 0.8]
    # At 0.5: 3 of 4 junctions, 1 of 2 slots, nothing false; at 0.8: 1 junction, no slot.
    assert sweep[0]["junctions"] == {"precision": 1.0, "recall": 0.75, "f1": pytest.approx(6 / 7)}
    assert sweep[0]["slots"] == {"precision": 1.0, "recall": 0.5, "f1": pytest.approx(2 / 3)}
    assert sweep[1]["junctions"]["recall"] == 0.25 and sweep[1]["slots"]["precision"] is None
    printed = capsys.readouterr().out
    assert "threshold sweep, precision / recall (F1):" in printed
    assert "1.0000 / 0.7500 (0.857)" in printed and "n/a / 0.0000 (n/a)" in printed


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
    assert summary["threshold_source"] == f"decode.score_threshold of {params}"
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

    assert (f"operating threshold: score >= {DEFAULT_THRESHOLD:g} (decode.score_threshold of the default detector "
            "config)") in printed
    assert summary["threshold_source"].startswith("decode.score_threshold")

    # Scoring the written predictions at the same threshold reproduces the numbers.
    rescored = tmp_path / "rescored"
    assert main(["--gt", str(data), "--pred", str(out / "predictions"), "--out", str(rescored),
                 "--threshold", str(summary["junctions"]["threshold"])]) == 0
    again = json.loads((rescored / "summary.json").read_text())
    for kind in ("junctions", "slots"):
        for key in ("true_positives", "false_positives", "false_negatives", "predictions", "average_precision"):
            assert again[kind][key] == pytest.approx(summary[kind][key]), (kind, key)

    assert main(["--data", str(data), "--checkpoint", str(tiny_checkpoint), "--out", str(tmp_path / "few"),
                 "--device", "cpu", "--max-images", "3"]) == 0
    few = json.loads((tmp_path / "few" / "summary.json").read_text())
    assert few["images"] == 2 and len(few["skipped"]) == 2  # sorted: corrupt, i1, i2

    # The node's default backend scored it; torch gives the same counts (the outputs agree to 1e-4).
    assert summary["backend"] == "onnx"
    assert main(["--data", str(data), "--checkpoint", str(tiny_checkpoint), "--out", str(tmp_path / "torch"),
                 "--device", "cpu", "--batch-size", "2", "--backend", "torch"]) == 0
    on_torch = json.loads((tmp_path / "torch" / "summary.json").read_text())
    assert on_torch["backend"] == "torch"
    for kind in ("junctions", "slots"):
        for key in ("true_positives", "false_positives", "false_negatives", "predictions"):
            assert on_torch[kind][key] == summary[kind][key], (kind, key)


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


def test_baseline_compares_two_models_on_the_same_images(tmp_path: Path, tiny_checkpoint: Path,
                                                         capsys: pytest.CaptureFixture) -> None:
    data, out = tmp_path / "ps", tmp_path / "out"
    make_dataset(data, {"indoor": ["i1", "i2"], "outdoor": ["o1"]})
    assert main(["--data", str(data), "--checkpoint", str(tiny_checkpoint), "--out", str(out), "--device", "cpu",
                 "--baseline", str(tiny_checkpoint), "--threshold", "0.05", "--resamples", "300"]) == 0
    printed = capsys.readouterr().out
    assert "paired bootstrap, 300 draws of the 3 images by category" in printed
    summary = json.loads((out / "summary.json").read_text())
    assert summary["baseline"] == str(tiny_checkpoint)
    assert sorted(p.name for p in (out / "baseline" / "predictions").iterdir()) == ["i1.json", "i2.json", "o1.json"]
    assert [c["kind"] for c in summary["comparison"]] == ["junctions", "slots"]
    for entry in summary["comparison"]:  # one model against itself: the same counts, no difference
        kind = summary[entry["kind"]]
        assert entry["candidate"]["true_positives"] == entry["baseline"]["true_positives"] == kind["true_positives"]
        assert entry["candidate"]["false_positives"] == kind["false_positives"]
        assert entry["f1_difference"] in (0.0, None) and entry["verdict"] in ("not shown", "undefined")
        assert entry["block"] == 1 and entry["resamples"] == 300

    assert main(["--data", str(data), "--checkpoint", str(tiny_checkpoint), "--out", str(out), "--device", "cpu",
                 "--baseline", str(tiny_checkpoint), "--bootstrap-block", "0"]) == 2
    assert "block = 0" in capsys.readouterr().err
    assert main(["--data", str(data), "--checkpoint", str(tiny_checkpoint), "--out", str(out), "--device", "cpu",
                 "--baseline", str(tmp_path / "absent.pt")]) == 2
    assert "absent.pt" in capsys.readouterr().err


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
    ["--psdet", "p", "--data", "c", "--out", "d"],
    ["--psdet", "p", "--gt", "a", "--pred", "b"],
    ["--psdet", "p", "--max-per-drive", "0"],
    ["--psdet", "p", "--max-images", "3"],
    ["--gt", "a", "--pred", "b", "--sweep", "1.5"],
    ["--data", "c", "--out", "d", "--drives", "all"],
    ["--pseudo-directions", "--gt", "a", "--pred", "b"],
    ["--data", "c", "--out", "d", "--bootstrap-block", "5"],
    ["--psdet", "p", "--resamples", "500"],
    ["--gt", "a", "--pred", "b", "--baseline", "m.pt"],
    ["--data", "c", "--out", "d", "--baseline", "shipped"],
    ["--data", "c", "--out", "d", "--track"],  # single images are never tracked
    ["--bag", "b", "--baseline", "shipped"],
    ["--bag", "b", "--psdet", "p"],
    ["--psdet", "p", "--odom-topic", "/odom"],
    ["--bag", "b", "--max-images", "3"],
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


# --psdet: PSDet strips (LabelMe XML key points in the 192 x 600 frame) placed in the canvas.

def strip_label(points: list[tuple[float, float]]) -> str:
    objects = "".join(f"<object><name>0{k} key_point</name><deleted>0</deleted><polygon><pt><x>{x}</x><y>{y}</y>"
                      f"</pt></polygon></object>" for k, (x, y) in enumerate(points))
    return f"<annotation>{objects}<imagesize><nrows>600</nrows><ncols>192</ncols></imagesize></annotation>"


def write_psdet_strip(root: Path, drive: str, stem: str, points: list[tuple[float, float]], half: bool) -> None:
    """A grey strip with a white dot under every labelled point, at full or half size."""
    scale = 0.5 if half else 1.0
    image = np.full((int(600 * scale), int(192 * scale), 3), 60, np.uint8)
    for x, y in points:
        cv2.circle(image, (round(x * scale), round(y * scale)), max(2, round(4 * scale)), (255, 255, 255), -1)
    category, name = drive.split("/")
    (root / category / name).mkdir(parents=True, exist_ok=True)
    (root / category / f"{name}_xml").mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(root / category / name / f"{stem}.jpg"), image)
    (root / category / f"{name}_xml" / f"{stem}.xml").write_text(strip_label(points))


PSDET_STRIPS = {
    "Oblique/d_R": [("000001", [(40.0, 100.0), (60.0, 260.0), (50.0, 450.0)], True),
                    ("000002", [(150.0, 200.0), (30.0, 10.0)], False),  # (30, 10) lies in the top band
                    ("000003", [(100.0, 300.0)], True)],
    "Grass/g_L": [("000007", [(120.0, 150.0), (140.0, 420.0)], True),
                  ("000008", [(90.0, 590.0)], False)],  # only a band label
}


def make_psdet(root: Path) -> None:
    for drive, strips in PSDET_STRIPS.items():
        for stem, points, half in strips:
            write_psdet_strip(root, drive, stem, points, half)
    write_psdet_strip(root, "Grass/g_L", "000009", [], False)
    (root / "Grass" / "g_L_xml" / "000009.xml").write_text("<annotation><object>")  # malformed
    write_psdet_strip(root, "Grass/g_L", "000010", [], False)
    (root / "Grass" / "g_L_xml" / "000010.xml").unlink()  # an image without a label


def psdet_rows(printed: str) -> dict[str, list[str]]:
    """The position table's rows (the direction table after it has rows per drive too)."""
    positions = printed.split("directions of the matched junctions")[0]
    return {line.split()[0]: line.split() for line in positions.splitlines()
            if line.split() and line.split()[0] in ("Oblique/d_R", "Grass/g_L", "overall")}


def test_psdet_with_the_shipped_model_prints_rows_per_drive_and_a_consistent_summary(
        tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    root, out = tmp_path / "psdet", tmp_path / "out"
    make_psdet(root)
    assert main(["--psdet", str(root), "--checkpoint", str(SHIPPED_MODEL), "--drives", "Oblique/d_R", "Grass/g_L",
                 "--device", "cpu", "--out", str(out), "--batch-size", "2"]) == 0
    printed = capsys.readouterr().out
    assert f"operating threshold: score >= {DEFAULT_THRESHOLD:g}" in printed
    assert "position-only junctions" in printed and "within 10 px" in printed
    assert "within 40 px of the top or bottom edge" in printed
    rows = psdet_rows(printed)
    assert set(rows) == {"Oblique/d_R", "Grass/g_L", "overall"}
    assert rows["Oblique/d_R"][1:3] == ["3", "5"] and rows["Grass/g_L"][1:3] == ["2", "2"]
    assert rows["overall"][1:3] == ["5", "7"]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["mode"] == "psdet" and summary["threshold"] == DEFAULT_THRESHOLD
    assert summary["drives"] == ["Grass/g_L", "Oblique/d_R"]
    overall, groups = summary["overall"], summary["groups"]
    assert overall["images"] == 5 and overall["labels"] == 7 and overall["excluded_labels"] == 2
    for key in ("images", "labels", "true_positives", "false_positives", "false_negatives", "predictions",
                "excluded_labels", "excluded_predictions"):
        assert sum(g[key] for g in groups.values()) == overall[key], key
    for entry in (overall, *groups.values()):
        assert entry["true_positives"] + entry["false_negatives"] == entry["labels"]
        assert entry["true_positives"] + entry["false_positives"] == entry["predictions"]
        assert entry["predictions"] <= entry["predictions_above_floor"]
    assert len(summary["skipped"]) == 2
    assert any("000009.xml" in line for line in summary["skipped"])
    assert any("000010.jpg" in line for line in summary["skipped"])

    # --max-per-drive caps each drive; 'all' takes every drive.
    assert main(["--psdet", str(root), "--checkpoint", str(SHIPPED_MODEL), "--drives", "all", "--device", "cpu",
                 "--max-per-drive", "1", "--out", str(out), "--sweep", str(DEFAULT_THRESHOLD), "0.2"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert {name: g["images"] for name, g in summary["groups"].items()} == {"Grass/g_L": 1, "Oblique/d_R": 1}
    # The sweep at the operating threshold is the overall row.
    at_threshold, low = summary["sweep"]
    assert at_threshold["positions"]["precision"] == summary["overall"]["precision"]
    assert at_threshold["positions"]["recall"] == summary["overall"]["recall"]
    assert low["threshold"] == 0.2 and low["positions"]["recall"] >= at_threshold["positions"]["recall"]


def test_psdet_baseline_is_compared_in_blocks_of_consecutive_frames_by_drive(
        tmp_path: Path, tiny_checkpoint: Path, capsys: pytest.CaptureFixture) -> None:
    root, out = tmp_path / "psdet", tmp_path / "out"
    make_psdet(root)
    assert main(["--psdet", str(root), "--checkpoint", str(tiny_checkpoint), "--baseline", "shipped",
                 "--drives", "all", "--device", "cpu", "--out", str(out), "--bootstrap-block", "2"]) == 0
    printed = capsys.readouterr().out
    # Oblique 3 strips in 2 blocks, Grass 2 readable strips in 1.
    assert "of 3 blocks of 2 consecutive images by drive" in printed
    summary = json.loads((out / "summary.json").read_text())
    assert summary["baseline"] == str(SHIPPED_MODEL) and summary["checkpoint"] == str(tiny_checkpoint)
    (entry,) = summary["comparison"]
    assert entry["kind"] == "positions" and entry["images"] == 5 and entry["units"] == 3
    assert entry["candidate"]["true_positives"] == summary["overall"]["true_positives"]
    assert entry["candidate"]["false_positives"] == summary["overall"]["false_positives"]
    # The baseline's counts are the shipped model's own run.
    assert main(["--psdet", str(root), "--drives", "all", "--device", "cpu", "--out", str(tmp_path / "shipped")]) == 0
    shipped = json.loads((tmp_path / "shipped" / "summary.json").read_text())["overall"]
    assert entry["baseline"]["true_positives"] == shipped["true_positives"]
    assert entry["baseline"]["false_positives"] == shipped["false_positives"]


def test_psdet_maps_canvas_detections_back_to_the_strip(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                       capsys: pytest.CaptureFixture) -> None:
    """A stand-in detector that finds the white dots in the canvas: every label outside the band is
    found, so the strips went into the canvas at their side's offset and came back."""
    from labcl_ros.detector import Detection, Detector

    def detect_dots(self: Detector, images: list[np.ndarray]) -> list[Detection]:
        detections = []
        for image in images:
            assert image.shape == (600, 600, 3)
            count, _, _, centres = cv2.connectedComponentsWithStats((image[..., 0] > 200).astype(np.uint8))
            x, y = centres[1:, 0] + 0.5, centres[1:, 1] + 0.5  # pixel centres to continuous coordinates
            inside = (y >= 40) & (y <= 560)  # what the decoder's boundary keeps
            n = int(inside.sum())
            found = Junctions(x[inside] / 600, y[inside] / 600, np.zeros(n), np.full(n, SHAPE_T), np.full(n, 0.99))
            detections.append(Detection(found, Slots.empty(), (600, 600)))
        return detections

    monkeypatch.setattr(Detector, "detect_batch", detect_dots)
    root, out = tmp_path / "psdet", tmp_path / "out"
    make_psdet(root)
    assert main(["--psdet", str(root), "--checkpoint", str(SHIPPED_MODEL), "--drives", "all", "--device", "cpu",
                 "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    for entry in (summary["overall"], *summary["groups"].values()):
        assert entry["precision"] == 1.0 and entry["recall"] == 1.0
    assert summary["overall"]["true_positives"] == 7
    rows = psdet_rows(capsys.readouterr().out)
    assert rows["overall"][7:9] == ["1.000", "1.000"]


def test_psdet_unknown_drives_and_missing_roots_are_clear_errors(tmp_path: Path,
                                                                 capsys: pytest.CaptureFixture) -> None:
    root = tmp_path / "psdet"
    make_psdet(root)
    # The default validation drives are not in this tree: the error lists the ones that are.
    assert main(["--psdet", str(root), "--checkpoint", str(SHIPPED_MODEL)]) == 2
    err = capsys.readouterr().err
    assert "unknown drive(s)" in err and "known drives: Grass/g_L, Oblique/d_R" in err
    assert main(["--psdet", str(root), "--drives", "Oblique/nope_R"]) == 2
    assert "Oblique/nope_R" in capsys.readouterr().err
    assert main(["--psdet", str(tmp_path / "absent")]) == 2
    assert "absent" in capsys.readouterr().err


# --pseudo-directions: directions read from the paint, scored against labels or counted on strips.

def paint_label_points(path: Path) -> None:
    """LABEL_POINTS painted: an entrance line at x = 150 and a separator running right from each."""
    image = np.full((600, 600, 3), 90, np.uint8)
    cv2.line(image, (150, 100), (150, 460), (235, 235, 235), 7)
    for x, y, _, _ in LABEL_POINTS:
        cv2.line(image, (x, y), (x + 120, y), (235, 235, 235), 7)
    assert cv2.imwrite(str(path), image)


def test_pseudo_directions_against_labels_per_category(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    root, out = tmp_path / "data", tmp_path / "out"
    make_dataset(root, {"painted": ["p1", "p2"], "bare": ["b1"]})
    for stem in ("p1", "p2"):
        for folder in ("all", "painted"):
            paint_label_points(root / "testing" / folder / f"{stem}.jpg")
    (root / "testing" / "all" / "broken.jpg").write_bytes(b"not a jpeg")
    (root / "testing" / "all" / "broken.json").write_text("{}")
    assert main(["--pseudo-directions", "--data", str(root), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    rows = {line.split()[0]: line.split() for line in printed.splitlines() if line.split()}
    assert rows["all"][1:3] == ["6", "0.667"] and float(rows["all"][3]) < 3.0  # median error, degrees
    assert rows["all"][4:] == ["1.000", "1.000"]
    assert rows["painted"][1:3] == ["4", "1.000"] and rows["bare"][1:3] == ["2", "0.000"]
    assert rows["bare"][3:] == ["-", "-", "-"]  # nothing labelled, so no error to give
    assert "broken.jpg" in printed
    summary = json.loads((out / "summary.json").read_text())
    assert summary["mode"] == "pseudo_directions" and summary["rows"][0]["labelled"] == 4
    assert any("broken.jpg" in line for line in summary["skipped"])


def test_pseudo_directions_on_psdet_strips_count_coverage_per_drive(tmp_path: Path,
                                                                    capsys: pytest.CaptureFixture) -> None:
    root = tmp_path / "psdet"
    make_psdet(root)  # white dots, no lines: nothing to read
    write_psdet_strip(root, "Grass/p_L", "000001", [(150.0, 300.0)], False)
    image = np.full((600, 192, 3), 60, np.uint8)
    cv2.line(image, (150, 150), (150, 450), (235, 235, 235), 7)
    cv2.line(image, (150, 300), (20, 300), (235, 235, 235), 7)  # away from the car, on the right edge
    assert cv2.imwrite(str(root / "Grass" / "p_L" / "000001.jpg"), image)
    assert main(["--pseudo-directions", "--psdet", str(root), "--drives", "all"]) == 0
    printed = capsys.readouterr().out
    rows = {line.split()[0]: line.split() for line in printed.splitlines() if line.split()}
    assert rows["Grass/p_L"][1:] == ["1", "1.000"]
    assert rows["Oblique/d_R"][1:] == ["6", "0.000"] and rows["Grass/g_L"][1:] == ["3", "0.000"]
    assert rows["all"][1:] == ["10", "0.100"]
    assert "000009.xml" in printed  # the malformed label, skipped by name


def test_psdet_compares_matched_directions_with_the_paint(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                          capsys: pytest.CaptureFixture) -> None:
    """Two painted junctions whose separators run left (away from the car): a stand-in detector
    finds both, one pointing left and one down, so one of two agrees with the paint."""
    from labcl_ros.data.psdet import LEFT_OFFSET
    from labcl_ros.detector import Detection, Detector

    points = [(150.0, 200.0), (150.0, 400.0)]

    def detect_both(self: Detector, images: list[np.ndarray]) -> list[Detection]:
        x = np.array([(u + LEFT_OFFSET) / 600 for u, _ in points])
        y = np.array([v / 600 for _, v in points])
        found = Junctions(x, y, np.array([math.pi, math.pi / 2]), np.full(2, SHAPE_T), np.full(2, 0.99))
        return [Detection(found, Slots.empty(), (600, 600)) for _ in images]

    monkeypatch.setattr(Detector, "detect_batch", detect_both)
    root, out = tmp_path / "psdet", tmp_path / "out"
    write_psdet_strip(root, "Grass/p_L", "000001", points, False)
    image = np.full((600, 192, 3), 60, np.uint8)
    cv2.line(image, (150, 100), (150, 500), (235, 235, 235), 7)
    for u, v in points:
        cv2.line(image, (round(u), round(v)), (20, round(v)), (235, 235, 235), 7)
    assert cv2.imwrite(str(root / "Grass" / "p_L" / "000001.jpg"), image)
    assert main(["--psdet", str(root), "--checkpoint", str(SHIPPED_MODEL), "--drives", "all", "--device", "cpu",
                 "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "against the directions read from the paint (pseudo-labels, not labels" in printed
    rows = json.loads((out / "summary.json").read_text())["directions_against_pseudo_labels"]
    assert [row["group"] for row in rows] == ["all", "Grass/p_L"]
    assert rows[0]["junctions"] == 2 and rows[0]["labelled"] == 2
    assert rows[0]["within_10_deg"] == 0.5 and rows[0]["within_30_deg"] == 0.5
    assert 40 < rows[0]["median_error_deg"] < 50  # the median of about 0 and 90 degrees


def test_psdet_track_scores_raw_and_tracked_alike_per_strip(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    root, out = tmp_path / "psdet", tmp_path / "out"
    make_psdet(root)
    assert main(["--psdet", str(root), "--track", "--drives", "all", "--device", "cpu", "--out", str(out),
                 "--bootstrap-block", "2"]) == 0
    printed = capsys.readouterr().out
    assert "raw (baseline) against tracked (candidate) output, frame by frame" in printed
    assert "tracking: motion source auto" in printed and "ego-motion per frame" in printed
    summary = json.loads((out / "summary.json").read_text())
    assert summary["mode"] == "track" and summary["tracking"]["enabled"] is True
    (entry,) = summary["comparison"]
    assert entry["kind"] == "positions" and entry["images"] == 5  # the 5 readable strips, in order
    # The raw side is the plain --psdet run's.
    assert main(["--psdet", str(root), "--drives", "all", "--device", "cpu", "--out", str(tmp_path / "raw")]) == 0
    raw = json.loads((tmp_path / "raw" / "summary.json").read_text())["overall"]
    assert entry["baseline"]["true_positives"] == raw["true_positives"]
    assert entry["baseline"]["false_positives"] == raw["false_positives"]
    assert sum(summary["motion_sources"].values()) == 5


def test_bag_mode_scores_a_drive_and_its_tracks(tmp_path: Path, tiny_checkpoint: Path,
                                                capsys: pytest.CaptureFixture) -> None:
    from labcl_ros.bag.drive_bag import DriveBagConfig, write_drive_bag
    from labcl_ros.data.synth.drive import DriveConfig

    bag, out = tmp_path / "drive", tmp_path / "out"
    write_drive_bag(bag, DriveConfig(frames=5, seed=2, turn="none"), DriveBagConfig())
    params = tmp_path / "params.yaml"
    params.write_text("labcl_node:\n  ros__parameters:\n    decode:\n      score_threshold: 0.05\n"
                      "    tracking:\n      motion_source: odometry\n      confirm_hits: 2\n")
    assert main(["--bag", str(bag), "--odom-topic", "/ground_truth/odom", "--checkpoint", str(tiny_checkpoint),
                 "--device", "cpu", "--params", str(params), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "operating threshold: score >= 0.05" in printed
    assert "junctions as tracks (py-motmetrics" in printed and "slots as tracks (py-motmetrics" in printed
    summary = json.loads((out / "summary.json").read_text())
    assert summary["tracking"]["motion_source"] == "odometry" and summary["tracking"]["confirm_hits"] == 2
    assert [c["kind"] for c in summary["comparison"]] == ["junctions", "slots"]
    assert all(c["images"] == 5 for c in summary["comparison"])
    assert summary["motion_sources"]["odometry"] == 4
    assert set(summary["mot"]) == {"junctions", "slots"}
    # Tracking switched off in the params file: nothing tracked to score, one clear error.
    params.write_text("labcl_node:\n  ros__parameters:\n    tracking:\n      enabled: false\n")
    assert main(["--bag", str(bag), "--checkpoint", str(tiny_checkpoint), "--device", "cpu", "--params",
                 str(params)]) == 2
    assert "tracking.enabled is false" in capsys.readouterr().err
