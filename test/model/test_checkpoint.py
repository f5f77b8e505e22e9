"""Checkpoint files: round trip, inference-only and half variants, and one clear error per problem."""

from __future__ import annotations

import argparse
import dataclasses

import pytest
import torch

from labcl_ros.model.checkpoint import CheckpointError, load_checkpoint, save_checkpoint, weights_sha256
from labcl_ros.model.network import TRAINING_ONLY_PREFIXES, LaBCLNet

torch.set_num_threads(1)


@pytest.fixture
def images() -> torch.Tensor:
    generator = torch.Generator().manual_seed(5)
    return torch.randint(0, 256, (2, 3, 128, 128), dtype=torch.uint8, generator=generator)


@pytest.fixture
def model(tiny_model_config) -> LaBCLNet:
    torch.manual_seed(2)
    net = LaBCLNet(tiny_model_config)
    # Non-trivial BatchNorm statistics, so a round trip that lost buffers would show.
    net.train()
    with torch.no_grad():
        net(torch.randint(0, 256, (4, 3, 128, 128), dtype=torch.uint8), contrastive=True)
    return net.eval()


def predict(model: LaBCLNet, images: torch.Tensor) -> torch.Tensor:
    with torch.no_grad():
        return model.eval().predict(images)


def test_round_trip_gives_identical_predictions(tmp_path, model, images) -> None:
    path = save_checkpoint(tmp_path / "sub" / "model.pt", model, metadata={"epoch": 3},
                           training_state={"step": torch.tensor(7)})
    assert not list(path.parent.glob("*.tmp"))
    checkpoint = load_checkpoint(path)
    assert checkpoint.model.config == model.config
    assert checkpoint.metadata["epoch"] == 3 and len(checkpoint.metadata["sha256"]) == 64
    assert checkpoint.training_state == {"step": torch.tensor(7)}
    assert checkpoint.has_training_parts
    assert torch.equal(predict(checkpoint.model, images), predict(model, images))
    for key, value in model.state_dict().items():
        assert torch.equal(checkpoint.model.state_dict()[key], value), key


def test_inference_only_drops_training_parts(tmp_path, model, images) -> None:
    full = save_checkpoint(tmp_path / "full.pt", model)
    slim = save_checkpoint(tmp_path / "slim.pt", model, inference_only=True)
    assert slim.stat().st_size < full.stat().st_size
    state = torch.load(slim, weights_only=True)["state_dict"]
    assert state and not any(k.startswith(TRAINING_ONLY_PREFIXES) for k in state)
    checkpoint = load_checkpoint(slim)
    assert not checkpoint.has_training_parts and checkpoint.training_state is None
    assert torch.equal(predict(checkpoint.model, images), predict(model, images))


def test_half_precision_checkpoint(tmp_path, model, images) -> None:
    full = save_checkpoint(tmp_path / "full.pt", model, inference_only=True)
    half = save_checkpoint(tmp_path / "half.pt", model, inference_only=True, half=True)
    assert half.stat().st_size < 0.75 * full.stat().st_size
    state = torch.load(half, weights_only=True)["state_dict"]
    assert {v.dtype for v in state.values() if v.is_floating_point()} == {torch.float16}
    loaded = load_checkpoint(half).model
    assert loaded.cls_id.weight.dtype == torch.float32  # loaded back into the float model
    torch.testing.assert_close(predict(loaded, images), predict(model, images), atol=2e-2, rtol=0)


def test_missing_file(tmp_path) -> None:
    with pytest.raises(CheckpointError, match=r"nothing\.pt: checkpoint file not found"):
        load_checkpoint(tmp_path / "nothing.pt")


def test_truncated_file(tmp_path, model) -> None:
    path = save_checkpoint(tmp_path / "model.pt", model)
    data = path.read_bytes()
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match=r"truncated\.pt: truncated or not a checkpoint"):
        load_checkpoint(truncated)
    empty = tmp_path / "empty.pt"
    empty.write_bytes(b"")
    with pytest.raises(CheckpointError, match=r"empty\.pt"):
        load_checkpoint(empty)


