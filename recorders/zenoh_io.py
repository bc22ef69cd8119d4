"""One way to open a zenoh session for every command, reliable publishers, and the small protocol
between ``replay`` and the analyzers (liveliness tokens, sequence numbers, acknowledgements).

* ``--zenoh-config FILE.json5`` is passed to zenoh untouched (TLS, access control, routers work
  as zenoh documents them); ``--mode``, ``--connect`` and ``--listen`` are applied on top.
* Without a config file, giving ``--connect`` or ``--listen`` means the endpoints are known:
  multicast scouting is then turned off, so nothing is sent to a multicast group. Gossip scouting
  (which only travels over established sessions) stays off too, except in two cases where zenoh
  needs it: a router, and a peer that ``--connect``s. zenoh 1.10 peers exchange data with each
  other directly, never through a router, and learn each other's addresses by gossip; so such a
  peer also listens on an ephemeral port of the local address that reaches its first ``tcp/``
  endpoint (unless ``--listen`` is given), and the other peers of that router connect to it there.
  ``--mode client`` talks to the router only.

Delivery protocol (see ``pagstream replay --expect``):

* an analyzer that is ready to take samples holds the liveliness token ``pag/@analyzers/<zid>``
  and answers queries on ``pag/@analyzers/<zid>/received``. ``@analyzers`` is a verbatim chunk:
  no wildcard (``pag/*/*``, ``pag/**``) matches it, so no subscriber or recorder of robot streams
  ever sees these keys;
* every sample replay publishes carries a 24-byte attachment: send time (int64 ns), sequence
  number (uint64, 0, 1, 2 … per key) and sender id (uint64, random per replay run), little-endian.
  Readers still accept the older 8-byte form (send time only).
"""

from __future__ import annotations

import contextlib
import json
import logging
import socket
import struct
import time
from collections.abc import Callable, Iterator
from typing import TYPE_CHECKING

import zenoh

from pagstream.errors import PagstreamError

if TYPE_CHECKING:
    from .commands import Stop

log = logging.getLogger("pagstream")

__all__ = [
    "zenoh_config",
    "open_session",
    "session_for",
    "close_session",
    "reliable_publisher",
    "wait_matching",
    "drain",
    "Publishers",
    "DeclaredKeys",
    "ANALYZERS",
    "ANALYZER_TOKENS",
    "ANALYZER_RECEIVED",
    "analyzer_token_key",
    "analyzer_received_key",
    "pack_attachment",
    "unpack_attachment",
]

ANALYZERS = "pag/@analyzers"
"""Prefix of the analyzers' own keys (a verbatim chunk: ``pag/*/*`` and ``pag/**`` never match it)."""
ANALYZER_TOKENS = f"{ANALYZERS}/*"
"""Liveliness key expression of every ready analyzer."""
ANALYZER_RECEIVED = f"{ANALYZERS}/*/received"
"""Key expression replay queries for acknowledgements."""

_ATT = struct.Struct("<qQQ")  # send time ns, sequence number, sender id
_ATT_TIME = struct.Struct("<q")


def analyzer_token_key(zid) -> str:
    return f"{ANALYZERS}/{zid}"


def analyzer_received_key(zid) -> str:
    return f"{ANALYZERS}/{zid}/received"


def pack_attachment(seq: int, sender: int, t_ns: int | None = None) -> bytes:
    """24 bytes: send time (int64 ns, now by default), sequence number, sender id (uint64 each)."""
    return _ATT.pack(time.time_ns() if t_ns is None else t_ns, seq, sender)


def unpack_attachment(b: bytes) -> tuple[int | None, int | None, int | None]:
    """``(send time ns, sequence, sender)`` from an attachment's bytes; None for what it lacks
    (8 bytes: the send time only; any other length: nothing)."""
    n = len(b)
    if n == 24:
        return _ATT.unpack(b)
    if n == 8:
        return _ATT_TIME.unpack(b)[0], None, None
    return None, None, None


def _local_address_towards(endpoint: str) -> str | None:
    """The local IP address the system would use to reach a ``tcp/HOST:PORT`` endpoint (no packet
    is sent: a UDP socket is only connected), or None."""
    proto, _, rest = endpoint.partition("/")
    if proto != "tcp" or ":" not in rest:
        return None
    host, _, port = rest.split("#")[0].rpartition(":")
    host = host.strip("[]")
    try:
        family, _, _, _, addr = socket.getaddrinfo(host, int(port), proto=socket.IPPROTO_UDP)[0]
        with contextlib.closing(socket.socket(family, socket.SOCK_DGRAM)) as s:
            s.connect(addr)
            local = s.getsockname()[0]
    except (OSError, ValueError, IndexError):
        return None
    return f"[{local}]" if ":" in local else local


