"""Image frames out of a ROS 1 or ROS 2 (sqlite3, mcap) bag with `rosbags`' AnyReader.

The image topic is `--topic` or the one sensor_msgs/Image or sensor_msgs/CompressedImage topic
there is. A bag that cannot be opened, a missing topic or an unsupported type is a `BagError`
with one clear message; a bag that breaks while reading (truncated, corrupt) ends the frames with
a `BagTruncatedError` after every frame read before the break, so callers can keep them.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.typesys import Stores, get_typestore

from labcl_ros.imaging import ImageDecodeError, decode_compressed, decode_raw

LOG = logging.getLogger(__name__)
RAW_IMAGE = "sensor_msgs/msg/Image"
COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage"
IMAGE_TYPES = (RAW_IMAGE, COMPRESSED_IMAGE)
LABEL_TOPIC = "/labels"
LABEL_TYPE = "std_msgs/msg/String"


class BagError(RuntimeError):
    """A bag that cannot be used; the message names the bag and the problem."""


class BagTruncatedError(BagError):
    """The input broke after `frames_read` frames had been read."""

    def __init__(self, message: str, frames_read: int) -> None:
        super().__init__(message)
        self.frames_read = frames_read


@dataclass
class Frame:
    index: int  # position among the image topic's messages
    log_time: int  # ns, when the bag recorded it
    sec: int  # header stamp
    nanosec: int
    frame_id: str
    image: np.ndarray  # BGR uint8
    stem: str | None = None  # source image stem, from the /labels topic of bags made from a folder
    label: dict | None = None  # its DMPR label, when it had one

    @property
    def stamp_ns(self) -> int:
        return self.sec * 1_000_000_000 + self.nanosec


def frame_name(frame: Frame) -> str:
    """The file stem for a frame's outputs: the source image stem when the bag knows it, else the
    header stamp (`<sec>_<nanosec>`), which the node's outputs for that frame carry as well."""
    return frame.stem or f"{frame.sec}_{frame.nanosec:09d}"


@dataclass
class SkippedFrame:
    index: int
    reason: str


