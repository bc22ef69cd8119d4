"""Recordings through the pipeline, offline: each run's grammar (and annotations), printed, as
JSON, or written back into a copy of the recording."""

from __future__ import annotations

import heapq
import os
from dataclasses import dataclass

from pagstream import records as rec
from pagstream.classifiers import RollingClassifier
from pagstream.encoders import DEFAULT_MAX_SPEED, DEFAULT_STEP, Grammar
from pagstream.kind import KindTracker
from pagstream.options import Encoding, step_text
from pagstream.pipeline import RobotPipeline, RunResult, analyze_run
from pagstream.recorders.mcap_io import McapRecordWriter, iter_messages, read_metadata
from pagstream.recorders.sources import read_runs
from pagstream.run import Run, segment_grammar

__all__ = [
    "AnalyzedRun",
    "read_recordings",
    "analyze_recordings",
    "encoded_to_json",
    "format_encoded",
    "write_with_grammar",
]


@dataclass
class AnalyzedRun:
    """One run of a recording and what the pipeline made of it."""

    path: str
    run: Run
    encoder: str  # "FF" or "AFF"
    base: int
    step: float
    result: RunResult

    @property
    def grammar(self) -> Grammar:
        return self.result.grammar

    @property
    def stats(self) -> dict[str, int]:
        """Poses given and accepted, the count of each kind refused, the jumps bridged and the poses
        kept without a usable orientation (``KEPT_FAULTS``)."""
        faults = {("jumps" if k == "jump" else k): v for k, v in self.result.faults.items()}
        return {"samples": int(self.run.t.size), "accepted": int(self.result.sample.size), "jumps": 0, **faults}

    def segments(self) -> list[tuple[str, int, list[int]]]:
        return [(b, t0, s.tolist()) for b, t0, s in segment_grammar(self.grammar, self.run.transitions)]


DEFAULT_ENCODING = Encoding("aff", 19, DEFAULT_STEP, DEFAULT_MAX_SPEED)


def read_recordings(paths: list[str | os.PathLike], ros=None) -> list[tuple[str, Run]]:
    """``(path, run)`` for every run of every recording."""
    return [(os.fspath(p), run) for p in paths for run in read_runs(p, ros)]


def analyze_recordings(
    recordings: list[str | os.PathLike] | list[tuple[str, Run]],
    encoding: Encoding = DEFAULT_ENCODING,
    *,
    models: dict | None = None,
    ros=None,
) -> list[AnalyzedRun]:
    """Every run of every recording (paths, or ``read_recordings``'s pairs) through a fresh
    pipeline, with the rolling classifier when ``models`` are given."""
    items = recordings if recordings and isinstance(recordings[0], tuple) else read_recordings(recordings, ros)
    out = []
    for path, run in items:
        rc = RollingClassifier.from_models(models) if models else None
        pipe = RobotPipeline(
            encoding.encoder, encoding.base, encoding.step, max_speed=encoding.max_speed, classifier=rc,
            kind=KindTracker.from_models(models) if models else None,
        )  # fmt: skip
        out.append(AnalyzedRun(path, run, pipe._name, encoding.base, encoding.step, analyze_run(run, pipe)))
    return out


def encoded_to_json(e: AnalyzedRun) -> dict:
    return {
        "file": e.path,
        "robot": e.run.robot,
        "run": e.run.run_id,
        "source": e.run.source,
        "outcome": e.run.outcome,
        "kind": e.run.kind,
        "encoder": e.encoder,
        "base": e.base,
        "step_m": e.step,
        "symbols": e.grammar.symbol.tolist(),
        "time_ns": e.grammar.time.tolist(),
        "sample": e.grammar.sample.tolist(),
        "segments": [{"behavior": b, "start_ns": t0, "symbols": s} for b, t0, s in e.segments()],
        "stats": e.stats,
    }


def format_encoded(e: AnalyzedRun) -> str:
    """Human-readable grammar: one line per behavior segment."""
    head = (
        f"{e.run.run_id} ({e.run.robot}, {e.run.source or 'unknown set'}, outcome {e.run.outcome or '?'}): "
        f"{e.encoder}/DCC{e.base}, step {step_text(e.step)}, {e.grammar.symbol.size} symbols"
    )
    skipped = {k: v for k, v in e.stats.items() if k not in ("samples", "accepted") and v}
    if skipped:
        head += " (" + ", ".join(f"{v} {k}" for k, v in sorted(skipped.items())) + ")"
    t_first = int(e.run.t[0]) if e.run.t.size else 0
    lines = [head]
    segs = e.segments() or [("(whole run)", t_first, e.grammar.symbol.tolist())]
    for b, t0, s in segs:
        lines.append(
            f"  {b or '(before first)':<10} {(t0 - t_first) / 1e9:8.3f} s {len(s):5d}: {' '.join(map(str, s))}"
        )
    return "\n".join(lines)


def write_with_grammar(e: AnalyzedRun, out: str | os.PathLike) -> dict[str, int]:
    """A copy of the recording with ``/pag/<robot>/grammar`` added (time = completing sample's). It takes
    the place of ``out`` only once complete; OutputError naming ``out`` when it cannot be written."""
    src = [(m.log_time, 0, i, m.topic, m.schema, m.data) for i, m in enumerate(iter_messages(e.path))]
    grammar_topic = rec.topic(e.run.robot, "grammar")
    src = [s for s in src if s[3] != grammar_topic]
    gram = [
        (
            int(t),
            1,
            i,
            grammar_topic,
            rec.Symbol.SCHEMA_NAME,
            rec.dumps(rec.Symbol(t, i, s, e.encoder, e.base).to_json()),
        )
        for i, (s, t) in enumerate(zip(e.grammar.symbol.tolist(), e.grammar.time.tolist(), strict=True))
    ]
    with McapRecordWriter(out, replace=True) as w:  # OutputError naming ``out``; in place only once complete
        for t, _, _, topic, schema, data in heapq.merge(src, gram):
            w.write_raw(topic, schema, data, t)
        for name, values in read_metadata(e.path):
            w.add_metadata(name, values)
    return dict(w.counts)
