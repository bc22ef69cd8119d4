"""An elastic analyzer group on 127.0.0.1: a router, members joining and dying mid-run, eight
replayed robots; and the pieces the group is made of (rendezvous ownership, resumed annotations)."""

import json
import signal
import time

import jsonschema
import zenoh

from pagstream import records as rec
from pagstream.analyzers.group import owner
from pagstream.analyzers.processes import free_port
from pagstream.recorders.zenoh_io import zenoh_config

from .conftest import RECORDINGS
from .proc import finish, last_json, outputs_by_robot, run, start, wait_line

# eight bundled runs of 22-26 s, replayed at 1.25x: every robot runs 17-21 s, time for a member to start
RUNS = ["11", "14", "18", "20", "26", "31", "32", "36"]
RATE = 1.25
M1, M2, M3 = "a1", "a2", "a5"  # fixed zids, so that every kind of robot occurs (checked below)


def test_rendezvous_owner_is_stable_and_moves_only_what_it_must():
    robots = [f"r{i}" for i in range(400)]
    two = {r: owner(r, ["x", "y"]) for r in robots}
    three = {r: owner(r, ["y", "z", "x"]) for r in robots}
    assert two == {r: owner(r, ["y", "x"]) for r in robots}  # order of the view does not matter
    moved = [r for r in robots if two[r] != three[r]]
    assert all(three[r] == "z" for r in moved)  # a join moves robots to the newcomer only
    assert 90 < len(moved) < 180  # about a third of them
    assert 150 < sum(v == "x" for v in two.values()) < 250
    assert owner("r1", []) is None


def test_a_resumed_annotation_round_trips_and_old_ones_parse():
    a = rec.Annotation(15, "grate", {"grate": 1.0}, "success", 0.25, final=True, resumed=True)
    d = a.to_json()
    jsonschema.validate(d, rec.Annotation.SCHEMA)
    assert d["resumed"] is True and rec.Annotation.from_json(d) == a
    old = rec.Annotation(15, "grate", {"grate": 1.0}, "success", 0.25).to_json()
    assert "resumed" not in old and rec.Annotation.from_json(old).resumed is False


def test_analyze_refuses_group_with_shard():
    p = run("analyze", "--group", "g", "--shard", "0/2", "--duration", "0")
    assert p.returncode == 2 and "not allowed with argument" in p.stderr


def _member(tmp_path, ep: str, zid: str):
    """A group member with a fixed zid (so the test knows who owns what), in client mode."""
    cfg = {"id": zid, "mode": "client", "connect": {"endpoints": [ep]}, "scouting": {"multicast": {"enabled": False}},
           "transport": {"link": {"tx": {"lease": 2000}}}}  # fmt: skip
    path = tmp_path / f"{zid}.json5"
    path.write_text(json.dumps(cfg))
    return start("analyze", "--group", "cell", "--zenoh-config", str(path), "--idle", "60")


def _segments(grammar: list[dict]) -> tuple[list[list[dict]], int]:
    """A robot's grammar in arrival order cut where an index 0 starts a serving member's segment,
    and the symbols out of sequence (two members serving at once would interleave their indices)."""
    segs: list[list[dict]] = []
    bad = 0
    for g in grammar:
        if g["index"] == 0 or not segs:
            segs.append([])
        elif g["index"] != segs[-1][-1]["index"] + 1:
            bad += 1
        segs[-1].append(g)
    return segs, bad


