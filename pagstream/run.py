"""A recorded run as arrays, its mapping to and from stream records, and the behavior segments of its grammar.

Times are integer nanoseconds; positions metres; quaternions (x, y, z, w); force N; torque N m.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .encoders import DEFAULT_MAX_SPEED, DEFAULT_STEP, Grammar, encode
from .errors import InputError
from .records import Outcome, Pose, PoseBatch, Transition, Wrench

__all__ = [
    "Run",
    "quaternion_from_rpy",
    "behavior_at",
    "segment_grammar",
    "run_records",
    "runs_from_records",
    "nonfinite_samples",
]


@dataclass
class Run:
    """One robot's run: poses, optional wrench, behavior transitions and ground truth."""

    robot: str
    run_id: str
    t: np.ndarray  # (n,) int64 ns
    xyz: np.ndarray  # (n, 3) metres
    quat: np.ndarray | None = None  # (n, 4) x, y, z, w
    frame_id: str = "world"
    transitions: list[tuple[int, str]] = field(default_factory=list)  # (start ns, behavior)
    wrench_t: np.ndarray | None = None  # (m,) int64 ns
    wrench: np.ndarray | None = None  # (m, 6) Fx Fy Fz Mx My Mz
    outcome: str | None = None
    kind: str | None = None
    source: str = ""
    metadata: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.t = np.asarray(self.t, dtype=np.int64)
        self.xyz = np.asarray(self.xyz, dtype=float).reshape(-1, 3)
        if self.t.shape[0] != self.xyz.shape[0]:
            raise InputError(f"run {self.run_id}: {self.t.shape[0]} times but {self.xyz.shape[0]} positions")
        if self.quat is None:
            self.quat = np.tile([0.0, 0.0, 0.0, 1.0], (self.t.shape[0], 1))
        self.transitions = sorted((int(t), str(b)) for t, b in self.transitions)

    @property
    def duration_s(self) -> float:
        return float(self.t[-1] - self.t[0]) / 1e9 if self.t.size else 0.0

    def encode(
        self,
        encoder: str = "aff",
        base: int = 19,
        step: float = DEFAULT_STEP,
        max_jump: float | None = None,
        max_speed: float | None = DEFAULT_MAX_SPEED,
        stats: dict[str, int] | None = None,
    ) -> Grammar:
        """The grammar of the whole run, with symbol times in ns (``max_speed``: the jump threshold
        in m/s, applied with the time between samples; ``stats``: see ``encode``)."""
        return encode(self.xyz, encoder, base, step, t=self.t, max_jump=max_jump, max_speed=max_speed, stats=stats)


def quaternion_from_rpy(roll, pitch, yaw) -> np.ndarray:
    """Unit quaternions (x, y, z, w) from roll/pitch/yaw in radians (R = Rz(yaw) Ry(pitch) Rx(roll))."""
    r, p, y = (np.asarray(a, dtype=float) / 2 for a in (roll, pitch, yaw))
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.stack(
        [
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
            cr * cp * cy + sr * sp * sy,
        ],
        axis=-1,
    )


def behavior_at(times, transitions: list[tuple[int, str]], before: str = "") -> np.ndarray:
    """The behavior active at each time: the last transition at or before it (``before`` if none)."""
    times = np.asarray(times, dtype=np.int64)
    names = np.array([before] + [b for _, b in transitions], dtype=object)
    starts = np.array([t for t, _ in transitions], dtype=np.int64)
    return names[np.searchsorted(starts, times, side="right")]


def segment_grammar(grammar: Grammar, transitions: list[tuple[int, str]]) -> list[tuple[str, int, np.ndarray]]:
    """Split a grammar into behavior segments: ``(behavior, start ns, symbols)`` per transition.

    A symbol belongs to the behavior active at the time of the sample that completed it. Every
    transition yields a segment, possibly empty (a behavior that lasted one sample). Symbols
    before the first transition, if any, form a segment named ``""``.
    """
    starts = np.array([t for t, _ in transitions], dtype=np.int64)
    seg = np.searchsorted(starts, np.asarray(grammar.time, dtype=np.int64), side="right")
    out: list[tuple[str, int, np.ndarray]] = []
    if (seg == 0).any():
        out.append(("", int(grammar.time[0]), grammar.symbol[seg == 0]))
    for i, (t0, b) in enumerate(transitions):
        out.append((b, t0, grammar.symbol[seg == i + 1]))
    return out


