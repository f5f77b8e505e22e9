"""One frame's result in the vehicle frame (REP 103, metres), made once per frame.

Every message builder, the tracker and the track outputs read a `VehicleFrame`, so the pixel to
metre conversion runs once per frame and the raw and the tracked topics are built the same way.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from labcl_ros.config import DetectorConfig
from labcl_ros.detector import Detection
from labcl_ros.geometry import SlotGeometry, pixel_yaw_to_vehicle, pixels_to_vehicle, slot_geometry
from labcl_ros.slots import slot_depths
from labcl_ros.tracking.se2 import wrap


@dataclass(frozen=True)
class VehicleFrame:
    """Junctions and slots of one image in metres of the vehicle frame (or of any frame that
    `transformed` moved them to); `uv` stays in pixels of the input image."""

    xy: np.ndarray  # (N, 2) junction positions, m
    yaw: np.ndarray  # (N,) junction directions, rad (REP 103)
    score: np.ndarray  # (N,)
    shape: np.ndarray  # (N,) int: SHAPE_T or SHAPE_L
    uv: np.ndarray  # (N, 2) junction positions in input pixels
    slot_a: np.ndarray  # (M,) int: indices into the junctions
    slot_b: np.ndarray  # (M,)
    slot_kind: np.ndarray  # (M,) int: SLOT_*
    slot_score: np.ndarray  # (M,)
    corners: np.ndarray  # (M, 4, 2) entrance a, b, far end of b, far end of a, m
    slots: SlotGeometry  # centre, yaw, width, depth and entrance ends of each slot, m
    image_size: tuple[int, int]  # (width, height) of the input image

    @classmethod
    def from_detection(cls, detection: Detection, config: DetectorConfig) -> VehicleFrame:
        u, v, angle = detection.junction_pixels()
        x, y = pixels_to_vehicle(u, v, config.geometry, detection.image_size)
        yaw = pixel_yaw_to_vehicle(angle)
        pixels = detection.slot_polygons_pixels()
        cx, cy = pixels_to_vehicle(pixels[..., 0], pixels[..., 1], config.geometry, detection.image_size)
        corners = np.stack([cx, cy], axis=-1).reshape(-1, 4, 2)
        slots = detection.slots
        return cls(np.stack([x, y], axis=1).reshape(-1, 2), np.asarray(yaw, dtype=np.float64).reshape(-1),
                   detection.junctions.score, detection.junctions.shape, np.stack([u, v], axis=1).reshape(-1, 2),
                   slots.a, slots.b, slots.kind, slots.score, corners,
                   slot_geometry(corners, slot_depths(slots.kind, config.slots)), detection.image_size)

    def __len__(self) -> int:
        return len(self.score)

    @property
    def slot_count(self) -> int:
        return len(self.slot_score)

    def transformed(self, pose: np.ndarray) -> VehicleFrame:
        """The same result in another frame, `pose` = (x, y, yaw) of this frame in that one."""
        x, y, yaw = (float(value) for value in pose)
        rotation = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])
        offset = np.array([x, y])

        def move(points: np.ndarray) -> np.ndarray:
            return points @ rotation.T + offset

        geometry = replace(self.slots, a=move(self.slots.a), b=move(self.slots.b),
                           centre=move(self.slots.centre), yaw=wrap(self.slots.yaw + yaw))
        return replace(self, xy=move(self.xy), yaw=wrap(self.yaw + yaw), corners=move(self.corners), slots=geometry)
