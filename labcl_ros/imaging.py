"""Image buffers as ROS carries them, to and from BGR uint8 numpy images. No ROS imports.

`decode_raw` reads the fields of a `sensor_msgs/Image` (encoding, height, width, step, data,
is_bigendian) and `decode_compressed` those of a `sensor_msgs/CompressedImage`, so the node and
the bag tools share one strict conversion. `data` may be anything with the buffer protocol:
bytes, bytearray, memoryview, array.array('B') (rclpy) or a numpy uint8 array (rosbags).
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

# Channels and the conversion to BGR; None means the buffer already is BGR (a zero-copy view).
_RAW_ENCODINGS: dict[str, tuple[int, int | None]] = {
    "mono8": (1, cv2.COLOR_GRAY2BGR),
    "bgr8": (3, None),
    "rgb8": (3, cv2.COLOR_RGB2BGR),
    "bgra8": (4, cv2.COLOR_BGRA2BGR),
    "rgba8": (4, cv2.COLOR_RGBA2BGR),
}
# The inverse conversions, for encode_raw.
_FROM_BGR: dict[str, int | None] = {
    "mono8": cv2.COLOR_BGR2GRAY,
    "bgr8": None,
    "rgb8": cv2.COLOR_BGR2RGB,
    "bgra8": cv2.COLOR_BGR2BGRA,
    "rgba8": cv2.COLOR_BGR2RGBA,
}
SUPPORTED_ENCODINGS = tuple(_RAW_ENCODINGS)
_MAGIC = {"jpeg": b"\xff\xd8\xff", "png": b"\x89PNG\r\n\x1a\n"}
# Largest compressed frame decoded (8K, about 100 MB as BGR): a few hundred bytes of JPEG or PNG
# can declare a gigapixel image, which the decoder would allocate before finding the data missing.
MAX_COMPRESSED_PIXELS = 8192 * 4096
# JPEG start-of-frame markers (SOF0..SOF15 without DHT, JPG and DAC), which carry the frame size.
_JPEG_SOF = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}


class ImageDecodeError(ValueError):
    """An image message that cannot be turned into a BGR image; the message says why and
    `reason` names the kind of fault in one word, for counting."""

    def __init__(self, message: str, reason: str = "invalid") -> None:
        super().__init__(message)
        self.reason = reason


def _as_bytes_view(data: Any) -> np.ndarray:
    """A flat uint8 view of `data` without copying."""
    try:
        if isinstance(data, np.ndarray):
            return np.ascontiguousarray(data).reshape(-1).view(np.uint8)
        return np.frombuffer(memoryview(data).cast("B"), dtype=np.uint8)
    except (TypeError, ValueError) as exc:
        raise ImageDecodeError(f"image data of type {type(data).__name__} is not a byte buffer",
                               "not_a_buffer") from exc


def decode_raw(encoding: str, height: int, width: int, step: int, data: Any, is_bigendian: bool) -> np.ndarray:
    """An H x W x 3 BGR uint8 image; a read-only view into `data` for bgr8, a new array otherwise.

    Only 8-bit encodings are supported, for which byte order does not matter, so `is_bigendian`
    is accepted either way.
    """
    del is_bigendian  # 8-bit channels have no byte order
    if encoding not in _RAW_ENCODINGS:
        raise ImageDecodeError(
            f"unsupported encoding '{encoding}' (supported: {', '.join(SUPPORTED_ENCODINGS)})",
            "unsupported_encoding",
        )
    channels, conversion = _RAW_ENCODINGS[encoding]
    if height <= 0 or width <= 0:
        raise ImageDecodeError(f"image has zero size ({width} x {height})", "zero_size")
    row_bytes = width * channels
    if step < row_bytes:
        raise ImageDecodeError(f"step {step} is smaller than width * channels = {row_bytes} for {encoding}",
                              "step_too_small")
    buffer = _as_bytes_view(data)
    if buffer.size < step * height:
        raise ImageDecodeError(
            f"data holds {buffer.size} bytes, less than step * height = {step} * {height} = {step * height}",
            "data_too_short",
        )
    # Rows of `step` bytes, of which the first width * channels are pixels (the rest is padding).
    rows = buffer[: step * height].reshape(height, step)[:, :row_bytes]
    pixels = rows.reshape(height, width, channels)
    if conversion is None:
        return pixels
    if channels == 1:
        pixels = pixels[..., 0]
    return cv2.cvtColor(np.ascontiguousarray(pixels), conversion)


def _codec_named(fmt: str) -> str | None:
    """'jpeg', 'png' or None (nothing named) from a CompressedImage format such as
    'bgr8; jpeg compressed bgr8'."""
    text = fmt.lower()
    if "compresseddepth" in text:
        raise ImageDecodeError(f"compressed depth images are not supported (format '{fmt}')",
                              "unsupported_format")
    named = {codec for codec, words in (("jpeg", ("jpeg", "jpg")), ("png", ("png",)))
             if any(word in text for word in words)}
    if len(named) == 1:
        return named.pop()
    if text.strip() and not named:
        raise ImageDecodeError(f"unsupported compressed format '{fmt}' (supported: jpeg, png)",
                              "unsupported_format")
    return None


def decode_compressed(data: Any, format: str) -> np.ndarray:  # noqa: A002 - the message field's name
    """A JPEG or PNG buffer to an H x W x 3 BGR uint8 image."""
    named = _codec_named(format)
    buffer = _as_bytes_view(data)
    actual = next((codec for codec, magic in _MAGIC.items() if buffer[: len(magic)].tobytes() == magic), None)
    if actual is None:
        raise ImageDecodeError(f"compressed data ({buffer.size} bytes) is neither JPEG nor PNG", "undecodable")
    if named is not None and named != actual:
        raise ImageDecodeError(f"format '{format}' names {named} but the data is {actual}", "format_mismatch")
    declared = _declared_size(memoryview(buffer), actual)
    if declared is not None and declared[0] * declared[1] > MAX_COMPRESSED_PIXELS:
        raise ImageDecodeError(
            f"{actual} header declares {declared[0]} x {declared[1]} pixels, more than the "
            f"{MAX_COMPRESSED_PIXELS} decoded at most",
            "too_large",
        )
    image = cv2.imdecode(buffer, cv2.IMREAD_COLOR)
    if image is None or image.size == 0:
        raise ImageDecodeError(f"undecodable {actual} data ({buffer.size} bytes)", "undecodable")
    return image


def _declared_size(data: memoryview, codec: str) -> tuple[int, int] | None:
    """(width, height) from a PNG's IHDR or a JPEG's start-of-frame segment; None when not found
    (the decoder then refuses the data itself)."""
    if codec == "png":
        if len(data) < 24 or data[12:16] != b"IHDR":
            return None
        return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
    at = 2  # after SOI; segments are FF, marker, 2-byte length (which counts itself)
    while at + 4 <= len(data) and data[at] == 0xFF:
        marker = data[at + 1]
        if marker == 0xFF:  # fill byte
            at += 1
            continue
        if marker in _JPEG_SOF:
            if at + 9 > len(data):
                return None
            return int.from_bytes(data[at + 7:at + 9], "big"), int.from_bytes(data[at + 5:at + 7], "big")
        if marker == 0xDA:  # start of scan without a frame header
            return None
        at += 2 + int.from_bytes(data[at + 2:at + 4], "big")
    return None


def encode_raw(image_bgr: np.ndarray, encoding: str, padding: int = 0) -> tuple[int, bytes]:
    """(step, data) of a BGR image in `encoding`; `padding` extra bytes end every row."""
    if encoding not in _FROM_BGR:
        raise ValueError(f"unsupported encoding '{encoding}' (supported: {', '.join(SUPPORTED_ENCODINGS)})")
    conversion = _FROM_BGR[encoding]
    pixels = image_bgr if conversion is None else cv2.cvtColor(image_bgr, conversion)
    height = pixels.shape[0]
    rows = np.ascontiguousarray(pixels).reshape(height, -1)
    if padding:
        rows = np.concatenate([rows, np.zeros((height, padding), dtype=np.uint8)], axis=1)
    return rows.shape[1], rows.tobytes()


def encode_compressed(image_bgr: np.ndarray, format: str, quality: int = 90) -> bytes:  # noqa: A002
    """JPEG ('jpeg' or 'jpg') or PNG bytes of a BGR image."""
    codec = format.lower()
    if codec in ("jpeg", "jpg"):
        ok, encoded = cv2.imencode(".jpg", image_bgr, [cv2.IMWRITE_JPEG_QUALITY, quality])
    elif codec == "png":
        ok, encoded = cv2.imencode(".png", image_bgr)
    else:
        raise ValueError(f"unsupported compressed format '{format}' (supported: jpeg, png)")
    if not ok:
        raise ValueError(f"OpenCV could not encode a {image_bgr.shape} image as {codec}")
    return encoded.tobytes()