@dataclass
class ImageBag:
    """`with ImageBag(path, topic) as bag: for frame in bag.frames(): ...`"""

    path: Path
    topic: str | None = None
    msgtype: str = ""
    frame_count: int = 0  # messages on the image topic, from the bag's index
    skipped: list[SkippedFrame] = field(default_factory=list)  # undecodable images
    _reader: Any = None
    _image_connections: list = field(default_factory=list)
    _label_connections: list = field(default_factory=list)

    def __post_init__(self) -> None:
        self.path = Path(self.path)

    def __enter__(self) -> ImageBag:
        self.open()
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def open(self) -> None:
        if not self.path.exists():
            raise BagError(f"{self.path}: no such bag")
        reader = AnyReader([self.path], default_typestore=get_typestore(Stores.ROS2_JAZZY))
        try:
            reader.open()
        # rosbags raises many types for a damaged file (its own, struct, sqlite3, zstd, KeyError...).
        except Exception as exc:  # noqa: BLE001
            raise BagError(f"{self.path}: cannot open the bag, it is truncated, corrupt or not a bag "
                           f"({type(exc).__name__}: {exc})") from None
        self._reader = reader
        try:
            self._select_topic()
        except BagError:
            self.close()
            raise

    def close(self) -> None:
        if self._reader is not None:
            reader, self._reader = self._reader, None
            reader.close()

    def _select_topic(self) -> None:
        topics = self._reader.topics
        listing = ", ".join(f"{name} ({info.msgtype})" for name, info in sorted(topics.items())) or "none"
        if self.topic is None:
            images = [name for name, info in topics.items() if info.msgtype in IMAGE_TYPES]
            if not images:
                raise BagError(f"{self.path}: no sensor_msgs/Image or sensor_msgs/CompressedImage topic "
                               f"(topics: {listing})")
            if len(images) > 1:
                raise BagError(f"{self.path}: several image topics ({', '.join(sorted(images))}); "
                               "choose one with --topic")
            self.topic = images[0]
        name = self.topic if self.topic in topics else "/" + self.topic.lstrip("/")
        if name not in topics:
            raise BagError(f"{self.path}: topic '{self.topic}' is not in the bag (topics: {listing})")
        info = topics[name]
        if info.msgtype not in IMAGE_TYPES:
            raise BagError(f"{self.path}: topic '{name}' has type {info.msgtype}; supported: "
                           f"{', '.join(IMAGE_TYPES)}")
        if info.msgcount == 0:
            raise BagError(f"{self.path}: topic '{name}' has no messages")
        self.topic, self.msgtype, self.frame_count = name, info.msgtype, info.msgcount
        self._image_connections = list(info.connections)
        labels = topics.get(LABEL_TOPIC)
        self._label_connections = list(labels.connections) if labels and labels.msgtype == LABEL_TYPE else []

    @property
    def has_labels(self) -> bool:
        return bool(self._label_connections)

    @property
    def rate_hz(self) -> float | None:
        """The mean recorded frame rate, from the bag's time span (None for fewer than two frames)."""
        if self._reader is None or self.frame_count < 2:
            return None
        span = self._reader.end_time - 1 - self._reader.start_time  # end_time is one past the last message
        return (self.frame_count - 1) * 1e9 / span if span > 0 else None

    def frames(self) -> Iterator[Frame]:
        """Every decodable frame in log-time order; undecodable ones are logged and listed in `skipped`."""
        if self._reader is None:
            raise BagError(f"{self.path}: the bag is not open")
        read = 0
        # Labels share their image's log time, so one group of equal log times holds both; without
        # labels every message is its own group (a bag of equal log times is not held in memory).
        group: list[tuple[Any, int, bytes]] = []
        messages = self._reader.messages(connections=self._image_connections + self._label_connections)
        try:
            for message in messages:
                if group and (not self._label_connections or message[1] != group[0][1]):
                    for frame in self._frames_of(group, read):
                        read += 1
                        if frame is not None:
                            yield frame
                    group = []
                group.append(message)
        except Exception as exc:  # noqa: BLE001 - see open(): any storage failure means a broken bag
            for frame in self._frames_of(group, read):
                read += 1
                if frame is not None:
                    yield frame
            raise BagTruncatedError(
                f"{self.path}: the bag breaks after {read} of {self.frame_count} frames on {self.topic}, "
                f"it is truncated or corrupt ({type(exc).__name__}: {exc})", read) from None
        for frame in self._frames_of(group, read):
            read += 1
            if frame is not None:
                yield frame
        if read < self.frame_count:
            # rosbags can end a damaged mcap chunk early without an error; the index knows better.
            raise BagTruncatedError(
                f"{self.path}: the bag ends after {read} of {self.frame_count} frames on {self.topic} that its "
                "index lists, it is truncated or corrupt", read)

    def _frames_of(self, group: list[tuple[Any, int, bytes]], first_index: int) -> Iterator[Frame | None]:
        """The group's image frames (None for an undecodable one), with their labels attached."""
        labels: dict[int, tuple[str | None, dict | None]] = {}
        images = []
        for connection, log_time, raw in group:
            if connection in self._label_connections:
                stamp, stem, label = self._label(raw)
                if stamp is not None:
                    labels[stamp] = (stem, label)
            else:
                images.append((log_time, raw))
        for offset, (log_time, raw) in enumerate(images):
            index = first_index + offset
            try:
                message = self._reader.deserialize(raw, self.msgtype)
                image = _decode(message, self.msgtype)
            # A message that does not deserialise is one bad record, not a broken bag.
            except (ImageDecodeError, ValueError, AnyReaderError) as exc:
                self.skipped.append(SkippedFrame(index, str(exc)))
                LOG.warning("%s: frame %d skipped: %s", self.path, index, exc)
                yield None
                continue
            stamp = message.header.stamp
            frame = Frame(index, log_time, int(stamp.sec), int(stamp.nanosec), message.header.frame_id, image)
            frame.stem, frame.label = labels.get(frame.stamp_ns, (None, None))
            yield frame


    def _label(self, raw: bytes) -> tuple[int | None, str | None, dict | None]:
        try:
            return _parse_label_message(self._reader.deserialize(raw, LABEL_TYPE).data)
        except AnyReaderError as exc:
            LOG.warning("%s: ignoring a %s message that does not deserialise (%s)", self.path, LABEL_TOPIC, exc)
            return None, None, None


def _decode(message: Any, msgtype: str) -> np.ndarray:
    if msgtype == RAW_IMAGE:
        return decode_raw(message.encoding, int(message.height), int(message.width), int(message.step),
                          message.data, bool(message.is_bigendian))
    return decode_compressed(message.data, message.format)


def label_message(sec: int, nanosec: int, stem: str, label: dict | None) -> str:
    """The JSON text of one /labels message."""
    return json.dumps({"stamp": [sec, nanosec], "stem": stem, "label": label})


def _parse_label_message(text: str) -> tuple[int | None, str | None, dict | None]:
    try:
        data = json.loads(text)
        sec, nanosec = data["stamp"]
        label = data.get("label")
        return int(sec) * 1_000_000_000 + int(nanosec), str(data["stem"]), label if isinstance(label, dict) else None
    except (ValueError, KeyError, TypeError) as exc:
        LOG.warning("ignoring a malformed %s message (%s)", LABEL_TOPIC, exc)
        return None, None, None
