"""Checkpoint files: data, never code.

A checkpoint is a plain dict loaded with `torch.load(weights_only=True)`, so a pickled object
cannot run. It records the model config (rebuilt through the strict dataclass loader), the
weights, and in its metadata a SHA-256 of the weights that is checked on every load.
"""

from __future__ import annotations

import dataclasses
import hashlib
import pickle
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from labcl_ros.config import ConfigError, from_dict
from labcl_ros.model.network import TRAINING_ONLY_PREFIXES, LaBCLNet, ModelConfig

FORMAT = "labcl_ros.checkpoint/1"


class CheckpointError(ValueError):
    """A checkpoint that cannot be used; the message names the file and the reason."""


@dataclass
class Checkpoint:
    model: LaBCLNet
    metadata: dict[str, Any] = field(default_factory=dict)
    # Present in training checkpoints only (optimiser, schedule, banks, random state).
    training_state: dict[str, Any] | None = None
    has_training_parts: bool = True


def weights_sha256(state_dict: dict[str, torch.Tensor]) -> str:
    digest = hashlib.sha256()
    for key in sorted(state_dict):
        tensor = state_dict[key].detach().cpu().contiguous()
        digest.update(key.encode())
        digest.update(str(tensor.dtype).encode())
        digest.update(str(tuple(tensor.shape)).encode())
        digest.update(tensor.reshape(-1).view(torch.uint8).numpy().tobytes())
    return digest.hexdigest()


def save_checkpoint(path: str | Path, model: LaBCLNet, metadata: dict[str, Any] | None = None,
                    training_state: dict[str, Any] | None = None, inference_only: bool = False,
                    half: bool = False) -> Path:
    """Write atomically; `inference_only` drops projectors and prototype makers, `half`
    stores floating-point weights as float16 (the shipped model: a few MB)."""
    path = Path(path)
    state = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}  # NCHW, as trained or not
    if inference_only:
        state = {k: v for k, v in state.items() if not k.startswith(TRAINING_ONLY_PREFIXES)}
    if half:
        state = {k: v.half() if v.is_floating_point() else v for k, v in state.items()}
    meta = dict(metadata or {})
    meta["sha256"] = weights_sha256(state)
    payload: dict[str, Any] = {
        "format": FORMAT,
        "model_config": dataclasses.asdict(model.config),
        "state_dict": state,
        "metadata": meta,
    }
    if training_state is not None:
        payload["training_state"] = training_state
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    torch.save(payload, tmp)
    tmp.replace(path)
    return path


def _first_line(exc: BaseException) -> str:
    """The first line of an exception's message; an empty file raises EOFError with none."""
    return (str(exc).splitlines() or [type(exc).__name__])[0]


def _read(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise CheckpointError(f"{path}: checkpoint file not found")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        raise CheckpointError(
            f"{path}: refused, it holds pickled objects that are not plain weights ({_first_line(exc)})"
        ) from exc
    except Exception as exc:  # the weights-only unpickler fails on junk in many ways (KeyError, EOFError, ...)
        raise CheckpointError(f"{path}: truncated or not a checkpoint ({_first_line(exc)})") from exc
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not a labcl_ros checkpoint (expected format {FORMAT})")
    return payload


def load_checkpoint(path: str | Path, map_location: str | torch.device = "cpu") -> Checkpoint:
    path = Path(path)
    payload = _read(path)
    try:
        config = from_dict(ModelConfig, payload.get("model_config"), str(path), "model_config.")
        # Shapes only, no memory: a crafted config cannot make the loader allocate more than
        # the weights the file really holds.
        with torch.device("meta"):
            expected = LaBCLNet(config).state_dict()
    except (ConfigError, ValueError) as exc:
        raise CheckpointError(f"{path}: bad model config ({exc})") from exc
    state = payload.get("state_dict")
    metadata = payload.get("metadata") or {}
    if not isinstance(state, dict) or not all(isinstance(k, str) and isinstance(v, torch.Tensor)
                                              for k, v in state.items()):
        raise CheckpointError(f"{path}: the state dict is missing or malformed")
    if not isinstance(metadata, dict):
        raise CheckpointError(f"{path}: the metadata is not a mapping")
    recorded = metadata.get("sha256")
    if recorded is None:
        raise CheckpointError(f"{path}: no SHA-256 in the metadata; refusing unverified weights")
    if weights_sha256(state) != recorded:
        raise CheckpointError(f"{path}: SHA-256 of the weights does not match the metadata (corrupted or edited)")
    required = {k for k in expected if not k.startswith(TRAINING_ONLY_PREFIXES)}
    missing = sorted(required - state.keys())
    unexpected = sorted(state.keys() - expected.keys())
    wrong = sorted(k for k in state.keys() & expected.keys() if state[k].shape != expected[k].shape)
    if missing or unexpected or wrong:
        raise CheckpointError(
            f"{path}: weights do not match the model config (missing {missing[:3]}, "
            f"unexpected {unexpected[:3]}, wrong shape {wrong[:3]})"
        )
    model = LaBCLNet(config)
    model.load_state_dict({k: v.to(expected[k].dtype) for k, v in state.items()}, strict=False)
    has_training_parts = all(k in state for k in expected if k.startswith(TRAINING_ONLY_PREFIXES))
    return Checkpoint(model.to(map_location), metadata, payload.get("training_state"), has_training_parts)
