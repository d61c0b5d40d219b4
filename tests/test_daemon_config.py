"""The daemon config (configs/daemon.toml) is validated fully, and a zenoh config file's mode and
endpoints are kept unless the TOML or the command line set them. Resolved zenoh configs only:
no session is opened, no traffic is sent."""

import json
import math
import re
import tomllib
from dataclasses import replace

import pytest
from conftest import REPO

from monitor.config import ConfigError
from monitor.service.config import (
    DaemonConfig,
    ZenohSettings,
    check_prefix,
    daemon_config_from_dict,
    load_daemon_config,
)
from monitor.service.runner import client_settings

zenoh = pytest.importorskip("zenoh")
from monitor.service.transport import listen_endpoints, zenoh_config  # noqa: E402

SHIPPED = REPO / "configs" / "daemon.toml"


def resolved(settings):
    c = zenoh_config(settings)
    keys = ("mode", "listen/endpoints", "connect/endpoints", "scouting/multicast/enabled", "scouting/gossip/enabled")
    return dict(zip(("mode", "listen", "connect", "multicast", "gossip"), (json.loads(c.get_json(k)) for k in keys),
                    strict=True))


# ---------------------------------------------------------------- item 15: validation

@pytest.mark.parametrize("prefix", ["a/*", "a b", "rover/", "/rover", "a//b", "a/**", "r$x", "", 3])
def test_bad_prefix_rejected_in_toml_and_on_command_line(prefix):
    with pytest.raises(ConfigError, match="prefix"):
        daemon_config_from_dict({"prefix": prefix})
    with pytest.raises(ConfigError, match="--prefix"):
        check_prefix(prefix, "--prefix")


def test_good_prefixes():
    for p in ("rover", "fleet/r2", "r-2_x"):
        assert daemon_config_from_dict({"prefix": p}).prefix == p


@pytest.mark.parametrize("key", ["restart_backwards_s", "log_interval_s"])
@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf, -1.0, 0, True, "1"])
def test_top_level_numbers_must_be_finite_positive(key, value):
    with pytest.raises(ConfigError, match=re.escape(key)):
        daemon_config_from_dict({key: value})


@pytest.mark.parametrize("value", [math.nan, math.inf, -2.0, 0.0, False])
def test_worker_timeout_must_be_finite_positive(value):
    with pytest.raises(ConfigError, match="workers.timeout_s"):
        daemon_config_from_dict({"workers": {"timeout_s": value}})


@pytest.mark.parametrize("key", ["max_payload_bytes", "max_image_bytes", "queue_depth"])
@pytest.mark.parametrize("value", [0, -5, 1.5, math.nan, True, "10"])
def test_limits_must_be_positive_integers(key, value):
    with pytest.raises(ConfigError, match=f"limits.{key}"):
        daemon_config_from_dict({"limits": {key: value}})


@pytest.mark.parametrize("value", ["no", "yes", 0, 1, "false"])
def test_booleans_are_type_checked(value):
    with pytest.raises(ConfigError, match="publish.indicators"):
        daemon_config_from_dict({"publish": {"indicators": value}})
    with pytest.raises(ConfigError, match="zenoh.multicast_scouting"):
        daemon_config_from_dict({"zenoh": {"multicast_scouting": value}})
    assert daemon_config_from_dict({"publish": {"indicators": False}}).publish_indicators is False


@pytest.mark.parametrize("table,key", [("limits", "max_payload"), ("publish", "indicator"), ("zenoh", "listen_on"),
                                       ("workers", "count")])
def test_unknown_keys_in_tables_are_named(table, key):
    with pytest.raises(ConfigError, match=rf"{table}: unknown key\(s\) {key}"):
        daemon_config_from_dict({table: {key: 1}})
    with pytest.raises(ConfigError, match=r"unknown key\(s\) cams"):
        daemon_config_from_dict({"cams": {}})


@pytest.mark.parametrize("table", ["limits", "publish", "zenoh", "workers", "cameras"])
def test_tables_must_be_tables(table):
    with pytest.raises(ConfigError, match=table):
        daemon_config_from_dict({table: "x"})