def zenoh_config(
    config_file: str | None = None, mode: str | None = None, connect: list[str] = (), listen: list[str] = ()
) -> zenoh.Config:
    """A zenoh Config from a user's file (untouched) plus explicit mode and endpoints."""
    try:
        cfg = zenoh.Config.from_file(config_file) if config_file else zenoh.Config()
        settings: dict = {}
        if mode:
            settings["mode"] = mode
        if connect:
            settings["connect/endpoints"] = list(connect)
        if listen:
            settings["listen/endpoints"] = list(listen)
        if not config_file and (connect or listen):
            peer = mode in (None, "peer")
            gossip = mode == "router" or (peer and bool(connect))
            settings["scouting/multicast/enabled"] = False
            settings["scouting/gossip/enabled"] = gossip
            if gossip:  # routers connect to nobody; peers to the peers their router tells them of
                settings["scouting/gossip/autoconnect"] = {"router": [], "peer": ["router", "peer"]}
            if not listen:
                local = _local_address_towards(connect[0]) if peer and connect else None
                settings["listen/endpoints"] = [f"tcp/{local}:0"] if local else []
        for k, v in settings.items():
            cfg.insert_json5(k, json.dumps(v))
    except Exception as err:  # zenoh raises ZError for bad files and keys
        raise PagstreamError(f"zenoh configuration {config_file or ''}: {err}".replace(" : ", ": ")) from err
    return cfg


def open_session(args, mode: str | None = None, settings: dict | None = None) -> zenoh.Session:
    """Open the session the command line asks for; PagstreamError with zenoh's reason if it cannot.
    ``settings`` (zenoh config key -> value) are applied when no config file is given."""
    zenoh.init_log_from_env_or("error")
    cfg = zenoh_config(args.zenoh_config, mode or args.mode, args.connect, args.listen)
    for k, v in (settings or {}).items() if not args.zenoh_config else ():
        cfg.insert_json5(k, json.dumps(v))
    try:
        return zenoh.open(cfg)
    except Exception as err:
        raise PagstreamError(f"cannot open a zenoh session ({err})") from err


def close_session(session: zenoh.Session) -> None:
    """Close ``session``. zenoh's "close operation timed out" (a peer that stopped reading still had
    data queued to it, after ~10 s) is a warning, not a traceback: this process's own work is done."""
    try:
        session.close()
    except zenoh.ZError as err:
        log.warning("zenoh session: %s (a peer stopped reading; what was queued to it is lost to it)", err)


def connected(session: zenoh.Session) -> bool:
    """Whether the session has reached a zenoh router or peer (a session whose ``connect`` endpoints
    are all down opens all the same, and zenoh keeps trying them)."""
    return bool(list(session.info.routers_zid()) or list(session.info.peers_zid()))


@contextlib.contextmanager
def session_for(args, mode: str | None = None, settings: dict | None = None) -> Iterator[zenoh.Session]:
    """``open_session``'s session for a ``with`` block, closed by ``close_session`` at its end."""
    session = open_session(args, mode, settings)
    try:
        yield session
    finally:
        close_session(session)


def reliable_publisher(session: zenoh.Session, key: str, *, block: bool = True) -> zenoh.Publisher:
    """A reliable JSON publisher; ``block`` (congestion control BLOCK) makes it never drop, at the
    price of waiting for slow subscribers (DROP instead: never wait, drop under congestion)."""
    return session.declare_publisher(
        key,
        encoding=zenoh.Encoding.APPLICATION_JSON,
        congestion_control=zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP,
        reliability=zenoh.Reliability.RELIABLE,
    )


