"""``pagstream bench``: throughput figures, each divided by a baseline measured in the same process.

Machines here are shared and noisy, so absolute numbers drift; the ratios are what to compare.
"""

from __future__ import annotations

import gc
import os
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from pagstream.dcc import dcc_base, p_from_size
from pagstream.encoders import DEFAULT_STEP, encode, make_encoder
from pagstream.options import step_text

__all__ = ["floor_encode", "best_time", "bench_encoders", "format_bench"]


def floor_encode(xyz: np.ndarray, base: int = 19, step: float = DEFAULT_STEP) -> np.ndarray:
    """The numpy work no encoder can avoid: arc-length resampling, one projection on the base, argmax."""
    seg = np.diff(xyz, axis=0)
    s = np.concatenate([[0.0], np.cumsum(np.sqrt((seg * seg).sum(axis=1)))])
    sigma = np.arange(1, int(s[-1] // step) + 1) * step
    k = np.clip(np.searchsorted(s, sigma), 1, len(s) - 1)
    pts = xyz[k - 1] + ((sigma - s[k - 1]) / np.maximum(s[k] - s[k - 1], 1e-300))[:, None] * seg[k - 1]
    d = np.diff(pts, axis=0)
    return np.argmax(d @ dcc_base(p_from_size(base))[1:].T, axis=1) + 1


def best_time(
    fn: Callable[[], Any], repeat: int = 5, min_time: float = 0.2, clock: Callable[[], float] = time.perf_counter
) -> float:
    """Best time per call of ``fn`` over ``repeat`` rounds (each round repeats until ``min_time`` s),
    by ``clock``: wall time by default; ``time.process_time`` (CPU time of this process) for work
    done in this process only, so that other processes on a shared machine do not count."""
    best = float("inf")
    for _ in range(repeat):
        n, t0 = 0, clock()
        while True:
            fn()
            n += 1
            dt = clock() - t0
            if dt >= min_time or n >= 1000:
                break
        best = min(best, dt / n)
    return best


def bench_encoders(curves: list[np.ndarray], base: int = 19, quick: bool = False) -> dict[str, Any]:
    """Samples per second of the floor, batch FF/AFF and streaming pushes, with ratios.

    Timed in CPU time of this process (the encoders run in the calling thread, numba included):
    on a machine shared with other work, wall time mostly measures waiting for a core, and it
    hits the longer runs (pushes) harder than the shorter (batch), which skews the ratios."""
    total = int(sum(c.shape[0] for c in curves))
    rep, mt = (2, 0.05) if quick else (5, 0.3)
    gc.collect()

    def over_all(f: Callable[[np.ndarray], Any]) -> Callable[[], None]:
        def run() -> None:
            for c in curves:
                f(c)

        return run

    cpu = time.process_time  # the floor's matmul may use BLAS threads: count them too
    floor = best_time(over_all(lambda c: floor_encode(c, base)), rep, mt, cpu)
    res: dict[str, Any] = {"samples": total, "runs": len(curves), "base": base, "floor_samples_per_s": total / floor}
    for name in ("ff", "aff"):
        t = best_time(over_all(lambda c, n=name: encode(c, n, base)), rep, mt, cpu)
        res[f"{name}_batch_samples_per_s"] = total / t
        res[f"{name}_batch_vs_floor"] = floor / t

        def chunked(c: np.ndarray, n: str = name, size: int = 64) -> None:
            enc = make_encoder(n, base, max_speed=None)  # times are sample indices: distance rule, as batch
            ts = np.arange(c.shape[0], dtype=np.int64)
            for i in range(0, c.shape[0], size):
                enc.push(ts[i : i + size], c[i : i + size])
            enc.flush()

        tc = best_time(over_all(chunked), rep, mt, cpu)  # the same best-of as batch: a fair ratio under noise
        res[f"{name}_chunk64_samples_per_s"] = total / tc
        res[f"{name}_chunk64_vs_batch"] = t / tc
    sub = [c[:2000] for c in curves[:3]]
    n_sub = sum(c.shape[0] for c in sub)
    for name in ("ff", "aff"):
        t = total / res[f"{name}_batch_samples_per_s"]

        def single(n: str = name) -> None:
            for c in sub:
                enc = make_encoder(n, base, max_speed=None)  # times are sample indices: distance rule, as batch
                for i in range(c.shape[0]):
                    enc.push(i, c[i])
                enc.flush()

        ts_ = best_time(single, 1, 0.0, cpu)
        res[f"{name}_push1_samples_per_s"] = n_sub / ts_
        res[f"{name}_push1_vs_batch"] = (t / total) / (ts_ / n_sub)
    return res


def format_bench(res: dict[str, Any]) -> str:
    """The figures as lines of text, each with the baseline it is divided by."""
    lines = [f"{res['samples']:,} samples in {res['runs']} runs, DCC{res['base']}, one core"]
    lines.append(
        f"  floor (resample + project + argmax): {res['floor_samples_per_s'] / 1e6:7.2f} M samples/s (baseline)"
    )
    for n in ("ff", "aff"):
        u = n.upper()
        lines.append(
            f"  {u:>3} batch:   {res[f'{n}_batch_samples_per_s'] / 1e6:7.2f} M samples/s"
            f" = {res[f'{n}_batch_vs_floor']:.2f} x floor"
        )
        lines.append(
            f"  {u:>3} push 64: {res[f'{n}_chunk64_samples_per_s'] / 1e6:7.2f} M samples/s"
            f" = {res[f'{n}_chunk64_vs_batch']:.2f} x batch"
        )
        lines.append(
            f"  {u:>3} push 1:  {res[f'{n}_push1_samples_per_s'] / 1e3:7.1f} k samples/s"
            f" = {res[f'{n}_push1_vs_batch']:.4f} x batch"
        )
    return "\n".join(lines)


def bench_rerun(runs: list, base: int = 19, quick: bool = False) -> dict[str, Any]:
    """The Rerun sink against encoding the same runs: offline columns, and live rows on a subset."""
    import tempfile

    import rerun as rr

    from pagstream.pipeline import RobotPipeline, analyze_run

    from .rerun_sink import RerunSink

    rep, mt = (1, 0.0) if quick else (3, 0.0)
    grammars = [analyze_run(r, RobotPipeline("aff", base)) for r in runs]
    t_enc = best_time(lambda: [r.encode("aff", base) for r in runs], rep, 0.2)
    with tempfile.TemporaryDirectory() as tmp:

        def columns() -> None:
            rec = rr.RecordingStream("pagstream-bench", recording_id="columns")
            rec.save(f"{tmp}/columns.rrd")
            sink = RerunSink(rec)
            for i, (r, g) in enumerate(zip(runs, grammars, strict=True)):
                sink.log_run(f"r{i}", r, g, base=base)
            sink.close()

        t_cols = best_time(columns, rep, mt)
        sub = runs[:2]
        n_sub = sum(r.t.size for r in sub)

        def rows() -> None:
            rec = rr.RecordingStream("pagstream-bench", recording_id="rows")
            rec.save(f"{tmp}/rows.rrd")
            sink = RerunSink(rec)
            for i, r in enumerate(sub):
                for k in range(r.t.size):
                    sink.log_pose(f"r{i}", k, r.t[k], r.xyz[k])
            sink.close()

        t_rows = best_time(rows, 1, 0.0)
    total = sum(r.t.size for r in runs)
    t_enc_sub = t_enc * n_sub / total
    return {
        "rerun_columns_s": t_cols,
        "encode_same_runs_s": t_enc,
        "rerun_columns_vs_encode": t_cols / t_enc,
        "rerun_rows_poses_per_s": n_sub / t_rows,
        "rerun_rows_vs_encode": t_rows / t_enc_sub,
    }


def format_rerun(res: dict[str, Any]) -> str:
    return "\n".join(
        [
            f"  Rerun offline (columns): {res['rerun_columns_s'] * 1000:7.1f} ms"
            f" = {res['rerun_columns_vs_encode']:.2f} x encoding the same runs"
            f" ({res['encode_same_runs_s'] * 1000:.1f} ms)",
            f"  Rerun live (rows):       {res['rerun_rows_poses_per_s'] / 1e3:7.1f} k poses/s"
            f" = {res['rerun_rows_vs_encode']:.1f} x the time to encode them",
        ]
    )


def bench_rolling(runs: list, quick: bool = False) -> dict[str, Any]:
    """The rolling classifier (default models) per symbol, against encoding the same runs with the
    models' encoder: whole runs pushed one symbol at a time, each ended with ``flush``."""
    from pagstream.classifiers import RollingClassifier
    from pagstream.options import encoding

    from .model_files import load_models

    models = load_models()
    encoder, base, step, speed = encoding(None, models)
    sub = runs[: 40 if quick else len(runs)]
    grammars = [r.encode(encoder, base, step, max_speed=speed) for r in sub]
    rc = RollingClassifier.from_models(models)

    def annotate() -> None:
        for g in grammars:
            for s, t in zip(g.symbol.tolist(), g.time.tolist(), strict=True):
                rc.push(s, t)
            rc.flush()

    t_enc = best_time(lambda: [r.encode(encoder, base, step, max_speed=speed) for r in sub], 2 if quick else 3, 0.2)
    t_rc = best_time(annotate, 2 if quick else 3, 0.0)
    n = sum(g.symbol.size for g in grammars)
    return {
        "rolling_symbols": n,
        "rolling_us_per_symbol": t_rc / n * 1e6,
        "rolling_symbols_per_s": n / t_rc,
        "rolling_vs_encode": t_rc / t_enc,
        "rolling_encode_same_runs_s": t_enc,
    }


def format_rolling(res: dict[str, Any]) -> str:
    return (
        f"  rolling classifier:      {res['rolling_us_per_symbol']:7.1f} us per symbol"
        f" ({res['rolling_symbols_per_s'] / 1e3:.1f} k symbols/s, {res['rolling_symbols']:,} symbols)"
        f" = {res['rolling_vs_encode']:.1f} x encoding the same runs"
        f" ({res['rolling_encode_same_runs_s'] * 1000:.1f} ms)"
    )


def bench_training(runs: list, quick: bool = False) -> dict[str, Any]:
    """``pagstream train --task behavior`` at default options (unit step and jump speed chosen from
    the runs, hyper-parameters by cross-validation) on the 6 longest runs with transitions, one
    core, against encoding the same runs."""
    from pagstream.task import Task
    from pagstream.training import expected_fit_warnings, fit_task

    from .evaluate import label_runs

    sub = sorted((r for r in runs if r.transitions), key=lambda r: r.t.size)[-6:]
    if not sub:
        return {}
    t0 = time.perf_counter()
    task = Task.from_runs(sub)
    with expected_fit_warnings():
        labelled = label_runs(sub, "aff", 19, task.step, task.max_speed)
        fit_task(labelled, "behavior", encoder="AFF", base=19, step=task.step, max_speed=task.max_speed)
    t_train = time.perf_counter() - t0
    t_enc = best_time(lambda: [r.encode("aff", 19, task.step, max_speed=task.max_speed) for r in sub], 3, 0.1)
    return {
        "train_runs": len(sub),
        "train_samples": int(sum(r.t.size for r in sub)),
        "train_step_m": task.step,
        "train_behavior_s": t_train,
        "train_vs_encode": t_train / t_enc,
        "train_encode_same_runs_s": t_enc,
    }


def format_training(res: dict[str, Any]) -> str:
    if "train_behavior_s" not in res:
        return "  training: no run with transitions"
    return (
        f"  training (behavior):     {res['train_behavior_s']:7.2f} s for {res['train_runs']} runs,"
        f" {res['train_samples']:,} samples (step {step_text(res['train_step_m'])} chosen from them)"
        f" = {res['train_vs_encode']:.0f} x encoding the same runs ({res['train_encode_same_runs_s'] * 1000:.1f} ms)"
    )


def _percentiles(values: list[float]) -> dict[str, float]:
    """p50, p99 and p99.9 of latencies (ms); NaN without any."""
    if not values:
        return dict.fromkeys(("p50", "p99", "p99.9"), float("nan"))
    p = np.percentile(np.asarray(values), [50, 99, 99.9])
    return {"p50": float(p[0]), "p99": float(p[1]), "p99.9": float(p[2])}


def raw_sink_main(endpoint: str, timeout: float = 900.0) -> None:
    """The baseline's receiving process: takes ``pag/*/*`` samples the way the analyzer does (one
    thread draining a bounded FIFO in bursts, ``zenoh_io.drain``; key, payload and attachment
    bytes of each) and does nothing else with them but count them and their publish-to-receive
    latency. Answers ``bench/raw/reset`` (start a round) and ``bench/raw/result`` queries."""
    import json as _json
    import threading

    import zenoh

    from pagstream.recorders.replay import attachment_time
    from pagstream.recorders.zenoh_io import drain, zenoh_config

    s = zenoh.open(zenoh_config(listen=[endpoint]))
    lock = threading.Lock()
    state: dict[str, Any] = {"n": 0, "first": 0.0, "last": 0.0, "lat": []}

    def take(samples: list) -> None:
        now_ns = time.time_ns()
        with lock:
            for smp in samples:
                str(smp.key_expr), smp.payload.to_bytes()
                t = attachment_time(smp.attachment.to_bytes() if smp.attachment is not None else None)
                if t is not None:
                    state["lat"].append((now_ns - t) / 1e6)
            now = time.monotonic()
            state["first"] = state["first"] or now
            state["last"] = now
            state["n"] += len(samples)

    def on_query(q: zenoh.Query) -> None:
        with lock:
            if str(q.key_expr).endswith("reset"):
                state.update(n=0, first=0.0, last=0.0, lat=[])
                ans: dict[str, Any] = {"ok": True}
            else:
                ans = {"received": state["n"], "elapsed_s": state["last"] - state["first"]}
                ans["latency_ms"] = _percentiles(state["lat"])
        q.reply(q.key_expr, _json.dumps(ans))

    sub = s.declare_subscriber("pag/*/*", zenoh.handlers.FifoChannel(4096))
    worker = threading.Thread(target=drain, args=(sub.handler, take), daemon=True)
    worker.start()
    qbl = s.declare_queryable("bench/raw/*", on_query)
    print("ready", flush=True)
    time.sleep(timeout)  # the bench ends this process (by its PID) when done
    qbl.undeclare()
    sub.undeclare()
    s.close()


def _free_endpoint() -> str:
    from .processes import free_port

    return f"tcp/127.0.0.1:{free_port()}"


def _replay_cmd(paths: list, endpoint: str, rate: float, batch: int) -> list[str]:
    """``pagstream replay``; robots are staggered over one 200 Hz period (independent controllers)."""
    import sys

    args = [sys.executable, "-m", "pagstream", "replay", *map(str, paths), "--rate", str(rate)]
    return [*args, "--batch", str(batch), "--stagger", "0.005", "--connect", endpoint, "--json"]


def _replay(paths: list, endpoint: str, rate: float, batch: int) -> int:
    """Run one replay to its end; the messages it sent."""
    import json as _json
    import subprocess

    rep = subprocess.run(_replay_cmd(paths, endpoint, rate, batch), capture_output=True, text=True, timeout=600)
    if rep.returncode != 0:
        raise RuntimeError(f"replay failed (exit {rep.returncode}): {rep.stderr[-400:]}")
    return sum(_json.loads(rep.stdout.strip().splitlines()[-1])["sent"].values())


def _cpu_s(pid: int) -> float:
    """CPU time a process has used, user + system, all its threads (s, from /proc; NaN where there is none)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return float("nan")


def _rss_mb(pid: int) -> float:
    """Resident memory of a process (MB, from /proc; NaN where there is none)."""
    try:
        with open(f"/proc/{pid}/status") as f:
            return next(int(ln.split()[1]) for ln in f if ln.startswith("VmRSS")) / 1024
    except (OSError, StopIteration, ValueError):
        return float("nan")


class _RawSink:
    """The raw baseline: a receiving process (``raw_sink_main``) and a session asking it for rounds."""

    def __init__(self):
        import subprocess
        import sys

        import zenoh

        from pagstream.recorders.zenoh_io import zenoh_config

        self.endpoint = _free_endpoint()
        code = f"from pagstream.analyzers.bench import raw_sink_main; raw_sink_main({self.endpoint!r})"
        self.proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
        if self.proc.stdout.readline().strip() != "ready":
            raise RuntimeError("the raw zenoh receiver did not start")
        self.rss_mb = _rss_mb(self.proc.pid)
        self._session = zenoh.open(zenoh_config(connect=[self.endpoint]))

    def _ask(self, what: str) -> dict:
        import json as _json

        for reply in self._session.get(f"bench/raw/{what}", timeout=5.0):
            if reply.ok is not None:
                return _json.loads(reply.ok.payload.to_bytes())
        raise RuntimeError(f"the raw zenoh receiver did not answer {what!r}")

    def round(self, paths: list, rate: float, batch: int) -> dict[str, Any]:
        """One replay into the receiver: messages/s from its first to its last sample, latency."""
        self._ask("reset")
        sent = _replay(paths, self.endpoint, rate, batch)
        deadline = time.monotonic() + 60
        res = self._ask("result")
        while res["received"] < sent and time.monotonic() < deadline:
            time.sleep(0.05)
            res = self._ask("result")
        return {"messages": res["received"], "messages_per_s": res["received"] / max(res["elapsed_s"], 1e-9),
                "latency_ms": res["latency_ms"]}  # fmt: skip

    def close(self) -> None:
        from .processes import stop

        self._session.close()
        stop(self.proc)


class _OutputWatch:
    """Subscribes to an analyzer's grammar and annotations: when the first symbol and the last
    final annotation came, which robots finished, and the publish-to-receive latency of each symbol
    and of each (not final) annotation (from the send time of the pose that completed its symbol)."""

    def __init__(self, endpoint: str):
        import threading

        import zenoh

        from pagstream.recorders.zenoh_io import zenoh_config

        self._lock = threading.Lock()
        self.reset()
        self._session = zenoh.open(zenoh_config(connect=[endpoint]))
        self._subs = [
            self._session.declare_subscriber("pag/*/grammar", self._on_grammar),
            self._session.declare_subscriber("pag/*/annotation", self._on_annotation),
        ]

    def reset(self) -> None:
        with self._lock:
            self.finals: set[str] = set()
            self.latency_ms: list[float] = []
            self.annotation_latency_ms: list[float] = []
            self.first = self.last = 0.0

    def _on_grammar(self, smp) -> None:
        from pagstream.recorders.replay import attachment_time

        t = attachment_time(smp.attachment)
        now_ns = time.time_ns()
        with self._lock:
            self.first = self.first or time.monotonic()
            if t is not None:
                self.latency_ms.append((now_ns - t) / 1e6)

    def _on_annotation(self, smp) -> None:
        from pagstream.recorders.replay import attachment_time

        now_ns = time.time_ns()
        if b'"final"' in smp.payload.to_bytes():
            with self._lock:
                self.finals.add(str(smp.key_expr).split("/")[1])
                self.last = time.monotonic()
        elif (t := attachment_time(smp.attachment)) is not None:
            with self._lock:
                self.annotation_latency_ms.append((now_ns - t) / 1e6)

    def close(self) -> None:
        for x in self._subs:
            x.undeclare()
        self._session.close()


class _LiveAnalyzer:
    """One ``pagstream analyze`` process for every round, and the watch of its outputs."""

    def __init__(self, models: list[str] | None = None):
        import subprocess
        import sys
        import threading

        self.endpoint = _free_endpoint()
        chosen = ["--model", *models] if models else []
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "pagstream", "analyze", "--listen", self.endpoint, "--idle", "600", *chosen],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        self.stderr: list[str] = []
        while "analyzing" not in (line := self.proc.stderr.readline()):
            self.stderr.append(line)
            if not line and self.proc.poll() is not None:
                raise RuntimeError(f"analyzer did not start: {''.join(self.stderr)[-500:]}")
        self.rss_mb = _rss_mb(self.proc.pid)  # models and kernels loaded, no pose yet
        self._reader = threading.Thread(target=lambda: self.stderr.extend(self.proc.stderr), daemon=True)
        self._reader.start()  # a full stderr pipe would stop the analyzer
        self.watch = _OutputWatch(self.endpoint)
        time.sleep(0.5)

    def round(self, paths: list, rate: float, batch: int) -> dict[str, Any]:
        """One replay into the analyzer: poses/s from the first symbol out to the last final
        annotation, and publish-to-grammar latency from the attachment's send time."""
        w = self.watch
        w.reset()
        t0 = time.monotonic()
        # the publisher is its own process: one process both publishing with BLOCK and receiving
        # the answers in callbacks can deadlock under load
        sent = _replay(paths, self.endpoint, rate, batch)
        deadline = time.monotonic() + 120
        while len(w.finals) < len(paths) and time.monotonic() < deadline:
            time.sleep(0.02)
        with w._lock:
            elapsed = (w.last or time.monotonic()) - (w.first or t0)
            lat = list(w.latency_ms)
            ann = list(w.annotation_latency_ms)
            finals = len(w.finals)
        return {"elapsed_s": elapsed, "messages_sent": sent, "finals": finals, "symbols_received": len(lat),
                "latency_ms": _percentiles(lat), "annotation_latency_ms": _percentiles(ann)}  # fmt: skip

    def close(self) -> dict[str, Any]:
        """SIGINT the analyzer; the counters it prints at exit."""
        self.watch.close()
        return _analyzer_counters(self.proc, self.stderr[-5:])


def _analyzer_counters(proc, stderr_tail: object = "") -> dict[str, Any]:
    """SIGINT an analyzer process and read the counters it prints at exit."""
    import json as _json
    import subprocess

    proc.send_signal(2)
    try:
        out, _ = proc.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
    lines = [ln for ln in out.splitlines() if ln.startswith("{")]
    if not lines:
        raise RuntimeError(f"the analyzer gave no counters (exit {proc.returncode}): {stderr_tail}")
    return _json.loads(lines[-1])["stats"]


def _spread(values: list[float]) -> dict[str, float]:
    """Median, min and max of the rounds' values."""
    v = np.asarray(values, dtype=float)
    return {"median": float(np.median(v)), "min": float(v.min()), "max": float(v.max())}


def bench_live(
    paths: list, robots: int = 20, batch: int = 10, rounds: int = 5, models: list[str] | None = None
) -> dict[str, Any]:
    """The live path on 127.0.0.1, ``rounds`` times, in one analyzer process and one raw receiver:
    ``robots`` robots replayed at rate 0 with one pose per message (and, once, ``batch`` poses per
    message), each round right after the same replay into the raw receiver, so every round gives a
    ratio under the same load; then latency with the fleet paced to 20,000 poses/s (the longest
    recording on every robot, so every robot streams for the whole measurement), against the raw
    receiver's publish-to-receive latency at the same pace. Also the analyzer's resident memory
    once it is ready (models and kernels loaded), before its first pose. ``models``: the
    analyzer's ``--model`` files (default: the bundled ones), e.g. without the kind model to see
    the rest of the live path on its own."""
    import os

    from pagstream.recorders.replay import fleet_plan

    fleet = [paths[i % len(paths)] for i in range(robots)]
    n_poses = sum(1 for _, _, items in fleet_plan(fleet) for _, st, _ in items if st == "pose")
    poses_of = {p: [t for t, st, _ in fleet_plan([p])[0][2] if st == "pose"] for p in set(map(str, paths))}
    longest = max(poses_of, key=lambda p: len(poses_of[p]))
    ts = poses_of[longest]
    rate = 20_000 / (robots * len(ts) / ((ts[-1] - ts[0]) / 1e9))
    res: dict[str, Any] = {"live_robots": robots, "live_poses": n_poses, "live_batch": batch, "live_rounds": rounds,
                           "paced_rate": rate, "paced_target_poses_per_s": 20_000.0, "load_avg_1min": [],
                           "live_models": [os.path.basename(m) for m in models] if models else "bundled"}  # fmt: skip
    raw, an = _RawSink(), None
    try:
        an = _LiveAnalyzer(models)
        res["analyzer_rss_mb_ready"], res["raw_receiver_rss_mb"] = an.rss_mb, raw.rss_mb
        plan = [("live", fleet, 0.0, 1)] * rounds + [("batched", fleet, 0.0, batch)]
        plan += [("paced", [longest] * robots, rate, 1)] * rounds
        rows: dict[str, list] = {"live": [], "batched": [], "paced": []}
        for tag, fl, r, size in plan:
            res["load_avg_1min"].append(os.getloadavg()[0])
            rows[tag].append(_live_round(raw, an, fl, r, size, n_poses if tag != "paced" else robots * len(ts)))
        stats = an.close()
        an = None
    finally:
        if an is not None:
            an.close()
        raw.close()
    tot = stats["totals"]
    expected = rounds * n_poses + n_poses + rounds * robots * len(ts)
    res.update({"live_poses_in": tot["poses"], "live_lost": expected - tot["poses"], "live_gaps": tot["lost"],
                "live_faults": tot["faults"]})  # fmt: skip
    _live_spreads(res, rows)
    return res


def _live_round(raw: _RawSink, an: _LiveAnalyzer, fleet: list, rate: float, batch: int, poses: int) -> dict[str, Any]:
    """One replay into the raw receiver, then the same into the analyzer: rates, latencies and the
    CPU time each process spent (the other one idles meanwhile)."""
    c0 = _cpu_s(raw.proc.pid)
    base = raw.round(fleet, rate, batch)
    c1 = _cpu_s(an.proc.pid)
    run = an.round(fleet, rate, batch)
    cpu_raw, cpu_an = _cpu_s(raw.proc.pid) - c0, _cpu_s(an.proc.pid) - c1
    base_poses_per_s = base["messages_per_s"] * poses / run["messages_sent"]  # poses/s those messages carry
    return {**run, "poses_per_s": poses / run["elapsed_s"], "raw_poses_per_s": base_poses_per_s,
            "raw_latency_ms": base["latency_ms"], "cpu_us_per_pose": cpu_an / poses * 1e6,
            "raw_cpu_us_per_pose": cpu_raw / poses * 1e6}  # fmt: skip


def _live_spreads(res: dict[str, Any], rows: dict[str, list]) -> None:
    """Median and [min-max] over the rounds of every figure, into ``res``."""
    for tag, rs in rows.items():
        res[f"{tag}_poses_per_s"] = _spread([x["poses_per_s"] for x in rs])
        res[f"{tag}_raw_poses_per_s"] = _spread([x["raw_poses_per_s"] for x in rs])
        res[f"{tag}_vs_raw_zenoh"] = _spread([x["poses_per_s"] / x["raw_poses_per_s"] for x in rs])
        res[f"{tag}_cpu_us_per_pose"] = _spread([x["cpu_us_per_pose"] for x in rs])
        res[f"{tag}_raw_cpu_us_per_pose"] = _spread([x["raw_cpu_us_per_pose"] for x in rs])
        res[f"{tag}_raw_cpu_vs_cpu"] = _spread([x["raw_cpu_us_per_pose"] / x["cpu_us_per_pose"] for x in rs])
        for q in ("p50", "p99", "p99.9"):
            res[f"{tag}_latency_ms_{q}"] = _spread([x["latency_ms"][q] for x in rs])
            res[f"{tag}_raw_latency_ms_{q}"] = _spread([x["raw_latency_ms"][q] for x in rs])
            res[f"{tag}_annotation_latency_ms_{q}"] = _spread([x["annotation_latency_ms"][q] for x in rs])
        res[f"{tag}_finals"] = min(x["finals"] for x in rs)


def bench_memory(run, total: int = 1_000_000, first: int = 100_000) -> dict[str, Any]:
    """Resident memory after ``total`` poses through one analyzer minus after ``first`` (one robot,
    the recording looped with time moving on): bounded state per robot means no growth."""
    import resource

    from pagstream.records import Pose, dumps

    from .live import Analyzer

    def rss_mb() -> float:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * resource.getpagesize() / 2**20

    from .model_files import load_models

    an = Analyzer(models=load_models())
    n = run.t.size
    span = int(run.t[-1] - run.t[0]) + 5_000_000
    out = {}
    t0 = time.perf_counter()
    for i in range(total):
        k, loop = i % n, i // n
        xyz = run.xyz[k] + loop * 1e-3  # a new, slightly shifted lap: the robot keeps moving
        an.handle("pag/mem/pose", dumps(Pose(int(run.t[k]) + loop * span, tuple(xyz)).to_json()))
        if i + 1 == first:
            out["rss_mb_at_first"] = rss_mb()
    out["rss_mb_at_total"] = rss_mb()
    out["memory_growth_mb"] = out["rss_mb_at_total"] - out["rss_mb_at_first"]
    out["memory_poses"] = (first, total)
    out["memory_poses_per_s_in_process"] = total / (time.perf_counter() - t0)
    out["memory_symbols"] = an.robots["mem"].symbols
    return out


def format_live(res: dict[str, Any]) -> str:
    """The live-path figures of ``bench_live`` as lines of text: medians, and [min-max] over the rounds."""

    def sp(d: dict[str, float], fmt: str = "{:,.0f}") -> str:
        return f"{fmt.format(d['median'])} [{fmt.format(d['min'])}-{fmt.format(d['max'])}]"

    def lat(tag: str, raw: str = "") -> str:
        return ", ".join(f"{q} {sp(res[f'{tag}_{raw}latency_ms_{q}'], '{:.1f}')}" for q in ("p50", "p99", "p99.9"))

    load = res["load_avg_1min"]
    lines = [
        f"  live path, {res['live_robots']} robots, one analyzer process for every round; median [min-max] over"
        f" {res['live_rounds']} rounds; load average {min(load):.1f}-{max(load):.1f} on {os.cpu_count()} cores;"
        f" models {res.get('live_models', 'bundled')}",
        f"  analyzer RSS before the first pose (models and kernels loaded): {res['analyzer_rss_mb_ready']:.0f} MB"
        f" = {res['analyzer_rss_mb_ready'] / res['raw_receiver_rss_mb']:.2f} x a raw zenoh receiver"
        f" ({res['raw_receiver_rss_mb']:.0f} MB)",
        f"  poses in {res['live_poses_in']:,}, lost {res['live_lost']} (sequence gaps seen {res['live_gaps']}),"
        f" refused {sum(res['live_faults'].values())}",
    ]
    for tag, what in (("live", "--rate 0, 1 pose per message"), ("batched", f"--rate 0, {res['live_batch']} poses")):
        lines.append(
            f"  {what}: {sp(res[f'{tag}_poses_per_s'])} poses/s"
            f" = {sp(res[f'{tag}_vs_raw_zenoh'], '{:.0%}')} of raw zenoh in Python, same messages, same round"
            f" ({sp(res[f'{tag}_raw_poses_per_s'])} poses/s)"
        )
        lines.append(
            f"    CPU per pose (all threads of the process): {sp(res[f'{tag}_cpu_us_per_pose'], '{:.1f}')} us;"
            f" the raw receiver's {sp(res[f'{tag}_raw_cpu_us_per_pose'], '{:.1f}')} us"
            f" = {sp(res[f'{tag}_raw_cpu_vs_cpu'], '{:.0%}')} (what the rate ratio tends to when each has a core)"
        )
    lines.append(
        f"  paced at {res['paced_target_poses_per_s']:,.0f} poses/s, 1 pose per message:"
        f" {sp(res['paced_poses_per_s'])} poses/s; publish->grammar ms {lat('paced')}"
    )
    lines.append(f"    publish->annotation ms {lat('paced', 'annotation_')} (made when the intake is idle)")
    lines.append(f"    raw receiver at the same pace, publish->receive ms {lat('paced', 'raw_')}")
    return "\n".join(lines)


def format_memory(res: dict[str, Any]) -> str:
    lo, hi = res["memory_poses"]
    return (
        f"  memory: RSS {res['rss_mb_at_total']:.1f} MB after {hi:,} poses"
        f" - {res['rss_mb_at_first']:.1f} MB after {lo:,} = {res['memory_growth_mb']:+.1f} MB"
        f" ({res['memory_symbols']:,} symbols, one robot)"
    )


def _start_member(endpoint: str, group: str):
    """``pagstream analyze --group`` in client mode to the router at ``endpoint``, once it is ready."""
    import subprocess
    import sys

    args = ["analyze", "--group", group, "--mode", "client", "--connect", endpoint, "--idle", "600"]
    proc = subprocess.Popen(
        [sys.executable, "-m", "pagstream", *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    while "analyzing" not in proc.stderr.readline():
        if proc.poll() is not None:
            raise RuntimeError("group member did not start")
    return proc


def _fleet_run(paths: list, members: int, rate: float, batch: int = 1) -> dict[str, Any]:
    """``members`` group members behind a router, ``pagstream replay`` of ``paths`` at ``rate``:
    poses analysed per second (first symbol out to last final annotation), poses lost, how long the
    replay took to send against the recorded span (BLOCK: a fleet that cannot keep up slows the
    robots down instead of losing poses), publish-to-grammar latency, and the CPU time (s) each
    process spent from the replay's start to the last final annotation: which one is the limit."""
    import json as _json
    import resource
    import subprocess
    import sys

    from .processes import stop

    ep = _free_endpoint()
    router = subprocess.Popen(
        [sys.executable, "-m", "pagstream", "router", "--listen", ep], stderr=subprocess.PIPE, text=True
    )
    procs = [router]
    try:
        router.stderr.readline()
        group = [_start_member(ep, "bench") for _ in range(members)]
        procs += group
        watch = _OutputWatch(ep)
        time.sleep(0.5)
        cmd = [*_replay_cmd(paths, ep, rate, batch), "--mode", "client", "--expect", str(members)]
        cpu0 = [_cpu_s(p.pid) for p in procs]
        kids0, self0 = resource.getrusage(resource.RUSAGE_CHILDREN), resource.getrusage(resource.RUSAGE_SELF)
        t0 = time.monotonic()
        rep = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
        send_s = time.monotonic() - t0
        kids1 = resource.getrusage(resource.RUSAGE_CHILDREN)  # the replay: the only child waited for
        report = _json.loads(rep.stdout.strip().splitlines()[-1])
        deadline = time.monotonic() + 120
        while len(watch.finals) < len(paths) and time.monotonic() < deadline:
            time.sleep(0.05)
        elapsed = (watch.last or time.monotonic()) - (watch.first or t0)
        cpu = [_cpu_s(p.pid) - c for p, c in zip(procs, cpu0, strict=True)]
        self1 = resource.getrusage(resource.RUSAGE_SELF)
        watch.close()
        stats = [_analyzer_counters(p) for p in group]
    finally:
        for p in procs:
            stop(p)
    cpu_s = {"router": cpu[0], "members": cpu[1:], "replay": _used(kids0, kids1), "bench": _used(self0, self1)}
    return _fleet_figures(report, rep.returncode, stats, watch.latency_ms, len(watch.finals), elapsed, send_s, cpu_s)


def _used(before, after) -> float:
    """CPU time (user + system, s) between two ``resource.getrusage`` readings."""
    return after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime


def _fleet_figures(report: dict, code: int, stats: list, lat: list, finals: int, elapsed: float, send_s: float,
                   cpu_s: dict) -> dict[str, Any]:  # fmt: skip
    """One fleet run's figures from the replay's report, the members' counters and the watch."""
    totals = [s["totals"] for s in stats]
    poses = sum(t["poses"] for t in totals)
    return {
        "poses": poses,
        "messages_sent": sum(report["sent"].values()),
        "lost": sum(t["lost"] for t in totals),
        "unconfirmed": sum(report.get("unconfirmed", {}).values()),
        "replay_exit": code,
        "moves": sum(s["group"]["resumed"] + s["group"]["released"] for s in stats),
        "poses_per_s": poses / elapsed,
        "replay_s": send_s,
        "replay_send_s": report.get("send_s", float("nan")),
        "finals": finals,
        "per_member_poses": [t["poses"] for t in totals],
        "latency_ms_p50": float(np.percentile(lat, 50)) if lat else float("nan"),
        "latency_ms_p99": float(np.percentile(lat, 99)) if lat else float("nan"),
        "cpu_s": cpu_s,
    }


def bench_fleet(paths: list, robots: int = 200, members: int = 2, batch: int = 10) -> dict[str, Any]:
    """An analyzer group on 127.0.0.1: ``robots`` robots replayed at their recorded rate (HIRO:
    200 Hz each, so 200 robots are 40,000 poses/s) through a router into a group of ``members``
    members, and the same replay into a group of one (the baseline of the same run); one pose per
    message, then ``batch`` poses per message. The recording is the shortest of ``paths`` that
    lasts 5 s or more, on every robot."""
    from pagstream.recorders.replay import fleet_plan

    plans = {str(p): fleet_plan([p])[0][2] for p in paths}
    spans = {p: (items[-1][0] - items[0][0]) / 1e9 for p, items in plans.items()}
    run = min((p for p in spans if spans[p] >= 5.0), key=spans.get, default=max(spans, key=spans.get))
    per_robot = sum(1 for _, st, _ in plans[run] if st == "pose")
    res: dict[str, Any] = {
        "fleet_robots": robots,
        "fleet_recording": run,
        "fleet_span_s": spans[run],
        "fleet_target_poses_per_s": robots * per_robot / spans[run],
        "fleet_members": members,
        "fleet_poses_sent": robots * per_robot,
        "fleet_batch": batch,
    }
    for size, kind in ((1, "fleet"), (batch, "fleet_batched")):
        for n, tag in ((members, kind), (1, f"{kind}_one")):
            res.update({f"{tag}_{k}": v for k, v in _fleet_run([run] * robots, n, 1.0, size).items()})
        res[f"{kind}_vs_one"] = res[f"{kind}_poses_per_s"] / res[f"{kind}_one_poses_per_s"]
    return res


def format_fleet(res: dict[str, Any]) -> str:
    """The figures of ``bench_fleet`` as lines of text."""
    lines = [
        f"  analyzer group: {res['fleet_robots']} robots paced at {res['fleet_target_poses_per_s']:,.0f} poses/s"
        f" ({res['fleet_span_s']:.1f} s of {res['fleet_recording']} each, {res['fleet_poses_sent']:,} poses)"
    ]
    for kind, what in (("fleet", "1 pose"), ("fleet_batched", f"{res['fleet_batch']} poses")):
        for tag, n in ((kind, res["fleet_members"]), (f"{kind}_one", 1)):
            lines.append(
                f"    {what} per message, {n} member(s): {res[f'{tag}_poses_per_s']:,.0f} poses/s analysed"
                f" ({res[f'{tag}_poses']:,} of {res['fleet_poses_sent']:,} poses, lost {res[f'{tag}_lost']},"
                f" unconfirmed {res[f'{tag}_unconfirmed']}, moves {res[f'{tag}_moves']}; per member"
                f" {res[f'{tag}_per_member_poses']}); replay {res[f'{tag}_replay_s']:.1f} s (start and confirmations"
                f" included); publish->grammar p50 {res[f'{tag}_latency_ms_p50']:.1f} ms,"
                f" p99 {res[f'{tag}_latency_ms_p99']:.1f} ms"
            )
            c = res[f"{tag}_cpu_s"]
            members = " + ".join(f"{m:.1f}" for m in c["members"])
            lines.append(
                f"      sending took {res[f'{tag}_replay_send_s']:.1f} s; CPU s: members {members}, router"
                f" {c['router']:.1f}, replay {c['replay']:.1f}, this bench (its watch) {c['bench']:.1f}"
            )
        lines.append(f"    {what} per message: {res['fleet_members']} members against 1: x{res[f'{kind}_vs_one']:.2f}")
    return "\n".join(lines)