def test_names_and_ids_type_checked():
    for bad in ({"rover": 3}, {"soil": ""}, {"legs": "leg0"}, {"legs": ["a/b"]}, {"legs": ["leg0", "leg0"]},
                {"cameras": {"fl": 3}}, {"cameras": {"f*": "x.toml"}}, {"contact_model": 5},
                {"contact_model": ""}, {"zenoh": {"config_file": 1}}, {"zenoh": {"listen": "tcp/127.0.0.1:1"}}):
        field = next(iter(bad))
        with pytest.raises(ConfigError, match=field):
            daemon_config_from_dict(bad)


def test_paths_resolved_relative_to_the_config_file(tmp_path):
    (tmp_path / "d.toml").write_text('contact_model = "ckpt"\nlegs = ["leg0"]\n[cameras]\nfl = "cal/fl.toml"\n'
                                     '[zenoh]\nconfig_file = "z.json5"\n')
    cfg = load_daemon_config(tmp_path / "d.toml")
    assert cfg.contact_model == str(tmp_path / "ckpt")
    assert cfg.cameras == {"fl": str(tmp_path / "cal" / "fl.toml")}
    assert cfg.zenoh.config_file == str(tmp_path / "z.json5")
    assert cfg.legs == ("leg0",)
    assert load_daemon_config(None).contact_model is None
    absolute = daemon_config_from_dict({"contact_model": "/opt/ckpt"}, str(tmp_path / "d.toml"))
    assert absolute.contact_model == "/opt/ckpt"


# ---------------------------------------------------------------- item 16: the shipped file

def test_shipped_daemon_toml_loads_with_every_example_uncommented(tmp_path):
    """Uncommenting an example line must give a valid config (a top-level key below a [table]
    header would land in that table; a wrong example path would not be noticed otherwise)."""
    text = SHIPPED.read_text()
    examples = re.findall(r"^# ?([a-z_]+ = .*)$", text, flags=re.M)
    assert {"legs", "contact_model", "config_file", "fl"} <= {e.split(" =")[0] for e in examples}
    uncommented = re.sub(r"^# ?([a-z_]+ = .*)$", r"\1", text, flags=re.M)
    (tmp_path / "zenoh").mkdir()
    copy = tmp_path / "daemon.toml"
    copy.write_text(uncommented)
    cfg = load_daemon_config(copy)
    assert cfg.legs == ("leg0",)
    assert cfg.contact_model is not None and cfg.zenoh.config_file is not None
    # the example paths exist next to the shipped file
    shipped_dir = SHIPPED.parent
    d = tomllib.loads(uncommented)
    assert (shipped_dir / d["cameras"]["fl"]).is_file()
    assert (shipped_dir / d["zenoh"]["config_file"]).is_file()
    assert (shipped_dir / d["contact_model"]).is_dir()


def test_shipped_daemon_toml_is_loopback_peer_no_multicast():
    cfg = load_daemon_config(SHIPPED)
    r = resolved(cfg.zenoh)
    assert r == {"mode": "peer", "listen": ["tcp/127.0.0.1:7447"], "connect": [], "multicast": False,
                 "gossip": False}
    assert load_daemon_config(SHIPPED) == replace(DaemonConfig(), zenoh=cfg.zenoh)


# ---------------------------------------------------------------- item 11: a zenoh config file

def test_defaults_without_a_file_are_loopback_peer_no_multicast():
    for s in (ZenohSettings(), DaemonConfig().zenoh, daemon_config_from_dict({}).zenoh):
        assert resolved(s) == {"mode": "peer", "listen": ["tcp/127.0.0.1:7447"], "connect": [], "multicast": False,
                               "gossip": False}
    assert listen_endpoints(ZenohSettings()) == ["tcp/127.0.0.1:7447"]


def test_a_files_mode_and_endpoints_are_kept_when_the_toml_sets_none(tmp_path):
    f = tmp_path / "router.json5"
    f.write_text('{mode: "router", listen: {endpoints: ["tcp/127.0.0.1:17460"]},'
                 ' connect: {endpoints: ["tcp/127.0.0.1:17461"]}}')
    (tmp_path / "d.toml").write_text('[zenoh]\nconfig_file = "router.json5"\n')
    cfg = load_daemon_config(tmp_path / "d.toml")
    r = resolved(cfg.zenoh)
    assert r["mode"] == "router" and r["listen"] == ["tcp/127.0.0.1:17460"] and r["connect"] == ["tcp/127.0.0.1:17461"]
    assert r["multicast"] is False           # the file leaves it unset: the project default
    # what the TOML or the command line sets goes on top
    over = cfg.zenoh.with_overrides(mode="peer", listen=["tcp/127.0.0.1:17462"])
    r = resolved(over)
    assert r["mode"] == "peer" and r["listen"] == ["tcp/127.0.0.1:17462"] and r["connect"] == ["tcp/127.0.0.1:17461"]
    toml = daemon_config_from_dict({"zenoh": {"config_file": str(f), "connect": []}})
    assert resolved(toml.zenoh)["connect"] == [] and resolved(toml.zenoh)["mode"] == "router"