def wait_matching(publishers: list[zenoh.Publisher], timeout: float, stop: Stop | None = None) -> bool:
    """Wait until every publisher has a matching subscriber (puts before that are lost); False after
    ``timeout`` s, or once ``stop`` (an Event-like flag) is set."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and not (stop is not None and stop.is_set()):
        if all(p.matching_status.matching for p in publishers):
            return True
        time.sleep(0.01)
    return False


def drain(
    handler: zenoh.handlers.Handler,
    take: Callable[[list[zenoh.Sample]], None],
    burst: int = 512,
    idle: Callable[[], bool] | None = None,
    gather: float = 0.0,
) -> None:
    """The receive loop of one thread over a subscriber's ``FifoChannel``: wait for a sample (the
    GIL is released while waiting), take what else is already queued, up to ``burst``, and give
    the list to ``take``. Returns once the subscriber is undeclared and its queue is empty.

    One thread taking bursts costs less than a callback per sample (one wake-up and one GIL
    acquisition per burst), and a full FIFO makes zenoh's receive thread wait, which pushes back
    to BLOCK publishers: bounded memory, nothing dropped.

    ``idle`` is work that may wait for the samples (a live analyzer's annotations): called once
    after each burst and, while it says more is left (True), again whenever nothing is queued,
    one piece at a time, so a sample waits for one piece at most.

    ``gather`` (s): when a wake-up finds fewer than ``burst // 16`` samples, sleep that long once
    and take what came meanwhile too. At a steady trickle (robots paced at their rate) a wake-up
    per sample costs more than the sample (a futex wake on zenoh's side, a wake-up and the GIL on
    ours); gathering pays it once per ~``gather`` of samples, and adds at most ``gather`` to their
    latency."""
    recv, try_recv = handler.recv, handler.try_recv
    few = max(burst // 16, 1) if gather > 0 else 0
    more = False
    while True:
        try:
            s = try_recv() if more else recv()
            if s is None:  # nothing queued: a piece of the work that waits
                more = idle()
                continue
            got = [s]
            _take_queued(try_recv, got, burst)
            if len(got) < few:
                time.sleep(gather)
                _take_queued(try_recv, got, burst)
        except zenoh.ZError:  # undeclared, and everything queued was taken
            return
        take(got)
        more = idle is not None and idle()


def _take_queued(try_recv, got: list, burst: int) -> None:
    """Append what the FIFO holds now to ``got``, up to ``burst`` samples in all."""
    while len(got) < burst:
        s = try_recv()
        if s is None:
            return
        got.append(s)


class DeclaredKeys:
    """The keys a subscriber receives, declared in its session (``declare_keyexpr``) on first sight.

    zenoh caches a sample's route only on a key its routing tables know: a key nobody declared is
    routed afresh for every sample (``Resource::get_matches``, a walk of the tables' key tree with a
    key-expression intersection at each node). The analyzer's own output publishers put
    ``pag/<robot>/grammar`` etc. in that tree, right where each input sample's walk goes, which
    tripled the receive thread's CPU per sample (12 µs against 4 for a process without outputs).
    A declared key has its route computed once (and the peer or router forwarding its samples may
    then name it by the declaration's number instead of the string).

    Declarations are kept until the session closes (never undeclared while samples may arrive: a
    sample already sent under a number the session has dropped would be lost) and bounded by
    ``limit``; a key past it is received the same, only routed per sample."""

    def __init__(self, session: zenoh.Session, limit: int = 4096):
        self._session = session
        self._limit = limit
        self.keys: dict[str, zenoh.KeyExpr | None] = {}  # None: zenoh refused it

    def add(self, key: str) -> None:
        """Declare ``key`` (a key that just arrived) unless it is already or the limit is reached;
        never raises (a key zenoh refuses is simply not declared)."""
        if key in self.keys or len(self.keys) >= self._limit:
            return
        try:
            self.keys[key] = self._session.declare_keyexpr(key)
        except zenoh.ZError:
            self.keys[key] = None  # not declared; not asked again

    def close(self) -> None:
        """Undeclare them all (after the subscriber is undeclared)."""
        for ke in self.keys.values():
            if ke is not None:
                with contextlib.suppress(zenoh.ZError):
                    self._session.undeclare(ke)
        self.keys.clear()


class Publishers:
    """Reliable publishers declared on first use, one per key.

    The analyzer publishes from inside its subscriber callback, which zenoh supports; its
    subscriber takes remote samples only, so it never waits on its own outputs. With congestion
    control BLOCK a slow subscriber slows the analyzer down (and, through it, BLOCK publishers
    upstream) instead of losing messages; zenoh closes a link blocked for longer than
    ``transport/link/tx/queue/congestion_control/block/wait_before_close`` (5 s by default).
    """

    def __init__(self, session: zenoh.Session, block: bool = True):
        self._session = session
        self._block = block
        self._pubs: dict[str, zenoh.Publisher] = {}
        self.sent = 0

    def put(self, key: str, data: bytes, attachment: bytes | zenoh.ZBytes | None = None) -> None:
        pub = self._pubs.get(key)
        if pub is None:
            pub = self._pubs[key] = reliable_publisher(self._session, key, block=self._block)
        pub.put(data, attachment=attachment)
        self.sent += 1

    def forget(self, prefix: str) -> None:
        """Undeclare the publishers of the keys starting with ``prefix`` (a robot that left)."""
        for key in [k for k in self._pubs if k.startswith(prefix)]:
            self._pubs.pop(key).undeclare()

    def close(self) -> None:
        for p in self._pubs.values():
            p.undeclare()
        self._pubs.clear()
