"""The live analyzer: messages in (zenoh samples or MCAP recordings), one ``RobotPipeline`` per
robot, outputs out (zenoh, MCAP, Rerun).

Inputs are the design's streams (``pag/<robot>/{pose,poses,transition,wrench,outcome}``); outputs
are ``pag/<robot>/grammar`` (one message per symbol), ``pag/<robot>/annotation`` (after every
symbol, and a final one with ``"final": true`` when the run closes) and ``pag/<robot>/log``
(``foxglove.Log`` lines). A bad message is counted, logged once per robot and kind, and skipped:
nothing raises out of ``Analyzer.handle``.

Delivery accounting: a sample whose attachment carries a sequence number and a sender id (what
``pagstream replay`` sends, see ``pagstream.recorders.zenoh_io``) is counted per key; a gap in the
numbers is a loss the analyzer can see, counted per robot (``"lost"`` in the stats) and logged once
per robot. The live analyzer holds the liveliness token ``pag/@analyzers/<zid>`` once it is ready
and answers ``pag/@analyzers/<zid>/received`` with these counts for the robots it serves, which is
how replay knows what arrived. A robot silent for ``idle`` seconds has its run closed and its state
dropped (its counters go to the totals); its delivery counts are kept ``ACK_KEEP_S`` longer.
"""

from __future__ import annotations

import heapq
import itertools
import logging
import math
import os
import struct
import time
import zlib
from collections.abc import Callable, Iterable, Sequence
from typing import Any

from pagstream import records as rec
from pagstream.dcc import dcc_names, p_from_size
from pagstream.encoders import DEFAULT_MAX_SPEED, DEFAULT_STEP
from pagstream.errors import DecodeError, InputError, OutputError, UsageError
from pagstream.kind import KindTracker
from pagstream.kind import feature_names as kind_feature_names
from pagstream.pipeline import KEPT_FAULTS, Event, Fault, RobotPipeline

__all__ = ["Analyzer", "mcap_inputs", "shard_of", "shard_filter", "serve"]

log = logging.getLogger(__name__)

_MAX_ROUTES = 65_536  # keys remembered with their parsed route (bounded: keys come from the network)
_MAX_LEDGER = 262_144  # keys with delivery counts (bounded the same way; the oldest go first)
ACK_KEEP_S = 600.0
"""Seconds a key's delivery counts are kept after its last message (after the robot's eviction too)."""
STATS_FULL_MAX = 50
"""Above this many robots, ``Analyzer.stats`` summarises: totals and the ``STATS_TOP`` worst robots."""
STATS_TOP = 10
QUEUE = 4096
"""Samples zenoh may queue for the analyzer; when full, zenoh's receive thread waits (back-pressure, no loss)."""
BURST = 512
"""Most samples handed to ``Analyzer.handle_many`` at once (bounds the latency one burst adds)."""
GATHER_S = 0.0005
"""Seconds the intake waits for more samples when a wake-up finds only a few (``zenoh_io.drain``)."""
ONE_BY_ONE = 4
"""Up to this many poses of one robot in a burst go through its pipeline one at a time (``push_one``):
for so few, one call per pose costs less than packing them into arrays (``push_poses``)."""
MAX_LATER = 128
"""Most symbols whose annotations may wait (``defer_annotations``) before ``handle_many`` makes them."""
FIT_MAX_POSES = 20_000
"""Most poses of a robot's first run kept for the models' fit check (``fit_check``; a longer run is
checked on these), for at most ``FIT_MAX_ROBOTS`` robots at once (others: on a later run)."""
FIT_MAX_ROBOTS = 64
_SEQ = struct.Struct("<qQQ")  # replay's attachment: send time ns, sequence number, sender id
_COUNTERS = ("runs", "poses", "symbols", "jumps", "orientations_held")


def _known_behaviors(models: dict | None) -> set[str] | None:
    """The behaviors a behavior model was trained on (its task's, with or without a tracker state:
    one that never moves gives no symbol), None without a tracker."""
    behavior = (models or {}).get("behavior")
    if behavior is None or not behavior.tracker:
        return None
    task = behavior.robot_task
    return set(behavior.tracker.states_) | set(task.behaviors if task is not None else ())


