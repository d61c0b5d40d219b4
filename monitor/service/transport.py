"""The daemon's transport seam: a small interface, a Zenoh implementation and an in-memory twin.

This module (with the rest of ``monitor.service``) is the only place that imports zenoh.
Callbacks handed to :meth:`Transport.subscribe` run on the transport's threads: they must
only copy the payload into a bounded queue and return (no blocking, no transport calls).
Queries are answered on a dedicated thread that receives them from a channel, never
inside a zenoh callback.
"""

from __future__ import annotations

import json
import logging
import threading
from collections.abc import Callable, Mapping
from typing import Any, Protocol

from monitor.service.config import ZenohSettings

__all__ = ["Transport", "ZenohTransport", "InMemoryTransport", "zenoh_config", "Publisher", "matched"]

log = logging.getLogger(__name__)

# callback(key, payload, attachment)
SampleCallback = Callable[[str, bytes, bytes | None], None]
# handler(key, parameters) -> reply payload
QueryHandler = Callable[[str, Mapping[str, str]], bytes]
Publisher = Callable[[bytes], None]


class Transport(Protocol):
    def subscribe(self, key_expr: str, callback: SampleCallback) -> None: ...

    def publisher(self, key_expr: str) -> Publisher: ...

    def serve_queries(self, key_expr: str, handler: QueryHandler) -> None: ...

    def declare_token(self, key_expr: str) -> None: ...

    def close(self) -> None: ...


def matched(publisher: Any) -> bool:
    """Whether a zenoh publisher has matching subscribers now (its ``matching_status``; the
    package's type stub calls that a bool, it is a ``MatchingStatus``)."""
    return bool(publisher.matching_status.matching)


def zenoh_config(settings: ZenohSettings) -> Any:
    """A ``zenoh.Config`` from the settings (file first, then mode/endpoints/scouting on top)."""
    import zenoh

    conf = zenoh.Config.from_file(settings.config_file) if settings.config_file else zenoh.Config()
    conf.insert_json5("mode", json.dumps(settings.mode))
    conf.insert_json5("listen/endpoints", json.dumps(list(settings.listen)))
    conf.insert_json5("connect/endpoints", json.dumps(list(settings.connect)))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(settings.multicast_scouting))
    if not settings.multicast_scouting:
        conf.insert_json5("scouting/gossip/enabled", "false")
    return conf


class ZenohTransport:
    """One zenoh session; every declaration is undeclared and the session closed by :meth:`close`."""

    def __init__(self, settings: ZenohSettings) -> None:
        import zenoh

        self._zenoh = zenoh
        self.session = zenoh.open(zenoh_config(settings))
        self._entities: list[Any] = []
        self._threads: list[threading.Thread] = []
        self._closed = threading.Event()
        self._lock = threading.Lock()

    def subscribe(self, key_expr: str, callback: SampleCallback) -> None:
        def on_sample(sample: Any) -> None:
            try:
                att = sample.attachment
                callback(str(sample.key_expr), sample.payload.to_bytes(), att.to_bytes() if att is not None else None)
            except Exception:  # a callback must never raise into zenoh
                log.exception("subscriber callback failed on %s", key_expr)

        self._entities.append(self.session.declare_subscriber(key_expr, on_sample))

    def publisher(self, key_expr: str) -> Publisher:
        pub = self.session.declare_publisher(key_expr, encoding=self._zenoh.Encoding.APPLICATION_JSON)
        self._entities.append(pub)

        def put(payload: bytes, pub: Any = pub) -> None:
            if not self._closed.is_set():
                pub.put(payload)

        return put

    def serve_queries(self, key_expr: str, handler: QueryHandler) -> None:
        import queue

        pending: queue.Queue[Any] = queue.Queue(maxsize=64)

        def on_query(query: Any) -> None:      # zenoh thread: only hand the query over
            try:
                pending.put_nowait(query)
            except queue.Full:
                log.warning("status queries arrive faster than they are answered; one dropped")

        self._entities.append(self.session.declare_queryable(key_expr, on_query))

        def serve() -> None:
            while not self._closed.is_set():
                try:
                    query = pending.get(timeout=0.05)
                except queue.Empty:
                    continue
                try:
                    params = {k: v for k, v in query.parameters}
                    query.reply(key_expr, handler(str(query.key_expr), params),
                                encoding=self._zenoh.Encoding.APPLICATION_JSON)
                except Exception as e:
                    log.warning("status query failed: %s", e)
                    try:
                        query.reply_err(json.dumps({"error": str(e)}))
                    except Exception:
                        pass
                finally:
                    query.drop()

        t = threading.Thread(target=serve, name=f"queryable:{key_expr}", daemon=True)
        t.start()
        self._threads.append(t)

    def declare_token(self, key_expr: str) -> None:
        self._entities.append(self.session.liveliness().declare_token(key_expr))

    def close(self) -> None:
        with self._lock:
            if self._closed.is_set():
                return
            self._closed.set()
            for e in reversed(self._entities):
                try:
                    e.undeclare()
                except Exception:
                    pass
            self._entities.clear()
            self.session.close()  # type: ignore[no-untyped-call]  # (zenoh's stub has no annotations)
        for t in self._threads:
            t.join(timeout=1.0)


class InMemoryTransport:
    """In-process twin of :class:`ZenohTransport` for unit tests: same interface, no network.

    ``publish(key, payload)`` delivers to matching subscribers synchronously; ``query()``
    calls the handler; ``published`` records every put of the code under test.
    """

    def __init__(self) -> None:
        self._subs: list[tuple[str, SampleCallback]] = []
        self._queries: dict[str, QueryHandler] = {}
        self.tokens: list[str] = []
        self.published: list[tuple[str, bytes]] = []
        self.closed = False
        self._lock = threading.Lock()

    @staticmethod
    def _matches(pattern: str, key: str) -> bool:
        p, k = pattern.split("/"), key.split("/")
        if "**" in p:
            i = p.index("**")
            return InMemoryTransport._matches("/".join(p[:i]), "/".join(k[:i])) if i else True
        return len(p) == len(k) and all(a in ("*", b) for a, b in zip(p, k, strict=True))

    def subscribe(self, key_expr: str, callback: SampleCallback) -> None:
        self._subs.append((key_expr, callback))

    def publisher(self, key_expr: str) -> Publisher:
        def put(payload: bytes) -> None:
            with self._lock:
                self.published.append((key_expr, payload))
            self.publish(key_expr, payload)

        return put

    def publish(self, key: str, payload: bytes, attachment: bytes | None = None) -> None:
        for pattern, cb in list(self._subs):
            if self._matches(pattern, key):
                cb(key, payload, attachment)

    def serve_queries(self, key_expr: str, handler: QueryHandler) -> None:
        self._queries[key_expr] = handler

    def query(self, key_expr: str, params: Mapping[str, str] | None = None) -> bytes:
        return self._queries[key_expr](key_expr, dict(params or {}))

    def declare_token(self, key_expr: str) -> None:
        self.tokens.append(key_expr)

    def close(self) -> None:
        self.closed = True
