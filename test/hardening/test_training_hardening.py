"""`labcl_train` on a dataset with a broken image and a broken label in both splits: it reports
every bad file by name, trains on the rest, and writes a checkpoint that loads."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
import torch

from labcl_ros.data.synth import generate_dataset
from labcl_ros.model.checkpoint import load_checkpoint
from labcl_ros.tools.train import main as train_main

TINY_CONFIG = """\
model: {backbone: light, input_size: 128, output_stride: 16, feature_channels: 32,
        projector_hidden: 64, projector_out: 32, prototype_hidden: 64}
epochs: 1
batch_size: 2
device: cpu
seed: 3
max_val_images: 4
loss: {bank_size: 32}
"""


@pytest.fixture(scope="module")
def damaged_dataset(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[Path]]:
    """Six synthetic scenes in training/, four in testing/all/, then per split one image that is
    not an image and one label that is not JSON. Returns the root and the damaged files."""
    root = tmp_path_factory.mktemp("damaged")
    generate_dataset(root, 10, 11, test_fraction=0.4, progress=False)
    damaged = []
    for split in (root / "training", root / "testing" / "all"):
        images = sorted(split.glob("*.jpg"))
        assert len(images) >= 2, images
        images[0].write_bytes(b"\xff\xd8\xff\xe0 these bytes are no JPEG")
        images[1].with_suffix(".json").write_text('{"marks": [[1, 2, 3, 4, 0]], "slots": [[1, ')
        damaged += [images[0], images[1].with_suffix(".json")]
    return root, damaged


def test_training_skips_bad_files_by_name_and_trains_on(damaged_dataset: tuple[Path, list[Path]], tmp_path: Path,
                                                        capsys: pytest.CaptureFixture) -> None:
    root, damaged = damaged_dataset
    config = tmp_path / "tiny.yaml"
    config.write_text(TINY_CONFIG)
    out = tmp_path / "run"
    code = train_main(["--config", str(config), "--data", str(root), "--out", str(out), "--no-progress",
                       "--threads", "1"])
    err = capsys.readouterr().err
    assert code == 0, err
    skipped = [line for line in err.splitlines() if line.startswith("skipped ")]
    for path in damaged:
        assert [line for line in skipped if str(path) in line], (path, skipped)
    # One line each (different folders or reasons), then the count and where every name is.
    assert len(skipped) == len(damaged) + 1, skipped
    assert skipped[-1] == f"skipped {len(damaged)} files in all, each listed in {out / 'skipped.txt'}"
    assert len((out / "skipped.txt").read_text().splitlines()) == len(damaged)
    checkpoint = load_checkpoint(out / "last.pt")
    assert checkpoint.training_state["epoch"] == 1
    assert (out / "log.csv").is_file()


def test_a_dataset_with_nothing_usable_is_one_clear_error(damaged_dataset: tuple[Path, list[Path]], tmp_path: Path,
                                                          capsys: pytest.CaptureFixture) -> None:
    root = tmp_path / "all_bad"
    shutil.copytree(damaged_dataset[0] / "training", root / "training")
    for image in (root / "training").glob("*.jpg"):
        image.write_bytes(b"not an image")
    config = tmp_path / "tiny.yaml"
    config.write_text(TINY_CONFIG)
    code = train_main(["--config", str(config), "--data", str(root), "--out", str(tmp_path / "run"),
                       "--no-progress"])
    err = capsys.readouterr().err
    assert code == 2, err
    assert "labcl_train: error:" in err and "no usable training images" in err and "Traceback" not in err, err
    assert not (tmp_path / "run" / "last.pt").exists()


class _CreatesMarker:
    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (open, (str(self.marker), "w"))


def test_resuming_from_a_malicious_checkpoint_runs_nothing(damaged_dataset: tuple[Path, list[Path]],
                                                           tmp_path: Path, tiny_checkpoint: Path,
                                                           capsys: pytest.CaptureFixture) -> None:
    marker = tmp_path / "pwned"
    payload = torch.load(tiny_checkpoint, weights_only=True)
    payload["training_state"] = {"optimizer": _CreatesMarker(marker)}
    evil = tmp_path / "last.pt"
    torch.save(payload, evil)
    config = tmp_path / "tiny.yaml"
    config.write_text(TINY_CONFIG)
    code = train_main(["--config", str(config), "--data", str(damaged_dataset[0]), "--out", str(tmp_path / "run"),
                       "--resume", str(evil), "--no-progress"])
    err = capsys.readouterr().err
    assert code == 2, err
    assert f"{evil}: refused, it holds pickled objects" in err and "Traceback" not in err, err
    assert not marker.exists()
