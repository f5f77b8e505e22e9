"""A folder of images (with their DMPR labels, when present) into a bag, for users and tests.

Images (jpg, jpeg, png, bmp) are taken in file-name order, one every 1 / rate seconds, on `/image`
(sensor_msgs/Image, bgr8) or with `compressed` on `/image/compressed` (sensor_msgs/CompressedImage;
JPEG and PNG files are stored byte for byte, others as PNG). Every image also gets a `/labels`
message (see `labcl_ros.bag`) with its file stem and its label, so a replay can name its outputs
after the source images and the demo can score against the labels.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from labcl_ros.bag.reader import COMPRESSED_IMAGE, LABEL_TOPIC, LABEL_TYPE, RAW_IMAGE, BagError, label_message
from labcl_ros.bag.writer import BagWriter
from labcl_ros.data.labels import LabelError, read_label
from labcl_ros.imaging import encode_compressed

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp")
RAW_TOPIC = "/image"
COMPRESSED_TOPIC = "/image/compressed"
_STORED_AS_IS = {".jpg": "jpeg", ".jpeg": "jpeg", ".png": "png"}


@dataclass
class MakeBagSummary:
    path: Path
    topic: str
    frames: int
    labelled: int


def image_files(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)


def make_bag(image_dir: str | Path, out: str | Path, storage: str = "mcap", rate_hz: float = 10.0,
             compressed: bool = False, frame_id: str = "avm", start_ns: int | None = None) -> MakeBagSummary:
    """Write the images of `image_dir` into a new bag `out`; `start_ns` is the first stamp
    (default: now), later ones follow at `rate_hz`."""
    folder = Path(image_dir)
    if not folder.is_dir():
        raise BagError(f"{folder}: not a folder of images")
    files = image_files(folder)
    if not files:
        raise BagError(f"{folder}: no images ({', '.join(IMAGE_SUFFIXES)})")
    if not rate_hz > 0:
        raise BagError(f"the rate must be positive, got {rate_hz}")
    period_ns = round(1e9 / rate_hz)
    start = time.time_ns() if start_ns is None else start_ns
    topic, msgtype = (COMPRESSED_TOPIC, COMPRESSED_IMAGE) if compressed else (RAW_TOPIC, RAW_IMAGE)
    labelled = 0
    with BagWriter(out, storage) as bag:
        types = bag.typestore.types
        bag.add_topic(topic, msgtype)
        bag.add_topic(LABEL_TOPIC, LABEL_TYPE)
        for index, path in enumerate(files):
            encoded = path.read_bytes()
            image = cv2.imdecode(np.frombuffer(encoded, np.uint8), cv2.IMREAD_COLOR)
            if image is None:
                raise BagError(f"{path}: not a readable image")
            height, width = image.shape[:2]
            label_path = path.with_suffix(".json")
            label = None
            if label_path.is_file():
                try:
                    read_label(label_path, (width, height))  # validated, then stored as written
                    label = json.loads(label_path.read_text())
                except LabelError as exc:
                    raise BagError(f"bad label: {exc}") from None
                labelled += 1
            log_time = start + index * period_ns
            sec, nanosec = divmod(log_time, 1_000_000_000)
            header_fields = {"stamp": types["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec),
                             "frame_id": frame_id}
            if bag.storage == "ros1":
                header_fields["seq"] = index
            header = types["std_msgs/msg/Header"](**header_fields)
            if compressed:
                codec = _STORED_AS_IS.get(path.suffix.lower())
                data = encoded if codec else encode_compressed(image, "png")
                message = types[COMPRESSED_IMAGE](header=header, format=f"bgr8; {codec or 'png'} compressed bgr8",
                                                  data=np.frombuffer(data, np.uint8))
            else:
                message = types[RAW_IMAGE](header=header, height=height, width=width, encoding="bgr8",
                                           is_bigendian=0, step=width * 3, data=image.reshape(-1))
            bag.write(topic, log_time, bag.serialize(message, msgtype))
            text = label_message(sec, nanosec, path.stem, label)
            bag.write(LABEL_TOPIC, log_time, bag.serialize(types[LABEL_TYPE](data=text), LABEL_TYPE))
    return MakeBagSummary(Path(out), topic, len(files), labelled)
