"""Heavy estimators (VSE per camera, contact CNN per wheel-leg) off the daemon's process.

The proprioceptive path (wheel states and IMU to the AWS flag) must never wait for the
visual sinkage estimator or the CNN. Threads are not enough for that in CPython: OpenCV
and torch release the GIL in their kernels, but the Python around them (ring tracking,
segmentation, feature assembly) holds it, and every millisecond it holds the GIL is a
millisecond the main loop cannot run. :class:`EstimatorProcess` runs one estimator in a
child process (``spawn``: the parent has Zenoh's threads, which ``fork`` must not copy)
and talks to it over a pipe:

* one request at a time, from one daemon worker thread, which blocks (GIL released) until
  the answer comes or ``timeout_s`` passes;
* a child that dies (a segfault in a native library, an out-of-memory kill) or hangs is
  killed, counted in :attr:`EstimatorProcess.restarts` and started again on the next
  request: one bad input never takes the daemon down and never stops the AWS flag;
* the child never touches Zenoh, files after start-up, or the clock.

:class:`InlineEstimator` is the in-process twin with the same interface (``thread`` mode:
tests that monkeypatch an estimator, and platforms without ``spawn``).

The request functions live at module level so that the child can import them.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import threading
import time
from collections.abc import Callable
from multiprocessing.connection import Connection
from typing import Any, Protocol

__all__ = ["Estimator", "EstimatorProcess", "InlineEstimator", "EstimatorCrashed", "StartCancelled",
           "vse_factory", "contact_factory"]

log = logging.getLogger(__name__)

# A factory builds the estimator function in the process that runs it: (request) -> reply dict.
Handler = Callable[[Any], dict[str, Any]]


class EstimatorCrashed(RuntimeError):
    """The estimator's process died or did not answer in time (it is restarted)."""


class StartCancelled(EstimatorCrashed):
    """The stop event was set while the estimator's process was starting (it was killed)."""


class Estimator(Protocol):
    restarts: int

    def request(self, payload: Any) -> dict[str, Any]: ...

    def close(self) -> None: ...


# ----------------------------------------------------------------------------- estimator factories


def vse_factory(calibrations: dict[str, str]) -> Handler:
    """The VSE for each camera: request ``(wheel, image_bytes)`` -> the estimate's dict."""
    import monitor.sinkage as sinkage

    calibs = {wheel: sinkage.load_calibration(path) for wheel, path in calibrations.items()}
    for calib in calibs.values():
        sinkage.VisualSinkageEstimator(calib)   # a bad calibration fails at start-up, not per frame

    def handle(req: Any) -> dict[str, Any]:
        wheel, payload = req
        est: Any = sinkage.estimate_from_bytes(payload, calibs[wheel])
        return dict(est.to_dict())

    return handle


def contact_factory(checkpoint: str | None) -> Handler:
    """The contact CNN: request ``(ft, imu, ft_t_s, imu_t_s)`` arrays -> the estimate's dict."""
    from monitor.contact.estimator import ContactEstimator

    estimator = ContactEstimator(checkpoint)

    def handle(req: Any) -> dict[str, Any]:
        ft, imu, ft_t, imu_t = req
        return dict(estimator.predict(ft, imu, ft_t, imu_t).to_dict())

    return handle


FACTORIES: dict[str, Callable[..., Handler]] = {"vse": vse_factory, "contact": contact_factory}


def _serve(conn: Connection, kind: str, args: tuple[Any, ...], threads: int) -> None:
    """Child process main: build the estimator, then answer requests until the pipe closes."""
    try:
        import cv2

        cv2.setNumThreads(threads)
    except ImportError:  # pragma: no cover - opencv is a dependency
        pass
    if kind == "contact":
        import torch

        torch.set_num_threads(threads)
    try:
        handle = FACTORIES[kind](*args)
    except Exception as e:  # configuration errors travel back as the first message
        conn.send(("init-error", f"{type(e).__name__}: {e}"))
        return
    conn.send(("ready", None))
    while True:
        try:
            req = conn.recv()
        except (EOFError, OSError):
            return
        try:
            conn.send(("ok", handle(req)))
        except Exception as e:
            conn.send(("error", f"{type(e).__name__}: {e}"))


# ----------------------------------------------------------------------------- the two runners


