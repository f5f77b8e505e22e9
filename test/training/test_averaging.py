"""The moving average of the weights: its arithmetic, and a real training that validates and keeps it."""

from __future__ import annotations

import signal

import pytest
import torch

from labcl_ros.model.checkpoint import load_checkpoint
from labcl_ros.training.averaging import WeightAverage
from labcl_ros.training.trainer import Trainer


def test_each_update_moves_the_average_by_one_minus_decay() -> None:
    torch.manual_seed(0)
    model = torch.nn.Sequential(torch.nn.Linear(3, 2), torch.nn.BatchNorm1d(2))
    start = {k: v.clone() for k, v in model.state_dict().items()}
    average = WeightAverage(model, decay=0.9)
    with torch.no_grad():
        for parameter in model.parameters():
            parameter.add_(1.0)
    model.train()(torch.randn(8, 3))  # moves the batch-norm statistics and its integer batch count
    average.update(model)
    now = model.state_dict()
    for name, tensor in average.model.state_dict().items():
        if tensor.is_floating_point():
            torch.testing.assert_close(tensor, 0.9 * start[name] + 0.1 * now[name], msg=name)
        else:
            assert torch.equal(tensor, now[name]), name  # copied, not averaged
    assert average.updates == 1
    assert not any(p.requires_grad for p in average.model.parameters())
    with pytest.raises(ValueError, match="decay"):
        WeightAverage(model, decay=1.0)


def test_training_validates_and_keeps_the_average_and_resumes_it_exactly(make_config, synthetic_data,
                                                                         tmp_path) -> None:
    config = make_config(epochs=2, batch_size=2, ema_decay=0.5)
    straight = Trainer(config, synthetic_data, tmp_path / "straight", progress=False, log=lambda _: None)
    assert straight.fit() == "finished"
    averaged, trained = straight.average.model.state_dict(), straight.model.state_dict()
    assert straight.average.updates == straight.global_step == 6
    assert any(not torch.equal(averaged[k], trained[k]) for k in averaged if averaged[k].is_floating_point())
    for row in straight.history:  # both sets of weights validated, the average as the row's figures
        assert 0.0 <= row["score"] <= 1.0 and 0.0 <= row["raw_score"] <= 1.0

    last = load_checkpoint(tmp_path / "straight" / "last.pt")
    assert last.metadata["weights"] == "as trained"
    assert last.metadata["validation_weights"] == "exponential moving average"
    for name, tensor in last.model.state_dict().items():
        assert torch.equal(tensor, trained[name]), name
    best = load_checkpoint(tmp_path / "straight" / "best.pt")
    assert best.training_state is None and best.metadata["weights"].startswith("exponential moving average")
    best_epoch = max(straight.history, key=lambda row: row["score"])["epoch"]
    assert best.metadata["validation"]["epoch"] == best_epoch

    def press_ctrl_c(trainer: Trainer) -> None:
        if trainer.global_step == 4:
            signal.raise_signal(signal.SIGINT)

    stopped = Trainer(config, synthetic_data, tmp_path / "split", progress=False, log=lambda _: None,
                      step_callback=press_ctrl_c)
    assert stopped.fit() == "interrupted"
    resumed = Trainer(config, synthetic_data, tmp_path / "split", resume=tmp_path / "split" / "last.pt",
                      progress=False, log=lambda _: None)
    assert resumed.average.updates == 4
    assert resumed.fit() == "finished"
    for name, tensor in resumed.average.model.state_dict().items():
        assert torch.equal(tensor, averaged[name]), name


def test_a_run_that_starts_averaging_on_resume_averages_from_the_resumed_weights(make_config, synthetic_data,
                                                                                 tmp_path) -> None:
    plain = Trainer(make_config(epochs=1, batch_size=2), synthetic_data, tmp_path, progress=False, log=lambda _: None)
    plain.fit()
    lines: list[str] = []
    resumed = Trainer(make_config(epochs=2, batch_size=2, ema_decay=0.9), synthetic_data, tmp_path,
                      resume=tmp_path / "last.pt", progress=False, log=lines.append)
    assert resumed.average.updates == 0
    for name, tensor in resumed.average.model.state_dict().items():
        assert torch.equal(tensor, plain.model.state_dict()[name]), name
    assert any("the resumed run changes" in line and "ema_decay" in line for line in lines), lines
