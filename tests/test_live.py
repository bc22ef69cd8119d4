"""The live path over real zenoh sessions on 127.0.0.1: replay, record, recover, analyze."""

import collections
import json
import signal
import time

import numpy as np
import zenoh
from mcap.reader import make_reader

from pagstream import records as rec
from pagstream.analyzers.processes import free_port
from pagstream.recorders.sources import read_run
from pagstream.recorders.zenoh_io import reliable_publisher, wait_matching, zenoh_config

from .conftest import RECORDINGS
from .proc import call, finish, last_json, outputs_by_robot, run, start, topic_counts, wait_line

ROBOTS_AGAIN = 20  # robots replayed again and again into one analyzer, their runs ending together
FOUR = [
    RECORDINGS / "20121127-HIROSA-S-02.mcap",
    RECORDINGS / "20160930-HIRO_ERROR-06.mcap",
    RECORDINGS / "XX.mcap",
    RECORDINGS / "XX-r0.1745.mcap",
]


def test_live_analysis_equals_the_offline_one_for_four_robots(tmp_path):
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    an = start("analyze", "--listen", ep, "--record", str(tmp_path / "live.mcap"), "--idle", "30")
    try:
        wait_line(an, "analyzing")
        t0 = time.monotonic()
        rep = run("replay", *map(str, FOUR), "--rate", "0", "--expect", "1", "--connect", ep, "--json")
        wall = time.monotonic() - t0
        assert rep.returncode == 0, rep.stderr
        report = json.loads(rep.stdout.strip().splitlines()[-1])
        assert 0 < report["send_s"] < wall - report["drain_s"]  # the sending alone: no start, no confirmations
        time.sleep(1.0)
    finally:
        code, out, err = finish(an)
    assert code == 0, err
    off = run("analyze", "--mcap", *map(str, FOUR), "--record", str(tmp_path / "off.mcap"))
    assert off.returncode == 0, off.stderr
    live, offline = outputs_by_robot(tmp_path / "live.mcap"), outputs_by_robot(tmp_path / "off.mcap")
    assert sorted(live) == ["robot-0", "robot-1", "robot-2", "robot-3"]
    for robot in live:
        assert live[robot]["grammar"] == offline[robot]["grammar"], robot
        assert live[robot]["annotation"] == offline[robot]["annotation"], robot
        assert live[robot]["annotation"][-1]["final"] is True
    r0 = read_run(FOUR[0])
    assert [g["symbol"] for g in live["robot-0"]["grammar"]] == r0.encode().symbol.tolist()
    assert last_json(out)["stats"]["faults"] == {}


def test_batched_replay_gives_the_same_analysis_and_recording(tmp_path):
    from .test_foxglove import validate_file

    ep = f"tcp/127.0.0.1:{free_port()}"
    an = start("analyze", "--listen", ep, "--record", str(tmp_path / "live.mcap"), "--idle", "30")
    try:
        wait_line(an, "analyzing")
        args = ["--rate", "0", "--batch", "10", "--stagger", "0.005", "--expect", "1", "--connect", ep, "--json"]
        rep = run("replay", *map(str, FOUR), *args)
        assert rep.returncode == 0, rep.stderr
        sent = last_json(rep.stdout)["sent"]
        time.sleep(1.0)
    finally:
        code, out, err = finish(an)
    assert code == 0, err
    assert "pag/robot-0/poses" in sent and "pag/robot-0/pose" not in sent
    off = run("analyze", "--mcap", *map(str, FOUR), "--record", str(tmp_path / "off.mcap"))
    assert off.returncode == 0, off.stderr
    live, offline = outputs_by_robot(tmp_path / "live.mcap"), outputs_by_robot(tmp_path / "off.mcap")
    assert sorted(live) == sorted(offline) == ["robot-0", "robot-1", "robot-2", "robot-3"]
    for robot in live:
        assert live[robot] == offline[robot], robot
    stats = last_json(out)["stats"]
    assert stats["faults"] == {}
    assert stats["robots"]["robot-0"]["poses"] == read_run(FOUR[0]).t.size
    # the recording keeps the batches, and reads back as the original poses
    assert validate_file(tmp_path / "live.mcap")["pag.PoseBatch"] == sum(
        v for k, v in sent.items() if k.endswith("/poses")
    )
    from pagstream.recorders.sources import read_runs

    back = {r.robot: r for r in read_runs(tmp_path / "live.mcap")}
    for i, path in enumerate(FOUR):
        orig = read_run(path)
        assert np.array_equal(back[f"robot-{i}"].t, orig.t) and np.array_equal(back[f"robot-{i}"].xyz, orig.xyz)
        assert back[f"robot-{i}"].transitions == orig.transitions


