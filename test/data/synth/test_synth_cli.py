"""`labcl_synth` (labcl_ros/tools/synth.py): writing a dataset, its statistics, bad input."""

from __future__ import annotations

from pathlib import Path

import cv2
import pytest

from labcl_ros.data.dataset import find_samples
from labcl_ros.tools.synth import main


def test_writes_a_dataset_and_prints_its_statistics(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "ds"
    assert main(["--out", str(out), "--count", "6", "--seed", "2", "--test-fraction", "0.5", "--no-progress"]) == 0
    assert "wrote " in capsys.readouterr().out
    written = len(find_samples(out, "training").samples) + len(find_samples(out, "testing").samples)
    assert written == 6
    assert main(["--stats", str(out)]) == 0
    report = capsys.readouterr().out
    for row in ("junctions per image", "T : L", "entrance length", "entrance orientation", "x quartiles",
                "closest pair", "slots per image", "no slot", "slot end shapes", "background cells", "L : T"):
        assert row in report, row
    assert "7.37 : 1" in report  # the PS2.0 column


@pytest.mark.parametrize("argv, message", [
    (["--out", "{tmp}/ds"], "--count"),
    (["--out", "{tmp}/ds", "--count", "2", "--test-fraction", "1.5"], "--test-fraction"),
    (["--out", "{tmp}/ds", "--count", "2", "--near-car", "-0.1"], "--near-car"),
    (["--out", "{tmp}/ds", "--count", "2", "--workers", "0"], "--workers"),
    (["--out", "{tmp}/file", "--count", "2"], "not a folder"),
    (["--stats", "{tmp}/missing"], "not found"),
    (["--stats", "{tmp}/empty"], "no labelled images"),
])
def test_bad_input_gives_one_message_and_a_nonzero_exit(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                         argv: list[str], message: str) -> None:
    (tmp_path / "file").write_text("x")
    (tmp_path / "empty" / "training").mkdir(parents=True)
    assert main([a.format(tmp=tmp_path) for a in argv]) != 0
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


def test_contact_sheet(tmp_path: Path) -> None:
    sheet = tmp_path / "docs" / "sheet.jpg"
    assert main(["--sheet", str(sheet), "--seed", "1", "--count", "2"]) == 0
    image = cv2.imread(str(sheet))
    assert image.shape == (300, 1200, 3)  # 4 columns of 300 px, the unused two black
    assert image[:, :600].std() > 10 and image[:, 600:].max() < 40
