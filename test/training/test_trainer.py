"""Real (tiny) trainings: overfitting a few synthetic images, Ctrl-C, exact resume, checkpoints."""

from __future__ import annotations

import signal

import pytest
import torch

from labcl_ros.config import ConfigError
from labcl_ros.model.checkpoint import load_checkpoint
from labcl_ros.training.config import LossConfig
from labcl_ros.training.trainer import ResumeError, Trainer


def quiet(_: str) -> None:
    pass


def test_training_overfits_a_few_images(make_config, no_augmentation, overfit_data, tmp_path) -> None:
    config = make_config(epochs=40, batch_size=4, lr=3e-3, augment=no_augmentation, lr_decay_at=[1.0],
                         val_every=40)
    trainer = Trainer(config, overfit_data, tmp_path, progress=False, log=quiet)
    assert trainer.fit() == "finished"
    losses = [row["loss"] for row in trainer.history]
    assert sum(losses[-5:]) < 0.25 * sum(losses[:5]), losses
    final = trainer.history[-1]
    assert final["junction_recall"] >= 0.8 and final["junction_precision"] >= 0.8, final
    assert final["slot_labels"] > 0 and final["slot_recall"] >= 0.5, final
    for name in ("last.pt", "best.pt", "log.csv", "curves.png"):
        assert (tmp_path / name).is_file()
    checkpoint = load_checkpoint(tmp_path / "best.pt")
    assert checkpoint.metadata["class_frequencies"]["id"][1] > 0
    assert checkpoint.metadata["train_config"]["epochs"] == 40
    assert checkpoint.training_state["epoch"] == 40


def test_ctrl_c_writes_a_checkpoint_and_resume_continues_exactly(make_config, synthetic_data, tmp_path) -> None:
    loss = LossConfig(bank_size=8, background_anchors=40)  # small banks fill and wrap; anchors are sampled
    config = make_config(epochs=3, batch_size=2, loss=loss)

    straight = Trainer(config, synthetic_data, tmp_path / "straight", progress=False, log=quiet)
    straight.fit()

    def press_ctrl_c(trainer: Trainer) -> None:
        if trainer.global_step == 4:  # mid-epoch: 3 steps per epoch
            signal.raise_signal(signal.SIGINT)

    lines: list[str] = []
    stopped = Trainer(config, synthetic_data, tmp_path / "split", progress=False, log=lines.append,
                      step_callback=press_ctrl_c, continue_hint="the same command")
    before = signal.getsignal(signal.SIGINT)  # SIG_IGN when the suite runs as a background job
    assert stopped.fit() == "interrupted"
    assert lines[-1].endswith("(epoch 2, step 1); continue with the same command"), lines[-1]
    assert (stopped.epoch, stopped.step) == (1, 1)
    state = load_checkpoint(tmp_path / "split" / "last.pt").training_state
    assert (state["epoch"], state["step"], state["global_step"]) == (1, 1, 4)
    assert signal.getsignal(signal.SIGINT) is before  # the trainer puts back what it found

    resumed = Trainer(config, synthetic_data, tmp_path / "split", resume=tmp_path / "split" / "last.pt",
                      progress=False, log=quiet)
    # The saved optimiser groups would switch the fused update off: a resumed run keeps it.
    assert all(group["fused"] for group in resumed.optimizer.param_groups)
    assert resumed.fit() == "finished"
    for (name, a), b in zip(straight.model.state_dict().items(), resumed.model.state_dict().values()):
        assert torch.equal(a, b), name
    assert torch.equal(straight.objective.bank_hard.entries(), resumed.objective.bank_hard.entries())
    assert len(straight.objective.bank_junction) == 8
    for a, b in zip(straight.history, resumed.history):
        assert {k: v for k, v in a.items() if k != "seconds"} == {k: v for k, v in b.items() if k != "seconds"}


def test_an_interrupted_run_says_how_to_resume_it(make_config, synthetic_data, tmp_path) -> None:
    lines: list[str] = []
    trainer = Trainer(make_config(epochs=1, batch_size=2), synthetic_data, tmp_path, progress=False, log=lines.append,
                      step_callback=lambda _: signal.raise_signal(signal.SIGINT))
    assert trainer.fit() == "interrupted"
    assert lines[-1].endswith(f"continue with --resume {tmp_path / 'last.pt'}"), lines[-1]


def test_amp_uses_bf16_only_where_the_cpu_has_it(make_config, synthetic_data, tmp_path, monkeypatch) -> None:
    """Emulated bf16 made an AVX2 CPU's step 10x slower: there amp keeps its other parts, in fp32."""
    import labcl_ros.training.trainer as trainer_module
    from labcl_ros.cpu_features import cpu_supports_bf16

    here = Trainer(make_config(amp=True), synthetic_data, tmp_path / "here", progress=False, log=quiet)
    assert here.bf16 == here.objective.bf16 == cpu_supports_bf16()
    for native in (False, True):
        monkeypatch.setattr(trainer_module, "cpu_supports_bf16", lambda native=native: native)
        lines: list[str] = []
        trainer = Trainer(make_config(amp=True), synthetic_data, tmp_path / str(native), progress=False,
                          log=lines.append)
        assert trainer.bf16 is native and trainer.objective.bf16 is native
        assert any("no native bf16" in line for line in lines) is not native
        weight = next(p for p in trainer.model.parameters() if p.dim() == 4)
        assert weight.is_contiguous(memory_format=torch.channels_last) is native
        trainer.fit()  # both forms train
        assert trainer.history[-1]["loss"] > 0


