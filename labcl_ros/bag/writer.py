"""New bags written atomically: ROS 2 (mcap or sqlite3, rosbag2 metadata version 9 as Jazzy
writes it) or ROS 1.

The bag is built inside a hidden staging folder beside the target and moved into place by
`commit`, so an interrupted run leaves no half bag under the target name, and an existing
target is refused rather than overwritten.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path
from typing import Any

from rosbags import rosbag1, rosbag2
from rosbags.typesys import Stores, get_typestore

from labcl_ros.bag.reader import BagError

STORAGES = ("mcap", "sqlite3", "ros1")
_PLUGINS = {"mcap": rosbag2.StoragePlugin.MCAP, "sqlite3": rosbag2.StoragePlugin.SQLITE3}


class BagWriter:
    """`with BagWriter(path, "mcap") as bag: bag.add_topic(...); bag.write(...)`; an exception
    inside the block discards the bag, a clean exit commits it."""

    def __init__(self, path: str | Path, storage: str = "mcap") -> None:
        if storage not in STORAGES:
            raise BagError(f"unknown storage '{storage}' (choose from {', '.join(STORAGES)})")
        self.path = Path(path)
        self.storage = storage
        if self.path.exists() or self.path.is_symlink():
            raise BagError(f"{self.path} already exists; refusing to overwrite it (remove it or choose another name)")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._staging = self.path.parent / f".{self.path.name}.partial-{os.getpid()}"
        shutil.rmtree(self._staging, ignore_errors=True)  # a leftover of an earlier process with our pid
        self._staging.mkdir()
        # The bag keeps its final name inside the staging folder: rosbag2 records file names in metadata.yaml.
        inner = self._staging / self.path.name
        try:
            if storage == "ros1":
                self.typestore = get_typestore(Stores.ROS1_NOETIC)
                self._writer: Any = rosbag1.Writer(inner)
            else:
                self.typestore = get_typestore(Stores.ROS2_JAZZY)
                self._writer = rosbag2.Writer(inner, version=rosbag2.Writer.VERSION_LATEST,
                                              storage_plugin=_PLUGINS[storage])
            self._writer.open()
        except BaseException:  # not yet inside a `with`: nobody else would remove the staging folder
            shutil.rmtree(self._staging, ignore_errors=True)
            raise
        self._connections: dict[str, Any] = {}
        self.counts: dict[str, int] = {}

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, *exc_info: object) -> None:
        if exc_type is None:
            self.commit()
        else:
            self.abort()

    def add_topic(self, topic: str, msgtype: str) -> None:
        """`msgtype` in ROS 2 spelling (sensor_msgs/msg/Image) for both ROS versions."""
        self._connections[topic] = self._writer.add_connection(topic, msgtype, typestore=self.typestore)
        self.counts[topic] = 0

    def serialize(self, message: Any, msgtype: str) -> bytes:
        """A rosbags message (from `self.typestore.types`) in this bag's wire format."""
        if self.storage == "ros1":
            return bytes(self.typestore.serialize_ros1(message, msgtype))
        return bytes(self.typestore.serialize_cdr(message, msgtype))

    def write(self, topic: str, log_time_ns: int, data: bytes | memoryview) -> None:
        self._writer.write(self._connections[topic], log_time_ns, data)
        self.counts[topic] += 1

    def commit(self) -> Path:
        self._writer.close()
        if self.path.exists():
            self.abort()
            raise BagError(f"{self.path} appeared while writing; refusing to overwrite it")
        os.replace(self._staging / self.path.name, self.path)
        self._staging.rmdir()
        return self.path

    def abort(self) -> None:
        try:
            self._writer.abort()
        finally:
            shutil.rmtree(self._staging, ignore_errors=True)
