"""Rerun sink: runs, grammar and annotations on the ``time`` and ``sample`` timelines.

Always given an explicit ``RecordingStream``. Recorded runs are logged in columns
(``send_columns``); the live path logs row by row. A Rerun problem (viewer gone, bad value) is
logged as a warning once per kind and never raised: visualisation must not stop the pipeline.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from pagstream import records as rec
from pagstream.codemap import behavior_colors, behavior_palette, codemap_image, extend_palette
from pagstream.dcc import dcc_names, p_from_size
from pagstream.encoders import Grammar
from pagstream.errors import OutputError, UsageError
from pagstream.pipeline import KEPT_FAULTS, RunResult
from pagstream.run import Run, behavior_at

__all__ = [
    "APPLICATION_ID",
    "entity_name",
    "default_blueprint",
    "RerunSink",
    "RerunTarget",
    "open_stream",
    "rerun_binary",
]

log = logging.getLogger(__name__)

APPLICATION_ID = "pagstream"
_WRENCH = ("fx", "fy", "fz", "mx", "my", "mz")


def entity_name(name: str) -> str:
    """An entity path part for a robot or run name (the robot-name rule: other characters become ``_``)."""
    return rec.robot_name(name)


def default_blueprint(entities: Sequence[str]) -> rrb.Blueprint:
    """3D trajectories and the codemap; position, wrench, symbol and score plots; the text logs."""
    ents = [f"/robots/{e}" for e in entities]

    def under(*suffixes: str) -> list[str]:
        return [f"{e}/{s}" for e in ents for s in suffixes]

    quiet = {"plot_legend": rrb.PlotLegend(visible=False)}  # one series per run and axis: too many to list
    past = [
        rrb.VisibleTimeRange(tl, start=rrb.TimeRangeBoundary.infinite(), end=rrb.TimeRangeBoundary.cursor_relative())
        for tl in ("time", "sample")
    ]
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial3DView(
                    name="trajectories", origin="/robots", contents=under("trajectory"), time_ranges=past
                ),
                rrb.Spatial2DView(name="codemap (one row per run)", origin="/codemap", contents=["/codemap"]),
                row_shares=[3, 1],
            ),
            rrb.Vertical(
                rrb.TimeSeriesView(name="position (m)", origin="/robots", contents=under("position/**"), **quiet),
                rrb.TimeSeriesView(name="wrench (N, N m)", origin="/robots", contents=under("wrench/**"), **quiet),
                rrb.TimeSeriesView(name="grammar symbol", origin="/robots", contents=under("grammar/symbol"), **quiet),
                rrb.TimeSeriesView(
                    name="scores", origin="/robots", contents=under("behavior/score/**", "outcome/score"), **quiet
                ),
            ),
            rrb.Vertical(
                rrb.TextLogView(name="grammar", origin="/robots", contents=under("grammar/text")),
                rrb.TextLogView(
                    name="behavior", origin="/robots", contents=under("behavior/truth", "behavior/predicted")
                ),
                rrb.TextLogView(name="outcome", origin="/robots", contents=under("outcome/predicted")),
            ),
            column_shares=[2, 2, 1],
        ),
        collapse_panels=True,
    )


@dataclass
class _RowBuffer:
    kind: str
    sample: list = field(default_factory=list)
    time: list = field(default_factory=list)
    value: list = field(default_factory=list)
    extra: list = field(default_factory=list)


def _times(sample: np.ndarray, t_ns: np.ndarray, t0_ns: int | None = None) -> list[rr.TimeColumn]:
    """The ``time`` and ``sample`` timelines and, for a run starting at ``t0_ns`` (recorded or live),
    ``run_time`` (time since the run's first sample: runs on absolute clocks overlay on it)."""
    t = np.asarray(t_ns, dtype=np.int64)
    cols = [rr.TimeColumn("time", timestamp=t.astype("datetime64[ns]")),
            rr.TimeColumn("sample", sequence=np.asarray(sample, dtype=np.int64))]  # fmt: skip
    if t0_ns is not None:
        cols.append(rr.TimeColumn("run_time", duration=(t - t0_ns).astype("timedelta64[ns]")))
    return cols


class RerunSink:
    """Logs pagstream data to one ``RecordingStream``; each robot or run is an entity ``robots/<name>``.

    Parameters
    ----------
    rec : rerun.RecordingStream
        Where to log. The sink never touches the global stream.
    flush_timeout : float
        Seconds ``close`` waits for a viewer to take the data before giving up (it is then lost
        for that viewer only; files are written locally).
    max_rows, max_delay, max_buffered : int, float, int
        Bounds of the live row buffers: rows per entity, seconds a robot's rows wait, rows in all.
    """

    def __init__(
        self,
        rec: rr.RecordingStream,
        *,
        flush_timeout: float = 5.0,
        max_rows: int = 4096,
        max_delay: float = 1.0,
        max_buffered: int = 65_536,
    ):
        self.rec = rec
        self.flush_timeout = flush_timeout
        self.max_rows = max_rows
        self.max_delay = max_delay
        self.max_buffered = max_buffered
        self._rows: dict[str, _RowBuffer] = {}
        self._robot_paths: dict[str, list[str]] = {}  # live entity -> its buffered paths
        self._pending: dict[str, float] = {}  # live entity -> monotonic s of its oldest unsent row
        self._buffered = 0
        self._next_due = math.inf  # when the oldest pending robot's rows are due
        self._blueprint_due = False
        self._named: set[str] = set()  # live entities the blueprint names
        self.warnings: dict[str, int] = {}
        self.errors: dict[str, str] = {}  # kind -> the first failure's message (e.g. "flush": no viewer)
        self._live_behavior: dict[str, str] = {}
        self._live_predicted: dict[str, str] = {}
        self.palette: dict[str, tuple[int, int, int]] = behavior_palette([])
        self._run_start: dict[str, int] = {}  # entity root -> first sample's time (ns) of a recorded run
        self._live_start: dict[str, int] = {}  # live entity -> its current run's first row time (ns)

    @classmethod
    def live(cls, targets: Sequence[RerunTarget], recording_id: str, behaviors: Sequence[str] = ()) -> RerunSink:
        """The live analyzer's sink: ``targets`` opened with the review's blueprint (re-sent as robots
        appear) and the task's behavior colours. Rows wait at most 1 s with a viewer among the
        targets, 5 s when writing files only (fewer, larger chunks)."""
        viewer = any(t.kind in ("connect", "spawn") for t in targets)
        sink = cls(open_stream(targets, recording_id, default_blueprint([])), max_delay=1.0 if viewer else 5.0)
        sink.palette.update(behavior_palette(list(behaviors)))
        return sink

    @contextmanager
    def _guard(self, kind: str) -> Iterator[None]:
        try:
            yield
        except Exception as err:  # a viewer problem must never stop the pipeline
            n = self.warnings.get(kind, 0)
            self.warnings[kind] = n + 1
            if n == 0:
                self.errors[kind] = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
                log.warning("rerun: %s failed (%s: %s); continuing without it", kind, type(err).__name__, err)

    # -- columns (recorded runs) ----------------------------------------------------------
    def log_run(
        self,
        entity: str,
        run: Run,
        result: RunResult,
        *,
        encoder: str = "AFF",
        base: int = 19,
        palette: dict | None = None,
    ) -> None:
        """A whole recorded run: accepted poses (trajectory, position), wrench, true transitions,
        grammar, annotations and the final call, from the pipeline's ``result``."""
        root = f"robots/{entity}"
        if run.t.size:
            self._run_start[root] = int(run.t[0])
        idx = _times(result.sample, result.t_ns, self._run_start.get(root))
        if run.transitions:
            truth = list(behavior_at(result.t_ns, run.transitions))
        elif result.annotations:
            pos = np.searchsorted(result.annotation_sample, result.sample, side="right") - 1
            names = np.array([""] + [a.behavior for a in result.annotations], dtype=object)
            truth = list(names[pos + 1])
        else:
            truth = [""] * result.sample.size
        n = result.sample.size
        with self._guard("trajectory"):
            colors = behavior_colors(truth, palette)
            self.rec.send_columns(
                f"{root}/trajectory",
                indexes=idx,
                columns=rr.Points3D.columns(positions=result.xyz, colors=colors, radii=np.full(n, 0.0008)),
            )
        with self._guard("position"):
            for k, axis in enumerate("xyz"):
                self.rec.send_columns(
                    f"{root}/position/{axis}", indexes=idx, columns=rr.Scalars.columns(scalars=result.xyz[:, k])
                )
        self._log_recorded_inputs(root, run, result)
        if result.grammar.symbol.size:
            self.log_grammar(entity, result.grammar, encoder=encoder, base=base)
        if result.annotations:
            self.log_annotations(entity, result.annotations, result.annotation_sample)
        if result.final is not None:
            self.log_final(entity, result.final.t_ns, int(result.sample[-1]) if n else 0, result.final)
        self._log_info(root, run, result, encoder, base)

    def _log_recorded_inputs(self, root: str, run: Run, result: RunResult) -> None:
        """The wrench and the true transitions, each at the sample of the pose it came with."""
        n = result.sample.size
        if run.wrench is not None and run.wrench_t is not None and run.wrench_t.size and n:
            with self._guard("wrench"):
                at = np.clip(np.searchsorted(result.t_ns, run.wrench_t, side="right") - 1, 0, n - 1)
                widx = _times(result.sample[at], run.wrench_t, self._run_start.get(root))
                for k, name in enumerate(_WRENCH):
                    self.rec.send_columns(
                        f"{root}/wrench/{name}", indexes=widx, columns=rr.Scalars.columns(scalars=run.wrench[:, k])
                    )
        if run.transitions and n:
            with self._guard("transitions"):
                tt = np.array([t for t, _ in run.transitions], dtype=np.int64)
                at = np.clip(np.searchsorted(result.t_ns, tt, side="left"), 0, n - 1)
                self.rec.send_columns(
                    f"{root}/behavior/truth",
                    indexes=_times(result.sample[at], tt, self._run_start.get(root)),
                    columns=rr.TextLog.columns(
                        text=[f"{b} starts" for _, b in run.transitions], level=["INFO"] * len(tt)
                    ),
                )

    def _log_info(self, root: str, run: Run, result: RunResult, encoder: str, base: int) -> None:
        with self._guard("run info"):
            facts = {
                "robot": run.robot,
                "run": run.run_id,
                "source": run.source,
                "outcome": run.outcome,
                "kind": run.kind,
                "encoder": encoder,
                "base": str(base),
                "symbols": str(result.grammar.symbol.size),
                "jumps bridged (a change of reference, not motion)": str(result.faults.get("jump", "")),
                "poses without a usable orientation (kept)": str(result.faults.get("orientation", "")),
                "refused poses": ", ".join(
                    f"{v} {k}" for k, v in sorted(result.faults.items()) if k not in KEPT_FAULTS
                ),
            }
            doc = "\n".join(f"- **{k}**: {v}" for k, v in facts.items() if v)
            self.rec.log(f"{root}/info", rr.TextDocument(doc, media_type="text/markdown"), static=True)

    def log_grammar(self, entity: str, grammar: Grammar, *, encoder: str = "AFF", base: int = 19) -> None:
        """Symbols at the time (and sample) of the pose that completed each one."""
        root = f"robots/{entity}"
        names = dcc_names(p_from_size(base))
        idx = _times(grammar.sample, grammar.time, self._run_start.get(root))
        with self._guard("grammar"):
            self.rec.send_columns(
                f"{root}/grammar/symbol", indexes=idx, columns=rr.Scalars.columns(scalars=grammar.symbol.astype(float))
            )
            text = [f"#{i} {s} {names[s]}" for i, s in enumerate(grammar.symbol.tolist())]
            self.rec.send_columns(
                f"{root}/grammar/text",
                indexes=idx,
                columns=rr.TextLog.columns(text=text, level=["DEBUG"] * len(text)),
            )

    def log_annotations(self, entity: str, anns: Sequence[rec.Annotation], samples: np.ndarray) -> None:
        """Behavior and outcome scores as series; predicted behavior/outcome as text when they change."""
        root = f"robots/{entity}"
        t_ns = np.array([a.t_ns for a in anns], dtype=np.int64)
        idx = _times(samples, t_ns, self._run_start.get(root))
        with self._guard("annotations"):
            for name in anns[0].behavior_scores:
                scores = np.array([a.behavior_scores.get(name, 0.0) for a in anns], float)
                self.rec.send_columns(
                    f"{root}/behavior/score/{entity_name(name)}",
                    indexes=idx,
                    columns=rr.Scalars.columns(scalars=scores),
                )
            outcome_score = np.array([a.outcome_score for a in anns], float)
            self.rec.send_columns(
                f"{root}/outcome/score", indexes=idx, columns=rr.Scalars.columns(scalars=outcome_score)
            )
            for path, values in (
                ("behavior/predicted", [a.behavior for a in anns]),
                ("outcome/predicted", [a.outcome for a in anns]),
            ):
                change = [i for i in range(len(values)) if i == 0 or values[i] != values[i - 1]]
                ci = np.array(change)
                self.rec.send_columns(
                    f"{root}/{path}",
                    indexes=_times(samples[ci], t_ns[ci], self._run_start.get(root)),
                    columns=rr.TextLog.columns(text=[values[i] for i in change], level=["INFO"] * len(change)),
                )
            self._log_kind(root, anns, samples, t_ns)

    def _log_kind(self, root: str, anns: Sequence[rec.Annotation], samples: np.ndarray, t_ns: np.ndarray) -> None:
        """``kind/predicted`` (TextLog when it changes) and ``kind/score/<axis>`` (Scalars), from
        the first annotation that carries a kind (first contact) on."""
        has = np.array([bool(a.kind) for a in anns])
        if not has.any():
            return
        k = np.flatnonzero(has)
        axes = list(dict.fromkeys(n for i in k for n in anns[i].kind_scores))
        for name in axes:
            values = np.array([anns[i].kind_scores.get(name, 0.0) for i in k], float)
            self.rec.send_columns(
                f"{root}/kind/score/{entity_name(name)}",
                indexes=_times(samples[k], t_ns[k]),
                columns=rr.Scalars.columns(scalars=values),
            )
        change = [i for j, i in enumerate(k) if j == 0 or anns[i].kind != anns[k[j - 1]].kind]
        ci = np.array(change)
        self.rec.send_columns(
            f"{root}/kind/predicted",
            indexes=_times(samples[ci], t_ns[ci]),
            columns=rr.TextLog.columns(text=[anns[i].kind for i in change], level=["INFO"] * len(change)),
        )

    def log_final(self, entity: str, t_ns: int, sample: int, final: rec.Annotation) -> None:
        """The run's final outcome call, at its last sample (live: the robot's rows go out with it)."""
        if entity in self._robot_paths:
            self.flush_robot(entity, drop=True)  # a run ends: its buffers go (the next run makes new ones)
        t0 = self._live_start.pop(entity, None)  # the next run starts its own run_time
        with self._guard("annotations"):
            at = _times(np.array([sample]), np.array([t_ns]), self._run_start.get(f"robots/{entity}", t0))
            self.rec.send_columns(
                f"robots/{entity}/outcome/predicted",
                indexes=at,
                columns=rr.TextLog.columns(
                    text=[f"final: {final.outcome} (p_failure {final.outcome_score:.2f})"],
                    level=["WARN" if final.outcome == "failure" else "INFO"],
                ),
            )
            if final.kind:
                self.rec.send_columns(
                    f"robots/{entity}/kind/predicted",
                    indexes=at,
                    columns=rr.TextLog.columns(text=[f"final: {final.kind}"], level=["INFO"]),
                )
                for name, v in final.kind_scores.items():
                    self.rec.send_columns(
                        f"robots/{entity}/kind/score/{entity_name(name)}",
                        indexes=at,
                        columns=rr.Scalars.columns(scalars=[float(v)]),
                    )

    def log_codemap(self, labels: Sequence[str], rows: Sequence[np.ndarray], base: int) -> None:
        """The codemap image (static) and, beside it, which run each row is."""
        with self._guard("codemap"):
            self.rec.log("codemap", rr.Image(codemap_image(rows, base)), static=True)
            legend = "\n".join(f"{i:3d}  {label}" for i, label in enumerate(labels))
            self.rec.log("codemap/rows", rr.TextDocument(legend), static=True)

    # -- rows (live) ------------------------------------------------------------------------
    # Live rows are buffered per entity and sent in columns, a robot's entities together: when its
    # oldest row has waited ``max_delay`` s, at the end of its run (``log_final``) and at ``close``;
    # an entity at ``max_rows`` rows or the sink at ``max_buffered`` goes at once (memory bound).
    # Few, large chunks: a viewer stays within ``max_delay`` of the robot.
    def _row(self, path: str, kind: str, sample: int, t_ns: int, value, extra=None) -> None:
        buf = self._rows.get(path)
        if buf is None:
            buf = self._rows[path] = _RowBuffer(kind)
            self._robot_paths.setdefault(path.split("/", 2)[1], []).append(path)
        now = time.monotonic()
        if not buf.sample:  # a run's first row lands here (its buffers are dropped at its end)
            robot = path.split("/", 2)[1]
            if robot not in self._live_start:
                self._live_start[robot] = int(t_ns)
            if robot not in self._pending:
                self._pending[robot] = now
                self._next_due = min(self._next_due, now + self.max_delay)
            if robot not in self._named:
                self._named.add(robot)
                self._blueprint_due = True  # a new robot: the layout must name it
        buf.sample.append(int(sample))
        buf.time.append(int(t_ns))
        buf.value.append(value)
        if extra is not None:
            buf.extra.append(extra)
        self._buffered += 1
        if len(buf.sample) >= self.max_rows:
            self._send(path, buf)
        if self._buffered >= self.max_buffered:
            self.flush_rows()
        elif now >= self._next_due:
            for robot in [r for r, t in self._pending.items() if now - t >= self.max_delay]:
                self.flush_robot(robot)
            self._next_due = min(self._pending.values(), default=math.inf) + self.max_delay

    def _send(self, path: str, buf: _RowBuffer) -> None:
        if not buf.sample:
            return
        idx = _times(np.array(buf.sample), np.array(buf.time), self._live_start.get(path.split("/", 2)[1]))
        n = len(buf.sample)
        with self._guard(buf.kind):
            if buf.kind == "points":
                cols = rr.Points3D.columns(
                    positions=np.array(buf.value, float), colors=np.array(buf.extra, np.uint8), radii=np.full(n, 0.0008)
                )
            elif buf.kind == "text":
                cols = rr.TextLog.columns(text=buf.value, level=buf.extra)
            else:
                cols = rr.Scalars.columns(scalars=np.array(buf.value, float))
            self.rec.send_columns(path, indexes=idx, columns=cols)
        self._buffered -= n
        buf.sample, buf.time, buf.value, buf.extra = [], [], [], []

    def _send_blueprint(self) -> None:
        """The review's layout, naming every live robot so far (re-sent when one appears)."""
        if self._blueprint_due:
            self._blueprint_due = False
            with self._guard("blueprint"):
                self.rec.send_blueprint(default_blueprint(sorted(self._named)), make_active=True)

    def flush_robot(self, entity: str, *, drop: bool = False) -> None:
        """Send every buffered live row of one robot now (``drop``: and forget its buffers)."""
        self._send_blueprint()
        self._pending.pop(entity, None)
        paths = self._robot_paths.pop(entity, []) if drop else self._robot_paths.get(entity, ())
        for path in paths:
            self._send(path, self._rows.pop(path) if drop else self._rows[path])

    def forget_robot(self, entity: str) -> None:
        """A robot the analyzer dropped: its buffered rows go out, and what the sink kept of its run
        (run start, last behaviors) is forgotten, so a robot that comes back starts its run_time at 0."""
        if entity in self._robot_paths:
            with self._guard("flush"):
                self.flush_robot(entity, drop=True)
        self._live_start.pop(entity, None)
        self._live_behavior.pop(entity, None)
        for key in (entity, entity + "\0outcome", entity + "\0kind"):
            self._live_predicted.pop(key, None)

    def flush_rows(self) -> None:
        """Send every buffered live row now."""
        for robot in list(self._robot_paths):
            self.flush_robot(robot)

    def log_pose(self, entity: str, sample: int, t_ns: int, xyz: Sequence[float]) -> None:
        """One pose (metres): a trajectory point coloured by the current behavior, and x/y/z scalars."""
        root = f"robots/{entity}"
        b = self._live_predicted.get(entity) or self._live_behavior.get(entity, "")
        x, y, z = (float(v) for v in xyz)
        color = self.palette.get(b) or extend_palette(self.palette, b)
        self._row(f"{root}/trajectory", "points", sample, t_ns, (x, y, z), color)
        for axis, v in (("x", x), ("y", y), ("z", z)):
            self._row(f"{root}/position/{axis}", "scalars", sample, t_ns, v)

    def log_wrench(self, entity: str, sample: int, t_ns: int, force: Sequence[float], torque: Sequence[float]) -> None:
        for name, v in zip(_WRENCH, [*force, *torque], strict=True):
            self._row(f"robots/{entity}/wrench/{name}", "scalars", sample, t_ns, float(v))

    def log_transition(self, entity: str, sample: int, t_ns: int, behavior: str) -> None:
        self._live_behavior[entity] = behavior
        self._row(f"robots/{entity}/behavior/truth", "text", sample, t_ns, f"{behavior} starts", "INFO")

    def log_symbol(self, entity: str, sample: int, t_ns: int, index: int, symbol: int, base: int) -> None:
        """One grammar symbol, at the sample that completed it."""
        with self._guard("grammar"):
            name = dcc_names(p_from_size(base))[symbol]
            self._row(f"robots/{entity}/grammar/symbol", "scalars", sample, t_ns, float(symbol))
            self._row(f"robots/{entity}/grammar/text", "text", sample, t_ns, f"#{index} {symbol} {name}", "DEBUG")

    def log_annotation(self, entity: str, sample: int, a: rec.Annotation) -> None:
        """Scores as series; predicted behavior and outcome as text when they change."""
        root = f"robots/{entity}"
        for name, v in a.behavior_scores.items():
            self._row(f"{root}/behavior/score/{entity_name(name)}", "scalars", sample, a.t_ns, float(v))
        self._row(f"{root}/outcome/score", "scalars", sample, a.t_ns, float(a.outcome_score))
        if self._live_predicted.get(entity) != a.behavior:
            self._live_predicted[entity] = a.behavior
            self._row(f"{root}/behavior/predicted", "text", sample, a.t_ns, a.behavior, "INFO")
        key = entity + "\0outcome"
        if self._live_predicted.get(key) != a.outcome:
            self._live_predicted[key] = a.outcome
            self._row(f"{root}/outcome/predicted", "text", sample, a.t_ns, a.outcome, "INFO")
        if a.kind:
            for name, v in a.kind_scores.items():
                self._row(f"{root}/kind/score/{entity_name(name)}", "scalars", sample, a.t_ns, float(v))
            key = entity + "\0kind"
            if self._live_predicted.get(key) != a.kind:
                self._live_predicted[key] = a.kind
                self._row(f"{root}/kind/predicted", "text", sample, a.t_ns, a.kind, "INFO")

    def close(self) -> None:
        """Send buffered rows, flush (bounded by ``flush_timeout``) and finalise every sink (.rrd footer)."""
        self.flush_rows()
        with self._guard("flush"):
            self.rec.flush(timeout_sec=self.flush_timeout)
        with self._guard("disconnect"):
            self.rec.disconnect()


RERUN_TARGETS = ("save:FILE.rrd", "connect[:URL]", "spawn", "serve-web:PORT")


@dataclass(frozen=True)
class RerunTarget:
    """Where a command logs to Rerun: ``save`` (a file), ``connect`` (a running viewer, by URL),
    ``spawn`` (a native viewer) or ``serve-web`` (the web viewer on 127.0.0.1, by port)."""

    kind: str
    arg: str | None = None

    @classmethod
    def parse(cls, spec: str) -> RerunTarget:
        """From ``--rerun SPEC``; UsageError naming the accepted forms."""
        kind, _, arg = spec.partition(":")
        if kind == "save" and arg:
            return cls("save", arg)
        if kind == "connect":
            return cls("connect", arg or None)
        if kind == "spawn" and not arg:
            return cls("spawn")
        if kind == "serve-web" and arg.isdigit() and 0 < int(arg) < 65536:
            return cls("serve-web", arg)
        raise UsageError(f"--rerun expects one of {', '.join(RERUN_TARGETS)}, not {spec!r}")


def open_stream(
    targets: Sequence[RerunTarget], recording_id: str, blueprint: rrb.Blueprint | None = None
) -> rr.RecordingStream:
    """One RecordingStream that sends to every target (files, viewers by URL, a spawned viewer).
    ``serve-web`` targets are the caller's (they need a file to serve)."""
    rec_ = rr.RecordingStream(APPLICATION_ID, recording_id=recording_id)
    sinks = []
    for t in targets:
        if t.kind == "save":
            try:
                Path(t.arg).parent.mkdir(parents=True, exist_ok=True)
                Path(t.arg).touch()
            except OSError as err:
                raise OutputError(f"{t.arg}: cannot write ({err.strerror or err})") from None
            sinks.append(rr.FileSink(t.arg))
        elif t.kind == "connect":
            sinks.append(rr.GrpcSink(t.arg) if t.arg else rr.GrpcSink())
    if any(t.kind == "spawn" for t in targets):
        sinks.append(rr.GrpcSink(spawn_viewer()))
    if sinks:
        rec_.set_sinks(*sinks, default_blueprint=blueprint)
    return rec_


SPAWN_PORT = 9876
"""The spawned viewer's gRPC port (Rerun's default: a viewer already there is reused)."""
DEFAULT_VIEWER = f"rerun+http://127.0.0.1:{SPAWN_PORT}/proxy"
"""Where ``--rerun connect`` (no URL) and ``spawn`` send: the Rerun SDK's default."""


def viewer_targets(targets: Sequence[RerunTarget]) -> list[RerunTarget]:
    """The targets that are viewers (``connect``, ``spawn``): what they did not take is lost to them."""
    return [t for t in targets if t.kind in ("connect", "spawn")]


def undelivered(viewers: Sequence[RerunTarget], why: str) -> OutputError:
    """The error for viewers that did not take the data (``why``: the sink's first flush failure)."""
    names = " and ".join(
        "the spawned Rerun viewer" if t.kind == "spawn" else f"the Rerun viewer at {t.arg or DEFAULT_VIEWER}"
        for t in viewers
    )
    return OutputError(f"{names} did not get the data: {why} (no viewer listening there, or it went away)")


def spawn_viewer(port: int = SPAWN_PORT) -> str:
    """Start the native viewer shipped in the rerun-sdk wheel (found without the venv on PATH),
    listening on 127.0.0.1 only (``rr.spawn`` binds every interface), unless one already listens
    on ``port``; returns its gRPC URL."""
    import rerun_bindings  # rr.spawn's own launcher, which also takes the viewer's arguments

    try:
        rerun_bindings.spawn(
            port=port,
            executable_path=rerun_binary(),
            extra_args=["--bind", "127.0.0.1"],
            extra_env=[("RERUN_APP_ONLY", "true")],
        )
    except RuntimeError as err:
        raise OutputError(f"cannot spawn the Rerun viewer ({str(err).strip().splitlines()[0]})") from None
    return f"rerun+http://127.0.0.1:{port}/proxy"


def rerun_binary() -> str:
    """The Rerun viewer binary shipped in the rerun-sdk wheel (not the venv's Python wrapper)."""
    import os

    import rerun_cli

    return os.path.join(os.path.dirname(rerun_cli.__file__), "rerun")