def test_baseline_trains_one_view_without_contrastive_losses(make_config, synthetic_data, tmp_path) -> None:
    config = make_config(epochs=1, loss=LossConfig(contrastive=False))
    trainer = Trainer(config, synthetic_data, tmp_path, progress=False, log=quiet)
    assert trainer.dataset.views == 1
    # No testing split: a seeded tenth of the training images (at least one) is held out.
    assert "held-out training" in trainer.splits.val_source
    assert (len(trainer.splits.train), len(trainer.splits.val)) == (5, 1)
    held_out = trainer.splits.val[0].sample.image_path
    assert held_out not in {item.sample.image_path for item in trainer.splits.train}
    trainer.fit()
    assert set(trainer.history[0]) >= {"lc_id", "lc_sh", "reg"}
    assert not {"cl_sh", "cl_id", "a_id"} & set(trainer.history[0])


def test_lr_factors_give_modules_their_own_rate_through_the_schedule_and_a_resume(make_config, synthetic_data,
                                                                                  tmp_path) -> None:
    factors = {"backbone.layer3.": 10.0, "backbone.layer3.0.conv1.": 2.0}  # the longest prefix wins
    config = make_config(epochs=2, batch_size=2, lr=1e-3, lr_decay_at=[0.5], lr_factors=factors)
    first_step: dict[str, torch.Tensor] = {}

    def after_the_first_step(trainer: Trainer) -> None:
        if trainer.global_step == 1:
            first_step.update({n: p.detach().clone() for n, p in trainer.model.named_parameters()})

    trainer = Trainer(config, synthetic_data, tmp_path, progress=False, log=quiet, step_callback=after_the_first_step)
    names = {id(p): n for n, p in trainer.model.named_parameters()}
    groups = {g["lr_factor"]: {names[id(p)] for p in g["params"]} for g in trainer.optimizer.param_groups}
    assert groups[2.0] == {"backbone.layer3.0.conv1.weight"}
    assert groups[10.0] == {n for n in names.values() if n.startswith("backbone.layer3.")} - groups[2.0]
    assert groups[1.0] == set(names.values()) - groups[10.0] - groups[2.0]
    start = {n: p.detach().clone() for n, p in trainer.model.named_parameters()}
    assert trainer.fit() == "finished"
    # Adam's first step moves every parameter with a gradient by its rate: lr x factor.
    for factor, members in groups.items():
        moved = max(float((first_step[n] - start[n]).abs().max()) for n in members)
        assert moved == pytest.approx(1e-3 * factor, rel=1e-3), factor
    # The second epoch runs at the decayed rate, every group alike.
    assert {g["lr_factor"]: g["lr"] for g in trainer.optimizer.param_groups} == pytest.approx(
        {1.0: 1e-4, 10.0: 1e-3, 2.0: 2e-4})
    resumed = Trainer(config, synthetic_data, tmp_path, resume=tmp_path / "last.pt", progress=False, log=quiet)
    assert [(g["lr_factor"], g["lr"]) for g in resumed.optimizer.param_groups] == [
        (g["lr_factor"], g["lr"]) for g in trainer.optimizer.param_groups]
    # Checkpoints from before lr_factors saved their one group without a factor: they resume at 1.
    plain = Trainer(make_config(epochs=1, batch_size=2), synthetic_data, tmp_path / "plain", progress=False, log=quiet)
    plain.fit()
    payload = torch.load(tmp_path / "plain" / "last.pt", weights_only=False)
    (group,) = payload["training_state"]["optimizer"]["param_groups"]
    del group["lr_factor"]
    torch.save(payload, tmp_path / "plain" / "older.pt")
    older = Trainer(make_config(epochs=2, batch_size=2), synthetic_data, tmp_path / "plain",
                    resume=tmp_path / "plain" / "older.pt", progress=False, log=quiet)
    assert [g["lr_factor"] for g in older.optimizer.param_groups] == [1.0]
    assert older.fit() == "finished"
    with pytest.raises(ResumeError, match="lr_factors"):
        Trainer(make_config(epochs=2, batch_size=2), synthetic_data, tmp_path, resume=tmp_path / "last.pt",
                progress=False, log=quiet)
    with pytest.raises(ConfigError, match="no parameter falls under 'head.'"):
        Trainer(make_config(lr_factors={"head.": 2.0}), synthetic_data, tmp_path / "other", progress=False, log=quiet)
