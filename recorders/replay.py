"""``pagstream replay``: recordings published on zenoh as live robots, with their recorded timing,
and, with ``expect`` analyzers, delivery confirmed by them (``ReplayReport``).

Every sample carries ``zenoh_io.pack_attachment``'s 24 bytes: send time, a sequence number per key
(0, 1, 2 …) and this run's sender id. An analyzer counts what it received per key and answers
queries on ``pag/@analyzers/<zid>/received`` (see ``pagstream.analyzers.live``); replay asks until
every key's messages are confirmed by the analyzers that serve its robot, or ``drain`` seconds pass.
"""

from __future__ import annotations

import json
import os
import random
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import zenoh

from pagstream import records as rec
from pagstream.errors import PagstreamError
from pagstream.progress import bar, status

from .sources import input_messages
from .zenoh_io import (
    ANALYZER_RECEIVED,
    ANALYZER_TOKENS,
    pack_attachment,
    reliable_publisher,
    unpack_attachment,
    wait_matching,
)

if TYPE_CHECKING:
    from .commands import Stop

__all__ = [
    "fleet_names",
    "fleet_plan",
    "batch_poses",
    "replay_schedule",
    "replay",
    "send_time_attachment",
    "attachment_time",
    "ReplayReport",
]


_MIN_SLEEP = 0.001  # seconds: a shorter sleep overshoots, so messages due sooner are sent at once


def send_time_attachment(seq: int = 0, sender: int = 0) -> bytes:
    """The attachment of one sample: wall-clock send time (int64 ns), sequence number and sender id
    (uint64 each), little-endian (``zenoh_io.pack_attachment``)."""
    return pack_attachment(seq, sender)


def attachment_time(att) -> int | None:
    """The send time (ns) of an attachment (24-byte or the older 8-byte form), None without one."""
    try:
        b = att.to_bytes() if hasattr(att, "to_bytes") else bytes(att) if att is not None else b""
        return unpack_attachment(b)[0]
    except Exception:
        return None


def _shift(data: bytes, by_ns: int) -> bytes:
    d = json.loads(data)
    if "timestamps" in d:
        d["timestamps"] = [rec.stamp(rec.ns_from_stamp(s) + by_ns) for s in d["timestamps"]]
    else:
        d["timestamp"] = rec.stamp(rec.ns_from_stamp(d["timestamp"]) + by_ns)
    return rec.dumps(d)


def fleet_names(robots: list[str], rename: str | None = None) -> list[str]:
    """Robot names for several recordings played together.

    With ``rename``, one recording is ``rename`` and several are ``rename-<i>``; otherwise a name
    that occurs once is kept and colliding names become ``robot-<i>`` (``i`` = position in the list).
    """
    if rename:
        return [rename] if len(robots) == 1 else [f"{rename}-{i}" for i in range(len(robots))]
    return [r if robots.count(r) == 1 else f"robot-{i}" for i, r in enumerate(robots)]


def batch_poses(items: list[tuple[int, str, bytes]], size: int) -> list[tuple[int, str, bytes]]:
    """One robot's messages with runs of up to ``size`` consecutive poses as ``pag.PoseBatch``
    messages, each sent at the time of its last pose. Wrench messages that fall inside a batch are
    sent right after it; a transition or an outcome (or a new frame) ends the batch, so the
    behaviors and the run's end stay on the right pose."""
    out: list[tuple[int, str, bytes]] = []
    poses: list[rec.Pose] = []
    held: list[bytes] = []

    def close() -> None:
        if poses:
            batch = rec.PoseBatch(
                [p.t_ns for p in poses], [p.xyz for p in poses], [p.quat for p in poses], poses[0].frame_id
            )
            out.append((last_time, "poses", rec.dumps(batch.to_json())))
            out.extend((last_time, "wrench", d) for d in held)
            poses.clear()
            held.clear()

    last_time = 0
    for log_time, stream, data in items:
        if stream == "wrench" and poses:
            held.append(data)
        elif stream != "pose":
            close()
            out.append((log_time, stream, data))
        else:
            pose = rec.Pose.from_json(data)
            if poses and pose.frame_id != poses[0].frame_id:
                close()
            poses.append(pose)
            last_time = log_time
            if len(poses) >= size:
                close()
    close()
    return out


