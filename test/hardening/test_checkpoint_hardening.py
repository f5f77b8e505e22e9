"""Checkpoints are data, never code: pickled payloads, edited weights and broken files are refused
with one error that names the file and the reason, and nothing in them runs."""

from __future__ import annotations

import pickle
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from labcl_ros.detector import Detector
from labcl_ros.model.checkpoint import CheckpointError, load_checkpoint


class _CreatesMarker:
    """Unpickling this object opens (and so creates) the marker file: code running on load."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (open, (str(self.marker), "w"))


def _payload(tiny_checkpoint: Path) -> dict:
    return torch.load(tiny_checkpoint, map_location="cpu", weights_only=True)


def test_the_payload_really_runs_code_when_unpickled(tmp_path: Path) -> None:
    # The control: without weights_only this object does create its marker, so the refusal
    # tests below prove something.
    marker = tmp_path / "control_marker"
    pickle.loads(pickle.dumps(_CreatesMarker(marker))).close()
    assert marker.exists()


@pytest.mark.parametrize("where", ["metadata", "state_dict", "top_level"])
def test_malicious_pickle_is_refused_and_never_runs(tiny_checkpoint: Path, tmp_path: Path, where: str) -> None:
    marker = tmp_path / "pwned"
    payload = _payload(tiny_checkpoint)
    evil = _CreatesMarker(marker)
    if where == "metadata":
        payload["metadata"]["note"] = evil
    elif where == "state_dict":
        payload["state_dict"]["backbone.extra"] = evil
    else:
        payload = evil
    path = tmp_path / f"evil_{where}.pt"
    torch.save(payload, path)

    with pytest.raises(CheckpointError) as info:
        load_checkpoint(path)
    assert str(path) in str(info.value)
    assert "pickled objects" in str(info.value)
    with pytest.raises(CheckpointError):
        Detector(path, device="cpu")
    assert not marker.exists()


def test_legacy_raw_pickle_file_is_refused(tmp_path: Path) -> None:
    # An old-style (non-zip) torch file is a bare pickle stream.
    marker = tmp_path / "pwned"
    path = tmp_path / "legacy.pt"
    path.write_bytes(pickle.dumps({"format": "labcl_ros.checkpoint/1", "metadata": _CreatesMarker(marker)}))
    with pytest.raises(CheckpointError) as info:
        load_checkpoint(path)
    assert str(path) in str(info.value)
    assert not marker.exists()


def test_edited_weights_fail_the_sha256(tiny_checkpoint: Path, tmp_path: Path) -> None:
    payload = _payload(tiny_checkpoint)
    key = next(k for k, v in payload["state_dict"].items() if v.is_floating_point())
    payload["state_dict"][key] = payload["state_dict"][key] + 1.0
    path = tmp_path / "edited.pt"
    torch.save(payload, path)
    with pytest.raises(CheckpointError, match="SHA-256") as info:
        load_checkpoint(path)
    assert str(path) in str(info.value)


def test_missing_sha256_is_refused(tiny_checkpoint: Path, tmp_path: Path) -> None:
    payload = _payload(tiny_checkpoint)
    del payload["metadata"]["sha256"]
    path = tmp_path / "unverified.pt"
    torch.save(payload, path)
    with pytest.raises(CheckpointError, match="no SHA-256") as info:
        load_checkpoint(path)
    assert str(path) in str(info.value)


@pytest.mark.parametrize("fraction", [0.0, 0.1, 0.5, 0.99])
def test_truncated_checkpoint_is_refused(tiny_checkpoint: Path, tmp_path: Path, fraction: float) -> None:
    data = tiny_checkpoint.read_bytes()
    path = tmp_path / f"truncated_{int(fraction * 100)}.pt"
    path.write_bytes(data[: int(len(data) * fraction)])
    with pytest.raises(CheckpointError) as info:
        load_checkpoint(path)
    assert str(path) in str(info.value)


def test_flipped_bytes_in_the_weights_are_refused(tiny_checkpoint: Path, tmp_path: Path) -> None:
    data = bytearray(tiny_checkpoint.read_bytes())
    # Flip a run of bytes in the middle, where the tensor storages lie.
    middle = len(data) // 2
    for i in range(middle, middle + 64):
        data[i] ^= 0xFF
    path = tmp_path / "flipped.pt"
    path.write_bytes(bytes(data))
    with pytest.raises(CheckpointError) as info:
        load_checkpoint(path)
    assert str(path) in str(info.value)


@pytest.mark.parametrize("content", [b"", b"not a checkpoint at all", bytes(range(256)) * 8])
def test_garbage_files_are_refused(tmp_path: Path, content: bytes) -> None:
    path = tmp_path / "garbage.pt"
    path.write_bytes(content)
    with pytest.raises(CheckpointError) as info:
        load_checkpoint(path)
    assert str(path) in str(info.value)


def test_a_plain_state_dict_is_not_a_checkpoint(tiny_checkpoint: Path, tmp_path: Path) -> None:
    path = tmp_path / "bare_state_dict.pt"
    torch.save(_payload(tiny_checkpoint)["state_dict"], path)
    with pytest.raises(CheckpointError, match="not a labcl_ros checkpoint"):
        load_checkpoint(path)


def test_missing_file_and_directory_are_refused(tmp_path: Path) -> None:
    for path in (tmp_path / "absent.pt", tmp_path):
        with pytest.raises(CheckpointError, match="not found") as info:
            load_checkpoint(path)
        assert str(path) in str(info.value)


def test_the_untouched_checkpoint_still_loads(tiny_checkpoint: Path) -> None:
    # The refusals above are about the edits, not about every file.
    assert load_checkpoint(tiny_checkpoint).metadata["sha256"]


@pytest.mark.parametrize("edit, reason", [
    (lambda p: p.__setitem__("metadata", ["not", "a", "mapping"]), "metadata is not a mapping"),
    (lambda p: p.__setitem__("state_dict", [1, 2]), "state dict is missing or malformed"),
    (lambda p: p["state_dict"].__setitem__(5, torch.zeros(1)), "state dict is missing or malformed"),
    (lambda p: p.__setitem__("model_config", "resnet50"), "bad model config"),
    (lambda p: p["model_config"].__setitem__("run_this", "rm -rf /"), "unknown key 'model_config.run_this'"),
    (lambda p: p["model_config"].__setitem__("backbone", "vgg16"), "unknown backbone"),
    (lambda p: p["model_config"].__setitem__("output_stride", 0), "output_stride must be positive"),
    (lambda p: p["model_config"].__setitem__("input_size", 0), "input_size must be positive"),
    (lambda p: p["model_config"].__setitem__("feature_channels", -1), "feature_channels must be positive"),
    (lambda p: p["model_config"].__setitem__("feature_channels", 64), "weights do not match the model config"),
    (lambda p: p["metadata"].__setitem__("sha256", 12345), "SHA-256"),
    (lambda p: p.__setitem__("format", "someone.else/1"), "not a labcl_ros checkpoint"),
], ids=["metadata_list", "state_list", "state_int_key", "config_str", "config_unknown_key", "config_backbone",
        "stride_zero", "input_zero", "channels_negative", "config_mismatch", "sha_int", "format"])
def test_crafted_checkpoint_fields_give_one_clear_error(tiny_checkpoint: Path, tmp_path: Path, edit, reason) -> None:
    payload = _payload(tiny_checkpoint)
    edit(payload)
    path = tmp_path / "crafted.pt"
    torch.save(payload, path)
    with pytest.raises(CheckpointError, match=reason) as info:
        load_checkpoint(path)
    assert str(path) in str(info.value)


def test_a_huge_model_config_allocates_nothing(tiny_checkpoint: Path, tmp_path: Path) -> None:
    """A few bytes of config asking for about 800 MB of weights: refused before any is allocated."""
    payload = _payload(tiny_checkpoint)
    payload["model_config"]["feature_channels"] = 2**17
    path = tmp_path / "config_bomb.pt"
    torch.save(payload, path)
    # A fresh process, so its peak resident memory is the loader's alone.
    script = (
        "import resource, sys, torch\n"
        "from labcl_ros.model.checkpoint import CheckpointError, load_checkpoint\n"
        "before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss\n"
        "try:\n"
        "    load_checkpoint(sys.argv[1])\n"
        "except CheckpointError as exc:\n"
        "    print('refused:', exc)\n"
        "print('growth_kb', resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before)\n"
    )
    result = subprocess.run([sys.executable, "-c", script, str(path)], capture_output=True, text=True, timeout=120,
                            cwd=Path(__file__).resolve().parents[2])
    assert result.returncode == 0, result.stderr
    assert "refused:" in result.stdout and "weights do not match the model config" in result.stdout
    growth_kb = int(result.stdout.split("growth_kb")[1])
    assert growth_kb < 200_000, f"the loader grew by {growth_kb / 1024:.0f} MB on a config-only bomb"


def test_a_checkpoint_whose_config_repr_explodes_is_refused_quickly(tiny_checkpoint: Path, tmp_path: Path) -> None:
    """Forty levels of a list holding itself twice: a few hundred bytes of pickle whose repr is
    2^40 elements. Quoting it in the error message would hang the loader (and the node's start)."""
    payload = _payload(tiny_checkpoint)
    nested: list = []
    for _ in range(40):
        nested = [nested, nested]
    payload["model_config"]["backbone"] = nested
    path = tmp_path / "repr_bomb.pt"
    torch.save(payload, path)
    script = (
        "import sys\n"
        "from labcl_ros.model.checkpoint import CheckpointError, load_checkpoint\n"
        "try:\n"
        "    load_checkpoint(sys.argv[1])\n"
        "except CheckpointError as exc:\n"
        "    print(exc)\n"
    )
    try:  # the repr would take for ever; importing torch on a busy machine takes seconds
        result = subprocess.run([sys.executable, "-c", script, str(path)], capture_output=True, text=True,
                                timeout=180, cwd=Path(__file__).resolve().parents[2])
    except subprocess.TimeoutExpired:
        pytest.fail("loading the checkpoint hung on the error message")
    assert result.returncode == 0, result.stderr
    assert "model_config.backbone" in result.stdout and str(path) in result.stdout
    assert len(result.stdout) < 2000
