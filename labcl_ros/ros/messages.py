"""rclpy messages from a frame's result and images, shared by the live node and bag replay.

The builders read a `VehicleFrame`, the frame's result converted to metres once; the track
builders read a `TrackedFrame` (its `frame` is such a result, plus the track fields). Replay
serialises exactly these messages, so a replayed bag cannot be told from the node's output.
"""

from __future__ import annotations

import array
from collections.abc import Callable

import numpy as np
from geometry_msgs.msg import Point, Pose, PoseArray, Quaternion
from sensor_msgs.msg import CompressedImage, Image, PointCloud2, PointField
from std_msgs.msg import ColorRGBA, Header
from visualization_msgs.msg import Marker, MarkerArray

from labcl_ros.detector import Detection
from labcl_ros.geometry import yaw_quaternions
from labcl_ros.imaging import encode_compressed, encode_raw
from labcl_ros.tracking.tracker import TrackedFrame, TrackFields
from labcl_ros.vehicle_frame import VehicleFrame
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
# The track clouds: the raw clouds' fields, then the track's ID, its detections so far, the seconds
# since the last one and its state (labcl_ros.tracking.tracker: 0 tentative, 1 confirmed, 2 coasting).
_TRACK_FIELDS = {"names": ["track_id", "hits", "age_s", "state"], "formats": ["<u4", "<u4", "<f4", "u1"]}


def _with_track_fields(dtype: np.dtype) -> np.dtype:
    base = dtype.itemsize
    return np.dtype({"names": [*dtype.names, *_TRACK_FIELDS["names"]],
                     "formats": [dtype.fields[name][0] for name in dtype.names] + _TRACK_FIELDS["formats"],
                     "offsets": [dtype.fields[name][1] for name in dtype.names] + [base, base + 4, base + 8, base + 12],
                     "itemsize": base + 16})


TRACK_JUNCTION_DTYPE = _with_track_fields(JUNCTION_DTYPE)
TRACK_SLOT_DTYPE = _with_track_fields(SLOT_DTYPE)
_POINT_FIELD_TYPES = {np.dtype("u1"): PointField.UINT8, np.dtype("<u4"): PointField.UINT32,
                      np.dtype("<f4"): PointField.FLOAT32}


def point_fields(dtype: np.dtype) -> list[PointField]:
    """The PointField list describing points laid out as the structured `dtype`."""
    return [PointField(name=name, offset=dtype.fields[name][1], datatype=_POINT_FIELD_TYPES[dtype.fields[name][0]],
                       count=1) for name in dtype.names]


JUNCTION_FIELDS = point_fields(JUNCTION_DTYPE)
SLOT_FIELDS = point_fields(SLOT_DTYPE)
TRACK_JUNCTION_FIELDS = point_fields(TRACK_JUNCTION_DTYPE)
TRACK_SLOT_FIELDS = point_fields(TRACK_SLOT_DTYPE)
SLOT_LINE_WIDTH_M = 0.05
JUNCTION_ARROW_LENGTH_M = 0.5
SLOT_ID_TEXT_HEIGHT_M = 0.6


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


def _junction_points(frame: VehicleFrame, dtype: np.dtype) -> np.ndarray:
    points = np.zeros(len(frame), dtype=dtype)
    points["x"], points["y"] = frame.xy.T
    points["yaw"], points["score"], points["shape"] = frame.yaw, frame.score, frame.shape
    points["u"], points["v"] = frame.uv.T
    return points


def _slot_points(frame: VehicleFrame, dtype: np.dtype) -> np.ndarray:
    geometry = frame.slots
    points = np.zeros(frame.slot_count, dtype=dtype)
    points["x"], points["y"] = geometry.centre.T
    points["yaw"], points["width"], points["depth"] = geometry.yaw, geometry.width, geometry.depth
    points["ax"], points["ay"] = geometry.a.T
    points["bx"], points["by"] = geometry.b.T
    points["kind"], points["score"] = frame.slot_kind, frame.slot_score
    points["junction_a"], points["junction_b"] = frame.slot_a, frame.slot_b
    return points


def _track_points(points: np.ndarray, tracks: TrackFields) -> np.ndarray:
    points["track_id"], points["hits"], points["age_s"], points["state"] = (
        tracks.track_id, tracks.hits, tracks.age_s, tracks.state)
    return points


def junction_cloud(frame: VehicleFrame, header: Header) -> PointCloud2:
    """One point per junction: x, y, z (m), yaw (rad, REP 103), score, shape (0 T, 1 L), u, v (px)."""
    return _cloud(_junction_points(frame, JUNCTION_DTYPE), JUNCTION_FIELDS, header)


def cloud_points(cloud: PointCloud2, dtype: np.dtype = JUNCTION_DTYPE) -> np.ndarray:
    """The structured array of a `junction_cloud` (or, with SLOT_DTYPE, a `parking_slot_cloud`;
    with TRACK_*_DTYPE, a track cloud) message, for subscribers, tests and replay checks."""
    return np.frombuffer(memoryview(cloud.data).cast("B"), dtype=dtype, count=cloud.width * cloud.height)


def parking_slot_cloud(frame: VehicleFrame, header: Header) -> PointCloud2:
    """One point per slot, as SLOT_DTYPE, in the order of `slot_pose_array`; empty without slots."""
    return _cloud(_slot_points(frame, SLOT_DTYPE), SLOT_FIELDS, header)


