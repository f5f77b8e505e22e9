"""The one `Detector` that the node, bag replay, evaluation and benchmarks share.

BGR image in, junctions and slots out: resize to the network input, forward pass, vectorised
decoding, DMPR-PS slot rules. Results stay in normalised coordinates with helpers for pixels;
`labcl_ros.vehicle_frame.VehicleFrame` converts a result to the vehicle frame once, for every
adapter alike.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path

import cv2
import numpy as np
import torch

from labcl_ros.backends import Backend, make_backend
from labcl_ros.config import DetectorConfig
from labcl_ros.decoding import decode_junctions
from labcl_ros.geometry import direction_to_pixels, to_pixels
from labcl_ros.model.checkpoint import load_checkpoint
from labcl_ros.model.network import InferenceNet
from labcl_ros.slots import infer_slots
from labcl_ros.structures import Junctions, Slots

LOG = logging.getLogger(__name__)
DEFAULT_MODEL_NAME = "labcl_light_mixed.pt"


def default_model_path() -> Path:
    """The model shipped as package data (found after pip install and after colcon build)."""
    return Path(str(resources.files("labcl_ros") / "models" / DEFAULT_MODEL_NAME))


class DeviceError(RuntimeError):
    """The requested device is not available and falling back was not allowed."""


def resolve_device(requested: str, require: bool = False) -> torch.device:
    """'auto' takes CUDA when present; 'cuda' without CUDA falls back to the CPU with a warning,
    or raises DeviceError when `require` is set."""
    if requested not in ("auto", "cpu", "cuda") and not requested.startswith("cuda:"):
        raise ValueError(f"device must be 'auto', 'cpu' or 'cuda[:N]', got '{requested}'")
    if requested == "cpu":
        return torch.device("cpu")
    if torch.cuda.is_available():
        return torch.device("cuda" if requested == "auto" else requested)
    if requested == "auto":
        return torch.device("cpu")
    if require:
        raise DeviceError(f"device '{requested}' was required but CUDA is not available")
    LOG.warning("device '%s' requested but CUDA is not available; running on the CPU", requested)
    return torch.device("cpu")


@dataclass
class Detection:
    junctions: Junctions  # normalised coordinates of the input image
    slots: Slots
    image_size: tuple[int, int]  # (width, height) of the input image
    timings: dict[str, float] = field(default_factory=dict)  # seconds per stage

    def junction_pixels(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """u, v and direction (atan2(dv, du)) in pixels of the input image."""
        u, v = to_pixels(self.junctions.x, self.junctions.y, self.image_size)
        return u, v, direction_to_pixels(self.junctions.direction, self.image_size)

    def slot_polygons_pixels(self) -> np.ndarray:
        """(M, 4, 2) slot corners in pixels: entrance a, b, then the far ends of b and a."""
        width, height = self.image_size
        return self.slots.polygon * np.array([width, height], dtype=np.float64)


def image_slots(junctions: Junctions, image_size: tuple[int, int], config: DetectorConfig) -> Slots:
    """Slot inference for one image: the slot depths in metres become normalised units."""
    metres_per_unit = config.geometry.metres_per_pixel * (image_size[0] + image_size[1]) / 2.0
    return infer_slots(junctions, config.slots, metres_per_unit)


def above_threshold(detection: Detection, threshold: float, config: DetectorConfig) -> Detection:
    """Exactly what `detect` returns with `decode.score_threshold = threshold` (at or above the one
    the detection was decoded with): the score test and DMPR-PS's NMS commute, and the slots are
    inferred again, since a junction below the threshold may block a slot between two above it."""
    keep = np.nonzero(detection.junctions.score >= threshold)[0]
    junctions = detection.junctions.select(keep)
    return Detection(junctions, image_slots(junctions, detection.image_size, config), detection.image_size,
                     dict(detection.timings))


class Detector:
    """Loads a checkpoint once and detects on BGR uint8 images of any size.

    `backend` runs the forward pass: 'auto' (default: ONNX Runtime on the CPU when installed,
    torch otherwise), 'torch' or 'onnx', see labcl_ros.backends. `cache_export` False makes the ONNX
    export afresh and keeps it in memory only (for a throwaway checkpoint)."""

    def __init__(self, model_path: str | Path | None = None, config: DetectorConfig | None = None,
                 device: str = "auto", require_device: bool = False, backend: str = "auto",
                 cache_export: bool = True) -> None:
        self.model_path = Path(model_path) if model_path else default_model_path()
        checkpoint = load_checkpoint(self.model_path)
        self.metadata = checkpoint.metadata
        self.model_config = checkpoint.model.config
        self.device = resolve_device(device, require_device)
        # The backend keeps what it runs (a fused copy, or an ONNX session); the network itself is
        # not kept, so the weights are held once.
        network = InferenceNet(checkpoint.model).eval().to(self.device)
        self.backend: Backend = make_backend(backend, network, self.input_size, self.device,
                                             checkpoint=self.model_path if cache_export else None)
        self._config = config or DetectorConfig()
        self._config.validate()

    @property
    def config(self) -> DetectorConfig:
        return self._config

    @config.setter
    def config(self, config: DetectorConfig) -> None:
        """Validated first; a single reference swap, so a running detect sees old or new, never half."""
        config.validate()
        self._config = replace(config)

    @property
    def input_size(self) -> int:
        return self.model_config.input_size

    @property
    def model_name(self) -> str:
        return self.model_path.name

    def preprocess(self, images: Sequence[np.ndarray]) -> torch.Tensor:
        """BGR uint8 images to an RGB uint8 NCHW batch at the network's input size."""
        size = self.input_size
        batch = np.empty((len(images), size, size, 3), dtype=np.uint8)
        for k, image in enumerate(images):
            _check_image(image)
            if image.ndim == 2:
                image = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
            resized = cv2.resize(image, (size, size), interpolation=cv2.INTER_AREA)
            batch[k] = cv2.cvtColor(resized, cv2.COLOR_BGR2RGB)  # 20x faster than a [..., ::-1] copy
        return torch.from_numpy(batch).permute(0, 3, 1, 2)

    def forward(self, batch: torch.Tensor) -> np.ndarray:
        """Packed float32 (B, 6, G, G) prediction map of a preprocessed batch."""
        return self.backend(batch)

    def detect(self, image: np.ndarray, config: DetectorConfig | None = None) -> Detection:
        return self.detect_batch([image], config)[0]

    def detect_batch(self, images: Sequence[np.ndarray], config: DetectorConfig | None = None) -> list[Detection]:
        """`config` overrides the detector's own for this call (the tracker decodes down to its
        candidate threshold); one config serves the whole batch, even if the detector's is
        swapped meanwhile."""
        if len(images) == 0:
            return []
        config = config or self._config
        t0 = time.perf_counter()
        batch = self.preprocess(images)
        t1 = time.perf_counter()
        predictions = self.forward(batch)
        t2 = time.perf_counter()
        share = 1.0 / len(images)
        detections = []
        for image, prediction in zip(images, predictions):
            height, width = image.shape[:2]
            t3 = time.perf_counter()
            junctions = decode_junctions(prediction, config.decode)
            t4 = time.perf_counter()
            slots = image_slots(junctions, (width, height), config)
            t5 = time.perf_counter()
            timings = {"preprocess": (t1 - t0) * share, "forward": (t2 - t1) * share,
                       "decode": t4 - t3, "slots": t5 - t4}
            detections.append(Detection(junctions, slots, (width, height), timings))
        return detections


def _check_image(image: np.ndarray) -> None:
    if not isinstance(image, np.ndarray) or image.dtype != np.uint8:
        raise ValueError("image must be a uint8 numpy array")
    if image.ndim not in (2, 3) or (image.ndim == 3 and image.shape[2] != 3):
        raise ValueError(f"image must be H x W (mono) or H x W x 3 (BGR), got shape {image.shape}")
    if image.shape[0] == 0 or image.shape[1] == 0:
        raise ValueError(f"image has zero size {image.shape}")
