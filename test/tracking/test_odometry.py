import numpy as np
import pytest

from labcl_ros.tracking.config import TrackingConfig
from labcl_ros.tracking.odometry import NS, OdometryBuffer, OdometryPose


def _buffer(**changes) -> OdometryBuffer:
    return OdometryBuffer(TrackingConfig(**changes))


def _drive(buffer: OdometryBuffer, start_s: float, end_s: float, speed: float = 2.0, rate: float = 50.0) -> None:
    for t in np.arange(start_s, end_s, 1.0 / rate):
        assert buffer.add(int(round(t * NS)), speed * t, 0.0, 0.1 * t) == ""


def test_interpolates_between_samples():
    buffer = _buffer()
    _drive(buffer, 0.0, 1.0)
    pose = buffer.pose_at(int(0.51 * NS))
    assert isinstance(pose, OdometryPose)
    assert np.allclose(pose.pose, [1.02, 0.0, 0.051], atol=1e-9)


def test_extrapolates_a_little_then_calls_it_late():
    buffer = _buffer(odometry_max_age_s=0.1)
    _drive(buffer, 0.0, 1.0)  # last sample at 0.98 s
    pose = buffer.pose_at(int(1.05 * NS))
    assert isinstance(pose, OdometryPose) and pose.pose[0] == pytest.approx(2.1, abs=1e-6)
    assert buffer.pose_at(int(1.2 * NS)) == "odometry_late"


def test_missing_and_too_old():
    buffer = _buffer()
    assert buffer.pose_at(0) == "odometry_missing"
    _drive(buffer, 10.0, 11.0)
    assert buffer.pose_at(int(9.0 * NS)) == "odometry_too_old"


@pytest.mark.parametrize("bad", [(np.nan, 0.0, 0.0), (0.0, np.inf, 0.0), (0.0, 0.0, np.nan)])
def test_a_non_finite_sample_is_refused_and_counted(bad):
    buffer = _buffer()
    _drive(buffer, 0.0, 0.5)
    assert buffer.add(int(0.6 * NS), *bad) == "odometry_not_finite"
    assert buffer.faults["odometry_not_finite"] == 1
    assert isinstance(buffer.pose_at(int(0.45 * NS)), OdometryPose)


def test_out_of_order_is_refused_but_the_history_stays():
    buffer = _buffer()
    _drive(buffer, 0.0, 1.0)
    epoch = buffer.epoch
    assert buffer.add(int(0.5 * NS), 0.0, 0.0, 0.0) == "odometry_out_of_order"
    assert buffer.epoch == epoch and buffer.faults["odometry_out_of_order"] == 1
    assert buffer.pose_at(int(0.5 * NS)).pose[0] == pytest.approx(1.0)


def test_a_jump_in_position_starts_a_new_epoch():
    buffer = _buffer(max_speed_m_s=10.0)
    _drive(buffer, 0.0, 1.0)
    epoch = buffer.epoch
    assert buffer.add(int(1.0 * NS), 500.0, 0.0, 0.0) == "odometry_jump"
    assert buffer.epoch == epoch + 1 and buffer.faults["odometry_jump"] == 1
    after = buffer.pose_at(int(1.0 * NS))
    assert after.epoch == epoch + 1 and after.pose[0] == 500.0
    assert buffer.pose_at(int(0.9 * NS)) == "odometry_too_old"  # the old history is gone


def test_a_stamp_far_back_is_a_looping_bag():
    buffer = _buffer()
    _drive(buffer, 10.0, 12.0)
    assert buffer.add(int(1.0 * NS), 2.0, 0.0, 0.1) == "odometry_time_jump_back"
    _drive(buffer, 1.02, 1.5)
    pose = buffer.pose_at(int(1.2 * NS))
    assert isinstance(pose, OdometryPose) and pose.epoch == 1


def test_no_interpolation_across_a_long_gap():
    buffer = _buffer()
    buffer.add(0, 0.0, 0.0, 0.0)
    buffer.add(int(3.0 * NS), 3.0, 0.0, 0.0)
    assert buffer.pose_at(int(1.5 * NS)) == "odometry_gap"


def test_only_recent_history_is_kept():
    buffer = _buffer()
    _drive(buffer, 0.0, 20.0)
    assert buffer.pose_at(int(1.0 * NS)) == "odometry_too_old"
    assert isinstance(buffer.pose_at(int(19.0 * NS)), OdometryPose)
