"""The documented systemd deployment, as far as it can be checked without root or a running systemd.

- the unit: ``systemd-analyze verify`` (skipped where the tool is missing), its User, Group,
  Environment and ExecStart lines, and the install steps in its header;
- a NON-editable install (a wheel built from a copy of the sources, installed with
  ``pip --target`` into a temporary directory, offline) finds its rover and soil configs through
  ``SLIPMON_CONFIG_DIR`` pointing at a copy of configs/ (as /etc/slipmon/configs on the rover),
  fails with the documented message without it, and ``slipmon run`` starts on the copied TLS
  config, from a directory outside the repository, with PYTHONPATH at the install only and an
  unusable HOME (the unit's user has none);
- deploy/make-certs.sh: the CA key is not written next to the certificates, the daemon's key is
  readable by the service group, the other keys by their owner only.

Not checked here: creating the ``slipmon`` user, the real file ownership under /etc, and
systemd actually starting the unit (no root on CI machines, no systemd as PID 1).
"""

from __future__ import annotations

import grp
import json
import os
import shutil
import signal
import stat
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import REPO

from monitor.demo import free_port

UNIT = REPO / "deploy" / "slipmon.service"
CONFIG_DIR = "/etc/slipmon/configs"


def _unit_lines(section: str) -> list[str]:
    lines, current = [], None
    for raw in UNIT.read_text().splitlines():
        ln = raw.strip()
        if ln.startswith("[") and ln.endswith("]"):
            current = ln[1:-1]
        elif current == section and ln and not ln.startswith("#"):
            lines.append(ln)
    return lines


def _values(section: str, key: str) -> list[str]:
    return [ln.split("=", 1)[1] for ln in _unit_lines(section) if ln.split("=", 1)[0] == key]


def test_unit_runs_the_shipped_tls_config_as_slipmon_with_the_config_dir():
    assert _values("Service", "User") == ["slipmon"] and _values("Service", "Group") == ["slipmon"]
    env = dict(e.split("=", 1) for v in _values("Service", "Environment") for e in v.split())
    assert env["SLIPMON_CONFIG_DIR"] == CONFIG_DIR
    (exec_start,) = _values("Service", "ExecStart")
    binary, *args = exec_start.split()
    assert binary == "/opt/slipmon/bin/slipmon"
    assert args == ["run", "--config", f"{CONFIG_DIR}/daemon-tls.toml"]
    assert _values("Service", "KillSignal") == ["SIGTERM"] and _values("Service", "Restart") == ["on-failure"]
    assert "/etc/slipmon" in _values("Service", "ReadOnlyPaths")
    from monitor.service.config import load_daemon_config

    cfg = load_daemon_config(REPO / "configs" / "daemon-tls.toml")
    assert cfg.zenoh.mode == "router" and cfg.zenoh.listen[0].startswith("tls/127.0.0.1:")
    assert cfg.zenoh.config_file and cfg.zenoh.config_file.endswith("zenoh/tls-acl.json5")


def test_unit_install_steps_create_the_user_copy_the_configs_and_keep_the_ca_key_away():
    header = [ln[1:].strip() for ln in UNIT.read_text().splitlines() if ln.startswith("#")]
    steps = " ".join(header)
    assert "useradd --system" in steps and " slipmon" in steps
    assert f"cp -r configs {CONFIG_DIR.rsplit('/', 1)[0]}/" in steps          # -> /etc/slipmon/configs
    assert "make-certs.sh /etc/slipmon/tls" in steps and "SLIPMON_CA_DIR=" in steps
    assert "chgrp slipmon /etc/slipmon/tls/slipmon.key" in steps and "chmod 640" in steps
    # the TLS config the unit runs reads its files where make-certs.sh put them
    acl = (REPO / "configs" / "zenoh" / "tls-acl.json5").read_text()
    for f in ("ca.pem", "slipmon.key", "slipmon.pem"):
        assert f'"/etc/slipmon/tls/{f}"' in acl


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """A non-editable install of the package: wheel from a copy of the sources, ``pip --target``."""
    d = tmp_path_factory.mktemp("wheel")
    src = d / "src"
    src.mkdir()
    for f in ("pyproject.toml", "README.md"):
        shutil.copy(REPO / f, src / f)
    shutil.copytree(REPO / "monitor", src / "monitor", ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "-q"]
    try:
        subprocess.run([*pip, "wheel", "--no-deps", "--no-build-isolation", "--no-index", "-w", str(d / "dist"),
                        str(src)], check=True, capture_output=True, timeout=180, cwd=d)
    except (subprocess.CalledProcessError, subprocess.TimeoutExpired) as e:
        pytest.skip(f"cannot build a wheel offline here: {getattr(e, 'stderr', b'')!r:.300}")
    (wheel,) = (d / "dist").glob("slipmon-*.whl")
    subprocess.run([*pip, "install", "--no-deps", "--no-index", "--target", str(d / "site"), str(wheel)],
                   check=True, capture_output=True, timeout=180, cwd=d)
    assert not (d / "site" / "configs").exists() and not (d / "site" / "monitor" / "data" / "configs").exists()
    return d / "site"


