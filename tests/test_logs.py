"""The MCAP log format: round trip, schemas, determinism, and every kind of bad input."""

from __future__ import annotations

import json

import jsonschema
import numpy as np
import pytest

from monitor.logs import SCHEMAS, TOPIC_SCHEMA, LogError, LogReader, LogWriter, ReadStats, write_log
from monitor.messages import DriveCommand, ImuSample, WheelStates
from monitor.sim.scenario import scenario_from_dict
from monitor.sim.world import run_metadata, simulate


@pytest.fixture(scope="module")
def run():
    sc = scenario_from_dict(
        {
            "name": "tiny",
            "rover": "fluffy",
            "soil": "cmu_sandbox",
            "seed": 9,
            "duration_s": 3.0,
            "drive": {"speed_m_s": 0.06, "turn_rate_deg_s": 2.0},
        }
    )
    return simulate(sc)


@pytest.fixture(scope="module")
def log_path(run, tmp_path_factory):
    p = tmp_path_factory.mktemp("logs") / "tiny.mcap"
    write_log(p, run.messages(), run_metadata(run))
    return p


def test_round_trip_and_configs(run, log_path):
    reader = LogReader(log_path)
    got = list(reader.messages())
    want = list(run.messages())
    assert len(got) == len(want)
    for (t1, s1, d1), (t2, s2, d2) in zip(got, want, strict=True):
        assert t1 == t2 and s1 == pytest.approx(s2) and d1 == json.loads(json.dumps(d2))
    assert set(reader.channels) == set(TOPIC_SCHEMA)
    assert reader.rover_config() == run.scenario.rover
    assert reader.soil_config() == run.scenario.soil


def test_payloads_match_schemas_and_message_types(run):
    validators = {t: jsonschema.Draft202012Validator(SCHEMAS[s]) for t, s in TOPIC_SCHEMA.items()}
    for topic, _, d in list(run.messages())[:400]:
        validators[topic].validate(d)
        if topic == "rover/wheels":
            assert WheelStates.from_dict(d).to_dict() == d
        elif topic == "rover/imu":
            assert ImuSample.from_dict(d).to_dict() == d
        elif topic == "rover/cmd":
            assert DriveCommand.from_dict(d).to_dict() == d
    for s in SCHEMAS.values():
        jsonschema.Draft202012Validator.check_schema(s)


def test_same_seed_same_bytes(run, log_path, tmp_path):
    again = simulate(run.scenario)
    p = tmp_path / "again.mcap"
    write_log(p, again.messages(), run_metadata(again))
    assert p.read_bytes() == log_path.read_bytes()


def test_not_mcap(tmp_path):
    p = tmp_path / "x.mcap"
    p.write_bytes(b"hello world, not a log")
    with pytest.raises(LogError, match="not an MCAP file"):
        LogReader(p)
    with pytest.raises(LogError, match="no such log file"):
        LogReader(tmp_path / "missing.mcap")


