"""The ``pagstream`` command line. Adapters are imported inside each command, never at start-up."""

from __future__ import annotations

import argparse
import json
import logging
import sys
from collections.abc import Sequence
from pathlib import Path

from . import __version__
from .encoders import DEFAULT_STEP
from .errors import PagstreamError

REPO = Path(__file__).resolve().parents[1]
BUNDLED = REPO / "recordings"

log = logging.getLogger("pagstream")


def _recordings(paths: Sequence[str]) -> list[Path]:
    """MCAP files named directly or found in named folders, in name order."""
    from .errors import InputError

    out: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            found = sorted(p.glob("*.mcap"))
            if not found:
                raise InputError(f"{p}: no .mcap recordings in this folder")
            out.extend(found)
        elif p.exists():
            out.append(p)
        else:
            raise InputError(f"{p}: no such file")
    return out


def _encoder_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--encoder", choices=["aff", "ff"], default="aff", help="frame policy (default: aff)")
    p.add_argument("--base", type=int, choices=[7, 19, 91], default=19, help="DCC alphabet size (default: 19)")
    p.add_argument(
        "--step",
        type=float,
        default=DEFAULT_STEP,
        metavar="M",
        help=f"unit step of arc length in metres (default: {DEFAULT_STEP:g} = 1 mm)",
    )


def _ros_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("ROS 2 bags (read directly)")
    g.add_argument(
        "--pose-topic", metavar="T", help="PoseStamped, TransformStamped or TFMessage topic (default: the only one)"
    )
    g.add_argument("--frame", metavar="F", help="child frame to follow on a TF topic")
    g.add_argument("--transition-topic", metavar="T", help="std_msgs/msg/String topic: the behavior that starts")


def _ros(a: argparse.Namespace):
    from recorders.ros import RosOptions

    return RosOptions(
        pose_topic=getattr(a, "pose_topic", None),
        frame=getattr(a, "frame", None),
        transition_topic=getattr(a, "transition_topic", None),
        robot=getattr(a, "ros_robot", None),
        outcome=getattr(a, "outcome", None),
    )


def cmd_import_ros(a: argparse.Namespace) -> int:
    from recorders.mcap_io import write_run
    from recorders.ros import ros_run

    out = Path(a.output)
    out.mkdir(parents=True, exist_ok=True)
    errors = 0
    for bag in a.bags:
        try:
            run = ros_run(bag, _ros(a))
        except PagstreamError as err:
            print(f"pagstream: error: {err}", file=sys.stderr)
            errors += 1
            continue
        dest = out / f"{run.run_id}.mcap"
        write_run(run, dest)
        print(f"{bag} -> {dest}: {run.t.size} poses, {len(run.transitions)} transitions, robot {run.robot}")
    return 2 if errors else 0


def cmd_encode(a: argparse.Namespace) -> int:
    from analyzers.offline import encode_runs, encoded_to_json, format_encoded, write_with_grammar

    paths = _recordings(a.recordings)
    if a.output and len(paths) != 1:
        raise PagstreamError("-o/--output takes exactly one input recording")
    encoded = encode_runs(paths, a.encoder, a.base, a.step, _ros(a))
    if a.json:
        print(json.dumps([encoded_to_json(e) for e in encoded]))
    else:
        print("\n".join(format_encoded(e) for e in encoded))
    if a.output:
        if len(encoded) != 1:
            raise PagstreamError(f"{paths[0]}: -o supports one-robot recordings; this one has {len(encoded)}")
        counts = write_with_grammar(encoded[0], a.output)
        print(f"wrote {a.output}: {sum(counts.values())} messages on {len(counts)} topics", file=sys.stderr)
    return 0


def cmd_import_hiro(a: argparse.Namespace) -> int:
    from recorders.hiro import import_trials

    report = import_trials(a.dirs, a.output, outcome=a.outcome, progress=not a.quiet)
    for w in report.warnings:
        log.warning("%s", w)
    for e in report.errors:
        print(f"pagstream: error: {e}", file=sys.stderr)
    sets = ", ".join(f"{k} {v}" for k, v in sorted(report.by_source.items()))
    print(
        f"imported {len(report.written)} trials ({sets or 'none'}), {report.samples:,} poses, into {a.output}; "
        f"{len(report.warnings)} warnings, {len(report.errors)} errors"
    )
    return 2 if report.errors else 0


def _wait_for_signal(proc, url: str) -> None:
    """Block until SIGINT/SIGTERM (or the viewer server ends), then stop the server we started."""
    import signal
    import threading

    from analyzers.review import stop

    done = threading.Event()
    old = {s: signal.signal(s, lambda *_: done.set()) for s in (signal.SIGINT, signal.SIGTERM)}
    print(f"web viewer on 127.0.0.1 only: {url}  (Ctrl-C to stop)", flush=True)
    try:
        while not done.wait(0.5) and proc.poll() is None:
            pass
    finally:
        stop(proc)
        for s, h in old.items():
            signal.signal(s, h)


