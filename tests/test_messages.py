import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import monitor.messages as ms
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


# ---------------------------------------------------------------- fast path == checked path

_ELEMENT = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -0.0, 1e308, -1e308, math.pi, -math.pi, 4.0]),
    st.integers(-3, 3),
    st.just(10**400),
    st.booleans(),
    st.just("1.0"),
    st.none(),
)


_MISSING = object()
_JUNK_IDS = [["fl", "fl", "rl"], [], ["fl", 3, "rl"], ["fl", "", "rl"], [["fl"], "fr", "rl"], None, "fl", _MISSING]


def _junk_vector(n):
    return st.one_of(
        st.just([1e308] * n),  # valid, but its sum overflows
        st.lists(st.floats(-1e3, 1e3), min_size=n + 1, max_size=n + 1),
        st.lists(_ELEMENT, min_size=n, max_size=n),
        st.lists(st.one_of(st.floats(-1e3, 1e3), st.integers(-5, 5)), min_size=n, max_size=n),  # ints are fine
        _ELEMENT,
        st.just(_MISSING),
    )


_VEC3 = st.lists(st.floats(-1e3, 1e3), min_size=3, max_size=3)
_STEER = st.lists(st.floats(-7.0, 7.0), min_size=3, max_size=3)   # across the +-2 pi limit
_SCALAR = st.one_of(st.floats(-4, 4), _ELEMENT, st.just(_MISSING))
_VALID = {
    WheelStates: {"stamp_s": st.floats(0, 1e6), "wheel_ids": st.just(["fl", "fr", "rl"]), "steer_rad": _STEER,
                  "rate_rad_s": _VEC3, "counts": _VEC3, "motor_ids": st.just(["m1", "m2", "m3"]),
                  "current_a": _VEC3},
    ImuSample: {"stamp_s": st.floats(0, 1e6), "gyro_rad_s": _VEC3, "accel_m_s2": _VEC3,
                "roll_rad": st.floats(-3, 3), "pitch_rad": st.floats(-3, 3)},
    DriveCommand: {"stamp_s": st.floats(0, 1e6), "speed_m_s": st.floats(-1, 1), "turn_rate_rad_s": st.floats(-1, 1)},
}


def _junk(key):
    if key.endswith("_ids"):
        return st.sampled_from(_JUNK_IDS)
    if key in ("stamp_s", "roll_rad", "pitch_rad", "speed_m_s", "turn_rate_rad_s"):
        return st.one_of(_ELEMENT, st.just(_MISSING), st.integers(-3, 10**3))
    return _junk_vector(3)


@st.composite
def _payloads(draw, cls):
    """A valid payload with 0 to 3 fields dropped or replaced by something odd."""
    fields = _VALID[cls]
    d = {k: draw(v) for k, v in fields.items()}
    for k in draw(st.lists(st.sampled_from(sorted(fields)), max_size=3, unique=True)):
        d[k] = draw(_junk(k))
    return {k: v for k, v in d.items() if v is not _MISSING}


def _same(a, b):
    """Identical objects: same fields, same types, arrays bit for bit (signs of zeros too)."""
    assert type(a) is type(b)
    for k, va in vars(a).items():
        vb = vars(b)[k]
        assert type(va) is type(vb), k
        if isinstance(va, np.ndarray):
            assert va.dtype == vb.dtype and va.shape == vb.shape and va.tobytes() == vb.tobytes(), k
        else:
            assert va == vb, k
            if isinstance(va, float):
                assert math.copysign(1.0, va) == math.copysign(1.0, vb), k


def _agree(cls, d):
    """from_dict (fast path first) gives what the field-by-field checks give: the object or the error."""
    try:
        want = cls._from_dict_checked(d)
    except MessageError as e:
        with pytest.raises(MessageError) as got:
            cls.from_dict(d)
        assert str(got.value) == str(e)
        return False
    _same(cls.from_dict(d), want)
    _same(cls.from_dict(d), want)  # again, now with the id lists known valid
    return True


@pytest.mark.parametrize("cls", [WheelStates, ImuSample, DriveCommand])
def test_fast_path_equals_checked_path(cls):
    outcomes = []

    @settings(max_examples=300, deadline=None, database=None)
    @given(_payloads(cls))
    def check(d):
        outcomes.append(_agree(cls, d))

    check()
    assert any(outcomes) and not all(outcomes)  # both valid and rejected payloads were tried


