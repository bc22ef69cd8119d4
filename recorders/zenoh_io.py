"""One way to open a zenoh session for every command, and reliable publishers.

* ``--zenoh-config FILE.json5`` is passed to zenoh untouched (TLS, access control, routers work
  as zenoh documents them); ``--mode``, ``--connect`` and ``--listen`` are applied on top.
* Without a config file, giving ``--connect`` or ``--listen`` means the endpoints are known:
  multicast and gossip scouting are then turned off, so nothing is sent anywhere else.
"""

from __future__ import annotations

import json
import time

import zenoh

from pagstream.errors import PagstreamError

__all__ = ["zenoh_config", "open_session", "reliable_publisher", "wait_matching"]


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
            settings["scouting/multicast/enabled"] = False
            settings["scouting/gossip/enabled"] = False
            if not listen:
                settings["listen/endpoints"] = []
        for k, v in settings.items():
            cfg.insert_json5(k, json.dumps(v))
    except Exception as err:  # zenoh raises ZError for bad files and keys
        raise PagstreamError(f"zenoh configuration {config_file or ''}: {err}".replace(" : ", ": ")) from err
    return cfg


def open_session(args, mode: str | None = None) -> zenoh.Session:
    """Open the session the command line asks for; PagstreamError with zenoh's reason if it cannot."""
    zenoh.init_log_from_env_or("error")
    cfg = zenoh_config(args.zenoh_config, mode or args.mode, args.connect, args.listen)
    try:
        return zenoh.open(cfg)
    except Exception as err:
        raise PagstreamError(f"cannot open a zenoh session ({err})") from err


def reliable_publisher(session: zenoh.Session, key: str, *, block: bool = True) -> zenoh.Publisher:
    """A reliable JSON publisher; ``block`` (congestion control BLOCK) makes it never drop, at the
    price of waiting for slow subscribers (DROP instead: never wait, drop under congestion)."""
    return session.declare_publisher(
        key,
        encoding=zenoh.Encoding.APPLICATION_JSON,
        congestion_control=zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP,
        reliability=zenoh.Reliability.RELIABLE,
    )


def wait_matching(publishers: list[zenoh.Publisher], timeout: float) -> bool:
    """Wait until every publisher has a matching subscriber (puts before that are lost)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if all(p.matching_status.matching for p in publishers):
            return True
        time.sleep(0.01)
    return False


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

    def close(self) -> None:
        for p in self._pubs.values():
            p.undeclare()
        self._pubs.clear()