def cmd_review(a: argparse.Namespace) -> int:
    import tempfile

    from analyzers.review import review, serve_web

    paths = _recordings(a.recordings)
    output = a.output
    tmp = None
    if output is None and (a.serve_web or not (a.connect or a.spawn)):
        if a.serve_web:
            tmp = tempfile.TemporaryDirectory(prefix="pagstream-review-")
            output = str(Path(tmp.name) / "review.rrd")
        else:
            output = "pagstream-review.rrd"
    models = _models(a.model)
    if models:
        from analyzers.model_files import model_encoding

        a.encoder, a.base, a.step = model_encoding(models)
    rep = review(
        paths,
        output=output,
        connect=a.connect,
        spawn=a.spawn,
        encoder=a.encoder,
        base=a.base,
        step=a.step,
        models=models,
        ros=_ros(a),
    )
    where = ", ".join(x for x in (a.output and f"wrote {a.output}", a.connect and f"sent to {a.connect}") if x)
    if output and not a.output and not tmp:
        where = f"wrote {output}"
    print(f"{len(rep.runs)} runs as entities robots/<run>; {where or 'to the spawned viewer'}")
    if rep.warnings:
        print(f"rerun warnings: {rep.warnings}", file=sys.stderr)
    if a.output and not a.serve_web:
        print(f"open it with: rerun {a.output}")
    if a.serve_web:
        proc, url = serve_web(output, a.serve_web, a.grpc_port)
        try:
            _wait_for_signal(proc, url)
        finally:
            if tmp:
                tmp.cleanup()
    return 0


def _models(spec: list[str] | None) -> dict | None:
    """Models named by --model (None: no classifier; empty list: the bundled models)."""
    if spec is None:
        return None
    from analyzers.model_files import load_models

    return load_models(spec or None)


def cmd_demo(a: argparse.Namespace) -> int:
    import warnings

    import numpy as np

    from analyzers.review import review

    paths = _recordings([a.recordings])
    models = _models(a.model if a.model is not None else [])
    from analyzers.model_files import model_encoding

    a.encoder, a.base, a.step = model_encoding(models)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rep = review(
            paths,
            output=a.output,
            encoder=a.encoder,
            base=a.base,
            step=a.step,
            recording_id="pagstream-demo",
            models=models,
        )
    encoded = rep.runs
    print(
        f"{len(encoded)} bundled runs, {encoded[0].encoder}/DCC{a.base}, step {a.step * 1000:g} mm, rolling classifier"
    )
    print(
        f"{'run':<32} {'set':<13} {'outcome':<8} {'predicted':<9} {'behavior':>8} {'dur s':>6} {'symbols':>7}"
        "  per behavior"
    )
    right = 0
    for e, fin, acc in zip(encoded, rep.finals, rep.frame_accuracy, strict=True):
        per = " ".join(f"{b[:3]}={len(s)}" for b, _, s in e.segments())
        pred = fin["outcome"] if fin else "-"
        right += pred == e.run.outcome
        print(
            f"{e.run.run_id:<32} {e.run.source:<13} {e.run.outcome or '?':<8} {pred:<9} "
            f"{'-' if acc is None else f'{acc:.0%}':>8} {e.run.duration_s:6.1f} {e.grammar.symbol.size:7d}  {per}"
        )
    accs = [x for x in rep.frame_accuracy if x is not None]
    print(
        f"outcome right on {right}/{len(encoded)} runs; frame-wise behavior accuracy {np.mean(accs):.1%} "
        "(the bundled model was trained on these runs: see pagstream evaluate for held-out figures)"
    )
    print(f"wrote {a.output} (every run as robots/<run>, plus the codemap); open it with: rerun {a.output}")
    return 0


