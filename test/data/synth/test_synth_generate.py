"""The dataset writer: PS2.0 layout, labels that read back, determinism per seed and per image."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from labcl_ros.config import SlotConfig
from labcl_ros.data.dataset import find_samples, load_samples
from labcl_ros.data.labels import read_label
from labcl_ros.data.synth import Scene, generate_dataset, render_scene
from labcl_ros.data.synth.generate import is_test_image, scene_name, scene_rng
from labcl_ros.data.synth.layout import EGO_CAR, EGO_MARGIN, LABEL_MAX, LABEL_MIN
from labcl_ros.slots import infer_slots

COUNT = 10


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("synth") / "ds"
    summary = generate_dataset(out, COUNT, seed=3, test_fraction=0.3, progress=False)
    assert summary.training + summary.testing == COUNT
    assert summary.testing > 0 and summary.training > 0
    return out


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_render_scene_returns_a_labelled_600_px_image() -> None:
    scene = render_scene(np.random.default_rng(0))
    assert isinstance(scene, Scene)
    assert scene.image.shape == (600, 600, 3) and scene.image.dtype == np.uint8
    assert scene.slots.shape[1] == 2 and len(scene.slot_angles) == len(scene.slots)
    assert np.all((scene.junctions.x > 0) & (scene.junctions.x < 1))
    x0, y0, x1, y1 = (int(v) for v in EGO_CAR)
    assert scene.image[y0 + 2:y1 - 2, x0 + 2:x1 - 2].max() == 0  # the black ego car
    assert scene.image.std() > 10  # a textured scene, not a flat fill


def test_layout_is_ps2_and_every_label_reads_back(dataset: Path) -> None:
    training = find_samples(dataset, "training")
    testing = find_samples(dataset, "testing")
    assert not training.skipped and not testing.skipped
    assert len(training.samples) + len(testing.samples) == COUNT
    assert all(s.image_path.parent == dataset / "testing" / "all" for s in testing.samples)
    loaded, skipped = load_samples(training.samples + testing.samples)
    assert not skipped and len(loaded) == COUNT
    for sample, image, truth in loaded:
        assert image.shape == (600, 600, 3)
        xy = truth.junctions.xy * 600
        assert len(xy) >= 1
        assert np.all((xy >= LABEL_MIN - 1) & (xy <= LABEL_MAX + 1)), sample
        x0, y0, x1, y1 = EGO_CAR
        assert not np.any((xy[:, 0] > x0 - EGO_MARGIN) & (xy[:, 0] < x1 + EGO_MARGIN)
                          & (xy[:, 1] > y0 - EGO_MARGIN) & (xy[:, 1] < y1 + EGO_MARGIN))


@pytest.mark.parametrize("index", range(COUNT))
def test_labels_are_the_rendered_scene_exactly(dataset: Path, index: int) -> None:
    """Image i of the dataset is render_scene(rng(seed, i)): same labels, same pixels up to JPEG."""
    scene = render_scene(scene_rng(3, index))
    folder = dataset / "testing" / "all" if is_test_image(3, index, 0.3) else dataset / "training"
    truth = read_label(folder / f"{scene_name(index)}.json")
    assert np.allclose(truth.junctions.x, scene.junctions.x) and np.allclose(truth.junctions.y, scene.junctions.y)
    assert np.allclose(np.cos(truth.junctions.direction - scene.junctions.direction), 1.0)
    assert np.array_equal(truth.junctions.shape, scene.junctions.shape)
    assert np.array_equal(truth.slots, scene.slots)
    raw = json.loads((folder / f"{scene_name(index)}.json").read_text())
    assert [row[3] for row in raw["slots"]] == pytest.approx(scene.slot_angles.tolist())
    image = cv2.imread(str(folder / f"{scene_name(index)}.jpg"))
    # JPEG at a low quality moves single noisy pixels; 10 x 10 blocks must agree closely.
    small = [cv2.resize(im, (60, 60), interpolation=cv2.INTER_AREA).astype(np.float64) for im in (image, scene.image)]
    assert np.abs(small[0] - small[1]).mean() < 2.0
    # The slot rules fed the ground truth after the JSON round trip still find every slot.
    predicted = {tuple(p) for p in infer_slots(truth.junctions, SlotConfig()).pairs.tolist()}
    assert {tuple(p) for p in truth.slots.tolist()} <= predicted


def test_same_seed_same_files_other_seed_other_files(dataset: Path, tmp_path: Path) -> None:
    again = tmp_path / "again"
    generate_dataset(again, COUNT, seed=3, test_fraction=0.3, progress=False)
    assert _files(again) == _files(dataset)
    other = tmp_path / "other"
    generate_dataset(other, 3, seed=4, test_fraction=0.3, progress=False)
    assert not set(_files(other).items()) & set(_files(dataset).items())


def test_images_and_split_do_not_depend_on_count_or_workers(dataset: Path, tmp_path: Path) -> None:
    fewer = tmp_path / "fewer"
    generate_dataset(fewer, 4, seed=3, test_fraction=0.3, progress=False, workers=2)
    reference = _files(dataset)
    for name, data in _files(fewer).items():
        assert reference[name] == data, name


def test_a_rerun_with_another_split_moves_images_instead_of_copying(tmp_path: Path) -> None:
    out = tmp_path / "ds"
    generate_dataset(out, 6, seed=5, test_fraction=0.0, progress=False)
    generate_dataset(out, 6, seed=5, test_fraction=0.5, progress=False)
    training = {s.image_path.name for s in find_samples(out, "training").samples}
    testing = {s.image_path.name for s in find_samples(out, "testing").samples}
    assert testing and not training & testing and len(training | testing) == 6
