"""labcl_ros.ros.messages: PointCloud2, PoseArray, MarkerArray and Image built from a known detection."""

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseArray
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import Image, PointCloud2, PointField
from std_msgs.msg import Header
from visualization_msgs.msg import Marker, MarkerArray

from labcl_ros.config import DetectorConfig, GeometryConfig, SlotConfig
from labcl_ros.detector import Detection, image_slots
from labcl_ros.imaging import decode_raw
from labcl_ros.ros.messages import (
    cloud_points,
    debug_image,
    junction_cloud,
    parking_slot_cloud,
    raw_image,
    slot_markers,
    slot_points,
    slot_pose_array,
)
from labcl_ros.structures import SHAPE_L, SHAPE_T, SLOT_PARALLEL, SLOT_PERPENDICULAR, Junctions, Slots
from labcl_ros.vehicle_frame import VehicleFrame
from labcl_ros.visualization import SLOT_COLOURS_BGR, draw_detection

HEADER = Header(stamp=Time(sec=12, nanosec=345), frame_id="base_link")


def _detection() -> Detection:
    # 600 x 600 at 10 m / 600 px: the junctions sit 1.5 m left and right of the origin, pointing
    # down the image (backwards), the slot extends 3 m behind them.
    junctions = Junctions(x=[0.35, 0.65], y=[0.5, 0.5], direction=[np.pi / 2, np.pi / 2],
                          shape=[SHAPE_T, SHAPE_L], score=[0.9, 0.75])
    polygon = [[[0.35, 0.5], [0.65, 0.5], [0.65, 0.8], [0.35, 0.8]]]
    slots = Slots(a=[0], b=[1], score=[0.8], kind=[SLOT_PERPENDICULAR], polygon=polygon)
    return Detection(junctions, slots, (600, 600))