def cmd_bench(a: argparse.Namespace) -> int:
    from analyzers.bench import bench_encoders, bench_rerun, bench_rolling, format_bench, format_rerun, format_rolling

    if a.hiro:
        from recorders.hiro import find_trials, read_trial

        runs = [read_trial(d)[0] for d in find_trials(a.hiro)]
        what = f"HIRO trial folders under {', '.join(a.hiro)}"
    else:
        from recorders.mcap_io import read_runs

        runs = [r for p in _recordings(a.recordings or [str(BUNDLED)]) for r in read_runs(p)]
        what = "recordings " + ", ".join(a.recordings or [str(BUNDLED)])
    res = bench_encoders([r.xyz for r in runs], a.base, quick=a.quick)
    res.update(bench_rerun(runs, a.base, quick=a.quick))
    res.update(bench_rolling(runs, quick=a.quick))
    res["input"] = what
    if a.live:
        import warnings

        from analyzers.bench import bench_live

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            res.update(bench_live(_recordings(a.recordings or [str(BUNDLED)]), robots=a.robots, batch=a.batch))
    if a.memory:
        from analyzers.bench import bench_memory

        total = 200_000 if a.quick else 1_000_000
        res.update(bench_memory(max(runs, key=lambda r: r.t.size), total=total, first=total // 10))
    if a.json:
        print(json.dumps(res))
    else:
        print(f"input: {what}")
        print(format_bench(res))
        print(format_rerun(res))
        print(format_rolling(res))
        if a.live:
            for tag, what in (("live", "1 pose"), ("batched", f"{res['live_batch']} poses")):
                print(
                    f"  live path, {res['live_robots']} robots at --rate 0, {what} per message, one analyzer:"
                    f" {res[f'{tag}_poses_per_s']:,.0f} poses/s, lost {res[f'{tag}_lost']}"
                    f" = {res[f'{tag}_vs_raw_zenoh']:.0%} of the raw zenoh rate of the same messages"
                    f" ({res[f'{tag}_raw_poses_per_s']:,.0f} poses/s);"
                    f" publish->grammar p50 {res[f'{tag}_latency_ms_p50']:.1f} ms,"
                    f" p99 {res[f'{tag}_latency_ms_p99']:.1f} ms (queueing)"
                )
            print(
                f"  live path paced at {res['paced_target_poses_per_s']:,.0f} poses/s (1 pose per message):"
                f" {res['paced_poses_per_s']:,.0f} poses/s, lost {res['paced_lost']},"
                f" publish->grammar p50 {res['paced_latency_ms_p50']:.2f} ms, p99 {res['paced_latency_ms_p99']:.2f} ms"
            )
        if a.memory:
            lo, hi = res["memory_poses"]
            print(
                f"  memory: RSS {res['rss_mb_at_total']:.1f} MB after {hi:,} poses"
                f" - {res['rss_mb_at_first']:.1f} MB after {lo:,} = {res['memory_growth_mb']:+.1f} MB"
                f" ({res['memory_symbols']:,} symbols, one robot)"
            )
    return 0


def _ks(text: str) -> list[int]:
    """``2-20`` or ``2,5,10`` -> list of k."""
    try:
        if "-" in text:
            lo, hi = (int(x) for x in text.split("-"))
            return list(range(lo, hi + 1))
        return [int(x) for x in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a range like 2-20 or a list like 2,5,10, not {text!r}") from None


def cmd_train(a: argparse.Namespace) -> int:
    import warnings

    from analyzers.evaluate import load_labelled
    from analyzers.model_files import save_model
    from pagstream.training import fit_task

    runs = load_labelled(_recordings(a.recordings), a.encoder, a.base, a.step)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            model = fit_task(runs, a.task, encoder=a.encoder.upper(), base=a.base, step=a.step, tune=not a.no_tune)
        except ValueError as err:
            raise PagstreamError(str(err)) from err
    meta = save_model(model, a.output)
    print(
        f"wrote {a.output}: {a.task} model on {model.n_samples} samples from {len(runs)} runs, "
        f"classes {', '.join(model.classes)}, params {meta['params'] or 'default'}"
    )
    return 0


def cmd_evaluate(a: argparse.Namespace) -> int:
    import warnings

    from analyzers import evaluate as ev

    paths = _recordings(a.recordings)
    out: dict = {}
    if a.protocol == "paper":
        ks = [2, 5, 10] if a.quick else a.ks
        repeats = 3 if a.quick else a.repeats
        by_enc = {e: ev.load_labelled(paths, e, a.base, a.step) for e in a.encoders.split(",")}
        rows = ev.protocol(by_enc, base=a.base, ks=ks, repeats=repeats, progress=not a.json, n_jobs=a.jobs)
        out["protocol"] = {"ks": list(ks), "repeats": repeats, "paper": ev.PAPER, "rows": rows}
        if not a.json:
            print(f"paper protocol: k-fold CV for k in {ks[0]}..{ks[-1]} ({len(ks)} values), {repeats} shuffles each")
            print(ev.format_protocol(rows))
    if a.online and a.cv:
        runs = ev.load_labelled(paths, a.encoders.split(",")[-1], a.base, a.step)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            on = ev.cross_validated_online(
                runs, encoder=a.encoders.split(",")[-1].upper(), base=a.base, step=a.step, folds=a.cv
            )
        out["online_cv"] = on
        if not a.json:
            print(_format_online(on))
    elif a.model is not None or a.online:
        from analyzers.model_files import load_models

        models = load_models(a.model or None)
        any_model = next(iter(models.values()))
        runs = ev.load_labelled(paths, any_model.encoder, any_model.base, any_model.step)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            if a.model is not None:
                out["models"] = {}
                for task, m in models.items():
                    try:
                        res = ev.evaluate_model(m, runs)
                    except ValueError as err:
                        res = {"error": str(err)}
                    out["models"][task] = res
                    if not a.json and "error" not in res:
                        print(
                            f"{task}: {res['n']} samples, accuracy {res['accuracy']:.1%}, "
                            f"balanced accuracy {res['balanced_accuracy']:.1%}; by set "
                            + ", ".join(f"{k} {v:.1%}" for k, v in res["by_source"].items())
                        )
                        print(f"  confusion (rows true, columns predicted: {', '.join(res['labels'])}):")
                        for lab, row in zip(res["labels"], res["confusion"], strict=True):
                            print(f"    {lab:<10} {' '.join(f'{v:4d}' for v in row)}")
            if a.online:
                if not {"behavior", "outcome"} <= set(models):
                    raise PagstreamError("--online needs a behavior and an outcome model")
                on = ev.online_metrics(models, runs)
                out["online"] = on
                if not a.json:
                    print(_format_online(on))
    if a.plots:
        out["plots"] = [str(p) for p in _plots(a, paths, out)]
        if not a.json:
            print("wrote " + ", ".join(out["plots"]))
    if not out:
        raise PagstreamError("nothing to do: give --protocol paper, --model MODEL, --online and/or --plots DIR")
    if a.json:
        print(json.dumps(out))
    return 0


def _plots(a: argparse.Namespace, paths: list[Path], out: dict) -> list[Path]:
    """PNGs: the codemap of the recordings, and whatever this evaluation computed."""
    from analyzers import evaluate as ev
    from analyzers import plots

    d = Path(a.plots)
    enc = a.encoders.split(",")[-1]
    runs = ev.load_labelled(paths, enc, a.base, a.step)
    made = [
        plots.plot_codemap(
            [r.grammar.symbol for r in runs],
            [r.run.run_id for r in runs],
            [r.run.outcome or "?" for r in runs],
            a.base,
            d / "codemap.png",
        )
    ]
    for task, res in out.get("models", {}).items():
        if "confusion" in res:
            title = f"{task}: accuracy {res['accuracy']:.1%}, balanced {res['balanced_accuracy']:.1%} (n={res['n']})"
            made.append(plots.plot_confusion(res["labels"], res["confusion"], title, d / f"confusion-{task}.png"))
    if "protocol" in out:
        for task in ("behavior", "outcome"):
            made.append(plots.plot_accuracy_vs_k(out["protocol"]["rows"], task, d / f"accuracy-vs-k-{task}.png"))
    return made


def _format_online(on: dict) -> str:
    def pct(v):
        return "n/a" if v is None else f"{v:.1%}"

    def sec(v):
        return "n/a" if v is None else f"{v:.2f} s"

    return "\n".join(
        [
            f"online, {on['runs']} runs (no transitions used):",
            f"  frame-wise behavior accuracy: real runs {pct(on['frame_accuracy_real'])},"
            f" all {pct(on['frame_accuracy_all'])}",
            f"  transitions detected: {on['transitions_detected']},"
            f" median delay {sec(on['transition_delay_s_median'])}",
            f"  outcome at the end of the run: {pct(on['final_outcome_accuracy'])}",
            f"  failures flagged {pct(on['failures_flagged'])},"
            f" mean lead before the end {sec(on['failure_lead_s_mean'])}"
            f" (real failures {sec(on['failure_lead_s_mean_real'])}); threshold {on['threshold']:.3f}",
            f"  false alarms on successful runs: {pct(on['false_alarm_rate'])}",
        ]
    )


def _stop_event():
    """An Event set by SIGINT/SIGTERM, so long-running commands finish their files cleanly."""
    import signal
    import threading

    ev = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: ev.set())
    return ev


def cmd_replay(a: argparse.Namespace) -> int:
    from recorders.replay import replay
    from recorders.zenoh_io import open_session

    paths = _recordings(a.recordings)
    stop = _stop_event()
    session = open_session(a)
    try:
        sent = replay(
            session,
            paths,
            rate=a.rate,
            rename=a.robot,
            loops=a.loop,
            batch=a.batch,
            stagger=a.stagger,
            wait=a.wait,
            stop=stop,
        )
    finally:
        session.close()
    if a.json:
        print(json.dumps({"sent": sent}))
    else:
        robots = sorted({k.split("/")[1] for k in sent})
        print(f"sent {sum(sent.values())} messages for {len(robots)} robots ({', '.join(robots)})")
        for k in sorted(sent):
            print(f"  {k}: {sent[k]}")
    return 0


def cmd_record(a: argparse.Namespace) -> int:
    from recorders.record import record
    from recorders.zenoh_io import open_session

    stop = _stop_event()
    session = open_session(a)
    try:
        counts = record(
            session,
            a.output,
            key=a.key,
            duration=a.duration,
            stop=stop,
            on_start=lambda: print(f"recording {a.key} to {a.output}", file=sys.stderr, flush=True),
        )
    finally:
        session.close()
    if a.json:
        print(json.dumps({"recorded": counts}))
    else:
        print(f"wrote {a.output}: {sum(counts.values())} messages on {len(counts)} topics")
        for k in sorted(counts):
            print(f"  {k}: {counts[k]}")
    return 0


def cmd_recover(a: argparse.Namespace) -> int:
    from recorders.record import recover

    n, err = recover(a.broken, a.output)
    print(f"wrote {a.output}: {n} messages salvaged from {a.broken}" + (f" (reading stopped at: {err})" if err else ""))
    return 0


def cmd_analyze(a: argparse.Namespace) -> int:
    import time
    import warnings

    from analyzers.live import Analyzer, mcap_inputs

    models = _models(a.model if a.model is not None else [])
    if models:
        from analyzers.model_files import model_encoding

        a.encoder, a.base, a.step = model_encoding(models)
    stop = _stop_event()
    session = None
    writer = sink = None
    live = not a.mcap
    if live or a.connect or a.listen or a.zenoh_config:
        from recorders.zenoh_io import open_session

        session = open_session(a)
    if a.record:
        from recorders.mcap_io import McapRecordWriter

        writer = McapRecordWriter(a.record, chunk_size=4 * 1024 * 1024)
    if a.rerun:
        sink = _live_sink(a.rerun)

    outputs = None
    if session is not None:
        from recorders.zenoh_io import Publishers

        outputs = Publishers(session)

    def emit(robot: str, stream: str, data: bytes, log_time: int, attachment=None) -> None:
        key = f"pag/{robot}/{stream}"
        if outputs is not None:
            outputs.put(key, data, attachment)
        if writer is not None:
            writer.write_key(key, data, log_time)

    accept = None
    if a.shard:
        from analyzers.live import shard_filter

        accept = shard_filter(a.shard)
    an = Analyzer(
        encoder=a.encoder,
        base=a.base,
        step=a.step,
        models=models,
        emit=emit,
        record=writer.write_key if writer is not None else None,
        sink=sink,
        robots=a.robots,
        idle=a.idle,
        accept=accept,
    )
    from pagstream.encoders import load_kernels

    load_kernels()  # before the first pose arrives
    last_stats = last_flush = time.monotonic()

    def periodic(now: float) -> None:
        nonlocal last_stats, last_flush
        an.tick(now)
        if a.stats and now - last_stats >= a.stats:
            last_stats = now
            print(f"stats {json.dumps(an.stats())}", file=sys.stderr, flush=True)
        if writer is not None and now - last_flush >= 0.5:
            writer.flush()
            last_flush = now

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            if not live:
                for key, data, log_time in mcap_inputs(_recordings(a.mcap), a.robot, _ros(a)):
                    an.handle(key, data, log_time)
                    if stop.is_set():
                        break
            else:
                import threading

                import zenoh

                lock = threading.Lock()  # zenoh calls back from its own threads; ticks run here

                def on_sample(s: zenoh.Sample) -> None:
                    with lock:
                        an.handle(str(s.key_expr), s.payload.to_bytes(), attachment=s.attachment)

                sub = session.declare_subscriber(
                    f"pag/{a.robots or '*'}/*", on_sample, allowed_origin=zenoh.Locality.REMOTE
                )
                print("analyzing pag/<robot>/{pose,poses,transition,wrench,outcome}", file=sys.stderr, flush=True)
                t_end = None if a.duration is None else time.monotonic() + a.duration
                while not stop.wait(0.05) and (t_end is None or time.monotonic() < t_end):
                    with lock:
                        periodic(time.monotonic())
                sub.undeclare()
                lock.acquire()  # a callback still running finishes first
        finally:
            an.close()
            if writer is not None:
                writer.close()
            if sink is not None:
                sink.close()
            if outputs is not None:
                outputs.close()
            if session is not None:
                session.close()
    stats = an.stats()
    if outputs is not None:
        stats["zenoh_outputs"] = {"sent": outputs.sent}
    print(json.dumps({"stats": stats}))
    return 0


def cmd_router(a: argparse.Namespace) -> int:
    import time

    from recorders.zenoh_io import open_session

    if not a.listen and not a.zenoh_config:
        raise PagstreamError(
            "router needs --listen ENDPOINT (e.g. tcp/0.0.0.0:7447 on a plant network) or --zenoh-config"
        )
    stop = _stop_event()
    session = open_session(a, mode="router")
    print(
        f"zenoh router {session.info.zid()} listening on {', '.join(a.listen) or 'the configured endpoints'}",
        file=sys.stderr,
        flush=True,
    )
    t_end = None if a.duration is None else time.monotonic() + a.duration
    try:
        while not stop.wait(0.2) and (t_end is None or time.monotonic() < t_end):
            pass
    finally:
        session.close()
    return 0


def _live_sink(spec: str):
    """A RerunSink from ``save:F.rrd``, ``spawn`` or ``connect:URL``."""
    import time

    import rerun as rr

    from analyzers.rerun_sink import APPLICATION_ID, RerunSink

    rec = rr.RecordingStream(APPLICATION_ID, recording_id=f"analyze-{int(time.time())}")
    kind, _, arg = spec.partition(":")
    if kind == "save" and arg:
        rec.save(arg)
    elif kind == "spawn":
        rec.spawn()
    elif kind == "connect":
        rec.connect_grpc(arg or None)
    else:
        raise PagstreamError(f"--rerun expects save:FILE.rrd, spawn or connect:URL, not {spec!r}")
    return RerunSink(rec)


def build_parser() -> argparse.ArgumentParser:
    top = argparse.ArgumentParser(
        prog="pagstream",
        description="Action grammar (Frenet-frame Direct Curve Coding) of robot end-effector motion, "
        "from MCAP recordings or live zenoh streams, to zenoh, MCAP and Rerun.",
        epilog="Example: pagstream encode recordings/20121127-HIROSA-S-02.mcap --encoder ff --base 19",
    )
    top.add_argument("--version", action="version", version=f"pagstream {__version__}")
    top.add_argument("-v", "--verbose", action="store_true", help="log debug messages")
    sub = top.add_subparsers(dest="command", metavar="COMMAND", required=True)

    p = sub.add_parser(
        "demo",
        help="the bundled recordings to pagstream-demo.rrd, with a per-run summary",
        description="Encode the bundled recordings (recordings/), log them all to one Rerun file and print "
        "a summary per run. Needs no robot and no network.",
        epilog="Example: pagstream demo --encoder ff && rerun pagstream-demo.rrd",
    )
    p.add_argument(
        "--recordings", default=str(BUNDLED), metavar="DIR", help=f"folder of .mcap runs (default: {BUNDLED})"
    )
    p.add_argument("-o", "--output", default="pagstream-demo.rrd", metavar="OUT.rrd", help="Rerun file to write")
    p.add_argument("--model", nargs="*", metavar="MODEL", help="model files or folders (default: recordings/models)")
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser(
        "review",
        help="recordings to Rerun: a .rrd file, a viewer by URL, or a web viewer on 127.0.0.1",
        description="Log recordings to Rerun: every run is an entity robots/<run> of one recording, on the "
        "timelines 'time' (sample timestamp) and 'sample' (pose sequence number), with the codemap (one row "
        "per run, successes first). Without -o, --connect, --spawn or --serve-web it writes pagstream-review.rrd.",
        epilog="Example: pagstream review recordings/*.mcap -o review.rrd --encoder ff --base 19",
    )
    p.add_argument("recordings", nargs="+", metavar="REC", help=".mcap recordings or folders of them")
    p.add_argument("-o", "--output", metavar="OUT.rrd", help="write a Rerun file")
    p.add_argument(
        "--connect", metavar="URL", help="stream to a running viewer, e.g. rerun+http://127.0.0.1:9876/proxy"
    )
    p.add_argument("--spawn", action="store_true", help="start a native viewer (needs a desktop)")
    p.add_argument("--serve-web", type=int, metavar="PORT", help="host the web viewer on 127.0.0.1:PORT until Ctrl-C")
    p.add_argument("--grpc-port", type=int, default=0, metavar="PORT", help="gRPC port for --serve-web (default: free)")
    p.add_argument(
        "--model",
        nargs="*",
        metavar="MODEL",
        help="annotate with the rolling classifier: model files or folders (no value: the bundled models); "
        "the models' encoder, base and step are used",
    )
    _encoder_args(p)
    _ros_args(p)
    p.set_defaults(func=cmd_review)

    p = sub.add_parser(
        "encode",
        help="print (or write) the grammar of recordings",
        description="Encode each run's position curve and print the grammar of every behavior segment "
        "(segments come from the transition stream).",
        epilog="Example: pagstream encode run.mcap --encoder aff --base 19 --step 0.001 -o run-grammar.mcap",
    )
    p.add_argument("recordings", nargs="+", metavar="REC", help=".mcap recordings or folders of them")
    _encoder_args(p)
    p.add_argument("--json", action="store_true", help="one JSON array on stdout, one object per run")
    _ros_args(p)
    p.add_argument(
        "-o", "--output", metavar="OUT.mcap", help="write a copy of the recording with /pag/<robot>/grammar added"
    )
    p.set_defaults(func=cmd_encode)

    p = sub.add_parser(
        "import",
        help="convert other formats to pagstream MCAP recordings",
        description="Convert recordings of other formats to one pagstream MCAP per run.",
    )
    isub = p.add_subparsers(dest="format", metavar="FORMAT", required=True)
    h = isub.add_parser(
        "hiro",
        help="HIRO trial folders (R_CartPos.dat, R_State.dat, R_Torques.dat)",
        description="Import HIRO trial folders, one MCAP per trial. A folder that holds no .dat files is "
        "searched for trial folders, so the data set's top folder works. Outcome comes from the set folder "
        "(real_success, real_failure, sim_failure) unless --outcome is given. Bad folders are reported "
        "(exit code 2) and the others still imported.",
        epilog="Example: pagstream import hiro ../shared/data/hiro -o imported/",
    )
    h.add_argument("dirs", nargs="+", metavar="DIR", help="trial folders, set folders or the data set folder")
    h.add_argument("-o", "--output", required=True, metavar="OUT_DIR", help="folder for the .mcap files")
    h.add_argument("--outcome", choices=["success", "failure"], help="ground truth for every trial (overrides the set)")
    h.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    h.set_defaults(func=cmd_import_hiro)
    for kind, ext, what in (
        ("ros2", "mcap", "ROS 2 MCAP bags (ros2 bag record -s mcap)"),
        ("ros1", "bag", "ROS 1 .bag files (read with rosbags; no ROS install needed)"),
    ):
        r = isub.add_parser(
            kind,
            help=what,
            description=f"Convert {what} to pagstream recordings: poses from a PoseStamped, TransformStamped or "
            "TFMessage topic (--frame picks the child frame), behavior transitions from a std_msgs/msg/String "
            "topic. An unknown type or a missing topic is an error that lists the bag's topics.",
            epilog=f"Example: pagstream import {kind} run.{ext} --pose-topic /ee_pose --transition-topic /behavior "
            "-o out/",
        )
        r.add_argument("bags", nargs="+", metavar=f"BAG.{ext}")
        r.add_argument("-o", "--output", required=True, metavar="OUT_DIR")
        r.add_argument("--robot", dest="ros_robot", metavar="NAME", help="robot name (default: the bag's file name)")
        r.add_argument("--outcome", choices=["success", "failure"], help="ground truth of the run, when known")
        _ros_args(r)
        r.set_defaults(func=cmd_import_ros)

    p = sub.add_parser(
        "train",
        help="train a behavior, outcome or failure-kind model on recordings",
        description="Train one task's model on the recordings' grammars (hyper-parameters by cross-validation "
        "on these recordings only) and write it as a safe model file (zip of JSON metadata and a skops archive; "
        "loading it never runs code). behavior: per segment (needs transitions), also the online tracker; "
        "outcome: per run, also the online prefix scorer; kind: per failed run (e.g. +x-y+r).",
        epilog="Example: pagstream train recordings/ --task outcome -o models/outcome.pagmodel",
    )
    p.add_argument("recordings", nargs="+", metavar="REC", help=".mcap recordings or folders of them")
    p.add_argument("--task", required=True, choices=["behavior", "outcome", "kind"])
    p.add_argument("-o", "--output", required=True, metavar="MODEL", help="model file to write (.pagmodel)")
    p.add_argument("--no-tune", action="store_true", help="keep default hyper-parameters (no inner CV)")
    _encoder_args(p)
    p.set_defaults(func=cmd_train)

    p = sub.add_parser(
        "evaluate",
        help="the paper's protocol, a trained model on unseen recordings, and the online metrics",
        description="--protocol paper: k-fold cross-validation for every k (default 2..20), 10 shuffles each, "
        "average/min/max accuracy, for FF and AFF, the paper's alignments and kernels, our methods and a "
        "length-only baseline, on every data set the recordings form (C real successes, B simulated failures, "
        "F real failures, and unions). --model: accuracy, balanced accuracy and confusion matrix of model files "
        "(or a folder of them) on these recordings. --online: the rolling classifier (no transitions used): "
        "frame-wise behavior accuracy, transition delays, final outcome, failure lead time and false alarms.",
        epilog="Example: pagstream evaluate imported/ --protocol paper --quick; "
        "pagstream evaluate held-out/ --model recordings/models --online",
    )
    p.add_argument("recordings", nargs="+", metavar="REC", help=".mcap recordings or folders of them")
    p.add_argument("--protocol", choices=["paper"], help="run the paper's cross-validation protocol")
    p.add_argument("--model", nargs="*", metavar="MODEL", help="model files or folders (no value: the bundled models)")
    p.add_argument("--online", action="store_true", help="online metrics of the rolling classifier")
    p.add_argument(
        "--cv",
        type=int,
        metavar="FOLDS",
        help="with --online: train on the other folds' runs instead of using model files (dev estimate)",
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
    p.add_argument("--base", type=int, choices=[7, 19, 91], default=19, help="DCC alphabet size (default: 19)")
    p.add_argument("--step", type=float, default=DEFAULT_STEP, metavar="M", help="unit step in metres (default: 0.001)")
    p.set_defaults(func=cmd_evaluate)

    from recorders.zenoh_io import add_zenoh_args

    p = sub.add_parser(
        "replay",
        help="publish recordings on zenoh as live robots",
        description="Publish each recording's streams on pag/<robot>/... with the recorded timing scaled by "
        "--rate. Several recordings play at once as several robots (robot-<i> when names collide). Every "
        "publisher waits for a subscriber; puts are reliable with congestion control BLOCK, so nothing is lost.",
        epilog="Example: pagstream replay recordings/*.mcap --rate 0 --connect tcp/127.0.0.1:7447",
    )
    p.add_argument("recordings", nargs="+", metavar="REC", help=".mcap recordings or folders of them")
    p.add_argument("--rate", type=float, default=1.0, help="speed factor (2 = twice as fast; 0 = as fast as taken)")
    p.add_argument("--robot", metavar="NAME", help="publish as NAME (several recordings: NAME-<i>)")
    p.add_argument("--loop", type=int, default=1, metavar="N", help="play N times, timestamps moving on")
    p.add_argument(
        "--batch",
        type=int,
        default=1,
        metavar="N",
        help="send poses N per message on pag/<robot>/poses (pag.PoseBatch); 1 = one pose per pag/<robot>/pose",
    )
    p.add_argument(
        "--stagger",
        type=float,
        default=0.0,
        metavar="S",
        help="start robot i of n i/n*S seconds (recording time) later, so robots are not in lockstep",
    )
    p.add_argument("--wait", type=float, default=10.0, metavar="S", help="seconds to wait for subscribers")
    p.add_argument("--json", action="store_true", help="print the counts as JSON")
    add_zenoh_args(p)
    p.set_defaults(func=cmd_replay)

    p = sub.add_parser(
        "record",
        help="write every pag/** stream seen on zenoh to MCAP",
        description="Record zenoh samples (inputs and the analyzer's outputs) to MCAP with the design's schemas. "
        "SIGINT/SIGTERM finish the file; chunks are closed every 0.5 s, so after a SIGKILL `pagstream recover` "
        "salvages all but at most the last second.",
        epilog="Example: pagstream record -o run.mcap --duration 60 --listen tcp/127.0.0.1:7447",
    )
    p.add_argument("-o", "--output", required=True, metavar="OUT.mcap")
    p.add_argument("--key", default="pag/**", help="key expression to record (default: pag/**)")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    p.add_argument("--json", action="store_true", help="print the counts as JSON")
    add_zenoh_args(p)
    p.set_defaults(func=cmd_record)

    p = sub.add_parser(
        "recover",
        help="salvage a recording that was killed before it finished",
        description="Read every complete chunk of a truncated MCAP file and write them to a new, finished file.",
        epilog="Example: pagstream recover broken.mcap -o fixed.mcap",
    )
    p.add_argument("broken", metavar="BROKEN.mcap")
    p.add_argument("-o", "--output", required=True, metavar="FIXED.mcap")
    p.set_defaults(func=cmd_recover)

    p = sub.add_parser(
        "analyze",
        help="encode and classify robots live (zenoh) or from MCAP; out to zenoh, MCAP and Rerun",
        description="Per robot, a streaming encoder and the rolling classifier. Publishes pag/<robot>/grammar "
        "and pag/<robot>/annotation; a run closes when its outcome arrives or after --idle seconds of silence "
        '(then a final annotation, "final": true). Bad messages are counted, logged once per robot and kind, '
        "and skipped. Prints its counters as JSON at exit.",
        epilog="Example: pagstream analyze --listen tcp/127.0.0.1:7447 --rerun save:live.rrd --record out.mcap",
    )
    p.add_argument("--mcap", nargs="+", metavar="REC", help="read recordings instead of zenoh")
    p.add_argument("--robot", metavar="NAME", help="with --mcap: robot name(s) as in replay")
    p.add_argument("--model", nargs="*", metavar="MODEL", help="model files or folders (default: recordings/models)")
    p.add_argument("--rerun", metavar="SPEC", help="save:FILE.rrd, spawn or connect:URL")
    p.add_argument("--record", metavar="OUT.mcap", help="write inputs and outputs to MCAP")
    p.add_argument("--robots", metavar="PATTERN", help="robot names to serve, a key-expression chunk (e.g. 'cell1-*')")
    p.add_argument("--shard", metavar="I/N", help="serve only robots whose stable hash falls in shard I of N")
    p.add_argument("--idle", type=float, default=5.0, metavar="S", help="close a run after S seconds of silence")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    p.add_argument("--stats", type=float, metavar="S", help="print counters to stderr every S seconds")
    _encoder_args(p)
    _ros_args(p)
    add_zenoh_args(p)
    p.set_defaults(func=cmd_analyze)

    p = sub.add_parser(
        "router",
        help="a zenoh router for robots and analyzers on several machines",
        description="Run a zenoh session in router mode (no zenohd binary needed). Robots, recorders and "
        "analyzers connect to it in client or peer mode with --connect.",
        epilog="Example: pagstream router --listen tcp/127.0.0.1:7447",
    )
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    add_zenoh_args(p)
    p.set_defaults(func=cmd_router)

    p = sub.add_parser(
        "bench",
        help="throughput figures as ratios against a same-process baseline",
        description="Measure encoder throughput (samples/s on one core) against the floor: the numpy work "
        "no encoder can avoid (arc-length resampling, one projection, argmax), measured in the same run.",
        epilog="Example: pagstream bench --hiro ../shared/data/hiro --json",
    )
    p.add_argument("recordings", nargs="*", metavar="REC", help=".mcap recordings (default: the bundled ones)")
    p.add_argument("--hiro", nargs="+", metavar="DIR", help="read HIRO trial folders directly instead")
    p.add_argument("--base", type=int, choices=[7, 19, 91], default=19, help="DCC alphabet size (default: 19)")
    p.add_argument("--quick", action="store_true", help="fewer repeats (noisier)")
    p.add_argument("--live", action="store_true", help="also the live path over zenoh on 127.0.0.1")
    p.add_argument("--robots", type=int, default=20, help="robots for --live (default: 20)")
    p.add_argument("--batch", type=int, default=10, metavar="N", help="poses per message for the batched --live run")
    p.add_argument("--memory", action="store_true", help="also resident memory after 100k vs 1M poses")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=cmd_bench)
    return top


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO, format="pagstream: %(levelname)s: %(message)s"
    )
    try:
        return int(args.func(args) or 0)
    except PagstreamError as err:
        print(f"pagstream: error: {err}", file=sys.stderr)
        return 2
    except BrokenPipeError:
        return 0
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
