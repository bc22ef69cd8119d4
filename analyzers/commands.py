"""The commands that drive the pipeline: ``demo``, ``encode``, ``review``, ``train``, ``evaluate``,
``analyze``, ``status``, ``bench``.

``register(sub, name, summary)`` declares one command's parser (called by ``pagstream.cli``); each
runner imports what only it needs.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
import tempfile
from pathlib import Path

from pagstream import options
from pagstream.errors import InputError, OutputError, PagstreamError, UsageError
from pagstream.recordings import FOLDER as BUNDLED

__all__ = ["register"]


def _models(spec: list[str] | None) -> dict | None:
    """Models named by --model (None: no classifier; empty list: the bundled models)."""
    if spec is None:
        return None
    from .model_files import load_models

    return load_models(spec or None)


def _paths(recordings: list[str]) -> list[Path]:
    from pagstream.recorders.sources import recording_paths

    return recording_paths(recordings)


def _ros(a: argparse.Namespace):
    from pagstream.recorders.ros import RosOptions

    return RosOptions.from_args(a)


def _writable(path: str) -> None:
    """OutputError naming ``path`` now, before the work, when that file could not be written."""
    from pagstream.recorders.outputs import check_file

    check_file(path)


def _whole_rrd(path: str) -> bool:
    """Whether a .rrd file ends with Rerun's footer (the SDK writes files in a thread of its own and
    only logs a failure such as a full disk)."""
    try:
        with open(path, "rb") as f:
            f.seek(max(0, os.path.getsize(path) - 12))
            return f.read()[:8] == b"RRF2FOOT"
    except OSError:
        return False


class _RrdFiles:
    """A ``with`` block's Rerun targets (``targets``), every ``save`` file checked now and written
    under a hidden name, which takes the file's place once Rerun has finished it whole (OutputError
    naming it if not: a file already there is kept): at ``finish``, or at the block's end when it
    ends without an error."""

    def __init__(self, targets: list):
        from pagstream.recorders.outputs import partial_name

        from .rerun_sink import RerunTarget

        self._hidden: dict[str, str] = {}
        for t in targets:
            if t.kind == "save":
                _writable(t.arg)
                self._hidden[t.arg] = str(partial_name(t.arg))
        self.targets = [RerunTarget("save", self._hidden[t.arg]) if t.kind == "save" else t for t in targets]
        self._finished = False

    def __enter__(self) -> _RrdFiles:
        return self

    def finish(self) -> None:
        from pagstream.recorders.outputs import output_error

        if self._finished:
            return
        self._finished = True
        for final, tmp in self._hidden.items():
            if not _whole_rrd(tmp):
                kept = "the file already there is kept" if os.path.exists(final) else "nothing written"
                raise OutputError(f"{final}: Rerun could not write the whole file (see its message above; {kept})")
            try:
                os.replace(tmp, final)
            except OSError as err:
                raise output_error(final, err) from None

    def __exit__(self, exc_type, exc, tb) -> None:
        try:
            if exc_type is None:
                self.finish()
        finally:
            for tmp in self._hidden.values():
                with contextlib.suppress(OSError):
                    os.unlink(tmp)


# -- demo, review, encode -----------------------------------------------------------------------
def demo(a: argparse.Namespace) -> int:
    import numpy as np

    from .rerun_sink import RerunTarget
    from .review import review as log_review

    models = _models(a.model if a.model is not None else [])
    enc = options.encoding(a, models)
    paths = _paths([a.recordings])
    with _RrdFiles([RerunTarget("save", a.output)]) as files:
        rep = log_review(
            paths, targets=files.targets, encoding=enc, recording_id="pagstream-demo", models=models, strict=a.strict,
        )  # fmt: skip
    base, step = enc.base, enc.step
    how = f"{rep.runs[0].encoder}/DCC{base}, step {options.step_text(step)}"
    print(f"{len(rep.runs)} bundled runs, {how}, rolling classifier")
    print(
        f"{'run':<32} {'set':<13} {'outcome':<8} {'predicted':<9} {'behavior':>8} {'dur s':>6} {'symbols':>7}"
        "  per behavior"
    )
    right = 0
    for e, fin, acc in zip(rep.runs, rep.finals, rep.frame_accuracy, strict=True):
        per = " ".join(f"{b[:3]}={len(s)}" for b, _, s in e.segments())
        pred = fin.outcome if fin else "-"
        right += pred == e.run.outcome
        print(
            f"{e.run.run_id:<32} {e.run.source:<13} {e.run.outcome or '?':<8} {pred:<9} "
            f"{'-' if acc is None else f'{acc:.0%}':>8} {e.run.duration_s:6.1f} {e.grammar.symbol.size:7d}  {per}"
        )
    accs = [x for x in rep.frame_accuracy if x is not None]
    print(
        f"outcome right on {right}/{len(rep.runs)} runs; frame-wise behavior accuracy {np.mean(accs):.1%} "
        "(the bundled models were trained on all HIRO dev trials, these included: see pagstream evaluate "
        "for held-out figures)"
    )
    print(f"wrote {a.output} (every run as robots/<run>, plus the codemap); open it with: rerun {a.output}")
    return 0


def _demo_parser(sub, name: str, summary: str) -> None:
    p = sub.add_parser(
        name,
        help=summary,
        description="Run the bundled recordings through the pipeline and the rolling classifier, log them all "
        "to one Rerun file and print a summary per run. Needs no robot and no network.",
        epilog="Example: pagstream demo -o demo.rrd && rerun demo.rrd",
    )
    p.add_argument("--recordings", default=str(BUNDLED), metavar="DIR", help="folder of .mcap runs (default: bundled)")
    p.add_argument("-o", "--output", default="pagstream-demo.rrd", metavar="OUT.rrd", help="Rerun file to write")
    options.models(p, bundled_by_default=True)
    p.set_defaults(run=demo)


def review(a: argparse.Namespace) -> int:
    from .rerun_sink import DEFAULT_VIEWER, RerunTarget, undelivered, viewer_targets
    from .review import review as log_review
    from .review import serve_web

    paths = _paths(a.recordings)
    targets = [RerunTarget.parse(s) for s in a.rerun] + ([RerunTarget("save", a.output)] if a.output else [])
    web = [t for t in targets if t.kind == "serve-web"]
    tmp = tempfile.TemporaryDirectory(prefix="pagstream-review-") if web else None
    if web:
        targets.append(RerunTarget("save", str(Path(tmp.name) / "review.rrd")))
    if not targets:
        targets = [RerunTarget("save", "pagstream-review.rrd")]
    models = _models(a.model)
    enc = options.encoding(a, models)
    with _RrdFiles(targets) as files:
        rep = log_review(paths, targets=files.targets, encoding=enc, models=models, ros=_ros(a), strict=a.strict)
    said = {"save": "wrote {}", "connect": "sent to {}", "spawn": "sent to the spawned viewer"}
    viewers = viewer_targets(targets)
    where = [
        said[t.kind].format(t.arg or DEFAULT_VIEWER)
        for t in targets
        if t.kind in said and t not in web and not (rep.viewer_error and t in viewers)
    ]
    print(f"{len(rep.runs)} runs as entities robots/<run>" + (f"; {', '.join(where)}" if where else ""))
    from .evaluate import encoding_summary, format_encoding_summary

    faults = [{k: v for k, v in e.stats.items() if k not in ("samples", "accepted")} for e in rep.runs]
    symbols = [e.grammar.symbol.size for e in rep.runs]
    print(format_encoding_summary(encoding_summary(faults, enc.step, enc.max_speed, symbols)))
    counted = {k: v for k, v in rep.warnings.items() if not (rep.viewer_error and k == "flush")}  # flush: below
    if counted:
        said = ", ".join(f"{k} {v}" for k, v in sorted(counted.items()))
        print(f"pagstream: warning: Rerun calls that failed (the file may lack them): {said}", file=sys.stderr)
    if rep.viewer_error:
        raise undelivered(viewers, rep.viewer_error)
    if web:
        from .processes import stop

        proc, url = serve_web(targets[-1].arg, int(web[0].arg), a.grpc_port)
        try:
            _wait_for_signal(proc, url)
        finally:
            stop(proc)
            tmp.cleanup()
    return 0


def _wait_for_signal(proc, url: str) -> None:
    """Block until SIGINT/SIGTERM or until the viewer server ends."""
    from pagstream.recorders.commands import stop_event

    done = stop_event()
    print(f"web viewer on 127.0.0.1 only: {url}  (Ctrl-C to stop)", flush=True)
    while not done.wait(0.5) and proc.poll() is None:
        pass


def _review_parser(sub, name: str, summary: str) -> None:
    p = sub.add_parser(
        name,
        help=summary,
        description="Log recordings to Rerun: every run is an entity robots/<run> of one recording, on the "
        "timelines 'time' (sample timestamp) and 'sample' (pose sequence number), with the codemap (one row "
        "per run, successes first). Without -o or --rerun it writes pagstream-review.rrd.",
        epilog="Example: pagstream review recordings/*.mcap -o review.rrd --encoder ff --base 19; "
        "pagstream review recordings/ --model --rerun serve-web:9090",
    )
    options.recordings(p)
    p.add_argument("-o", "--output", metavar="OUT.rrd", help="write a Rerun file (same as --rerun save:OUT.rrd)")
    options.rerun(p, live=False)
    p.add_argument("--grpc-port", type=int, default=0, metavar="PORT", help="gRPC port for serve-web (default: free)")
    options.deprecated(p, "--connect", "connect:{}")
    options.deprecated(p, "--spawn", "spawn", takes_value=False)
    options.deprecated(p, "--serve-web", "serve-web:{}")
    options.models(p, bundled_by_default=False)
    options.encoder(p)
    options.ros(p)
    p.set_defaults(run=review)


def encode(a: argparse.Namespace) -> int:
    from .offline import analyze_recordings, encoded_to_json, format_encoded, write_with_grammar

    paths = _paths(a.recordings)
    if a.output and len(paths) != 1:
        raise UsageError("-o/--output takes exactly one input recording")
    if a.output:
        _writable(a.output)
    encoded = analyze_recordings(paths, options.encoding(a, None), ros=_ros(a))
    if a.json:
        print(json.dumps([encoded_to_json(e) for e in encoded]))
    else:
        print("\n".join(format_encoded(e) for e in encoded))
    if a.output:
        if len(encoded) != 1:
            raise UsageError(f"{paths[0]}: -o supports one-robot recordings; this one has {len(encoded)}")
        counts = write_with_grammar(encoded[0], a.output)
        print(f"wrote {a.output}: {sum(counts.values())} messages on {len(counts)} topics", file=sys.stderr)
    return 0


def _encode_parser(sub, name: str, summary: str) -> None:
    p = sub.add_parser(
        name,
        help=summary,
        description="Encode each run's position curve and print the grammar of every behavior segment "
        "(segments come from the transition stream).",
        epilog="Example: pagstream encode run.mcap --encoder aff --base 19 --step 0.001 -o run-grammar.mcap",
    )
    options.recordings(p)
    options.encoder(p)
    p.add_argument("--json", action="store_true", help="one JSON array on stdout, one object per run")
    options.ros(p)
    p.add_argument(
        "-o", "--output", metavar="OUT.mcap", help="write a copy of the recording with /pag/<robot>/grammar added"
    )
    p.set_defaults(run=encode)


# -- train, evaluate ----------------------------------------------------------------------------
def train(a: argparse.Namespace) -> int:
    from pagstream.progress import bar
    from pagstream.recorders.sources import read_runs
    from pagstream.task import Task
    from pagstream.training import expected_fit_warnings, fit_kind, fit_task

    from .evaluate import label_runs
    from .model_files import save_model

    paths = _paths(a.recordings)
    _writable(a.output)  # before the training, not after it
    raw = [r for p in bar(paths, desc="reading", unit="file") for r in read_runs(p)]
    task = Task.from_runs(raw, step=a.step, max_speed=a.max_speed)
    runs = label_runs(raw, a.encoder, a.base, task.step, task.max_speed)
    _has_labels(runs, a.task, a.recordings)
    with expected_fit_warnings():
        try:
            if a.task == "kind":
                model = fit_kind(
                    runs, encoder=a.encoder.upper(), base=a.base, step=task.step, max_speed=task.max_speed,
                    wrench=a.kind_wrench,
                )  # fmt: skip
            else:
                model = fit_task(
                    runs, a.task, encoder=a.encoder.upper(), base=a.base, step=task.step, max_speed=task.max_speed,
                    tune=not a.no_tune, progress=True,
                )  # fmt: skip
        except InputError as err:
            raise InputError(f"{', '.join(a.recordings)}: {err}") from None
    meta = save_model(model, a.output)
    how = "given" if a.step else "chosen from the recordings"
    print(
        f"wrote {a.output}: {a.task} model on {model.n_samples} samples from {len(runs)} runs, "
        f"classes {', '.join(model.classes)}, params {meta['params'] or 'default'}; "
        f"step {options.step_text(task.step)} ({how}), jumps above {task.max_speed:.3g} m/s "
        f"or {task.max_jump:.3g} m in one sample"
    )
    return 0


_LABELS = {
    "behavior": "behavior transitions (a /pag/<robot>/transition stream)",
    "outcome": "an outcome (pag.run metadata or a /pag/<robot>/outcome message)",
    "kind": "a failure kind (failed runs with a kind in their pag.run metadata)",
}


def _has_labels(runs: list, task: str, named: list[str]) -> None:
    """InputError naming the recordings when none of their runs carries ``task``'s labels."""
    from pagstream.dataset import task_samples

    if not task_samples(runs, task):
        raise InputError(
            f"{', '.join(named)}: none of the {len(runs)} runs has {_LABELS[task]}: nothing to learn {task} from"
        )


