"""The daemon with the heavy estimators wired in: VSE per camera, contact model per wheel-leg.

Whatever the VSE or the CNN do (good estimate, corrupt frame, crash), the proprioceptive
AWS flag keeps coming.
"""

import json
import math
import time

import cv2
import numpy as np
import pytest
from test_daemon import FakeClock, drive

from monitor.service.config import DaemonConfig, Keys
from monitor.service.daemon import Daemon
from monitor.service.transport import InMemoryTransport


def wait_for(pred, timeout_s=60.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.01)
    return False


def published(tr, key):
    return [json.loads(p) for k, p in list(tr.published) if k == key]


def _camera(tmp_path):
    from monitor.sim.wheel_camera import random_scene, render_wheel_image, scene_calibration
    from monitor.sinkage import calibration_to_toml

    scene = random_scene(np.random.default_rng(3), lighting=1.0, rocks="none", blur="none", geometry="paper")
    calib = tmp_path / "fl.toml"
    calib.write_text(calibration_to_toml(scene_calibration(scene)))
    ok, png = cv2.imencode(".png", render_wheel_image(scene))
    assert ok
    return scene, str(calib), png.tobytes()


def first_estimate_is_right(tr, k, png, scene):
    """Publish one frame of camera fl; its estimate comes back, usable and within 8 % of R."""
    tr.publish(k.camera("fl"), png, json.dumps({"stamp_s": 1.0}).encode())
    assert wait_for(lambda: published(tr, k.sinkage("fl")))
    est = published(tr, k.sinkage("fl"))[0]
    assert est["level"] in ("OK", "WARN") and est["stamp_s"] == 1.0, est
    assert abs(est["sinkage_m"] - scene.sinkage_m) < 0.08 * scene.wheel.radius_m


