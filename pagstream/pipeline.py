"""The per-robot pipeline: records in, events out. Review, evaluation, the bench and the live
analyzer all drive this one object; they differ only in where records come from and where events go.

``RobotPipeline.push(record)`` takes one input record (``Pose``, ``PoseBatch``, ``Transition``,
``Wrench``, ``Outcome``) and returns ``Event``s: the poses it accepted, the grammar ``Symbol``s they
completed, the rolling classifier's ``Annotation`` after each, the transitions and wrenches passed
through, and a ``Fault`` for every pose it refused. ``flush()`` ends the run (the final annotation).
Every pose is checked once, here:

* non-finite coordinates are refused (``nonfinite``), and so are coordinates beyond
  ``MAX_COORDINATE`` (``out_of_range``: 100 km, where float64 still resolves 15 pm);
* a time not later than the last accepted one is refused (``duplicate`` / ``backwards``);
* a time more than ``max_gap_s`` after the last accepted pose *and* more than ``max_ahead_s`` ahead
  of the receive clock (when the caller gives one) is refused as ``future`` instead of being
  adopted; without a receive clock such a pose is held until the next one shows whether the robot's
  clock really moved on (then both are accepted) or not (then only the held pose is lost). One
  far-future stamp therefore costs one pose, not the rest of the run.

The batch function is, by definition, one push of every pose as a ``PoseBatch`` followed by
``flush``; any chunking gives the same events (a property test proves it).
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from .encoders import DEFAULT_MAX_COORDINATE, DEFAULT_MAX_SPEED, DEFAULT_STEP, Grammar, make_encoder
from .records import POSE_ROW, Annotation, Outcome, Pose, PoseBatch, Symbol, Transition, Wrench
from .run import Run

if TYPE_CHECKING:  # the classifier brings scikit-learn; a pipeline without one does not need it
    from .classifiers import RollingClassifier
    from .kind import KindTracker

__all__ = [
    "Fault",
    "Event",
    "RobotPipeline",
    "RunResult",
    "collect",
    "analyze_run",
    "FAULT_KINDS",
    "KEPT_FAULTS",
    "MAX_COORDINATE",
]

FAULT_KINDS = ("nonfinite", "out_of_range", "duplicate", "backwards", "future", "jump", "orientation")
KEPT_FAULTS = ("jump", "orientation")
"""The ``FAULT_KINDS`` that count poses kept (bridged, or without a usable orientation), not refused."""
MAX_COORDINATE = DEFAULT_MAX_COORDINATE
"""Workspace bound, metres (the encoder's): a coordinate beyond it is refused (``out_of_range``)."""


class Fault(NamedTuple):
    """Input the pipeline refused (``count`` poses of one ``kind``, see ``FAULT_KINDS``), or, counted
    when the run ends, poses it kept: for ``jump`` the samples it bridged as a change of reference, for
    ``orientation`` those with no usable orientation (the failure-kind features held the one before)."""

    kind: str
    count: int = 1
    detail: str = ""


class Event(NamedTuple):
    """Something the pipeline produced, at pose sample ``sample`` (0-based, per run).

    ``record`` is a ``Pose`` or ``PoseBatch`` (accepted poses; a batch's first pose is ``sample``),
    a ``Symbol``, an ``Annotation``, a ``Transition``, a ``Wrench`` or a ``Fault``."""

    sample: int
    record: Any


_event = tuple.__new__  # Event(...) without NamedTuple's Python-level __new__: _event(Event, (sample, record))


class RobotPipeline:
    """One robot's run: streaming encoder, optional rolling classifier, pose checks.

    Parameters
    ----------
    encoder : {"aff", "ff"}
    base : {7, 19, 91}
    step : float
        Unit step of arc length, metres.
    max_jump : float or None
        Hard cap (metres per sample) of the jump rule; None: the encoder's default.
    max_speed : float or None
        A sample moving faster than this (m/s) from the one before is a change of reference, not
        motion: bridged and counted (``jump``). None: distance rule only.
    classifier : RollingClassifier or None
        Annotates after every symbol when given.
    kind : KindTracker or None
        Adds the failure kind to the classifier's annotations from first contact on (it reads the
        accepted poses and the wrench; ``pagstream.kind``).
    max_gap_s, max_ahead_s : float
        Bounds of the far-future check (seconds after the last accepted pose; ahead of the receive clock).
    defer_annotations : bool
        With a classifier: ``push`` returns the symbols at once and keeps their annotations for
        ``annotations()`` (called first by ``push`` of a wrench and by ``flush``), so a
        live analyzer can send every robot's grammar before the classifier's work; each stream's
        records are the same as without.
    """

    def __init__(
        self,
        encoder: str = "aff",
        base: int = 19,
        step: float = DEFAULT_STEP,
        *,
        max_jump: float | None = None,
        max_speed: float | None = DEFAULT_MAX_SPEED,
        classifier: RollingClassifier | None = None,
        kind: KindTracker | None = None,
        max_gap_s: float = 60.0,
        max_ahead_s: float = 3600.0,
        defer_annotations: bool = False,
    ):
        self.encoder = encoder
        self.base = base
        self.step = step
        self.max_jump = max_jump
        self.max_speed = max_speed
        self.classifier = classifier
        self.kind = kind if classifier is not None else None
        self.max_gap_s = max_gap_s
        self.max_ahead_s = max_ahead_s
        self._enc = make_encoder(encoder, base, step, max_jump, max_speed=max_speed)
        self._name = self._enc.name
        self._gap = int(max_gap_s * 1e9)
        self._ahead = int(max_ahead_s * 1e9)
        self.symbols = 0  # grammar index, across runs
        self.runs = 0
        self.poses = 0
        self.jumps = 0  # samples bridged as a change of reference, over finished runs
        self.orientations_held = 0  # poses kept without a usable orientation (the kind's), finished runs
        self._open = False
        self._sample = 0  # accepted poses in this run
        self._last_t: int | None = None
        self._held: Pose | None = None
        self.defer = defer_annotations and classifier is not None
        self._deferred: list = []  # grammars whose annotations are still to make (``defer``)
        self._one = (np.empty(1, np.int64), np.empty((1, 3)))  # one pose's time and position (``push_one``)
        row = bytearray(POSE_ROW.size)  # one pose packed as the kind queues it, and views of its columns
        block = np.frombuffer(row, np.float64).reshape(1, 8)
        self._row = (row, block.view(np.int64)[:, 0], block[:, 1:4])
        self._wait = getattr(classifier, "pause_wait_ns", None)  # ns: poses the classifier's pause rule watches
        self._sym_t: int | None = None  # the run's latest symbol time (ns), for the pause rule
        self._ann: Annotation | None = None  # the latest annotation, for the pause rule's
        self.watched: list[int] = []  # samples queued for the pause rule (``defer``), for the caller to note
        self._unannotated = False  # symbols wait in ``_deferred`` (``defer``): the classifier has not seen them

    @property
    def run_open(self) -> bool:
        return self._open

    @property
    def sample(self) -> int:
        """Index of the latest accepted pose of the run (0 before any)."""
        return max(self._sample - 1, 0)

    @property
    def last_time(self) -> int | None:
        """Time of the latest accepted pose (ns), None before any."""
        return self._last_t

    # -- input ----------------------------------------------------------------------------
    def push(self, record, received_ns: int | None = None) -> list[Event]:
        """Events for one input record; ``received_ns`` is the receive clock (ns), when known."""
        kind = type(record)
        if kind is Pose:
            return self.push_one(record, received_ns)
        if kind is PoseBatch:
            return self._batch(record, received_ns)
        if kind is Transition or kind is Wrench:
            if kind is Wrench and self.kind is not None:  # kind hook
                out = self.annotations()  # the kind reads the wrench after the symbols before it
                self.kind.push_wrench([record.t_ns], [record.force + record.torque])
                return [*out, Event(self.sample, record)]
            return [Event(self.sample, record)]
        if kind is Outcome:
            return self.flush()
        raise TypeError(f"RobotPipeline.push takes input records, not {kind.__name__}")

    def push_poses(self, poses: Sequence[Pose], received_ns: int | None = None) -> list[Event]:
        """The events of ``push``ing each pose in turn (the same records, in the same order), with
        one encoder call when all of them are plainly acceptable (finite, in range, in order, no
        long gap, not ahead of ``received_ns``): what a drained queue of single poses costs. One
        pose skips the arrays (the encoder's and the kind's one-sample paths)."""
        if len(poses) == 1:
            return self.push_one(poses[0], received_ns)
        last = self._plain(poses, received_ns) if self._held is None else None
        if last is not None:
            return self._accept_all(poses, last)
        return [e for p in poses for e in self._pose(p, received_ns)]

    def push_one(self, pose: Pose, received_ns: int | None = None) -> list[Event]:
        """``push`` of one pose (``received_ns``: the receive clock, ns): the plainly acceptable case
        (``push_poses``' test, an int time) in one call, through the encoder's and the kind's one-sample paths,
        as a paced stream of single poses needs; anything else takes the checks of ``_pose``."""
        t = pose.t_ns
        x, y, z = xyz = pose.xyz
        last, m = self._last_t, MAX_COORDINATE
        if not (self._held is None and type(t) is int and -m <= x <= m and -m <= y <= m and -m <= z <= m):
            return self._pose(pose, received_ns)
        if not (
            0 < t - last <= self._gap if last is not None else received_ns is None or t - received_ns <= self._ahead
        ):
            return self._pose(pose, received_ns)
        self._last_t = t
        self._open_run()
        sample = self._sample
        self._sample = sample + 1
        self.poses += 1
        row, t1, x1 = self._row
        try:  # one packed row: the kind queues it as it is, the encoder reads its time and position columns
            POSE_ROW.pack_into(row, 0, t, x, y, z, *pose.quat)
        except (struct.error, TypeError):  # not plain numbers: the kind's conversion (or refusal) of them
            if self.kind is not None:  # kind hook
                self.kind.push_one(t, xyz, pose.quat)
            t1, x1 = self._one
            t1[0] = t
            x1[0] = xyz
        else:
            if self.kind is not None:  # kind hook
                self.kind.push_rows(row)
        g = self._enc.push(t1, x1)
        if not g.symbol.size:
            if self.kind is not None and not self._deferred:
                self.kind.settle()
            if self._wait is None:
                return [_event(Event, (sample, pose))]
            return [_event(Event, (sample, pose)), *self._pause(t, xyz, sample)]
        if self._wait is not None:
            self._sym_t = t
        pos = x1[g.sample - sample] if self.classifier is not None else None  # a copy
        return [_event(Event, (sample, pose)), *self._symbols(g, pos)]

    def _plain(self, poses: Sequence[Pose], received_ns: int | None) -> int | None:
        """The latest time (ns) of ``poses`` when every one is plainly acceptable, else None."""
        prev, gap, m = self._last_t, self._gap, MAX_COORDINATE
        for p in poses:
            t = p.t_ns
            x, y, z = p.xyz
            if not (-m <= x <= m and -m <= y <= m and -m <= z <= m):  # NaN fails the range test too
                return None
            if prev is not None and not 0 < t - prev <= gap:
                return None
            prev = t
        if prev is None:  # no poses
            return None
        ahead = received_ns is not None and self._last_t is None and poses[0].t_ns - received_ns > self._ahead
        return None if ahead else prev

    def _accept_all(self, poses: Sequence[Pose], last: int) -> list[Event]:
        """Poses ``push_poses`` found plainly acceptable (``last``: the latest time, ns): their events."""
        n = len(poses)
        self._last_t = last
        self._open_run()
        first = self._sample
        self._sample += n
        self.poses += n
        out = [_event(Event, (first + k, p)) for k, p in enumerate(poses)]
        try:  # one packed row per pose, as the kind queues them: the encoder reads column views
            rows = bytearray().join([POSE_ROW.pack(p.t_ns, *p.xyz, *p.quat) for p in poses])
        except (struct.error, TypeError):  # not plain numbers: numpy converts (or refuses) them
            t = np.array([p.t_ns for p in poses], np.int64)
            quat = [p.quat for p in poses] if self.kind is not None else None
            return out + self._encode(t, np.array([p.xyz for p in poses], np.float64), quat, False)
        block = np.frombuffer(rows, np.float64).reshape(n, 8)
        return out + self._encode(block.view(np.int64)[:, 0], block[:, 1:4], rows, False)

    def _refusal(self, t: int, received_ns: int | None) -> str | None:
        """Why a finite pose at ``t`` is refused, or "hold"/None (accepted)."""
        last = self._last_t
        if last is not None and t <= last:
            return "duplicate" if t == last else "backwards"
        if received_ns is not None and t - received_ns > self._ahead and (last is None or t - last > self._gap):
            return "future"
        if last is not None and t - last > self._gap and received_ns is None:
            return "hold"
        return None

    def _pose(self, p: Pose, received_ns: int | None) -> list[Event]:
        x, y, z = p.xyz
        if not (x - x == 0 and y - y == 0 and z - z == 0):
            return [Event(self.sample, Fault("nonfinite"))]
        if not (
            -MAX_COORDINATE <= x <= MAX_COORDINATE
            and -MAX_COORDINATE <= y <= MAX_COORDINATE
            and -MAX_COORDINATE <= z <= MAX_COORDINATE
        ):
            return [Event(self.sample, Fault("out_of_range"))]
        out: list[Event] = []
        if self._held is not None:
            held, self._held = self._held, None
            if p.t_ns > held.t_ns:
                out += self._accept(held)
            else:
                out.append(Event(self.sample, Fault("future", 1, f"t={held.t_ns} ns")))
        why = self._refusal(p.t_ns, received_ns)
        if why is None:
            out += self._accept(p)
        elif why == "hold":
            self._held = p
        else:
            out.append(Event(self.sample, Fault(why)))
        return out

    def _accept(self, p: Pose) -> list[Event]:
        self._last_t = p.t_ns
        self._open_run()
        self._sample += 1
        self.poses += 1
        out = [Event(self._sample - 1, p)]
        out += self._encode(p.t_ns, p.xyz, p.quat, True)
        return out

    def _batch(self, b: PoseBatch, received_ns: int | None) -> list[Event]:
        t = b.t_ns
        n = t.shape[0]
        if not n:
            return []
        last = self._last_t
        fast = (
            self._held is None
            and bool((np.abs(b.xyz) <= MAX_COORDINATE).all())
            and (last is None or int(t[0]) > last)
            and (last is None or int(t[0]) - last <= self._gap)
            and (n == 1 or bool((np.diff(t) > 0).all()) and int(np.diff(t).max()) <= self._gap)
            and (received_ns is None or int(t[-1]) - received_ns <= self._ahead)
        )
        if not fast:  # anything unusual: pose by pose, the same checks as single poses
            out: list[Event] = []
            for pose in b.poses():
                out += self._pose(pose, received_ns)
            return out
        self._last_t = int(t[-1])
        self._open_run()
        first = self._sample
        self._sample += n
        self.poses += n
        out = [Event(first, b)]
        out += self._encode(t, b.xyz, b.quat, False)
        return out

    def _open_run(self) -> None:
        if not self._open:
            self._open, self._sample = True, 0
            self.runs += 1

    def _encode(self, t, xyz, quat, one: bool) -> list[Event]:
        """Accepted poses (``one``: a time ns, a position m and an orientation; else arrays of them,
        or ``quat`` the kind's packed rows of them) into the encoder (and the kind tracker): every
        accepted pose passes here, whichever way it came in; the events of the symbols they complete."""
        kind = self.kind
        if kind is not None:  # kind hook
            if one:
                kind.push_one(t, xyz, quat)
            elif type(quat) is bytearray:
                kind.push_rows(quat)
            else:
                kind.push(t, xyz, quat)
        g = self._enc.push(t, xyz)
        if kind is not None and not g.symbol.size and not self._deferred:
            kind.settle()
        wait = self._wait
        if wait is not None and one:  # one pose (the live path): one comparison when not paused
            if not g.symbol.size:
                return self._pause(t, xyz, self._sample - 1)
            self._sym_t = t
        elif wait is not None and (g.symbol.size or self._sym_t is not None):
            return self._watched(t, xyz, g, wait)
        if not g.symbol.size:
            return []
        if self.classifier is None:
            return self._symbols(g, None)
        first = self._sample - (1 if one else len(t))  # the run's index of xyz's first pose
        pos = np.asarray(xyz, np.float64).reshape(-1, 3)[g.sample - first]  # where each symbol completed (a copy)
        return self._symbols(g, pos)

    def _pause(self, t: int, xyz, sample: int) -> list[Event]:
        """One pose that completed no symbol: the pause rule's event there, if it is in a pause."""
        if self._unannotated:  # the classifier has not seen the deferred symbols yet: the shortest pause
            paused = self._sym_t is not None and t - self._sym_t >= self._wait
        else:
            paused = t >= self.classifier.watch_from
        return self._watch(t, tuple(xyz), sample) if paused else []

    def _watched(self, t, xyz, g, wait: int) -> list[Event]:
        """``_encode``'s events when the classifier watches pauses (``RollingClassifier.at_pose``): the
        symbols' events with, at each pose at least ``wait`` ns after the last symbol that completed
        none, the behavior the pause rule publishes there (the latest annotation, that behavior)."""
        ts = np.atleast_1d(np.asarray(t, np.int64))
        n, first = ts.size, self._sample - ts.size
        at = g.sample - first
        k = np.searchsorted(at, np.arange(n), side="right") - 1
        before = -1 if self._sym_t is None else self._sym_t
        last = np.where(k >= 0, g.time[np.maximum(k, 0)], before) if at.size else np.full(n, before)
        done = np.zeros(n, bool)
        done[at] = True
        cand = np.flatnonzero(~done & (last >= 0) & (ts - last >= wait))
        pos = np.asarray(xyz, np.float64).reshape(-1, 3)
        out, j = [], 0
        for p in cand.tolist():
            m = int(np.searchsorted(at, p, side="right"))
            if m > j:
                out += self._symbols(Grammar(g.symbol[j:m], g.sample[j:m], g.time[j:m]), pos[at[j:m]])
                j = m
            out += self._watch(int(ts[p]), tuple(pos[p].tolist()), first + p)
        if j < at.size:
            out += self._symbols(Grammar(g.symbol[j:], g.sample[j:], g.time[j:]), pos[at[j:]])
        if g.symbol.size:
            self._sym_t = int(g.time[-1])
        return out

    def _watch(self, t: int, xyz: tuple, sample: int) -> list[Event]:
        """A pose for the pause rule: now, or after the deferred symbols' annotations (``defer``)."""
        if self.defer:
            self._deferred.append((None, (t, xyz, sample)))
            self.watched.append(sample)
            return []
        return self._at_pose(t, xyz, sample)

    def _at_pose(self, t: int, xyz: tuple, sample: int) -> list[Event]:
        behavior = self.classifier.at_pose(t, xyz)
        if behavior is None or self._ann is None or behavior == self._ann.behavior:
            return []
        self._ann = replace(self._ann, t_ns=t, behavior=behavior)
        return [Event(sample, self._ann)]

    def _symbols(self, g, pos) -> list[Event]:
        """Symbol (and annotation) events; ``pos`` (n, 3): the positions of the samples that
        completed the symbols (for the classifier). The encoder sees exactly the accepted poses of
        the run, so its sample index is the run's."""
        out: list[Event] = []
        samples = g.sample.tolist()
        if self.defer:  # the encoder's arrays are views of a block it reuses: copies
            self._deferred.append((Grammar(g.symbol.copy(), g.sample.copy(), g.time.copy()), pos))
            self._unannotated = True
        anns = self._annotate(g, pos, samples) if self.classifier is not None and not self.defer else None
        if anns:
            self._ann = anns[-1]
        for k, (s, t, sample) in enumerate(zip(g.symbol.tolist(), g.time.tolist(), samples, strict=True)):
            out.append(_event(Event, (sample, Symbol(t, self.symbols, s, self._name, self.base))))
            self.symbols += 1
            if anns is not None:
                out.append(_event(Event, (sample, anns[k])))
        return out

    def _annotate(self, g, pos, samples: list[int]) -> list:
        anns = self.classifier.push(g.symbol, g.time, pos)
        if self.kind is not None and anns:  # kind hook
            anns = self.kind.annotate(anns, samples, g.symbol.tolist())
        return anns

    def annotations(self) -> list[Event]:
        """The annotation events of the symbols ``push`` returned without them (``defer``), in order."""
        out: list[Event] = []
        deferred, self._deferred = self._deferred, []
        self.watched.clear()
        self._unannotated = False
        if len(deferred) > 1 and self._wait is None:  # grammars only (no pause rule): one classifier call
            deferred = [_joined(deferred)]
        for g, pos in deferred:
            if g is None:  # a pose the pause rule watches (``_watched``)
                out += self._at_pose(*pos)
                continue
            samples = g.sample.tolist()
            anns = self._annotate(g, pos, samples)
            out += [_event(Event, (s, a)) for s, a in zip(samples, anns, strict=True)]
            self._ann = anns[-1] if anns else self._ann
        return out

    @property
    def deferred(self) -> int:
        """Symbols whose annotations ``annotations()`` has still to make."""
        return sum(g.symbol.size for g, _ in self._deferred if g is not None)

    # -- end of a run -----------------------------------------------------------------------
    def flush(self) -> list[Event]:
        """End the current run: a held pose is accepted, then the final annotation (whole-run
        outcome, ``final=True``) at the last pose; the state is reset for the next run."""
        out: list[Event] = []
        if self._held is not None:
            held, self._held = self._held, None
            out += self._accept(held)
        out += self.annotations()
        if not self._open:
            return out
        self._open = False
        self._enc.flush()
        jumps = self._enc.run_stats.get("jumps", 0)
        self.jumps += jumps
        if jumps:
            out.append(Event(self.sample, Fault("jump", jumps, "bridged: a change of reference, not motion")))
        if self.classifier is not None and self._last_t is not None:
            finals = self.classifier.flush(self._last_t)
            if self.kind is not None:  # kind hook
                final = self.kind.flush(finals[0] if finals else None)
                finals = [final] if final is not None else []
                held = self.kind.orientations_held
                self.orientations_held += held
                if held:
                    why = "no usable orientation (all zero or not finite): the kind features held the one before"
                    out.append(Event(self.sample, Fault("orientation", held, why)))
            out += [Event(self.sample, a) for a in finals]
        self._last_t, self._sym_t, self._ann = None, None, None
        return out

    def stats(self) -> dict[str, int]:
        return {
            "runs": self.runs,
            "poses": self.poses,
            "symbols": self.symbols,
            "jumps": self.jumps,
            "orientations_held": self.orientations_held,
        }


@dataclass
class RunResult:
    """A run's events as columns: what review, evaluation and the bench read."""

    sample: np.ndarray  # (n,) accepted pose samples
    t_ns: np.ndarray  # (n,) their times
    xyz: np.ndarray  # (n, 3) metres
    grammar: Grammar  # symbols, the sample that completed each, its time
    annotations: list[Annotation] = field(default_factory=list)  # one per symbol (with a classifier)
    annotation_sample: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    final: Annotation | None = None
    faults: dict[str, int] = field(default_factory=dict)


def _joined(deferred: list) -> tuple[Grammar, np.ndarray]:
    """Deferred ``(grammar, positions)`` chunks as one: the classifier and the kind tracker give the
    same annotations for any chunking of a run's symbols, and one call costs less than several."""
    cat = np.concatenate
    return Grammar(*(cat([g[k] for g, _ in deferred]) for k in range(3))), cat([pos for _, pos in deferred])


def collect(events: list[Event]) -> RunResult:
    """Columns from the events of one run (as ``push`` and ``flush`` returned them, in order)."""
    samples, times, xyz = [], [], []
    sym, sym_sample, sym_t, anns, ann_sample = [], [], [], [], []
    final, faults = None, {}
    for sample, r in events:
        kind = type(r)
        if kind is PoseBatch:
            samples.append(np.arange(sample, sample + len(r)))
            times.append(r.t_ns)
            xyz.append(r.xyz)
        elif kind is Pose:
            samples.append(np.array([sample]))
            times.append(np.array([r.t_ns]))
            xyz.append(np.array([r.xyz], dtype=float))
        elif kind is Symbol:
            sym.append(r.symbol)
            sym_sample.append(sample)
            sym_t.append(r.t_ns)
        elif kind is Annotation:
            if r.final:
                final = r
            else:
                anns.append(r)
                ann_sample.append(sample)
        elif kind is Fault:
            faults[r.kind] = faults.get(r.kind, 0) + r.count
    cat = np.concatenate
    return RunResult(
        sample=cat(samples).astype(np.int64) if samples else np.zeros(0, np.int64),
        t_ns=cat(times).astype(np.int64) if times else np.zeros(0, np.int64),
        xyz=cat(xyz).reshape(-1, 3) if xyz else np.zeros((0, 3)),
        grammar=Grammar(np.array(sym, np.int64), np.array(sym_sample, np.int64), np.array(sym_t, np.int64)),
        annotations=anns,
        annotation_sample=np.array(ann_sample, np.int64),
        final=final,
        faults=faults,
    )


def analyze_run(run: Run, pipeline: RobotPipeline) -> RunResult:
    """A recorded run through a pipeline (its poses as one batch, then the end of the run)."""
    if not run.t.size:
        return collect(pipeline.flush())
    return collect(pipeline.push(PoseBatch(run.t, run.xyz, run.quat, run.frame_id)) + pipeline.flush())