def test_twenty_robots_at_full_speed_lose_nothing(tmp_path):
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    recs = sorted(RECORDINGS.glob("*.mcap"))[:20]
    rec = start("record", "-o", str(tmp_path / "all.mcap"), "--listen", ep, "--json")
    try:
        wait_line(rec, "recording")
        rep = run("replay", *map(str, recs), "--rate", "0", "--connect", ep, "--json", timeout=300)
        assert rep.returncode == 0, rep.stderr
        sent = last_json(rep.stdout)["sent"]
        time.sleep(1.0)
    finally:
        code, out, err = finish(rec, signal.SIGINT)
    assert code == 0, err
    assert len({k.split("/")[1] for k in sent}) == 20
    assert last_json(out)["recorded"] == {"/" + k: v for k, v in sent.items()}
    assert topic_counts(tmp_path / "all.mcap") == sent, "the file holds every message"


def test_record_killed_with_sigint_writes_a_complete_file(tmp_path):
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    rec = start("record", "-o", str(tmp_path / "r.mcap"), "--listen", ep)
    try:
        wait_line(rec, "recording")
        rep = run("replay", str(FOUR[1]), "--rate", "0", "--connect", ep, "--json")
        sent = last_json(rep.stdout)["sent"]
        time.sleep(0.5)
    finally:
        code, _, err = finish(rec, signal.SIGINT)
    assert code == 0, err
    with open(tmp_path / "r.mcap", "rb") as f:
        summ = make_reader(f).get_summary()
    assert summ is not None and summ.statistics.message_count == sum(sent.values())


def test_record_killed_with_sigkill_is_recovered_but_for_the_last_second(tmp_path):
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    broken = tmp_path / "broken.mcap"
    rec = start("record", "-o", str(broken), "--listen", ep)
    replay = None
    try:
        wait_line(rec, "recording")
        replay = start("replay", str(FOUR[0]), "--rate", "4", "--connect", ep)  # 33 s of data in ~8 s
        time.sleep(4.0)
        kill_ns = time.time_ns()
        rec.send_signal(signal.SIGKILL)
        rec.wait(10)
    finally:
        for p in (rec, replay):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait(10)
    with open(broken, "rb") as f:
        try:
            make_reader(f).get_summary()
            raise AssertionError("a killed recorder cannot have written the summary")
        except Exception as err:
            assert not isinstance(err, AssertionError)
    fixed = tmp_path / "fixed.mcap"
    res = run("recover", str(broken), "-o", str(fixed))
    assert res.returncode == 0, res.stderr
    with open(fixed, "rb") as f:
        reader = make_reader(f)
        times = [m.log_time for _, _, m in reader.iter_messages(log_time_order=False)]
    assert len(times) > 1000
    assert max(times) >= kill_ns - 1_000_000_000, "at most the last second is lost"
    run_ = read_run(fixed)
    assert run_.robot == "hiro" and np.all(np.diff(run_.t) > 0)


def _pose(t_ns: int, xyz) -> bytes:
    return rec.dumps(rec.Pose(int(t_ns), tuple(xyz)).to_json())


