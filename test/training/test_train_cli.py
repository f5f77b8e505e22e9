"""`labcl_train` end to end on tiny configs: training, resume, the embedding plot, the ablation table,
the config overrides, the PSDet pack, and one clear error (no traceback) for bad input."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import torch
import yaml

from labcl_ros.model.checkpoint import load_checkpoint
from labcl_ros.model.network import TRAINING_ONLY_PREFIXES
from labcl_ros.tools.train import apply_overrides, build_parser, main
from labcl_ros.training.config import DataSource
from labcl_ros.training.trainer import Trainer


def write_config(path, config) -> str:
    path.write_text(yaml.safe_dump(config.to_dict()))
    return str(path)


def test_train_resume_and_plot_embeddings(make_config, synthetic_data, tmp_path, capsys) -> None:
    config = write_config(tmp_path / "tiny.yaml", make_config(epochs=2))
    out = tmp_path / "run"
    common = ["--config", config, "--data", str(synthetic_data), "--out", str(out), "--no-progress"]
    assert main([*common, "--epochs", "1", "--max-images", "3", "--seed", "4"]) == 0
    assert load_checkpoint(out / "last.pt").training_state["epoch"] == 1
    capsys.readouterr()
    # Without --config: the run's recorded config, its overrides included (3 images, seed 4); only the
    # one override given now (a second epoch) is a change.
    assert main(["--resume", str(out / "last.pt"), "--epochs", "2", "--data", str(synthetic_data), "--out", str(out),
                 "--no-progress"]) == 0
    assert "the resumed run changes epochs;" in capsys.readouterr().err
    checkpoint = load_checkpoint(out / "last.pt")
    assert checkpoint.training_state["epoch"] == 2 and checkpoint.metadata["train_images"] == 3
    assert checkpoint.metadata["train_config"]["seed"] == 4
    assert (out / "log.csv").read_text().count("\n") == 3  # header and two epochs

    figure = tmp_path / "figure7.png"
    assert main(["--plot-embeddings", str(out / "last.pt"), "--data", str(synthetic_data), "--out", str(figure)]) == 0
    assert figure.stat().st_size > 10_000
    assert "junction cells" in capsys.readouterr().out


def test_ablation_prints_the_five_rows_with_two_seeds_for_baseline_and_full(make_config, synthetic_data, tmp_path,
                                                                           capsys, monkeypatch) -> None:
    config = write_config(tmp_path / "tiny.yaml", make_config(epochs=1, max_images=2))
    out = tmp_path / "ablation"
    assert main(["--ablation", "--config", config, "--data", str(synthetic_data), "--out", str(out),
                 "--no-progress"]) == 0
    table = capsys.readouterr().out
    for row in ("| baseline | 3 |", "| baseline | 4 |", "| CL | 3 |", "| CL + hard negatives | 3 |",
                "| CL + attraction | 3 |", "| CL + hard negatives + attraction | 3 |",
                "| CL + hard negatives + attraction | 4 |"):
        assert row in table
    assert table.count("\n| ") == 8  # the header and seven runs
    assert (out / "ablation.md").read_text().rstrip().endswith(table.rstrip().splitlines()[-1])
    assert "still to train" not in (out / "ablation.md").read_text()
    contrastive = load_checkpoint(out / "cl_attraction" / "last.pt").metadata["train_config"]["loss"]
    assert contrastive["contrastive"] and contrastive["further_attraction"] and not contrastive["hard_negatives"]
    for seed in (3, 4):
        baseline = load_checkpoint(out / f"baseline_seed{seed}" / "last.pt").metadata["train_config"]
        assert not baseline["loss"]["contrastive"] and baseline["seed"] == seed

    # Finished rows are reused from their result.json alone (the checkpoints may be gone); another
    # budget in the same folder is refused, and so is a damaged result.
    for checkpoint in out.glob("*/*.pt"):
        checkpoint.unlink()
    assert main(["--ablation", "--config", config, "--data", str(synthetic_data), "--out", str(out),
                 "--no-progress"]) == 0
    assert capsys.readouterr().out == table
    assert not list(out.glob("*/*.pt"))  # nothing trained again
    # A run stopped on its way leaves the table of the runs so far, naming the rest.
    (out / "cl_hard_negatives_attraction_seed4" / "result.json").unlink()
    hints: list[str | None] = []
    monkeypatch.setattr(Trainer, "fit", lambda self: hints.append(self.continue_hint) or "interrupted")
    assert main(["--ablation", "--config", config, "--data", str(synthetic_data), "--out", str(out),
                 "--no-progress"]) == 130  # as after Ctrl-C
    partial = (out / "ablation.md").read_text()
    assert partial.count("\n| ") == 7 and "still to train: cl_hard_negatives_attraction_seed4" in partial
    assert hints == ["the same labcl_train --ablation command (it resumes this run)"]  # not --resume
    monkeypatch.undo()
    assert main(["--ablation", "--config", config, "--data", str(synthetic_data), "--out", str(out),
                 "--no-progress", "--epochs", "2"]) == 2
    assert "another config" in capsys.readouterr().err
    (out / "cl" / "result.json").write_text("{")
    assert main(["--ablation", "--config", config, "--data", str(synthetic_data), "--out", str(out),
                 "--no-progress"]) == 2
    assert "not an ablation result" in capsys.readouterr().err


def test_ship_writes_an_inference_model_and_init_fine_tunes_from_it(make_config, synthetic_data, tmp_path,
                                                                    capsys) -> None:
    config = write_config(tmp_path / "tiny.yaml", make_config(epochs=1, max_images=2))
    run = tmp_path / "run"
    assert main(["--config", config, "--data", str(synthetic_data), "--out", str(run), "--no-progress"]) == 0
    model = tmp_path / "shipped.pt"
    assert main(["--ship", str(run / "last.pt"), "--out", str(model), "--threshold", "0.9",
                 "--trained-on", "six scenes", "--command", "labcl_train ..."]) == 0
    shipped = load_checkpoint(model)
    assert not shipped.has_training_parts and shipped.training_state is None
    assert all(v.dtype == torch.float16 for v in torch.load(model, weights_only=True)["state_dict"].values()
               if v.is_floating_point())
    assert shipped.metadata["operating_threshold"] == 0.9 and shipped.metadata["trained_on"] == "six scenes"
    assert shipped.metadata["name"] == "shipped" and shipped.metadata["epochs_completed"] == 1
    assert "wrote" in capsys.readouterr().out
    # Fine-tuning: a new run from the shipped weights, the training-only heads fresh.
    tuned = tmp_path / "tuned"
    assert main(["--config", config, "--data", str(synthetic_data), "--out", str(tuned), "--no-progress",
                 "--init", str(model)]) == 0
    assert load_checkpoint(tuned / "last.pt").metadata["init"] == str(model)
    with pytest.raises(SystemExit) as exit_info:  # no threshold: a usage error
        main(["--ship", str(run / "last.pt"), "--out", str(model)])
    assert exit_info.value.code == 2 and "--threshold" in capsys.readouterr().err


def test_bad_input_gives_one_error_line(make_config, synthetic_data, tmp_path, capsys, tiny_checkpoint) -> None:
    config = write_config(tmp_path / "tiny.yaml", make_config())
    assert main(["--config", config, "--data", str(tmp_path / "missing"), "--out", str(tmp_path / "o")]) == 2
    assert main(["--config", config, "--data", str(synthetic_data), "--out", str(tmp_path / "o"),
                 "--batch-size", "0"]) == 2
    broken = tmp_path / "broken.yaml"
    broken.write_text("loss: {temprature: 0.1}\n")
    assert main(["--config", str(broken), "--data", str(synthetic_data), "--out", str(tmp_path / "o")]) == 2
    not_a_checkpoint = tmp_path / "junk.pt"
    not_a_checkpoint.write_bytes(b"junk")
    assert main(["--config", config, "--data", str(synthetic_data), "--out", str(tmp_path / "o"),
                 "--resume", str(not_a_checkpoint)]) == 2
    assert main(["--data", str(synthetic_data), "--out", str(tmp_path / "o"), "--resume", str(not_a_checkpoint)]) == 2
    # A checkpoint that records no training config cannot be resumed without --config.
    assert main(["--data", str(synthetic_data), "--out", str(tmp_path / "o"), "--resume", str(tiny_checkpoint)]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert "dataset folder not found" in err and "batch_size" in err and "temprature" in err and "junk.pt" in err
    assert "records no training config; give --config" in err


def test_strip_layout_and_batch_by_source_override_the_config(make_config, synthetic_data, tmp_path,
                                                             capsys) -> None:
    data = [DataSource(str(synthetic_data), "ps2"), DataSource(str(tmp_path / "psdet"), "psdet")]
    config = make_config(data=data)
    changed = apply_overrides(config, build_parser().parse_args(["--out", "o", "--strip-layout", "own_size"]))
    assert [source.strip_layout for source in changed.data] == ["canvas", "own_size"]
    assert changed.one_source_per_batch and not changed.batch_by_source
    grouped = apply_overrides(config, build_parser().parse_args(["--out", "o", "--batch-by-source"]))
    assert grouped.batch_by_source and [source.strip_layout for source in grouped.data] == ["canvas", "canvas"]
    # Without a PSDet source the option would do nothing: one error line instead.
    plain = write_config(tmp_path / "plain.yaml", make_config())
    assert main(["--config", plain, "--data", str(synthetic_data), "--out", str(tmp_path / "o"),
                 "--strip-layout", "own_size"]) == 2
    assert "--strip-layout: the config's data has no PSDet source" in capsys.readouterr().err


def test_ema_decay_trains_an_average_that_ships(make_config, synthetic_data, tmp_path, capsys) -> None:
    config = write_config(tmp_path / "tiny.yaml", make_config(epochs=1, max_images=2))
    run = tmp_path / "run"
    assert main(["--config", config, "--data", str(synthetic_data), "--out", str(run), "--no-progress",
                 "--ema-decay", "0.9"]) == 0
    assert load_checkpoint(run / "last.pt").metadata["train_config"]["ema_decay"] == 0.9
    model = tmp_path / "shipped.pt"
    assert main(["--ship", str(run / "best.pt"), "--out", str(model), "--threshold", "0.9"]) == 0
    best, shipped = load_checkpoint(run / "best.pt"), load_checkpoint(model)
    average = load_checkpoint(run / "last.pt").training_state["average"]["weights"]  # one epoch: best is last
    for name, tensor in best.model.state_dict().items():
        assert torch.equal(tensor, average[name]), name
    assert shipped.metadata["weights"] == best.metadata["weights"] == "exponential moving average (decay 0.9, 1 steps)"
    for name, tensor in shipped.model.state_dict().items():
        if not name.startswith(TRAINING_ONLY_PREFIXES):  # those start fresh in an inference-only file
            torch.testing.assert_close(tensor, best.model.state_dict()[name], atol=2e-3, rtol=2e-3)  # float16
    assert main(["--config", config, "--data", str(synthetic_data), "--out", str(run), "--ema-decay", "1.0"]) == 2
    assert "ema_decay = 1.0 is outside [0, 1)" in capsys.readouterr().err


def test_make_pack_validates_as_the_configs_psdet_source_does(make_config, tmp_path, capsys) -> None:
    copy = tmp_path / "psdet"
    for drive in ("Open/a_L", "Open/b_R"):
        for frame in range(3):
            folder = copy / drive
            folder.mkdir(parents=True, exist_ok=True)
            image = np.full((300, 96, 3), 80, np.uint8)
            image[100:104, :60] = 230
            assert cv2.imwrite(str(folder / f"{frame:06d}.jpg"), image)
            labels = folder.parent / f"{folder.name}_xml"
            labels.mkdir(exist_ok=True)
            (labels / f"{frame:06d}.xml").write_text("<annotation><object><deleted>0</deleted><polygon><pt><x>120</x>"
                                                     "<y>204</y></pt></polygon></object></annotation>")
    data = [DataSource("psdet_pack", "psdet", fallback_paths=[str(copy)], val_drives=["Open/b_R"], max_val_images=1)]
    config = write_config(tmp_path / "tiny.yaml", make_config(data=data))
    out = tmp_path / "psdet_pack"
    assert main(["--make-pack", "--data", str(copy), "--out", str(out), "--config", config]) == 0
    assert capsys.readouterr().out.startswith(f"wrote 3 training strips of 1 drives and 1 validation strips of 1 "
                                              f"drives to {out}")
    manifest = json.loads((out / "PACK.json").read_text())
    assert manifest["val_strips"] == {"Open/b_R": 1} and manifest["val_drives"] == ["Open/b_R"]
    (tmp_path / "notes").mkdir()
    assert main(["--make-pack", "--data", str(copy), "--out", str(tmp_path / "notes")]) == 2
    assert "is no data pack" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["--make-pack", "--out", str(out)])  # no --data