def test_truncated_file_names_time_and_channel(log_path, tmp_path):
    data = log_path.read_bytes()
    p = tmp_path / "trunc.mcap"
    p.write_bytes(data[: len(data) // 2])
    with pytest.raises(LogError, match=r"truncated after t=\d+\.\d+ s \(last good message on (rover|truth)/"):
        list(LogReader(p).messages())


def test_corrupt_bytes_detected(log_path, tmp_path):
    data = bytearray(log_path.read_bytes())
    mid = len(data) // 2
    data[mid : mid + 16] = bytes(16)
    p = tmp_path / "corrupt.mcap"
    p.write_bytes(bytes(data))
    with pytest.raises(LogError, match="corrupt or truncated"):
        list(LogReader(p).messages())


def _raw_log(path, channels):
    """Write a log by hand: channels = [(topic, schema_name, schema_dict, [(t, bytes)])]."""
    from mcap.writer import Writer

    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        w.add_metadata("slipmon", {"ground_truth": "none"})
        msgs = []
        for topic, sname, sdict, rows in channels:
            sid = w.register_schema(sname, "jsonschema", json.dumps(sdict).encode())
            cid = w.register_channel(topic, "json", sid)
            msgs += [(t, cid, b) for t, b in rows]
        for t, cid, b in sorted(msgs, key=lambda m: m[0]):
            w.add_message(cid, int(t * 1e9), b, int(t * 1e9))
        w.finish()


def test_wrong_schema_names_the_channel(tmp_path):
    p = tmp_path / "wrong.mcap"
    _raw_log(p, [("rover/imu", "slipmon.WheelStates", SCHEMAS["slipmon.WheelStates"], [(0.0, b"{}")])])
    with pytest.raises(LogError, match="channel 'rover/imu' has schema 'slipmon.WheelStates'"):
        list(LogReader(p).messages())


def test_bad_messages_and_backwards_time_are_skipped_and_counted(tmp_path):
    p = tmp_path / "bad.mcap"
    good = lambda t: json.dumps({"stamp_s": t, "speed_m_s": 0.1}).encode()  # noqa: E731
    rows = [
        (0.0, good(0.0)),
        (0.1, b"{not json"),
        (0.2, good(0.2)),
        (0.3, json.dumps({"stamp_s": 0.05, "speed_m_s": 0.1}).encode()),
        (0.4, good(0.4)),
    ]
    _raw_log(
        p,
        [
            ("rover/cmd", "slipmon.DriveCommand", SCHEMAS["slipmon.DriveCommand"], rows),
            ("camera/left", "foo", {"type": "object"}, [(0.15, b"{}")]),
        ],
    )
    stats = ReadStats()
    got = [s for _, s, _ in LogReader(p).messages(stats=stats)]
    assert got == [0.0, 0.2, 0.4]
    assert stats.skipped == {"rover/cmd": 2}
    assert "not valid JSON" in stats.first_error["rover/cmd"] and "t=0.100 s" in stats.first_error["rover/cmd"]
    assert stats.ignored_channels == {"camera/left": 1}


def test_writer_refuses_backwards_time(tmp_path):
    with LogWriter(tmp_path / "w.mcap") as w:
        w.write("rover/cmd", 1.0, {"stamp_s": 1.0, "speed_m_s": 0.0})
        with pytest.raises(LogError, match="backwards"):
            w.write("rover/cmd", 0.5, {"stamp_s": 0.5, "speed_m_s": 0.0})
        w.write("rover/aws_status", 2.0, {"stamp_s": 2.0, "state": "GRIPPING"})  # generic schema
    stats = ReadStats()
    got = list(LogReader(tmp_path / "w.mcap").messages(stats=stats))
    assert [t for t, _, _ in got] == ["rover/cmd"] and stats.ignored_channels == {"rover/aws_status": 1}


@pytest.mark.parametrize(
    "name",
    [
        "monitor.logs",
        "monitor.logs.io",
        "monitor.logs.schemas",
        "monitor.logs.borealtc",
        "monitor.evaluate",
        "monitor.evaluate.scoring",
        "monitor.evaluate.core",
        "monitor.evaluate.report",
        "monitor.sim.world",
        "monitor.sim.scenario",
        "monitor.sim.terramechanics",
        "monitor.sim.terramechanics_check",
        "monitor.bench.evaluate",
    ],
)
def test_public_api_declared(name):
    import importlib

    mod = importlib.import_module(name)
    assert hasattr(mod, "__all__"), name
    for n in mod.__all__:
        assert hasattr(mod, n), f"{name}.__all__ lists missing {n}"


def _mcap_package_messages(path):
    """(topic, log time, bytes) as the mcap package's own StreamReader reads them (CRCs checked)."""
    from mcap.records import Channel, Message
    from mcap.stream_reader import StreamReader

    chans, out = {}, []
    with open(path, "rb") as f:
        for rec in StreamReader(f, validate_crcs=True).records:
            if isinstance(rec, Channel):
                chans[rec.id] = rec.topic
            elif isinstance(rec, Message):
                out.append((chans[rec.channel_id], rec.log_time / 1e9, rec.data))
    return out


@pytest.mark.parametrize("layout", ["slipmon", "uncompressed", "lz4", "unchunked"])
def test_reader_agrees_with_the_mcap_package(run, log_path, tmp_path, layout):
    from mcap.writer import CompressionType, Writer

    from monitor.logs.schemas import SCHEMAS, schema_for_topic

    path = log_path
    if layout != "slipmon":
        if layout == "lz4":
            pytest.importorskip("lz4")
        path = tmp_path / f"{layout}.mcap"
        with open(path, "wb") as f:
            kw = {"compression": CompressionType.LZ4 if layout == "lz4" else CompressionType.NONE,
                  "use_chunking": layout != "unchunked", "chunk_size": 4096}
            w = Writer(f, **kw)
            w.start()
            w.add_metadata("slipmon", {"ground_truth": "simulated"})
            cids = {}
            for topic, stamp, d in run.messages():
                if topic not in cids:
                    name = schema_for_topic(topic)
                    sid = w.register_schema(name, "jsonschema", json.dumps(SCHEMAS[name]).encode())
                    cids[topic] = w.register_channel(topic, "json", sid)
                ns = int(round(stamp * 1e9))
                w.add_message(cids[topic], ns, json.dumps(d).encode(), ns)
            w.finish()
    want = _mcap_package_messages(path)
    assert len(want) > 700
    assert list(LogReader(path).raw_messages()) == want


def _read_all(path):
    return [(t, s, d) for t, s, d in LogReader(path).messages()]


def test_damage_anywhere_is_an_error_or_changes_nothing(log_path, tmp_path):
    """Cut or flip bytes at random places: a LogError, or (damage outside the data) the same messages."""
    rng = np.random.default_rng(4)
    data = log_path.read_bytes()
    full = _read_all(log_path)
    p = tmp_path / "damaged.mcap"
    outcomes = {"error": 0, "same": 0}
    for k in range(120):
        damaged = bytearray(data)
        if k % 2:
            damaged = damaged[: int(rng.integers(0, len(data)))]
        else:
            i = int(rng.integers(0, len(data)))
            damaged[i] ^= int(rng.integers(1, 256))
        p.write_bytes(bytes(damaged))
        try:
            got = _read_all(p)
        except LogError:
            outcomes["error"] += 1
            continue
        assert got == full, f"damage {k} changed the messages silently"
        outcomes["same"] += 1
    assert outcomes["error"] > 60


def test_writer_refuses_stamps_beyond_a_log_time_with_a_log_error(tmp_path):
    """uint64 nanoseconds hold up to ~1.8e10 s: a larger stamp is a LogError, never struct.error."""
    from monitor.logs.io import MAX_STAMP_S, LogError, LogReader, LogWriter

    with LogWriter(tmp_path / "big.mcap") as w:
        for bad in (1e12, MAX_STAMP_S * 1.0000001, float("inf"), -1.0):
            with pytest.raises(LogError, match="bad stamp"):
                w.write("rover/cmd", bad, {"stamp_s": 1.0, "speed_m_s": 0.0, "turn_rate_rad_s": 0.0})
        w.write("rover/cmd", 1.0, {"stamp_s": 1.0, "speed_m_s": 0.0, "turn_rate_rad_s": 0.0})
        w.write("rover/leg/leg0/ft", 1.5, {"stamp_s": 1.5, "force_n": [0, 0, 1], "torque_nm": [0, 0, 0]})
    r = LogReader(tmp_path / "big.mcap")
    assert [t for t, _, _ in r.raw_messages()] == ["rover/cmd"]          # unknown channel: ignored
    assert [t for t, _, _ in r.raw_messages(include_unknown=True)] == ["rover/cmd", "rover/leg/leg0/ft"]
