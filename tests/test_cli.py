"""The CLI, called in-process (main(argv) -> int) and once as a subprocess."""

import io
import json
import subprocess
import sys
from contextlib import redirect_stdout

from monitor.cli import main
from monitor.demo import run_demo


def test_demo_prints_live_flags_and_a_summary():
    # the default: the world simulator's 12 deg tilt platform (33 s flat, then the slope)
    buf = io.StringIO()
    assert run_demo(duration_s=45.0, out=buf) == 0
    text = buf.getvalue()
    assert "world scenario slope_12deg" in text.splitlines()[0]
    assert "GRIPPING" in text and "SLIPPING" in text
    assert "summary: AWS correctly flagged" in text
    # the compact built-in drive is still there on request
    buf = io.StringIO()
    assert run_demo(duration_s=45.0, out=buf, scenario="builtin") == 0
    text = buf.getvalue()
    assert "built-in drive" in text.splitlines()[0] and "GRIPPING" in text and "summary:" in text


def test_rover_command_json(capsys):
    assert main(["rover", "husky", "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["indicators"]["encoder"]["applicable"] is False
    assert set(info["indicators"]["current"]["i_max_a"]) == {"left", "right"}


def test_bad_config_is_one_line_exit_2(capsys):
    assert main(["rover", "no_such_rover"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "unknown rover config" in err and "Traceback" not in err


def test_bad_argument_value_exit_2(capsys):
    assert main(["demo", "--duration", "-5"]) == 2
    assert "--duration" in capsys.readouterr().err


def test_python_dash_m_monitor_help():
    r = subprocess.run([sys.executable, "-m", "monitor", "--help"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and "demo" in r.stdout


def test_bench_fuzzy_small_run():
    buf = io.StringIO()
    with redirect_stdout(buf):
        rc = main(["bench", "fuzzy", "--batch", "2000", "--reference", "20", "--repeat", "1", "--json"])
    assert rc == 0  # exit 0 only if compiled and skfuzzy agree to 1e-6
    rows = json.loads(buf.getvalue())
    assert {r["system"] for r in rows} == {"encoder (Table I)", "gyro (Table II)"}


def test_command_index_matches_what_modules_register():
    import argparse
    import importlib

    from monitor.cli import COMMAND_INDEX, COMMAND_MODULES

    seen = {}
    for m in COMMAND_MODULES:
        p = argparse.ArgumentParser()
        sub = p.add_subparsers()
        importlib.import_module(m).register(sub)
        for name in sub.choices:
            seen[name] = m
    assert seen == COMMAND_INDEX
