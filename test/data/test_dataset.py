"""PS2.0 layouts (training/, testing/all/, category sub-folders), skipped files, grid targets."""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest

from labcl_ros.data.dataset import (
    ImageError,
    find_samples,
    load_sample,
    load_samples,
    make_grid_targets,
    split_dir,
    summarise_skipped,
)
from labcl_ros.structures import SHAPE_L, SHAPE_T, SHAPE_UNKNOWN, Junctions

LABEL = {"marks": [[150.5, 300.5, 150.5, 400.5, 0], [450.5, 300.5, 350.5, 300.5, 1]], "slots": [[1, 2, 1, 90]]}


def add_sample(folder, stem: str, label: dict | str | None = LABEL, image: bool = True, size=(24, 24)) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    if image:
        cv2.imwrite(str(folder / f"{stem}.jpg"), np.full((size[1], size[0], 3), 128, np.uint8))
    if label is not None:
        (folder / f"{stem}.json").write_text(label if isinstance(label, str) else json.dumps(label))


@pytest.fixture
def ps2_tree(tmp_path):
    root = tmp_path / "ps2"
    add_sample(root / "training", "t1")
    add_sample(root / "training", "t2")
    add_sample(root / "training", "no-label", label=None)
    add_sample(root / "testing" / "all", "a1")
    add_sample(root / "testing" / "all", "a2")
    add_sample(root / "testing" / "all", "a3")
    add_sample(root / "testing" / "indoor-parking lot", "a1")
    add_sample(root / "testing" / "outdoor-normal daylight", "a2")
    (root / "testing" / "all" / "notes.txt").write_text("not an image")
    return root


def test_training_split(ps2_tree) -> None:
    index = find_samples(ps2_tree, "training")
    assert [s.image_path.name for s in index.samples] == ["t1.jpg", "t2.jpg"]
    assert all(s.label_path == s.image_path.with_suffix(".json") for s in index.samples)
    assert all(s.category is None for s in index.samples)
    assert len(index.skipped) == 1 and "no-label.jpg" in index.skipped[0]


def test_testing_all_with_categories(ps2_tree) -> None:
    index = find_samples(ps2_tree, "testing")
    assert split_dir(ps2_tree, "testing") == ps2_tree / "testing" / "all"
    categories = {s.image_path.stem: s.category for s in index.samples}
    assert categories == {"a1": "indoor-parking lot", "a2": "outdoor-normal daylight", "a3": None}
    assert all(s.image_path.parent.name == "all" for s in index.samples)
    assert index.skipped == []


def test_flat_folder_and_errors(tmp_path) -> None:
    add_sample(tmp_path / "flat", "x")
    add_sample(tmp_path / "flat", "y", label=None)
    index = find_samples(tmp_path / "flat", "testing")
    assert [s.image_path.stem for s in index.samples] == ["x"]
    assert len(index.skipped) == 1 and "y.jpg" in index.skipped[0]
    with pytest.raises(FileNotFoundError, match="missing"):
        find_samples(tmp_path / "missing")
    with pytest.raises(ValueError, match="split must be one of"):
        find_samples(tmp_path / "flat", "validation")


def test_load_samples_skips_bad_files_by_name(tmp_path) -> None:
    folder = tmp_path / "data"
    add_sample(folder, "good", size=(60, 30))
    add_sample(folder, "broken-json", label="{oops")
    add_sample(folder, "bad-index", label={"marks": [[1, 1, 2, 2, 0]], "slots": [[1, 5, 1, 90]]})
    add_sample(folder, "corrupt-image", image=False)
    (folder / "corrupt-image.jpg").write_bytes(b"not a jpeg")
    index = find_samples(folder)
    assert len(index.samples) == 4
    loaded, skipped = load_samples(index.samples)
    assert [sample.image_path.stem for sample, _, _ in loaded] == ["good"]
    assert len(skipped) == 3
    for stem in ("broken-json", "bad-index", "corrupt-image"):
        assert sum(stem in line for line in skipped) == 1, stem
    _, image, truth = loaded[0]
    assert image.shape == (30, 60, 3)
    # Labels are normalised by the image's own size.
    np.testing.assert_allclose(truth.junctions.x, [150 / 60, 450 / 60])


def test_load_sample_raises_image_error(tmp_path) -> None:
    add_sample(tmp_path, "s", image=False)
    (tmp_path / "s.jpg").write_bytes(b"")
    index = find_samples(tmp_path)
    with pytest.raises(ImageError, match="s.jpg"):
        load_sample(index.samples[0])


