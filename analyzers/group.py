"""An elastic analyzer group (``pagstream analyze --group NAME``) on zenoh's own membership, and
``pagstream status``.

Membership: every member holds the liveliness token ``pag/@groups/<NAME>/<zid>`` and watches the
others' (a liveliness subscriber with history, plus a ``get`` of the tokens already there). Zenoh
drops a member's token when its session dies: on 127.0.0.1, ~5 ms after a SIGKILL (its TCP links
close); a member that hangs (SIGSTOP) goes when its lease expires, and members announce a 2 s
lease (zenoh's default is 10 s) unless a ``--zenoh-config`` file is given.

Ownership: a robot belongs to exactly one live member, by rendezvous (highest random weight)
hashing of the robot's name over the members' zids (BLAKE2b, the same on every machine). Every
member computes the same owner from the same view without talking, and a change moves only the
robots the newcomer wins or the leaver held.

Hand-off rule, so that no robot is served by two members at once: a member **stops** serving a
robot the moment its view says another member owns it (state dropped, no final annotation: the run
goes on elsewhere), and it **starts** serving a robot only once every view it held during the last
``settle`` seconds (default 0.5) named it the owner; a new member holds the view without itself for
``settle`` s, and says it is ready (``analyzing``, the ``pag/@analyzers/<zid>`` token) only then;
before its first view it waits ``settle`` s after declaring its token (a ``get`` of the tokens can
miss some under load: the subscriber's history brings them meanwhile). Views of one change reach
every member within milliseconds, so the new owner starts about ``settle`` s after the old one
stopped; a member whose view lags by more than ``settle`` could overlap. Messages of that gap are
analysed by nobody.

A robot that moves starts a new segment of its run on the new owner: a fresh encoder and
classifier (grammar ``index`` from 0) and every annotation of that segment, the final one
included, with ``"resumed": true``. The new owner knows a run was in progress elsewhere because it
saw (and skipped) the robot's messages within ``idle`` s, without an outcome after them; it counts
each such segment (``resumed`` in its stats). A member that leaves gracefully (SIGINT/SIGTERM)
hands its robots over the same way when other members remain, and closes their runs (final
annotations) when it is the last one.

Every zenoh analyzer, in a group or not, answers ``pag/@analyzers/<zid>/status`` (the robots it
serves, its group and view), which is what ``pagstream status`` shows.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import sys
import threading
import time
from collections.abc import Iterable
from typing import TYPE_CHECKING, Any

import zenoh

from pagstream import records as rec
from pagstream.errors import UsageError
from pagstream.recorders.zenoh_io import ANALYZER_TOKENS, ANALYZERS

if TYPE_CHECKING:
    from pagstream.recorders.commands import Stop

__all__ = [
    "GROUPS",
    "SETTLE_S",
    "LEASE_MS",
    "member_key",
    "status_key",
    "owner",
    "session_settings",
    "Group",
    "declare_status",
    "Presence",
    "fleet_status",
    "format_status",
]

log = logging.getLogger(__name__)

GROUPS = "pag/@groups"
"""Prefix of the group tokens ``pag/@groups/<NAME>/<zid>`` (a verbatim chunk: ``pag/**`` never matches it)."""
SETTLE_S = 0.5
"""Seconds a member's view must have named it a robot's owner before it serves that robot."""
LEASE_MS = 2000
"""Zenoh lease members announce (ms): a hung member's token goes after at most this long."""
_MAX_ROBOTS = 65_536  # robots remembered per member (names come from the network: bounded)
_MAX_MOVES = 1_000  # hand-offs kept for the stats


def member_key(group: str, zid: str) -> str:
    return f"{GROUPS}/{group}/{zid}"


def status_key(zid: str) -> str:
    return f"{ANALYZERS}/{zid}/status"


def _weight(member: str, robot: str) -> int:
    return int.from_bytes(hashlib.blake2b(f"{member}/{robot}".encode(), digest_size=8).digest(), "big")


def owner(robot: str, members: Iterable[str]) -> str | None:
    """The member that owns ``robot`` among ``members`` (rendezvous hashing; None if there are none)."""
    return max(members, key=lambda m: (_weight(m, robot), m), default=None)


OUTPUT_STALL_US = 1_000_000
"""How long (µs) the analyzer's session waits on a link that takes none of its outputs before it
closes that link (zenoh's default: 5 s). A subscriber of the outputs that stops reading must cost
only its own link: shorter than the senders' 5 s, so the analyzer, blocked on that link meanwhile,
reads its inputs again before a sender gives up on the link to it and drops what it queued."""


def session_settings(a) -> dict[str, Any]:
    """Zenoh settings the analyzer adds to its session: a stalled output link closed after
    ``OUTPUT_STALL_US`` when it only listens (its links are then its senders' and its consumers'
    own; a link to a router carries every stream, and closing it would cost them all: a router
    keeps zenoh's 5 s for its consumers); a group member's shorter lease."""
    out: dict[str, Any] = {}
    if getattr(a, "listen", None) and not getattr(a, "connect", None) and getattr(a, "mode", None) != "client":
        out["transport/link/tx/queue/congestion_control/block/wait_before_close"] = OUTPUT_STALL_US
    if getattr(a, "group", None):
        out["transport/link/tx/lease"] = LEASE_MS
    return out


class Group:
    """This analyzer's membership of group ``name``: which robots it serves, and the hand-offs.

    ``take(key)`` (the data callback, under the analyzer's lock) says whether a message is this
    member's; ``accept(robot)`` (any thread) is the ``Analyzer``'s robot filter; ``join``,
    ``tick`` and ``leave`` are called by the serving loop. Times are ``time.monotonic()`` seconds.
    """

    def __init__(self, session: zenoh.Session, name: str, *, settle: float = SETTLE_S, idle: float | None = None):
        if not rec.ROBOT_RE.match(name or ""):
            raise UsageError(f"--group takes a name of letters, digits, '-' and '_', not {name!r}")
        if not settle >= 0:
            raise UsageError(f"--settle takes seconds >= 0, not {settle}")
        self.session, self.name, self.settle, self.idle = session, name, settle, idle
        self.me = str(session.info.zid())
        self.members: frozenset[str] = frozenset()
        self._views: list[tuple[float, frozenset[str]]] = []  # (since, view), the last one current
        self._active: tuple[frozenset[str], ...] = ()  # views held during the last settle s
        self._joined = self._leaving = False
        self._serving: dict[str, bool] = {}  # robot -> decision under the active views (cache)
        self._robot_of: dict[str, str] = {}  # key -> robot
        self._skipped: dict[str, tuple[float, bool]] = {}  # robot -> (last skipped message, was an outcome)
        self.counts = {"resumed": 0, "released": 0, "skipped": 0}
        self.moves: list[dict[str, Any]] = []
        self._early: dict[str, bool] = {}  # zid -> PUT (True) or DELETE seen before the first view
        self._an = self._lock = None
        self._token = self._sub = None

    # -- decisions -----------------------------------------------------------------------------
    def _decide(self, robot: str) -> bool:
        me = self.me
        return self._joined and not self._leaving and all(owner(robot, v) == me for v in self._active if v)

    def accept(self, robot: str) -> bool:
        """Whether this member serves ``robot`` now (read-only: safe from any thread)."""
        ok = self._serving.get(robot)
        return self._decide(robot) if ok is None else ok

    def take(self, key: str, now: float | None = None) -> bool:
        """Whether the message on ``key`` is this member's to analyse (called under the lock, before
        the message is decoded; ``now``: ``time.monotonic()``, given once per burst)."""
        robot = self._robot_of.get(key)
        if robot is None:
            robot = key.split("/")[1] if key.count("/") == 2 else ""
            if len(self._robot_of) >= _MAX_ROBOTS:
                self._robot_of.clear()
            self._robot_of[key] = robot
        ok = self._serving.get(robot)
        if ok is None:
            ok = self._decide(robot)
            if len(self._serving) >= _MAX_ROBOTS:
                self._serving.clear()
            self._serving[robot] = ok
        if not ok:
            self.counts["skipped"] += 1
            if len(self._skipped) >= _MAX_ROBOTS:
                self._skipped.clear()
            self._skipped[robot] = (time.monotonic() if now is None else now, key.endswith("/outcome"))
            return False
        if robot not in self._an.robots:
            self._maybe_resumed(robot)
        return True

    def _maybe_resumed(self, robot: str) -> None:
        """A robot this member starts serving: mark its run resumed if it was in progress elsewhere."""
        seen = self._skipped.pop(robot, None)
        if seen is None or seen[1] or (self.idle is not None and time.monotonic() - seen[0] > self.idle):
            return
        self._an.resumed.add(robot)
        self.counts["resumed"] += 1
        self._move(robot, "resumed", None)
        log.info("robot %s: run taken over mid-run (its annotations say resumed)", robot)

    def _move(self, robot: str, what: str, to: str | None) -> None:
        if len(self.moves) < _MAX_MOVES:
            self.moves.append({"robot": robot, "what": what, "to": to, "at": time.time()})

    # -- views ---------------------------------------------------------------------------------
    def _set_view(self, members: frozenset[str], now: float) -> None:
        """A new view (under the lock): robots another member now owns are dropped at once."""
        if members == self.members:
            return
        joined, left = sorted(members - self.members), sorted(self.members - members)
        self.members = members
        self._views.append((now, members))
        self._prune(now)
        log.info(
            "group %s: members %s%s%s",
            self.name, ", ".join(sorted(members)), f"; joined {', '.join(joined)}" if joined else "",
            f"; left {', '.join(left)}" if left else "",
        )  # fmt: skip
        for robot in list(self._an.robots):
            if not self._decide(robot):
                self._release(robot, owner(robot, members))

    def _release(self, robot: str, to: str | None) -> None:
        """Drop a robot's state; a run still open is handed over (counted), not closed."""
        self._an.annotate(robot)  # what it received first: the annotations and an outcome waiting
        p = self._an.robots.get(robot)
        if p is not None and p.run_open:
            self.counts["released"] += 1
            self._move(robot, "released", to)
        self._an.evict(robot, reason=f"now member {to}'s (group {self.name}), run handed over")

    def _prune(self, now: float) -> None:
        """Forget views that ended more than ``settle`` s ago; decisions are recomputed."""
        while len(self._views) > 1 and self._views[1][0] <= now - self.settle:
            self._views.pop(0)
        self._active = tuple(v for _, v in self._views)
        self._serving.clear()

    def _on_token(self, s: zenoh.Sample) -> None:
        zid = str(s.key_expr).rsplit("/", 1)[-1]
        if zid == self.me:
            return
        put = s.kind == zenoh.SampleKind.PUT
        with self._lock:
            if not self._joined:
                self._early[zid] = put
                return
            members = set(self.members)
            if put:
                members.add(zid)
            else:
                members.discard(zid)
            if not self._leaving:
                self._set_view(frozenset(members), time.monotonic())

    # -- life cycle ------------------------------------------------------------------------------
    def join(self, analyzer, lock: threading.Lock, stop: Stop | None = None) -> None:
        """Declare the token and watch the others; return once the view has settled (``settle`` s)."""
        self._an, self._lock = analyzer, lock
        live = self.session.liveliness()
        prefix = f"{GROUPS}/{self.name}/*"
        stop = stop or threading.Event()
        self._sub = live.declare_subscriber(prefix, self._on_token, history=True)
        others = {str(r.ok.key_expr).rsplit("/", 1)[-1] for r in live.get(prefix, timeout=2.0) if r.ok is not None}
        self._token = live.declare_token(member_key(self.name, self.me))
        end = time.monotonic() + self.settle  # tokens the get missed come by the subscriber's history meanwhile
        while time.monotonic() < end and not stop.wait(0.02):
            pass
        in_progress = self._runs_elsewhere(others | {z for z, put in self._early.items() if put})
        now = time.monotonic()
        with lock:
            gone = {z for z, put in self._early.items() if not put}
            others = (others | {z for z, put in self._early.items() if put}) - gone - {self.me}
            self._views = [(now, frozenset(others)), (now, frozenset(others | {self.me}))]
            self.members = self._views[-1][1]
            self._joined = True
            self._skipped.update(dict.fromkeys(in_progress, (now, False)))
            self._prune(now)
        print(
            f"group {self.name}: joined as {self.me} with {len(others)} other member(s); "
            f"serving its robots in {self.settle:g} s",
            file=sys.stderr,
            flush=True,
        )
        end = now + (self.settle if others else 0.0)
        while time.monotonic() < end and not stop.wait(0.02):
            pass
        with lock:
            self.tick(time.monotonic())

    def _runs_elsewhere(self, members: set[str]) -> list[str]:
        """The robots whose runs the other members have open now (their status answers), so that a
        robot this member takes over is known to be resumed even if it was quiet during the settle."""
        if not members:
            return []
        st = fleet_status(self.session, timeout=2.0, tokens=False)["status"]
        return [r for z, d in st.items() if z in members and d.get("group") == self.name for r in d.get("open", [])]

    def tick(self, now: float) -> None:
        """Let views older than ``settle`` s go (under the lock): robots may then be taken over."""
        if len(self._views) > 1 and self._views[1][0] <= now - self.settle:
            self._prune(now)

    def leave(self) -> None:
        """Stop serving, hand the robots over (when other members remain), then drop the token."""
        with self._lock:
            self._leaving = True
            self._serving.clear()
            rest = self.members - {self.me}
            if rest:
                for robot, p in list(self._an.robots.items()):
                    self._an.annotate(robot)
                    if p.run_open:
                        self._release(robot, owner(robot, rest))
        for part in (self._sub, self._token):
            if part is not None:
                part.undeclare()
        self._sub = self._token = None

    def serving(self) -> list[str]:
        """The robots this member has state for (it serves them), sorted (safe from any thread)."""
        return sorted(tuple(self._an.robots)) if self._an is not None else []

    def open_runs(self) -> list[str]:
        """The robots whose run is open here (safe from any thread)."""
        return sorted(r for r, p in tuple(self._an.robots.items()) if p.run_open) if self._an is not None else []

    def pending(self) -> list[str]:
        """Robots seen within ``idle`` s that this member owns in its current view but does not serve
        yet (it is taking them over)."""
        me, members, since = self.me, self.members, time.monotonic() - (self.idle or math.inf)
        return sorted(r for r, (t, _) in tuple(self._skipped.items()) if r and t >= since and owner(r, members) == me)

    def stats(self) -> dict[str, Any]:
        return {"name": self.name, "zid": self.me, "members": sorted(self.members), **self.counts,
                "moves": list(self.moves)}  # fmt: skip


def declare_status(session: zenoh.Session, analyzer, group: Group | None = None):
    """The queryable ``pag/@analyzers/<zid>/status``: the robots this analyzer serves, and its group."""
    zid = str(session.info.zid())
    key = status_key(zid)

    def on_query(q: zenoh.Query) -> None:  # never raises, never waits for the analyzer's lock
        try:
            if group is not None:
                ans = {"zid": zid, "group": group.name, "members": sorted(group.members),
                       "serving": group.serving(), "open": group.open_runs(), "pending": group.pending(),
                       **group.counts}  # fmt: skip
            else:
                ans = {"zid": zid, "group": None, "serving": sorted(tuple(analyzer.robots))}
            q.reply(key, json.dumps(ans))
        except Exception as err:
            log.warning("status query not answered (%s: %s)", type(err).__name__, err)

    return session.declare_queryable(key, on_query)


class Presence:
    """What a zenoh analyzer adds to its serving loop: the ``status`` queryable and, with a group,
    the membership (joined at once: this returns when the view has settled)."""

    def __init__(
        self, session: zenoh.Session, analyzer, group: Group | None, lock: threading.Lock, stop: Stop | None = None
    ):
        self.group = group
        self._status = declare_status(session, analyzer, group)
        if group is not None:
            group.join(analyzer, lock, stop)

    def tick(self, now: float) -> None:
        if self.group is not None:
            self.group.tick(now)

    def close(self) -> None:
        """Leave the group (hand the robots over) and drop the queryable; not under the lock."""
        if self.group is not None:
            self.group.leave()
        self._status.undeclare()


def fleet_status(session: zenoh.Session, timeout: float = 2.0, tokens: bool = True) -> dict[str, Any]:
    """Live analyzers (their tokens), group members (theirs) and what each answers on ``status``
    (``tokens`` False: the answers only)."""
    live = session.liveliness()
    analyzers = sorted(str(r.ok.key_expr).rsplit("/", 1)[-1] for r in live.get(ANALYZER_TOKENS, timeout=timeout)
                       if r.ok is not None) if tokens else []  # fmt: skip
    groups: dict[str, list[str]] = {}
    for r in live.get(f"{GROUPS}/*/*", timeout=timeout) if tokens else ():
        if r.ok is not None:
            _, _, name, zid = str(r.ok.key_expr).split("/")
            groups.setdefault(name, []).append(zid)
    answers: dict[str, dict] = {}
    replies = session.get(f"{ANALYZERS}/*/status", timeout=timeout, target=zenoh.QueryTarget.ALL,
                          consolidation=zenoh.ConsolidationMode.NONE)  # fmt: skip
    for r in replies:
        if r.ok is not None:
            try:
                d = json.loads(r.ok.payload.to_bytes())
                answers[str(d["zid"])] = d
            except (ValueError, KeyError, TypeError):
                continue
    return {"analyzers": analyzers, "groups": {k: sorted(v) for k, v in sorted(groups.items())}, "status": answers}


def format_status(st: dict[str, Any]) -> str:
    """``fleet_status`` as lines of text: each group's members and the robots each serves."""
    lines: list[str] = []

    def member(zid: str) -> str:
        d = st["status"].get(zid)
        if d is None:
            return f"  {zid}  (no status answer)"
        serving, pending = d.get("serving", []), d.get("pending", [])
        text = f"  {zid}  serves {len(serving)} robot(s): {', '.join(serving) or '-'}"
        return text + (f"; taking over: {', '.join(pending)}" if pending else "")

    in_groups = {z for zs in st["groups"].values() for z in zs}
    for name, zids in st["groups"].items():
        lines.append(f"group {name}: {len(zids)} member(s)")
        lines += [member(z) for z in zids]
    alone = [z for z in st["analyzers"] if z not in in_groups]
    if alone:
        lines.append(f"analyzers outside any group: {len(alone)}")
        lines += [member(z) for z in alone]
    if not lines:
        lines.append(f"no live analyzer (liveliness tokens {ANALYZER_TOKENS})")
    return "\n".join(lines)
