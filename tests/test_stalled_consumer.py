"""A consumer of the analyzer's outputs that stops reading costs only its own link, over real zenoh
on 127.0.0.1: the analyzer closes that link and goes on reading its inputs, so no sender loses
anything (with zenoh's 5 s default the senders' own links to the blocked analyzer were closed first
and ~40% of the replay was lost while the analyzer counted nothing lost)."""

import threading

import zenoh

from pagstream.analyzers.processes import free_port
from pagstream.recorders.zenoh_io import zenoh_config

from .conftest import RECORDINGS
from .proc import finish, last_json, start, wait_line


def test_a_stalled_output_subscriber_loses_no_input_of_any_robot():
    ep = f"tcp/127.0.0.1:{free_port()}"
    an = start("analyze", "--listen", ep, "--idle", "120")
    release = threading.Event()
    got = [0]

    def stall(_sample) -> None:
        got[0] += 1
        if got[0] == 10:
            release.wait(120)  # a hung dashboard: its callback never returns while the replay runs

    session = rep = None
    try:
        wait_line(an, "analyzing")
        session = zenoh.open(zenoh_config(connect=[ep]))
        subs = [session.declare_subscriber(k, stall) for k in ("pag/*/grammar", "pag/*/annotation")]
        paths = sorted(str(p) for p in RECORDINGS.glob("*.mcap"))
        rep = start("replay", *paths, "--loop", "4", "--rate", "0", "--connect", ep, "--expect", "1", "--drain", "30")
        out, err = rep.communicate(timeout=180)
        assert got[0] >= 10, "the subscriber did stall"
        assert rep.returncode == 0 and "not confirmed" not in err, err[-2000:]
    finally:
        release.set()
        if rep is not None and rep.poll() is None:
            finish(rep)
        if session is not None:
            for s in subs:
                s.undeclare()
            session.close()
        code, out, err = finish(an)
    totals = last_json(out)["stats"]["totals"]
    assert totals["lost"] == 0 and totals["received"] > 100_000, totals