def _env(site: Path, home: Path, config_dir: Path | None) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PYTHON", "SLIPMON_"))}
    env.update(PYTHONPATH=str(site), HOME=str(home), PYTHONNOUSERSITE="1")
    if config_dir is not None:
        env["SLIPMON_CONFIG_DIR"] = str(config_dir)
    return env


def _etc(tmp_path: Path) -> Path:
    """A copy of configs/ where the install steps put it (/etc/slipmon/configs)."""
    etc = tmp_path / "etc" / "slipmon" / "configs"
    shutil.copytree(REPO / "configs", etc)
    return etc


LOOKUP = ("import monitor, json; from monitor.config import load_rover, load_soil;"
          "r = load_rover('fluffy'); s = load_soil('dry_sand');"
          "print(json.dumps({'module': monitor.__file__, 'rover': r.name, 'soil': s.name}))")


def test_a_non_editable_install_finds_its_configs_through_SLIPMON_CONFIG_DIR(installed, tmp_path):
    etc = _etc(tmp_path)
    work = tmp_path / "elsewhere"                   # cwd outside the repository
    work.mkdir()
    ok = subprocess.run([sys.executable, "-c", LOOKUP], env=_env(installed, tmp_path / "nonexistent", etc),
                        cwd=work, capture_output=True, text=True, timeout=60)
    assert ok.returncode == 0, ok.stderr[-2000:]
    got = json.loads(ok.stdout)
    assert Path(got["module"]).is_relative_to(installed)        # the installed copy, not the repository
    assert got["rover"] and got["soil"]
    # the control: the same install without the variable cannot find them (what the unit's line fixes)
    bad = subprocess.run([sys.executable, "-c", LOOKUP], env=_env(installed, tmp_path / "nonexistent", None),
                         cwd=work, capture_output=True, text=True, timeout=60)
    assert bad.returncode != 0 and "cannot find the configs/ directory; set SLIPMON_CONFIG_DIR" in bad.stderr


def test_the_installed_daemon_starts_on_the_copied_tls_config(installed, tmp_path):
    """``slipmon run --config <etc>/daemon-tls.toml`` from the install, as the unit runs it (certificate
    directory and port moved into tmp_path), then SIGTERM: exit 0."""
    etc = _etc(tmp_path)
    tls = tmp_path / "etc" / "slipmon" / "tls"
    subprocess.run(["bash", str(REPO / "deploy" / "make-certs.sh"), str(tls)], check=True, capture_output=True,
                   timeout=60)
    acl = etc / "zenoh" / "tls-acl.json5"
    acl.write_text(acl.read_text().replace("/etc/slipmon/tls/", f"{tls}/"))
    toml = etc / "daemon-tls.toml"
    toml.write_text(toml.read_text().replace("tls/127.0.0.1:7448", f"tls/127.0.0.1:{free_port()}"))
    work = tmp_path / "elsewhere"
    work.mkdir()
    err = tmp_path / "daemon.err"
    with open(err, "w") as e:
        proc = subprocess.Popen([sys.executable, "-m", "monitor", "run", "--config", str(toml)],
                                env=_env(installed, tmp_path / "nonexistent", etc), cwd=work,
                                stdout=subprocess.PIPE, stderr=e, text=True)
    try:
        line = proc.stdout.readline()
        assert "running" in line, err.read_text()[-2000:]
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.communicate(timeout=10)
    assert proc.returncode == 0, err.read_text()[-2000:]


