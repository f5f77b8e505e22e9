"""Fuzzing the image conversion the node and the bag tools share: whatever the fields of a
sensor_msgs/Image or CompressedImage hold, decoding returns an H x W x 3 BGR image or raises
ImageDecodeError, never anything else, and never allocates more than the frame it describes."""

from __future__ import annotations

import struct
import tracemalloc
import zlib
from array import array

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from labcl_ros.imaging import (
    SUPPORTED_ENCODINGS,
    ImageDecodeError,
    decode_compressed,
    decode_raw,
    encode_compressed,
    encode_raw,
)

CHANNELS = {"mono8": 1, "bgr8": 3, "rgb8": 3, "bgra8": 4, "rgba8": 4}
UINT32_MAX = 2**32 - 1
FUZZ = settings(max_examples=250, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _raw_consistent(encoding: str, height: int, width: int, step: int, size: int) -> bool:
    """What a correct decoder accepts: a supported encoding and enough bytes for every row."""
    return (encoding in CHANNELS and height > 0 and width > 0 and step >= width * CHANNELS[encoding]
            and size >= step * height)


def _check_raw(encoding: str, height: int, width: int, step: int, data: object, big_endian: bool = False) -> None:
    size = len(data) if isinstance(data, (bytes, bytearray, array)) else np.asarray(data).nbytes
    try:
        image = decode_raw(encoding, height, width, step, data, big_endian)
    except ImageDecodeError:
        assert not _raw_consistent(encoding, height, width, step, size)
        return
    assert _raw_consistent(encoding, height, width, step, size)
    assert image.shape == (height, width, 3) and image.dtype == np.uint8


@st.composite
def raw_frames(draw: st.DrawFn) -> tuple[str, int, int, int, bytes]:
    encoding = draw(st.sampled_from(SUPPORTED_ENCODINGS))
    height, width = draw(st.integers(1, 24)), draw(st.integers(1, 24))
    padding = draw(st.integers(0, 7))
    pixels = draw(st.binary(min_size=height * width * 3, max_size=height * width * 3))
    image = np.frombuffer(pixels, np.uint8).reshape(height, width, 3)
    step, data = encode_raw(image, encoding, padding)
    return encoding, height, width, step, data


_bad_encodings = st.sampled_from(["", "8UC3", "bgr16", "rgb16", "mono16", "32FC1", "yuv422", "bayer_rggb8",
                                  "BGR8", "bgr8 ", "jpeg", "\x00", "bgr8\x00"]) | st.text(max_size=12)
_any_uint32 = st.integers(0, 10) | st.integers(0, 100_000) | st.sampled_from([UINT32_MAX, 2**31, 2**31 - 1, 2**16])


@FUZZ
@given(frame=raw_frames(), field=st.sampled_from(["encoding", "height", "width", "step", "data", "endianness"]),
       data=st.data())
def test_raw_one_field_wrong_at_a_time(frame: tuple, field: str, data: st.DataObject) -> None:
    encoding, height, width, step, payload = frame
    big_endian = False
    if field == "encoding":
        encoding = data.draw(_bad_encodings | st.sampled_from(SUPPORTED_ENCODINGS))  # unknown or mismatched
    elif field == "height":
        height = data.draw(_any_uint32)
    elif field == "width":
        width = data.draw(_any_uint32)
    elif field == "step":
        step = data.draw(_any_uint32 | st.integers(0, step))
    elif field == "data":
        cut = data.draw(st.integers(0, len(payload)))
        payload = payload[:cut] if data.draw(st.booleans()) else payload + bytes(data.draw(st.integers(0, 64)))
    else:
        big_endian = data.draw(st.booleans())
    _check_raw(encoding, height, width, step, payload, big_endian)


@FUZZ
@given(encoding=_bad_encodings | st.sampled_from(SUPPORTED_ENCODINGS), height=_any_uint32, width=_any_uint32,
       step=_any_uint32, payload=st.binary(max_size=2048))
def test_raw_all_fields_random(encoding: str, height: int, width: int, step: int, payload: bytes) -> None:
    _check_raw(encoding, height, width, step, payload)


@pytest.mark.parametrize("data", [b"", bytearray(), array("B"), np.zeros(0, np.uint8), memoryview(b"")])
def test_empty_data_of_every_buffer_type(data: object) -> None:
    with pytest.raises(ImageDecodeError, match="less than step"):
        decode_raw("bgr8", 2, 2, 6, data, False)


@pytest.mark.parametrize("data", [None, 12, "text", [1, 2, 3], {"data": b"x"}, 3.5])
def test_data_that_is_not_a_buffer(data: object) -> None:
    with pytest.raises(ImageDecodeError):
        decode_raw("mono8", 1, 1, 1, data, False)


def test_huge_declared_frames_allocate_nothing() -> None:
    """uint32-max sizes over a few bytes of data: refused before any buffer of that size exists."""
    tracemalloc.start()
    try:
        for height, width, step in [(UINT32_MAX, UINT32_MAX, UINT32_MAX), (4320, 7680, 7680 * 3),
                                    (1, UINT32_MAX, UINT32_MAX), (UINT32_MAX, 1, 3)]:
            with pytest.raises(ImageDecodeError):
                decode_raw("bgr8", height, width, step, bytes(1024), False)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 1_000_000


@pytest.mark.parametrize("encoding", SUPPORTED_ENCODINGS)
def test_8k_frames_decode_within_their_own_size(encoding: str) -> None:
    height, width = 4320, 7680
    image = np.zeros((height, width, 3), np.uint8)
    image[::97, ::89] = (10, 200, 30)
    step, data = encode_raw(image, encoding, padding=4)
    del image
    tracemalloc.start()
    try:
        decoded = decode_raw(encoding, height, width, step, data, False)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert decoded.shape == (height, width, 3)
    assert decoded[97 * 3, 89 * 5].tolist() == [10, 200, 30] or encoding == "mono8"
    # At most the BGR output (and one contiguous copy of the input for the colour conversion).
    assert peak <= height * width * 3 + len(data) + 1_000_000


def _tiny_image(seed: int, height: int = 12, width: int = 16) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (height, width, 3), dtype=np.uint8)