@pytest.mark.parametrize("grid", [4, 16, 19])
def test_grid_targets_for_any_grid(grid: int) -> None:
    junctions = Junctions(x=[0.30, 0.81], y=[0.62, 0.05], direction=[math.pi / 2, -2.0],
                          shape=[SHAPE_T, SHAPE_L], score=[1, 1])
    targets = make_grid_targets(junctions, grid)
    assert targets.junction.shape == (grid, grid) and targets.offset.shape == (2, grid, grid)
    assert targets.junction.sum() == 2
    for k in range(2):
        col, row = int(junctions.x[k] * grid), int(junctions.y[k] * grid)
        assert targets.junction[row, col] == 1
        assert targets.shape[row, col] == junctions.shape[k]
        assert targets.offset[0, row, col] == pytest.approx(junctions.x[k] * grid - col, abs=1e-6)
        assert targets.offset[1, row, col] == pytest.approx(junctions.y[k] * grid - row, abs=1e-6)
        assert targets.direction[0, row, col] == pytest.approx(math.cos(junctions.direction[k]), abs=1e-6)
        assert targets.direction[1, row, col] == pytest.approx(math.sin(junctions.direction[k]), abs=1e-6)
    assert np.all((targets.offset >= 0) & (targets.offset < 1))


def test_grid_targets_on_a_narrow_grid_hold_cells_offsets_and_pixel_directions() -> None:
    """A strip's own-size view: 3 columns by 10 rows. Directions come in normalised space and go
    out in pixels (cells are square), so a normalised 45 degrees is steeper on this grid."""
    junctions = Junctions(x=[0.5, 0.9], y=[0.25, 0.95], direction=[math.pi / 4, math.nan],
                          shape=[SHAPE_UNKNOWN, SHAPE_UNKNOWN], score=[1, 1])
    targets = make_grid_targets(junctions, (3, 10))
    assert targets.junction.shape == (10, 3) and targets.direction.shape == (2, 10, 3)
    assert targets.junction[2, 1] == 1 and targets.junction[9, 2] == 1 and targets.junction.sum() == 2
    assert targets.offset[:, 2, 1] == pytest.approx([0.5, 0.5])
    assert targets.offset[:, 9, 2] == pytest.approx([0.7, 0.5])
    expected = math.atan2(10, 3)  # (1, 1) normalised is (3, 10) cells
    assert targets.direction[:, 2, 1] == pytest.approx([math.cos(expected), math.sin(expected)], abs=1e-6)
    assert targets.direction_known[2, 1] == 1 and targets.direction_known[9, 2] == 0
    assert targets.shape_known.sum() == 0
    assert np.array_equal(make_grid_targets(junctions, (8, 8)).junction, make_grid_targets(junctions, 8).junction)


def test_grid_targets_keep_first_in_cell_and_drop_outside() -> None:
    junctions = Junctions(x=[0.51, 0.55, 1.0, -0.01], y=[0.51, 0.55, 0.5, 0.5], direction=[0.0, 1.0, 0.0, 0.0],
                          shape=[SHAPE_T, SHAPE_L, SHAPE_T, SHAPE_T], score=[1, 1, 1, 1])
    targets = make_grid_targets(junctions, 8)
    assert targets.junction.sum() == 1
    assert targets.shape[4, 4] == SHAPE_T
    assert targets.direction[0, 4, 4] == pytest.approx(1.0)
    assert targets.offset[0, 4, 4] == pytest.approx(0.51 * 8 - 4, abs=1e-6)
    empty = make_grid_targets(Junctions.empty(), 8)
    assert empty.junction.sum() == 0


def test_skipped_files_of_one_folder_and_reason_read_as_one_line() -> None:
    painted = [f"/d/Brick/zd_R/{k:06d}.jpg: its labels are painted into the image" for k in range(1224)]
    unlabelled = [f"/d/Open/a_L/{k:06d}.jpg: no label file /d/Open/a_L_xml/{k:06d}.xml" for k in (3, 7)]
    lines = summarise_skipped(painted + unlabelled + ["/d/x.jpg: not an image", "odd entry"])
    assert lines == ["1224 files in /d/Brick/zd_R (000000.jpg to 001223.jpg): its labels are painted into the image",
                     "2 files in /d/Open/a_L (000003.jpg to 000007.jpg): no label file /d/Open/a_L_xml/*.xml",
                     "/d/x.jpg: not an image", "odd entry"]
    assert summarise_skipped([]) == []