def test_group_hands_robots_over_on_a_kill_and_a_join(tmp_path):
    recs = [RECORDINGS / f"20121127-HIROSA-S-{n}.mcap" for n in RUNS]
    robots = [f"robot-{i}" for i in range(len(recs))]
    before, after_join, after_kill = ({r: owner(r, v) for r in robots} for v in ([M1, M2], [M1, M2, M3], [M1, M3]))
    stay = [r for r in robots if after_join[r] == M1]  # M1's from start to end
    joined = [r for r in robots if after_join[r] == M3]  # move to M3 when it joins
    killed = [r for r in robots if after_join[r] == M2]  # move when M2 dies
    assert stay and killed and {before[r] for r in joined} == {M1, M2} and {after_kill[r] for r in killed} == {M1, M3}
    ep = f"tcp/127.0.0.1:{free_port()}"
    router = start("router", "--listen", ep)
    procs = [router]
    try:
        wait_line(router, "zenoh router")
        m1, m2 = _member(tmp_path, ep, M1), _member(tmp_path, ep, M2)
        procs += [m1, m2]
        for m in (m1, m2):
            wait_line(m, "analyzing")
        out: dict[str, dict[str, list]] = {r: {"grammar": [], "annotation": []} for r in robots}
        watcher = zenoh.open(zenoh_config(mode="client", connect=[ep]))

        def on_output(s):
            _, robot, stream = str(s.key_expr).split("/")
            out[robot][stream].append(json.loads(s.payload.to_bytes()))

        subs = [watcher.declare_subscriber(f"pag/*/{k}", on_output) for k in ("grammar", "annotation")]
        time.sleep(0.5)
        args = ["--rate", str(RATE), "--expect", "2", "--mode", "client", "--connect", ep, "--json"]
        replay = start("replay", *map(str, recs), *args)
        procs.append(replay)
        t_start = time.time()
        deadline = time.monotonic() + 30
        while not all(out[r]["grammar"] for r in robots):  # M3 joins once every robot is served
            assert time.monotonic() < deadline, "no grammar from some robot"
            time.sleep(0.05)
        m3 = _member(tmp_path, ep, M3)  # added mid-run
        procs.append(m3)
        wait_line(m3, "group cell: joined")
        t_join = time.time()
        wait_line(m3, "analyzing")
        time.sleep(1.0)
        t_kill = time.time()
        m2.send_signal(signal.SIGKILL)
        single = start("analyze", "--mcap", *map(str, recs), "--record", str(tmp_path / "single.mcap"))
        procs.append(single)
        time.sleep(1.0)
        status = run("status", "--mode", "client", "--connect", ep, "--json")
        code, rep_out, rep_err = finish(replay, sig=0, timeout=90)
        deadline = time.monotonic() + 20
        while sum(1 for r in robots for a in out[r]["annotation"] if a.get("final")) < len(robots):
            assert time.monotonic() < deadline, "final annotations missing"
            time.sleep(0.2)
        time.sleep(0.5)
        for s in subs:
            s.undeclare()
        watcher.close()
        results = {m: finish(p) for m, p in ((M1, m1), (M3, m3))}
        s_code, _, s_err = finish(single, sig=0)
    finally:
        for p in procs:
            if p.poll() is None:
                finish(p)
    assert s_code == 0, s_err
    # the premise: M3 joined and M2 died while every robot was still running
    shortest = min(rec.ns_from_stamp(out[r]["annotation"][-1]["timestamp"]) for r in robots) / 1e9 / RATE
    assert t_kill - t_start < shortest - 1.0, f"M3 joined too late ({t_join - t_start:.1f} s) for this machine"
    assert code in (0, 3), rep_err
    rep = last_json(rep_out)
    assert {k.split("/")[1] for k in rep["unconfirmed"]} <= set(joined + killed)  # robots that never moved: all
    ref = outputs_by_robot(tmp_path / "single.mcap")
    for c, _, e in results.values():
        assert c == 0, e
    stats = {m: last_json(o)["stats"] for m, (_, o, _) in results.items()}
    moves = {m: {(x["what"], x["robot"]): x["at"] for x in s["group"]["moves"]} for m, s in stats.items()}
    for r in robots:
        segs, interleaved = _segments(out[r]["grammar"])
        assert interleaved == 0, f"{r}: served by two members at once"
        finals = [a for a in out[r]["annotation"] if a.get("final")]
        assert len(finals) == 1 and out[r]["annotation"][-1] is finals[0], r
        assert finals[0]["timestamp"] == ref[r]["annotation"][-1]["timestamp"], f"{r}: not served to its end"
        first = len(segs[0])
        if r in stay:  # never moved: exactly the single analyzer's outputs
            assert len(segs) == 1 and out[r] == ref[r], r
            assert not any(k[1] == r for m in moves.values() for k in m), (r, stats)
            continue
        assert len(segs) == 2, f"{r}: {len(segs)} segments"
        assert segs[0] == ref[r]["grammar"][:first], f"{r}: the first owner's grammar is the run's start"
        anns = out[r]["annotation"]
        assert anns[:first] == ref[r]["annotation"][:first] and not any("resumed" in a for a in anns[:first]), r
        assert all(a.get("resumed") is True for a in anns[first:]), f"{r}: its new segment says resumed"
        new_owner = after_join[r] if r in joined else after_kill[r]
        taken = moves[new_owner][("resumed", r)]
        assert taken - (t_join if r in joined else t_kill) < 2.0, f"{r}: moved after {taken - t_kill:.2f} s"
    assert stats[M1]["group"]["released"] == sum(before[r] == M1 for r in joined)
    assert stats[M1]["group"]["resumed"] + stats[M3]["group"]["resumed"] == len(joined) + len(killed)
    # status, 1 s after the kill: the two survivors and the robots each serves
    assert status.returncode == 0, status.stderr
    st = json.loads(status.stdout)
    assert st["groups"] == {"cell": sorted([M1, M3])}
    serving = {m: set(st["status"][m]["serving"]) for m in (M1, M3)}
    assert serving[M1] == {r for r in robots if after_kill[r] == M1}
    assert serving[M3] == {r for r in robots if after_kill[r] == M3}
