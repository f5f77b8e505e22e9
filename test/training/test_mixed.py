"""Mixed training data: the sampler's proportions and its batches by source, PSDet strips split by
drive and trained in the canvas or at their own size, position-only labels masked out of the
shape and direction losses, the fast step against the fp32 step, and starting from another
model's weights."""

from __future__ import annotations

import dataclasses
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from labcl_ros.config import ConfigError
from labcl_ros.data.dataset import make_grid_targets
from labcl_ros.model.checkpoint import load_checkpoint, save_checkpoint
from labcl_ros.model.network import TRAINING_ONLY_PREFIXES, LaBCLNet
from labcl_ros.structures import SHAPE_L, SHAPE_UNKNOWN, Junctions
from labcl_ros.training.config import DataSource, LossConfig
from labcl_ros.training.data import (
    TARGET_NAMES,
    MixedSampler,
    _load_strips,
    canvas_image,
    class_frequencies,
    faint_paint_weights,
    load_sources,
    strip_view_width,
)
from labcl_ros.training.ship import ship_model
from labcl_ros.training.trainer import ResumeError, Trainer

DRIVES = ("Open/drive_a_L", "Open/drive_b_R", "Grass/drive_c_L", "Curve/drive_d_R")


def quiet(_: str) -> None:
    pass


