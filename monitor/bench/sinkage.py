"""Visual sinkage estimator speed: frames/s on ONE core for 640x480 images, against baselines.

Run: ``python -m monitor.bench.sinkage [--frames 8] [--seconds 3] [--core N]`` (or
``slipmon bench sinkage``). The process is pinned to one core (``os.sched_setaffinity``) and
OpenCV to one thread; rates are wall clock, end to end (decode excluded from the headline,
the estimate included), with the process CPU time per frame next to them (a fair figure when
other jobs share the machine; the load average is reported). Baselines measured in the same
run over the same frames: the paper's method (``method = "edges"``: the same ROI resampling,
then per-line edge counting) and one plain OpenCV pass (BGR->grey plus a 5x5 Gaussian blur of
the whole frame).
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable
from typing import Any

from monitor.argtypes import positive_float, positive_int

__all__ = ["add_arguments", "run", "main"]


def _rate(fn: Callable[[Any], Any], frames: list[Any], seconds: float) -> tuple[float, float]:
    """Frames per second of ``fn`` cycling over ``frames``: (wall clock, process CPU time), best of 3.

    The CPU-time rate is what one core delivers when the machine is shared with other work.
    """
    best_wall = best_cpu = 0.0
    for _ in range(3):
        n = 0
        t0, c0 = time.perf_counter(), time.process_time()
        while True:
            for f in frames:
                fn(f)
            n += len(frames)
            dt = time.perf_counter() - t0
            if dt >= seconds / 3:
                break
        dc = max(time.process_time() - c0, 1e-9)
        best_wall = max(best_wall, n / dt)
        best_cpu = max(best_cpu, n / dc)
    return best_wall, best_cpu


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--frames", type=positive_int, default=8, help="distinct rendered frames (default 8)")
    p.add_argument("--seconds", type=positive_float, default=3.0, help="time per measurement (default 3)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--core", type=int, default=None, help="CPU core to pin to (default: the last allowed)")
    p.add_argument("--json", action="store_true")


def run(args: argparse.Namespace) -> int:
    import cv2
    import numpy as np

    from monitor.sim.wheel_camera import random_scene, render_wheel_image, scene_calibration
    from monitor.sinkage.estimator import VisualSinkageEstimator, estimate_from_bytes

    if args.frames < 1 or args.seconds <= 0:
        raise ValueError("--frames must be >= 1 and --seconds > 0")
    import os

    allowed = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    core = args.core if args.core is not None else (allowed[-1] if allowed else None)
    if core is not None and hasattr(os, "sched_setaffinity"):
        if allowed and core not in allowed:
            raise ValueError(f"--core {core}: not one of the allowed cores {allowed}")
        os.sched_setaffinity(0, {core})
    cv2.setNumThreads(1)
    try:
        import threadpoolctl

        threadpoolctl.threadpool_limits(1)
    except ImportError:
        pass
    rng = np.random.default_rng(args.seed)
    scene = random_scene(rng, lighting=1.0, rocks="rocks", blur="sharp", geometry="paper")
    calib = scene_calibration(scene)
    frames = []
    for i in range(args.frames):
        sc = random_scene(rng, geometry="paper")
        # same camera and wheel for every frame (one calibration), different soil/light
        sc = type(sc)(wheel=scene.wheel, camera=scene.camera, soil=sc.soil, imaging=sc.imaging, seed=1000 + i)
        frames.append(render_wheel_image(sc))
    t0 = time.perf_counter()
    est = VisualSinkageEstimator(calib)
    build_ms = (time.perf_counter() - t0) * 1e3
    paper = VisualSinkageEstimator(calib.with_settings(method="edges"))
    pngs = [cv2.imencode(".png", f)[1].tobytes() for f in frames]
    jpgs = [cv2.imencode(".jpg", f, [cv2.IMWRITE_JPEG_QUALITY, 90])[1].tobytes() for f in frames]

    def baseline(f: Any) -> Any:
        return cv2.GaussianBlur(cv2.cvtColor(f, cv2.COLOR_BGR2GRAY), (5, 5), 0)

    load0 = os.getloadavg() if hasattr(os, "getloadavg") else (float("nan"),) * 3
    vse, vse_c = _rate(est.estimate, frames, args.seconds)
    pap, pap_c = _rate(paper.estimate, frames, args.seconds)
    base, base_c = _rate(baseline, frames, args.seconds)
    vse_jpg, vse_jpg_c = _rate(lambda b: estimate_from_bytes(b, calib), jpgs, args.seconds)
    vse_png, vse_png_c = _rate(lambda b: estimate_from_bytes(b, calib), pngs, args.seconds)
    load1 = os.getloadavg() if hasattr(os, "getloadavg") else (float("nan"),) * 3
    ncpu = len(allowed) if allowed else os.cpu_count()
    h, w = frames[0].shape[:2]
    res = {
        "core": core,
        "cpus_on_machine": ncpu,
        "load_average_1min_before_after": [load0[0], load1[0]],
        "image": f"{w}x{h} BGR",
        "frames": len(frames),
        "threads": 1,
        "vse_frames_per_s": vse,
        "vse_frames_per_cpu_s": vse_c,
        "vse_ms_per_frame": 1e3 / vse,
        "vse_cpu_ms_per_frame": 1e3 / vse_c,
        "paper_edges_frames_per_s": pap,
        "paper_edges_frames_per_cpu_s": pap_c,
        "ratio_vse_to_paper_time": pap / vse,
        "ratio_vse_to_paper_cpu_time": pap_c / vse_c,
        "baseline_frames_per_s": base,
        "baseline_frames_per_cpu_s": base_c,
        "baseline": "cvtColor(BGR2GRAY) + GaussianBlur 5x5, full frame",
        "ratio_vse_to_baseline_time": base / vse,
        "ratio_vse_to_baseline_cpu_time": base_c / vse_c,
        "from_jpeg_bytes_frames_per_s": vse_jpg,
        "from_jpeg_bytes_frames_per_cpu_s": vse_jpg_c,
        "from_png_bytes_frames_per_s": vse_png,
        "from_png_bytes_frames_per_cpu_s": vse_png_c,
        "estimator_build_ms": build_ms,
        "lines": int(est.n_all),
        "samples_per_line": int(est.radii_m.size),
    }
    if args.json:
        print(json.dumps(res, indent=1))
    else:
        print(
            f"VSE on {w}x{h} BGR frames, pinned to core {core}, one thread, {len(frames)} distinct "
            f"frames (wall / CPU-time rates); load average {load0[0]:.2f} -> {load1[0]:.2f} on {ncpu} cores"
        )
        print(
            f"  estimate (decode excluded): {vse:8.1f} / {vse_c:8.1f} frames/s  "
            f"({1e3 / vse:.2f} ms wall, {1e3 / vse_c:.2f} ms CPU per frame)"
        )
        print(f"  paper's edge method:        {pap:8.1f} / {pap_c:8.1f} frames/s")
        print(f"  -> VSE costs {pap / vse:.2f}x (wall) / {pap_c / vse_c:.2f}x (CPU) the paper's method")
        print(f"  baseline cv2 grey+blur:     {base:8.1f} / {base_c:8.1f} frames/s")
        print(f"  -> VSE costs {base / vse:.1f}x (wall) / {base_c / vse_c:.1f}x (CPU) the baseline pass")
        print(f"  estimate_from_bytes JPEG:   {vse_jpg:8.1f} / {vse_jpg_c:8.1f} frames/s  (decode included)")
        print(f"  estimate_from_bytes PNG:    {vse_png:8.1f} / {vse_png_c:8.1f} frames/s  (decode included)")
        print(
            f"  one-time estimator build (maps): {build_ms:.1f} ms; "
            f"{est.n_all} lines x {est.radii_m.size} samples"
        )
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m monitor.bench.sinkage", description=(__doc__ or "").splitlines()[0]
    )
    add_arguments(p)
    return run(p.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