def test_systemd_analyze_verify_accepts_the_unit(installed, tmp_path):
    tool = shutil.which("systemd-analyze")
    if tool is None:
        pytest.skip("systemd-analyze not installed here")
    # verify checks that ExecStart's binary exists: point it at the installed console script
    script = installed / "bin" / "slipmon"
    assert os.access(script, os.X_OK)
    unit = tmp_path / "slipmon.service"
    unit.write_text(UNIT.read_text().replace("/opt/slipmon/bin/slipmon", str(script)))
    # a minimal good unit first: where even that does not verify cleanly, the tool cannot work here
    probe = tmp_path / "probe.service"
    probe.write_text(f"[Service]\nExecStart={script} --help\n")
    r = subprocess.run([tool, "verify", str(probe)], capture_output=True, text=True, timeout=60)
    if r.returncode != 0 or (r.stdout + r.stderr).strip():
        pytest.skip(f"systemd-analyze verify does not work here: {(r.stdout + r.stderr).strip()[:200]}")
    r = subprocess.run([tool, "verify", str(unit)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and not (r.stdout + r.stderr).strip(), r.stdout + r.stderr
    # the control: verify does report a misspelt key (so a clean run means something)
    unit.write_text(unit.read_text().replace("Restart=on-failure", "Restart=on-failure\nRestartSecs=2"))
    r = subprocess.run([tool, "verify", str(unit)], capture_output=True, text=True, timeout=60)
    assert "RestartSecs" in r.stdout + r.stderr


def _mode(p: Path) -> int:
    return stat.S_IMODE(p.stat().st_mode)


def test_make_certs_keeps_the_ca_key_apart_and_lets_the_service_group_read_its_key(tmp_path):
    out = tmp_path / "tls"
    group = grp.getgrgid(os.getgid()).gr_name        # a group this user may chgrp to (slipmon on the rover)
    env = {**os.environ, "SLIPMON_SERVICE_GROUP": group}
    env.pop("SLIPMON_CA_DIR", None)
    r = subprocess.run(["bash", str(REPO / "deploy" / "make-certs.sh"), str(out), "rover-stack"], env=env,
                       capture_output=True, text=True, timeout=60, check=True)
    ca_dir = tmp_path / "tls-ca"
    assert "keep it off the rover" in r.stdout
    assert sorted(p.name for p in out.iterdir()) == ["ca.pem", "rover-stack.key", "rover-stack.pem", "slipmon.key",
                                                     "slipmon.pem"]
    assert (ca_dir / "ca.key").is_file() and _mode(ca_dir) == 0o700 and _mode(ca_dir / "ca.key") == 0o600
    assert _mode(out / "slipmon.key") == 0o640 and (out / "slipmon.key").stat().st_gid == os.getgid()
    assert _mode(out / "rover-stack.key") == 0o600
    assert all(_mode(out / f) == 0o644 for f in ("ca.pem", "slipmon.pem", "rover-stack.pem"))
    v = subprocess.run(["openssl", "verify", "-CAfile", str(out / "ca.pem"), str(out / "slipmon.pem"),
                        str(out / "rover-stack.pem")], capture_output=True, text=True, timeout=30)
    assert v.returncode == 0, v.stdout + v.stderr
    # a later run adds a client with the same CA (the key is reused, not replaced)
    ca_key = (ca_dir / "ca.key").read_bytes()
    env["SLIPMON_SERVICE_GROUP"] = "no-such-group-slipmon-test"
    r = subprocess.run(["bash", str(REPO / "deploy" / "make-certs.sh"), str(out), "logger"], env=env,
                       capture_output=True, text=True, timeout=60, check=True)
    assert (ca_dir / "ca.key").read_bytes() == ca_key and not (out / "ca.key").exists()
    assert "chgrp no-such-group-slipmon-test" in r.stdout and _mode(out / "slipmon.key") == 0o600
    v = subprocess.run(["openssl", "verify", "-CAfile", str(out / "ca.pem"), str(out / "logger.pem")],
                       capture_output=True, text=True, timeout=30)
    assert v.returncode == 0, v.stdout + v.stderr
    # the CA key may not go where the certificates go
    env["SLIPMON_CA_DIR"] = str(out)
    r = subprocess.run(["bash", str(REPO / "deploy" / "make-certs.sh"), str(out)], env=env, capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 2 and "must not be OUT_DIR" in r.stderr
