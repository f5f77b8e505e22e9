"""rclpy messages from detections and images, shared by the live node and bag replay.

Replay serialises exactly these messages, so a replayed bag cannot be told from the node's output.
"""

from __future__ import annotations

import array

import numpy as np
from geometry_msgs.msg import Point, Pose, PoseArray, Quaternion
from sensor_msgs.msg import CompressedImage, Image, PointCloud2, PointField
from std_msgs.msg import ColorRGBA, Header
from visualization_msgs.msg import Marker, MarkerArray

from labcl_ros.config import DetectorConfig
from labcl_ros.detector import Detection, vehicle_junctions, vehicle_polygons, vehicle_slots
from labcl_ros.geometry import yaw_quaternions
from labcl_ros.imaging import encode_compressed, encode_raw
from labcl_ros.visualization import JUNCTION_COLOURS_BGR, SLOT_COLOURS_BGR, draw_detection

# One junction per point, little-endian, 4-byte aligned (shape is followed by 3 bytes of padding).
JUNCTION_DTYPE = np.dtype({
    "names": ["x", "y", "z", "yaw", "score", "shape", "u", "v"],
    "formats": ["<f4", "<f4", "<f4", "<f4", "<f4", "u1", "<f4", "<f4"],
    "offsets": [0, 4, 8, 12, 16, 20, 24, 28],
    "itemsize": 32,
})
# One slot per point, in the order of the slot_poses PoseArray: centre, yaw, width, depth and
# entrance ends in metres, kind (SLOT_* of labcl_ros.structures), score, and the indices of its
# two junctions in the same frame's junction cloud. Little-endian, 56 bytes.
SLOT_DTYPE = np.dtype({
    "names": ["x", "y", "z", "yaw", "width", "depth", "ax", "ay", "bx", "by", "kind", "score",
              "junction_a", "junction_b"],
    "formats": ["<f4"] * 10 + ["u1", "<f4", "<u4", "<u4"],
    "offsets": [0, 4, 8, 12, 16, 20, 24, 28, 32, 36, 40, 44, 48, 52],
    "itemsize": 56,
})
_POINT_FIELD_TYPES = {np.dtype("u1"): PointField.UINT8, np.dtype("<u4"): PointField.UINT32,
                      np.dtype("<f4"): PointField.FLOAT32}


def point_fields(dtype: np.dtype) -> list[PointField]:
    """The PointField list describing points laid out as the structured `dtype`."""
    return [PointField(name=name, offset=dtype.fields[name][1], datatype=_POINT_FIELD_TYPES[dtype.fields[name][0]],
                       count=1) for name in dtype.names]


JUNCTION_FIELDS = point_fields(JUNCTION_DTYPE)
SLOT_FIELDS = point_fields(SLOT_DTYPE)
SLOT_LINE_WIDTH_M = 0.05
JUNCTION_ARROW_LENGTH_M = 0.5


def byte_array(buffer: bytes | bytearray | memoryview | np.ndarray) -> array.array:
    """array.array('B') for a uint8[] field: rclpy checks any other type element by element."""
    data = array.array("B")
    data.frombytes(memoryview(np.ascontiguousarray(buffer) if isinstance(buffer, np.ndarray) else buffer))
    return data


def _cloud(points: np.ndarray, fields: list[PointField], header: Header) -> PointCloud2:
    """An unorganised (height 1), dense, little-endian cloud of the structured array `points`."""
    return PointCloud2(
        header=header, height=1, width=len(points), fields=fields, is_bigendian=False,
        point_step=points.dtype.itemsize, row_step=points.dtype.itemsize * len(points),
        data=byte_array(points.tobytes()), is_dense=True,
    )


def junction_cloud(detection: Detection, config: DetectorConfig, header: Header) -> PointCloud2:
    """One point per junction: x, y, z (m), yaw (rad, REP 103), score, shape (0 T, 1 L), u, v (px)."""
    points = np.zeros(len(detection.junctions), dtype=JUNCTION_DTYPE)
    points["x"], points["y"], points["yaw"] = vehicle_junctions(detection, config)
    points["score"] = detection.junctions.score
    points["shape"] = detection.junctions.shape
    points["u"], points["v"], _ = detection.junction_pixels()
    return _cloud(points, JUNCTION_FIELDS, header)


def cloud_points(cloud: PointCloud2, dtype: np.dtype = JUNCTION_DTYPE) -> np.ndarray:
    """The structured array of a `junction_cloud` (or, with SLOT_DTYPE, a `parking_slot_cloud`)
    message, for subscribers, tests and replay checks."""
    return np.frombuffer(memoryview(cloud.data).cast("B"), dtype=dtype, count=cloud.width * cloud.height)