def test_a_partial_file_still_exposes_nothing_beyond_loopback(tmp_path):
    f = tmp_path / "partial.json5"
    f.write_text('{timestamping: {enabled: {router: true, peer: true}}}')   # sets no mode, endpoint, scouting
    r = resolved(ZenohSettings(config_file=str(f)))
    assert r == {"mode": "peer", "listen": ["tcp/127.0.0.1:7447"], "connect": [], "multicast": False,
                 "gossip": False}
    f.write_text('{mode: "router"}')                # router, listen unset: loopback, not zenoh's [::]:7447
    assert resolved(ZenohSettings(config_file=str(f)))["listen"] == ["tcp/127.0.0.1:7447"]
    f.write_text('{scouting: {multicast: {enabled: false}, gossip: {enabled: true}}}')
    assert resolved(ZenohSettings(config_file=str(f)))["gossip"] is True     # the file's explicit choice


def test_client_tools_use_the_files_mode_and_connect(tmp_path):
    f = tmp_path / "client.json5"
    f.write_text('{mode: "client", connect: {endpoints: ["tcp/127.0.0.1:17463"]}}')
    r = resolved(client_settings(None, str(f)))
    assert r["mode"] == "client" and r["connect"] == ["tcp/127.0.0.1:17463"] and r["listen"] == []
    r = resolved(client_settings(["tcp/127.0.0.1:17464"], str(f)))
    assert r["mode"] == "client" and r["connect"] == ["tcp/127.0.0.1:17464"]
    r = resolved(client_settings(None))
    assert r["mode"] == "client" and r["connect"] == ["tcp/127.0.0.1:7447"] and r["listen"] == [] and not r["multicast"]


def test_zenoh_config_errors_are_one_line_config_errors(tmp_path):
    (tmp_path / "t.txt").write_text("not a config")
    (tmp_path / "bad.json5").write_text("{mode: ")
    for s, what in ((ZenohSettings(config_file=str(tmp_path / "none.json5")), "no such file"),
                    (ZenohSettings(config_file=str(tmp_path / "t.txt")), "t.txt"),
                    (ZenohSettings(config_file=str(tmp_path / "bad.json5")), "bad.json5"),
                    (ZenohSettings(listen=("garbage",)), "zenoh listen"),
                    (ZenohSettings(connect=("nonsense",)), "zenoh connect")):
        with pytest.raises(ConfigError, match=what) as e:
            zenoh_config(s)
        assert "\n" not in str(e.value) and ".rs:" not in str(e.value)
    with pytest.raises(ConfigError, match="zenoh.mode"):
        ZenohSettings(mode="satellite")


def test_a_top_level_key_below_the_cameras_table_gets_a_hint(tmp_path):
    (tmp_path / "d.toml").write_text('[cameras]\nfl = "fl.toml"\nlegs = ["leg0"]\n')
    with pytest.raises(ConfigError, match=r"cameras: .*legs belong\(s\) above the first \[table\] header"):
        load_daemon_config(tmp_path / "d.toml")


def test_a_tls_config_file_next_to_tcp_endpoints_is_warned_about():
    """The shipped TLS file with the shipped tcp/ listen (uncommenting config_file in daemon.toml)
    would run unencrypted and unauthenticated: tls_mismatch says so; daemon-tls.toml is consistent."""
    from monitor.service.transport import tls_mismatch

    tls_file = str(SHIPPED.parent / "zenoh" / "tls-acl.json5")
    plain = replace(load_daemon_config(SHIPPED).zenoh, config_file=tls_file)
    msg = tls_mismatch(plain)
    assert msg is not None and "tcp/127.0.0.1:7447" in msg and "neither encrypted nor authenticated" in msg
    assert tls_mismatch(load_daemon_config(SHIPPED.parent / "daemon-tls.toml").zenoh) is None
    assert tls_mismatch(load_daemon_config(SHIPPED).zenoh) is None          # no file: nothing to say
