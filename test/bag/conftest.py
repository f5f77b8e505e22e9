"""Fixtures for the bag tests: a small labelled synthetic image folder and bags made from it."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest

from labcl_ros.bag.make_bag import make_bag
from labcl_ros.data.synth import generate_dataset

SCENES = 4
START_NS = 1_700_000_000_123_000_000
RATE_HZ = 5.0


@pytest.fixture(scope="session")
def bag_timing() -> tuple[int, float]:
    """(first stamp in ns, rate in Hz) of the bags `bag_of` makes."""
    return START_NS, RATE_HZ


@pytest.fixture(scope="session")
def scene_folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Four 600 x 600 synthetic scenes (JPEG) with their DMPR labels."""
    root = tmp_path_factory.mktemp("scenes")
    generate_dataset(root, SCENES, seed=11, progress=False)
    return root / "training"


@pytest.fixture(scope="session")
def bag_of(tmp_path_factory: pytest.TempPathFactory, scene_folder: Path) -> Callable[[str, bool], Path]:
    """`bag_of(storage, compressed)`: the scene folder as a bag, made once per kind."""
    made: dict[tuple[str, bool], Path] = {}
    folder = tmp_path_factory.mktemp("bags")

    def build(storage: str, compressed: bool) -> Path:
        key = (storage, compressed)
        if key not in made:
            name = f"{storage}_{'compressed' if compressed else 'raw'}" + (".bag" if storage == "ros1" else "")
            made[key] = make_bag(scene_folder, folder / name, storage, RATE_HZ, compressed, start_ns=START_NS).path
        return made[key]

    return build
