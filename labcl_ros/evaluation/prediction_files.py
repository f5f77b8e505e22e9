"""Score the prediction files of any detector against PS2.0 labels (`labcl_eval --gt/--pred`).

Predictions are DMPR label JSON with a trailing score on every mark and slot (what
labcl_ros.evaluation.runs writes), one file per label with the label's stem. A label without a
prediction, a prediction without a label and an unreadable file are reported as "path: reason"
and skipped; the rest are scored. Loads no model and no torch. No ROS imports.
"""

from __future__ import annotations

from pathlib import Path

from labcl_ros.data.dataset import ImageError, find_samples, read_image, split_dir
from labcl_ros.data.labels import PS2_IMAGE_SIZE, LabelError, read_label, read_prediction
from labcl_ros.evaluation.matching import EvalConfig
from labcl_ros.evaluation.metrics import ImageResult, evaluate_image
from labcl_ros.evaluation.runs import EvalError


def _label_files(root: Path, split: str) -> tuple[dict[str, Path], dict[str, str | None], dict[str, Path]]:
    """Label JSONs by stem, their categories, and the image beside each label where there is one."""
    folder = split_dir(root, split)
    if not folder.is_dir():
        raise EvalError(f"{folder}: label folder not found")
    labels = {p.stem: p for p in sorted(folder.glob("*.json"))}
    index = find_samples(root, split)
    categories = {s.image_path.stem: s.category for s in index.samples}
    images = {s.image_path.stem: s.image_path for s in index.samples}
    return labels, categories, images


def score_prediction_files(gt: Path, pred: Path, split: str, config: EvalConfig, max_images: int | None = None
                           ) -> tuple[list[ImageResult], list[str]]:
    """A result per label of `gt`'s split (the first `max_images` by name when capped) that has a
    prediction file in `pred`, and the skipped files."""
    if not pred.is_dir():
        raise EvalError(f"{pred}: prediction folder not found")
    labels, categories, images = _label_files(gt, split)
    if max_images is not None:
        labels = dict(list(labels.items())[:max_images])
    if not labels:
        raise EvalError(f"{split_dir(gt, split)}: no label files found")
    predictions = {p.stem: p for p in pred.glob("*.json")}
    skipped = [f"{predictions[stem]}: no label {stem}.json in {gt}"
               for stem in sorted(predictions.keys() - labels.keys())]
    skipped += [f"{path}: no prediction {stem}.json in {pred}"
                for stem, path in labels.items() if stem not in predictions]
    results = []
    for stem, label_path in labels.items():
        if stem not in predictions:
            continue
        try:
            # Normalise with the image's own size when it is there, as detection does.
            size = (PS2_IMAGE_SIZE, PS2_IMAGE_SIZE)
            image = read_image(images[stem]) if stem in images else None
            if image is not None:
                height, width = image.shape[:2]
                size = (width, height)
            truth = read_label(label_path, size)
            junctions, pairs, slot_scores = read_prediction(predictions[stem], size)
        except (LabelError, ImageError) as exc:
            skipped.append(str(exc))
            continue
        results.append(evaluate_image(stem, junctions, pairs, slot_scores, truth, config, categories.get(stem), image))
    return results, skipped
