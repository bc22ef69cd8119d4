"""Scale-out on 127.0.0.1: one router, two sharded analyzers, a recorder, eight replayed robots."""

import json
import time

import zenoh

from pagstream.analyzers.live import shard_of
from pagstream.analyzers.processes import free_port
from pagstream.recorders.zenoh_io import zenoh_config

from .conftest import RECORDINGS
from .proc import finish, last_json, outputs_by_robot, run, start, wait_line


def test_two_sharded_analyzers_split_the_fleet_exactly(tmp_path):
    ep = f"tcp/127.0.0.1:{free_port()}"
    recs = sorted(RECORDINGS.glob("*.mcap"))[:8]
    router = start("router", "--listen", ep)
    procs = [router]
    try:
        wait_line(router, "zenoh router")
        shards = []
        for i in range(2):
            p = start(
                "analyze",
                "--mode",
                "client",
                "--connect",
                ep,
                "--shard",
                f"{i}/2",
                "--idle",
                "60",
                "--record",
                str(tmp_path / f"shard{i}.mcap"),
            )
            procs.append(p)
            shards.append(p)
            wait_line(p, "analyzing")
        rec = start("record", "--mode", "client", "--connect", ep, "-o", str(tmp_path / "router.mcap"))
        procs.append(rec)
        wait_line(rec, "recording")
        finals: set[str] = set()
        watcher = zenoh.open(zenoh_config(mode="client", connect=[ep]))
        sub = watcher.declare_subscriber(
            "pag/*/annotation",
            lambda s: (
                finals.add(str(s.key_expr).split("/")[1]) if json.loads(s.payload.to_bytes()).get("final") else None
            ),
        )
        time.sleep(1.0)  # subscriptions propagate through the router
        args = ["--rate", "0", "--expect", "2", "--mode", "client", "--connect", ep, "--json"]
        rep = run("replay", *map(str, recs), *args)  # both analyzers confirm every message
        assert rep.returncode == 0, rep.stderr
        deadline = time.monotonic() + 120
        while len(finals) < 8 and time.monotonic() < deadline:  # every run's final annotation, via the router
            time.sleep(0.2)
        sub.undeclare()
        watcher.close()
        assert len(finals) == 8, f"final annotations seen for {sorted(finals)}"
        time.sleep(1.0)
        results = [finish(p) for p in (*shards, rec)]
    finally:
        for p in procs:
            if p.poll() is None:
                finish(p)
    for code, _, err in results:
        assert code == 0, err
    robots = [f"robot-{i}" for i in range(8)]
    per_shard = [outputs_by_robot(tmp_path / f"shard{i}.mcap") for i in range(2)]
    for r in robots:
        owners = [i for i in range(2) if r in per_shard[i]]
        assert owners == [shard_of(r, 2)], f"{r} served by {owners}"
    assert all(per_shard), "both shards have work"
    single = run("analyze", "--mcap", *map(str, recs), "--record", str(tmp_path / "single.mcap"))
    assert single.returncode == 0, single.stderr
    ref = outputs_by_robot(tmp_path / "single.mcap")
    for r in robots:
        assert per_shard[shard_of(r, 2)][r] == ref[r], r
    seen = outputs_by_robot(tmp_path / "router.mcap")
    assert {r: v["grammar"] for r, v in seen.items()} == {r: v["grammar"] for r, v in ref.items()}
    assert last_json(results[0][1])["stats"]["faults"] == {}