class Analyzer:
    """Dispatches incoming messages to per-robot pipelines and their events to the sinks.

    Parameters
    ----------
    encoder, base, step, max_speed : the encoding (see ``RobotPipeline``)
    models : dict of task models or None
        With a behavior and an outcome model, every robot gets a rolling classifier.
    emit : callable(robot, stream, payload bytes, log_time ns, attachment) or None
        Where outputs go (zenoh publishers, an MCAP writer …); called for every output.
    record : callable(key, payload bytes, log_time ns) or None
        Called for every *input* message as well (``--record`` keeps inputs and outputs).
    sink : RerunSink or None
    robots : str or None
        A zenoh key-expression chunk selecting robot names (``robot-*``, ``r1``); others are ignored.
    idle : float or None
        Seconds of silence after which a robot's run is closed.
    accept : callable(robot) -> bool or None
        Another robot filter (``--shard``, ``--group``).
    defer_annotations : bool
        Send every robot's grammar first and make the annotations (the classifier's work, ~half of
        the time per pose) later: ``annotate_some`` when the input queue is empty, at ``tick`` for
        those that already waited at the one before, when more than ``MAX_LATER`` symbols wait,
        and before the robot's next message other than a pose or transition (the same
        annotations, later). The zenoh intake does; ``handle`` callers need not.

    fit_check : bool
        Check each robot's first run against what the models were trained on once it ends
        (``Task.mismatches``, as ``review`` and ``analyze --mcap`` do offline: behavior names,
        sample rate and path length): one warning line per robot that does not fit.
    strict : bool
        With ``fit_check``: a robot that does not fit is an error instead (``error``, a
        ModelError; the zenoh serving loop stops on it, exit 2).

    ``resumed`` holds the robots whose current run this analyzer took over mid-run (``--group``):
    their annotations carry ``"resumed": true`` until the run's final one.
    """

    def __init__(
        self,
        *,
        encoder: str = "aff",
        base: int = 19,
        step: float = DEFAULT_STEP,
        max_speed: float | None = DEFAULT_MAX_SPEED,
        models: dict | None = None,
        emit: Callable[[str, str, bytes, int, Any], None] | None = None,
        record: Callable[[str, bytes, int], None] | None = None,
        sink=None,
        robots: str | None = None,
        idle: float | None = None,
        accept: Callable[[str], bool] | None = None,
        defer_annotations: bool = False,
        fit_check: bool = False,
        strict: bool = False,
        on_evict: Callable[[str], None] | None = None,
    ):
        self.encoder, self.base, self.step, self.max_speed, self.models = encoder, base, step, max_speed, models
        self.emit, self.record, self.sink, self.idle, self.on_evict = emit, record, sink, idle, on_evict
        self._accept = accept
        self._robots_expr = None
        if robots:
            import zenoh

            self._robots_expr = zenoh.KeyExpr(f"pag/{robots}/x")
        self.robots: dict[str, RobotPipeline] = {}
        self.faults: dict[tuple[str, str], int] = {}
        self.outputs: dict[str, int] = {}
        self.delivery: dict[str, list[int]] = {}  # robot -> [received, lost] (sequenced inputs only)
        self.evicted = {"robots": 0, **dict.fromkeys(_COUNTERS, 0), "received": 0, "lost": 0}
        self.evicted_faults: dict[str, int] = {}
        self._seen: dict[str, float] = {}
        self._said: dict[str, tuple[str, str]] = {}
        self._warned: set[tuple[str, str]] = set()  # (robot, "loss" or "orientation"): told once
        self._attachment = None
        self._routes: dict[str, tuple[str, str, bool]] = {}  # key -> robot, stream, wanted
        self._robot_keys: dict[str, list[str]] = {}  # robot -> its keys in _routes
        # key -> (sender, next sequence number, received, lost, last seen (monotonic s)); a tuple
        # replaced whole, so the query callback (another thread) always reads a consistent one
        self._ledger: dict[str, tuple[int, int, int, int, float]] = {}
        self._last_tick = self._last_sweep = -math.inf
        self._names = dcc_names(p_from_size(base))
        self._known = _known_behaviors(models)
        self._unknown: set[tuple[str, str]] = set()  # (robot, behavior) already warned about (bounded below)
        self.resumed: set[str] = set()
        self._defer = defer_annotations and bool(models)
        self._later: dict[str, dict[int, tuple[Any, int]]] = {}  # robot -> sample -> (attachment, log time)
        self._n_later = 0
        self._stale: set[str] = set()  # robots with annotations waiting at the last tick
        self._ends: dict[str, tuple[rec.Outcome, Any, int]] = {}  # robot -> its run's end, waiting (defer)
        self._parsers = {s: _parser(rec.RECORDS[s]) for s in rec.INPUT_STREAMS}
        self._kind_reads_wrench = _reads_wrench((models or {}).get("kind"))
        fits = fit_check and any(getattr(m, "robot_task", None) is not None for m in (models or {}).values())
        self._fit: dict[str, list] | None = {} if fits else None  # robot -> [times, positions, transitions]
        self._fitted: set[str] = set()  # robots whose first run was checked
        self._strict = strict
        self.error: Exception | None = None  # a robot that did not fit, with ``strict``

    # -- faults ---------------------------------------------------------------------------
    def fault(self, robot: str, kind: str, detail: str = "", count: int = 1) -> None:
        n = self.faults.get((robot, kind), 0)
        self.faults[(robot, kind)] = n + count
        if n == 0:
            log.warning(
                "robot %s: %s%s; skipped (further ones are only counted)", robot, kind, f" ({detail})" if detail else ""
            )

    def wants(self, robot: str) -> bool:
        if self._accept is not None and not self._accept(robot):
            return False
        if self._robots_expr is None:
            return True
        import zenoh

        return self._robots_expr.intersects(zenoh.KeyExpr(f"pag/{robot}/x"))

    # -- input ------------------------------------------------------------------------------
    def handle(
        self, key: str, data: bytes, log_time: int | None = None, now: float | None = None, attachment=None
    ) -> None:
        """Process one message; never raises. ``log_time`` is its receive time (ns; default: now);
        ``attachment`` (bytes or zenoh ZBytes, e.g. a send time) goes out with the outputs it causes."""
        self.handle_many(((key, data, log_time, attachment),), now)

    def handle_many(self, messages: Iterable[tuple[str, bytes, int | None, Any]], now: float | None = None) -> None:
        """Process ``(key, data, log_time, attachment)`` messages in order (as ``handle``); never raises.

        Consecutive single poses of one robot go to its pipeline as one batch (the pipeline gives
        the same events for any chunking), so a drained queue costs one encoder call per robot,
        not one per pose; the batch is pushed before that robot's next other message and at the end.
        Sequence numbers are counted per key once per call (``_count_burst``)."""
        now = time.monotonic() if now is None else now
        wall = None
        pending: dict[str, list] = {}  # robot -> [(Pose, attachment, log_time)]
        counted: dict[str, list] = {}  # key -> [robot, its attachments in order ...]
        routes, seen, parsers = self._routes, self._seen, self._parsers if self.record is None else {}
        skip_wrench = self.sink is None and not self._kind_reads_wrench  # checked and counted only
        check_wrench = rec.Wrench.check_bytes if skip_wrench and self.record is None else None
        for key, data, log_time, att in messages:
            route = routes.get(key) or self._route(key)
            if route is None or not route[2]:
                continue
            robot, stream, _ = route
            if log_time is None:
                log_time = wall = wall or time.time_ns()
            if att is not None:
                if type(att) is not bytes and (att := self._attachment_bytes(robot, att)) is None:
                    continue
                c = counted.get(key)
                if c is None:
                    counted[key] = [robot, att]
                else:
                    c.append(att)
            seen[robot] = now
            if check_wrench is not None and stream == "wrench" and check_wrench(data):
                continue  # well-formed, and nothing reads it: counted above, no record made
            try:
                parse = parsers.get(stream)
                try:
                    record = parse(data) if parse is not None else self._parse(robot, stream, data, log_time)
                except DecodeError:
                    record = self._parse(robot, stream, data, log_time)  # the same, with its fault counted
                if record is None or (skip_wrench and stream == "wrench"):
                    continue
                if stream == "pose":
                    mine = pending.get(robot)
                    if mine is None:
                        pending[robot] = [(record, att, log_time)]
                    else:
                        mine.append((record, att, log_time))
                    continue
                if robot in pending:
                    self._push_poses(robot, pending.pop(robot))
                self._push(robot, stream, record, att, log_time)
            except Exception as err:  # a live analyzer never dies on a bad message
                self.fault(robot, "internal error", f"{type(err).__name__}: {err}")
        self._count_burst(counted, now)
        for robot, poses in pending.items():
            self._push_poses(robot, poses)
        while self._n_later > MAX_LATER and self._later:
            self.annotate(next(iter(self._later)))

    def _attachment_bytes(self, robot: str, att) -> bytes | None:
        """An attachment as bytes (zenoh's ZBytes, a buffer); None for anything else (a fault,
        counted: the message is skipped)."""
        try:
            return att.to_bytes() if type(att) is not int and hasattr(att, "to_bytes") else bytes(memoryview(att))
        except (TypeError, ValueError, OverflowError) as err:
            self.fault(robot, "bad attachment", f"{type(att).__name__}: {err}"[:60])
            return None

    def _push(self, robot: str, stream: str, record, att: bytes | None, log_time: int) -> None:
        """One record other than a single pose into its robot's pipeline. What waits for that robot
        is made first (the kind reads a wrench after the symbols before it; a run's end comes before
        anything of the next run); a run's end itself waits with the annotations (``defer``)."""
        if (robot in self._later and stream != "transition") or robot in self._ends:
            self.annotate(robot)
        if stream == "outcome" and self._defer and robot in self.robots:
            self._ends[robot] = (record, att, log_time)
            return
        self._attachment = att
        p = self._pipeline(robot)
        self._send(robot, p.push(record, log_time), log_time)
        if p.watched:
            self._note_watched(robot, p, log_time)

    def _note_watched(self, robot: str, p: RobotPipeline, log_time: int) -> None:
        """Poses the pipeline queued for its pause rule (``defer``): what the rule publishes there is
        made with the robot's waiting annotations (``annotate``, at the next tick at the latest),
        with this send and log time."""
        waiting = self._later.setdefault(robot, {})
        for sample in p.watched:
            if sample not in waiting:
                waiting[sample] = (self._attachment, log_time)
                self._n_later += 1
        p.watched.clear()

    def annotate_some(self) -> bool:
        """Make what waits for one robot (``defer_annotations``: its annotations, then its run's end;
        the robot waiting longest); whether others still wait. Never raises."""
        robot = next(iter(self._later), None) or next(iter(self._ends), None)
        if robot is not None:
            self.annotate(robot)
        return bool(self._later or self._ends)

    def annotate(self, robot: str) -> None:
        """Make and send what waits for a robot: its annotations (each with the send and log time of
        the pose that completed its symbol), then its run's end (the final annotation). Never raises."""
        waiting = self._later.pop(robot, None)
        end = self._ends.pop(robot, None)
        p = self.robots.get(robot)
        if waiting is not None:
            self._n_later -= len(waiting)
            try:
                for ev in p.annotations() if p is not None else ():
                    self._attachment, log_time = waiting.get(ev.sample, (None, time.time_ns()))
                    self._send(robot, [ev], log_time)
            except Exception as err:  # a live analyzer never dies on a bad message
                self.fault(robot, "internal error", f"{type(err).__name__}: {err}")
        if end is not None and p is not None:
            outcome, self._attachment, log_time = end
            try:
                self._send(robot, p.push(outcome, log_time), log_time)
            except Exception as err:
                self.fault(robot, "internal error", f"{type(err).__name__}: {err}")

    def _route(self, key: str) -> tuple[str, str, bool] | None:
        """``(robot, stream, wanted)`` of a key, remembered (bounded); None for a bad key (counted)."""
        try:
            robot, stream = rec.split_topic(key)
        except DecodeError as err:
            self.fault("?", "bad key", str(err))
            return None
        route = (robot, stream, stream not in rec.OUTPUT_STREAMS and self.wants(robot))
        if len(self._routes) < _MAX_ROUTES:
            self._routes[key] = route
            if route[2]:
                self._robot_keys.setdefault(robot, []).append(key)
        return route

    def _count_burst(self, counted: dict[str, list], now: float) -> None:
        """Count the sequenced messages of one ``handle_many`` call (``counted``: key -> ``[robot, its
        messages' attachments in order ...]``): a key whose numbers simply continue (one sender, no
        gap, the usual case) in one step; any other through ``_count`` one by one."""
        ledger, delivery = self._ledger, self.delivery
        for key, c in counted.items():
            robot = c[0]
            e, d = ledger.get(key), delivery.get(robot)
            if len(c) == 2 and e is not None and d is not None and len(c[1]) == 24:  # one message (a paced stream)
                _, seq, snd = _SEQ.unpack(c[1])
                if seq == e[1] and snd == e[0]:
                    ledger[key] = (snd, seq + 1, e[2] + 1, e[3], now)
                    d[0] += 1
                else:
                    self._count(robot, key, seq, snd, now)
                continue
            atts = c[1:]
            n = len(atts)
            if e is not None and d is not None:
                blob = b"".join(atts)
                if len(blob) == 24 * n:
                    sender, expected = e[0], e[1]
                    for _, seq, snd in _SEQ.iter_unpack(blob):
                        if seq != expected or snd != sender:
                            break
                        expected += 1
                    else:
                        ledger[key] = (sender, expected, e[2] + n, e[3], now)
                        d[0] += n
                        continue
            for b in atts:
                if len(b) == 24:
                    _, seq, sender = _SEQ.unpack(b)
                    self._count(robot, key, seq, sender, now)

    def _parse(self, robot: str, stream: str, data: bytes, log_time: int):
        """The record of one input message, or None (a fault counted); records it with ``--record``."""
        if stream not in rec.INPUT_STREAMS:
            self.fault(robot, "unknown stream", stream[:40])
            return None
        if self.record is not None:
            self.record(rec.key(robot, stream), data, log_time)
        try:
            obj = rec.loads(data)
        except DecodeError as err:
            self.fault(robot, "garbage", str(err)[:60])
            return None
        try:
            return rec.RECORDS[stream].from_json(obj)
        except DecodeError as err:
            self.fault(robot, "bad fields", str(err))
            return None

    def _push_poses(self, robot: str, poses: list) -> None:
        """Single poses of one robot, received in a row, through its pipeline at once
        (``RobotPipeline.push_poses``). Each output carries the send time and log time of the pose
        that completed it."""
        if robot in self._ends:  # the end of its run before its next run
            self.annotate(robot)
        if self._fit is not None and robot not in self._fitted:
            self._keep_for_fit(robot, poses)
        try:
            p = self.robots.get(robot) or self._pipeline(robot)
            n = len(poses)
            if n <= ONE_BY_ONE:
                self._push_each(robot, p, poses)
                return
            events = p.push_poses([q for q, _, _ in poses], poses[0][2])
            if p.watched:
                self._attachment = poses[-1][1]
                self._note_watched(robot, p, poses[-1][2])
            if self.sink is not None:
                self._send(robot, [ev for ev in events if type(ev.record) is rec.Pose], poses[-1][2])
            start = events[0].sample
            last = events[n - 1] if len(events) >= n else None
            if (
                events[0].record is poses[0][0]
                and last is not None
                and last.record is poses[-1][0]
                and last.sample - start == n - 1
            ):
                for ev in events[n:]:  # the first n events are the n poses, every one accepted
                    k = ev.sample - start
                    _, self._attachment, log_time = poses[k if 0 <= k < n else n - 1]
                    self._send(robot, [ev], log_time)
                return
            self._send_refused(robot, poses, events)
        except Exception as err:  # a live analyzer never dies on a bad message
            self.fault(robot, "internal error", f"{type(err).__name__}: {err}", len(poses))

    def _push_each(self, robot: str, p: RobotPipeline, poses: list) -> None:
        """``_push_poses`` of a few poses: one ``RobotPipeline.push_one`` each (the receive clock of
        the first, as ``push_poses`` takes it), each pose's events sent with its send and log time."""
        received, sink = poses[0][2], self.sink
        for pose, att, log_time in poses:
            events = p.push_one(pose, received)
            if len(events) > 1 or sink is not None or events[0].record is not pose:
                self._attachment = att
                self._send(robot, events, log_time)  # not just the pose, accepted, that nothing logs
        if p.watched:
            _, self._attachment, log_time = poses[-1]
            self._note_watched(robot, p, log_time)

    def _send_refused(self, robot: str, poses: list, events: list[Event]) -> None:
        """``_push_poses``' events when some of the poses were refused: the accepted poses' own events
        say which sample each is (an output carries the send and log time of the pose that completed it)."""
        by_id = {id(q): k for k, (q, _, _) in enumerate(poses)}
        message = {ev.sample: by_id[id(ev.record)] for ev in events if id(ev.record) in by_id}
        last = len(poses) - 1
        for ev in events:
            if type(ev.record) is not rec.Pose:
                _, self._attachment, log_time = poses[message.get(ev.sample, last)]
                self._send(robot, [ev], log_time)

    # -- delivery accounting -------------------------------------------------------------------
    def _count(self, robot: str, key: str, seq: int, sender: int, now: float) -> None:
        """One sequenced message on ``key``: count it, and any gap before it as lost."""
        e = self._ledger.get(key)
        if e is None or e[0] != sender:  # a new sender: messages before its first one we see are lost
            gap, entry = seq, (sender, seq + 1, 1, seq, now)
        elif seq >= e[1]:
            gap, entry = seq - e[1], (sender, seq + 1, e[2] + 1, e[3] + seq - e[1], now)
        else:  # late (fills a gap counted before) or repeated
            gap, entry = -1 if e[3] else 0, (sender, e[1], e[2] + 1, max(e[3] - 1, 0), now)
        if e is None and len(self._ledger) >= _MAX_LEDGER:
            self._sweep(now, force=True)
        self._ledger[key] = entry
        d = self.delivery.get(robot)
        if d is None:
            d = self.delivery[robot] = [0, 0]
        d[0] += 1
        if gap:
            d[1] += gap
            if gap > 0 and (robot, "loss") not in self._warned:
                self._warned.add((robot, "loss"))
                log.warning(
                    "robot %s: %d message(s) lost on %s (sequence number %d, expected %d); further losses are "
                    "only counted",
                    robot, gap, key, seq, seq - gap,
                )  # fmt: skip

    def acknowledge(self, robots, sender) -> dict[str, Any]:
        """What replay's query asks: of ``robots``, those this analyzer serves (``serves``) and, per
        key of theirs with messages from ``sender``, ``[received, next sequence number]``. Safe to
        call from another thread (reads whole ledger tuples only)."""
        serves: list[str] = []
        keys: dict[str, list[int]] = {}
        if not isinstance(robots, list) or type(sender) is not int:
            return {"serves": serves, "keys": keys}
        streams = rec.INPUT_STREAMS
        for robot in robots[:1_000_000]:
            if type(robot) is not str or not rec.ROBOT_RE.match(robot) or not self.wants(robot):
                continue
            serves.append(robot)
            for stream in streams:
                k = rec.key(robot, stream)
                e = self._ledger.get(k)
                if e is not None and e[0] == sender:
                    keys[k] = [e[2], e[1]]
        return {"serves": serves, "keys": keys}

    def _sweep(self, now: float, force: bool = False) -> None:
        """Drop delivery counts older than ``ACK_KEEP_S`` (or, when full, the oldest half)."""
        old = [k for k, e in self._ledger.items() if now - e[4] > ACK_KEEP_S]
        if force and len(old) < len(self._ledger) // 2:
            old = sorted(self._ledger, key=lambda k: self._ledger[k][4])[: len(self._ledger) // 2]
        for k in old:
            del self._ledger[k]

    def _pipeline(self, robot: str) -> RobotPipeline:
        p = self.robots.get(robot)
        if p is None:
            rc = None
            if self.models:
                from pagstream.classifiers import RollingClassifier  # scikit-learn: only with models

                rc = RollingClassifier.from_models(self.models)
            p = self.robots[robot] = RobotPipeline(
                self.encoder, self.base, self.step, max_speed=self.max_speed, classifier=rc,
                kind=KindTracker.from_models(self.models) if self.models else None,
                defer_annotations=self._defer,
            )  # fmt: skip
            log.info("robot %s appeared", robot)
        return p

    def _send(self, robot: str, events: list[Event], log_time: int) -> None:
        """Every event to its outputs: zenoh/MCAP payloads, log lines, Rerun, fault counters."""
        sink = self.sink
        for sample, r in events:
            kind = type(r)
            if kind is rec.Pose:
                if sink is not None:
                    sink.log_pose(robot, sample, r.t_ns, r.xyz)
            elif kind is rec.PoseBatch:
                if sink is not None:
                    for k, (t, xyz) in enumerate(zip(r.t_ns.tolist(), r.xyz.tolist(), strict=True)):
                        sink.log_pose(robot, sample + k, t, xyz)
            elif kind is rec.Symbol:
                if self._defer:  # its annotation comes later (annotate), with this attachment and log time
                    waiting = self._later.setdefault(robot, {})
                    if sample not in waiting:
                        waiting[sample] = (self._attachment, log_time)
                        self._n_later += 1
                self._out(robot, r, log_time)
                self._log(robot, r.t_ns, f"grammar #{r.index}: {r.symbol} {self._names[r.symbol]}", "DEBUG", log_time)
                if sink is not None:
                    sink.log_symbol(robot, sample, r.t_ns, r.index, r.symbol, r.base)
            elif kind is rec.Annotation:
                self._annotation(robot, sample, r, log_time)
            elif kind is Fault:
                if r.kind not in KEPT_FAULTS:
                    self.fault(robot, r.kind, r.detail, r.count)
                elif r.kind == "orientation" and (robot, "orientation") not in self._warned:  # kept: in stats
                    self._warned.add((robot, "orientation"))
                    log.warning("robot %s: %d pose(s) of a run with %s", robot, r.count, r.detail)
            elif kind is rec.Transition:
                self._check_behavior(robot, r.behavior)
                if self._fit is not None and robot not in self._fitted:
                    entry = self._fit_entry(robot)  # a run's first transition comes before its poses
                    if entry is not None:
                        entry[2].append((r.t_ns, r.behavior))
                if sink is not None:
                    sink.log_transition(robot, sample, r.t_ns, r.behavior)
            elif sink is not None and kind is rec.Wrench:
                sink.log_wrench(robot, sample, r.t_ns, r.force, r.torque)

    def _annotation(self, robot: str, sample: int, a: rec.Annotation, log_time: int) -> None:
        waiting = self._later.get(robot)
        if waiting and waiting.pop(sample, None) is not None:  # made at once (a run's end)
            self._n_later -= 1
        if robot in self.resumed:
            a.resumed = True
            if a.final:
                self.resumed.discard(robot)
        self._out(robot, a, log_time)
        if self.sink is not None:
            if a.final:
                self.sink.log_final(robot, a.t_ns, sample, a)
            else:
                self.sink.log_annotation(robot, sample, a)
        if a.final:
            if self._fit is not None and robot not in self._fitted:
                self._check_fit(robot)
            level = "WARNING" if a.outcome == "failure" else "INFO"
            runs = self.robots[robot].runs
            text = f"run {runs} ends: outcome {a.outcome} (p_failure {a.outcome_score:.2f})"
            self._log(robot, a.t_ns, text, level, log_time)
            self._said.pop(robot, None)
            return
        said = (a.behavior, a.outcome)
        if said != self._said.get(robot):
            self._said[robot] = said
            text = f"behavior {a.behavior}, outcome {a.outcome} (p_failure {a.outcome_score:.2f})"
            self._log(robot, a.t_ns, text, "INFO", log_time)

    def _out(self, robot: str, record, log_time: int) -> None:
        stream = record.STREAM
        self.outputs[stream] = self.outputs.get(stream, 0) + 1
        if self.emit is not None:
            att = self._attachment  # the message's own: outputs carry its send time, not the sequence
            self.emit(robot, stream, rec.dumps(record.to_json()), log_time, att[:8] if att and len(att) >= 8 else None)

    def _log(self, robot: str, t_ns: int, text: str, level: str, log_time: int) -> None:
        self._out(robot, rec.Log(t_ns, text, level), log_time)

    def _fit_entry(self, robot: str) -> list | None:
        """``[times, positions, transitions]`` kept of a robot's first run (None past ``FIT_MAX_ROBOTS``:
        robots come from the network)."""
        kept = self._fit.get(robot)
        if kept is None and len(self._fit) < FIT_MAX_ROBOTS:
            kept = self._fit[robot] = [[], [], []]
        return kept

    def _keep_for_fit(self, robot: str, poses: list) -> None:
        """Times and positions of a robot's first run, for ``_check_fit`` (at most ``FIT_MAX_POSES``)."""
        kept = self._fit_entry(robot)
        if kept is None:
            return
        room = FIT_MAX_POSES - len(kept[0])
        if room > 0:
            for pose, _, _ in poses[:room]:
                kept[0].append(pose.t_ns)
                kept[1].append(pose.xyz)

    def _check_fit(self, robot: str) -> None:
        """A robot's first run against the models' training (``check_fit``): one warning line when it
        does not fit; with ``strict``, ``error`` is set instead. Never raises."""
        import numpy as np

        from pagstream.errors import ModelError
        from pagstream.run import Run

        self._fitted.add(robot)
        t, xyz, transitions = self._fit.pop(robot, None) or ([], [], [])
        if len(t) < 2:
            return
        run = Run(
            robot, "live", np.array(t, np.int64), np.array(xyz, np.float64).reshape(-1, 3), transitions=transitions
        )
        tasks: dict[str, tuple[Any, list[str]]] = {}  # models trained on one task are checked once (~1.5 ms)
        for name, m in sorted(self.models.items()):
            if m.robot_task is not None:
                tasks.setdefault(repr(m.robot_task.to_json()), (m.robot_task, []))[1].append(
                    f"{name} ({m.path})" if m.path else name
                )
        try:  # as model_files.check_fit, in one line
            said = [f"the {' and '.join(names)} model{'s do' if len(names) > 1 else ' does'} not fit: {why}"
                    for task, names in tasks.values() for why in task.mismatches([run])]  # fmt: skip
        except Exception as err:  # a live analyzer never dies on a bad message
            self.fault(robot, "internal error", f"{type(err).__name__}: {err}")
            return
        if not said:
            return
        line = f"robot {robot}'s first run: " + "; ".join(said)
        if self._strict:
            self.error = self.error or ModelError(line + " (--strict)")
            return
        log.warning("%s", line)

    def _check_behavior(self, robot: str, name: str) -> None:
        """Warn once per robot and name when a robot's transitions name a behavior the model never saw."""
        key = (robot, name)
        if self._known is None or name in self._known or key in self._unknown or len(self._unknown) >= 1000:
            return
        self._unknown.add(key)
        log.warning(
            "robot %s: behavior %r is not one the model knows (%s): its annotations cannot name it",
            robot, name[:60], ", ".join(sorted(self._known)),
        )  # fmt: skip

    # -- time ------------------------------------------------------------------------------
    def tick(self, now: float | None = None) -> None:
        """Close the runs of robots silent for longer than ``idle`` seconds and drop their state; make
        the annotations that were already waiting at the last tick (``defer_annotations``: the
        intake makes them when idle; this bounds how long they wait when it never is)."""
        now = time.monotonic() if now is None else now
        for robot in [r for r in self._stale if r in self._later or r in self._ends]:  # waited since the last tick
            self.annotate(robot)
        self._stale = self._later.keys() | self._ends.keys()
        if now - self._last_sweep >= 5.0:
            self._last_sweep = now
            self._sweep(now)
        if self.idle is None:
            return
        if now - self._last_tick < min(self.idle / 4, 0.1):
            return
        self._last_tick = now
        for robot, seen in list(self._seen.items()):
            if now - seen > self.idle:
                p = self.robots.get(robot)
                if p is not None:
                    self.annotate(robot)
                    self._attachment = None  # made by silence, not by a message
                    self._send(robot, p.flush(), time.time_ns())
                self.evict(robot)

    def away(self, seconds: float) -> None:
        """The analyzer itself did not run for ``seconds`` (stopped, starved of CPU): its robots'
        silence clocks move on by that, so what still waits in its own queue is not taken for
        silence (their runs would be closed and split in two)."""
        for robot in self._seen:
            self._seen[robot] += seconds

    def evict(self, robot: str, reason: str | None = None) -> None:
        """Drop a robot's state (pipeline, routes, fault and delivery counters); its counters are
        added to ``evicted`` / ``evicted_faults``, so the totals stay true. A robot that comes back
        starts afresh (grammar index 0). Its delivery counts per key stay (``ACK_KEEP_S``).
        ``reason`` is logged (default: silent for ``idle`` s)."""
        self.annotate(robot)  # the symbols sent have their annotations, as without deferring
        self._seen.pop(robot, None)
        if self._fit is not None:
            self._fit.pop(robot, None)  # a run that never ended is not checked
        self.resumed.discard(robot)
        self._said.pop(robot, None)
        self._warned -= {(robot, "loss"), (robot, "orientation")}
        for k in self._robot_keys.pop(robot, ()):
            self._routes.pop(k, None)
        p = self.robots.pop(robot, None)
        ev = self.evicted
        ev["robots"] += 1
        if p is not None:
            for k, v in p.stats().items():
                ev[k] = ev.get(k, 0) + v
        d = self.delivery.pop(robot, None)
        if d is not None:
            ev["received"] += d[0]
            ev["lost"] += d[1]
        for key in [k for k in self.faults if k[0] == robot]:
            n = self.faults.pop(key)
            self.evicted_faults[key[1]] = self.evicted_faults.get(key[1], 0) + n
        if self.on_evict is not None:
            self.on_evict(robot)
        log.info("robot %s: %s, state dropped", robot, reason or f"silent for {self.idle:g} s")

    def close(self) -> None:
        """Close every open run (final annotations)."""
        for robot, p in self.robots.items():
            self.annotate(robot)
            self._attachment = None  # made by the close, not by a message
            self._send(robot, p.flush(), time.time_ns())

    def _robot_stats(self, robot: str) -> dict[str, int]:
        p = self.robots.get(robot)
        out = p.stats() if p is not None else dict.fromkeys(_COUNTERS, 0)
        d = self.delivery.get(robot)
        if d is not None:
            out["received"], out["lost"] = d
        return out

    def totals(self) -> dict[str, Any]:
        """Counters over every robot ever served (present and evicted), and faults by kind."""
        tot = dict(self.evicted)
        tot.pop("robots")
        for robot in self.robots.keys() | self.delivery.keys():
            for k, v in self._robot_stats(robot).items():
                tot[k] = tot.get(k, 0) + v
        faults = dict(self.evicted_faults)
        for (_, kind), n in self.faults.items():
            faults[kind] = faults.get(kind, 0) + n
        return {"robots": len(self.robots.keys() | self.delivery.keys()), "evicted": self.evicted["robots"],
                **tot, "faults": dict(sorted(faults.items()))}  # fmt: skip

    def stats(self, full: bool | None = None) -> dict[str, Any]:
        """Counters: per robot (``robots``, ``faults``) when there are at most ``STATS_FULL_MAX``
        robots or ``full``; above that (and not ``full``), the ``STATS_TOP`` robots with the most
        refused and lost messages only (``"summarised": true``). ``totals`` always covers every
        robot, evicted ones included."""
        faults: dict[str, dict[str, int]] = {}
        for (robot, kind), n in sorted(self.faults.items()):
            faults.setdefault(robot, {})[kind] = n
        names = sorted(self.robots.keys() | self.delivery.keys())
        summarise = not full and len(names) > STATS_FULL_MAX
        if summarise:

            def badness(r: str) -> tuple[int, str]:
                d = self.delivery.get(r)
                return (-(sum(faults.get(r, {}).values()) + (d[1] if d else 0)), r)

            names = sorted(sorted(names, key=badness)[:STATS_TOP])
            faults = {r: faults[r] for r in names if r in faults}
        out = {
            "robots": {r: self._robot_stats(r) for r in names},
            "outputs": dict(self.outputs),
            "faults": faults,
            "totals": self.totals(),
        }
        if summarise:
            out["summarised"] = True
        return out


def _reads_wrench(kind_model) -> bool:
    """Whether a kind model's columns include the wrench ones (then the live path pushes every
    wrench; otherwise, without a Rerun view, a wrench is only checked and counted)."""
    if kind_model is None:
        return False
    cols = getattr(kind_model.estimator, "columns", None)
    names = kind_feature_names(True)
    return cols is None or any(0 <= c < len(names) and names[c].startswith("wrench") for c in cols)


def _parser(cls: type) -> Callable[[bytes], Any]:
    """A record type's parser of raw payloads (``from_bytes`` where it has one); DecodeError when bad."""
    fast = getattr(cls, "from_bytes", None)
    return fast if fast is not None else lambda data: cls.from_json(rec.loads(data))


def shard_of(robot: str, n: int) -> int:
    """Stable shard of a robot name (CRC-32, the same on every machine and Python run)."""
    return zlib.crc32(robot.encode()) % n


def shard_filter(spec: str) -> Callable[[str], bool]:
    """``"i/n"`` -> a predicate selecting the robots of shard ``i`` of ``n``."""
    try:
        i, n = (int(x) for x in spec.split("/"))
        if not 0 <= i < n:
            raise ValueError
    except ValueError:
        raise UsageError(f"--shard expects I/N with 0 <= I < N (e.g. 0/2), not {spec!r}") from None
    return lambda robot: shard_of(robot, n) == i


def mcap_inputs(paths: Sequence[str | os.PathLike], rename: str | None = None, ros=None):
    """Input messages of recordings, merged in log-time order, with the fleet's robot names:
    yields ``(key, data, log_time)``. Several recordings play as several robots, as in replay."""
    from pagstream.recorders.replay import fleet_plan

    plan = fleet_plan(paths, rename, ros)
    streams = []
    for i, (_, robot, items) in enumerate(plan):
        streams.append([(t, i, k, rec.key(robot, s), d) for k, (t, s, d) in enumerate(items)])
    for t, _, _, key, data in heapq.merge(*streams):
        yield key, data, t


class _Outputs:
    """The analyze command's sinks: zenoh publishers, an MCAP writer, a Rerun sink (each optional)."""

    def __init__(self, a, session, classifier_behaviors: list[str]):
        self.session = session
        self.publishers = self.writer = self.sink = self.ros2 = self.foxglove = None
        self.record_error: Exception | None = None  # why --record stopped, if it did
        self.viewer_error: Exception | None = None  # why the --rerun viewers did not take the data
        self._viewers: list = []
        if getattr(a, "foxglove", None):  # first: a port in use fails before any file is created
            from .foxglove_sink import FoxgloveSink

            self.foxglove = FoxgloveSink.serve(a.foxglove)
        if session is not None:
            from pagstream.recorders.zenoh_io import Publishers

            self.publishers = Publishers(session)
            if getattr(a, "ros2", False):  # the grammar and annotations as ROS 2 topics too
                from pagstream.recorders.rmw_zenoh import Ros2Outputs

                self.ros2 = Ros2Outputs(session, a.domain)
        if a.record:
            from pagstream.recorders.mcap_io import McapRecordWriter

            try:
                # from files: written whole or not at all (a file already there is kept on failure);
                # live: in place, every closed chunk readable after a crash (`recover`)
                self.writer = McapRecordWriter(a.record, chunk_size=4 * 1024 * 1024, replace=bool(a.mcap))
            except OSError as err:
                raise OutputError(f"{a.record}: cannot write ({err.strerror or err})") from None
        if a.rerun:
            from .rerun_sink import RerunSink, RerunTarget, viewer_targets

            targets = [RerunTarget.parse(s) for s in a.rerun]
            if any(t.kind == "serve-web" for t in targets):
                raise UsageError("analyze --rerun takes save:, connect: or spawn (serve-web is review's)")
            self.sink = RerunSink.live(targets, f"analyze-{int(time.time())}", classifier_behaviors)
            self._viewers = viewer_targets(targets)
        self.record_input = self.keep if self.writer is not None or self.foxglove is not None else None

    def emit(self, robot: str, stream: str, data: bytes, log_time: int, attachment=None) -> None:
        key = rec.key(robot, stream)
        if self.publishers is not None:
            self.publishers.put(key, data, attachment)
        if self.ros2 is not None:
            self.ros2.put(robot, stream, data)
        self.keep(key, data, log_time)

    def keep(self, key: str, data: bytes, log_time: int) -> None:
        """A message (input or output) to ``--record`` and ``--foxglove``."""
        if self.writer is not None:
            try:
                self.writer.write_key(key, data, log_time)
            except OutputError as err:
                self._recording_failed(err)
        if self.foxglove is not None:
            self.foxglove.put(key, data, log_time)

    def flush_recording(self) -> None:
        """Close the recording's open chunk (twice a second, live)."""
        if self.writer is not None:
            try:
                self.writer.flush()
            except OutputError as err:
                self._recording_failed(err)

    def _recording_failed(self, err: OutputError) -> None:
        """The ``--record`` file cannot be written (a full disk ...): said once, with what the file
        keeps; the analysis and the other outputs go on, and the command ends with this error."""
        self.writer = None
        self.record_error = err
        log.warning("%s; the analysis goes on without recording", err)

    def forget(self, robot: str) -> None:
        """A robot the analyzer dropped: its zenoh publishers are undeclared, its Foxglove channels
        withdrawn and its Rerun rows sent (a robot that comes back gets new ones); never raises."""
        try:
            if self.publishers is not None:
                self.publishers.forget(f"pag/{robot}/")
            if self.foxglove is not None:
                self.foxglove.withdraw(robot)
            if self.sink is not None:
                self.sink.forget_robot(robot)
        except Exception as err:  # an output problem must never stop the analyzer
            log.warning("robot %s: outputs not released (%s: %s)", robot, type(err).__name__, err)

    def close(self, ok: bool = True) -> None:
        """Finish every output; ``ok`` False (the command failed): the ``--mcap`` recording's copy is
        dropped instead, so a file already at ``--record`` is kept."""
        if not ok and self.writer is not None:
            self.writer.abort()  # a live recording is finished all the same: it keeps what it has
            self.writer = None
        if self.writer is not None:
            try:
                self.writer.close()
            except OutputError as err:
                self._recording_failed(err)
        for part in (self.sink, self.ros2, self.foxglove, self.publishers):
            if part is not None:
                part.close()
        if self._viewers and (why := self.sink.errors.get("flush")):
            from .rerun_sink import undelivered

            self.viewer_error = undelivered(self._viewers, why)


def serve(a, models: dict | None, encoding, outputs_done: Callable[[], None] | None = None) -> int:
    """``pagstream analyze``: live from zenoh, or from ``--mcap`` recordings; prints the counters.
    ``outputs_done`` is called once every output is closed and the stats printed, before the exit's
    error if there is one (the ``--rerun save:`` files then take their names: they are whole)."""
    from pagstream.recorders.commands import stop_event
    from pagstream.recorders.zenoh_io import close_session

    stop = stop_event()
    session = group = None
    if getattr(a, "group", None) and a.mcap:
        raise UsageError("--group takes robots from zenoh: it cannot be used with --mcap")
    if not a.mcap or a.connect or a.listen or a.zenoh_config:
        from pagstream.recorders.zenoh_io import open_session

        from .group import session_settings

        session = open_session(a, settings=session_settings(a))
    try:
        if getattr(a, "group", None):
            from .group import Group

            group = Group(session, a.group, settle=a.settle, idle=a.idle)
        behaviors = list(models["behavior"].tracker.states_) if models and "behavior" in models else []
        out = _Outputs(a, session, behaviors)
        an = Analyzer(
            encoder=encoding.encoder, base=encoding.base, step=encoding.step, max_speed=encoding.max_speed,
            models=models, emit=out.emit,
            record=out.record_input, sink=out.sink, robots=a.robots,
            idle=a.idle, accept=group.accept if group else shard_filter(a.shard) if a.shard else None,
            defer_annotations=not a.mcap and not getattr(a, "ros2", False),  # the intake thread makes them when idle
            fit_check=not a.mcap, strict=bool(getattr(a, "strict", False)),  # --mcap checks the files first
            on_evict=out.forget,
        )  # fmt: skip
        _load_kernels(models)
        ok = read_all = False
        try:
            if a.mcap:
                read_all = ok = _serve_mcap(a, an, stop)  # interrupted: the --record copy is dropped
            else:
                _serve_zenoh(a, session, an, out, stop, group)
                ok = True
        finally:
            an.close()
            out.close(ok)
    finally:
        if session is not None:
            close_session(session)
    return _report(a, an, out, group, read_all, outputs_done)


def _report(a, an: Analyzer, out: _Outputs, group, read_all: bool, outputs_done=None) -> int:
    """The stats as JSON on stdout, then the exit: the error that stopped the run, the recording or
    the Rerun viewers (exit 2), an interrupted ``--mcap`` (130), rmw_zenoh's sequence gaps (3)."""
    import json
    import sys

    stats = an.stats(full=True if getattr(a, "stats_all", False) else None)
    if out.publishers is not None:
        stats["zenoh_outputs"] = {"sent": out.publishers.sent}
    if group is not None:
        stats["group"] = group.stats()
    print(json.dumps({"stats": stats}), file=sys.stdout)
    if outputs_done is not None:
        outputs_done()
    if an.error is not None:  # --strict: a robot's first run did not fit the models
        raise an.error
    for err in (out.record_error, out.viewer_error):  # the analysis went on without that output
        if err is not None:
            raise err
    if a.mcap and not read_all:
        kept = "; --record was not written (a file already there is kept)" if a.record else ""
        print(f"pagstream: analyze --mcap interrupted: the stats cover the messages read until then{kept}",
              file=sys.stderr)  # fmt: skip
        return 130
    return 3 if getattr(a, "ros2", False) and stats["totals"].get("lost") else 0  # rmw_zenoh's sequence gaps


def _load_kernels(models: dict | None) -> None:
    """Compile or load the encoder's (and the kind forests') kernels before the first pose arrives,
    then take every start-up object out of the garbage collector's reach."""
    from pagstream.encoders import load_kernels

    load_kernels()
    if models and "kind" in models:
        from pagstream.kind import load_forest_kernel

        load_forest_kernel()
    _freeze_startup_objects()


def _freeze_startup_objects() -> None:
    """Move every object alive after start-up (models, scikit-learn, numba, zenoh: ~190 k) out of
    the cyclic garbage collector's reach (``gc.freeze``). A full collection scans them all, which
    stalled the live path for 50-200 ms every few seconds (the p99.9 of its latency); the
    collector still runs, over what is created later."""
    import gc

    gc.collect()
    gc.freeze()


def _serve_mcap(a, an: Analyzer, stop) -> bool:
    """``analyze --mcap``: the recordings' messages in bursts, as the intake thread hands them over;
    whether every message was read (False: stopped by SIGINT or SIGTERM)."""
    from pagstream.progress import status
    from pagstream.recorders.ros import RosOptions  # MCAP readers: only with --mcap
    from pagstream.recorders.sources import recording_paths

    paths = recording_paths(a.mcap)
    if an.models:  # the same fit check as review and evaluate: a warning per mismatch, --strict refuses
        from .model_files import check_fit
        from .offline import read_recordings

        check_fit(an.models, [run for _, run in read_recordings(paths, RosOptions.from_args(a))], strict=a.strict)
    status(f"analyzing {len(paths)} recording(s)")
    inputs = mcap_inputs(paths, a.robot, RosOptions.from_args(a))
    while not stop.is_set():
        chunk = [(k, d, t, None) for k, d, t in itertools.islice(inputs, BURST)]
        if not chunk:
            if not an.totals().get("poses"):
                raise InputError(f"{', '.join(map(str, paths))}: no /pag/<robot>/pose messages (nor ROS poses)")
            return True
        an.handle_many(chunk)
    return False


def _acknowledger(an: Analyzer, received_key: str):
    """The callback of ``pag/@analyzers/<zid>/received``: replay asks what arrived (never raises,
    never waits for the lock)."""
    import json

    def on_query(q) -> None:
        try:
            req = json.loads(q.payload.to_bytes()) if q.payload is not None else {}
            ans = an.acknowledge(req.get("robots"), req.get("sender")) if isinstance(req, dict) else None
            q.reply(received_key, json.dumps(ans or {"serves": [], "keys": {}}))
        except Exception as err:
            log.warning("acknowledgement query not answered (%s: %s)", type(err).__name__, err)

    return on_query


def _bytes(zbytes) -> bytes | None:
    return None if zbytes is None else zbytes.to_bytes()


def _taker(
    an: Analyzer, lock, take: Callable[[str, float], bool] | None = None, declared=None
) -> Callable[[list], None]:
    """What the intake thread does with a burst of zenoh samples: ``an.handle_many`` under ``lock``.
    ``take(key, now)``, a group's ownership check, is asked first, from the key alone: another
    member's message costs a key lookup, no payload or attachment copy (a member's cost scales with
    the robots it owns). A key not seen before is declared in the session first (``declared``, a
    ``zenoh_io.DeclaredKeys``: zenoh then routes its samples from a cache)."""
    known = declared.keys if declared is not None else None

    def on_burst(samples: list) -> None:
        if take is None:  # every sample's key, payload and attachment in one pass
            msgs = [
                (str(s.key_expr), s.payload.to_bytes(), None, None if (a := s.attachment) is None else a.to_bytes())
                for s in samples
            ]
            if known is not None:
                for m in msgs:
                    if m[0] not in known:
                        declared.add(m[0])
            with lock:
                an.handle_many(msgs)
            return
        keys = [str(s.key_expr) for s in samples]
        if known is not None:
            for key in keys:
                if key not in known:
                    declared.add(key)
        with lock:
            now = time.monotonic()
            mine = [(k, s) for k, s in zip(keys, samples, strict=True) if take(k, now)]
            msgs = [(k, s.payload.to_bytes(), None, _bytes(s.attachment)) for k, s in mine]
            an.handle_many(msgs, now)

    return on_burst


def _serve_zenoh(a, session, an: Analyzer, out: _Outputs, stop, group=None) -> None:
    """Take samples from a bounded queue in one thread (``zenoh_io.drain``); close idle runs, print
    stats and flush the MCAP file here."""
    import json
    import sys
    import threading

    lock = threading.Lock()  # the intake thread handles samples; ticks run here

    from pagstream.recorders.zenoh_io import analyzer_received_key, analyzer_token_key, connected

    take = group.take if group is not None else None
    zid = str(session.info.zid())
    received_key = analyzer_received_key(zid)
    from pagstream.recorders.zenoh_io import DeclaredKeys

    declared = DeclaredKeys(session)
    subs, worker, what = _subscribe(a, session, an, lock, take, declared)
    qbl = session.declare_queryable(received_key, _acknowledger(an, received_key))
    from .group import Presence

    presence = Presence(session, an, group, lock, stop)  # status queryable; a group's view settles first
    token = session.liveliness().declare_token(analyzer_token_key(zid))  # ready: models and kernels are loaded
    print(f"analyzing {what} as {analyzer_token_key(zid)}", file=sys.stderr, flush=True)
    if a.connect and not connected(session):
        log.warning("reached no zenoh router or peer at %s yet; zenoh keeps trying", ", ".join(a.connect))
    t_end = None if a.duration is None else time.monotonic() + a.duration
    last_stats = last_flush = last = time.monotonic()
    try:
        while not stop.wait(0.05) and (t_end is None or time.monotonic() < t_end) and an.error is None:
            now = time.monotonic()
            with lock:
                if now - last > AWAY_S:  # this loop, and so the analyzer, did not run meanwhile
                    an.away(now - last)
                last = now
                an.tick(now)
                presence.tick(now)
                if a.stats and now - last_stats >= a.stats:
                    last_stats = now
                    print(f"stats {json.dumps(an.stats())}", file=sys.stderr, flush=True)
                if now - last_flush >= 0.5:
                    out.flush_recording()
                    last_flush = now
    finally:  # the intake thread always ends before the process does
        presence.close()  # a group member stops serving before the others take over
        token.undeclare()
        for sub in subs:
            sub.undeclare()
        _finish_intake(worker, lock)
        declared.close()
        qbl.undeclare()  # after the last sample: a final query still sees every count


AWAY_S = 1.0
"""A serving loop (every 50 ms) that did not run for this long (s) means the analyzer was away."""


def _subscribe(a, session, an: Analyzer, lock, take, declared=None):
    """The input subscribers (ROS 2 topics on rmw_zenoh's keys, or ``pag/<robot>/<stream>`` drained
    by one intake thread), that thread (or None) and what the ready line names."""
    import threading

    import zenoh

    from pagstream.recorders.zenoh_io import drain

    worker = None
    if getattr(a, "ros2", False):  # ROS 2 topics on rmw_zenoh's keys instead of pag/<robot>/<stream>
        from pagstream.recorders.rmw_zenoh import Ros2Input

        ros2 = Ros2Input.from_args(a, fault=an.fault, delivery=an.delivery)

        def on_message(k: str, d: bytes, t: int, att) -> None:
            if take is None or take(k, time.monotonic()):
                an.handle(k, d, t, attachment=att)

        subs = ros2.subscribe(session, on_message, lock)
        what = "ROS 2 " + ", ".join(ros2.selectors())
    else:  # a full queue blocks zenoh's receive thread, which pushes back to BLOCK publishers: nothing dropped
        subs = [
            session.declare_subscriber(
                f"pag/{a.robots or '*'}/*", zenoh.handlers.FifoChannel(QUEUE), allowed_origin=zenoh.Locality.REMOTE
            )
        ]

        def idle() -> bool:
            with lock:
                return an.annotate_some()

        worker = threading.Thread(
            target=drain, args=(subs[0].handler, _taker(an, lock, take, declared), BURST, idle, GATHER_S),
            name="pagstream-intake",
            daemon=True,
        )  # fmt: skip
        worker.start()
        what = "pag/<robot>/{pose,poses,transition,wrench,outcome}"
    return subs, worker, what


def _finish_intake(worker, lock) -> None:
    """After the subscribers are undeclared: the intake thread handles what is still queued, then
    ends; a ROS 2 callback still running finishes first (the runs are closed next)."""
    if worker is not None:
        worker.join(30.0)
        if not worker.is_alive():
            return
        log.warning("the intake thread did not finish within 30 s; samples still queued are not counted")
    lock.acquire(timeout=30.0)
