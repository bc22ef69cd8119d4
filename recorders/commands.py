"""The commands built on the recorders: ``import``, ``replay``, ``record``, ``recover``, ``router``.

``register(sub, name, summary)`` declares one command's parser (called by ``pagstream.cli``); each
runner imports what only it needs.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Protocol

from pagstream import options
from pagstream.errors import OutputError, PagstreamError

__all__ = ["Stop", "StopSignal", "register", "stop_event"]

log = logging.getLogger("pagstream")


class Stop(Protocol):
    """What a long-running loop asks whether it should finish: a ``StopSignal`` or a ``threading.Event``."""

    def is_set(self) -> bool: ...

    def wait(self, timeout: float | None = None) -> bool: ...


class StopSignal:
    """Set by SIGINT/SIGTERM, so long-running commands finish their files cleanly; ``is_set`` and
    ``wait`` as ``threading.Event``'s. The first signal sets it and gives both signals their default
    action back: a second one ends the process at once, even while a finish is stuck.

    The handler only stores a flag. A handler runs in the main thread between two bytecodes,
    possibly while that thread holds an Event's internal lock inside ``Event.wait``: ``Event.set``
    there waited for that lock forever (an analyzer that never ended after SIGINT)."""

    POLL_S = 0.01  # how late ``wait`` may notice a signal (s)

    def __init__(self) -> None:
        self._set = False

    def set(self) -> None:
        self._set = True

    def is_set(self) -> bool:
        return self._set

    def wait(self, timeout: float | None = None) -> bool:
        """Whether it is set, waiting up to ``timeout`` seconds (None: until it is)."""
        end = None if timeout is None else time.monotonic() + timeout
        while not self._set:
            left = self.POLL_S if end is None else min(self.POLL_S, end - time.monotonic())
            if left <= 0:
                break
            time.sleep(left)
        return self._set

    def _on_signal(self, signum: int, frame) -> None:
        self._set = True
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, signal.SIG_DFL)
        if _watch is not None:
            _watch.handled += 1


class _SignalWatch:
    """A thread reading the signal numbers CPython's own C handler writes to a wake-up pipe
    (``signal.set_wakeup_fd``). A Python handler runs only when the main thread next runs Python
    code, late or never while it waits inside a library (a zenoh ``put`` pushed back by a stalled
    subscriber); this thread sees each signal at once and, while the handlers lag behind it, sets
    the current ``StopSignal`` and ends the process at the second (exit 128 + the signal's number).
    One per process."""

    def __init__(self) -> None:
        self.stop: StopSignal | None = None
        self.seen = self.handled = 0  # signals read here; signals the Python handler took
        r, w = os.pipe()
        os.set_blocking(w, False)
        signal.set_wakeup_fd(w, warn_on_full_buffer=False)
        threading.Thread(target=self._read, args=(r,), name="pagstream-signals", daemon=True).start()

    def _read(self, r: int) -> None:
        while True:
            for signum in os.read(r, 64):
                if signum not in (signal.SIGINT, signal.SIGTERM):
                    continue
                self.seen += 1
                if self.seen - self.handled >= 2:  # two signals and the main thread took neither
                    os._exit(128 + signum)
                if self.seen > self.handled and self.stop is not None:
                    self.stop.set()


_watch: _SignalWatch | None = None


def stop_event() -> StopSignal:
    """A ``StopSignal`` with the SIGINT and SIGTERM handlers installed (call it from the main thread)."""
    global _watch
    stop = StopSignal()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, stop._on_signal)
    if _watch is None:
        _watch = _SignalWatch()
    _watch.stop = stop
    return stop


def output_folder(path: str) -> Path:
    """A folder to write into, created if needed; OutputError naming it when it cannot take files."""
    from .outputs import check_folder

    return check_folder(path)


@contextmanager
def created_folder(path: str) -> Iterator[Path]:
    """``output_folder(path)``, removed again at the end if this call created it and it is still
    empty (an import that wrote nothing leaves no debris)."""
    made = [p for p in (Path(path), *Path(path).parents) if not p.exists()]  # innermost first
    out = output_folder(path)
    try:
        yield out
    finally:
        for d in made:
            if not d.is_dir() or any(d.iterdir()):
                break
            d.rmdir()


# -- import -----------------------------------------------------------------------------------
def import_hiro(a: argparse.Namespace) -> int:
    from .hiro import import_trials

    with created_folder(a.output) as out:
        report = import_trials(a.dirs, out, outcome=a.outcome, progress=not a.quiet)
    for w in report.warnings:
        log.warning("%s", w)
    errors = report.errors + ([report.stopped] if report.stopped else [])
    for e in errors:
        print(f"pagstream: error: {e}", file=sys.stderr)
    sets = ", ".join(f"{k} {v}" for k, v in sorted(report.by_source.items()))
    left = f"; stopped with {report.not_tried} trial folders not imported" if report.stopped else ""
    print(
        f"imported {len(report.written)} trials ({sets or 'none'}), {report.samples:,} poses, into {a.output}; "
        f"{len(report.warnings)} warnings, {len(errors)} errors{left}"
    )
    return 2 if errors else 0


def import_ros(a: argparse.Namespace) -> int:
    """Each bag to ``OUT_DIR/<bag name>.mcap``. An output that exists is refused unless ``--force``;
    two bags that would write the same file, or an output that is one of the bags, always are."""
    from pagstream.errors import UsageError
    from pagstream.run import nonfinite_samples

    from .ros import RosOptions, ros_run

    opts = RosOptions.from_args(a)
    if opts.kind and opts.outcome == "success":
        raise UsageError(f"--kind {opts.kind} names how a run failed; it goes with --outcome failure (or no --outcome)")
    stems: dict[str, str] = {}
    for bag in a.bags:  # the output is named after the bag (ros_run's run_id): clashes are known now
        stem = Path(bag).stem or Path(bag).resolve().name
        if stem in stems:
            raise UsageError(
                f"{bag}: would be imported to {stem}.mcap like {stems[stem]}; import them into different -o folders"
            )
        stems[stem] = bag
    inputs = {Path(b).resolve(): b for b in a.bags}
    written: dict[Path, str] = {}
    errors = 0
    with created_folder(a.output) as out:
        for bag in a.bags:
            try:
                run = ros_run(bag, opts)
                dest = out / f"{run.run_id}.mcap"
                _write_imported(run, dest, bag, inputs, written, force=a.force)
            except PagstreamError as err:
                print(f"pagstream: error: {err}", file=sys.stderr)
                errors += 1
                continue
            bad = nonfinite_samples(run)[0]
            poses = f"{run.t.size - bad} poses" + (f" ({bad} not finite, left out)" if bad else "")
            print(f"{bag} -> {dest}: {poses}, {len(run.transitions)} transitions, robot {run.robot}")
    return 2 if errors else 0


def _write_imported(run, dest: Path, bag: str, inputs: dict, written: dict, *, force: bool) -> None:
    from .mcap_io import write_run
    from .outputs import check_not_special

    key = dest.resolve()
    if key in inputs:
        raise OutputError(f"{dest}: is the bag {inputs[key]} itself; give another -o folder")
    if key in written:
        raise OutputError(
            f"{dest}: {written[key]} was just imported to this file and {bag} has the same name; "
            "import them into different -o folders"
        )
    check_not_special(dest)
    try:
        f = open(dest, "wb" if force else "xb")  # "xb": never replaces a file, even one made meanwhile
    except FileExistsError:
        raise OutputError(f"{dest}: exists already; give --force to overwrite it") from None
    except OSError as err:
        raise OutputError(f"{dest}: cannot write ({err.strerror or err})") from None
    try:
        with f:
            write_run(run, f)
    except BaseException as err:
        dest.unlink(missing_ok=True)  # no half-written recording left behind
        if isinstance(err, OSError):
            raise OutputError(f"{dest}: cannot write ({err.strerror or err})") from None
        raise
    written[key] = bag


def _import_parser(sub, name: str, summary: str) -> None:
    p = sub.add_parser(
        name, help=summary, description="Convert recordings of other formats to one pagstream MCAP per run."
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
    h.set_defaults(run=import_hiro)
    for kind, ext, what in (
        ("ros2", "mcap", "ROS 2 MCAP bags (ros2 bag record -s mcap)"),
        ("ros1", "bag", "ROS 1 .bag files (read with rosbags; no ROS install needed)"),
    ):
        r = isub.add_parser(
            kind,
            help=what,
            description=f"Convert {what} to pagstream recordings, one OUT_DIR/<bag name>.mcap per bag: poses "
            "from a PoseStamped, PoseWithCovarianceStamped, Odometry, TransformStamped or TFMessage topic "
            "(--frame picks the child frame; with --base-frame the TF chain from base to frame is followed through "
            "/tf and /tf_static), behavior transitions from a std_msgs/msg/String topic, their log times moved "
            "onto the poses' header clock. ROS 2 SQLite bags (.db3 or their folder) and rosbag2 folders are read "
            "too. An unknown type, a missing or empty topic or a missing frame is an error that lists what the bag "
            "has. An output file that exists is refused unless --force.",
            epilog=f"Example: pagstream import {kind} run.{ext} --pose-topic /ee_pose --transition-topic /behavior "
            "-o out/",
        )
        r.add_argument("bags", nargs="+", metavar=f"BAG.{ext}", help="bags (ROS 2: .mcap, .db3 or a rosbag2 folder)")
        r.add_argument("-o", "--output", required=True, metavar="OUT_DIR")
        r.add_argument("--robot", dest="ros_robot", metavar="NAME", help="robot name (default: the bag's file name)")
        r.add_argument("--outcome", choices=["success", "failure"], help="ground truth of the run, when known")
        r.add_argument(
            "--kind",
            dest="ros_kind",
            metavar="LABEL",
            help="ground-truth failure kind of the run (any label; implies --outcome failure)",
        )
        r.add_argument(
            "--force",
            action="store_true",
            help="overwrite output files that exist (two bags of one import that map to the same file are still "
            "refused)",
        )
        options.ros(r)
        r.set_defaults(run=import_ros)


# -- replay, record, recover, router ------------------------------------------------------------
UNCONFIRMED_EXIT = 3
"""Exit code of ``replay --expect N`` when some messages were not confirmed by the analyzers."""


def replay(a: argparse.Namespace) -> int:
    from .replay import replay as play
    from .sources import recording_paths
    from .zenoh_io import session_for

    paths = recording_paths(a.recordings)
    if a.expect < 0:
        raise PagstreamError(f"--expect takes a number of analyzers >= 0, not {a.expect}")
    stop = stop_event()
    with session_for(a) as session:
        rep = play(
            session,
            paths,
            rate=a.rate,
            rename=a.robot,
            loops=a.loop,
            batch=a.batch,
            stagger=a.stagger,
            wait=a.wait,
            stop=stop,
            expect=a.expect,
            drain=a.drain,
        )
    if a.json:
        print(json.dumps(rep.to_json()))
    else:
        _print_replay(rep)
    lost = rep.unconfirmed_robots()
    if lost:
        names = ", ".join(f"{r} ({n})" for r, n in sorted(lost.items(), key=lambda x: (-x[1], x[0]))[:20])
        more = f" and {len(lost) - 20} more" if len(lost) > 20 else ""
        unserved = f"; no analyzer serves {', '.join(rep.unserved[:10])}" if rep.unserved else ""
        if not rep.complete:  # stopped while sending, then waited briefly
            when = f"within {rep.drain_s:.1f} s of the interruption"
        elif stop.is_set():  # stopped while waiting
            when = f"when interrupted, {rep.drain_s:.1f} s into the wait"
        else:
            when = f"after {a.drain:g} s"
        print(
            f"pagstream: error: {sum(lost.values())} of {sum(rep.sent.values())} messages not confirmed by the "
            f"analyzers {when}, robots (unconfirmed messages): {names}{more}{unserved}",
            file=sys.stderr,
        )
        return UNCONFIRMED_EXIT
    if not rep.complete:
        print(f"pagstream: replay interrupted before the end: {sum(rep.sent.values())} messages sent", file=sys.stderr)
        return 130
    return 0


def _print_replay(rep) -> None:
    """Replay's report as text on stdout: what was sent per key and, with ``--expect``, confirmed."""
    sent = rep.sent
    robots = sorted({k.split("/")[1] for k in sent})
    what = "" if rep.complete else " (stopped before the end)"
    if rep.confirmed is None:
        print(
            f"sent {sum(sent.values())} messages for {len(robots)} robots ({', '.join(robots)}){what}; "
            "delivery not confirmed (--expect 0)"
        )
        for k in sorted(sent):
            print(f"  {k}: {sent[k]}")
        return
    ok = sum(rep.confirmed.values())
    print(
        f"sent {sum(sent.values())} messages for {len(robots)} robots{what}; {ok} confirmed by "
        f"{len(rep.analyzers)} analyzer(s) in {rep.drain_s:.1f} s"
    )
    for k in sorted(sent):
        print(f"  {k}: sent {sent[k]}, confirmed {rep.confirmed.get(k, 0)}")


def _replay_parser(sub, name: str, summary: str) -> None:
    p = sub.add_parser(
        name,
        help=summary,
        description="Publish each recording's streams on pag/<robot>/... with the recorded timing scaled by "
        "--rate. Several recordings play at once as several robots (robot-<i> when names collide). Puts are "
        "reliable with congestion control BLOCK; each sample's attachment carries its send time, a sequence "
        "number per key and a sender id. With --expect N, replay waits for N analyzers (their liveliness "
        "tokens pag/@analyzers/<zid>) before sending, then keeps its session open until the analyzers that "
        "serve each robot confirm every message (--drain). With --expect 0 (the default) it only waits for "
        "one subscriber per key and confirms nothing: messages still in flight when it exits can be lost "
        "unseen. Exit codes: 0 done (every message confirmed, with --expect); 2 error (e.g. the analyzers "
        "never came); 3 some messages not confirmed (the robots are named on stderr); 130 interrupted "
        "(SIGINT or SIGTERM) before the last message.",
        epilog="Example: pagstream replay recordings/*.mcap --rate 0 --expect 1 --connect tcp/127.0.0.1:7447",
    )
    options.recordings(p)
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
    p.add_argument(
        "--expect",
        type=int,
        default=0,
        metavar="N",
        help="wait for N analyzers before sending and have them confirm every message (exit 3 naming the robots "
        "whose messages they did not confirm); 0 (default) = no analyzers awaited, nothing confirmed",
    )
    p.add_argument(
        "--wait", type=float, default=10.0, metavar="S", help="seconds to wait for the analyzers / subscribers"
    )
    p.add_argument(
        "--drain",
        type=float,
        default=30.0,
        metavar="S",
        help="with --expect: seconds to wait after the last message for the analyzers' confirmations (default 30)",
    )
    p.add_argument("--json", action="store_true", help="print the counts as JSON")
    options.zenoh(p)
    p.set_defaults(run=replay)


def record(a: argparse.Namespace) -> int:
    from .outputs import check_file
    from .record import record as rec
    from .zenoh_io import session_for

    check_file(a.output)  # before any zenoh traffic: an unusable path is one line, at once
    stop = stop_event()
    if a.ros2:
        from .rmw_zenoh import session_defaults

        session_defaults(a)
    what = f"the ROS 2 topics of domain {a.domain} (rmw_zenoh)" if a.ros2 else a.key
    refused: dict[str, int] = {}
    with session_for(a) as session:
        counts = rec(
            session,
            a.output,
            key=a.key,
            duration=a.duration,
            stop=stop,
            on_start=lambda: print(f"recording {what} to {a.output}", file=sys.stderr, flush=True),
            ros2_domain=a.domain if a.ros2 else None,
            refused=refused,
        )
    if a.json:
        print(json.dumps({"recorded": counts, "refused": refused}))
    else:
        print(f"wrote {a.output}: {sum(counts.values())} messages on {len(counts)} topics")
        for k in sorted(counts):
            print(f"  {k}: {counts[k]}")
    if refused:
        said = ", ".join(f"{k} {n}" for k, n in sorted(refused.items()))
        print(f"pagstream record: {sum(refused.values())} invalid message(s) not recorded: {said}", file=sys.stderr)
        return 1
    return 0


def _record_parser(sub, name: str, summary: str) -> None:
    p = sub.add_parser(
        name,
        help=summary,
        description="Record zenoh samples (inputs and the analyzer's outputs) to MCAP with the design's schemas. "
        "SIGINT/SIGTERM finish the file; chunks are closed every 0.5 s, so after a SIGKILL `pagstream recover` "
        "salvages all but at most the last second.",
        epilog="Example: pagstream record -o run.mcap --duration 60 --listen tcp/127.0.0.1:7447",
    )
    p.add_argument("-o", "--output", required=True, metavar="OUT.mcap")
    p.add_argument("--key", default="pag/**", help="key expression to record (default: pag/**)")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    p.add_argument("--json", action="store_true", help="print the counts as JSON")
    options.ros2(
        p,
        "record the ROS 2 topics of --domain on rmw_zenoh's keys as a ROS 2 MCAP bag (ros2msg schemas, CDR, "
        "rosbag2's channel metadata), which `pagstream import ros2` and `ros2 bag` read",
    )
    options.zenoh(p)
    p.set_defaults(run=record)


def recover(a: argparse.Namespace) -> int:
    from .outputs import check_file
    from .record import recover as salvage

    check_file(a.output)
    refused: dict[str, int] = {}
    n, s = salvage(a.broken, a.output, refused)  # InputError (exit 2) when nothing could be salvaged
    left = sum(refused.values())
    why = f"; {left} invalid message(s) left out ({', '.join(f'{t} {k}' for t, k in refused.items())})" if left else ""
    print(f"wrote {a.output}: {n} messages salvaged from {a.broken}; {s.summary()}{why}")
    return 0


def _recover_parser(sub, name: str, summary: str) -> None:
    p = sub.add_parser(
        name,
        help=summary,
        description="Read every intact chunk of a truncated or damaged MCAP file (chunks that fail to "
        "decompress or whose CRC does not match are skipped and reported) and write them to a new, finished "
        "file. Exit code 2 when nothing could be salvaged.",
        epilog="Example: pagstream recover broken.mcap -o fixed.mcap",
    )
    p.add_argument("broken", metavar="BROKEN.mcap")
    p.add_argument("-o", "--output", required=True, metavar="FIXED.mcap")
    p.set_defaults(run=recover)


def router(a: argparse.Namespace) -> int:
    from .zenoh_io import session_for

    if not a.listen and not a.zenoh_config:
        raise PagstreamError(
            "router needs --listen ENDPOINT (e.g. tcp/0.0.0.0:7447 on a plant network) or --zenoh-config"
        )
    stop = stop_event()
    with session_for(a, mode="router") as session:
        where = ", ".join(a.listen) or "the configured endpoints"
        print(f"zenoh router {session.info.zid()} listening on {where}", file=sys.stderr, flush=True)
        t_end = None if a.duration is None else time.monotonic() + a.duration
        while not stop.wait(0.2) and (t_end is None or time.monotonic() < t_end):
            pass
    return 0


def _router_parser(sub, name: str, summary: str) -> None:
    p = sub.add_parser(
        name,
        help=summary,
        description="Run a zenoh session in router mode (no zenohd binary needed). Robots, recorders and "
        "analyzers connect to it in client or peer mode with --connect.",
        epilog="Example: pagstream router --listen tcp/127.0.0.1:7447",
    )
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    options.zenoh(p)
    p.set_defaults(run=router)


# -- ros2 ------------------------------------------------------------------------------------------
def ros2(a: argparse.Namespace) -> int:
    from .rmw_zenoh import Graph, session_defaults
    from .zenoh_io import connected, session_for

    session_defaults(a)
    graph = Graph(a.domain)
    with session_for(a) as session:
        graph.load(session, timeout=a.wait)
        reached = connected(session)
    topics = graph.topics()
    if not topics and not reached:  # else "no topics" would be a claim about a graph nobody was asked for
        where = f" at {', '.join(a.connect)}" if a.connect else ""
        raise PagstreamError(
            f"ros2 topics: reached no zenoh router or peer{where} in {a.wait:g} s (is the ROS 2 router, "
            "rmw_zenohd, running?)"
        )
    if a.json:
        print(json.dumps({"domain": a.domain, "nodes": graph.nodes(), "topics": topics}))
        return 0
    if not topics:
        print(f"no ROS 2 topics seen in domain {a.domain} (no liveliness tokens under @ros2_lv/{a.domain})")
        return 0
    width = max(len(t) for t in topics)
    types = {t: ", ".join(info["types"]) for t, info in topics.items()}
    twidth = max(len(v) for v in types.values())
    for t, info in topics.items():
        counts = f"{info['publishers']} publisher(s), {info['subscriptions']} subscription(s)"
        print(f"{t:<{width}}  {types[t]:<{twidth}}  {counts}")
    return 0


def _ros2_parser(sub, name: str, summary: str) -> None:
    p = sub.add_parser(
        name,
        help=summary,
        description="ROS 2 over rmw_zenoh. `topics`: the topics and types that the liveliness tokens of domain "
        "--domain show (@ros2_lv/<domain>/...), with their publisher and subscription counts: what to give "
        "analyze --ros2 --pose-topic. Without --connect/--listen/--zenoh-config it connects like rmw_zenoh "
        "($ZENOH_SESSION_CONFIG_URI, else tcp/localhost:7447, as a peer with gossip scouting).",
        epilog="Example: pagstream ros2 topics --domain 0 --connect tcp/127.0.0.1:7447",
    )
    p.add_argument("action", choices=["topics"])
    p.add_argument("--domain", type=int, default=0, metavar="ID", help="ROS_DOMAIN_ID (default 0)")
    p.add_argument("--wait", type=float, default=2.0, metavar="S", help="how long to wait for tokens (default 2)")
    p.add_argument("--json", action="store_true", help="print nodes and topics as JSON")
    options.zenoh(p)
    p.set_defaults(run=ros2)


_PARSERS = {
    "import": _import_parser,
    "replay": _replay_parser,
    "record": _record_parser,
    "recover": _recover_parser,
    "router": _router_parser,
    "ros2": _ros2_parser,
}


def register(sub, name: str, summary: str) -> None:
    """Declare command ``name``'s parser on the subparsers ``sub``."""
    _PARSERS[name](sub, name, summary)
