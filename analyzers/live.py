"""``pagstream analyze``: per robot, a streaming encoder and the rolling classifier, live or from MCAP.

Inputs are the design's streams (``pag/<robot>/{pose,transition,wrench,outcome}``, and
``pag/<robot>/poses`` for several poses per message); outputs are
``pag/<robot>/grammar`` (one message per symbol) and ``pag/<robot>/annotation`` (after every
symbol, and a final one with ``"final": true`` when the run closes), sent to zenoh, MCAP and/or
Rerun. A bad message is counted, logged once per robot and kind, and skipped: nothing raises
out of ``Analyzer.handle``.
"""

from __future__ import annotations

import heapq
import logging
import math
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pagstream import messages as msg
from pagstream.encoders import DEFAULT_STEP, make_encoder
from pagstream.errors import DecodeError

__all__ = ["RobotAnalyzer", "Analyzer", "mcap_inputs"]

log = logging.getLogger(__name__)

Output = tuple[str, str, dict[str, Any], int]  # robot, stream, payload, pose sample index
_MAX_ROUTES = 65_536  # keys remembered with their parsed route (bounded: keys come from the network)


@dataclass
class RobotAnalyzer:
    """One robot's run state. Memory is bounded: the encoder's state, the classifier's window and
    (capped) grammar, and counters."""

    robot: str
    encoder: str = "aff"
    base: int = 19
    step: float = DEFAULT_STEP
    models: dict | None = None
    symbols: int = 0  # grammar index, per robot, across runs
    runs: int = 0
    poses: int = 0
    counts: dict[str, int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self._enc = make_encoder(self.encoder, self.base, self.step)
        self._name = self._enc.name
        self._rc = None
        if self.models:
            from .evaluate import rolling_for

            self._rc = rolling_for(self.models)
        self._open = False
        self._sample = 0
        self._last_t: int | None = None
        self._said: tuple | None = None
        from pagstream.dcc import dcc_names, p_from_size

        self._names = dcc_names(p_from_size(self.base))

    def pose(self, p: msg.Pose) -> tuple[list[Output], str | None]:
        """Feed one pose; returns the outputs and, if it was skipped, the fault kind."""
        x, y, z = p.xyz
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
            return [], "nonfinite"
        if self._last_t is not None and p.t_ns <= self._last_t:
            return [], "duplicate" if p.t_ns == self._last_t else "backwards"
        self._last_t = p.t_ns
        if not self._open:
            self._open, self._sample = True, 0
            self.runs += 1
        self._sample += 1
        self.poses += 1
        return self._outputs(self._enc.push(p.t_ns, p.xyz)), None

    def pose_batch(self, b: msg.PoseBatch) -> tuple[list[Output], dict[str, int], np.ndarray]:
        """Feed a batch of poses; returns the outputs, the skipped poses per fault kind, and the
        accepted poses' indices into the batch. The same checks, in the same order, as ``pose``."""
        t = b.t_ns
        finite = np.isfinite(b.xyz).all(axis=1)
        before = np.iinfo(np.int64).min if self._last_t is None else self._last_t
        latest = np.maximum.accumulate(np.where(finite, t, before))  # latest accepted time so far
        prev = np.concatenate([[before], latest[:-1]])
        ok = finite & (t > prev)
        faults = {
            "nonfinite": int((~finite).sum()),
            "duplicate": int((finite & (t == prev)).sum()),
            "backwards": int((finite & (t < prev)).sum()),
        }
        idx = np.flatnonzero(ok)
        if not idx.size:
            return [], faults, idx
        self._last_t = int(t[idx[-1]])
        if not self._open:
            self._open, self._sample = True, 0
            self.runs += 1
        self._sample += idx.size
        self.poses += idx.size
        return self._outputs(self._enc.push(t[idx], b.xyz[idx])), faults, idx

    def _outputs(self, g) -> list[Output]:
        """The messages for new symbols: grammar, a log line, and the annotation after each."""
        out: list[Output] = []
        for s, t, sample in zip(g.symbol.tolist(), g.time.tolist(), g.sample.tolist(), strict=True):
            out.append((self.robot, "grammar", msg.symbol_payload(t, self.symbols, s, self._name, self.base), sample))
            line = f"grammar #{self.symbols}: {s} {self._names[s]}"
            out.append((self.robot, "log", msg.log_payload(t, line, "DEBUG"), sample))
            self.symbols += 1
            if self._rc is not None:
                a = self._rc.push(s, t)
                ann = msg.annotation_payload(t, a["behavior"], a["behavior_scores"], a["outcome"], a["outcome_score"])
                out.append((self.robot, "annotation", ann, sample))
                said = (a["behavior"], a["outcome"])
                if said != self._said:
                    self._said = said
                    text = f"behavior {a['behavior']}, outcome {a['outcome']} (p_failure {a['outcome_score']:.2f})"
                    out.append((self.robot, "log", msg.log_payload(t, text), sample))
        return out

    def close_run(self) -> list[Output]:
        """End the current run: the final annotation (with the whole-run outcome), state reset."""
        if not self._open:
            return []
        self._open = False
        self._enc.flush()
        out: list[Output] = []
        if self._rc is not None and self._last_t is not None:
            a = self._rc.flush()
            payload = msg.annotation_payload(
                self._last_t, a["behavior"], a["behavior_scores"], a["outcome"], a["outcome_score"]
            )
            payload["final"] = True
            out.append((self.robot, "annotation", payload, max(self._sample - 1, 0)))
            level = "WARNING" if a["outcome"] == "failure" else "INFO"
            text = f"run {self.runs} ends: outcome {a['outcome']} (p_failure {a['outcome_score']:.2f})"
            out.append((self.robot, "log", msg.log_payload(self._last_t, text, level), max(self._sample - 1, 0)))
        self._said = None
        self._last_t = None
        return out

    @property
    def sample(self) -> int:
        return max(self._sample - 1, 0)


class Analyzer:
    """Dispatches incoming messages to per-robot analyzers and their outputs to the sinks.

    Parameters
    ----------
    emit : callable(robot, stream, payload bytes, log_time ns, attachment) or None
        Where outputs go (zenoh publishers, an MCAP writer …); called for every output.
    record : callable(key, payload bytes, log_time ns) or None
        Called for every *input* message as well (``--record`` keeps inputs and outputs).
    sink : RerunSink or None
    robots : str or None
        A zenoh key-expression chunk selecting robot names (``robot-*``, ``r1``); others are ignored.
    idle : float or None
        Seconds of silence after which a robot's run is closed.
    """

    def __init__(
        self,
        *,
        encoder: str = "aff",
        base: int = 19,
        step: float = DEFAULT_STEP,
        models: dict | None = None,
        emit: Callable[[str, str, bytes, int, bytes | None], None] | None = None,
        record: Callable[[str, bytes, int], None] | None = None,
        sink=None,
        robots: str | None = None,
        idle: float | None = None,
        accept: Callable[[str], bool] | None = None,
    ):
        self.encoder, self.base, self.step, self.models = encoder, base, step, models
        self.emit, self.record, self.sink, self.idle = emit, record, sink, idle
        self._accept = accept
        self._robots_expr = None
        if robots:
            import zenoh

            self._robots_expr = zenoh.KeyExpr(f"pag/{robots}/x")
        self.robots: dict[str, RobotAnalyzer] = {}
        self.faults: dict[tuple[str, str], int] = {}
        self.outputs: dict[str, int] = {}
        self._seen: dict[str, float] = {}
        self._attachment = None
        self._routes: dict[str, tuple[str, str, bool]] = {}  # key -> robot, stream, wanted
        self._last_tick = -math.inf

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
        """Process one message; never raises. ``attachment`` (bytes or zenoh ZBytes, e.g. a send time) is passed on to
        ``emit`` with the outputs this message produces."""
        self._attachment = attachment
        now = time.monotonic() if now is None else now
        log_time = time.time_ns() if log_time is None else log_time
        route = self._routes.get(key)
        if route is None:
            try:
                robot, stream = msg.split_topic(key)
            except DecodeError as err:
                self.fault("?", "bad key", str(err))
                return
            route = (robot, stream, stream not in msg.OUTPUT_STREAMS and self.wants(robot))
            if len(self._routes) < _MAX_ROUTES:
                self._routes[key] = route
        robot, stream, wanted = route
        if not wanted:
            return
        try:
            self._handle(robot, stream, data, log_time, now)
        except Exception as err:  # a live analyzer never dies on a bad message
            self.fault(robot, "internal error", f"{type(err).__name__}: {err}")

    def _robot(self, robot: str) -> RobotAnalyzer:
        ra = self.robots.get(robot)
        if ra is None:
            ra = self.robots[robot] = RobotAnalyzer(robot, self.encoder, self.base, self.step, self.models)
            log.info("robot %s appeared", robot)
        return ra

    def _handle(self, robot: str, stream: str, data: bytes, log_time: int, now: float) -> None:
        if stream not in msg.INPUT_STREAMS:
            self.fault(robot, "unknown stream", stream)
            return
        if self.record is not None:
            self.record(msg.key(robot, stream), data, log_time)
        try:
            obj = msg.loads(data)
        except DecodeError as err:
            self.fault(robot, "garbage", str(err)[:60])
            return
        try:
            parsed = msg.PARSERS[stream](obj)
        except DecodeError as err:
            self.fault(robot, "bad fields", str(err))
            return
        ra = self._robot(robot)
        self._seen[robot] = now
        if stream == "pose":
            outs, skipped = ra.pose(parsed)
            if skipped:
                self.fault(robot, skipped)
                return
            if self.sink is not None:
                self.sink.log_pose(robot, ra.sample, parsed.t_ns, parsed.xyz)
            self._send(outs, log_time)
        elif stream == "poses":
            outs, faults, idx = ra.pose_batch(parsed)
            for kind, n in faults.items():
                if n:
                    self.fault(robot, kind, count=n)
            if self.sink is not None and idx.size:
                first = ra.sample - idx.size + 1
                for k, i in enumerate(idx.tolist()):
                    self.sink.log_pose(robot, first + k, int(parsed.t_ns[i]), parsed.xyz[i])
            self._send(outs, log_time)
        elif stream == "transition":
            if self.sink is not None:
                self.sink.log_transition(robot, ra.sample, parsed.t_ns, parsed.behavior)
        elif stream == "wrench":
            if self.sink is not None:
                self.sink.log_wrench(robot, ra.sample, parsed.t_ns, parsed.force, parsed.torque)
        elif stream == "outcome":
            self._send(ra.close_run(), log_time)

    def _send(self, outs: list[Output], log_time: int) -> None:
        for robot, stream, payload, sample in outs:
            data = msg.dumps(payload)
            self.outputs[stream] = self.outputs.get(stream, 0) + 1
            if self.emit is not None:
                self.emit(robot, stream, data, log_time, self._attachment)
            if self.sink is not None and stream != "log":
                if stream == "grammar":
                    self.sink.log_symbol(
                        robot,
                        sample,
                        msg.ns_from_stamp(payload["timestamp"]),
                        payload["index"],
                        payload["symbol"],
                        payload["base"],
                    )
                else:
                    self.sink.log_annotation(robot, sample, msg.parse_annotation(payload))

    # -- time ------------------------------------------------------------------------------
    def tick(self, now: float | None = None) -> None:
        """Close the runs of robots silent for longer than ``idle`` seconds."""
        if self.idle is None:
            return
        now = time.monotonic() if now is None else now
        if now - self._last_tick < min(self.idle / 4, 0.1):
            return
        self._last_tick = now
        for robot, seen in list(self._seen.items()):
            if now - seen > self.idle:
                del self._seen[robot]
                self._send(self.robots[robot].close_run(), time.time_ns())

    def close(self) -> None:
        """Close every open run (final annotations)."""
        for ra in self.robots.values():
            self._send(ra.close_run(), time.time_ns())

    def stats(self) -> dict[str, Any]:
        faults: dict[str, dict[str, int]] = {}
        for (robot, kind), n in sorted(self.faults.items()):
            faults.setdefault(robot, {})[kind] = n
        return {
            "robots": {
                r: {"runs": a.runs, "poses": a.poses, "symbols": a.symbols} for r, a in sorted(self.robots.items())
            },
            "outputs": dict(self.outputs),
            "faults": faults,
        }


def shard_of(robot: str, n: int) -> int:
    """Stable shard of a robot name (CRC-32, the same on every machine and Python run)."""
    import zlib

    return zlib.crc32(robot.encode()) % n


def shard_filter(spec: str) -> Callable[[str], bool]:
    """``"i/n"`` -> a predicate selecting the robots of shard ``i`` of ``n``."""
    try:
        i, n = (int(x) for x in spec.split("/"))
        if not 0 <= i < n:
            raise ValueError
    except ValueError:
        raise ValueError(f"--shard expects I/N with 0 <= I < N, not {spec!r}") from None
    return lambda robot: shard_of(robot, n) == i


def mcap_inputs(paths: Sequence[str | os.PathLike], rename: str | None = None, ros=None):
    """Input messages of recordings, merged in log-time order, with the fleet's robot names:
    yields ``(key, data, log_time)``. Several recordings play as several robots, as in replay."""
    from recorders.replay import fleet_plan

    plan = fleet_plan(paths, rename, ros)
    streams = []
    for i, (_, robot, items) in enumerate(plan):
        streams.append([(t, i, k, msg.key(robot, s), d) for k, (t, s, d) in enumerate(items)])
    for t, _, _, key, data in heapq.merge(*streams):
        yield key, data, t