def parking_slot_cloud(detection: Detection, config: DetectorConfig, header: Header) -> PointCloud2:
    """One point per slot, as SLOT_DTYPE, in the order of `slot_pose_array`; empty without slots."""
    slots = detection.slots
    geometry = vehicle_slots(detection, config)
    points = np.zeros(len(slots), dtype=SLOT_DTYPE)
    points["x"], points["y"] = geometry.centre.T
    points["yaw"], points["width"], points["depth"] = geometry.yaw, geometry.width, geometry.depth
    points["ax"], points["ay"] = geometry.a.T
    points["bx"], points["by"] = geometry.b.T
    points["kind"], points["score"] = slots.kind, slots.score
    points["junction_a"], points["junction_b"] = slots.a, slots.b
    return _cloud(points, SLOT_FIELDS, header)


def slot_points(cloud: PointCloud2) -> np.ndarray:
    """The structured array (SLOT_DTYPE) of a `parking_slot_cloud` message."""
    return cloud_points(cloud, SLOT_DTYPE)


def slot_pose_array(detection: Detection, config: DetectorConfig, header: Header) -> PoseArray:
    """One pose per slot at its centre on the ground, x axis into the slot, z up; empty without slots."""
    geometry = vehicle_slots(detection, config)
    poses = [Pose(position=Point(x=float(x), y=float(y), z=0.0),
                  orientation=Quaternion(x=float(qx), y=float(qy), z=float(qz), w=float(qw)))
             for (x, y), (qx, qy, qz, qw) in zip(geometry.centre, yaw_quaternions(geometry.yaw))]
    return PoseArray(header=header, poses=poses)


def _rgba(bgr: tuple[int, int, int], alpha: float = 1.0) -> ColorRGBA:
    blue, green, red = bgr
    return ColorRGBA(r=red / 255.0, g=green / 255.0, b=blue / 255.0, a=alpha)


def slot_markers(detection: Detection, config: DetectorConfig, header: Header) -> MarkerArray:
    """DELETEALL, then per slot a closed LINE_STRIP (ns 'slots'), then per junction an ARROW
    (ns 'junctions'), all on the ground plane in metres."""
    markers = [Marker(header=header, action=Marker.DELETEALL)]
    for index, (corners, kind) in enumerate(zip(vehicle_polygons(detection, config), detection.slots.kind)):
        marker = Marker(header=header, ns="slots", id=index, type=Marker.LINE_STRIP, action=Marker.ADD)
        marker.pose.orientation.w = 1.0
        marker.scale.x = SLOT_LINE_WIDTH_M
        marker.color = _rgba(SLOT_COLOURS_BGR.get(int(kind), (255, 255, 255)))
        marker.points = [Point(x=float(x), y=float(y)) for x, y in (*corners, corners[0])]
        markers.append(marker)
    x, y, yaw = vehicle_junctions(detection, config)
    for index, (xk, yk, yawk, shape) in enumerate(zip(x, y, yaw, detection.junctions.shape)):
        marker = Marker(header=header, ns="junctions", id=index, type=Marker.ARROW, action=Marker.ADD)
        marker.pose.orientation.w = 1.0
        marker.scale.x, marker.scale.y, marker.scale.z = 0.06, 0.15, 0.15  # shaft, head diameter, head length
        marker.color = _rgba(JUNCTION_COLOURS_BGR[int(shape)])
        end_x = xk + JUNCTION_ARROW_LENGTH_M * np.cos(yawk)
        end_y = yk + JUNCTION_ARROW_LENGTH_M * np.sin(yawk)
        marker.points = [Point(x=float(xk), y=float(yk)), Point(x=float(end_x), y=float(end_y))]
        markers.append(marker)
    return MarkerArray(markers=markers)


def raw_image(image_bgr: np.ndarray, header: Header, encoding: str = "bgr8", padding: int = 0) -> Image:
    """A sensor_msgs/Image of a BGR image in any supported encoding, rows padded by `padding` bytes."""
    height, width = image_bgr.shape[:2]
    if encoding == "bgr8" and padding == 0:  # the common case: one copy straight into the message
        step, data = width * 3, np.ascontiguousarray(image_bgr)
    else:
        step, data = encode_raw(image_bgr, encoding, padding)
    return Image(header=header, height=height, width=width, encoding=encoding, is_bigendian=False,
                 step=step, data=byte_array(data))


def compressed_image(image_bgr: np.ndarray, header: Header, format: str = "jpeg") -> CompressedImage:  # noqa: A002
    return CompressedImage(header=header, format=format, data=byte_array(encode_compressed(image_bgr, format)))


def debug_image(image_bgr: np.ndarray, detection: Detection, header: Header) -> Image:
    """The input with junctions and slots drawn, as bgr8."""
    return raw_image(draw_detection(image_bgr, detection), header, "bgr8")
