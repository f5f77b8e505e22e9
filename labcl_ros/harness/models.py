"""Models for a benchmark without trained weights: speed does not depend on the weights, so random
weights of an architecture (a training config's, or a backbone at an input size) time the same."""

from __future__ import annotations

from pathlib import Path

import torch

from labcl_ros.config import ConfigError, from_dict, load_yaml
from labcl_ros.model.checkpoint import save_checkpoint
from labcl_ros.model.network import LaBCLNet, ModelConfig


def model_config_from_yaml(path: Path) -> ModelConfig:
    """The architecture of a training config: its `model` section, validated."""
    data = load_yaml(path)
    if "model" not in data:
        raise ConfigError(f"{path}: no 'model' section to take the architecture from")
    config = from_dict(ModelConfig, data["model"], str(path), "model.")
    config.validate()
    return config


def random_checkpoint(config: ModelConfig, folder: Path) -> Path:
    """An inference checkpoint of `config` with random weights (seed 0), in `folder`."""
    torch.manual_seed(0)
    model = LaBCLNet(config).eval()
    return save_checkpoint(folder / "random.pt", model, {"note": "random weights for labcl_bench"}, inference_only=True)