def fleet_plan(paths: Sequence[str | os.PathLike], rename: str | None = None, ros=None) -> list[tuple[str, str, list]]:
    """``(path, robot name, messages)`` per recording (one robot each), with fleet names applied.

    ROS 2 bags are converted to the design's messages on the way (``ros``: ``RosOptions``)."""
    loaded = [(os.fspath(p), robot, items) for p in paths for robot, items in input_messages(p, ros)]
    names = fleet_names([r for _, r, _ in loaded], rename)
    return [(p, n, items) for (p, _, items), n in zip(loaded, names, strict=True)]


def replay_schedule(
    plan: list[tuple[str, str, list]], *, loops: int = 1, batch: int = 1, stagger: float = 0.0
) -> list[tuple[int, int, str, bytes]]:
    """What ``replay`` sends, in order: ``(ns since the start, order, key, payload)``.

    ``plan`` is ``fleet_plan``'s. Loop ``k`` shifts timestamps by ``k`` times the recording's span
    + 1 s; ``batch`` > 1 groups poses (``batch_poses``); robot ``i`` of ``n`` starts
    ``i / n * stagger`` seconds later."""
    schedule: list[tuple[int, int, str, bytes]] = []
    for loop in range(loops):
        for i, (_, robot, items) in enumerate(plan):
            t0 = items[0][0] - int(stagger * 1e9 * i / len(plan))
            span = items[-1][0] - items[0][0] + 1_000_000_000
            shift = loop * span
            for log_time, stream, data in batch_poses(items, batch) if batch > 1 else items:
                payload = _shift(data, shift) if shift else data
                schedule.append((log_time - t0 + shift, len(schedule), rec.key(robot, stream), payload))
    schedule.sort()  # (time, order) are unique, so payloads are never compared
    return schedule


GONE_S = 10.0
"""How long (s) an analyzer's liveliness token must stay gone before replay stops waiting for its
confirmations."""
INTERRUPTED_DRAIN_S = 2.0
"""How long (s) a replay stopped while sending still waits for the confirmations of what it sent."""