def test_junction_cloud_fields_and_values() -> None:
    cloud = junction_cloud(VehicleFrame.from_detection(_detection(), DetectorConfig()), HEADER)
    assert cloud.header == HEADER and cloud.height == 1 and cloud.width == 2
    assert [(f.name, f.datatype) for f in cloud.fields] == [
        ("x", PointField.FLOAT32), ("y", PointField.FLOAT32), ("z", PointField.FLOAT32),
        ("yaw", PointField.FLOAT32), ("score", PointField.FLOAT32), ("shape", PointField.UINT8),
        ("u", PointField.FLOAT32), ("v", PointField.FLOAT32)]
    assert cloud.row_step == cloud.point_step * 2 == len(cloud.data)
    points = cloud_points(deserialize_message(serialize_message(cloud), PointCloud2))
    np.testing.assert_allclose(points["x"], [0.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(points["y"], [1.5, -1.5], atol=1e-6)
    np.testing.assert_allclose(points["z"], [0.0, 0.0])
    np.testing.assert_allclose(np.abs(points["yaw"]), [np.pi, np.pi], atol=1e-6)  # backwards
    np.testing.assert_allclose(points["score"], [0.9, 0.75], rtol=1e-6)
    assert points["shape"].tolist() == [0, 1]
    np.testing.assert_allclose(points["u"], [210, 390], rtol=1e-6)
    np.testing.assert_allclose(points["v"], [300, 300], rtol=1e-6)


def test_geometry_parameters_move_the_points() -> None:
    config = DetectorConfig(geometry=GeometryConfig(metres_per_pixel=0.02, origin_u=210.0, origin_v=600.0))
    points = cloud_points(junction_cloud(VehicleFrame.from_detection(_detection(), config), HEADER))
    np.testing.assert_allclose(points["x"], [6.0, 6.0], rtol=1e-6)
    np.testing.assert_allclose(points["y"], [0.0, -3.6], atol=1e-6)


def test_empty_cloud() -> None:
    empty = Detection(Junctions.empty(), Slots.empty(), (600, 600))
    cloud = junction_cloud(VehicleFrame.from_detection(empty, DetectorConfig()), HEADER)
    assert cloud.width == 0 and len(cloud.data) == 0 and len(cloud.fields) == 8
    assert len(cloud_points(cloud)) == 0
    markers = slot_markers(VehicleFrame.from_detection(empty, DetectorConfig()), HEADER)
    assert [m.action for m in markers.markers] == [Marker.DELETEALL]


def test_slot_markers() -> None:
    frame = VehicleFrame.from_detection(_detection(), DetectorConfig())
    markers = deserialize_message(serialize_message(slot_markers(frame, HEADER)), MarkerArray).markers
    assert markers[0].action == Marker.DELETEALL
    slots = [m for m in markers if m.ns == "slots"]
    arrows = [m for m in markers if m.ns == "junctions"]
    assert len(markers) == 4 and len(slots) == 1 and len(arrows) == 2
    (slot,) = slots
    assert slot.type == Marker.LINE_STRIP and slot.header == HEADER and slot.scale.x > 0
    corners = [(p.x, p.y) for p in slot.points]
    assert corners[0] == corners[-1] and len(corners) == 5
    np.testing.assert_allclose(corners[:4], [(0, 1.5), (0, -1.5), (-3, -1.5), (-3, 1.5)], atol=1e-6)
    blue, green, red = SLOT_COLOURS_BGR[SLOT_PERPENDICULAR]
    assert pytest.approx((slot.color.r, slot.color.g, slot.color.b, slot.color.a)) == (
        red / 255, green / 255, blue / 255, 1.0)
    assert {m.id for m in arrows} == {0, 1} and all(m.type == Marker.ARROW for m in arrows)
    start, end = arrows[0].points
    assert (start.x, start.y) == pytest.approx((0.0, 1.5), abs=1e-6)
    assert end.x < start.x and end.y == pytest.approx(1.5, abs=1e-6)  # the arrow points backwards
    assert arrows[0].color != arrows[1].color  # T and L differ


def test_debug_image_is_the_drawing_as_bgr8() -> None:
    image = np.random.default_rng(1).integers(0, 256, (600, 600, 3), dtype=np.uint8)
    message = deserialize_message(serialize_message(debug_image(image, _detection(), HEADER)), Image)
    assert message.encoding == "bgr8" and message.header == HEADER and message.step == 1800
    decoded = decode_raw(message.encoding, message.height, message.width, message.step, message.data, False)
    np.testing.assert_array_equal(decoded, draw_detection(image, _detection()))


@pytest.mark.parametrize("encoding", ["mono8", "rgb8", "bgra8"])
def test_raw_image_with_padding(encoding: str) -> None:
    image = np.random.default_rng(2).integers(0, 256, (4, 6, 3), dtype=np.uint8)
    message = raw_image(image, HEADER, encoding, padding=5)
    assert message.width == 6 and message.height == 4 and len(message.data) == message.step * 4
    decoded = decode_raw(message.encoding, 4, 6, message.step, message.data, False)
    if encoding != "mono8":
        np.testing.assert_array_equal(decoded, image)


def _two_slots(config: DetectorConfig | None = None) -> Detection:
    """The slot rules on four junctions of a 600 x 600 image at 10 m / 600 px: a perpendicular slot
    ahead (entrance 1 m ahead, 3 m wide) and a parallel slot on the right (entrance 3 m to the
    right, 5 m long), listed perpendicular first."""
    junctions = Junctions(x=[0.35, 0.65, 0.8, 0.8], y=[0.4, 0.4, 0.25, 0.75],
                          direction=[-np.pi / 2, -np.pi / 2, 0.0, 0.0],
                          shape=[SHAPE_T, SHAPE_T, SHAPE_T, SHAPE_L], score=[0.9, 0.8, 0.7, 0.95])
    return Detection(junctions, image_slots(junctions, (600, 600), config or DetectorConfig()), (600, 600))


def test_parking_slot_cloud_fields_and_values() -> None:
    config = DetectorConfig(slots=SlotConfig(depth_perpendicular_m=4.8, depth_parallel_m=2.4))
    detection = _two_slots(config)
    assert detection.slots.pairs.tolist() == [[0, 1], [2, 3]]
    cloud = parking_slot_cloud(VehicleFrame.from_detection(detection, config), HEADER)
    assert cloud.header == HEADER and (cloud.height, cloud.width, cloud.is_bigendian) == (1, 2, False)
    assert [(f.name, f.offset, f.datatype, f.count) for f in cloud.fields] == [
        ("x", 0, PointField.FLOAT32, 1), ("y", 4, PointField.FLOAT32, 1), ("z", 8, PointField.FLOAT32, 1),
        ("yaw", 12, PointField.FLOAT32, 1), ("width", 16, PointField.FLOAT32, 1),
        ("depth", 20, PointField.FLOAT32, 1), ("ax", 24, PointField.FLOAT32, 1), ("ay", 28, PointField.FLOAT32, 1),
        ("bx", 32, PointField.FLOAT32, 1), ("by", 36, PointField.FLOAT32, 1), ("kind", 40, PointField.UINT8, 1),
        ("score", 44, PointField.FLOAT32, 1), ("junction_a", 48, PointField.UINT32, 1),
        ("junction_b", 52, PointField.UINT32, 1)]
    assert cloud.point_step == 56 and cloud.row_step == 112 == len(cloud.data) and cloud.is_dense
    points = slot_points(deserialize_message(serialize_message(cloud), PointCloud2))
    np.testing.assert_allclose(points["x"], [1.0 + 2.4, 0.0], atol=1e-6)
    np.testing.assert_allclose(points["y"], [0.0, -3.0 - 1.2], atol=1e-6)
    np.testing.assert_array_equal(points["z"], [0.0, 0.0])
    np.testing.assert_allclose(points["yaw"], [0.0, -np.pi / 2], atol=1e-6)  # forward in; right, in
    np.testing.assert_allclose(points["width"], [3.0, 5.0], rtol=1e-6)
    np.testing.assert_allclose(points["depth"], [4.8, 2.4], rtol=1e-6)
    np.testing.assert_allclose(np.stack([points["ax"], points["ay"], points["bx"], points["by"]], axis=1),
                               [[1.0, 1.5, 1.0, -1.5], [2.5, -3.0, -2.5, -3.0]], atol=1e-6)
    assert points["kind"].tolist() == [SLOT_PERPENDICULAR, SLOT_PARALLEL]
    np.testing.assert_allclose(points["score"], [0.8, 0.7], rtol=1e-6)  # the weaker junction's
    assert points["junction_a"].tolist() == [0, 2] and points["junction_b"].tolist() == [1, 3]
    # The indices point into the junction cloud of the same detection, at the entrance ends.
    junctions = cloud_points(junction_cloud(VehicleFrame.from_detection(detection, config), HEADER))
    for end in ("a", "b"):
        index = points[f"junction_{end}"]
        np.testing.assert_allclose(junctions["x"][index], points[f"{end}x"], atol=1e-6)
        np.testing.assert_allclose(junctions["y"][index], points[f"{end}y"], atol=1e-6)


def test_slot_pose_array_matches_the_cloud() -> None:
    detection = _two_slots()
    frame = VehicleFrame.from_detection(detection, DetectorConfig())
    poses = deserialize_message(serialize_message(slot_pose_array(frame, HEADER)), PoseArray)
    assert poses.header == HEADER and len(poses.poses) == 2
    points = slot_points(parking_slot_cloud(VehicleFrame.from_detection(detection, DetectorConfig()), HEADER))
    for pose, point in zip(poses.poses, points):
        assert (pose.position.x, pose.position.y, pose.position.z) == pytest.approx(
            (point["x"], point["y"], 0.0), abs=1e-6)
        q = pose.orientation
        assert (q.x, q.y) == (0.0, 0.0) and q.z**2 + q.w**2 == pytest.approx(1.0)
        assert np.arctan2(2 * q.w * q.z, 1 - 2 * q.z**2) == pytest.approx(point["yaw"], abs=1e-6)
    # The perpendicular slot: centre 1 + 5 / 2 m ahead, the identity rotation; the parallel one
    # turned -90 degrees (its x axis points right, into the slot).
    assert (poses.poses[0].position.x, poses.poses[0].position.y) == pytest.approx((3.5, 0.0), abs=1e-12)
    assert (poses.poses[0].orientation.z, poses.poses[0].orientation.w) == pytest.approx((0.0, 1.0))
    assert (poses.poses[1].orientation.z, poses.poses[1].orientation.w) == pytest.approx(
        (-np.sqrt(0.5), np.sqrt(0.5)))


def test_geometry_parameters_move_the_slots() -> None:
    config = DetectorConfig(geometry=GeometryConfig(metres_per_pixel=0.02, origin_u=300.0, origin_v=600.0))
    points = slot_points(parking_slot_cloud(VehicleFrame.from_detection(_two_slots(config), config), HEADER))
    # Entrance 360 px ahead of the origin pixel at 0.02 m / px; the depths stay the configured ones.
    np.testing.assert_allclose([points["ax"][0], points["ay"][0]], [7.2, 1.8], rtol=1e-6)
    np.testing.assert_allclose(points["width"], [3.6, 6.0], rtol=1e-6)
    np.testing.assert_allclose(points["depth"], [5.0, 2.2], rtol=1e-6)
    np.testing.assert_allclose(points["x"][0], 7.2 + 2.5, rtol=1e-6)


def test_no_slot_gives_empty_messages() -> None:
    junctions = Junctions(x=[0.4], y=[0.4], direction=[0.0], shape=[SHAPE_T], score=[0.9])
    for detection in (Detection(Junctions.empty(), Slots.empty(), (600, 600)),
                      Detection(junctions, Slots.empty(), (600, 600))):
        cloud = parking_slot_cloud(VehicleFrame.from_detection(detection, DetectorConfig()), HEADER)
        assert cloud.header == HEADER and cloud.width == 0 and cloud.height == 1 and len(cloud.data) == 0
        assert len(cloud.fields) == 14 and cloud.point_step == 56
        assert len(slot_points(cloud)) == 0
        poses = slot_pose_array(VehicleFrame.from_detection(detection, DetectorConfig()), HEADER)
        assert poses.header == HEADER and len(poses.poses) == 0