def _train_parser(sub, name: str, summary: str) -> None:
    p = sub.add_parser(
        name,
        help=summary,
        description="Train one task's model on the recordings' grammars (hyper-parameters by cross-validation "
        "on these recordings only) and write it as a safe model file (zip of JSON metadata and a skops archive; "
        "loading it never runs code). behavior: per segment (needs transitions), also the online tracker; "
        "outcome: per run, also the online prefix scorer; kind: per failed run (e.g. +x-y+r).",
        epilog="Example: pagstream train recordings/ --task outcome -o models/outcome.pagmodel",
    )
    options.recordings(p)
    p.add_argument("--task", required=True, choices=["behavior", "outcome", "kind"])
    p.add_argument("-o", "--output", required=True, metavar="MODEL", help="model file to write (.pagmodel)")
    p.add_argument("--no-tune", action="store_true", help="keep default hyper-parameters (no inner CV)")
    p.add_argument(
        "--kind-wrench", action="store_true", help="kind: use the wrench features too (default: off, see the README)"
    )
    options.encoder(p, training=True)
    p.set_defaults(run=train)


def _ks(text: str) -> list[int]:
    """``2-20`` or ``2,5,10`` -> list of k."""
    try:
        if "-" in text:
            lo, hi = (int(x) for x in text.split("-"))
            return list(range(lo, hi + 1))
        return [int(x) for x in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a range like 2-20 or a list like 2,5,10, not {text!r}") from None


def _protocol(a: argparse.Namespace, paths: list[Path]) -> dict:
    """``evaluate --protocol paper``: the runs encoded as ``train`` on all of them would (unit step
    and jump speed chosen from them unless given: one choice, every fold's grammars are cut from
    the same encoding), then the table."""
    from pagstream.recorders.sources import read_runs
    from pagstream.task import Task

    from . import evaluate as ev

    ks = [2, 5, 10] if a.quick else a.ks
    repeats = 3 if a.quick else a.repeats
    raw = [r for p in paths for r in read_runs(p)]
    task = Task.from_runs(raw, step=a.step, max_speed=a.max_speed)
    by_enc = {e: ev.label_runs(raw, e, a.base, task.step, task.max_speed) for e in a.encoders.split(",")}
    runs = next(iter(by_enc.values()))
    faults, symbols = [lr.faults for lr in runs], [lr.grammar.symbol.size for lr in runs]
    how = _chosen(a, "from all the recordings")
    encoding = ev.encoding_summary(faults, task.step, task.max_speed, symbols, how)
    rows = ev.protocol(by_enc, base=a.base, ks=ks, repeats=repeats, progress=not a.json, n_jobs=a.jobs)
    if not a.json:
        print(f"paper protocol: k-fold CV for k in {ks[0]}..{ks[-1]} ({len(ks)} values), {repeats} shuffles each")
        print(ev.format_encoding_summary(encoding))
        print(ev.format_protocol(rows))
    return {"ks": list(ks), "repeats": repeats, "paper": ev.PAPER, "rows": rows, "encoding": encoding}


def _model_scores(a: argparse.Namespace, models: dict, runs: list) -> dict:
    from . import evaluate as ev

    out = {}
    for task, m in models.items():
        try:
            res = ev.evaluate_model(m, runs)
        except PagstreamError as err:
            res = {"error": str(err)}
        out[task] = res
        if "error" in res:
            print(f"pagstream: warning: {task} model not evaluated: {res['error']}", file=sys.stderr)
        elif not a.json:
            print(ev.format_model_scores(task, res))
    if out and all("error" in r for r in out.values()):
        raise InputError(
            f"{', '.join(a.recordings)}: no model could be evaluated on these recordings (see the warnings)"
        )
    return out


def _kind_report(a: argparse.Namespace, paths: list[Path]) -> dict:
    """``evaluate --kind``: the runs encoded as ``train`` would (unit step and jump speed chosen
    from them unless given), then the kind report."""
    from pagstream.recorders.sources import read_runs
    from pagstream.task import Task

    from . import evaluate as ev

    raw = [r for p in paths for r in read_runs(p)]
    task = Task.from_runs(raw, step=a.step, max_speed=a.max_speed)
    runs = ev.label_runs(raw, a.encoders.split(",")[-1], a.base, task.step, task.max_speed)
    _has_labels(runs, "kind", a.recordings)
    rep = ev.kind_report(
        runs, base=a.base, max_speed=task.max_speed, max_jump=task.max_jump, repeats=a.kind_repeats, n_jobs=a.jobs
    )
    if not a.json:
        print(ev.format_kind_report(rep))
    return rep


def _encoding_report(a: argparse.Namespace, out: dict, runs, enc) -> None:
    """``out["encoding"]``: what the encoding did to the runs (printed unless ``--json``)."""
    from . import evaluate as ev

    faults, symbols = [lr.faults for lr in runs], [lr.grammar.symbol.size for lr in runs]
    out["encoding"] = ev.encoding_summary(faults, enc.step, enc.max_speed, symbols)
    if not a.json:
        print(ev.format_encoding_summary(out["encoding"]))


def _chosen(a: argparse.Namespace, where: str) -> str:
    """How the step and jump speed of an encoding line were set: given, or chosen ``where`` as
    ``train`` chooses them."""
    given = [n for n, v in (("step", a.step), ("jump speed", a.max_speed)) if v]
    if len(given) == 2:
        return "step and jump speed given"
    chosen = " and ".join(n for n in ("step", "jump speed") if n not in given)
    return f"{chosen} chosen {where}, as train does" + (f"; {given[0]} given" if given else "")


def evaluate(a: argparse.Namespace) -> int:
    from pagstream.training import expected_fit_warnings

    from . import evaluate as ev

    paths = _paths(a.recordings)
    if a.plots:
        from pagstream.recorders.outputs import check_folder

        check_folder(a.plots)  # before the evaluation, not after it
    out: dict = {}
    enc = options.encoding(a, None)  # the codemap's encoding: the models' own when --model is given
    with expected_fit_warnings():
        if a.protocol == "paper":
            out["protocol"] = _protocol(a, paths)
        if a.kind:
            out["kind"] = _kind_report(a, paths)
        if a.online and a.cv:
            enc = options.encoding(a, None)._replace(encoder=a.encoders.split(",")[-1])
            runs = ev.load_labelled(paths, *enc)
            if not 2 <= a.cv <= len(runs):
                raise UsageError(
                    f"--cv {a.cv}: folds must be 2 to {len(runs)} (the distinct runs given)"
                    if len(runs) >= 2
                    else f"--cv: cross-validation needs 2 distinct runs or more; {', '.join(a.recordings)}: {len(runs)}"
                )
            out["online_cv"] = ev.cross_validated_online(
                runs, encoder=enc.encoder, base=enc.base, step=a.step, max_speed=a.max_speed, folds=a.cv
            )
            out["encoding"] = {**out["online_cv"].pop("encoding"), "how": _chosen(a, "from each fold's training runs")}
            if not a.json:
                print(ev.format_encoding_summary(out["encoding"]))
                print(ev.format_online(out["online_cv"]))
        elif a.model is not None or a.online:
            from .model_files import check_fit

            models = _models(a.model or [])
            enc = options.encoding(a, models)
            runs = ev.load_labelled(paths, *enc)
            check_fit(models, [lr.run for lr in runs], strict=a.strict)
            _encoding_report(a, out, runs, enc)
            if a.model is not None:
                out["models"] = _model_scores(a, models, runs)
            if a.online:
                out["online"] = ev.online_metrics(models, runs)
                if not a.json:
                    print(ev.format_online(out["online"]))
    if a.plots:
        from .plots import evaluation_plots

        out["plots"] = [str(p) for p in evaluation_plots(paths, out, Path(a.plots), enc)]
        if not a.json:
            print("wrote " + ", ".join(out["plots"]))
    if not out:
        raise UsageError("nothing to do: give --protocol paper, --model MODEL, --online, --kind and/or --plots DIR")
    if a.json:
        print(json.dumps(out))
    return 0


def _evaluate_parser(sub, name: str, summary: str) -> None:
    p = sub.add_parser(
        name,
        help=summary,
        description="--protocol paper: k-fold cross-validation for every k (default 2..20), 10 shuffles each, "
        "average/min/max accuracy, for FF and AFF, the paper's alignments and kernels, our methods and a "
        "length-only baseline, on every data set the recordings form (C real successes, B simulated failures, "
        "F real failures, and unions). --model: accuracy, balanced accuracy and confusion matrix of model files "
        "(or a folder of them) on these recordings. --online: the rolling classifier (no transitions used): "
        "frame-wise behavior accuracy, transition delays, final outcome, failure lead time and false alarms.",
        epilog="Example: pagstream evaluate imported/ --protocol paper --quick; "
        "pagstream evaluate held-out/ --model recordings/models --online",
    )
    options.recordings(p)
    p.add_argument("--protocol", choices=["paper"], help="run the paper's cross-validation protocol")
    options.models(p, bundled_by_default=False)
    p.add_argument("--online", action="store_true", help="online metrics of the rolling classifier")
    p.add_argument(
        "--kind",
        action="store_true",
        help="failure-kind report on the failed runs with a kind: stratified 5-fold CV (--kind-repeats), per-axis "
        "sign accuracy, majority and duration-only baselines, ablations (no timing, wrench, no grammar), a held-out "
        "split and how early (runs cut at fixed times and at each behavior boundary)",
    )
    p.add_argument("--kind-repeats", type=int, default=5, metavar="N", help="CV repeats of --kind (default: 5)")
    p.add_argument(
        "--cv", type=int, metavar="FOLDS", help="with --online: train on the other folds' runs instead of model files"
    )
    p.add_argument(
        "--ks", type=_ks, default=list(range(2, 21)), metavar="K", help="fold counts, e.g. 2-20 (default) or 2,5,10"
    )
    p.add_argument("--repeats", type=int, default=10, help="shuffled repeats per k (default: 10)")
    p.add_argument("--encoders", default="ff,aff", help="comma-separated encoders for the protocol (default: ff,aff)")
    p.add_argument("--quick", action="store_true", help="k in 2,5,10 with 3 repeats")
    p.add_argument("--jobs", type=int, default=1, help="processes for the protocol (default: 1)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument(
        "--plots", metavar="DIR", help="write PNGs: codemap, confusion matrices (--model), accuracy vs k (--protocol)"
    )
    options.encoder(p, policy=False)
    p.set_defaults(run=evaluate)


# -- analyze, bench -----------------------------------------------------------------------------
def analyze(a: argparse.Namespace) -> int:
    import time

    from pagstream.progress import status

    t0 = time.monotonic()
    status(f"loading models ({', '.join(a.model) if a.model else 'the bundled ones'}) …")
    from .live import serve

    if a.ros2:
        from pagstream.recorders.rmw_zenoh import Ros2Input, session_defaults

        if a.mcap:
            raise UsageError("--ros2 reads live ROS 2 topics; --mcap reads files (give one of them)")
        Ros2Input.from_args(a)  # its options are checked before any network traffic
        session_defaults(a)
    models = _models(a.model if a.model is not None else [])
    status(f"loaded the {', '.join(sorted(models or {}))} models in {time.monotonic() - t0:.1f} s; starting")
    if not a.rerun:
        return serve(a, models, options.encoding(a, models))
    from .rerun_sink import RerunTarget

    with _RrdFiles([RerunTarget.parse(s) for s in a.rerun]) as files:  # an .rrd appears only whole
        a.rerun = [f"{t.kind}:{t.arg}" if t.arg else t.kind for t in files.targets]
        return serve(a, models, options.encoding(a, models), files.finish)


def _placement(p: argparse.ArgumentParser) -> None:
    """``--shard`` (static) or ``--group`` (elastic, with ``--settle``): which robots an analyzer serves."""
    placement = p.add_mutually_exclusive_group()
    placement.add_argument(
        "--shard", metavar="I/N", help="static placement: serve only robots whose stable hash falls in shard I of N"
    )
    placement.add_argument(
        "--group",
        metavar="NAME",
        help="elastic placement: join analyzer group NAME (zenoh liveliness); each robot is served by exactly one "
        "live member (rendezvous hashing) and moves to the others when its member leaves or dies",
    )
    p.add_argument(
        "--settle",
        type=float,
        default=0.5,
        metavar="S",
        help="with --group: serve a robot only once the group view has named this member its owner for S seconds "
        "(the hand-off rule that keeps two members from serving one robot; default 0.5)",
    )


def _analyze_parser(sub, name: str, summary: str) -> None:
    p = sub.add_parser(
        name,
        help=summary,
        description="Per robot, a streaming encoder and the rolling classifier. Publishes pag/<robot>/grammar "
        "and pag/<robot>/annotation; a run closes when its outcome arrives or after --idle seconds of silence "
        '(then a final annotation, "final": true), and the robot\'s state is then dropped (its counters go to '
        "the totals). Bad messages are counted, logged once per robot and kind, and skipped. Messages that "
        "carry replay's sequence numbers are counted per robot (received, lost: gaps it can see). Once ready it "
        "holds the liveliness token pag/@analyzers/<zid> and answers pag/@analyzers/<zid>/received (what "
        "replay --expect waits for and asks). Prints its counters as JSON at exit.",
        epilog="Example: pagstream analyze --listen tcp/127.0.0.1:7447 --rerun save:live.rrd --record out.mcap",
    )
    p.add_argument("--mcap", nargs="+", metavar="REC", help="read recordings instead of zenoh")
    p.add_argument(
        "--robot", metavar="NAME", help="with --mcap: robot name(s) as in replay; with --ros2: the one robot's name"
    )
    options.models(p, bundled_by_default=True)
    options.rerun(p, live=True)
    p.add_argument("--record", metavar="OUT.mcap", help="write inputs and outputs to MCAP")
    from .foxglove_sink import DEFAULT_ADDRESS

    p.add_argument(
        "--foxglove",
        nargs="?",
        const=DEFAULT_ADDRESS,
        metavar="[HOST:]PORT",
        help="serve inputs and outputs live over Foxglove's WebSocket protocol, on 127.0.0.1 unless a host is "
        f"given (no value: {DEFAULT_ADDRESS}; needs pip install 'pagstream[foxglove]')",
    )
    p.add_argument("--robots", metavar="PATTERN", help="robot names to serve, a key-expression chunk (e.g. 'cell1-*')")
    _placement(p)
    p.add_argument(
        "--idle",
        type=float,
        default=5.0,
        metavar="S",
        help="close a robot's run after S seconds of silence and drop its state (default 5)",
    )
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    p.add_argument(
        "--stats",
        type=float,
        metavar="S",
        help="print counters to stderr every S seconds; above 50 robots: totals and the 10 robots with the most "
        "refused or lost messages",
    )
    p.add_argument(
        "--stats-all", action="store_true", help="the counters printed at exit list every robot, however many"
    )
    options.encoder(p)
    options.ros(p)
    options.ros2(
        p,
        "subscribe to the ROS 2 topics --pose-topic (in any namespace: the robot is --robot, else the namespace, "
        "else the publishing node) and --transition-topic on rmw_zenoh's keys, and publish /<robot>/pag/grammar "
        "and /<robot>/pag/annotation (std_msgs/msg/String) there too; exit 3 when sequence numbers show losses",
    )
    options.zenoh(p)
    p.set_defaults(run=analyze)


def status(a: argparse.Namespace) -> int:
    from pagstream.recorders.zenoh_io import session_for

    from .group import fleet_status, format_status

    with session_for(a) as session:
        st = fleet_status(session, timeout=a.timeout)
    if a.group:
        st["groups"] = {k: v for k, v in st["groups"].items() if k == a.group}
        st["analyzers"] = [z for z in st["analyzers"] if z in st["groups"].get(a.group, [])]
    print(json.dumps(st) if a.json else format_status(st))
    return 0


def _status_parser(sub, name: str, summary: str) -> None:
    p = sub.add_parser(
        name,
        help=summary,
        description="Ask the live analyzers (liveliness tokens pag/@analyzers/<zid>, groups pag/@groups/<NAME>/<zid>) "
        "which robots each serves (queryable pag/@analyzers/<zid>/status): per group, its members and their robots; "
        "then the analyzers outside any group.",
        epilog="Example: pagstream status --mode client --connect tcp/127.0.0.1:7447 --group cell1",
    )
    p.add_argument("--group", metavar="NAME", help="only this group's members")
    p.add_argument("--timeout", type=float, default=2.0, metavar="S", help="seconds to wait for answers (default 2)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    options.zenoh(p)
    p.set_defaults(run=status)


def bench(a: argparse.Namespace) -> int:
    from pagstream.progress import bar

    from . import bench as b

    if a.fleet:
        res = b.bench_fleet(_paths(a.recordings or [str(BUNDLED)]), robots=a.fleet, batch=a.batch)
        print(json.dumps(res) if a.json else b.format_fleet(res))
        return 0

    if a.hiro:
        from pagstream.recorders.hiro import find_trials, read_trial

        runs = [read_trial(d)[0] for d in find_trials(a.hiro)]
        what = f"HIRO trial folders under {', '.join(a.hiro)}"
    else:
        from pagstream.recorders.sources import read_runs

        runs = [r for p in _paths(a.recordings or [str(BUNDLED)]) for r in read_runs(p)]
        what = "recordings " + ", ".join(a.recordings or [str(BUNDLED)])
    total = 200_000 if a.quick else 1_000_000
    parts = {
        "encoders": lambda: b.bench_encoders([r.xyz for r in runs], a.base, quick=a.quick),
        "rerun sink": lambda: b.bench_rerun(runs, a.base, quick=a.quick),
        "rolling classifier": lambda: b.bench_rolling(runs, quick=a.quick),
        "training": lambda: b.bench_training(runs, quick=a.quick),
        "live path over zenoh": lambda: b.bench_live(
            _paths(a.recordings or [str(BUNDLED)]),
            robots=a.robots,
            batch=a.batch,
            rounds=2 if a.quick else 5,
            models=a.live_model,
        ),
        "memory": lambda: b.bench_memory(max(runs, key=lambda r: r.t.size), total=total, first=total // 10),
    }
    chosen = [k for k in parts if (k != "live path over zenoh" or a.live) and (k != "memory" or a.memory)]
    res = {"input": what}
    with bar(desc="bench", unit="part", total=len(chosen)) as done:
        for name in chosen:
            done.set_postfix_str(name)
            res.update(parts[name]())
            done.update()
    if a.json:
        print(json.dumps(res))
        return 0
    print(f"input: {what}")
    print(b.format_bench(res))
    print(b.format_rerun(res))
    print(b.format_rolling(res))
    print(b.format_training(res))
    if a.live:
        print(b.format_live(res))
    if a.memory:
        print(b.format_memory(res))
    return 0


def _bench_parser(sub, name: str, summary: str) -> None:
    p = sub.add_parser(
        name,
        help=summary,
        description="Measure encoder throughput (samples/s on one core) against the floor: the numpy work "
        "no encoder can avoid (arc-length resampling, one projection, argmax), measured in the same run; "
        "the Rerun sink, the rolling classifier and training a behavior model against encoding the same runs; "
        "optionally the live path "
        "over zenoh on 127.0.0.1 against raw zenoh, and memory growth.",
        epilog="Example: pagstream bench --hiro ../shared/data/hiro --json",
    )
    options.recordings(p, required=False)
    p.add_argument("--hiro", nargs="+", metavar="DIR", help="read HIRO trial folders directly instead")
    p.add_argument("--base", type=int, choices=[7, 19, 91], default=19, help="DCC alphabet size (default: 19)")
    p.add_argument("--quick", action="store_true", help="fewer repeats (noisier)")
    p.add_argument("--live", action="store_true", help="also the live path over zenoh on 127.0.0.1")
    p.add_argument("--robots", type=int, default=20, help="robots for --live (default: 20)")
    p.add_argument(
        "--batch", type=int, default=10, metavar="N", help="poses per message for the batched --live and --fleet runs"
    )
    p.add_argument(
        "--live-model",
        nargs="+",
        metavar="MODEL",
        help="the --live analyzer's model files (default: the bundled ones; e.g. behavior and outcome only, to "
        "measure the live path without the kind model)",
    )
    p.add_argument("--memory", action="store_true", help="also resident memory after 100k vs 1M poses")
    p.add_argument(
        "--fleet",
        type=int,
        nargs="?",
        const=200,
        metavar="ROBOTS",
        help="instead: an analyzer group on 127.0.0.1, ROBOTS robots (default 200) at their recorded rate (200 Hz) "
        "through a router into two members, against one member on the same replay (1 pose per message, then "
        "--batch)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(run=bench)


_PARSERS = {
    "demo": _demo_parser,
    "review": _review_parser,
    "encode": _encode_parser,
    "train": _train_parser,
    "evaluate": _evaluate_parser,
    "analyze": _analyze_parser,
    "status": _status_parser,
    "bench": _bench_parser,
}


def register(sub, name: str, summary: str) -> None:
    """Declare command ``name``'s parser on the subparsers ``sub``."""
    _PARSERS[name](sub, name, summary)
