"""labcl_ros.imaging: ROS image buffers to BGR and back."""

import array

import cv2
import numpy as np
import pytest

from labcl_ros.imaging import (
    SUPPORTED_ENCODINGS,
    ImageDecodeError,
    decode_compressed,
    decode_raw,
    encode_compressed,
    encode_raw,
)


def _image(height: int = 7, width: int = 5) -> np.ndarray:
    rng = np.random.default_rng(0)
    return rng.integers(0, 256, (height, width, 3), dtype=np.uint8)


def _expected(image: np.ndarray, encoding: str) -> np.ndarray:
    # mono8 loses colour: the round trip gives the grey value in all three channels.
    if encoding == "mono8":
        return cv2.cvtColor(cv2.cvtColor(image, cv2.COLOR_BGR2GRAY), cv2.COLOR_GRAY2BGR)
    return image


@pytest.mark.parametrize("encoding", SUPPORTED_ENCODINGS)
@pytest.mark.parametrize("padding", [0, 3])
@pytest.mark.parametrize("is_bigendian", [False, True])
def test_raw_round_trip(encoding: str, padding: int, is_bigendian: bool) -> None:
    image = _image()
    step, data = encode_raw(image, encoding, padding)
    channels = {"mono8": 1, "bgra8": 4, "rgba8": 4}.get(encoding, 3)
    assert step == 5 * channels + padding and len(data) == step * 7
    decoded = decode_raw(encoding, 7, 5, step, data, is_bigendian)
    assert decoded.shape == (7, 5, 3) and decoded.dtype == np.uint8
    np.testing.assert_array_equal(decoded, _expected(image, encoding))


def test_rgb_channels_are_swapped() -> None:
    rgb = bytes([255, 0, 0, 0, 255, 0])  # a red pixel then a green one
    decoded = decode_raw("rgb8", 1, 2, 6, rgb, False)
    assert decoded[0, 0].tolist() == [0, 0, 255] and decoded[0, 1].tolist() == [0, 255, 0]


@pytest.mark.parametrize("kind", ["bytes", "bytearray", "memoryview", "array", "numpy"])
def test_every_buffer_type(kind: str) -> None:
    image = _image()
    step, data = encode_raw(image, "bgr8", padding=2)
    buffer = {
        "bytes": data,
        "bytearray": bytearray(data),
        "memoryview": memoryview(data),
        "array": array.array("B", data),
        "numpy": np.frombuffer(data, np.uint8).copy(),
    }[kind]
    np.testing.assert_array_equal(decode_raw("bgr8", 7, 5, step, buffer, False), image)


def test_bgr8_is_a_view_without_copy() -> None:
    image = _image()
    step, data = encode_raw(image, "bgr8", padding=4)
    buffer = np.frombuffer(data, np.uint8).copy()
    decoded = decode_raw("bgr8", 7, 5, step, buffer, False)
    assert np.shares_memory(decoded, buffer)


def test_longer_data_than_needed_is_accepted() -> None:
    image = _image()
    step, data = encode_raw(image, "bgr8")
    np.testing.assert_array_equal(decode_raw("bgr8", 7, 5, step, data + b"\0" * 10, False), image)


@pytest.mark.parametrize(
    ("args", "message", "reason"),
    [
        (("yuv422", 7, 5, 10, b"\0" * 70), "unsupported encoding 'yuv422'", "unsupported_encoding"),
        (("16UC1", 7, 5, 10, b"\0" * 70), "unsupported encoding", "unsupported_encoding"),
        (("bgr8", 7, 5, 14, b"\0" * 98), "step 14 is smaller than width \\* channels = 15", "step_too_small"),
        (("bgr8", 7, 5, 15, b"\0" * 104), "less than step \\* height", "data_too_short"),
        (("bgr8", 0, 5, 15, b""), "zero size", "zero_size"),
        (("mono8", 7, 0, 0, b""), "zero size", "zero_size"),
        (("bgr8", 7, 5, 15, "not bytes"), "not a byte buffer", "not_a_buffer"),
    ],
)
def test_raw_rejects_with_reason(args: tuple, message: str, reason: str) -> None:
    with pytest.raises(ImageDecodeError, match=message) as error:
        decode_raw(*args, False)
    assert error.value.reason == reason


@pytest.mark.parametrize("fmt", ["jpeg", "png"])
def test_compressed_round_trip(fmt: str) -> None:
    image = np.zeros((40, 60, 3), np.uint8)
    image[10:30, 20:40] = (20, 120, 240)
    data = encode_compressed(image, fmt)
    for declared in (fmt, f"bgr8; {fmt} compressed bgr8", ""):
        decoded = decode_compressed(array.array("B", data), declared)
        assert decoded.shape == image.shape
        error = np.abs(decoded.astype(int) - image)
        # PNG is lossless; JPEG blurs colour edges (chroma subsampling) but keeps the picture.
        assert error.max() == 0 if fmt == "png" else error.mean() < 4


@pytest.mark.parametrize(
    ("data", "fmt", "message", "reason"),
    [
        (b"definitely not an image", "jpeg", "neither JPEG nor PNG", "undecodable"),
        (b"", "png", "neither JPEG nor PNG", "undecodable"),
        (b"\xff\xd8\xff" + b"\0" * 50, "jpeg", "undecodable jpeg", "undecodable"),
        (None, "tiff", "unsupported compressed format 'tiff'", "unsupported_format"),
        (None, "16UC1; compressedDepth png", "compressed depth", "unsupported_format"),
        (None, "png", "names png but the data is jpeg", "format_mismatch"),
    ],
)
def test_compressed_rejects_with_reason(data: bytes | None, fmt: str, message: str, reason: str) -> None:
    if data is None:
        data = encode_compressed(np.zeros((8, 8, 3), np.uint8), "jpeg")
    with pytest.raises(ImageDecodeError, match=message) as error:
        decode_compressed(data, fmt)
    assert error.value.reason == reason


def test_encoders_refuse_unknown_formats() -> None:
    with pytest.raises(ValueError, match="unsupported encoding"):
        encode_raw(_image(), "yuv422")
    with pytest.raises(ValueError, match="unsupported compressed format"):
        encode_compressed(_image(), "webp")
