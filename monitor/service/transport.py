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
import re
import threading
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, Protocol

from monitor.config import ConfigError
from monitor.service.config import (
    DEFAULT_CONNECT,
    DEFAULT_LISTEN,
    DEFAULT_MODE,
    DEFAULT_MULTICAST_SCOUTING,
    ZenohSettings,
)

__all__ = ["Transport", "ZenohTransport", "InMemoryTransport", "zenoh_config", "Publisher", "matched", "open_session",
           "tls_mismatch", "ZenohError", "zenoh_error_message", "listen_endpoints"]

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


_ZENOH_LOCATION = re.compile(r"\s+at\s+\S+\.rs:\d+\.?")


def zenoh_error_message(e: BaseException) -> str:
    """One readable line from a zenoh error (drops zenoh's Rust source locations)."""
    text = _ZENOH_LOCATION.sub("", str(e)).strip()
    m = re.search(r'msg: "(.*?)"', text)          # Json5Err(Message { msg: "...", ... })
    if m:
        text = m.group(1).replace('\\"', '"')
    return " ".join(text.split()) or type(e).__name__


def zenoh_config(settings: ZenohSettings) -> Any:
    """A ``zenoh.Config`` from the settings: the file first, then what the settings set on top.

    A field the settings leave unset (``None``) keeps the file's value; where the file does
    not set it either (it is at zenoh's own default: no mode, per-mode listen endpoints,
    multicast scouting unset), the project default applies (peer, ``tcp/127.0.0.1:7447``, no
    connect, multicast scouting and gossip off), so a partial file (e.g. only TLS) still
    exposes nothing beyond loopback. Raises :class:`~monitor.config.ConfigError` for an
    unreadable file or a bad endpoint.
    """
    import zenoh

    where = ""
    try:
        zenoh_default = zenoh.Config()
        if settings.config_file:
            if not Path(settings.config_file).is_file():
                raise ConfigError(f"zenoh config file {settings.config_file}: no such file")
            conf = zenoh.Config.from_file(settings.config_file)
        else:
            conf = zenoh.Config()

        def unset(key: str) -> bool:   # the file leaves it at zenoh's default
            return bool(conf.get_json(key) == zenoh_default.get_json(key))

        def choose(value: Any, key: str, default: Any) -> Any:
            if value is not None:
                return value
            return default if unset(key) else None

        mode = choose(settings.mode, "mode", DEFAULT_MODE)
        effective_mode = mode if mode is not None else json.loads(conf.get_json("mode"))
        # a client listens on nothing unless told to (zenoh's default for clients too)
        listen = choose(settings.listen, "listen/endpoints", () if effective_mode == "client" else DEFAULT_LISTEN)
        connect = choose(settings.connect, "connect/endpoints", DEFAULT_CONNECT)
        multicast = choose(settings.multicast_scouting, "scouting/multicast/enabled", DEFAULT_MULTICAST_SCOUTING)
        gossip_unset = unset("scouting/gossip/enabled")
        for name, key, value in (("mode", "mode", mode), ("listen", "listen/endpoints", listen),
                                 ("connect", "connect/endpoints", connect),
                                 ("multicast_scouting", "scouting/multicast/enabled", multicast)):
            where = name
            if value is not None:
                conf.insert_json5(key, json.dumps(list(value) if isinstance(value, tuple) else value))
        if multicast is False and (settings.multicast_scouting is not None or gossip_unset):
            where = "multicast_scouting"
            conf.insert_json5("scouting/gossip/enabled", "false")
    except zenoh.ZError as e:
        src = f" (with {settings.config_file})" if settings.config_file else ""
        if settings.config_file and not where:
            raise ConfigError(f"zenoh config file {settings.config_file}: {zenoh_error_message(e)}") from None
        raise ConfigError(f"zenoh {where}{src}: {zenoh_error_message(e)}") from None
    return conf


def tls_mismatch(settings: ZenohSettings) -> str | None:
    """A warning when the zenoh config file sets up TLS but the session listens and connects on
    no ``tls/`` endpoint (e.g. the file named next to a ``tcp/`` listen in the TOML): traffic
    would then go in the clear, unauthenticated. None when consistent or without a file."""
    import zenoh

    if not settings.config_file:
        return None
    conf = zenoh_config(settings)
    if conf.get_json("transport/link/tls") == zenoh.Config().get_json("transport/link/tls"):
        return None
    endpoints = listen_endpoints(settings)
    connect = json.loads(conf.get_json("connect/endpoints"))
    if isinstance(connect, dict):
        connect = connect.get(settings.mode or DEFAULT_MODE, [])
    endpoints += [str(e) for e in connect] if isinstance(connect, list) else []
    if any(e.startswith("tls/") for e in endpoints):
        return None
    return (f"zenoh config file {settings.config_file} configures TLS, but the session uses no tls/ endpoint "
            f"({', '.join(endpoints) or 'none'}): its traffic is neither encrypted nor authenticated "
            "(set tls/ endpoints, e.g. configs/daemon-tls.toml)")


def listen_endpoints(settings: ZenohSettings) -> list[str]:
    """The endpoints a session on ``settings`` listens on (as resolved by :func:`zenoh_config`)."""
    v = json.loads(zenoh_config(settings).get_json("listen/endpoints"))
    if isinstance(v, dict):   # zenoh's per-mode form
        v = v.get(settings.mode or DEFAULT_MODE, [])
    return [str(e) for e in v] if isinstance(v, list) else []


def open_session(settings: ZenohSettings) -> Any:
    """``zenoh.open`` on the settings; a zenoh failure (port in use, no router to connect
    to in client mode, ...) raises :class:`ZenohError` with one readable line."""
    import zenoh

    conf = zenoh_config(settings)
    try:
        return zenoh.open(conf)
    except zenoh.ZError as e:
        raise ZenohError(f"cannot open the zenoh session: {zenoh_error_message(e)}") from None


class ZenohError(OSError):
    """A zenoh operation failed (the message is one line, without zenoh's source locations)."""


class ZenohTransport:
    """One zenoh session; every declaration is undeclared and the session closed by :meth:`close`."""

    def __init__(self, settings: ZenohSettings) -> None:
        import zenoh

        self._zenoh = zenoh
        self.session = open_session(settings)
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
            self.session.close()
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
