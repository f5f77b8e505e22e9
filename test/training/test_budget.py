"""Runs with a time budget (`labcl_train --budget-min`): they really train, stop in time to validate
and write last.pt, best.pt and log.csv, always train a step, and resume exactly."""

from __future__ import annotations

import csv
import time
from pathlib import Path

import pytest
import torch
import yaml

from labcl_ros.model.checkpoint import load_checkpoint
from labcl_ros.model.network import LaBCLNet
from labcl_ros.tools.train import main
from labcl_ros.training.budget import TimeBudget
from labcl_ros.training.trainer import Trainer


def quiet(_: str) -> None:
    pass


def log_rows(path) -> list[dict[str, str]]:
    with path.open() as handle:
        return list(csv.DictReader(handle))


def test_the_budget_is_spent_when_a_step_and_the_closing_work_no_longer_fit() -> None:
    budget = TimeBudget.from_minutes(1.0, time.monotonic())
    budget.closing_s = 5.0
    budget.note_step(1.0)
    assert not budget.spent()  # about 60 s left against 1 + 1.5 x 5 + 2
    budget.note_step(100.0)  # one slow step moves the estimate only part of the way
    assert 1.0 < budget.step_s < 100.0
    for _ in range(4):
        budget.note_step(100.0)
    assert budget.spent()  # steps of about 100 s no longer fit
    assert TimeBudget.from_minutes(0.0, time.monotonic()).spent()


def test_a_spent_budget_trains_one_step_validates_writes_and_resumes_exactly(make_config, synthetic_data,
                                                                              tmp_path) -> None:
    config = make_config(epochs=2, batch_size=2)  # 5 training images: 3 steps an epoch
    straight = Trainer(config, synthetic_data, tmp_path / "straight", progress=False, log=quiet)
    assert straight.fit() == "finished"

    lines: list[str] = []
    stopped = Trainer(config, synthetic_data, tmp_path / "budget", progress=False, log=lines.append,
                      budget=TimeBudget(deadline=time.monotonic()))
    assert stopped.fit() == "budget"
    assert (stopped.global_step, stopped.epoch, stopped.step) == (1, 0, 1)  # at least one step, mid-epoch
    for name in ("last.pt", "best.pt", "log.csv"):
        assert (tmp_path / "budget" / name).is_file(), name
    (row,) = log_rows(tmp_path / "budget" / "log.csv")
    assert float(row["epoch"]) == round(1 / 3, 3) and row["steps"] == "1"
    assert row["junction_recall"] != "" and row["score"] != ""  # validated where it stopped
    assert "time budget spent (epoch 1, step 1, 1 steps this run" in lines[-1], lines[-1]
    state = load_checkpoint(tmp_path / "budget" / "last.pt").training_state
    assert (state["epoch"], state["step"], state["global_step"]) == (0, 1, 1)

    resumed = Trainer(config, synthetic_data, tmp_path / "budget", resume=tmp_path / "budget" / "last.pt",
                      progress=False, log=quiet)
    assert resumed.fit() == "finished"
    for (name, a), b in zip(straight.model.state_dict().items(), resumed.model.state_dict().values()):
        assert torch.equal(a, b), name
    # The stop's own row stays in the log, before the two epochs' rows as the straight run has them.
    assert len(resumed.history) == 3 and resumed.history[0]["steps"] == 1
    for a, b in zip(straight.history, resumed.history[1:]):
        assert {k: v for k, v in a.items() if k != "seconds"} == {k: v for k, v in b.items() if k != "seconds"}


def test_a_budget_that_outlasts_the_epochs_finishes_the_run(make_config, synthetic_data, tmp_path) -> None:
    trainer = Trainer(make_config(epochs=1, batch_size=2), synthetic_data, tmp_path, progress=False, log=quiet,
                      budget=TimeBudget.from_minutes(30.0, time.monotonic()))
    assert trainer.fit() == "finished"
    assert trainer.epoch == 1 and trainer.budget.closing_s > 0  # the closing work was measured


def test_budget_min_really_trains_and_a_resume_takes_a_budget_of_its_own(make_config, synthetic_data,
                                                                         tmp_path, capsys) -> None:
    config = make_config(epochs=1000, batch_size=2)
    config_file = tmp_path / "tiny.yaml"
    config_file.write_text(yaml.safe_dump(config.to_dict()))
    out = tmp_path / "run"
    common = ["--data", str(synthetic_data), "--out", str(out), "--no-progress"]
    assert main(["--config", str(config_file), *common, "--budget-min", "0.05"]) == 0
    first = load_checkpoint(out / "last.pt")
    steps = first.training_state["global_step"]
    assert steps >= 1 and first.training_state["epoch"] < 1000
    rows = log_rows(out / "log.csv")
    assert rows and int(rows[-1]["steps"]) >= 1 and rows[-1]["score"] != ""
    assert (out / "best.pt").is_file()
    torch.manual_seed(config.seed)  # the trainer's own initial weights
    initial = LaBCLNet(config.model).state_dict()
    assert any(not torch.equal(initial[name], value) for name, value in first.model.state_dict().items()
               if value.is_floating_point())

    assert main(["--resume", str(out / "last.pt"), *common, "--budget-min", "0"]) == 0
    assert load_checkpoint(out / "last.pt").training_state["global_step"] == steps + 1
    assert main(["--config", str(config_file), *common, "--budget-min", "-1"]) == 2
    assert "a time budget must be >= 0 minutes, got -1.0" in capsys.readouterr().err


REPO = Path(__file__).resolve().parents[2]


def available_memory_gib() -> float:
    for line in Path("/proc/meminfo").read_text().splitlines():
        if line.startswith("MemAvailable:"):
            return int(line.split()[1]) / 2**20
    return float("inf")


@pytest.mark.slow
def test_the_gpu_recipe_runs_a_one_minute_budget_on_the_cpu(tmp_path, monkeypatch) -> None:
    """`labcl_train --config config/train_gpu.yaml --device cpu --budget-min 1` from the checkout, with
    ../shared beside it (or the pack in it): one step or more, validated and written."""
    if not ((REPO / "psdet_pack").is_dir() or (REPO.parent / "shared" / "psdet").is_dir()):
        pytest.skip("neither psdet_pack/ nor ../shared/psdet is here")
    if available_memory_gib() < 12:
        pytest.skip("the recipe contrasts every cell of a batch of 24: about 10 GB on the CPU")
    monkeypatch.chdir(REPO)  # the config's data paths are the checkout's
    out = tmp_path / "gpu_cpu"
    assert main(["--config", "config/train_gpu.yaml", "--device", "cpu", "--budget-min", "1", "--out", str(out),
                 "--no-progress"]) == 0
    rows = log_rows(out / "log.csv")
    assert rows and int(rows[-1]["steps"]) >= 1 and rows[-1]["strip_recall"] != ""
    state = load_checkpoint(out / "last.pt").training_state
    assert state["global_step"] >= 1 and state["epoch"] < 40  # the budget ended it, not the epochs