def test_faults_are_counted_and_skipped_and_the_analyzer_keeps_serving(tmp_path):
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    an = start("analyze", "--listen", ep, "--record", str(tmp_path / "live.mcap"), "--idle", "60")
    good = read_run(RECORDINGS / "XX+x0.0085.mcap")
    other = read_run(RECORDINGS / "XX-y0.0095.mcap")
    injected = {"garbage": 0, "bad fields": 0, "nonfinite": 0, "duplicate": 0, "backwards": 0, "unknown stream": 0}

    def session():
        return zenoh.open(zenoh_config(connect=[ep]))

    try:
        wait_line(an, "analyzing")
        s = session()
        keys = ["pag/A/pose", "pag/A/bogus", "pag/B/pose", "pag/A/outcome", "pag/B/outcome"]
        pubs = {k: reliable_publisher(s, k) for k in keys}
        assert wait_matching(list(pubs.values()), 10)
        kinds = list(injected)
        k = 0
        half = good.t.size // 2
        watch = session()
        seen_a: list[bytes] = []
        grammar_a = watch.declare_subscriber("pag/A/grammar", lambda smp: seen_a.append(smp.payload.to_bytes()))
        for i in range(good.t.size):
            if i == half:  # the publisher vanishes and comes back, once what it sent is analysed
                # (zenoh orders samples per session only: a new session's could overtake the old one's)
                want = int((good.encode().sample < half).sum())
                deadline = time.monotonic() + 30
                while len(seen_a) < want and time.monotonic() < deadline:
                    time.sleep(0.01)
                time.sleep(0.2)  # and the two faults sent after that pose
                for p in pubs.values():
                    p.undeclare()
                s.close()
                s = session()
                pubs = {k_: reliable_publisher(s, k_) for k_ in keys}
                assert wait_matching(list(pubs.values()), 10)
            t = int(good.t[i])
            pubs["pag/A/pose"].put(_pose(t, good.xyz[i]))
            for _ in range(2 if sum(injected.values()) < 1000 else 0):
                kind = kinds[k % len(kinds)]
                k += 1
                if sum(injected.values()) >= 1000:
                    break
                injected[kind] += 1
                if kind == "garbage":
                    pubs["pag/A/pose"].put(b"\x00\xffnot json")
                elif kind == "bad fields":
                    pubs["pag/A/pose"].put(json.dumps({"timestamp": rec.stamp(t)}).encode())
                elif kind == "nonfinite":
                    pubs["pag/A/pose"].put(
                        b'{"timestamp":{"sec":%d,"nsec":%d},"pose":{"position":{"x":NaN,"y":0,"z":Infinity}}}'
                        % (t // 10**9, t % 10**9)
                    )
                elif kind == "duplicate":
                    pubs["pag/A/pose"].put(_pose(t, good.xyz[i] + 0.05))
                elif kind == "backwards":
                    pubs["pag/A/pose"].put(_pose(max(t - 10_000_000, 0) if i else 0, good.xyz[i] + 0.05))
                else:
                    pubs["pag/A/bogus"].put(b"{}")
        assert sum(injected.values()) == 1000
        pubs["pag/A/outcome"].put(rec.dumps(rec.Outcome(int(good.t[-1]), "failure").to_json()))
        # the analyzer is up and serves another robot after all that
        for i in range(other.t.size):
            pubs["pag/B/pose"].put(_pose(int(other.t[i]), other.xyz[i]))
        pubs["pag/B/outcome"].put(rec.dumps(rec.Outcome(int(other.t[-1]), "failure").to_json()))
        time.sleep(1.5)
        assert an.poll() is None, "the analyzer is still running"
        for p in pubs.values():
            p.undeclare()
        s.close()
        grammar_a.undeclare()
        watch.close()
    finally:
        code, out, err = finish(an)
    assert code == 0, err
    stats = last_json(out)["stats"]
    # backwards at the first sample is a duplicate of time 0
    assert stats["faults"]["A"] == {k: v for k, v in injected.items() if v}
    assert "B" not in stats["faults"]
    for kind in injected:
        assert sum(f"robot A: {kind}" in line for line in err.splitlines()) == 1, f"{kind} logged once"
    got = outputs_by_robot(tmp_path / "live.mcap")
    assert [g["symbol"] for g in got["A"]["grammar"]] == good.encode().symbol.tolist()
    assert [g["symbol"] for g in got["B"]["grammar"]] == other.encode().symbol.tolist()


def test_analyze_logs_to_rerun_on_the_same_timelines(tmp_path):
    from .rrd import ns, rows, store

    out = tmp_path / "analyze.rrd"
    res = run("analyze", "--mcap", str(FOUR[2]), "--rerun", f"save:{out}")
    assert res.returncode == 0, res.stderr
    r = read_run(FOUR[2])
    g = r.encode()
    s = store(out)
    sym = rows(s, "/robots/hiro/grammar/symbol")
    assert ns(sym) == g.time.tolist() and sym.column("sample").to_pylist() == g.sample.tolist()
    assert rows(s, "/robots/hiro/position/x").num_rows == r.t.size
    assert rows(s, "/robots/hiro/behavior/score/approach").num_rows == g.symbol.size


def _replayed(paths, faults: bool, loops: int = 1) -> list[tuple[str, bytes, None, bytes]]:
    """What replay sends for ``paths`` (sequence-numbered attachments), with bad messages mixed in."""
    from pagstream.recorders.replay import fleet_plan, replay_schedule
    from pagstream.recorders.zenoh_io import pack_attachment

    sched = replay_schedule(fleet_plan(paths), stagger=0.005, loops=loops)
    seqs: dict[str, int] = {}
    msgs = []
    for i, (_, _, key, data) in enumerate(sched):
        if faults and i % 97 == 5:  # the same pose again (duplicate), NaN, garbage, a bad wrench
            bad = {0: data, 1: data.replace(b'"x":', b'"x":NaN,"_":', 1), 2: b"{not json", 3: b'{"force":1}'}
            bad_key = key if i % 4 != 3 else key.rsplit("/", 1)[0] + "/wrench"
            n = seqs.get(bad_key, 0)
            seqs[bad_key] = n + 1
            msgs.append((bad_key, bad[i % 4], None, pack_attachment(n, 9, t_ns=10_000 + i)))
        n = seqs.get(key, 0)
        seqs[key] = n + 1
        msgs.append((key, data, None, pack_attachment(n, 9, t_ns=i)))
    return msgs


def test_wrenches_nothing_reads_are_counted_and_refused_as_parsed_ones():
    """Without a consumer of wrenches (no Rerun view, a kind model without wrench columns) a
    wrench is only checked (``Wrench.check_bytes``): the same messages received, the same ones
    refused under the same fault, as when every wrench is parsed (``--record`` parses them)."""
    from pagstream.analyzers.live import Analyzer
    from pagstream.recorders.zenoh_io import pack_attachment

    good = rec.dumps(rec.Wrench(5, (1.0, 2.0, 3.0), (0.1, 0.2, 0.3)).to_json())
    payloads = [
        good,
        good.replace(b'"x":1.0', b'"x":NaN', 1),  # a non-finite force: refused (records.WRENCH_LIMIT)
        good.replace(b'"x":1.0', b'"x":1', 1),  # an int for a float
        good.replace(b'"sec":0', b'"sec":10000000000', 1),  # beyond int64 ns: refused
        b'{"force":1}',
        b"{not json",
        good.replace(b'"sec":0', b'"sec":9000000000', 1),  # past the typed path's bound, still valid
    ]

    def counters(**kw):
        an = Analyzer(**kw)
        an.handle_many([("pag/a/wrench", d, 0, pack_attachment(i, 3)) for i, d in enumerate(payloads)])
        return an.totals()

    checked, parsed = counters(), counters(record=lambda k, d, t: None)
    assert checked["faults"] == {"bad fields": 3, "garbage": 1}, checked["faults"]
    assert checked["received"] == len(payloads) and checked == parsed


def test_a_drained_queue_gives_what_one_message_at_a_time_gives_faults_included():
    """``handle_many`` takes a robot's consecutive poses as one batch: for any burst size the
    outputs of every robot, the send time each output carries (that of the pose that completed
    it) and the counters are those of handling the messages one by one."""
    from pagstream.analyzers.live import Analyzer
    from pagstream.analyzers.model_files import load_models

    models = load_models()
    msgs = _replayed([FOUR[0], FOUR[2], FOUR[3]], faults=True)

    def analyze(burst: int):
        outs: dict[str, list] = {}
        an = Analyzer(models=models, emit=lambda r, s, d, lt, att: outs.setdefault(r, []).append((s, d, att)))
        if burst == 1:
            for key, data, _, att in msgs:
                an.handle(key, data, 0, attachment=att)
        else:
            for i in range(0, len(msgs), burst):
                an.handle_many([(k, d, 0, a) for k, d, _, a in msgs[i : i + burst]])
        an.close()
        return outs, an.totals()

    one, totals = analyze(1)
    assert set(totals["faults"]) == {"bad fields", "duplicate", "garbage", "nonfinite"}, totals["faults"]
    assert totals["received"] == len(msgs) and totals["lost"] == 0
    grammar = [(d, att) for s, d, att in one["robot-0"] if s == "grammar"]
    assert len(grammar) == read_run(FOUR[0]).encode().symbol.size
    assert len({att for _, att in grammar}) == len(grammar)  # each symbol: its own pose's send time
    for burst in (3, 64, 512, len(msgs)):
        assert analyze(burst) == (one, totals), burst


def test_keys_and_attachments_of_the_wrong_type_are_counted_faults_never_a_crash():
    """A caller handing ``handle_many`` what zenoh never gives (a bytes key, an attachment that is
    an int, a str or a float) gets one fault per message, skipped; the next good message is taken."""
    from pagstream.analyzers.live import Analyzer
    from pagstream.recorders.zenoh_io import pack_attachment

    msgs = [m for m in _replayed([FOUR[0]], faults=False)[:40] if m[0].endswith("/pose")]
    odd = [(k.encode(), d, 0, a) for k, d, _, a in msgs[:1]] + [
        (k, d, 0, bad) for (k, d, _, _), bad in zip(msgs[1:4], (300, "abc", 1.5), strict=True)
    ]
    an = Analyzer()
    an.handle_many([*odd, (msgs[4][0], msgs[4][1], 0, bytearray(pack_attachment(0, 9)))])
    totals = an.totals()
    assert totals["faults"] == {"bad key": 1, "bad attachment": 3} and totals["received"] == 1
    assert an.robots["hiro"].poses == 1


def test_what_close_makes_carries_no_other_message_s_send_time():
    """The final annotations ``close`` makes are caused by no message: they carry no attachment
    (they carried the last message handled, another robot's), for any burst size."""
    from pagstream.analyzers.live import Analyzer
    from pagstream.analyzers.model_files import load_models

    models = load_models()
    msgs = _replayed([FOUR[0]], faults=False)[:640] + _replayed([FOUR[1]], faults=False)[:5]
    msgs = [(k.replace(k.split("/")[1], "late") if i >= 640 else k, d, t, a) for i, (k, d, t, a) in enumerate(msgs)]
    for burst in (1, 5, 512):
        outs: list = []
        an = Analyzer(models=models, emit=lambda r, s, d, lt, att, outs=outs: outs.append((r, s, d, att)))
        for i in range(0, len(msgs), burst):
            an.handle_many([(k, d, 0, a) for k, d, _, a in msgs[i : i + burst]])
        before = len(outs)
        an.close()
        finals = outs[before:]
        assert {r for r, *_ in finals} == {"hiro", "late"} and any(b'"final":true' in d for _, _, d, _ in finals)
        assert [att for *_, att in finals] == [None] * len(finals), burst


def test_annotations_made_later_are_the_ones_made_at_once():
    """``defer_annotations`` (the zenoh intake's mode): the grammar goes out first and the
    annotations when the intake is idle, a run's end (its outcome) waiting with them; whatever the
    bursts and however often ``annotate_some`` and ``tick`` run, each stream carries what handling
    the messages one by one gives (payloads, send times, order), and so do the counters, over two
    runs of each robot (the second run's poses come while the first run's end may still wait)."""
    import random

    from pagstream.analyzers.live import Analyzer
    from pagstream.analyzers.model_files import load_models

    models = load_models()
    msgs = _replayed([FOUR[0], FOUR[1], FOUR[3]], faults=True, loops=2)

    def by_stream(outs: dict[str, list]) -> dict:
        split = {}
        for robot, items in outs.items():
            for s, d, att in items:
                sub = s if s != "log" else "log-grammar" if b'"grammar #' in d else "log-annotation"
                split.setdefault((robot, sub), []).append((d, att))
        return split

    def analyzer(outs: dict[str, list], defer: bool) -> Analyzer:
        emit = lambda r, s, d, lt, att: outs.setdefault(r, []).append((s, d, att))  # noqa: E731
        return Analyzer(models=models, emit=emit, defer_annotations=defer)

    outs: dict[str, list] = {}
    an = analyzer(outs, False)
    for key, data, _, att in msgs:
        an.handle(key, data, 0, attachment=att)
    an.close()
    one, totals = by_stream(outs), an.totals()
    assert {s for _, s in one} == {"grammar", "annotation", "log-grammar", "log-annotation"}
    assert totals["runs"] == 6 and "backwards" not in totals["faults"]
    assert sum(b'"final":true' in d for (_, s), items in one.items() if s == "annotation" for d, _ in items) == 6
    for seed in range(3):
        rng = random.Random(seed)
        outs = {}
        an = analyzer(outs, True)
        i, waited, ends = 0, 0, 0
        while i < len(msgs):
            n = rng.choice((1, 7, 64, 512))
            an.handle_many([(k, d, 0, a) for k, d, _, a in msgs[i : i + n]])
            i += n
            waited, ends = max(waited, an._n_later), ends + len(an._ends)
            for _ in range(rng.choice((0, 0, 1, 3))):
                an.annotate_some()
            if rng.random() < 0.05:  # the serving loop's tick makes what waited since the last one
                an.tick()
        an.close()
        assert waited > 0 and ends > 0  # annotations and runs' ends did wait
        assert by_stream(outs) == one and an.totals() == totals, seed


def test_runs_ending_together_each_get_their_final_annotation_and_the_next_runs_are_taken():
    """The bench's paced rounds, over real zenoh: 20 robots replaying one recording, so their runs
    end within 5 ms of each other (their ends wait with the annotations, the zenoh intake's mode),
    twice per replay (the next run's poses right behind the end), and the replay three times into one
    analyzer (each replay's clocks start again). Every run gets one final annotation before the
    next replay starts, so no pose of a later run is refused as backwards and every run is counted."""
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    an = start("analyze", "--listen", ep, "--idle", "600")
    finals: list[str] = []
    try:
        wait_line(an, "analyzing")
        with zenoh.open(zenoh_config(connect=[ep])) as s:
            sub = s.declare_subscriber(
                "pag/*/annotation",
                lambda smp: finals.append(str(smp.key_expr)) if b'"final"' in smp.payload.to_bytes() else None,
            )
            time.sleep(0.5)
            for round_, rate in enumerate(("4", "0", "4"), 1):
                args = ["--robot", "r", "--rate", rate, "--loop", "2", "--stagger", "0.005", "--expect", "1"]
                rep = run("replay", *[str(FOUR[2])] * ROBOTS_AGAIN, *args, "--connect", ep, "--json")
                assert rep.returncode == 0, rep.stderr
                deadline = time.monotonic() + 30
                while len(finals) < 2 * ROBOTS_AGAIN * round_ and time.monotonic() < deadline:
                    time.sleep(0.05)
                assert len(finals) == 2 * ROBOTS_AGAIN * round_, f"replay {round_}: {len(finals)} final annotations"
            sub.undeclare()
    finally:
        code, out, err = finish(an)
    assert code == 0, err
    assert collections.Counter(finals) == {f"pag/r-{i}/annotation": 6 for i in range(ROBOTS_AGAIN)}
    totals = last_json(out)["stats"]["totals"]
    assert totals["runs"] == 6 * ROBOTS_AGAIN and totals["lost"] == 0 and totals["faults"] == {}, totals


def test_the_intake_gathers_a_trickle_into_bursts_and_loses_nothing():
    """``zenoh_io.drain`` with ``gather``: samples that trickle in (one every 0.2 ms, robots paced at
    their rate) are taken in bursts of several, every one of them in order, and the loop ends once
    the subscriber is undeclared."""
    import threading

    from pagstream.recorders.zenoh_io import drain

    port = free_port()
    got: list[list[int]] = []
    with (
        zenoh.open(zenoh_config(listen=[f"tcp/127.0.0.1:{port}"])) as rx,
        zenoh.open(zenoh_config(connect=[f"tcp/127.0.0.1:{port}"])) as tx,
    ):
        sub = rx.declare_subscriber("pag/t/pose", zenoh.handlers.FifoChannel(4096))
        worker = threading.Thread(
            target=drain,
            args=(sub.handler, lambda ss: got.append([int(s.payload.to_bytes()) for s in ss]), 512, None, 0.002),
        )
        worker.start()
        pub = reliable_publisher(tx, "pag/t/pose")
        assert wait_matching([pub], 10.0)
        for i in range(1000):
            pub.put(str(i).encode())
            time.sleep(0.0002)
        deadline = time.monotonic() + 10
        while sum(map(len, got)) < 1000 and time.monotonic() < deadline:
            time.sleep(0.01)
        sub.undeclare()
        worker.join(10.0)
    assert not worker.is_alive()
    assert [i for burst in got for i in burst] == list(range(1000))
    assert len(got) < 500  # gathered: far fewer bursts than samples


def test_keys_declared_by_the_intake_while_their_samples_flow_lose_and_reorder_nothing():
    """The intake declares each key at its first sample (``zenoh_io.DeclaredKeys``, so zenoh routes
    the rest from a cache); the sender's peer switches to the declaration's number mid-stream. Two
    robots' interleaved streams still arrive complete and in order, each key is declared once, the
    limit bounds the declarations and closing undeclares them."""
    import threading

    from pagstream.analyzers.live import _taker
    from pagstream.recorders.zenoh_io import DeclaredKeys, drain

    class Collect:
        def __init__(self):
            self.got: list[tuple[str, int]] = []

        def handle_many(self, msgs, now=None):
            self.got.extend((k, int(d)) for k, d, _, _ in msgs)

    keys = ["pag/a/pose", "pag/a/outcome", "pag/b/pose", "pag/b/wrench"]
    port = free_port()
    an = Collect()
    with (
        zenoh.open(zenoh_config(listen=[f"tcp/127.0.0.1:{port}"])) as rx,
        zenoh.open(zenoh_config(connect=[f"tcp/127.0.0.1:{port}"])) as tx,
    ):
        declared = DeclaredKeys(rx, limit=3)
        sub = rx.declare_subscriber("pag/*/*", zenoh.handlers.FifoChannel(64))  # small: the sender waits too
        worker = threading.Thread(target=drain, args=(sub.handler, _taker(an, threading.Lock(), None, declared)))
        worker.start()
        pubs = [reliable_publisher(tx, k) for k in keys]
        assert wait_matching(pubs, 10.0)
        for i in range(4000):
            pubs[i % 4].put(str(i).encode())
        deadline = time.monotonic() + 10
        while len(an.got) < 4000 and time.monotonic() < deadline:
            time.sleep(0.01)
        sub.undeclare()
        worker.join(10.0)
        assert sorted(declared.keys) == sorted(keys[:3])  # at most the limit, in arrival order
        declared.close()
        assert declared.keys == {}
    assert not worker.is_alive()
    assert an.got == [(keys[i % 4], i) for i in range(4000)]


def test_a_robot_whose_first_run_does_not_fit_the_models_is_warned_about_once(caplog):
    """The live analyzer checks each robot's first run against what the models were trained on
    (``Task.mismatches``, as ``analyze --mcap`` and ``review`` do): a robot whose samples come 20x
    less often gets one warning line, once (its second run is not checked again), a robot that fits
    none; with ``--strict`` the analyzer's ``error`` says why (the serving loop stops on it, exit 2)."""
    import logging

    from pagstream.analyzers.live import Analyzer
    from pagstream.analyzers.model_files import load_models

    models = load_models()
    msgs = _replayed([FOUR[0]], faults=False, loops=2)
    slow = []
    for key, data, _, _ in msgs:
        stream = key.rsplit("/", 1)[1]
        if stream == "pose":
            p = rec.Pose.from_json(rec.loads(data))
            data = rec.dumps(rec.Pose(p.t_ns * 20, p.xyz, p.quat, p.frame_id).to_json())
        if stream in ("pose", "outcome"):
            slow.append((f"pag/slow/{stream}", data, None, None))
    for strict in (False, True):
        caplog.clear()
        an = Analyzer(models=models, defer_annotations=True, fit_check=True, strict=strict)
        with caplog.at_level(logging.WARNING, logger="pagstream"):
            for i in range(0, max(len(msgs), len(slow)), 256):
                an.handle_many(msgs[i : i + 256] + slow[i : i + 256])
                while an.annotate_some():
                    pass
            an.close()
        lines = [r.getMessage() for r in caplog.records if "first run" in r.getMessage()]
        assert an.totals()["runs"] == 4 and an.totals()["faults"] == {}
        if strict:
            assert lines == [] and "robot slow's first run" in str(an.error) and "--strict" in str(an.error)
        else:
            assert an.error is None and len(lines) == 1, lines
            assert lines[0].startswith("robot slow's first run: the ") and "samples come every" in lines[0]
            assert "behavior (" in lines[0] and "behavior.pagmodel)" in lines[0], lines[0]  # the files are named


def test_a_first_behavior_the_model_never_saw_is_warned_per_robot_and_strict_stops(caplog):
    """A run's first transition comes before its first pose: the first-run fit check sees it too
    (it did not, so a task whose first phase the model never saw was not warned about, nor refused
    with ``--strict``), and the per-name warning is said once for each robot that uses the name."""
    import logging

    from pagstream.analyzers.live import Analyzer
    from pagstream.analyzers.model_files import load_models

    models = load_models()
    first = read_run(FOUR[0]).transitions[0][1]
    msgs = []
    for key, data, _, _ in _replayed([FOUR[0]], faults=False):
        stream = key.rsplit("/", 1)[1]
        if stream == "transition" and json.loads(data)["behavior"] == first:
            data = data.replace(first.encode(), b"travel")
        msgs += [(f"pag/{robot}/{stream}", data, None, None) for robot in ("A", "B")]
    for strict in (False, True):
        caplog.clear()
        an = Analyzer(models=models, defer_annotations=True, fit_check=True, strict=strict)
        with caplog.at_level(logging.WARNING, logger="pagstream"):
            an.handle_many(msgs)
            while an.annotate_some():
                pass
            an.close()
        said = [r.getMessage() for r in caplog.records]
        assert sum("behavior 'travel' is not one the model knows" in m for m in said) == 2, said
        fit = [m for m in said if "first run" in m]
        if strict:
            assert fit == [] and "travel" in str(an.error) and "--strict" in str(an.error)
        else:
            assert an.error is None and len(fit) == 2 and all("travel" in m for m in fit), fit


def test_a_message_over_zenohs_size_limit_never_reaches_the_analyzer_and_is_counted_lost(tmp_path):
    """zenoh drops a message longer than ``transport/link/rx/max_message_size`` (1 GiB by default)
    before any callback, and the link stays up: the analyzer never sees it, and a sender that
    numbers its messages (replay's attachments) has it counted as lost, the rest analysed."""
    from pagstream.recorders.zenoh_io import pack_attachment

    ep = f"tcp/127.0.0.1:{free_port()}"
    cfg = {"mode": "peer", "listen": {"endpoints": [ep]}, "scouting": {"multicast": {"enabled": False}},
           "transport": {"link": {"rx": {"max_message_size": 100_000}}}}  # fmt: skip
    (tmp_path / "z.json5").write_text(json.dumps(cfg))
    an = start("analyze", "--zenoh-config", str(tmp_path / "z.json5"))
    try:
        wait_line(an, "analyzing")
        with zenoh.open(zenoh_config(connect=[ep])) as s:
            pub = reliable_publisher(s, "pag/big/pose")
            assert wait_matching([pub], 10.0)
            for i in range(30):
                data = rec.dumps(rec.Pose(10**9 + i * 5_000_000, (0.001 * i, 0.0, 0.0)).to_json())
                pub.put(
                    data[:-1] + b',"pad":"' + b"x" * 200_000 + b'"}' if i == 10 else data,
                    attachment=pack_attachment(i, 42),
                )
            time.sleep(1.0)
    finally:
        code, out, err = finish(an)
    assert code == 0, err
    totals = last_json(out)["stats"]["totals"]
    assert (totals["poses"], totals["received"], totals["lost"], totals["faults"]) == (29, 29, 1, {}), totals
    assert "1 message(s) lost on pag/big/pose (sequence number 11, expected 10)" in err


def test_an_analyzer_stopped_longer_than_idle_does_not_take_its_own_backlog_for_silence():
    """SIGSTOP the analyzer for 3.5 s (longer than ``--idle 2``) while a robot streams at its
    rate: when it runs again, the robot's messages wait in its own queue, so its run is neither
    closed nor split in two (one run, nothing evicted, every message confirmed)."""
    one = RECORDINGS / "20160930-HIRO_ERROR-06.mcap"  # 10 s
    ep = f"tcp/127.0.0.1:{free_port()}"
    an = start("analyze", "--listen", ep, "--idle", "2")
    rep = None
    try:
        wait_line(an, "analyzing")
        rep = start("replay", str(one), "--rate", "1", "--expect", "1", "--connect", ep)
        wait_line(rep, "sending")
        time.sleep(2.0)
        an.send_signal(signal.SIGSTOP)
        try:
            time.sleep(3.5)
        finally:
            an.send_signal(signal.SIGCONT)
        _, rerr = rep.communicate(timeout=60)
        assert rep.returncode == 0, rerr
    finally:
        an.send_signal(signal.SIGCONT)
        code, out, err = finish(an)
        if rep is not None and rep.poll() is None:
            finish(rep)
    assert code == 0, err
    assert "state dropped" not in err, err
    totals = last_json(out)["stats"]["totals"]
    assert totals["runs"] == 1 and totals.get("evicted", 0) == 0, totals


def test_an_analyzer_that_reaches_nobody_says_so_once_it_is_ready():
    ep = f"tcp/127.0.0.1:{free_port()}"
    res = call("analyze", "--connect", ep, "--duration", "0.2")
    assert res.returncode == 0, res.stderr
    assert f"reached no zenoh router or peer at {ep} yet" in res.stderr
    with zenoh.open(zenoh_config(listen=[ep])):
        res = call("analyze", "--connect", ep, "--duration", "0.2")
    assert res.returncode == 0 and "reached no zenoh router" not in res.stderr, res.stderr
