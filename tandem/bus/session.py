"""The Zenoh bus: session configuration, typed publish and subscribe, liveliness.

One process's session is a router (the coordinator's, or the run's host): Zenoh peers do not relay for each
other, so a hub must be a router (docs/libraries.md). Every other process connects to it as a client. Multicast and
gossip scouting are off: endpoints are explicit (loopback by default), so a test cell never meets a lab's.
A killed process's liveliness token vanishes within milliseconds (its sockets close); a frozen one's when the
link lease (3 s) expires. 1 s was tried first: under heavy CPU contention a daemon's session missed its
keep-alives and the task aborted on a robot that was alive.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import socket
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import zenoh

from messages.codec import Decoder, Versioned, encode
from messages.limits import max_rate
from tandem.bus.rate_gate import RateGate
from tandem.bus.security import KEYS_ENV, BusSecurity, SecurityError, credentials_from_environment
from tandem.errors import UsageError

_log = logging.getLogger(__name__)
M = TypeVar("M", bound=Versioned)

LOOPBACK_ANY_PORT = "tcp/127.0.0.1:0"


CLOSE_TIMEOUT_S = 10.0
"""The longest `Bus.close` waits for Zenoh to close its session [s]."""


@dataclass(frozen=True)
class BusConfig:
    """Where a session listens and what it connects to.

    Attributes:
        mode: `router` for the hub, `client` for the others (`peer` for a full mesh).
        listen: endpoints to listen on (`tcp/127.0.0.1:0` picks a free port).
        connect: endpoints to connect to.
        lease_ms: link lease [ms]: how soon a silent (frozen) peer is declared gone.
        block: publishers wait instead of dropping under congestion (replay: nothing lost; never the control
            path, where a slow subscriber would hold up commands).
        security: credentials, certificates and (a router's) access control; None: none (a session started by
            hand, on a bus without authentication).
        adminspace: serve Zenoh's admin space (`@/**`: the session's links and configuration). Off unless
            asked for: it tells anyone connected what the cell looks like.
    """

    mode: str = "client"
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    lease_ms: int = 3000
    block: bool = False
    security: BusSecurity | None = None
    adminspace: bool = False

    def zenoh_config(self) -> zenoh.Config:
        """The Zenoh configuration."""
        if self.mode not in {"router", "client", "peer"}:
            msg = f"bus mode must be router, client or peer, got {self.mode!r}"
            raise ValueError(msg)
        cfg = zenoh.Config()
        cfg.insert_json5("mode", json.dumps(self.mode))
        cfg.insert_json5("scouting/multicast/enabled", "false")
        cfg.insert_json5("scouting/gossip/enabled", "false")
        cfg.insert_json5("listen/endpoints", json.dumps(list(self.listen)))
        cfg.insert_json5("connect/endpoints", json.dumps(list(self.connect)))
        cfg.insert_json5("transport/link/tx/lease", str(self.lease_ms))
        cfg.insert_json5("adminspace/enabled", "true" if self.adminspace else "false")
        if self.security is not None:
            self.security.insert_into(cfg)
        return cfg


class Bus:
    """A Zenoh session with typed helpers; closes everything it declared."""

    def __init__(self, config: BusConfig) -> None:
        self.session, self.config = _open(config)
        self._publishers: dict[str, Any] = {}
        self._declared: list[Any] = []
        self._lock = threading.Lock()
        self.decoders: list[Decoder] = []
        self.gates: list[RateGate] = []  # each subscription's rate limit per key (`tandem.bus.rate_gate`)
        self.closed = False

    def locators(self) -> list[str]:
        """The endpoints this session listens on (a port 0 was replaced by a free port when it opened).

        Without the admin space these are the configured endpoints; with it, what the session reports (a host
        of 0.0.0.0 then shows as each address it listens on).
        """
        if not self.config.adminspace:
            if not self.config.listen:
                msg = "this Zenoh session listens on no endpoint"
                raise RuntimeError(msg)
            return list(self.config.listen)
        for reply in self.session.get(f"@/{self.session.zid()}/{self.config.mode}", timeout=2.0):
            if reply.ok is None:
                continue
            try:
                info = json.loads(reply.ok.payload.to_string())
            except ValueError:
                continue
            if isinstance(info, dict) and "locators" in info:
                return [str(loc) for loc in info["locators"]]
        msg = "the Zenoh session reported no locators"
        raise RuntimeError(msg)

    def publish(self, key: str, message: Versioned) -> None:
        """Publish `message` (JSON) on `key`."""
        self.publish_raw(key, encode(message))

    def publish_raw(self, key: str, payload: bytes) -> None:
        """Publish pre-encoded bytes on `key` (nothing once the bus is closing: callbacks may still fire)."""
        if self.closed:
            return
        try:
            with self._lock:
                pub = self._publishers.get(key)
                if pub is None:
                    # Zenoh's default (drop under congestion), not BLOCK: with BLOCK a slow subscriber anywhere
                    # (a Python callback waiting for its process's GIL) held up the publishers, and a daemon's
                    # commands with them (99th percentile 56 ms). Replay reports inputs a log lacks.
                    cc = zenoh.CongestionControl.BLOCK if self.config.block else zenoh.CongestionControl.DROP
                    pub = self.session.declare_publisher(key, congestion_control=cc)
                    self._publishers[key] = pub
            pub.put(payload)
        except zenoh.ZError:
            # Lost the race with close() (another thread's): the message had nowhere to go anyway.
            if not self._closing():
                raise

    def _closing(self) -> bool:
        return self.closed

    def subscribe(self, key: str, cls: type[M], callback: Callable[[str, M], None]) -> Decoder:
        """Call `callback(key, message)` for every valid `cls` on `key`; malformed ones are counted, not raised.

        Returns:
            The decoder, whose counters tell how many messages were accepted and rejected.
        """
        decoder = Decoder(cls)
        self.decoders.append(decoder)
        gate = RateGate(*max_rate(cls.__name__), time.monotonic)
        self.gates.append(gate)

        # A key without wildcards is the key of every sample it matches: no per-sample `str(sample.key_expr)`
        # (tracker frames come at 100 a sim second).
        exact = key if not any(c in key for c in "*$") else None

        def on_sample(sample: zenoh.Sample) -> None:
            where = str(sample.key_expr) if exact is None else exact
            if not gate.take(where):
                decoder.rejected["rate"] += 1
                if decoder.rejected["rate"] == 1:  # loud once: a flooding peer must not flood the log
                    _log.warning("%s on %s: more than %g a second, refused (counted)", cls.__name__, where, gate.rate)
                return
            self._deliver(sample, decoder, callback, key, where)

        self._declared.append(self.session.declare_subscriber(key, on_sample))
        return decoder

    def _deliver(
        self,
        sample: zenoh.Sample,
        decoder: Decoder,
        callback: Callable[[str, Any], None],
        key: str,
        exact: str | None = None,
    ) -> None:
        """Decode `sample` and hand it to `callback`; on a Zenoh thread, so nothing may escape."""
        if self.closed:
            return
        try:
            message = decoder(sample.payload.to_bytes())
        except Exception:  # the decoder counts what it rejects; anything else is a bug, logged, never raised here
            _log.exception("decoding a sample on %s failed", key)
            return
        if message is None:
            return
        try:
            callback(str(sample.key_expr) if exact is None else exact, message)
        except Exception:  # a handler's bug must not kill Zenoh's callback thread silently
            _log.exception("handler for %s failed", key)

    def subscribe_raw(self, key: str, callback: Callable[[zenoh.Sample], None]) -> None:
        """Call `callback(sample)` for every sample on `key` (the recorder's view)."""
        self._declared.append(self.session.declare_subscriber(key, callback))

    def serve(self, key: str, answer: Callable[[], Versioned]) -> None:
        """Answer every query on `key` with `answer()` (a queryable, for the life of the session).

        What a process that starts later needs at once (the scenario digest) is then one `query` away, instead
        of waiting for the next periodic publication.
        """

        def on_query(query: zenoh.Query) -> None:
            if self.closed:
                return
            try:
                query.reply(key, encode(answer()))
            except zenoh.ZError:
                # The querier or this session went away meanwhile: nobody is left to answer.
                _log.debug("reply on %s failed", key, exc_info=True)

        self._declared.append(self.session.declare_queryable(key, on_query))

    def query(self, key: str, cls: type[M], callback: Callable[[str, M], None], timeout_s: float = 2.0) -> Decoder:
        """Ask the queryables on `key` once, without blocking; `callback(key, message)` gets every valid reply.

        Args:
            key: the key (expression) to query.
            cls: the message type of the replies; malformed replies are counted by the returned decoder.
            callback: called from a Zenoh thread for each valid reply (none when nobody serves `key` yet).
            timeout_s: replies later than this are dropped [s].

        Returns:
            The decoder of the replies.
        """
        decoder = Decoder(cls)
        self.decoders.append(decoder)

        def on_reply(reply: zenoh.Reply) -> None:
            if reply.ok is not None:
                self._deliver(reply.ok, decoder, callback, key)

        self.session.get(key, on_reply, timeout=timeout_s)
        return decoder

    def declare_token(self, key: str) -> None:
        """Declare a liveliness token on `key` for the life of the session."""
        self._declared.append(self.session.liveliness().declare_token(key))

    def watch_liveliness(self, key: str, callback: Callable[[str, bool], None]) -> None:
        """Call `callback(key, alive)` when a token matching `key` appears or vanishes (current ones first)."""

        def on_sample(sample: zenoh.Sample) -> None:
            callback(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)

        self._declared.append(self.session.liveliness().declare_subscriber(key, on_sample, history=True))

    def close(self) -> None:
        """Undeclare everything and close the session."""
        self.closed = True
        for item in reversed(self._declared):
            try:
                item.undeclare()
            except Exception:  # already gone with a dying session; nothing to do
                _log.debug("undeclare failed", exc_info=True)
        for pub in self._publishers.values():
            try:
                pub.undeclare()
            except Exception:  # as above
                _log.debug("undeclare failed", exc_info=True)
        self._declared.clear()
        self._publishers.clear()
        # Bounded and never raising: whatever a peer declared (thousands of subscriptions), a finished run still
        # writes its result; a session Zenoh cannot close in time is left to the process's exit.
        closing = threading.Thread(target=self._close_session, name="zenoh-close", daemon=True)
        closing.start()
        closing.join(CLOSE_TIMEOUT_S)
        if closing.is_alive():
            _log.warning("the Zenoh session did not close within %.0f s: left to the process's exit", CLOSE_TIMEOUT_S)

    def _close_session(self) -> None:
        try:
            self.session.close()
        except Exception as err:  # a session failing to close has nothing left to deliver
            _log.warning("closing the Zenoh session failed: %s", err)

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def router(
    listen: Sequence[str] = (LOOPBACK_ANY_PORT,), block: bool = False, security: BusSecurity | None = None
) -> Bus:
    """The hub's session."""
    return Bus(BusConfig(mode="router", listen=tuple(listen), block=block, security=security))


def client(connect: Sequence[str], security: BusSecurity | None = None) -> Bus:
    """A session that connects to the hub."""
    return Bus(BusConfig(mode="client", connect=tuple(connect), security=security))


def client_security(identity: str | None = None, keys_dir: Path | None = None) -> BusSecurity | None:
    """What a process presents to its router: the credentials a run handed it, else `identity`'s certificate
    from `keys_dir` (or the directory in `TANDEM_BUS_KEYS`), else nothing (an open bus).

    Raises:
        SecurityError: the credentials file or the certificate files cannot be used.
    """
    credentials = credentials_from_environment()
    if credentials is not None:
        return BusSecurity(credentials=credentials)
    directory = keys_dir if keys_dir is not None else (Path(v) if (v := os.environ.get(KEYS_ENV)) else None)
    if directory is None:
        return None
    if identity is None:
        msg = f"{directory}: certificates need an identity for this process"
        raise SecurityError(msg)
    from tandem.bus.certificates import tls_files

    return BusSecurity(tls=tls_files(directory, identity))


class BusOpenError(UsageError, RuntimeError):
    """The session could not be opened (no router reachable, credentials refused, an endpoint taken)."""


_PORT_TRIES = 8


def _port_zero(endpoint: str) -> bool:
    return endpoint.startswith(("tcp/", "tls/")) and endpoint.rsplit(":", 1)[-1] == "0"


def _with_free_port(endpoint: str) -> str:
    """`endpoint` with port 0 replaced by a port the kernel just handed out (free a moment ago).

    Zenoh reports the port it bound only through its admin space, which stays off; a port taken in between is
    caught when the session opens, which then tries another (`_open`).
    """
    if not _port_zero(endpoint):
        return endpoint
    proto, _, address = endpoint.partition("/")
    host = address.rsplit(":", 1)[0]
    with socket.socket(socket.AF_INET6 if host.startswith("[") else socket.AF_INET) as s:
        s.bind((host.strip("[]"), 0))
        port = s.getsockname()[1]
    return f"{proto}/{host}:{port}"


def _open(wanted: BusConfig) -> tuple[Any, BusConfig]:
    """The session and the configuration it opened with (port 0 replaced), trying new ports if one is taken."""
    for attempt in range(_PORT_TRIES):
        config = dataclasses.replace(wanted, listen=tuple(_with_free_port(e) for e in wanted.listen))
        try:
            return zenoh.open(config.zenoh_config()), config
        except zenoh.ZError as err:
            text = str(err)
            retry = any(_port_zero(e) for e in wanted.listen) and "in use" in text.lower()
            if retry and attempt + 1 < _PORT_TRIES:
                continue
            where = ", ".join(config.connect or config.listen)
            msg = f"cannot open the Zenoh session ({config.mode} on {where}): {text.splitlines()[0][:200]}"
            tls = config.security.tls if config.security is not None else None
            if tls is not None and config.connect:
                from tandem.bus.tls_diagnosis import why_refused

                msg += f"; {why_refused(tls, config.connect)}"
            raise BusOpenError(msg) from err
    raise AssertionError("unreachable")
