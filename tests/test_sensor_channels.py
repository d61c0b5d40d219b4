"""Sensor channels are matched exactly: a wheel-leg's IMU is never read as the rover body's IMU
(by the log reader, the evaluator or replay), whatever the key prefix."""

from __future__ import annotations

import pytest

from monitor.evaluate.core import _IMU, _OTHER, _WHEELS, _topic_kind
from monitor.logs.io import LogReader, LogWriter, ReadStats
from monitor.logs.schemas import GENERIC_SCHEMA, schema_for_topic, sensor_channel


@pytest.mark.parametrize(("topic", "channel"), [
    ("rover/wheels", ("rover", "wheels")), ("fleet/r2/imu", ("fleet/r2", "imu")), ("rover/cmd", ("rover", "cmd")),
    ("rover/leg/leg0/imu", ("rover", "leg/leg0/imu")), ("fleet/r2/leg/front/ft", ("fleet/r2", "leg/front/ft")),
    ("rover/slipmon/indicator/imu", None), ("rover/slipmon/aws", None), ("truth/wheels", None),
    ("rover/leg/leg0/wheels", None), ("imu", None), ("rover/camera/fl", None),
])
def test_sensor_channel(topic, channel):
    assert sensor_channel(topic) == channel


def test_only_body_channels_get_the_body_schemas():
    assert schema_for_topic("fleet/r2/imu") == "slipmon.ImuSample"
    for topic in ("rover/leg/leg0/imu", "rover/slipmon/indicator/imu", "rover/leg/leg0/ft"):
        with pytest.raises(ValueError, match="no schema"):
            schema_for_topic(topic)


def test_evaluator_reads_only_the_body_imu():
    assert _topic_kind("rover/imu") == _IMU and _topic_kind("r2/wheels") == _WHEELS
    assert _topic_kind("rover/leg/leg0/imu") == _OTHER
    assert _topic_kind("rover/slipmon/indicator/imu") == _OTHER


def test_a_recorded_leg_imu_is_written_generic_and_not_read_as_the_body_imu(tmp_path):
    path = tmp_path / "legs.mcap"
    body = {"stamp_s": 1.0, "gyro_rad_s": [0.0, 0.0, 0.1], "accel_m_s2": [0.0, 0.0, 9.81]}
    leg = {"stamp_s": 1.0, "gyro_rad_s": [0.0, 0.0, 5.0], "accel_m_s2": [0.0, 0.0, 9.81]}
    with LogWriter(path) as w:
        w.write("rover/imu", 1.0, body)
        w.write("rover/leg/leg0/imu", 1.0, leg)
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    schema_of = {ch.topic: summary.schemas[ch.schema_id].name for ch in summary.channels.values()}
    assert schema_of == {"rover/imu": "slipmon.ImuSample", "rover/leg/leg0/imu": GENERIC_SCHEMA}
    reader = LogReader(path)
    stats = ReadStats()
    got = list(reader.messages(stats=stats))
    assert [t for t, _, _ in got] == ["rover/imu"]
    assert got[0][2]["gyro_rad_s"][2] == pytest.approx(0.1)
    assert stats.ignored_channels == {"rover/leg/leg0/imu": 1}
