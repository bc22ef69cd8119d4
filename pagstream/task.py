"""A robot task as data: its behaviors, how they follow each other, its motion scale and sample rate.

Everything here is learned from the training recordings and stored in the model file, so pagstream
assumes nothing about a robot or a task: any behavior names (as they appear in the transitions),
any number of them, repeats and cycles; the unit step and the jump threshold follow the data's
scale and rate. ``Task.mismatches`` says when recordings do not fit what a model was trained on.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from .encoders import DEFAULT_MAX_COORDINATE, DEFAULT_MAX_SPEED, SPEED_RANGE, STEP_RANGE, default_max_jump
from .errors import ModelError
from .run import Run, behavior_at

__all__ = [
    "Task",
    "check_fields",
    "no_symbols_reason",
    "choose_step",
    "choose_max_speed",
    "nice_step",
    "TARGET_SYMBOLS_PER_SEGMENT",
    "FEW_RUNS_TARGET_SYMBOLS",
    "target_symbols",
    "FIT_FACTOR",
]

FIT_FACTOR = 5.0
"""How far (a factor either way) recordings' median sample interval, and their median run path
beyond the training runs' 5th-95th percentile range, may lie before a model says it does not fit.

Calibrated on the tasks at hand (tests/tasks.py, BIRL iiwa and Baxter, HIRO; a Task from half the
runs, the worst of the other half's runs): runs of the right task stay within 1.0x in rate and
2.1x in path (Baxter; HIRO 1.4x, iiwa 1.5x), so 5x leaves room for runs that repeat a cycle more
often than the training runs did. A model of another scale is far out: the HIRO model (mm, 200 Hz)
on the metre-scale tasks 8-26x in path, on the 10 Hz gantry 20x in rate; a 10 Hz model on 100-200
Hz robots 5-20x. Tasks of the same scale and rate (most 100 Hz arms) are told apart by their
behavior names, not by these factors."""

TARGET_SYMBOLS_PER_SEGMENT = 30
"""The unit step chosen from data gives about this many symbols to the median behavior segment
(HIRO: median segment path 30 mm, so 1 mm)."""

FEW_RUNS = 24
"""Below this many training runs the models are short of data: the step is finer, the tracker may
take 8 copies per run (``training.RunAugmenter``) and the vertical share of the motion
(``BehaviorTracker``); HIRO's ~139 runs per fold lost real-failure frames to each of the three."""
FEW_RUNS_TARGET_SYMBOLS = 80
"""On fewer than ``FEW_RUNS`` runs the step gives the median segment about this many symbols: the
window classifier names a new behavior a few symbols late, and a finer step makes those symbols
shorter (6 welding runs: 2 -> 1 mm, online 88.2% -> 89.97%; every other task measured the same or
higher). Not on more runs: on HIRO's ~139 per fold, 0.5 mm lowered the real failures' frames from
87.1% to 80.2% and flagged 88.5% of the failures instead of 99.3% (docs/any-task.md)."""


def target_symbols(n_runs: int) -> int:
    """Symbols in the median behavior segment that the chosen step aims at for ``n_runs`` runs."""
    return FEW_RUNS_TARGET_SYMBOLS if n_runs < FEW_RUNS else TARGET_SYMBOLS_PER_SEGMENT


def nice_step(x: float) -> float:
    """``x`` rounded (in log scale) to the nearest 1, 2 or 5 times a power of ten (metres): steps
    people can read."""
    if not (x > 0 and math.isfinite(x)):
        raise ModelError(f"cannot choose a unit step from a path of {x!r} m")
    e = math.floor(math.log10(x))
    cands = [m * 10.0 ** (e + k) for k in (0, 1) for m in (1, 2, 5)]
    return float(min(cands, key=lambda c: abs(math.log(c / x))))


def _clean(run: Run) -> tuple[np.ndarray, np.ndarray]:
    """A run's samples as the encoder would accept them (finite, within ``DEFAULT_MAX_COORDINATE``,
    times increasing), positions through a 3-sample running median per coordinate: an isolated
    glitch sample (a logger's x = 50 m on one pose) is gone, so it cannot make the speeds, steps
    and paths that choose the task's scale; a smooth motion is unchanged (the median of 3 samples
    of a monotone coordinate is the middle one). ``(t`` int ns, ``xyz`` m``)``."""
    xyz = np.asarray(run.xyz, dtype=np.float64)
    ok = (np.abs(xyz) <= DEFAULT_MAX_COORDINATE).all(axis=1)  # False for NaN and inf too
    t, xyz = run.t[ok], xyz[ok]
    keep = np.concatenate([[True], np.diff(t) > 0]) if t.size else np.zeros(0, bool)
    t, xyz = t[keep], xyz[keep]
    if t.size >= 3:
        win = np.lib.stride_tricks.sliding_window_view(np.pad(xyz, ((1, 1), (0, 0)), mode="edge"), 3, axis=0)
        xyz = np.median(win, axis=-1)
    return t, xyz


def _steps(run: Run) -> tuple[np.ndarray, np.ndarray]:
    """Per-sample displacement (m) and time step (s) of a run's samples (``_clean``)."""
    t, xyz = _clean(run)
    if t.size < 2:
        return np.zeros(0), np.zeros(0)
    return np.linalg.norm(np.diff(xyz, axis=0), axis=1), np.diff(t) / 1e9


def choose_max_speed(runs: Sequence[Run]) -> float:
    """A jump threshold (m/s) well above the fastest motion in the runs: ten times the 99.9th
    percentile of per-sample speeds (a logger's one-sample jumps lie beyond it), never below
    ``DEFAULT_MAX_SPEED``."""
    speeds = [d / dt for r in runs for d, dt in [_steps(r)] if d.size]
    if not speeds:
        return DEFAULT_MAX_SPEED
    v = float(np.quantile(np.concatenate(speeds), 0.999))
    return max(DEFAULT_MAX_SPEED, 10.0 * v)


PATH_INTERVAL_S = 0.05
"""Segment paths for the step are measured between samples at least this far apart (seconds), so
sensor noise, which adds path in proportion to the sample rate, does not choose the step (the same
motion at 30 and 700 Hz chose 2 and 20 mm when every sample counted)."""


def _coarse_steps(t: np.ndarray, xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(displacement m, interval s, first sample index) between samples ``PATH_INTERVAL_S`` apart
    (every sample when they are sparser); ``t`` int ns, increasing."""
    since = t.astype(np.uint64) - np.uint64(t[0])  # exact (mod 2**64) for any int64 span; no overflow
    bucket = since // np.uint64(int(PATH_INTERVAL_S * 1e9))
    idx = np.unique(np.r_[np.flatnonzero(np.r_[True, bucket[1:] > bucket[:-1]]), t.size - 1])
    return np.linalg.norm(np.diff(xyz[idx], axis=0), axis=1), np.diff(t[idx]) / 1e9, idx[:-1]


def _segment_paths(runs: Sequence[Run], max_speed: float) -> list[float]:
    """Path length (m) of every behavior segment (every run, when runs have no transitions),
    measured between samples ``PATH_INTERVAL_S`` apart, jumps beyond ``max_speed`` left out."""
    out = []
    for r in runs:
        t, xyz = _clean(r)
        if t.size < 2:
            continue
        d, dt, first = _coarse_steps(t, xyz)
        d = np.where(d > max_speed * dt, 0.0, d)
        if not r.transitions:
            out.append(float(d.sum()))
            continue
        labels = behavior_at(t[first], r.transitions)
        starts = np.flatnonzero(np.concatenate([[True], labels[1:] != labels[:-1]]))
        for a, b in zip(starts, [*starts[1:], labels.size], strict=True):
            if labels[a]:
                out.append(float(d[a:b].sum()))
    return [p for p in out if p > 0]


def choose_step(runs: Sequence[Run], max_speed: float | None = None) -> float:
    """A unit step (m) giving the median behavior segment about ``target_symbols(len(runs))``
    symbols, rounded to 1/2/5 x 10^k."""
    paths = _segment_paths(runs, max_speed or choose_max_speed(runs))
    if not paths:
        raise ModelError("cannot choose a unit step: the runs do not move")
    return nice_step(float(np.median(paths)) / target_symbols(len(runs)))


def no_symbols_reason(runs: Sequence[Run], step: float, max_speed: float) -> str:
    """Why ``runs`` give no symbol at a unit step of ``step`` m (jumps above ``max_speed`` m/s
    bridged), for the error of a training that has nothing to learn from: the step, how it compares
    with the runs' motion, and the step ``choose_step`` gives them."""
    paths = _segment_paths(runs, max_speed)
    if not paths:
        return f"at the {step:g} m unit step: the runs do not move (jumps above {max_speed:.3g} m/s left out)"
    p, n = float(np.median(paths)), target_symbols(len(runs))
    fit = nice_step(p / n)
    seg = f"the runs' median behavior segment travels {p:.3g} m (jumps above {max_speed:.3g} m/s left out)"
    if fit == step:
        return f"at the {step:g} m unit step (chosen from the recordings: {n} symbols in the median segment): {seg}"
    return f"at the {step:g} m unit step (given): {seg}; a {fit:g} m step gives it about {n} symbols"


def _number(v: Any) -> bool:
    return type(v) in (int, float) and math.isfinite(v)


def _show(v: Any) -> str:
    text = repr(v)
    return text if len(text) <= 60 else text[:57] + "..."


def check_fields(d: dict, fields: dict[str, tuple[bool, Any, str]], where: str, show=_show) -> None:
    """ModelError (``where`` and the field) unless every one of ``fields`` (name: (required, check,
    what it must be)) that ``d`` must have is there and passes its check; ``show`` quotes a value."""
    for name, (required, ok, what) in fields.items():
        if name not in d:
            if required:
                raise ModelError(f"{where} has no field {name!r} ({what})")
        elif not ok(d[name]):
            raise ModelError(f"{where} field {name!r} is {show(d[name])}, expected {what}")


_FIELDS: dict[str, tuple[bool, Any, str]] = {  # robot_task field: (required, check, what it must be)
    "behaviors": (
        True,
        lambda v: type(v) is list and all(type(b) is str for b in v) and len(set(v)) == len(v),
        "a list of distinct names",
    ),
    "step": (
        True,
        lambda v: _number(v) and STEP_RANGE[0] <= v <= STEP_RANGE[1],
        f"{STEP_RANGE[0]:g} to {STEP_RANGE[1]:g} m",
    ),
    "max_speed": (
        True,
        lambda v: _number(v) and SPEED_RANGE[0] <= v <= SPEED_RANGE[1],
        f"{SPEED_RANGE[0]:g} to {SPEED_RANGE[1]:g} m/s",
    ),
    "sample_dt_s": (False, lambda v: _number(v) and v > 0, "a positive number of seconds"),
    "path_m": (
        False,
        lambda v: type(v) is list and len(v) == 2 and all(_number(x) for x in v) and 0 <= v[0] <= v[1],
        "[5th, 95th percentile] of the runs' path, 0 <= low <= high metres",
    ),
    "follows": (
        False,
        lambda v: (
            type(v) is dict
            and all(type(n) is dict and all(type(c) is int and c > 0 for c in n.values()) for n in v.values())
        ),
        "{behavior: {next behavior: count > 0}}",
    ),
}


@dataclass
class Task:
    """What a model knows about the task it was trained on.

    Attributes
    ----------
    behaviors : list of str
        Names as they appear in the transitions, in the order they first appear.
    step : float
        Unit step, metres.
    max_speed : float
        Jump threshold, m/s.
    sample_dt_s : float
        Median time between samples, seconds.
    path_m : (float, float)
        5th and 95th percentiles of a run's path length, metres.
    follows : dict
        ``{behavior: {next behavior: count}}``, from the transitions of the training runs.
    """

    behaviors: list[str]
    step: float
    max_speed: float
    sample_dt_s: float = 0.0
    path_m: tuple[float, float] = (0.0, 0.0)
    follows: dict[str, dict[str, int]] = field(default_factory=dict)

    @classmethod
    def from_runs(cls, runs: Sequence[Run], *, step: float | None = None, max_speed: float | None = None) -> Task:
        """The task of these runs; ``step`` and ``max_speed`` are chosen from them unless given.
        ModelError when what they give is outside what a model file may hold (``from_json``), so
        training never writes a model that cannot be loaded."""
        max_speed = max_speed or choose_max_speed(runs)
        step = step or choose_step(runs, max_speed)
        names: list[str] = []
        follows: dict[str, dict[str, int]] = {}
        for r in runs:
            seq = [b for _, b in r.transitions]
            for b in seq:
                if b not in names:
                    names.append(b)
            for a, b in zip(seq, seq[1:], strict=False):
                follows.setdefault(a, {})[b] = follows.setdefault(a, {}).get(b, 0) + 1
        dts = [dt for r in runs for _, dt in [_steps(r)] if dt.size]
        paths = [float(np.where(d > max_speed * dt, 0, d).sum()) for r in runs for d, dt in [_steps(r)]]
        task = cls(
            behaviors=names,
            step=float(step),
            max_speed=float(max_speed),
            sample_dt_s=float(np.median(np.concatenate(dts))) if dts else 0.0,
            path_m=(float(np.quantile(paths, 0.05)), float(np.quantile(paths, 0.95))) if paths else (0.0, 0.0),
            follows=follows,
        )
        return cls.from_json(task.to_json(), "the task of the training runs")

    def to_json(self) -> dict[str, Any]:
        """The fields as JSON values; no ``sample_dt_s`` when it is unknown (0: no run had two samples)."""
        d = asdict(self)
        d["path_m"] = list(self.path_m)
        if not self.sample_dt_s > 0:
            del d["sample_dt_s"]
        return d

    @property
    def max_jump(self) -> float:
        """Hard cap of one sample's displacement (m) with this jump speed: ``default_max_jump``, the
        encoder's default, so every command that encodes with the task's ``max_speed`` uses it."""
        return default_max_jump(self.max_speed, self.step)

    @classmethod
    def from_json(cls, d: Any, where: str = "model") -> Task:
        """From ``to_json``'s output; ModelError naming ``where`` and the field when malformed or out
        of the range the commands accept (a model file's meta.json is outside its estimators' hash)."""
        if type(d) is not dict:
            raise ModelError(f"{where}: robot_task must be an object")
        check_fields(d, _FIELDS, f"{where}: robot_task")
        step, speed = float(d["step"]), float(d["max_speed"])
        names = set(d["behaviors"])
        follows = d.get("follows", {})
        if not all(a in names and set(v) <= names for a, v in follows.items()):
            raise ModelError(f"{where}: robot_task field 'follows' names behaviors that are not in 'behaviors'")
        lo, hi = d.get("path_m", (0.0, 0.0))
        dt = float(d.get("sample_dt_s", 0.0))
        return cls(list(d["behaviors"]), step, speed, dt, (float(lo), float(hi)), follows)

    def mismatches(self, runs: Sequence[Run]) -> list[str]:
        """Why these runs do not fit the task (empty when they do): behavior names never seen,
        a sample rate or a motion scale far (more than ``FIT_FACTOR``) outside the training runs'."""
        out = []
        seen = sorted({b for r in runs for _, b in r.transitions} - set(self.behaviors))
        if seen and self.behaviors:
            out.append(
                f"behaviors {', '.join(seen)} were never seen in training (the model knows {', '.join(self.behaviors)})"
            )
        dts = [dt for r in runs for _, dt in [_steps(r)] if dt.size]
        if dts and self.sample_dt_s > 0:
            dt = float(np.median(np.concatenate(dts)))
            if not self.sample_dt_s / FIT_FACTOR <= dt <= self.sample_dt_s * FIT_FACTOR:
                out.append(
                    f"samples come every {dt * 1e3:.3g} ms; the model was trained on {self.sample_dt_s * 1e3:.3g} ms"
                )
        paths = [float(np.where(d > self.max_speed * dt, 0, d).sum()) for r in runs for d, dt in [_steps(r)]]
        lo, hi = self.path_m
        if paths and hi > 0:
            p = float(np.median(paths))
            if not lo / FIT_FACTOR <= p <= hi * FIT_FACTOR:
                out.append(f"runs travel {p:.3g} m; the model was trained on runs of {lo:.3g}-{hi:.3g} m")
        return out
