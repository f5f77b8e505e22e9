import cv2
import numpy as np
import pytest

from labcl_ros.config import GeometryConfig
from labcl_ros.geometry import pixels_to_vehicle
from labcl_ros.tracking import se2
from labcl_ros.tracking.config import TrackingConfig
from labcl_ros.tracking.ego_motion import EgoMotion, image_to_vehicle_motion
from labcl_ros.tracking.odometry import NS

SIZE = (600, 600)
GEOMETRY = GeometryConfig()


def _ground(seed: int = 0, size: int = 1400) -> np.ndarray:
    rng = np.random.default_rng(seed)
    texture = cv2.GaussianBlur(rng.uniform(0, 255, (size, size)).astype(np.float32), (0, 0), 3)
    texture = cv2.normalize(texture, None, 30, 230, cv2.NORM_MINMAX)
    return cv2.cvtColor(texture.astype(np.uint8), cv2.COLOR_GRAY2BGR)


def _view(ground: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """The 600 x 600 view of the car at `pose` (metres, world = ground centre at the car's start)."""
    scale = GEOMETRY.metres_per_pixel
    centre = ground.shape[1] / 2.0
    # view pixel -> vehicle metres -> world metres -> ground pixel (same axes convention as the view)
    u, v = np.meshgrid(np.arange(SIZE[0], dtype=np.float32), np.arange(SIZE[1], dtype=np.float32))
    x, y = pixels_to_vehicle(u, v, GEOMETRY, SIZE)
    world = se2.apply(pose, np.stack([x.ravel(), y.ravel()], axis=1))
    gu = (centre - world[:, 1] / scale).reshape(u.shape).astype(np.float32)
    gv = (centre - world[:, 0] / scale).reshape(u.shape).astype(np.float32)
    return cv2.remap(ground, gu, gv, cv2.INTER_LINEAR)


def test_image_motion_of_a_car_driving_forward():
    # Driving 0.5 m forward moves the ground 30 px down the image: a point now at v was at v - 30.
    matrix = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, -30.0]])
    assert np.allclose(image_to_vehicle_motion(matrix, GEOMETRY, SIZE), [0.5, 0.0, 0.0], atol=1e-9)


def test_image_motion_turning_left_about_the_car():
    # Turning left by a about the car turns the ground by a on the screen (u right, v down), so a
    # point seen now was seen where the rotation by -a about the image centre puts it.
    angle, centre = 0.1, np.array([300.0, 300.0])
    rotation = np.array([[np.cos(-angle), -np.sin(-angle)], [np.sin(-angle), np.cos(-angle)]])
    matrix = np.hstack([rotation, (centre - rotation @ centre)[:, None]])  # curr -> prev
    assert np.allclose(image_to_vehicle_motion(matrix, GEOMETRY, SIZE), [0.0, 0.0, angle], atol=1e-9)


def test_images_give_the_motion_of_a_translated_and_rotated_scene():
    ground = _ground()
    motion = EgoMotion(TrackingConfig(motion_source="image"), GEOMETRY)
    start, step = np.array([0.0, 0.0, 0.0]), np.array([0.4, 0.05, 0.04])
    assert motion.motion(0, _view(ground, start)).delta is None  # the first frame has nothing to compare with
    result = motion.motion(NS // 10, _view(ground, se2.compose(start, step)))
    assert result.source == "image"
    assert np.allclose(result.delta[:2], step[:2], atol=0.03) and result.delta[2] == pytest.approx(step[2], abs=0.01)


def test_auto_takes_odometry_and_falls_back_to_images_when_it_stops():
    ground = _ground(1)
    motion = EgoMotion(TrackingConfig(motion_source="auto", odometry_max_age_s=0.05), GEOMETRY)
    poses = [np.array([0.3 * k, 0.0, 0.0]) for k in range(6)]
    for k in range(3):  # odometry for the first three frames only
        motion.add_odometry(k * NS // 10, *poses[k])
    sources = [motion.motion(k * NS // 10, _view(ground, poses[k])).source for k in range(6)]
    assert sources[1:3] == ["odometry", "odometry"]
    assert sources[3:] == ["image", "image", "image"]
    assert motion.sources["odometry"] == 2 and motion.sources["image"] == 3


def test_a_black_frame_is_unknown_motion_not_a_cut():
    ground = _ground(2)
    motion = EgoMotion(TrackingConfig(motion_source="image"), GEOMETRY)
    motion.motion(0, _view(ground, np.zeros(3)))
    result = motion.motion(NS // 10, np.zeros((600, 600, 3), np.uint8))
    assert result.delta is None and not result.cut and result.reason


def test_another_place_is_a_cut():
    motion = EgoMotion(TrackingConfig(motion_source="image"), GEOMETRY)
    motion.motion(0, _view(_ground(3), np.zeros(3)))
    result = motion.motion(NS // 10, _view(_ground(4), np.zeros(3)))
    assert result.cut and result.delta is None


def test_odometry_only_without_odometry_is_unknown():
    motion = EgoMotion(TrackingConfig(motion_source="odometry"), GEOMETRY)
    image = _view(_ground(), np.zeros(3))
    assert motion.motion(0, image).reason == "odometry_missing"


def test_none_means_standing_still():
    motion = EgoMotion(TrackingConfig(motion_source="none"), GEOMETRY)
    assert np.array_equal(motion.motion(0, np.zeros((10, 10, 3), np.uint8)).delta, se2.IDENTITY)
