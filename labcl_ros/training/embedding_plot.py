"""The paper's Figure 7: local representations of a trained model projected to two dimensions
(PCA) with their prototypes, to see whether each class gathers at its prototype.

Left: the shape space (z_sh at labelled junction cells, T vs L, prototypes c_T and c_L).
Right: the id space (z_id at junction cells and an equal-sized sample of background cells,
prototypes c_J and c_B). Images are fed unaugmented, resized as the Detector does.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import torch
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from labcl_ros.data.dataset import find_samples, load_samples, make_grid_targets
from labcl_ros.detector import resolve_device
from labcl_ros.model.checkpoint import CheckpointError, load_checkpoint
from labcl_ros.training.data import has_testing_split


def pca_2d(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean and the two leading principal axes (2, D) of `points`."""
    mean = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - mean, full_matrices=False)
    return mean, vt[:2]


@torch.no_grad()
def collect_features(checkpoint_path: str | Path, data_root: str | Path, device: str = "auto",
                     max_images: int | None = None, seed: int = 0) -> dict[str, np.ndarray]:
    checkpoint = load_checkpoint(checkpoint_path)
    if not checkpoint.has_training_parts:
        raise CheckpointError(f"{checkpoint_path}: inference-only checkpoint (no projectors); "
                              "plot a training checkpoint such as best.pt")
    model = checkpoint.model.to(resolve_device(device)).eval()
    split = "testing" if has_testing_split(data_root) else "training"
    samples = find_samples(data_root, split).samples[:max_images]
    loaded, _ = load_samples(samples)
    if not loaded:
        raise ValueError(f"{data_root}: no usable images")
    size, grid = model.config.input_size, model.config.grid_size
    device_ = next(model.parameters()).device
    z_sh, shapes, z_id, labels = [], [], [], []
    for start in range(0, len(loaded), 16):
        chunk = loaded[start:start + 16]
        batch = np.stack([cv2.resize(image, (size, size), interpolation=cv2.INTER_AREA)[..., ::-1]
                          for _, image, _ in chunk])
        out = model(torch.from_numpy(batch).permute(0, 3, 1, 2).to(device_), contrastive=True)
        for k, (_, _, truth) in enumerate(chunk):
            targets = make_grid_targets(truth.junctions, grid)
            cells_id = out["z_id"][k].flatten(1).T.cpu().numpy()  # (G * G, D)
            cells_sh = out["z_sh"][k].flatten(1).T.cpu().numpy()
            junction = targets.junction.reshape(-1) > 0
            z_sh.append(cells_sh[junction])
            shapes.append(targets.shape.reshape(-1)[junction])
            z_id.append(cells_id)
            labels.append(junction.astype(np.int64))
    z_id_all, labels_all = np.concatenate(z_id), np.concatenate(labels)
    rng = np.random.default_rng(seed)
    junction_index = np.nonzero(labels_all == 1)[0]
    background_index = np.nonzero(labels_all == 0)[0]
    background_index = rng.choice(background_index, min(len(background_index), max(len(junction_index), 50)),
                                  replace=False)
    keep = np.sort(np.concatenate([junction_index, background_index]))
    return {
        "z_sh": np.concatenate(z_sh), "shape": np.concatenate(shapes), "proto_sh": out["proto_sh"].cpu().numpy(),
        "z_id": z_id_all[keep], "id": labels_all[keep], "proto_id": out["proto_id"].cpu().numpy(),
        "images": np.array(len(loaded)),
    }


def _panel(axes, features: np.ndarray, labels: np.ndarray, prototypes: np.ndarray, names: tuple[str, str],
           title: str) -> None:
    points = np.concatenate([features, prototypes]) if len(features) else prototypes
    mean, axes_2d = pca_2d(points)
    flat = (features - mean) @ axes_2d.T if len(features) else np.zeros((0, 2))
    proto = (prototypes - mean) @ axes_2d.T
    for k, (name, colour) in enumerate(zip(names, ("tab:blue", "tab:orange"))):
        chosen = flat[labels == k]
        axes.scatter(chosen[:, 0], chosen[:, 1], s=6, alpha=0.5, color=colour, label=f"{name} ({len(chosen)})")
        axes.scatter(proto[k, 0], proto[k, 1], s=260, marker="*", color=colour, edgecolor="black",
                     linewidth=1.2, label=f"prototype {name}")
    axes.set_title(title)
    axes.set_xlabel("PC 1")
    axes.set_ylabel("PC 2")
    axes.legend(fontsize=7)


def plot_embeddings(checkpoint_path: str | Path, data_root: str | Path, out_path: str | Path,
                    device: str = "auto", max_images: int | None = None) -> str:
    features = collect_features(checkpoint_path, data_root, device, max_images)
    figure = Figure(figsize=(11, 5), dpi=110)
    FigureCanvasAgg(figure)
    _panel(figure.add_subplot(1, 2, 1), features["z_sh"], features["shape"], features["proto_sh"], ("T", "L"),
           "shape space z_sh (junction cells)")
    _panel(figure.add_subplot(1, 2, 2), features["z_id"], features["id"], features["proto_id"],
           ("background", "junction"), "id space z_id (junctions + sampled background)")
    figure.suptitle(f"{Path(checkpoint_path).name}: local representations, PCA to 2-D")
    figure.tight_layout()
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(out_path)
    return (f"wrote {out_path}: {int(features['images'])} images, {len(features['z_sh'])} junction cells "
            f"(T {int((features['shape'] == 0).sum())}, L {int((features['shape'] == 1).sum())})")