def slot_points(cloud: PointCloud2) -> np.ndarray:
    """The structured array (SLOT_DTYPE) of a `parking_slot_cloud` message."""
    return cloud_points(cloud, SLOT_DTYPE)


def slot_pose_array(frame: VehicleFrame, header: Header) -> PoseArray:
    """One pose per slot at its centre on the ground, x axis into the slot, z up; empty without slots."""
    geometry = frame.slots
    poses = [Pose(position=Point(x=float(x), y=float(y), z=0.0),
                  orientation=Quaternion(x=float(qx), y=float(qy), z=float(qz), w=float(qw)))
             for (x, y), (qx, qy, qz, qw) in zip(geometry.centre, yaw_quaternions(geometry.yaw))]
    return PoseArray(header=header, poses=poses)


def _rgba(bgr: tuple[int, int, int], alpha: float = 1.0) -> ColorRGBA:
    blue, green, red = bgr
    return ColorRGBA(r=red / 255.0, g=green / 255.0, b=blue / 255.0, a=alpha)


def _markers(frame: VehicleFrame, header: Header, slot_ids: np.ndarray, junction_ids: np.ndarray,
             labelled: bool) -> MarkerArray:
    markers = [Marker(header=header, action=Marker.DELETEALL)]
    for marker_id, corners, kind in zip(slot_ids, frame.corners, frame.slot_kind):
        marker = Marker(header=header, ns="slots", id=int(marker_id), type=Marker.LINE_STRIP, action=Marker.ADD)
        marker.pose.orientation.w = 1.0
        marker.scale.x = SLOT_LINE_WIDTH_M
        marker.color = _rgba(SLOT_COLOURS_BGR.get(int(kind), (255, 255, 255)))
        marker.points = [Point(x=float(x), y=float(y)) for x, y in (*corners, corners[0])]
        markers.append(marker)
    if labelled:
        for marker_id, (x, y) in zip(slot_ids, frame.slots.centre):
            text = Marker(header=header, ns="slot_ids", id=int(marker_id), type=Marker.TEXT_VIEW_FACING,
                          action=Marker.ADD, text=str(int(marker_id)))
            text.pose.position.x, text.pose.position.y = float(x), float(y)
            text.pose.orientation.w = 1.0
            text.scale.z = SLOT_ID_TEXT_HEIGHT_M
            text.color = _rgba((255, 255, 255))
            markers.append(text)
    for marker_id, (xk, yk), yawk, shape in zip(junction_ids, frame.xy, frame.yaw, frame.shape):
        marker = Marker(header=header, ns="junctions", id=int(marker_id), type=Marker.ARROW, action=Marker.ADD)
        marker.pose.orientation.w = 1.0
        marker.scale.x, marker.scale.y, marker.scale.z = 0.06, 0.15, 0.15  # shaft, head diameter, head length
        marker.color = _rgba(JUNCTION_COLOURS_BGR[int(shape)])
        end_x = xk + JUNCTION_ARROW_LENGTH_M * np.cos(yawk)
        end_y = yk + JUNCTION_ARROW_LENGTH_M * np.sin(yawk)
        marker.points = [Point(x=float(xk), y=float(yk)), Point(x=float(end_x), y=float(end_y))]
        markers.append(marker)
    return MarkerArray(markers=markers)


def slot_markers(frame: VehicleFrame, header: Header) -> MarkerArray:
    """DELETEALL, then per slot a closed LINE_STRIP (ns 'slots'), then per junction an ARROW
    (ns 'junctions'), all on the ground plane in metres."""
    return _markers(frame, header, np.arange(frame.slot_count), np.arange(len(frame)), labelled=False)


def track_junction_cloud(tracks: TrackedFrame, header: Header) -> PointCloud2:
    """`junction_cloud`'s fields per junction track, then track_id, hits, age_s and state."""
    points = _track_points(_junction_points(tracks.frame, TRACK_JUNCTION_DTYPE), tracks.junctions)
    return _cloud(points, TRACK_JUNCTION_FIELDS, header)


def track_slot_cloud(tracks: TrackedFrame, header: Header) -> PointCloud2:
    """`parking_slot_cloud`'s fields per slot track (junction_a and junction_b index the same
    frame's track junction cloud), then track_id, hits, age_s and state."""
    return _cloud(_track_points(_slot_points(tracks.frame, TRACK_SLOT_DTYPE), tracks.slots), TRACK_SLOT_FIELDS,
                  header)


def track_pose_array(tracks: TrackedFrame, header: Header) -> PoseArray:
    """One pose per slot track, in the order of `track_slot_cloud`."""
    return slot_pose_array(tracks.frame, header)


def track_markers(tracks: TrackedFrame, header: Header) -> MarkerArray:
    """As `slot_markers`, with marker id = track id (RViz keeps a track's marker from frame to
    frame) and a text marker with each slot track's ID (ns 'slot_ids')."""
    return _markers(tracks.frame, header, tracks.slots.track_id, tracks.junctions.track_id, labelled=True)


# The track topics (relative names, as the node publishes them), their types and builders, in
# publishing order: the node and bag replay both go through this table.
TRACK_MESSAGES: tuple[tuple[str, type, Callable[[TrackedFrame, Header], object]], ...] = (
    ("tracks/junctions", PointCloud2, track_junction_cloud),
    ("tracks/parking_slots", PointCloud2, track_slot_cloud),
    ("tracks/slot_poses", PoseArray, track_pose_array),
    ("tracks/slots", MarkerArray, track_markers),
)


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