def test_simulated_messages_take_the_fast_path_and_equal_the_checked_path():
    from monitor.sim.scenario import scenario_from_dict
    from monitor.sim.world import simulate

    run = simulate(scenario_from_dict({"name": "t", "rover": "fluffy", "soil": "cmu_sandbox", "seed": 2,
                                       "duration_s": 1.0, "drive": {"speed_m_s": 0.06}}))
    fast = {"rover/wheels": ms._fast_wheels, "rover/imu": ms._fast_imu, "rover/cmd": ms._fast_cmd}
    cls = {"rover/wheels": WheelStates, "rover/imu": ImuSample, "rover/cmd": DriveCommand}
    seen = set()
    for topic, _, d in run.messages():
        if topic in cls:
            d = json.loads(json.dumps(d))
            _agree(cls[topic], d)
            assert fast[topic](d) is not None, topic  # the common case is the fast one
            seen.add(topic)
    assert seen == set(cls)


def test_huge_integers_are_a_message_error_not_an_overflow():
    with pytest.raises(MessageError, match="rate_rad_s"):
        WheelStates.from_dict({"stamp_s": 1.0, "wheel_ids": ["a"], "rate_rad_s": [10**400]})
    with pytest.raises(MessageError, match="stamp_s"):
        DriveCommand.from_dict({"stamp_s": 10**400, "speed_m_s": 0.0})
    with pytest.raises(MessageError, match="speed_m_s"):
        DriveCommand.from_dict({"stamp_s": 1.0, "speed_m_s": 10**400})


@pytest.mark.parametrize("cls, field, n", [
    (ImuSample, "gyro_rad_s", 3), (ImuSample, "accel_m_s2", 3), (WheelStates, "rate_rad_s", 3),
    (WheelStates, "current_a", 3), (WheelStates, "steer_rad", 3), (WheelStates, "counts", 3),
])
def test_magnitudes_beyond_the_plausible_limit_are_rejected_by_both_paths(cls, field, n):
    base = {ImuSample: {"stamp_s": 1.0, "gyro_rad_s": [0.0, 0.0, 0.0]},
            WheelStates: {"stamp_s": 1.0, "wheel_ids": ["a", "b", "c"], "rate_rad_s": [1.0, 1.0, 1.0],
                          "motor_ids": ["a", "b", "c"], "current_a": [0.1, 0.1, 0.1]}}[cls]
    lim = ms.LIMITS[field]
    ok = dict(base, **{field: [0.0, -lim, lim]})
    assert _agree(cls, ok)                                        # at the limit: accepted
    for v in (lim * 1.0001, 1e300, -1e308):
        bad = dict(base, **{field: [0.0, v, 0.0]})
        assert not _agree(cls, bad)
        with pytest.raises(MessageError, match=f"{field}: magnitude above the plausible limit"):
            cls.from_dict(bad)


def test_stamps_and_commands_beyond_the_plausible_limit_are_rejected():
    with pytest.raises(MessageError, match="stamp_s: magnitude above"):
        ImuSample.from_dict({"stamp_s": 1e12, "gyro_rad_s": [0.0, 0.0, 0.0]})
    with pytest.raises(MessageError, match="speed_m_s: magnitude above"):
        DriveCommand.from_dict({"stamp_s": 1.0, "speed_m_s": 1e300})
    with pytest.raises(MessageError, match="turn_rate_rad_s: magnitude above"):
        DriveCommand(stamp_s=1.0, speed_m_s=0.0, turn_rate_rad_s=-1e4)
    assert DriveCommand.from_dict({"stamp_s": 1.7e9, "speed_m_s": 100.0}).speed_m_s == 100.0



def test_unwrapped_multi_turn_steering_angles_are_accepted():
    """A continuous steering encoder reports unwrapped angles (7 rad is one turn and a bit): the
    estimators use cos/sin only, so such a wheel state must not be dropped."""
    d = {"stamp_s": 1.0, "wheel_ids": ["a", "b"], "rate_rad_s": [1.0, 1.0], "steer_rad": [7.0, -40.0]}
    assert _agree(WheelStates, d)
    assert WheelStates.from_dict(d).steer_rad.tolist() == [7.0, -40.0]

def test_leg_samples_are_validated_by_field():
    t, row = ms.leg_sample_from_dict("imu", {"stamp_s": 2.0, "gyro_rad_s": [0, 0, 1], "accel_m_s2": [0, 0, 9.8]})
    assert t == 2.0 and row.tolist() == [0, 0, 1, 0, 0, 9.8]
    for ch, d, match in [("ft", {"stamp_s": 10 ** 400, "force_n": [0, 0, 0], "torque_nm": [0, 0, 0]}, "leg.ft.stamp_s"),
                         ("ft", {"stamp_s": 1.0, "force_n": [0, 0, math.nan], "torque_nm": [0, 0, 0]}, "force_n"),
                         ("ft", {"stamp_s": 1.0, "force_n": [0, 0, 0]}, "torque_nm: missing"),
                         ("imu", [1, 2], "expected a JSON object"), ("x", {}, "unknown channel")]:
        with pytest.raises(MessageError, match=match):
            ms.leg_sample_from_dict(ch, d)
