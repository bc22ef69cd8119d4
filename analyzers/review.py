"""``pagstream review``: recordings through the pipeline to Rerun, every run its own entity in one
recording, and the web viewer on 127.0.0.1 for people without a desktop.

One recording holding every run (``robots/<run>/...``) lets the viewer overlay trajectories in
one 3D view and plot runs against each other on one shared timeline; the codemap compares their
grammars at a glance. Recorded runs are logged in columns.
"""

from __future__ import annotations

import hashlib
import logging
import os
import subprocess
import urllib.parse
from collections.abc import Sequence
from dataclasses import dataclass, field

from pagstream.codemap import behavior_palette, codemap_order
from pagstream.errors import PagstreamError
from pagstream.options import Encoding
from pagstream.records import Annotation

from .evaluate import frame_accuracy
from .model_files import check_fit
from .offline import DEFAULT_ENCODING, AnalyzedRun, analyze_recordings, read_recordings
from .processes import free_port, stop, wait_listening
from .rerun_sink import RerunSink, RerunTarget, default_blueprint, entity_name, open_stream, rerun_binary

__all__ = ["ReviewReport", "review", "run_entities", "rerun_binary", "serve_web"]

log = logging.getLogger(__name__)


@dataclass
class ReviewReport:
    runs: list[AnalyzedRun]
    entities: list[str]
    codemap_rows: list[str] = field(default_factory=list)
    warnings: dict[str, int] = field(default_factory=dict)
    finals: list[Annotation | None] = field(default_factory=list)
    frame_accuracy: list[float | None] = field(default_factory=list)
    viewer_error: str = ""  # why the viewers (connect, spawn) did not take the data; "" when they did


def run_entities(runs: Sequence[AnalyzedRun]) -> list[str]:
    """Entity names: the robot name where it is unique among the runs, else the run id; never repeated."""
    robots = [e.run.robot for e in runs]
    out, used = [], set()
    for e in runs:
        base = entity_name(e.run.robot if robots.count(e.run.robot) == 1 else e.run.run_id)
        name, k = base, 2
        while name in used:
            name, k = f"{base}-{k}", k + 1
        used.add(name)
        out.append(name)
    return out


def review(
    paths: Sequence[str | os.PathLike],
    *,
    targets: Sequence[RerunTarget] = (),
    encoding: Encoding = DEFAULT_ENCODING,
    recording_id: str | None = None,
    flush_timeout: float = 5.0,
    models: dict | None = None,
    strict: bool = False,
    ros=None,
) -> ReviewReport:
    """Log every run of the recordings to Rerun (``save``, ``connect`` and ``spawn`` targets); with
    ``models``, warn (or refuse, ``strict``) when the recordings do not fit them."""
    items = read_recordings(list(paths), ros)
    if models:
        check_fit(models, [run for _, run in items], strict=strict)
    runs = analyze_recordings(items, encoding, models=models)
    entities = run_entities(runs)
    rid = recording_id or "review-" + hashlib.sha1("\0".join(e.run.run_id for e in runs).encode()).hexdigest()[:12]
    sink = RerunSink(open_stream(targets, rid, default_blueprint(entities)), flush_timeout=flush_timeout)
    order = codemap_order([e.run.outcome for e in runs], [e.run.source for e in runs], [e.run.run_id for e in runs])
    labels = [f"{runs[i].run.run_id} ({runs[i].run.outcome or '?'})" for i in order]
    sink.log_codemap(labels, [runs[i].grammar.symbol for i in order], encoding.base)
    rep = ReviewReport(runs, entities, labels)
    names = [b for e in runs for _, b in e.run.transitions]
    first = ""
    if models and "behavior" in models:
        names += list(models["behavior"].tracker.states_)
        first = models["behavior"].tracker.first_behavior
    palette = behavior_palette(names)
    for e, ent in zip(runs, entities, strict=True):
        rep.finals.append(e.result.final)
        rep.frame_accuracy.append(frame_accuracy(e.run, e.result, first))
        sink.log_run(ent, e.run, e.result, encoder=e.encoder, base=encoding.base, palette=palette)
    sink.close()
    rep.warnings = dict(sink.warnings)
    if any(t.kind in ("connect", "spawn") for t in targets):
        rep.viewer_error = sink.errors.get("flush", "")
    return rep


def serve_web(rrd: str | os.PathLike, web_port: int, grpc_port: int = 0) -> tuple[subprocess.Popen, str]:
    """Host the web viewer for ``rrd`` on 127.0.0.1 only; returns the process and the URL to open."""
    grpc_port = grpc_port or free_port()
    args = ["--bind", "127.0.0.1", "--serve-web", "--web-viewer-port", str(web_port), "--port", str(grpc_port)]
    proc = subprocess.Popen(
        [rerun_binary(), *args, os.fspath(rrd)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    if not wait_listening(web_port, proc):
        stop(proc)
        raise PagstreamError(f"the Rerun web viewer did not start on 127.0.0.1:{web_port} (port taken?)")
    grpc_url = f"rerun+http://127.0.0.1:{grpc_port}/proxy"
    return proc, f"http://127.0.0.1:{web_port}/?url={urllib.parse.quote(grpc_url, safe='')}"