def _finite_rows(run: Run) -> tuple[np.ndarray, np.ndarray | None]:
    """Which poses (their position) and which wrench samples hold only finite values."""
    return np.isfinite(run.xyz).all(1), None if run.wrench is None else np.isfinite(run.wrench).all(1)


def nonfinite_samples(run: Run) -> tuple[int, int]:
    """``(poses, wrench samples)`` of a run with a value that is not finite (a NaN position from a
    sensor or a bag): ``run_records`` leaves them out, since JSON has no NaN (the encoder refuses such
    poses too)."""
    poses, wrench = _finite_rows(run)
    return int(np.count_nonzero(~poses)), 0 if wrench is None else int(np.count_nonzero(~wrench))


def run_records(run: Run) -> list[tuple[int, int, Any]]:
    """``(time ns, order, record)`` for every message of a run, sorted by time: transitions first
    at equal times, then poses, wrenches, and the outcome at the last pose. Samples with a value
    that is not finite are left out (``nonfinite_samples``); a pose whose orientation is not finite
    keeps its position, its orientation written as all zero (none: the analyzer counts it)."""
    items: list[tuple[int, int, Any]] = [(t0, 0, Transition(t0, b)) for t0, b in run.transitions]
    quat = run.quat if run.quat is not None else np.tile([0.0, 0.0, 0.0, 1.0], (run.t.size, 1))
    quat = np.where(np.isfinite(quat).all(1, keepdims=True), quat, 0.0)
    ok, ok_w = _finite_rows(run)
    for t, p, q, good in zip(run.t.tolist(), run.xyz.tolist(), quat.tolist(), ok.tolist(), strict=True):
        if good:
            items.append((t, 1, Pose(t, tuple(p), tuple(q), run.frame_id)))
    if run.wrench is not None and run.wrench_t is not None:
        for t, w, good in zip(run.wrench_t.tolist(), run.wrench.tolist(), ok_w.tolist(), strict=True):
            if good:
                items.append((t, 2, Wrench(t, tuple(w[:3]), tuple(w[3:]))))
    if run.outcome:
        end = int(run.t[-1]) if run.t.size else 0
        items.append((end, 3, Outcome(end, run.outcome, run.kind)))
    items.sort(key=lambda it: (it[0], it[1]))
    return items


def runs_from_records(
    records: Iterable[tuple[str, Any]], metadata: dict[str, dict[str, str]] | None = None, name: str = "run"
) -> list[Run]:
    """One Run per robot with poses, in name order, from ``(robot, record)`` pairs in time order.

    ``metadata`` maps robot names to their ``pag.run`` values (key ``""``: the recording's only
    run); run ids default to ``<name>:<robot>``."""
    metadata = metadata or {}
    poses: dict[str, list[Pose]] = {}
    trans: dict[str, list[tuple[int, str]]] = {}
    wrench: dict[str, list[Wrench]] = {}
    outcome: dict[str, Outcome] = {}
    for robot, rec in records:
        kind = type(rec)
        if kind is Pose:
            poses.setdefault(robot, []).append(rec)
        elif kind is PoseBatch:
            poses.setdefault(robot, []).extend(rec.poses())
        elif kind is Transition:
            trans.setdefault(robot, []).append((rec.t_ns, rec.behavior))
        elif kind is Wrench:
            wrench.setdefault(robot, []).append(rec)
        elif kind is Outcome:
            outcome[robot] = rec
    runs = []
    for robot in sorted(poses):
        ps, ws, oc = poses[robot], wrench.get(robot), outcome.get(robot)
        meta = metadata.get(robot) or (metadata.get("") if len(poses) == 1 else None) or {}
        runs.append(
            Run(
                robot=robot,
                run_id=meta.get("run", f"{name}:{robot}"),
                t=np.array([p.t_ns for p in ps], dtype=np.int64),
                xyz=np.array([p.xyz for p in ps], dtype=float),
                quat=np.array([p.quat for p in ps], dtype=float),
                frame_id=ps[0].frame_id,
                transitions=trans.get(robot, []),
                wrench_t=None if not ws else np.array([w.t_ns for w in ws], dtype=np.int64),
                wrench=None if not ws else np.array([w.force + w.torque for w in ws], dtype=float),
                outcome=oc.outcome if oc else meta.get("outcome") or None,
                kind=(oc.kind if oc and oc.kind else meta.get("kind")) or None,
                source=meta.get("source", ""),
                metadata=meta,
            )
        )
    return runs
