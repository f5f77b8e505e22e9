"""Random-weight models of an architecture, for benchmarks without trained weights."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from labcl_ros.config import ConfigError
from labcl_ros.harness.models import model_config_from_yaml, random_checkpoint
from labcl_ros.model.checkpoint import load_checkpoint
from labcl_ros.model.network import ModelConfig


def test_a_training_configs_model_section_gives_the_architecture(tmp_path: Path) -> None:
    path = tmp_path / "train.yaml"
    path.write_text(yaml.safe_dump({"model": {"backbone": "light", "input_size": 128}, "epochs": 3}))
    assert model_config_from_yaml(path) == ModelConfig(backbone="light", input_size=128)
    path.write_text(yaml.safe_dump({"epochs": 3}))
    with pytest.raises(ConfigError, match="no 'model' section"):
        model_config_from_yaml(path)


def test_random_checkpoint_is_an_inference_model_of_the_config(tmp_path: Path) -> None:
    config = ModelConfig(backbone="light", input_size=128)
    checkpoint = load_checkpoint(random_checkpoint(config, tmp_path))
    assert checkpoint.model.config == config and not checkpoint.has_training_parts