class EstimatorProcess:
    """One estimator in a child process (see the module docstring).

    Parameters
    ----------
    kind : ``"vse"`` or ``"contact"`` (a key of :data:`FACTORIES`).
    args : arguments of the factory (picklable: paths, not objects).
    timeout_s : longest wait for one answer before the child is declared hung and killed.
    start_timeout_s : longest wait for the child to build its estimator (imports, model load).
    threads : OpenCV / torch threads in the child (1: one core for the estimator, the other
        for the proprioceptive path on a two-core computer).
    stop : the daemon's stop event: a start (imports, model load: seconds) waiting for the
        child gives up within 0.1 s of it being set (:class:`StartCancelled`), so SIGINT/SIGTERM
        during start-up end the daemon at once.
    """

    def __init__(self, kind: str, args: tuple[Any, ...], timeout_s: float = 5.0,
                 start_timeout_s: float = 120.0, threads: int = 1, stop: threading.Event | None = None) -> None:
        if kind not in FACTORIES:
            raise ValueError(f"unknown estimator kind {kind!r}")
        self.kind, self.args = kind, args
        self.timeout_s, self.start_timeout_s, self.threads = timeout_s, start_timeout_s, threads
        self.restarts = 0
        self._ctx = mp.get_context("spawn")
        self._proc: Any = None
        self._conn: Connection | None = None
        self._lock = threading.Lock()
        self._closed = False
        self._stop = stop
        self._start()

    @property
    def pid(self) -> int | None:
        return None if self._proc is None else int(self._proc.pid)

    def _start(self) -> None:
        parent, child = self._ctx.Pipe(duplex=True)
        proc = self._ctx.Process(target=_serve, args=(child, self.kind, self.args, self.threads),
                                 name=f"slipmon-{self.kind}", daemon=True)
        proc.start()
        child.close()
        deadline = time.monotonic() + self.start_timeout_s
        while not parent.poll(0.1):
            stopping = self._stop is not None and self._stop.is_set()
            if not proc.is_alive() or time.monotonic() > deadline or self._closed or stopping:
                proc.kill()
                proc.join(1.0)
                parent.close()
                if stopping:
                    raise StartCancelled(f"{self.kind} estimator start cancelled: stop requested")
                raise EstimatorCrashed(f"{self.kind} estimator process did not start")
        try:
            status, detail = parent.recv()
        except (EOFError, OSError) as e:
            proc.kill()
            raise EstimatorCrashed(f"{self.kind} estimator process died at start-up") from e
        if status != "ready":
            proc.join(1.0)
            parent.close()
            raise ValueError(f"{self.kind} estimator: {detail}")   # a configuration error: do not retry
        self._proc, self._conn = proc, parent

    def _kill(self) -> None:
        if self._proc is not None:
            self._proc.kill()
            self._proc.join(1.0)
        if self._conn is not None:
            self._conn.close()
        self._proc, self._conn = None, None

    def request(self, payload: Any) -> dict[str, Any]:
        """Send one request and wait for its answer.

        Raises
        ------
        EstimatorCrashed : the child died or hung (it is killed; the next request restarts it).
        RuntimeError : the estimator raised (the child keeps running).
        """
        with self._lock:
            if self._closed:
                raise EstimatorCrashed(f"{self.kind} estimator closed")
            if self._conn is None:
                self.restarts += 1
                log.warning("restarting the %s estimator process", self.kind)
                self._start()
            conn = self._conn
            assert conn is not None
            try:
                conn.send(payload)
                if not conn.poll(self.timeout_s):
                    raise TimeoutError(f"no answer in {self.timeout_s} s")
                status, detail = conn.recv()
            except (EOFError, OSError, TimeoutError) as e:
                self._kill()
                raise EstimatorCrashed(f"{self.kind} estimator process lost ({type(e).__name__}: {e})") from e
        if status != "ok":
            raise RuntimeError(detail)
        return detail  # type: ignore[no-any-return]

    def close(self) -> None:
        """Stop the child (idempotent, bounded: it is killed, not asked)."""
        self._closed = True
        proc = self._proc
        if proc is not None:
            proc.kill()        # a request waiting on the pipe sees EOF at once
        with self._lock:
            self._kill()


class InlineEstimator:
    """The same interface, in the calling thread (``thread`` mode)."""

    def __init__(self, kind: str, args: tuple[Any, ...]) -> None:
        self.kind = kind
        self.restarts = 0
        self._handle = FACTORIES[kind](*args)

    def request(self, payload: Any) -> dict[str, Any]:
        return self._handle(payload)

    def close(self) -> None:
        pass
