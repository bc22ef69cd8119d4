"""Never crash, never lose silently: the live path over real zenoh sessions and processes on 127.0.0.1.

A stalled analyzer, analyzers that start late behind a router, peers behind a router, a far-future
timestamp, robots that go quiet: each either changes nothing or is counted and reported."""

import json
import re
import signal
import time

import pytest
import zenoh

from pagstream import records as rec
from pagstream.analyzers.live import STATS_FULL_MAX, STATS_TOP, Analyzer, shard_of
from pagstream.analyzers.processes import free_port
from pagstream.recorders.sources import read_run
from pagstream.recorders.zenoh_io import pack_attachment, reliable_publisher, wait_matching, zenoh_config

from .conftest import RECORDINGS
from .proc import call, finish, last_json, outputs_by_robot, run, start, topic_counts, wait_line

HIRO = sorted(RECORDINGS.glob("20121127-HIROSA-S-*.mcap"))  # ten real runs, ~98k messages at --rate 0
FOUR = [
    RECORDINGS / "20121127-HIROSA-S-02.mcap",
    RECORDINGS / "20160930-HIRO_ERROR-06.mcap",
    RECORDINGS / "XX.mcap",
    RECORDINGS / "XX-r0.1745.mcap",
]


def _per_robot(counts: dict[str, int]) -> dict[str, int]:
    out: dict[str, int] = {}
    for k, n in counts.items():
        out[k.split("/")[1]] = out.get(k.split("/")[1], 0) + n
    return out


