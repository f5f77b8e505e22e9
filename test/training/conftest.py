"""Tiny training configs and synthetic datasets shared by the training tests."""

from __future__ import annotations

import shutil
from collections.abc import Callable
from pathlib import Path

import pytest

from labcl_ros.data.synth import generate_dataset
from labcl_ros.model.network import ModelConfig
from labcl_ros.training.config import AugmentConfig, LossConfig, TrainConfig


def tiny_train_config(**changes) -> TrainConfig:
    """A light backbone at 128 px (G 8) with small projectors, on the CPU."""
    values = dict(
        model=ModelConfig(backbone="light", input_size=128, output_stride=16, feature_channels=32,
                          projector_hidden=64, projector_out=32, prototype_hidden=64),
        loss=LossConfig(bank_size=32),
        augment=AugmentConfig(rotation_deg=30.0, crop_scale=[0.8, 1.0]),
        epochs=2, batch_size=2, device="cpu", seed=3, max_val_images=4,
    )
    values.update(changes)
    return TrainConfig(**values)


@pytest.fixture
def make_config() -> Callable[..., TrainConfig]:
    return tiny_train_config


@pytest.fixture
def no_augmentation() -> AugmentConfig:
    """Views equal to the image (for overfitting)."""
    return AugmentConfig(rotation_deg=0.0, crop_scale=[1.0, 1.0], crop_ratio=[1.0, 1.0], blur_prob=0.0,
                         erase_prob=0.0, brightness=0.0, contrast=0.0, saturation=0.0)


@pytest.fixture(scope="session")
def synthetic_data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Six synthetic scenes in training/ (validation then holds one of them out)."""
    root = tmp_path_factory.mktemp("synth6")
    generate_dataset(root, 6, 7, test_fraction=0.0, progress=False)
    return root


@pytest.fixture(scope="session")
def overfit_data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Four synthetic scenes that are both the training and the testing split."""
    root = tmp_path_factory.mktemp("synth4")
    generate_dataset(root, 4, 7, test_fraction=0.0, progress=False)
    shutil.copytree(root / "training", root / "testing" / "all")
    return root
