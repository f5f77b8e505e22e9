"""Frames for the stress runs: a scene to detect on, well-formed image messages, and malformed
ones of every kind the node must refuse (each checked against the shared decoder first).

Message classes are imported where they are built, so that the generators need no ROS install.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from labcl_ros.imaging import ImageDecodeError, decode_compressed, decode_raw, encode_compressed, encode_raw

# A 20000 x 20000 JPEG header over a few hundred bytes: the decoder must refuse it unallocated.
BOMB_SIDE = 20000


def scene_image(size: int, seed: int = 0) -> np.ndarray:
    """A grey ground with white parking lines, so the model has something to look at."""
    rng = np.random.default_rng(seed)
    image = np.full((size, size, 3), 70, np.uint8)
    image += rng.integers(0, 20, image.shape, dtype=np.uint8)
    step = size // 6
    for k in range(1, 6):
        cv2.line(image, (k * step, size // 8), (k * step, size // 3), (235, 235, 235), max(1, size // 100))
        cv2.line(image, (k * step, 2 * size // 3), (k * step, 7 * size // 8), (235, 235, 235), max(1, size // 100))
    cv2.line(image, (step, size // 3), (5 * step, size // 3), (235, 235, 235), max(1, size // 100))
    return image


def image_message(image: np.ndarray, encoding: str = "bgr8", frame_id: str = "camera") -> object:
    from sensor_msgs.msg import Image

    from labcl_ros.ros.messages import byte_array

    step, data = encode_raw(image, encoding)
    message = Image(height=image.shape[0], width=image.shape[1], encoding=encoding, is_bigendian=0, step=step)
    message.header.frame_id = frame_id
    message.data = byte_array(data)
    return message


def compressed_message(data: bytes, fmt: str = "jpeg", frame_id: str = "camera") -> object:
    from sensor_msgs.msg import CompressedImage

    from labcl_ros.ros.messages import byte_array

    message = CompressedImage(format=fmt)
    message.header.frame_id = frame_id
    message.data = byte_array(data)
    return message


def good_message(image: np.ndarray, compressed: bool) -> object:
    return compressed_message(encode_compressed(image, "jpeg")) if compressed else image_message(image)


@dataclass(frozen=True)
class BadCase:
    """One malformed message: which field is wrong, and the message fields."""

    kind: str
    fields: dict

    def message(self) -> object:
        if "format" in self.fields:
            return compressed_message(self.fields["data"], self.fields["format"])
        from sensor_msgs.msg import Image

        from labcl_ros.ros.messages import byte_array

        message = Image(height=self.fields["height"], width=self.fields["width"], encoding=self.fields["encoding"],
                        is_bigendian=self.fields["is_bigendian"], step=self.fields["step"])
        message.header.frame_id = "fuzz"
        message.data = byte_array(self.fields["data"])
        return message

    def refused_locally(self) -> bool:
        """Whether the shared decoder refuses this case (the generator keeps only those)."""
        try:
            if "format" in self.fields:
                decode_compressed(self.fields["data"], self.fields["format"])
            else:
                f = self.fields
                decode_raw(f["encoding"], f["height"], f["width"], f["step"], f["data"], bool(f["is_bigendian"]))
        except ImageDecodeError:
            return True
        return False


UINT32_MAX = 2**32 - 1
RAW_KINDS = ("unknown_encoding", "mismatched_encoding", "zero_width", "zero_height", "width_too_large",
             "height_too_large", "step_too_small", "step_huge", "data_truncated", "data_empty", "8k_header_only")
COMPRESSED_KINDS = ("garbage", "magic_then_garbage", "truncated_header", "format_mismatch", "unsupported_format",
                    "empty", "bomb_header", "compressed_depth")


def _raw_case(kind: str, rng: np.random.Generator) -> BadCase:
    height, width = int(rng.integers(1, 48)), int(rng.integers(1, 48))
    encoding = str(rng.choice(["mono8", "bgr8", "rgb8", "bgra8", "rgba8"]))
    channels = {"mono8": 1, "bgr8": 3, "rgb8": 3, "bgra8": 4, "rgba8": 4}[encoding]
    step = width * channels + int(rng.integers(0, 8))
    data = rng.integers(0, 256, step * height, dtype=np.uint8).tobytes()
    fields = dict(encoding=encoding, height=height, width=width, step=step, data=data,
                  is_bigendian=int(rng.integers(0, 2)))
    if kind == "unknown_encoding":
        fields["encoding"] = str(rng.choice(["", "bgr16", "mono16", "32FC1", "yuv422", "bayer_rggb8", "BGR8",
                                             "jpeg", "rgb8 ", "8UC3", "nv12"]))
    elif kind == "mismatched_encoding":
        # Data sized for mono8 with padding-free rows, labelled as a 3 or 4 channel encoding.
        fields.update(encoding=str(rng.choice(["bgr8", "rgb8", "bgra8", "rgba8"])), step=width,
                      data=bytes(width * height))
    elif kind == "zero_width":
        fields["width"] = 0
    elif kind == "zero_height":
        fields["height"] = 0
    elif kind == "width_too_large":
        fields["width"] = int(rng.integers(step // channels + 1, UINT32_MAX // 4))
    elif kind == "height_too_large":
        fields["height"] = height + int(rng.integers(1, 10_000))
    elif kind == "step_too_small":
        fields["step"] = int(rng.integers(0, width * channels))
    elif kind == "step_huge":
        fields["step"] = int(rng.choice([UINT32_MAX, 2**31, step * 1000]))
    elif kind == "data_truncated":
        fields["data"] = data[: int(rng.integers(0, len(data)))]
    elif kind == "data_empty":
        fields["data"] = b""
    elif kind == "8k_header_only":
        fields.update(encoding="bgr8", height=4320, width=7680, step=7680 * 3, data=data[:4096])
    return BadCase(kind, fields)


def _compressed_case(kind: str, rng: np.random.Generator, samples: dict[str, bytes]) -> BadCase:
    jpeg, png = samples["jpeg"], samples["png"]
    if kind == "garbage":
        data, fmt = rng.integers(0, 256, int(rng.integers(1, 2000)), dtype=np.uint8).tobytes(), "jpeg"
    elif kind == "magic_then_garbage":
        magic = b"\xff\xd8\xff" if rng.random() < 0.5 else b"\x89PNG\r\n\x1a\n"
        data, fmt = magic + rng.integers(0, 256, int(rng.integers(0, 500)), dtype=np.uint8).tobytes(), ""
    elif kind == "truncated_header":
        source = jpeg if rng.random() < 0.5 else png
        data, fmt = source[: int(rng.integers(3, 40))], ""
    elif kind == "format_mismatch":
        data, fmt = (jpeg, "png") if rng.random() < 0.5 else (png, "bgr8; jpeg compressed bgr8")
    elif kind == "unsupported_format":
        data, fmt = jpeg, str(rng.choice(["tiff", "webp", "bmp", "h264"]))
    elif kind == "empty":
        data, fmt = b"", "jpeg"
    elif kind == "bomb_header":
        data, fmt = samples["bomb"], "jpeg"
    else:
        data, fmt = png, "16UC1; compressedDepth png"
    return BadCase(kind, dict(data=data, format=fmt))


def bad_cases(count: int, compressed: bool, seed: int = 0) -> list[BadCase]:
    """`count` malformed messages, every kind in turn, each one refused by the shared decoder."""
    rng = np.random.default_rng(seed)
    kinds = COMPRESSED_KINDS if compressed else RAW_KINDS
    samples = {codec: encode_compressed(scene_image(32, seed), codec) for codec in ("jpeg", "png")}
    bomb = bytearray(samples["jpeg"])
    sof = bomb.find(b"\xff\xc0")
    bomb[sof + 5:sof + 9] = BOMB_SIDE.to_bytes(2, "big") * 2
    samples["bomb"] = bytes(bomb)
    cases: list[BadCase] = []
    level = cv2.utils.logging.getLogLevel()
    # OpenCV would log every refused buffer here; the node under test logs them anyway.
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)
    try:
        while len(cases) < count:
            kind = kinds[len(cases) % len(kinds)]
            case = _compressed_case(kind, rng, samples) if compressed else _raw_case(kind, rng)
            if case.refused_locally():
                cases.append(case)
    finally:
        cv2.utils.logging.setLogLevel(level)
    return cases