@pytest.mark.parametrize("stall", [3.0, 6.5])
def test_a_stalled_analyzer_loses_nothing_or_replay_names_what_it_lost(tmp_path, stall):
    """SIGSTOP the analyzer for ``stall`` s while replay sends at --rate 0. zenoh closes a link
    blocked for 5 s, so 6.5 s loses messages: replay must then exit 3 naming the robots, with
    counts that match what the analyzer got; 3 s must lose nothing (or, again, say so)."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    live = tmp_path / "live.mcap"
    an = start("analyze", "--listen", ep, "--record", str(live), "--idle", "120")
    rp = None
    try:
        wait_line(an, "analyzing")
        rp = start("replay", *map(str, HIRO), "--rate", "0", "--expect", "1", "--drain", "15", "--connect", ep,
                   "--json")  # fmt: skip
        wait_line(rp, "sending")
        time.sleep(0.3)
        an.send_signal(signal.SIGSTOP)
        try:
            time.sleep(stall)
        finally:
            an.send_signal(signal.SIGCONT)
        out, err = rp.communicate(timeout=120)
        code = rp.returncode
    finally:
        if rp is not None and rp.poll() is None:
            finish(rp)
        an.send_signal(signal.SIGCONT)
        acode, aout, aerr = finish(an)
    assert acode == 0, aerr
    assert code in (0, 3), err
    rep = last_json(out)
    sent, confirmed = rep["sent"], rep["confirmed"]
    stats = last_json(aout)["stats"]
    got = {r: s.get("received", 0) for r, s in stats["robots"].items()}
    sent_r, confirmed_r = _per_robot(sent), _per_robot(confirmed)
    assert len(sent_r) == 10 and sum(sent.values()) > 90_000
    # what replay says was confirmed is what the analyzer says it received, robot by robot
    assert {r: got.get(r, 0) for r in sent_r} == confirmed_r
    lost = {r: sent_r[r] - confirmed_r[r] for r in sent_r if confirmed_r[r] < sent_r[r]}
    print(f"stall {stall} s: exit {code}, sent {sum(sent.values())}, confirmed {sum(confirmed.values())}, "
          f"unconfirmed {sum(lost.values())} on {len(lost)} robots; analyzer counted lost "
          f"{stats['totals']['lost']}")  # fmt: skip
    if code == 0:
        assert not lost and confirmed == sent and rep["unconfirmed"] == {}
        assert stats["totals"]["lost"] == 0
        inputs = {k: v for k, v in topic_counts(live).items() if k.split("/")[-1] in rec.INPUT_STREAMS}
        assert inputs == sent, "the analyzer's record holds every input"
        poses = sum(v for k, v in sent.items() if k.endswith("/pose"))
        assert stats["totals"]["poses"] == poses
    else:
        assert lost and rep["unconfirmed"] == {k: sent[k] - confirmed[k] for k in sent if confirmed[k] < sent[k]}
        line = [ln for ln in err.splitlines() if ln.startswith("pagstream: error:")]
        assert len(line) == 1 and f"{sum(lost.values())} of {sum(sent.values())} messages not confirmed" in line[0]
        for r, n in lost.items():
            assert f"{r} ({n})" in line[0], r
        for r in set(sent_r) - set(lost):
            assert f"{r} (" not in line[0]
    if stall < 5:
        assert code == 0, "a stall shorter than zenoh's 5 s block limit loses nothing"


def test_replay_waits_for_late_sharded_analyzers_behind_a_router(tmp_path):
    ep = f"tcp/127.0.0.1:{free_port()}"
    recs = sorted(RECORDINGS.glob("*.mcap"))[:8]
    router = start("router", "--listen", ep)
    procs = [router]
    try:
        wait_line(router, "zenoh router")
        rec_ = start("record", "--mode", "client", "--connect", ep, "-o", str(tmp_path / "router.mcap"))
        procs.append(rec_)
        wait_line(rec_, "recording")  # a subscriber to everything is there from the start
        rp = start("replay", *map(str, recs), "--rate", "0", "--expect", "2", "--wait", "60", "--mode", "client",
                   "--connect", ep, "--json")  # fmt: skip
        procs.append(rp)
        wait_line(rp, "waiting up to 60 s for 2 analyzer(s)")
        time.sleep(2.0)
        shards = []
        for i in range(2):
            p = start("analyze", "--mode", "client", "--connect", ep, "--shard", f"{i}/2", "--idle", "120",
                      "--record", str(tmp_path / f"shard{i}.mcap"))  # fmt: skip
            procs.append(p)
            shards.append(p)
        out, err = rp.communicate(timeout=180)
        assert rp.returncode == 0, err
        time.sleep(0.5)
        results = [finish(p) for p in (*shards, rec_)]
    finally:
        for p in procs:
            if p.poll() is None:
                finish(p)
    for code, _, aerr in results:
        assert code == 0, aerr
    waited = float(re.search(r"2 analyzer\(s\) ready after ([0-9.]+) s", err).group(1))
    assert waited >= 2.0, err
    rep = last_json(out)
    assert rep["confirmed"] == rep["sent"] and len(rep["analyzers"]) == 2
    robots = [f"robot-{i}" for i in range(8)]
    per_shard = [outputs_by_robot(tmp_path / f"shard{i}.mcap") for i in range(2)]
    single = call("analyze", "--mcap", *map(str, recs), "--record", str(tmp_path / "single.mcap"))  # offline
    assert single.returncode == 0, single.stderr
    ref = outputs_by_robot(tmp_path / "single.mcap")
    for r in robots:
        assert [i for i in range(2) if r in per_shard[i]] == [shard_of(r, 2)], r
        assert per_shard[shard_of(r, 2)][r] == ref[r], r  # grammar and annotations, nothing missed
    for i, (_, aout, _) in enumerate(results[:2]):
        stats = last_json(aout)["stats"]
        assert stats["faults"] == {} and stats["totals"]["lost"] == 0
        assert sorted(stats["robots"]) == [r for r in robots if shard_of(r, 2) == i]


def test_replay_expecting_analyzers_that_never_come_fails_in_one_line(tmp_path):
    ep = f"tcp/127.0.0.1:{free_port()}"
    rec_ = start("record", "--listen", ep, "-o", str(tmp_path / "r.mcap"))  # a subscriber, not an analyzer
    try:
        wait_line(rec_, "recording")
        rp = run("replay", str(FOUR[2]), "--rate", "0", "--expect", "1", "--wait", "1", "--connect", ep, timeout=60)
    finally:
        finish(rec_)
    assert rp.returncode == 2
    errors = [ln for ln in rp.stderr.splitlines() if ln.startswith("pagstream: error:")]
    assert len(errors) == 1 and "saw 0 of the 1 analyzer(s) expected" in errors[0], rp.stderr
    assert "waiting up to 1 s for 1 analyzer(s)" in rp.stderr
    assert "sent" not in rp.stdout


def test_peer_mode_through_a_router_exchanges_data(tmp_path):
    """No --mode (zenoh's default, peer) on either side, both --connect to `pagstream router`."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    two = FOUR[:2]
    router = start("router", "--listen", ep)
    an = None
    try:
        wait_line(router, "zenoh router")
        an = start("analyze", "--connect", ep, "--idle", "120", "--record", str(tmp_path / "live.mcap"))
        wait_line(an, "analyzing")
        rp = run("replay", *map(str, two), "--rate", "0", "--expect", "1", "--connect", ep, "--json", timeout=120)
        assert rp.returncode == 0, rp.stderr
        time.sleep(0.5)
        acode, aout, aerr = finish(an)
    finally:
        for p in (an, router):
            if p is not None and p.poll() is None:
                finish(p)
    assert acode == 0, aerr
    rep = last_json(rp.stdout)
    assert rep["confirmed"] == rep["sent"] and sum(rep["sent"].values()) > 10_000
    off = call("analyze", "--mcap", *map(str, two), "--record", str(tmp_path / "off.mcap"))  # the offline reference
    assert off.returncode == 0, off.stderr
    assert outputs_by_robot(tmp_path / "live.mcap") == outputs_by_robot(tmp_path / "off.mcap")
    assert last_json(aout)["stats"]["totals"]["received"] == sum(rep["sent"].values())


def _pose(t_ns: int, xyz) -> bytes:
    return rec.dumps(rec.Pose(int(t_ns), tuple(xyz)).to_json())


def test_one_far_future_timestamp_costs_one_pose_not_the_run(tmp_path):
    """Robot F gets one pose per message, robot G batches of 10; each gets one pose stamped
    sec = 9e9 (year 2255) in the middle of its run. The analyzer refuses it as ``future`` (it knows
    the receive clock) and the run's grammar is the clean run's."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    good = read_run(RECORDINGS / "XX+x0.0085.mcap")
    n, mid = good.t.size, good.t.size // 2
    far = 9_000_000_000 * 10**9
    an = start("analyze", "--listen", ep, "--record", str(tmp_path / "live.mcap"), "--idle", "120")
    finals: set[str] = set()
    try:
        wait_line(an, "analyzing")
        s = zenoh.open(zenoh_config(connect=[ep]))
        watch = s.declare_subscriber(
            "pag/*/annotation",
            lambda smp: finals.add(str(smp.key_expr).split("/")[1]) if b'"final"' in smp.payload.to_bytes() else None,
        )
        keys = ["pag/F/pose", "pag/F/outcome", "pag/G/poses", "pag/G/outcome"]
        pubs = {k: reliable_publisher(s, k) for k in keys}
        assert wait_matching(list(pubs.values()), 10)
        poses = [(int(good.t[i]), good.xyz[i]) for i in range(n)]
        poses.insert(mid, (far, good.xyz[mid] + 0.3))
        for t, p in poses:
            pubs["pag/F/pose"].put(_pose(t, p))
        for lo in range(0, len(poses), 10):
            chunk = poses[lo : lo + 10]
            pubs["pag/G/poses"].put(rec.dumps(rec.PoseBatch([t for t, _ in chunk], [p for _, p in chunk]).to_json()))
        for r in "FG":
            pubs[f"pag/{r}/outcome"].put(rec.dumps(rec.Outcome(int(good.t[-1]), "failure").to_json()))
        deadline = time.monotonic() + 60
        while finals != {"F", "G"} and time.monotonic() < deadline:
            time.sleep(0.05)
        assert finals == {"F", "G"}
        for p in pubs.values():
            p.undeclare()
        watch.undeclare()
        s.close()
    finally:
        code, out, err = finish(an)
    assert code == 0, err
    stats = last_json(out)["stats"]
    assert stats["faults"] == {"F": {"future": 1}, "G": {"future": 1}}
    clean = good.encode().symbol.tolist()
    got = outputs_by_robot(tmp_path / "live.mcap")
    for r in "FG":
        assert stats["robots"][r]["poses"] == n
        assert [g["symbol"] for g in got[r]["grammar"]] == clean, r
    assert got["F"] == got["G"]


def test_idle_robots_leave_the_analyzer_and_the_stats_stay_true(tmp_path):
    ep = f"tcp/127.0.0.1:{free_port()}"
    a, b = RECORDINGS / "XX.mcap", RECORDINGS / "XX-y0.0095.mcap"
    an = start("analyze", "--listen", ep, "--idle", "1", "--stats", "0.25")
    lines: list[dict] = []
    text: list[str] = []

    def stats_lines(until, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            line = an.stderr.readline()
            text.append(line)
            if line.startswith("stats "):
                lines.append(json.loads(line[6:]))
                if until(lines[-1]):
                    return
            elif not line and an.poll() is not None:
                break
        raise AssertionError(f"no such stats line in {timeout} s: {lines[-1:]}")

    try:
        wait_line(an, "analyzing")
        ra = run("replay", str(a), "--robot", "A", "--rate", "0", "--expect", "1", "--connect", ep, "--json")
        assert ra.returncode == 0, ra.stderr
        stats_lines(lambda d: "A" in d["robots"], 10)
        stats_lines(lambda d: "A" not in d["robots"], 10)  # evicted after 1 s of silence
        gone = lines[-1]
        rb = run("replay", str(b), "--robot", "B", "--rate", "0", "--expect", "1", "--connect", ep, "--json")
        assert rb.returncode == 0, rb.stderr
        stats_lines(lambda d: "B" in d["robots"], 10)
        code, out, err = finish(an)
    finally:
        if an.poll() is None:
            finish(an)
    assert code == 0, err
    poses_a, poses_b = read_run(a).t.size, read_run(b).t.size
    sent_a, sent_b = sum(last_json(ra.stdout)["sent"].values()), sum(last_json(rb.stdout)["sent"].values())
    assert gone["robots"] == {} and gone["totals"]["evicted"] == 1
    assert gone["totals"]["poses"] == poses_a and gone["totals"]["received"] == sent_a
    final = last_json(out)["stats"]
    assert "A" not in final["robots"] and final["robots"].get("B", {"poses": poses_b})["poses"] == poses_b
    t = final["totals"]
    assert (t["poses"], t["received"], t["lost"], t["runs"]) == (poses_a + poses_b, sent_a + sent_b, 0, 2)
    assert "robot A: silent for 1 s, state dropped" in "".join(text) + err


# -- the same mechanisms in one process (no network needed) ------------------------------------
def test_eviction_drops_every_per_robot_state_and_folds_the_counters():
    good = read_run(RECORDINGS / "XX.mcap")
    an = Analyzer(idle=1.0)
    for i in range(good.t.size):
        an.handle("pag/r1/pose", _pose(good.t[i], good.xyz[i]), now=0.0, attachment=pack_attachment(i, 7))
    an.handle("pag/r1/pose", b"garbage", now=0.0)
    before = an.stats()
    an.tick(now=5.0)
    assert "r1" not in an.robots and "r1" not in an.delivery and not an._seen and not an._said
    assert not any(k[0] == "r1" for k in an.faults) and not any(k.startswith("pag/r1/") for k in an._routes)
    after = an.stats()
    assert after["robots"] == {} and after["faults"] == {}
    for k in ("runs", "poses", "symbols", "received", "lost", "faults"):
        assert after["totals"][k] == before["totals"][k], k
    assert after["totals"]["evicted"] == 1
    # the delivery counts stay, so a replay still draining gets its confirmation
    assert an.acknowledge(["r1"], 7) == {"serves": ["r1"], "keys": {"pag/r1/pose": [good.t.size, good.t.size]}}


def test_sequence_gaps_are_counted_per_robot_and_a_new_sender_starts_afresh():
    an = Analyzer()
    for seq in [0, 1, 2, 5, 6, 4, 7]:  # 3 and 4 missing at 5; 4 arrives late
        an.handle("pag/r/pose", _pose(seq + 1, (seq, 0, 0)), attachment=pack_attachment(seq, 1))
    assert an.delivery["r"] == [7, 1]
    assert an.acknowledge(["r", "x"], 1)["keys"] == {"pag/r/pose": [7, 8]}
    for seq in range(3):  # a second replay run of the same robot
        an.handle("pag/r/pose", _pose(100 + seq, (seq, 1, 0)), attachment=pack_attachment(seq, 2))
    assert an.acknowledge(["r"], 2)["keys"] == {"pag/r/pose": [3, 3]}
    assert an.acknowledge(["r"], 1)["keys"] == {}
    assert an.stats()["robots"]["r"]["received"] == 10 and an.stats()["robots"]["r"]["lost"] == 1
    # an 8-byte attachment (send time only) and none at all are still taken, just not counted
    an.handle("pag/q/pose", _pose(1, (0, 0, 0)), attachment=pack_attachment(0, 0)[:8])
    an.handle("pag/q/pose", _pose(2, (0, 0, 0)))
    assert an.robots["q"].poses == 2 and "q" not in an.delivery


def test_sharded_analyzer_acknowledges_only_its_robots():
    from pagstream.analyzers.live import shard_filter

    an = Analyzer(accept=shard_filter("0/2"))
    names = [f"robot-{i}" for i in range(8)]
    for r in names:
        an.handle(f"pag/{r}/pose", _pose(1, (0, 0, 0)), attachment=pack_attachment(0, 3))
    ack = an.acknowledge(names, 3)
    mine = [r for r in names if shard_of(r, 2) == 0]
    assert ack["serves"] == mine and sorted(ack["keys"]) == [f"pag/{r}/pose" for r in mine]


def test_stats_are_summarised_above_fifty_robots():
    an = Analyzer()
    n = STATS_FULL_MAX + 30
    for i in range(n):
        an.handle(f"pag/r{i}/pose", _pose(1, (0, 0, 0)), attachment=pack_attachment(0, 1))
        for _ in range(i % 7):
            an.handle(f"pag/r{i}/pose", b"{not json")
    an.handle("pag/r3/pose", _pose(2, (0, 0, 0)), attachment=pack_attachment(40, 1))  # 39 lost
    s = an.stats()
    assert s["summarised"] is True and len(s["robots"]) == STATS_TOP
    assert "r3" in s["robots"] and s["robots"]["r3"]["lost"] == 39
    assert s["totals"]["robots"] == n and s["totals"]["lost"] == 39
    assert s["totals"]["faults"] == {"garbage": sum(i % 7 for i in range(n))}
    assert len(json.dumps(s)) < 5_000
    full = an.stats(full=True)
    assert len(full["robots"]) == n and "summarised" not in full
