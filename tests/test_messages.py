import math

import numpy as np
import pytest

from monitor.messages import DriveCommand, ImuSample, MessageError, WheelStates


def test_wheel_states_round_trip():
    w = WheelStates(stamp_s=1.5, wheel_ids=("a", "b"), steer_rad=np.array([0.1, -0.1]),
                    counts=np.array([10.0, 20.0]), motor_ids=("a", "b"), current_a=np.array([0.2, 0.3]))
    back = WheelStates.from_dict(w.to_dict())
    assert back.wheel_ids == w.wheel_ids and back.rate_rad_s is None
    np.testing.assert_array_equal(back.counts, w.counts)
    np.testing.assert_array_equal(back.current_a, w.current_a)


@pytest.mark.parametrize(
    "d, match",
    [
        ("not a dict", "expected a JSON object"),
        ({"wheel_ids": ["a"], "rate_rad_s": [1.0]}, "stamp_s"),
        ({"stamp_s": -1, "wheel_ids": ["a"], "rate_rad_s": [1.0]}, "stamp_s"),
        ({"stamp_s": 1, "wheel_ids": [], "rate_rad_s": []}, "wheel_ids"),
        ({"stamp_s": 1, "wheel_ids": ["a", "a"], "rate_rad_s": [1, 2]}, "duplicate"),
        ({"stamp_s": 1, "wheel_ids": ["a", "b"], "rate_rad_s": [1.0]}, "expected 2 numbers"),
        ({"stamp_s": 1, "wheel_ids": ["a"], "rate_rad_s": [float("nan")]}, "non-finite"),
        ({"stamp_s": 1, "wheel_ids": ["a"], "rate_rad_s": ["1"]}, "expected numbers"),
        ({"stamp_s": 1, "wheel_ids": ["a"]}, "needs rate_rad_s or counts"),
        ({"stamp_s": 1, "wheel_ids": ["a"], "rate_rad_s": [1.0], "current_a": [1.0]}, "without motor_ids"),
    ],
)
def test_wheel_states_rejects(d, match):
    with pytest.raises(MessageError, match=match):
        WheelStates.from_dict(d)


def test_imu_and_command():
    i = ImuSample.from_dict({"stamp_s": 2.0, "gyro_rad_s": [0, 0, 0.1], "pitch_rad": 0.2})
    assert i.yaw_rate_rad_s == pytest.approx(0.1) and i.accel_m_s2 is None
    with pytest.raises(MessageError, match="gyro_rad_s"):
        ImuSample.from_dict({"stamp_s": 2.0, "gyro_rad_s": [0, 0]})
    with pytest.raises(MessageError, match="pitch_rad"):
        ImuSample(stamp_s=1.0, gyro_rad_s=np.zeros(3), pitch_rad=4.0)
    c = DriveCommand.from_dict({"stamp_s": 1.0, "speed_m_s": 0.06})
    assert c.turn_rate_rad_s == 0.0
    with pytest.raises(MessageError, match="speed_m_s"):
        DriveCommand(stamp_s=1.0, speed_m_s=math.inf)