@pytest.fixture(scope="module")
def strips(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Four drives of three half-size strips each, a white entrance line and two labelled points."""
    root = tmp_path_factory.mktemp("psdet")
    for drive in DRIVES:
        for frame in range(3):
            image = np.full((300, 96, 3), 60, np.uint8)
            image[:, 40:44] = 230
            points = [(84, 120 + 40 * frame), (84, 360 + 20 * frame)]
            for _, y in points:
                image[y // 2 - 2:y // 2 + 2, :42] = 230
            folder = root / drive
            folder.mkdir(parents=True, exist_ok=True)
            cv2.imwrite(str(folder / f"{frame:06d}.jpg"), image)
            xml = folder.parent / f"{folder.name}_xml"
            xml.mkdir(exist_ok=True)
            objects = "".join(f"<object><name>0{k} key_point</name><deleted>0</deleted><polygon><pt><x>{x}</x>"
                              f"<y>{y}</y></pt></polygon></object>" for k, (x, y) in enumerate(points))
            (xml / f"{frame:06d}.xml").write_text(f"<annotation>{objects}</annotation>")
    return root


def mixed_config(make_config, synthetic_data: Path, strips: Path, **changes):
    data = [DataSource(str(synthetic_data), "ps2", 1.0),
            DataSource(str(strips), "psdet", 3.0, val_drives=["Grass/drive_c_L", "Curve/drive_d_R"])]
    return make_config(data=data, steps_per_epoch=2, max_val_images=None, **changes)


def test_the_sampler_draws_sources_by_weight_and_each_source_evenly() -> None:
    sampler = MixedSampler([10, 1000], [1.0, 3.0], draws=8000, seed=5)
    keys = np.array(sampler.indices())
    small = keys < 10
    assert abs(small.mean() - 0.25) < 0.02  # 1 : 3
    counts = np.bincount(keys[small], minlength=10)
    assert counts.max() - counts.min() <= 1  # whole permutations, so every image comes round alike
    assert sampler.indices() == keys.tolist()  # a function of (seed, epoch)
    sampler.set_epoch(1)
    assert sampler.indices() != keys.tolist()


def test_the_sampler_splits_one_epoch_between_ranks() -> None:
    ranks = [MixedSampler([7, 20], [1.0, 1.0], draws=101, seed=2, rank=r, world_size=3) for r in range(3)]
    shares = [r.indices() for r in ranks]
    assert {len(share) for share in shares} == {34}  # padded to a multiple of the world size
    whole = MixedSampler([7, 20], [1.0, 1.0], draws=101, seed=2).indices()
    interleaved = [key for triple in zip(*shares) for key in triple]
    assert interleaved[:101] == whole


def test_the_sampler_can_draw_whole_batches_from_one_source() -> None:
    """group = batch size x world size: every rank's batch of 4 comes from one source, and the
    sources keep their shares (1 : 3 by weight, over 1,000 groups)."""
    ranks = [MixedSampler([10, 1000], [1.0, 3.0], draws=7998, seed=5, rank=r, world_size=2, group=8)
             for r in range(2)]
    for sampler in ranks:
        batches = np.array(sampler.indices()).reshape(-1, 4) < 10
        assert np.all(batches.all(axis=1) | ~batches.any(axis=1))
        assert abs(batches[:, 0].mean() - 0.25) < 0.05
    assert len(ranks[0].indices()) == 4000  # rounded up to whole groups
    ungrouped = MixedSampler([10, 1000], [1.0, 3.0], draws=8000, seed=5)
    assert MixedSampler([10, 1000], [1.0, 3.0], draws=8000, seed=5, group=1).indices() == ungrouped.indices()


def test_strips_at_their_own_size_train_on_a_narrow_grid_in_batches_of_strips(make_config, synthetic_data: Path,
                                                                              strips: Path, tmp_path: Path) -> None:
    config = mixed_config(make_config, synthetic_data, strips, epochs=1)
    config.data[1] = dataclasses.replace(config.data[1], strip_layout="own_size", pseudo_directions=True)
    assert config.one_source_per_batch and not mixed_config(make_config, synthetic_data, strips).one_source_per_batch
    trainer = Trainer(config, None, tmp_path, progress=False, log=quiet)
    model = config.model
    width = strip_view_width(model)
    assert width == 48  # 128 px x 192 / 600 = 41 px, rounded up to 3 cells of 16
    strip_items = trainer.splits.train[trainer.splits.source_sizes[0]:]
    assert all(item.own_size and item.band is None for item in strip_items)
    side = round(model.input_size * config.cache_scale)
    assert strip_items[0].image_rgb.shape == (side, round(192 * side / 600), 3)
    first = trainer.splits.source_sizes[0]
    item = trainer.dataset[(0, first)]
    assert item["images"].shape[-2:] == (model.input_size, width)
    assert item["junction"].shape[-2:] == (model.grid_size, width // model.output_stride)
    assert item["junction"].sum() == trainer.dataset.views * 2  # both points in every view
    assert trainer.dataset[(0, 0)]["images"].shape[-2:] == (model.input_size, model.input_size)
    # q_id counts each image's own grid: the strips' 3 x 8 cells, not 8 x 8.
    cells = trainer.splits.source_sizes[0] * 64 + len(strip_items) * 24
    junctions = sum(len(i.truth.junctions) for i in trainer.splits.train)  # one per cell here
    assert class_frequencies(trainer.splits.train, model)["id"][1] == pytest.approx(junctions / cells, rel=0.05)
    assert trainer.fit() == "finished"
    assert trainer.global_step == 2 and np.isfinite(trainer.history[-1]["loss"])
    assert trainer.history[-1]["strip_images"] == 6  # validation stays in the canvas, as detection runs


def test_a_strip_layout_is_checked_by_name(make_config, synthetic_data: Path, strips: Path) -> None:
    with pytest.raises(ConfigError, match="strip_layout must be one of canvas, own_size"):
        DataSource(str(strips), "psdet", strip_layout="native").validate()
    with pytest.raises(ConfigError, match="is for PSDet strips"):
        DataSource(str(synthetic_data), "ps2", strip_layout="own_size").validate()


def test_psdet_sources_split_by_drive_and_carry_position_only_labels(make_config, synthetic_data: Path,
                                                                    strips: Path) -> None:
    config = mixed_config(make_config, synthetic_data, strips)
    splits = load_sources(config.data, config)
    psdet_train = splits.train[splits.source_sizes[0]:]
    train_drives = {item.sample.drive for item in psdet_train}
    val_drives = {item.sample.drive for item in splits.val_strips}
    assert train_drives == {"Open/drive_a_L", "Open/drive_b_R"}
    assert val_drives == {"Grass/drive_c_L", "Curve/drive_d_R"}
    assert not train_drives & val_drives
    truth = psdet_train[0].truth.junctions
    assert np.all(truth.shape == -1) and np.all(np.isnan(truth.direction))
    # A strip cached as its band of columns is put back into exactly the canvas cached whole.
    side = round(config.model.input_size * config.cache_scale)
    (band,), _ = _load_strips([psdet_train[0].sample], side, "band")
    (whole,), _ = _load_strips([psdet_train[0].sample], side, "canvas")
    assert band.image_rgb.shape[1] < side / 2
    assert np.array_equal(canvas_image(band, side), whole.image_rgb)


def test_pseudo_directions_label_the_painted_separators_and_reach_the_direction_targets(
        make_config, synthetic_data: Path, strips: Path, tmp_path: Path) -> None:
    config = mixed_config(make_config, synthetic_data, strips)
    config.data[1] = dataclasses.replace(config.data[1], pseudo_directions=True)
    logged: list[str] = []
    trainer = Trainer(config, None, tmp_path, progress=False, log=logged.append)
    psdet_train = trainer.splits.train[trainer.splits.source_sizes[0]:]
    grid = config.model.grid_size
    for item in psdet_train:
        junctions = item.truth.junctions
        known = make_grid_targets(junctions, grid).direction_known.sum()
        if item.sample.side == "left":  # the drawn separators run left, away from the car on the right
            assert np.all(np.cos(junctions.direction) < -0.99) and known == 2
        else:  # a right strip looks right of its points, where nothing is painted
            assert np.isnan(junctions.direction).all() and known == 0
        assert np.all(junctions.shape == SHAPE_UNKNOWN)  # shapes stay unknown
    assert trainer.metadata()["psdet_training_directions"] == {"with_direction": 6, "junctions": 12}
    assert "pseudo-directions: 6 of 12 PSDet training junctions have a direction read from the paint" in logged
    # Off by default: the same strips carry no direction.
    plain = load_sources(mixed_config(make_config, synthetic_data, strips).data, config)
    assert all(np.isnan(item.truth.junctions.direction).all() for item in plain.train[plain.source_sizes[0]:])


def _batch(trainer: Trainer) -> dict[str, torch.Tensor]:
    items = [trainer.dataset[(0, i)] for i in range(len(trainer.dataset))]
    return {key: torch.stack([item[key] for item in items]) for key in items[0]}


def _view_major(batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict[str, torch.Tensor], int]:
    b, views = batch["images"].shape[:2]

    def flat(t: torch.Tensor) -> torch.Tensor:
        return t.transpose(0, 1).reshape(views * b, *t.shape[2:])

    return flat(batch["images"]), {key: flat(batch[key]) for key in TARGET_NAMES}, b


def test_cells_without_shape_or_direction_labels_give_those_losses_no_gradient(make_config, synthetic_data: Path,
                                                                               strips: Path, tmp_path: Path) -> None:
    trainer = Trainer(mixed_config(make_config, synthetic_data, strips), None, tmp_path, progress=False, log=quiet)
    images, targets, b = _view_major(_batch(trainer))
    out = trainer.model(images, contrastive=True)
    leaves = {name: out[name].detach().requires_grad_() for name in ("sh_logits", "direction", "offset", "z_sh")}
    out.update(leaves)
    junction = targets["junction"] > 0
    unlabelled = junction & (targets["shape_known"] == 0)
    labelled = junction & (targets["shape_known"] > 0)
    assert unlabelled.any() and labelled.any()  # the batch mixes strips and scenes
    assert torch.equal(unlabelled, junction & (targets["direction_known"] == 0))
    objective = trainer.objective
    losses = {**objective.detection(out, targets, b), **objective.contrastive(out, targets, b, None)}
    grads = torch.autograd.grad([losses["lc_sh"], losses["reg"], losses["cl_sh"]],
                                [leaves["sh_logits"], leaves["direction"], leaves["z_sh"], leaves["offset"]],
                                allow_unused=True)
    sh, direction, z_sh, offset = (g.permute(0, 2, 3, 1).abs().sum(-1) for g in grads)
    detection_rows = torch.arange(len(images)) < b
    for grad, rows in ((sh, detection_rows), (direction, detection_rows), (z_sh, ~detection_rows)):
        assert torch.all(grad[unlabelled & rows[:, None, None]] == 0)
        assert torch.any(grad[labelled & rows[:, None, None]] > 0)
    # Positions are labelled everywhere, so the offset learns from strips too.
    assert torch.all(offset[unlabelled & detection_rows[:, None, None]] > 0)


def test_cells_in_the_unlabelled_border_teach_neither_junction_nor_background(make_config, synthetic_data: Path,
                                                                             tmp_path: Path) -> None:
    config = make_config(data=[DataSource(str(synthetic_data), "ps2", unlabelled_border=0.2)])
    trainer = Trainer(config, None, tmp_path, progress=False, log=quiet)
    images, targets, b = _view_major(_batch(trainer))
    labelled = targets["labelled"] > 0
    assert (~labelled).any() and labelled.any()
    assert torch.all(labelled[targets["junction"] > 0])  # a labelled junction always teaches
    out = trainer.model(images, contrastive=True)
    leaves = {name: out[name].detach().requires_grad_() for name in ("id_logits", "z_id")}
    out.update(leaves)
    objective = trainer.objective
    losses = {**objective.detection(out, targets, b), **objective.contrastive(out, targets, b, None)}
    id_grad, z_grad = (g.permute(0, 2, 3, 1).abs().sum(-1) for g in torch.autograd.grad(
        [losses["lc_id"], losses["cl_id"]], [leaves["id_logits"], leaves["z_id"]]))
    detection_rows = (torch.arange(len(images)) < b)[:, None, None]
    for grad, rows in ((id_grad, detection_rows), (z_grad, ~detection_rows)):
        assert torch.all(grad[~labelled & rows] == 0)
        assert torch.all(grad[labelled & rows] > 0)
    # q_id counts the cells that teach junction against background: on the whole image at 8 x 8,
    # the inner 4 x 4 (cells 2 to 5 lie wholly in [0.2, 0.8]) and the junction cells outside it.
    model, inner = config.model, slice(2, 6)
    junction_cells = cells = 0
    for item in trainer.splits.train:
        junction = make_grid_targets(item.truth.junctions, (model.grid_size, model.grid_size)).junction > 0
        outside = junction.copy()
        outside[inner, inner] = False
        junction_cells += int(junction.sum())
        cells += 16 + int(outside.sum())
    assert class_frequencies(trainer.splits.train, model)["id"][1] == pytest.approx(junction_cells / cells)
    # Off (the default), every cell is labelled.
    plain = Trainer(make_config(), synthetic_data, tmp_path / "plain", progress=False, log=quiet)
    assert torch.all(_view_major(_batch(plain))[1]["labelled"] == 1)
    assert class_frequencies(plain.splits.train, model)["id"][1] == pytest.approx(junction_cells / (64 * len(
        plain.splits.train)))
    with pytest.raises(ConfigError, match="unlabelled_border is for PS2.0-format labels"):
        DataSource("strips", "psdet", unlabelled_border=0.1).validate()


def test_junction_cells_with_faint_paint_in_the_view_weigh_more() -> None:
    """A 128 px view on a 8 x 8 grid: grey ground with a bright square (40 levels over it) and a
    faint one (10 levels), in separate cells, a cell holding first the bright then the faint
    junction, and one junction outside the view."""
    image = np.full((128, 128, 3), 90, np.uint8)
    for (u, v), above in (((20, 20), 40), ((84, 52), 10), ((100, 100), 40), ((104, 104), 10)):
        image[v - 2:v + 3, u - 2:u + 3] = 90 + above
    points = np.array([(20, 20), (84, 52), (100, 100), (104, 104), (140, 20)], np.float64) / 128
    count = len(points)
    junctions = Junctions(points[:, 0], points[:, 1], np.zeros(count), np.full(count, SHAPE_L, np.int64),
                          np.ones(count))
    weights = faint_paint_weights(image, junctions, LossConfig(faint_paint_weight=3.0))
    expected = np.ones((8, 8), np.float32)
    expected[3, 5] = 3.0  # the faint square's cell; the shared cell keeps its first, bright, junction
    assert np.array_equal(make_grid_targets(junctions, (8, 8), weights).weight, expected)
    assert faint_paint_weights(image, junctions, LossConfig()) is None  # the default: off
    assert np.all(make_grid_targets(junctions, (8, 8)).weight == 1.0)
    with pytest.raises(ConfigError, match="faint_paint_weight must be positive"):
        LossConfig(faint_paint_weight=0.0).validate()


def test_the_faint_weight_reaches_the_targets_and_scales_the_junction_gradient(make_config, synthetic_data: Path,
                                                                              tmp_path: Path) -> None:
    # Every junction counts as faint under a contrast floor of 256 grey levels.
    config = make_config(loss=LossConfig(bank_size=32, faint_paint_weight=3.0, faint_paint_contrast=256.0))
    trainer = Trainer(config, synthetic_data, tmp_path, progress=False, log=quiet)
    images, targets, b = _view_major(_batch(trainer))
    junction = targets["junction"] > 0
    assert junction.any()
    assert torch.all(targets["weight"][junction] == 3.0) and torch.all(targets["weight"][~junction] == 1.0)
    out = trainer.model(images, contrastive=False)
    leaf = out["id_logits"].detach().requires_grad_()

    def gradient(weight: torch.Tensor) -> torch.Tensor:
        loss = trainer.objective.detection({**out, "id_logits": leaf}, {**targets, "weight": weight}, b)["lc_id"]
        return torch.autograd.grad(loss, leaf)[0].permute(0, 2, 3, 1).abs().sum(-1)

    weighted, plain = gradient(targets["weight"]), gradient(torch.ones_like(targets["weight"]))
    rows = (torch.arange(len(images)) < b)[:, None, None]
    assert torch.allclose(weighted[junction & rows], 3 * plain[junction & rows])
    assert torch.allclose(weighted[~junction & rows], plain[~junction & rows])


def test_hard_negatives_never_come_from_the_unlabelled_border(make_config, synthetic_data: Path,
                                                              tmp_path: Path) -> None:
    """The band's cells are made the most confident junctions of the batch, so hard negative
    sampling over every non-junction cell would pick them all; the bank takes labelled background."""
    config = make_config(data=[DataSource(str(synthetic_data), "ps2", unlabelled_border=0.2)])
    trainer = Trainer(config, None, tmp_path, progress=False, log=quiet)
    images, targets, b = _view_major(_batch(trainer))
    with torch.no_grad():
        out = trainer.model(images, contrastive=True)
    band = (targets["labelled"] == 0)[:, None].expand_as(out["id_logits"]).clone()
    band[:, 0] = False  # raise the junction logit (channel 1) of the band's cells only
    out["id_logits"] = torch.where(band, torch.full_like(out["id_logits"], 50.0), out["id_logits"])
    objective = trainer.objective
    objective.contrastive(out, targets, b, None)
    banked = objective.bank_hard.entries()
    assert len(banked) > 0
    z = torch.nn.functional.normalize(out["z_id"][b:].permute(0, 2, 3, 1).reshape(-1, banked.shape[1]), dim=1)
    labelled = targets["labelled"][b:].reshape(-1) > 0
    background = labelled & (targets["junction"][b:].reshape(-1) == 0)
    nearest = torch.cdist(banked, z).argmin(dim=1)
    assert torch.all(background[nearest])


def test_the_fast_step_matches_the_fp32_step_on_one_batch(make_config, synthetic_data: Path, tmp_path: Path) -> None:
    """bf16 autocast and bf16 similarity inputs against fp32 on a freshly initialised network: the
    loss within 2 % and each part within 5 %; the whole gradient at cosine >= 0.94 and within 10 %
    in norm (measured here: 0.968 and -4.6 %). bf16 keeps 8 bits of mantissa, and a fresh network's
    batch norms amplify the rounding; it stays far below the minibatch noise of SGD, and the short
    run of `labcl_bench --train` shows the loss curves of both paths agree."""
    results = []
    for amp in (False, True):
        trainer = Trainer(make_config(amp=amp), synthetic_data, tmp_path / str(amp), progress=False, log=quiet)
        trainer.objective.bf16 = amp  # the bf16 numerics on any CPU (emulated where not native)
        images, targets, b = _view_major(_batch(trainer))
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=amp):
            out = trainer.model(images, contrastive=True)
        result = trainer.objective(out, targets, b, torch.Generator().manual_seed(0))
        trainer.optimizer.zero_grad()
        result.total.backward()
        grad = torch.cat([p.grad.flatten() for p in trainer.model.parameters() if p.grad is not None])
        results.append((float(result.total.detach()), result.parts, grad))
    (loss32, parts32, grad32), (loss16, parts16, grad16) = results
    assert loss16 == pytest.approx(loss32, rel=0.02)
    for name, value in parts32.items():
        assert parts16[name] == pytest.approx(value, rel=0.05, abs=1e-3), name
    assert torch.nn.functional.cosine_similarity(grad16, grad32, dim=0) >= 0.94
    assert grad16.norm() == pytest.approx(float(grad32.norm()), rel=0.1)


def test_init_starts_from_a_models_weights_with_fresh_training_parts(make_config, synthetic_data: Path,
                                                                     tmp_path: Path) -> None:
    config = make_config()
    source = LaBCLNet(config.model)
    with torch.no_grad():
        for parameter in source.parameters():
            parameter.add_(1.0)
    shipped = save_checkpoint(tmp_path / "shipped.pt", source, {}, inference_only=True, half=True)
    fresh = Trainer(config, synthetic_data, tmp_path / "fresh", progress=False, log=quiet)
    tuned = Trainer(config, synthetic_data, tmp_path / "tuned", progress=False, log=quiet, init=shipped)
    expected = load_checkpoint(shipped).model.state_dict()
    for name, value in tuned.model.state_dict().items():
        if name.startswith(TRAINING_ONLY_PREFIXES):
            assert torch.equal(value, fresh.model.state_dict()[name]), name
        else:
            assert torch.equal(value, expected[name]), name
    assert tuned.metadata()["init"] == str(shipped)
    assert tuned.epoch == 0 and tuned.global_step == 0  # a new run, not a resume
    last = tuned.save("last.pt")
    resumed = Trainer(config, synthetic_data, tmp_path / "tuned", resume=last, progress=False, log=quiet)
    assert resumed.metadata()["init"] == str(shipped)  # a resumed run still says where it started
    other = make_config(model=dataclasses.replace(config.model, feature_channels=16))
    with pytest.raises(ResumeError, match="differs"):
        Trainer(other, synthetic_data, tmp_path / "other", progress=False, log=quiet, init=shipped)
    # Another input size keeps every weight (the network is convolutional) and says so.
    larger = make_config(model=dataclasses.replace(config.model, input_size=config.model.input_size * 2))
    logged: list[str] = []
    grown = Trainer(larger, synthetic_data, tmp_path / "larger", progress=False, log=logged.append, init=shipped)
    for name, value in grown.model.state_dict().items():
        if not name.startswith(TRAINING_ONLY_PREFIXES):
            assert torch.equal(value, expected[name]), name
    size = config.model.input_size
    assert any(f"input {size} px -> {2 * size} px" in line for line in logged)


def test_init_grows_a_deeper_backbone_that_starts_as_the_model(make_config, synthetic_data: Path,
                                                               tmp_path: Path) -> None:
    config = make_config()
    assert config.model.backbone == "light"
    source = save_checkpoint(tmp_path / "light.pt", LaBCLNet(config.model), {}, inference_only=True)
    deeper = make_config(model=dataclasses.replace(config.model, backbone="light12"))
    logged: list[str] = []
    grown = Trainer(deeper, synthetic_data, tmp_path / "grown", progress=False, log=logged.append, init=source)
    assert any("backbone light -> light12, layer3.1 added as identity" in line for line in logged)
    images = torch.randint(0, 256, (2, 3, config.model.input_size, config.model.input_size), dtype=torch.uint8)
    with torch.no_grad():
        expected = load_checkpoint(source).model.eval().predict(images)
        torch.testing.assert_close(grown.model.eval().predict(images), expected)
    # A small scale starts the block near identity instead, already in use.
    near = make_config(model=deeper.model, grown_block_scale=0.1)
    logged.clear()
    started = Trainer(near, synthetic_data, tmp_path / "near", progress=False, log=logged.append, init=source)
    assert any("layer3.1 added near identity (last batch norm at 0.1)" in line for line in logged)
    assert torch.all(started.model.backbone.layer3[1].bn2.weight == 0.1)
    assert torch.all(started.model.backbone.layer3[1].bn2.bias == 0)
    shallower = save_checkpoint(tmp_path / "light12.pt", grown.model, {}, inference_only=True)
    with pytest.raises(ResumeError, match="'light' is not 'light12' made deeper"):
        Trainer(config, synthetic_data, tmp_path / "shrunk", progress=False, log=quiet, init=shallower)


def test_a_mixed_run_trains_and_validates_both_kinds(make_config, synthetic_data: Path, strips: Path,
                                                     tmp_path: Path) -> None:
    trainer = Trainer(mixed_config(make_config, synthetic_data, strips, epochs=1), None, tmp_path,
                      progress=False, log=quiet)
    assert trainer.fit() == "finished"
    row = trainer.history[-1]
    assert row["strip_images"] == 6 and row["val_images"] >= 1
    assert 0.0 <= row["strip_f1"] <= 1.0
    assert trainer.global_step == 2


def test_a_source_reads_its_first_folder_that_exists_and_a_missing_optional_one_is_left_out(
        make_config, synthetic_data: Path, strips: Path, tmp_path: Path) -> None:
    config = mixed_config(make_config, synthetic_data, strips)
    pack, missing = tmp_path / "psdet_pack", tmp_path / "data_synth"
    config.data = [dataclasses.replace(config.data[0], path=str(missing), optional=True),
                   dataclasses.replace(config.data[1], path=str(pack), fallback_paths=[str(strips)])]
    logged: list[str] = []
    trainer = Trainer(config, None, tmp_path / "run", progress=False, log=logged.append)
    assert [source.path for source in trainer.splits.sources] == [str(strips)]
    assert f"data: left out the optional source {missing} (no such folder)" in logged
    assert trainer.data_description == f"{strips} (psdet, weight 3)"
    assert trainer.sampler.weights.tolist() == [1.0]  # the strips take every draw
    shutil.copytree(strips, pack)  # where the pack exists, it is read first
    again = Trainer(config, None, tmp_path / "run2", progress=False, log=quiet)
    assert [source.path for source in again.splits.sources] == [str(pack)]
    config.data[0] = dataclasses.replace(config.data[0], optional=False)
    with pytest.raises(FileNotFoundError, match="no folder of the source"):
        Trainer(config, None, tmp_path / "run3", progress=False, log=quiet)


def test_a_run_recorded_before_a_source_key_existed_resumes_without_a_change(make_config, synthetic_data: Path,
                                                                             strips: Path, tmp_path: Path) -> None:
    config = mixed_config(make_config, synthetic_data, strips, epochs=2)
    Trainer(dataclasses.replace(config, epochs=1), None, tmp_path, progress=False, log=quiet).fit()
    old = load_checkpoint(tmp_path / "last.pt")
    for source in old.metadata["train_config"]["data"]:
        del source["fallback_paths"], source["optional"]  # as a run of before these keys recorded it
    save_checkpoint(tmp_path / "old.pt", old.model, old.metadata, old.training_state)
    logged: list[str] = []
    Trainer(config, None, tmp_path, resume=tmp_path / "old.pt", progress=False, log=logged.append)
    notes = [line for line in logged if line.startswith("note: the resumed run changes")]
    assert notes == ["note: the resumed run changes epochs; it no longer repeats the original"]


def test_skipped_strips_are_summarised_in_the_log_and_listed_in_the_run_folder(make_config, synthetic_data: Path,
                                                                              strips: Path, tmp_path: Path) -> None:
    """A drive's unlabelled strips make one log line, not one per file; skipped.txt names each."""
    root = tmp_path / "psdet"
    shutil.copytree(strips, root)
    for frame in (0, 1):
        (root / "Open" / "drive_a_L_xml" / f"{frame:06d}.xml").unlink()
    logged: list[str] = []
    config = mixed_config(make_config, synthetic_data, root)
    config.data[1] = dataclasses.replace(config.data[1], path=str(root))
    Trainer(config, None, tmp_path / "run", progress=False, log=logged.append)
    skipped = [line for line in logged if line.startswith("skipped")]
    assert skipped[0].startswith("skipped 2 files in ") and "drive_a_L (000000.jpg to 000001.jpg)" in skipped[0]
    assert len(skipped) == 2 and "2 files in all" in skipped[1]
    listed = (tmp_path / "run" / "skipped.txt").read_text().splitlines()
    assert len(listed) == 2 and all("no label file" in line for line in listed)


def test_a_shipped_model_lists_the_psdet_drives_that_trained(make_config, synthetic_data: Path, strips: Path,
                                                             tmp_path: Path) -> None:
    """A drive whose every strip was skipped did not train, and the shipped metadata says so."""
    root = tmp_path / "psdet"
    shutil.copytree(strips, root)
    for label in (root / "Open" / "drive_b_R_xml").iterdir():
        label.unlink()
    config = mixed_config(make_config, synthetic_data, root, epochs=1)
    config.data[1] = dataclasses.replace(config.data[1], path=str(root))
    trainer = Trainer(config, None, tmp_path / "run", progress=False, log=quiet)
    assert trainer.fit() == "finished"
    model = ship_model(tmp_path / "run" / "last.pt", tmp_path / "shipped.pt", 0.9, "shipped", "strips", "labcl_train")
    record = load_checkpoint(model).metadata["data"][1]
    assert record["training_drives"] == ["Open/drive_a_L"] and record["training_strips"] == {"Open/drive_a_L": 3}
    assert record["validation_drives"] == ["Grass/drive_c_L", "Curve/drive_d_R"]
    assert record["strip_layout"] == "canvas"
