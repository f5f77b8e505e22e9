"""Write a synthetic dataset in PS2.0's layout: `training/*.jpg|json`, `testing/all/*.jpg|json`.

Image i is drawn from `np.random.default_rng((seed, i))`, so any image can be regenerated alone
and the split (also decided per index) does not depend on `count` or the number of workers.
"""

from __future__ import annotations

import multiprocessing
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from labcl_ros.data.labels import label_dict, write_json
from labcl_ros.data.synth.render import Scene, render_scene

JPEG_QUALITY_RANGE = (60, 96)


@dataclass
class SynthSummary:
    out_dir: Path
    training: int
    testing: int
    junctions: int
    slots: int


def scene_rng(seed: int, index: int) -> np.random.Generator:
    return np.random.default_rng((seed, index))


def is_test_image(seed: int, index: int, test_fraction: float) -> bool:
    """A stable per-index draw, independent of the scene's own random stream."""
    return bool(np.random.default_rng((seed, index, 1)).random() < test_fraction)


def scene_name(index: int) -> str:
    return f"synth_{index:06d}"


def _write_one(args: tuple[Path, int, int, float, float]) -> tuple[bool, int, int]:
    out_dir, seed, index, test_fraction, near_car = args
    rng = scene_rng(seed, index)
    scene: Scene = render_scene(rng, near_car)
    testing = is_test_image(seed, index, test_fraction)
    test_dir, train_dir = out_dir / "testing" / "all", out_dir / "training"
    folder, other = (test_dir, train_dir) if testing else (train_dir, test_dir)
    folder.mkdir(parents=True, exist_ok=True)
    quality = int(rng.integers(*JPEG_QUALITY_RANGE))
    name = scene_name(index)
    # A rerun with another test fraction must not leave the image in both splits.
    for suffix in (".jpg", ".json"):
        (other / f"{name}{suffix}").unlink(missing_ok=True)
    ok, encoded = cv2.imencode(".jpg", scene.image, [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise RuntimeError(f"JPEG encoding failed for {name}")
    (folder / f"{name}.jpg").write_bytes(encoded.tobytes())
    write_json(folder / f"{name}.json", label_dict(scene.junctions, scene.slots, slot_angles=scene.slot_angles))
    return testing, len(scene.junctions), len(scene.slots)


def generate_dataset(out_dir: Path, count: int, seed: int, test_fraction: float = 0.0, progress: bool = True,
                     workers: int = 1, near_car: float = 0.0) -> SynthSummary:
    """Render `count` scenes into `out_dir`; `workers` > 1 renders in that many processes;
    `near_car` is the share of near-car scenes (`sample_layout`)."""
    out_dir = Path(out_dir)
    if count < 0:
        raise ValueError(f"count must be >= 0, got {count}")
    for name, share in (("test_fraction", test_fraction), ("near_car", near_car)):
        if not 0.0 <= share <= 1.0:
            raise ValueError(f"{name} must be in [0, 1], got {share}")
    (out_dir / "training").mkdir(parents=True, exist_ok=True)
    if test_fraction > 0:
        (out_dir / "testing" / "all").mkdir(parents=True, exist_ok=True)
    jobs = [(out_dir, seed, i, test_fraction, near_car) for i in range(count)]
    summary = SynthSummary(out_dir, 0, 0, 0, 0)
    bar = tqdm(total=count, desc="synth", unit="img", disable=not progress)
    if workers > 1:
        # One OpenCV thread per worker: the workers already fill the cores. Spawned, not forked: a
        # fork of a process with running threads (torch, OpenCV, DDS) can deadlock in the child.
        with ProcessPoolExecutor(max_workers=workers, initializer=cv2.setNumThreads, initargs=(1,),
                                 mp_context=multiprocessing.get_context("spawn")) as pool:
            results = pool.map(_write_one, jobs, chunksize=8)
            for result in results:
                _add(summary, result)
                bar.update(1)
    else:
        for job in jobs:
            _add(summary, _write_one(job))
            bar.update(1)
    bar.close()
    return summary


def contact_sheet(seed: int, count: int = 12, columns: int = 4, tile: int = 300) -> np.ndarray:
    """Images 0 .. count - 1 of the dataset for `seed`, downscaled to `tile` px, in a grid (BGR)."""
    if count < 1 or columns < 1 or tile < 8:
        raise ValueError("contact sheet needs count >= 1, columns >= 1 and tile >= 8")
    tiles = [cv2.resize(render_scene(scene_rng(seed, i)).image, (tile, tile), interpolation=cv2.INTER_AREA)
             for i in range(count)]
    rows = -(-count // columns)
    tiles += [np.zeros_like(tiles[0])] * (rows * columns - count)
    return np.vstack([np.hstack(tiles[r * columns:(r + 1) * columns]) for r in range(rows)])


def _add(summary: SynthSummary, result: tuple[bool, int, int]) -> None:
    testing, junctions, slots = result
    if testing:
        summary.testing += 1
    else:
        summary.training += 1
    summary.junctions += junctions
    summary.slots += slots
