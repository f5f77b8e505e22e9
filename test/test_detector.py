"""The shared Detector on a tiny random checkpoint: any image size, mono, batches, bad input, devices;
results in the vehicle frame."""

from __future__ import annotations

import dataclasses
import logging

import numpy as np
import pytest
import torch

from labcl_ros.config import ConfigError, DecodeConfig, DetectorConfig
from labcl_ros.detector import (
    Detector,
    DeviceError,
    above_threshold,
    default_model_path,
    resolve_device,
)
from labcl_ros.model.checkpoint import CheckpointError
from labcl_ros.slots import slot_depths
from labcl_ros.vehicle_frame import VehicleFrame

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def detector(tiny_checkpoint) -> Detector:
    # Threshold 0 keeps every cell, so the random network always yields junctions to compare.
    config = DetectorConfig(decode=DecodeConfig(score_threshold=0.0))
    return Detector(tiny_checkpoint, config, device="cpu")


def image(height: int, width: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (height, width, 3), dtype=np.uint8)


def test_loads_checkpoint_metadata(detector, tiny_checkpoint) -> None:
    assert detector.input_size == 128
    assert detector.model_name == "tiny.pt"
    assert detector.metadata["note"] == "random weights for tests"
    assert detector.device == torch.device("cpu")


@pytest.mark.parametrize(("height", "width"), [(128, 128), (600, 600), (480, 640), (37, 251)])
def test_any_image_size(detector, height: int, width: int) -> None:
    detection = detector.detect(image(height, width))
    assert detection.image_size == (width, height)
    assert len(detection.junctions) > 0
    j = detection.junctions
    assert np.all((j.x >= 0.05) & (j.x <= 0.95) & (j.y >= 0.05) & (j.y <= 0.95))
    u, v, _ = detection.junction_pixels()
    np.testing.assert_allclose(u, j.x * width)
    np.testing.assert_allclose(v, j.y * height)
    assert set(detection.timings) == {"preprocess", "forward", "decode", "slots"}
    assert detection.slot_polygons_pixels().shape == (len(detection.slots), 4, 2)
    vehicle = VehicleFrame.from_detection(detection, detector.config)
    assert vehicle.xy.shape == (len(j), 2) and vehicle.yaw.shape == (len(j),)


def test_network_input_is_the_resized_image(detector) -> None:
    """A BGR image is fed as RGB at the network size, so a pre-resized image gives the same result."""
    small = image(128, 128, seed=1)
    big = np.repeat(np.repeat(small, 2, axis=0), 2, axis=1)  # area-resizes back to `small` exactly
    a, b = detector.detect(big), detector.detect(small)
    np.testing.assert_allclose(a.junctions.x, b.junctions.x, atol=1e-6)
    np.testing.assert_allclose(a.junctions.score, b.junctions.score, atol=1e-6)
    batch = detector.preprocess([small])
    assert batch.shape == (1, 3, 128, 128) and batch.dtype == torch.uint8
    assert torch.equal(batch[0, 0], torch.from_numpy(small[..., 2]))  # channel 0 is red


def test_mono_input_equals_grey_bgr(detector) -> None:
    grey = image(90, 120)[..., 0].copy()
    mono = detector.detect(grey)
    bgr = detector.detect(np.repeat(grey[..., None], 3, axis=2))
    np.testing.assert_allclose(mono.junctions.x, bgr.junctions.x)
    np.testing.assert_allclose(mono.junctions.score, bgr.junctions.score)


def test_non_contiguous_views(detector) -> None:
    rgb = image(96, 120, seed=6)
    for view in (rgb[..., ::-1], rgb[::-1], rgb[:, ::2], rgb[..., 1]):
        expected = detector.detect(np.ascontiguousarray(view))
        np.testing.assert_allclose(detector.detect(view).junctions.score, expected.junctions.score)


def test_batch_equals_single_results(detector) -> None:
    images = [image(128, 128, 2), image(300, 200, 3), image(64, 96, 4)]
    batch = detector.detect_batch(images)
    assert len(batch) == 3 and detector.detect_batch([]) == []
    for one, picture in zip(batch, images):
        single = detector.detect(picture)
        assert one.image_size == single.image_size
        np.testing.assert_allclose(one.junctions.x, single.junctions.x, atol=1e-6)
        np.testing.assert_allclose(one.junctions.score, single.junctions.score, atol=1e-6)
        np.testing.assert_array_equal(one.slots.pairs, single.slots.pairs)
    # Different images give different results: the batch is not one image repeated.
    assert not np.array_equal(batch[0].junctions.score, batch[2].junctions.score)