@dataclass
class ReplayReport:
    """What ``replay`` did: messages sent per key and, when analyzers were expected, how many of
    them the analyzers serving each key's robot confirmed (``confirmed``; None without ``expect``)."""

    sent: dict[str, int]
    expect: int = 0
    complete: bool = True  # False when stopped (SIGINT/SIGTERM) before the last message
    confirmed: dict[str, int] | None = None
    analyzers: list[str] = field(default_factory=list)  # zids of the analyzers that answered
    unserved: list[str] = field(default_factory=list)  # robots no answering analyzer serves
    drain_s: float = 0.0  # seconds spent waiting for confirmations
    send_s: float = 0.0  # seconds from the first message sent to the last

    @property
    def unconfirmed(self) -> dict[str, int]:
        """Messages per key not confirmed (empty without ``expect``: nothing was asked)."""
        if self.confirmed is None:
            return {}
        return {k: n - self.confirmed.get(k, 0) for k, n in sorted(self.sent.items()) if self.confirmed.get(k, 0) < n}

    def unconfirmed_robots(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for k, n in self.unconfirmed.items():
            robot = k.split("/")[1]
            out[robot] = out.get(robot, 0) + n
        return out

    def to_json(self) -> dict:
        d: dict = {"sent": self.sent, "complete": self.complete, "expect": self.expect, "send_s": round(self.send_s, 3)}
        if self.confirmed is not None:
            d.update(
                confirmed=self.confirmed,
                unconfirmed=self.unconfirmed,
                analyzers=self.analyzers,
                unserved=self.unserved,
                drain_s=round(self.drain_s, 3),
            )
        return d


class _Analyzers:
    """The analyzers alive now, from their liveliness tokens (``pag/@analyzers/<zid>``)."""

    def __init__(self, session: zenoh.Session):
        self._lock = threading.Lock()
        self._alive: set[str] = set()
        self._gone: dict[str, float] = {}  # zid -> when its token went (monotonic s)
        self._sub = session.liveliness().declare_subscriber(ANALYZER_TOKENS, self._on_token, history=True)

    def _on_token(self, s: zenoh.Sample) -> None:
        zid = str(s.key_expr).rsplit("/", 1)[-1]
        with self._lock:
            if s.kind == zenoh.SampleKind.PUT:
                self._alive.add(zid)
                self._gone.pop(zid, None)
            else:
                self._alive.discard(zid)
                self._gone[zid] = time.monotonic()

    @property
    def alive(self) -> set[str]:
        with self._lock:
            return set(self._alive)

    @property
    def left(self) -> set[str]:
        """Analyzers whose token has been gone ``GONE_S`` s: ended or died (a link zenoh closed and
        reopened, a stalled analyzer's, brings the token back sooner)."""
        now = time.monotonic()
        with self._lock:
            return {z for z, t in self._gone.items() if now - t >= GONE_S}

    def wait(self, n: int, timeout: float, stop) -> tuple[set[str], float]:
        """Wait (at most ``timeout`` s) until ``n`` analyzers are alive; ``(alive, seconds waited)``."""
        t0 = time.monotonic()
        while len(self.alive) < n and time.monotonic() - t0 < timeout and not (stop is not None and stop.is_set()):
            time.sleep(0.02)
        return self.alive, time.monotonic() - t0

    def close(self) -> None:
        self._sub.undeclare()


def _ask(session: zenoh.Session, sender: int, robots: list[str], timeout: float) -> dict[str, dict]:
    """One round of acknowledgements: ``{zid: {"serves": [robot…], "keys": {key: [received, next]}}}``."""
    out: dict[str, dict] = {}
    payload = json.dumps({"sender": sender, "robots": robots})
    try:
        replies = session.get(
            ANALYZER_RECEIVED,
            payload=payload,
            target=zenoh.QueryTarget.ALL,
            consolidation=zenoh.ConsolidationMode.NONE,
            timeout=timeout,
        )
        for r in replies:  # ends when every queryable answered, or at the timeout
            if r.ok is None:
                continue
            try:
                zid = str(r.ok.key_expr).split("/")[2]
                d = json.loads(r.ok.payload.to_bytes())
                out[zid] = {"serves": [x for x in d["serves"] if isinstance(x, str)], "keys": dict(d["keys"])}
            except (ValueError, KeyError, TypeError, IndexError):
                continue  # not an analyzer's answer: ignored
    except zenoh.ZError:
        pass
    return out


def _drain(
    session: zenoh.Session,
    sent: dict[str, int],
    sender: int,
    expect: int,
    analyzers: _Analyzers,
    timeout: float,
    stop,
    say: Callable[[str], None],
) -> tuple[dict[str, int], list[str], list[str]]:
    """Ask the analyzers until every key's messages are accounted for by the analyzers serving its
    robot (each saw the key's last sequence number), or ``timeout`` s pass.

    Returns ``(confirmed per key, zids that answered, robots no answering analyzer serves)``."""
    robot_of = {k: k.split("/")[1] for k in sent}
    state: dict[str, dict] = {}  # zid -> {"serves": set, "keys": {key: (received, next)}}
    outstanding = {k for k, n in sent.items() if n}
    unserved: set[str] = set()
    t0 = time.monotonic()
    deadline = t0 + timeout
    last_note = t0
    while outstanding and not (stop is not None and stop.is_set()):
        now = time.monotonic()
        if now >= deadline:
            break
        robots = sorted({robot_of[k] for k in outstanding})
        for zid, ans in _ask(session, sender, robots, min(2.0, max(deadline - now, 0.1))).items():
            st = state.setdefault(zid, {"serves": set(), "keys": {}})
            st["serves"].update(ans["serves"])
            for k, v in ans["keys"].items():
                if isinstance(v, list) and len(v) == 2 and all(type(x) is int for x in v):
                    st["keys"][k] = (v[0], v[1])
        alive, left = analyzers.alive, analyzers.left
        # every analyzer alive has answered (as many as expected, unless some ended meanwhile)
        everyone = alive <= set(state) and (len(state) >= expect or bool(left))
        for k in list(outstanding):
            servers = [st for z, st in state.items() if robot_of[k] in st["serves"] and z not in left]
            if not servers:
                if everyone:  # nobody serves this robot (any more): it cannot be confirmed
                    unserved.add(robot_of[k])
                    outstanding.discard(k)
            elif all(st["keys"].get(k, (0, 0))[1] >= sent[k] for st in servers):
                outstanding.discard(k)  # every server saw the last message (and counted any gap)
        if outstanding:
            if time.monotonic() - last_note >= 5.0:
                last_note = time.monotonic()
                waiting = sum(sent[k] for k in outstanding)
                say(f"still waiting for {len(outstanding)} keys ({waiting} messages) to be confirmed")
            time.sleep(min(0.2, max(deadline - time.monotonic(), 0)))
    confirmed: dict[str, int] = {}
    for k, n in sent.items():
        counts = [st["keys"].get(k, (0, 0))[0] for st in state.values() if robot_of[k] in st["serves"]]
        confirmed[k] = min(min(counts), n) if counts else 0
    return confirmed, sorted(state), sorted(unserved)


def _await_analyzers(analyzers: _Analyzers, expect: int, wait: float, stop, say) -> bool:
    """Wait for ``expect`` analyzers; False when stopped first, PagstreamError when they never come."""
    say(f"waiting up to {wait:g} s for {expect} analyzer(s) (liveliness tokens {ANALYZER_TOKENS})")
    alive, waited = analyzers.wait(expect, wait, stop)
    if len(alive) >= expect:
        say(f"{len(alive)} analyzer(s) ready after {waited:.1f} s: {', '.join(sorted(alive))}")
        return True
    if stop is not None and stop.is_set():
        return False
    raise PagstreamError(
        f"saw {len(alive)} of the {expect} analyzer(s) expected ({ANALYZER_TOKENS}) after {wait:g} s; "
        "start them first, or lower --expect (0: do not wait for analyzers)"
    )


class _Progress:
    """Replay's bar on stderr (a TTY only): wall seconds, elapsed / total, and each robot's own
    (up to ``_SHOWN_ROBOTS``, else how many are done); at ``rate`` 0, messages sent."""

    def __init__(self, schedule: list, rate: float):
        self.rate, self.span = rate, {}
        for rel_ns, _, key, _ in schedule:
            robot = key.split("/", 2)[1]
            first = self.span.get(robot, (rel_ns, rel_ns))[0]
            self.span[robot] = (first, rel_ns)
        total = schedule[-1][0] / 1e9 / rate if rate > 0 and schedule else len(schedule)
        fmt = "{desc}: {percentage:3.0f}%|{bar}| {n:.1f}/{total:.1f} s{postfix}" if rate > 0 else None
        self.bar = bar(desc="replay", unit="s" if rate > 0 else "msg", total=total, bar_format=fmt)
        self.on, self.next = not self.bar.disable, 0.0

    def show(self, i: int, elapsed: float) -> None:
        if elapsed < self.next:
            return
        self.next = elapsed + 0.25
        if self.rate <= 0:
            self.bar.update(i - self.bar.n)
            return
        self.bar.n = min(elapsed, self.bar.total)
        ends = {r: ((a / 1e9 / self.rate), (b / 1e9 / self.rate)) for r, (a, b) in self.span.items()}
        if len(ends) <= _SHOWN_ROBOTS:
            each = ", ".join(f"{r} {min(max(elapsed - a, 0), b - a):.1f}/{b - a:.1f} s" for r, (a, b) in ends.items())
        else:
            each = f"{sum(elapsed >= b for _, b in ends.values())}/{len(ends)} robots done"
        self.bar.set_postfix_str(each)

    def close(self) -> None:
        self.bar.close()


_SHOWN_ROBOTS = 4


def _say(text: str) -> None:
    """Replay's progress lines (waiting for analyzers, sending, confirmations): always on stderr."""
    status(text, always=True)


def _await_subscribers(pubs: dict, left: float, wait: float, stop: Stop | None = None) -> bool:
    """Wait (``left`` s) until every key has a subscriber; on a terminal, say what for and how long.
    False when stopped first (SIGINT/SIGTERM), PagstreamError when some never come."""
    keys = sorted(pubs)
    shown = ", ".join(keys[:3]) + (f" and {len(keys) - 3} more" if len(keys) > 3 else "")
    status(f"waiting up to {left:.0f} s for a subscriber on each of {len(keys)} keys ({shown})")
    t0 = time.monotonic()
    if not wait_matching(list(pubs.values()), left, stop):
        if stop is not None and stop.is_set():
            return False
        missing = sorted(k for k, p in pubs.items() if not p.matching_status.matching)
        raise PagstreamError(
            f"no subscriber for {', '.join(missing[:4])}{' …' if len(missing) > 4 else ''} after {wait:g} s"
        )
    status(f"every key has a subscriber after {time.monotonic() - t0:.1f} s")
    return True


def _send(schedule, pubs: dict, rate: float, sender: int, stop) -> tuple[dict[str, int], bool]:
    """Put every message at its time (``rate`` 0: at once), numbered per key; ``(sent per key, complete)``."""
    progress = _Progress(schedule, rate)
    try:
        return _send_all(schedule, pubs, rate, sender, stop, progress if progress.on else None)
    finally:
        progress.close()


def _send_all(schedule, pubs: dict, rate: float, sender: int, stop, progress) -> tuple[dict[str, int], bool]:
    seq: dict[str, int] = dict.fromkeys(pubs, 0)
    start = time.monotonic()
    for i, (rel_ns, _, key, data) in enumerate(schedule):
        if stop is not None and stop.is_set():
            return {k: n for k, n in seq.items() if n}, False
        if progress is not None:
            progress.show(i, time.monotonic() - start)
        if rate > 0:
            delay = start + rel_ns / 1e9 / rate - time.monotonic()
            if delay > _MIN_SLEEP:  # what is due within it goes now: a sleep cannot be shorter
                time.sleep(delay)
        n = seq[key]
        pubs[key].put(data, attachment=pack_attachment(n, sender))
        seq[key] = n + 1
    return {k: n for k, n in seq.items() if n}, True


def replay(
    session: zenoh.Session,
    paths: Sequence[str | os.PathLike],
    *,
    rate: float = 1.0,
    rename: str | None = None,
    loops: int = 1,
    batch: int = 1,
    stagger: float = 0.0,
    wait: float = 10.0,
    stop: Stop | None = None,
    ros=None,
    expect: int = 0,
    drain: float = 30.0,
    say: Callable[[str], None] = _say,
) -> ReplayReport:
    """Publish every recording's input streams; returns what was sent (and confirmed).

    ``rate`` scales the recorded timing (0: as fast as the subscribers take them; BLOCK). With
    ``expect`` = N > 0, nothing is sent before N analyzers are alive (``wait`` s, else
    PagstreamError), and afterwards the analyzers serving each robot are asked until they confirm
    every message, or ``drain`` s pass (``ReplayReport.unconfirmed``). With 0, publishers wait for
    one subscriber each and nothing is confirmed. ``loops``, ``batch``, ``stagger``: see
    ``replay_schedule``; ``say`` gets the progress lines (stderr by default)."""
    schedule = replay_schedule(fleet_plan(paths, rename, ros), loops=loops, batch=batch, stagger=stagger)
    keys = sorted({it[2] for it in schedule})
    analyzers = _Analyzers(session) if expect > 0 else None
    pubs = {key: reliable_publisher(session, key) for key in keys}
    try:
        t_wait = time.monotonic()
        if analyzers is not None and not _await_analyzers(analyzers, expect, wait, stop, say):
            return ReplayReport({}, expect, complete=False, confirmed={})
        if not _await_subscribers(pubs, max(wait - (time.monotonic() - t_wait), 1.0), wait, stop):
            return ReplayReport({}, expect, complete=False, confirmed={} if analyzers is not None else None)
        sender = random.getrandbits(63) | 1
        say(f"sending {len(schedule)} messages on {len(keys)} keys (sender id {sender:x})")
        start = time.monotonic()
        sent, complete = _send(schedule, pubs, rate, sender, stop)
        report = ReplayReport(sent, expect, complete, send_s=time.monotonic() - start)
        if analyzers is None:
            time.sleep(0.3)  # let the last samples leave before the publishers go (not a confirmation)
            return report
        total = sum(sent.values())
        if not complete:  # what was sent is still confirmed, briefly (a second signal ends it at once)
            drain, stop = min(drain, INTERRUPTED_DRAIN_S), None
        say(f"sent {total} messages in {time.monotonic() - start:.2f} s; waiting up to {drain:g} s for confirmations")
        t_drain = time.monotonic()
        report.confirmed, report.analyzers, report.unserved = _drain(
            session, sent, sender, expect, analyzers, drain, stop, say
        )
        report.drain_s = time.monotonic() - t_drain
        return report
    finally:
        for p in pubs.values():
            p.undeclare()
        if analyzers is not None:
            analyzers.close()