def test_vse_estimates_are_published_and_failures_never_stop_the_flag(tmp_path, monkeypatch):
    scene, calib, png = _camera(tmp_path)
    tr, clock = InMemoryTransport(), FakeClock()
    d = Daemon(DaemonConfig(cameras={"fl": calib}, workers="thread"), tr, clock=clock)   # monkeypatched below
    d.start()
    k = Keys("rover")
    try:
        first_estimate_is_right(tr, k, png, scene)
        # a corrupt frame: an ERROR estimate with a reason, and the AWS flag keeps coming
        tr.publish(k.camera("fl"), png[: len(png) // 3])
        assert wait_for(lambda: len(published(tr, k.sinkage("fl"))) == 2)
        assert published(tr, k.sinkage("fl"))[1]["level"] == "ERROR"
        # the estimator crashing outright: counted, logged, flag unaffected
        import monitor.sinkage as sinkage

        def boom(*a, **kw):
            raise RuntimeError("simulated VSE crash")

        monkeypatch.setattr(sinkage, "estimate_from_bytes", boom)
        tr.publish(k.camera("fl"), png)
        drive(d, tr, clock, n=5)
        assert wait_for(lambda: d.errors["vse"] >= 1)
        assert [s["state"] for s in published(tr, k.aws)][-1] == "GRIPPING"
        # a camera without a calibration is not subscribed to: its frames never reach the daemon
        received = d.snapshot("inputs")["inputs"]["camera"]["received"]
        tr.publish(k.camera("rr"), png)
        assert d.snapshot("inputs")["inputs"]["camera"]["received"] == received
        assert d.snapshot("inputs")["inputs"]["camera"]["rejected"] == {}
    finally:
        d.close()


@pytest.mark.parametrize("workers", ["thread", "process"])
def test_contact_estimates_per_impact(tmp_path, workers):
    from monitor.sim.impacts import ImpactSpec, simulate_impacts

    imp = simulate_impacts([ImpactSpec(mode="locked_wheel", terrain="quartz_sand", slope_rad=0.0, heading_rad=0.0,
                                       speed_m_s=0.0, load_n=40.0)], seed=1)[0]
    tr, clock = InMemoryTransport(), FakeClock()
    d = Daemon(DaemonConfig(legs=("leg0",), workers=workers), tr, clock=clock)
    d.start()
    k = Keys("rover")
    try:
        t_ft = imp.ft_t0_s + np.arange(len(imp.ft)) / imp.ft_rate_hz + 1.0
        t_imu = imp.imu_t0_s + np.arange(len(imp.imu)) / imp.imu_rate_hz + 1.0
        events = [(t, "ft", row) for t, row in zip(t_ft, imp.ft, strict=True)]
        events += [(t, "imu", row) for t, row in zip(t_imu, imp.imu, strict=True)]
        events.sort(key=lambda e: (e[0], e[1]))
        # idle samples after the impact (the sensor's own idle reading) let the segmenter close it
        t_end = float(max(t_ft[-1], t_imu[-1]))
        idle = [float(v) for v in imp.ft[0]]
        events += [(t_end + i / 200, "ft", idle) for i in range(1, 80)]
        for j, (t, what, row) in enumerate(events):
            r = [float(v) for v in row]
            msg = ({"stamp_s": t, "force_n": r[:3], "torque_nm": r[3:]} if what == "ft"
                   else {"stamp_s": t, "gyro_rad_s": r[:3], "accel_m_s2": r[3:]})
            tr.publish(k.leg("leg0", what), json.dumps(msg).encode())
            if j % 500 == 499:   # stream it: let the worker keep up, as at the real 600 samples/s
                assert wait_for(lambda: not d._legs["leg0"], 30)
        tr.publish(k.leg("leg0", "ft"), b"{not json")
        drive(d, tr, clock, n=3)
        assert wait_for(lambda: published(tr, k.contact("leg0")), 120)
        est = published(tr, k.contact("leg0"))[0]
        assert est["level"] == "OK", est
        assert math.isfinite(est["H_m"]) and abs(est["H_m"] - imp.sinkage_m) < 0.005
        assert wait_for(lambda: d.snapshot("inputs")["inputs"]["leg"]["rejected"] == {"not JSON": 1})
        assert [s["state"] for s in published(tr, k.aws)][-1] == "GRIPPING"
    finally:
        d.close()


def test_vse_in_a_child_process_survives_the_child_being_killed(tmp_path):
    """The default: the VSE runs in a child process. A child that dies (a segfault in a native
    library, an OOM kill) costs one frame, counted; the next frame restarts it; the flag never stops."""
    import os
    import signal

    scene, calib, png = _camera(tmp_path)
    tr, clock = InMemoryTransport(), FakeClock()
    d = Daemon(DaemonConfig(cameras={"fl": calib}), tr, clock=clock)
    assert d.config.workers == "process"
    d.start()
    k = Keys("rover")
    try:
        first_estimate_is_right(tr, k, png, scene)
        pid = d._vse_runner.pid
        assert pid is not None and pid != os.getpid()
        os.kill(pid, signal.SIGKILL)
        tr.publish(k.camera("fl"), png, json.dumps({"stamp_s": 2.0}).encode())
        assert wait_for(lambda: d.errors["vse"] == 1)            # the frame in flight is lost, counted
        drive(d, tr, clock, n=5)
        assert [s["state"] for s in published(tr, k.aws)][-1] == "GRIPPING"
        tr.publish(k.camera("fl"), png, json.dumps({"stamp_s": 3.0}).encode())
        assert wait_for(lambda: any(e["stamp_s"] == 3.0 for e in published(tr, k.sinkage("fl"))))
        assert d.snapshot("counters")["counters"]["estimator_restarts"] == {"vse": 1}
        assert d._vse_runner.pid != pid
    finally:
        d.close()
    assert d._vse_runner.pid is None      # closed: the child is gone


def test_a_bad_calibration_fails_at_start_in_process_mode(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[wheel]\nradius_m = -1\n")
    with pytest.raises(ValueError, match="vse estimator"):
        Daemon(DaemonConfig(cameras={"fl": str(bad)}), InMemoryTransport(), clock=FakeClock())


def test_workers_config_is_validated():
    from monitor.config import ConfigError
    from monitor.service.config import daemon_config_from_dict

    assert daemon_config_from_dict({}).workers == "process"
    cfg = daemon_config_from_dict({"workers": {"mode": "thread", "timeout_s": 2}})
    assert (cfg.workers, cfg.worker_timeout_s) == ("thread", 2.0)
    for bad, where in (({"mode": "fork"}, "workers.mode"), ({"timeout_s": 0}, "workers.timeout_s"),
                       ({"threads": 2}, "workers")):
        with pytest.raises(ConfigError, match=where):
            daemon_config_from_dict({"workers": bad})
