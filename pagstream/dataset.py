"""Labelled grammar samples for the three learning tasks: behavior (per segment), outcome and
failure kind (per run). A run's ``source`` (any string) names the data set it belongs to."""

from __future__ import annotations

import hashlib
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np

from .encoders import Grammar
from .errors import InputError
from .run import Run, segment_grammar

__all__ = ["TASKS", "Sample", "LabelledRun", "task_samples", "feature_matrix", "dedupe_runs"]

TASKS = ("behavior", "outcome", "kind")


@dataclass
class LabelledRun:
    """A run with its grammar (symbol times in ns) and the encoder's counters for it (``encode``'s
    ``stats``: jumps bridged, samples refused)."""

    run: Run
    grammar: Grammar
    step: float
    faults: dict[str, int] = field(default_factory=dict)


@dataclass
class Sample:
    """One grammar with its label, the run it came from and two scalar extras."""

    symbols: np.ndarray
    label: str
    group: str  # run id: samples of one run stay together in grouped splits
    source: str
    duration_s: float
    path_m: float
    start_m: float = 0.0  # path travelled in the run before this sample's segment starts


def dedupe_runs(runs: Iterable[LabelledRun]) -> list[LabelledRun]:
    """Drop runs whose trajectory is identical to an earlier one (HIRO has two such pairs)."""
    seen, out = set(), []
    for r in runs:
        h = hashlib.sha1(np.ascontiguousarray(r.run.xyz).tobytes()).hexdigest()
        if h not in seen:
            seen.add(h)
            out.append(r)
    return out


def task_samples(runs: Sequence[LabelledRun], task: str) -> list[Sample]:
    """Samples of ``task``: one per behavior segment, or one per run (outcome; kind: failures only)."""
    if task not in TASKS:
        raise InputError(f"task must be one of {', '.join(TASKS)}, not {task!r}")
    out: list[Sample] = []
    for lr in runs:
        run, g = lr.run, lr.grammar
        end = int(run.t[-1]) if run.t.size else 0
        if task == "behavior":
            segs = segment_grammar(g, run.transitions)
            starts = [t0 for _, t0, _ in segs] + [end]
            before = 0
            for (b, t0, s), t1 in zip(segs, starts[1:], strict=True):
                if b:
                    out.append(
                        Sample(s, b, run.run_id, run.source, (t1 - t0) / 1e9, s.size * lr.step, before * lr.step)
                    )
                before += s.size
        elif task == "outcome" and run.outcome:
            out.append(Sample(g.symbol, run.outcome, run.run_id, run.source, run.duration_s, g.symbol.size * lr.step))
        elif task == "kind" and run.outcome == "failure" and run.kind:
            out.append(Sample(g.symbol, run.kind, run.run_id, run.source, run.duration_s, g.symbol.size * lr.step))
    return out


EXTRAS = ("duration_s", "path_m", "start_m")


def feature_matrix(samples: Sequence[Sample], extras: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(X, y, groups)``: grammars padded with 0, optionally after the ``EXTRAS`` columns.

    The extras are the segment's duration (s), its path length (m) and the path travelled
    before it in the run (m; 0 for a whole run or the first segment).
    """
    width = max([s.symbols.size for s in samples] + [1])
    off = len(EXTRAS) if extras else 0
    X = np.zeros((len(samples), off + width))
    for i, s in enumerate(samples):
        if extras:
            X[i, :off] = [s.duration_s, s.path_m, s.start_m]
        X[i, off : off + s.symbols.size] = s.symbols
    y = np.array([s.label for s in samples])
    groups = np.array([s.group for s in samples])
    return X, y, groups