def _check_compressed(data: bytes, fmt: str) -> None:
    try:
        image = decode_compressed(data, fmt)
    except ImageDecodeError:
        return
    assert image.ndim == 3 and image.shape[2] == 3 and image.dtype == np.uint8 and image.size > 0


_formats = st.sampled_from(["jpeg", "png", "", "bgr8; jpeg compressed bgr8", "rgb8; png compressed rgb8", "jpg",
                            "compressedDepth png", "tiff", "webp", "PNG", "JPEG"]) | st.text(max_size=16)


@FUZZ
@given(payload=st.binary(max_size=512), fmt=_formats)
def test_garbage_compressed_bytes(payload: bytes, fmt: str) -> None:
    _check_compressed(payload, fmt)


@FUZZ
@given(magic=st.sampled_from([b"\xff\xd8\xff", b"\x89PNG\r\n\x1a\n"]), payload=st.binary(max_size=512), fmt=_formats)
def test_garbage_behind_a_valid_magic_number(magic: bytes, payload: bytes, fmt: str) -> None:
    _check_compressed(magic + payload, fmt)


@st.composite
def damaged_compressed(draw: st.DrawFn) -> tuple[bytes, str]:
    codec = draw(st.sampled_from(["jpeg", "png"]))
    data = bytearray(encode_compressed(_tiny_image(draw(st.integers(0, 5))), codec))
    damage = draw(st.sampled_from(["truncate", "flip", "splice"]))
    if damage == "truncate":
        data = data[: draw(st.integers(0, len(data)))]
    elif damage == "flip":
        for _ in range(draw(st.integers(1, 8))):
            data[draw(st.integers(0, len(data) - 1))] ^= draw(st.integers(1, 255))
    else:
        at = draw(st.integers(0, len(data)))
        data[at:at] = draw(st.binary(min_size=1, max_size=64))
    return bytes(data), codec


@FUZZ
@given(frame=damaged_compressed())
def test_truncated_flipped_and_spliced_jpeg_and_png(frame: tuple[bytes, str]) -> None:
    _check_compressed(*frame)


@pytest.mark.parametrize("fmt, codec", [("png", "jpeg"), ("jpeg", "png"), ("rgb8; png compressed rgb8", "jpeg")])
def test_format_that_names_another_codec(fmt: str, codec: str) -> None:
    with pytest.raises(ImageDecodeError, match="names"):
        decode_compressed(encode_compressed(_tiny_image(1), codec), fmt)


def _jpeg_declaring(width: int, height: int) -> bytes:
    data = bytearray(encode_compressed(_tiny_image(2), "jpeg"))
    sof = data.find(b"\xff\xc0")
    assert sof > 0
    struct.pack_into(">HH", data, sof + 5, height, width)
    return bytes(data)


def _png_declaring(width: int, height: int) -> bytes:
    data = bytearray(encode_compressed(_tiny_image(3), "png"))
    assert data[12:16] == b"IHDR"
    struct.pack_into(">II", data, 16, width, height)
    struct.pack_into(">I", data, 29, zlib.crc32(bytes(data[12:29])))  # a valid chunk checksum
    return bytes(data)


@pytest.mark.parametrize("bomb", [_jpeg_declaring(20000, 20000), _jpeg_declaring(65535, 65535),
                                  _png_declaring(30000, 30000), _png_declaring(2**31 - 1, 2**31 - 1)],
                         ids=["jpeg_20k", "jpeg_64k", "png_30k", "png_2g"])
def test_decompression_bombs_are_refused_without_allocating(bomb: bytes) -> None:
    """A few hundred bytes whose header declares a gigapixel frame."""
    tracemalloc.start()
    try:
        with pytest.raises(ImageDecodeError):
            decode_compressed(bomb, "")
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 10_000_000, f"decoding {len(bomb)} bytes allocated {peak / 1e6:.0f} MB"


@pytest.mark.parametrize("codec", ["jpeg", "png"])
def test_an_honest_8k_compressed_frame_still_decodes(codec: str) -> None:
    image = np.zeros((4320, 7680, 3), np.uint8)
    cv2.putText(image, "8K", (1000, 2000), cv2.FONT_HERSHEY_SIMPLEX, 40, (255, 255, 255), 60)
    decoded = decode_compressed(encode_compressed(image, codec), codec)
    assert decoded.shape == (4320, 7680, 3)


@FUZZ
@given(frame=raw_frames())
def test_valid_frames_round_trip(frame: tuple) -> None:
    # The fuzzers above must not pass by refusing everything.
    encoding, height, width, step, data = frame
    assume(encoding in ("bgr8", "rgb8", "bgra8", "rgba8"))
    decoded = decode_raw(encoding, height, width, step, array("B", data), False)
    again = decode_raw(encoding, height, width, *encode_raw(decoded, encoding), False)
    assert np.array_equal(decoded, again)