def test_corrupted_weights_fail_the_hash(tmp_path, model) -> None:
    path = save_checkpoint(tmp_path / "model.pt", model)
    payload = torch.load(path, weights_only=True)
    payload["state_dict"]["cls_id.bias"] = payload["state_dict"]["cls_id.bias"] + 1e-3
    torch.save(payload, tmp_path / "edited.pt")
    with pytest.raises(CheckpointError, match=r"edited\.pt: SHA-256 of the weights does not match"):
        load_checkpoint(tmp_path / "edited.pt")
    del payload["metadata"]["sha256"]
    torch.save(payload, tmp_path / "unsigned.pt")
    with pytest.raises(CheckpointError, match=r"unsigned\.pt: no SHA-256"):
        load_checkpoint(tmp_path / "unsigned.pt")


def test_flipped_byte_in_a_tensor_is_caught(tmp_path, model) -> None:
    path = save_checkpoint(tmp_path / "model.pt", model, inference_only=True)
    data = bytearray(path.read_bytes())
    # Mid-file lies in a tensor storage (stored uncompressed): the zip CRC or the SHA-256 catches it.
    data[len(data) // 2] ^= 0xFF
    flipped = tmp_path / "flipped.pt"
    flipped.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match=r"flipped\.pt"):
        load_checkpoint(flipped)


def test_mismatched_config(tmp_path, model, tiny_model_config) -> None:
    path = save_checkpoint(tmp_path / "model.pt", model)
    payload = torch.load(path, weights_only=True)
    payload["model_config"]["feature_channels"] = 48
    torch.save(payload, tmp_path / "mismatch.pt")
    with pytest.raises(CheckpointError, match=r"mismatch\.pt: weights do not match the model config"):
        load_checkpoint(tmp_path / "mismatch.pt")
    payload["model_config"] = dict(dataclasses.asdict(tiny_model_config), dropout=0.1)
    torch.save(payload, tmp_path / "unknown-key.pt")
    with pytest.raises(CheckpointError, match=r"unknown-key\.pt: bad model config .*'model_config\.dropout'"):
        load_checkpoint(tmp_path / "unknown-key.pt")
    payload["model_config"] = dict(dataclasses.asdict(tiny_model_config), backbone="vgg")
    torch.save(payload, tmp_path / "vgg.pt")
    with pytest.raises(CheckpointError, match=r"vgg\.pt: bad model config .*unknown backbone 'vgg'"):
        load_checkpoint(tmp_path / "vgg.pt")


def test_missing_head_weights(tmp_path, model) -> None:
    state = {k: v for k, v in model.state_dict().items() if not k.startswith("reg.")}
    payload = {"format": "labcl_ros.checkpoint/1", "model_config": dataclasses.asdict(model.config),
               "state_dict": state, "metadata": {"sha256": weights_sha256(state)}}
    torch.save(payload, tmp_path / "headless.pt")
    with pytest.raises(CheckpointError, match=r"headless\.pt: weights do not match .*missing \['reg\.bias'"):
        load_checkpoint(tmp_path / "headless.pt")


def test_not_a_labcl_checkpoint(tmp_path, model) -> None:
    torch.save(model.state_dict(), tmp_path / "bare.pt")
    with pytest.raises(CheckpointError, match=r"bare\.pt: not a labcl_ros checkpoint"):
        load_checkpoint(tmp_path / "bare.pt")
    (tmp_path / "text.pt").write_text("hello")
    with pytest.raises(CheckpointError, match=r"text\.pt: truncated or not a checkpoint"):
        load_checkpoint(tmp_path / "text.pt")


def test_pickled_objects_are_refused(tmp_path) -> None:
    torch.save({"format": "labcl_ros.checkpoint/1", "evil": argparse.Namespace(a=1)}, tmp_path / "pickled.pt")
    with pytest.raises(CheckpointError, match=r"pickled\.pt: refused, it holds pickled objects"):
        load_checkpoint(tmp_path / "pickled.pt")