@pytest.mark.parametrize(("bad", "message"), [
    (np.zeros((32, 32, 3), np.float32), "uint8"),
    ([[0, 1], [2, 3]], "uint8"),
    (np.zeros((32, 32, 4), np.uint8), "shape"),
    (np.zeros((2, 32, 32, 3), np.uint8), "shape"),
    (np.zeros((0, 32, 3), np.uint8), "zero size"),
])
def test_bad_input_raises_value_error(detector, bad, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        detector.detect(bad)
    with pytest.raises(ValueError, match=message):
        detector.detect_batch([image(32, 32), bad])


def test_config_swap_is_validated(detector) -> None:
    original = detector.config
    with pytest.raises(ConfigError, match="score_threshold"):
        detector.config = DetectorConfig(decode=DecodeConfig(score_threshold=2.0))
    assert detector.config is original
    strict = dataclasses.replace(original, decode=DecodeConfig(score_threshold=1.0))
    detector.config = strict
    try:
        assert len(detector.detect(image(128, 128)).junctions) == 0
    finally:
        detector.config = original


def test_cuda_falls_back_to_cpu_with_a_warning(tiny_checkpoint, monkeypatch, caplog) -> None:
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    with caplog.at_level(logging.WARNING, logger="labcl_ros.detector"):
        fallback = Detector(tiny_checkpoint, device="cuda")
    assert fallback.device == torch.device("cpu")
    assert any("CUDA is not available" in r.getMessage() for r in caplog.records)
    assert len(fallback.detect(image(64, 64)).junctions) >= 0
    with pytest.raises(DeviceError, match="'cuda' was required"):
        Detector(tiny_checkpoint, device="cuda", require_device=True)
    with pytest.raises(DeviceError):
        resolve_device("cuda:1", require=True)
    assert resolve_device("auto") == torch.device("cpu")


def test_device_names_are_checked() -> None:
    assert resolve_device("cpu", require=True) == torch.device("cpu")
    with pytest.raises(ValueError, match="device must be"):
        resolve_device("gpu")


def test_missing_model_names_the_file(tmp_path) -> None:
    with pytest.raises(CheckpointError, match=r"absent\.pt: checkpoint file not found"):
        Detector(tmp_path / "absent.pt")
    assert default_model_path().name == "labcl_light_mixed.pt"
    assert default_model_path().parent.name == "models"


def test_above_threshold_equals_detecting_at_that_threshold(tiny_checkpoint) -> None:
    """Thresholding a low-threshold detection gives exactly the detection at the higher threshold,
    slots included (they are inferred again, so low junctions cannot block them)."""
    rng = np.random.default_rng(5)
    image = rng.integers(0, 255, (300, 300, 3), dtype=np.uint8)
    low_config = DetectorConfig(decode=DecodeConfig(score_threshold=0.0))
    low = Detector(tiny_checkpoint, low_config, device="cpu").detect(image)
    counts = []
    for threshold in (0.3, 0.5, 0.6):
        config = DetectorConfig(decode=DecodeConfig(score_threshold=threshold))
        direct = Detector(tiny_checkpoint, config, device="cpu").detect(image)
        derived = above_threshold(low, threshold, config)
        np.testing.assert_array_equal(derived.junctions.xy, direct.junctions.xy)
        np.testing.assert_array_equal(derived.slots.pairs, direct.slots.pairs)
        np.testing.assert_allclose(derived.slots.polygon, direct.slots.polygon)
        counts.append((len(direct.junctions), len(direct.slots)))
    assert any(slots for _, slots in counts), f"no slots to compare: {counts}"


@pytest.mark.parametrize(("height", "width"), [(600, 600), (480, 640)])
def test_vehicle_slots_are_the_slot_polygons_in_metres(detector, height: int, width: int) -> None:
    detection = detector.detect(image(height, width, seed=6))
    slots = detection.slots
    assert len(slots) > 0, "the test image must produce slots"
    vehicle = VehicleFrame.from_detection(detection, detector.config)
    geometry, corners = vehicle.slots, vehicle.corners
    x, y = vehicle.xy.T
    assert len(geometry) == len(slots)
    # The entrance ends are the slot's junctions, and the polygon's first two corners.
    np.testing.assert_allclose(geometry.a, np.stack([x[slots.a], y[slots.a]], axis=1), atol=1e-12)
    np.testing.assert_allclose(geometry.b, np.stack([x[slots.b], y[slots.b]], axis=1), atol=1e-12)
    np.testing.assert_allclose(geometry.a, corners[:, 0], atol=1e-12)
    np.testing.assert_allclose(geometry.depth, slot_depths(slots.kind, detector.config.slots))
    # The heading points from the entrance into the slot, between the polygon's two separators.
    heading = np.stack([np.cos(geometry.yaw), np.sin(geometry.yaw)], axis=1)
    for start, end in ((0, 3), (1, 2)):
        separator = corners[:, end] - corners[:, start]
        assert np.all(np.sum(separator * heading, axis=1) > 0)
    middle = (geometry.a + geometry.b) / 2
    np.testing.assert_allclose(geometry.centre, middle + heading * geometry.depth[:, None] / 2, atol=1e-12)
