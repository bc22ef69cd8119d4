"""SIGINT/SIGTERM as the long-running commands take them (``stop_event``): the first always stops
the wait it lands in, a second ends the process at once."""

import re
import select
import signal
import subprocess
import sys
import time

import zenoh

from pagstream.analyzers.processes import free_port
from pagstream.recorders.zenoh_io import zenoh_config

from .conftest import RECORDINGS, ROOT
from .proc import finish, last_json, start, topic_counts, wait_handler, wait_line

WAITS = """
import sys, time
from pagstream.recorders.commands import stop_event
for i in range(int(sys.argv[1])):
    stop = stop_event()
    print(i, flush=True)
    while not stop.wait(0.0002):
        pass
print("done", flush=True)
if sys.argv[2] == "stuck":
    time.sleep(60)  # a finish that never ends
"""


def child(rounds: int, then: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-c", WAITS, str(rounds), then], cwd=ROOT, stdout=subprocess.PIPE, text=True
    )


def read_line(proc: subprocess.Popen, timeout: float = 5.0) -> str:
    ready, _, _ = select.select([proc.stdout], [], [], timeout)
    return proc.stdout.readline().strip() if ready else ""


def test_a_signal_landing_anywhere_in_a_wait_stops_it():
    """500 signals, each at another moment of a tight ``wait`` loop: every one is noticed. A handler
    that set a ``threading.Event`` hung about once in 200 (it waited for the lock the interrupted
    ``Event.wait`` held)."""
    proc = child(500, "exit")
    try:
        for i in range(500):
            assert read_line(proc) == str(i), f"signal {i - 1} was never noticed"
            time.sleep(0.0003 * (i % 5))
            proc.send_signal(signal.SIGINT)
        assert read_line(proc) == "done"
        assert proc.wait(10) == 0
    finally:
        proc.kill()
        proc.wait(10)


def test_a_second_signal_ends_a_stuck_finish_at_once():
    proc = child(1, "stuck")
    try:
        assert read_line(proc) == "0"
        proc.send_signal(signal.SIGTERM)
        assert read_line(proc) == "done"  # the first: the command finishes (here, forever)
        t0 = time.monotonic()
        proc.send_signal(signal.SIGINT)
        assert proc.wait(10) == -signal.SIGINT and time.monotonic() - t0 < 5
    finally:
        proc.kill()
        proc.wait(10)


def test_a_replay_stopped_by_sigint_says_what_it_sent_and_exits_130():
    one = RECORDINGS / "20121127-HIROSA-S-02.mcap"
    ep = f"tcp/127.0.0.1:{free_port()}"
    got: list[int] = []
    with zenoh.open(zenoh_config(listen=[ep])) as s:
        sub = s.declare_subscriber("pag/**", lambda _: got.append(1))
        rep = start("replay", str(one), "--rate", "1", "--expect", "0", "--connect", ep)
        deadline = time.monotonic() + 30
        while len(got) < 50 and time.monotonic() < deadline and rep.poll() is None:
            time.sleep(0.05)
        code, out, err = finish(rep)
        sub.undeclare()
    assert len(got) >= 50, err
    assert code == 130, err
    sent = int(re.search(r"replay interrupted before the end: (\d+) messages sent", err).group(1))
    assert "(stopped before the end)" in out and f"sent {sent} messages" in out
    total = sum(topic_counts(one).values())
    assert len(got) <= sent < total


def test_analyze_mcap_stopped_by_sigint_prints_the_stats_of_what_it_read_and_exits_130(tmp_path):
    """... and its ``--record`` copy, not whole, is not written: the file already there is kept."""
    old = tmp_path / "old.mcap"
    old.write_bytes(b"an older recording")
    an = start("analyze", "--mcap", *map(str, sorted(RECORDINGS.glob("*.mcap"))), "--record", str(old))
    try:
        wait_line(an, "appeared")
    finally:
        code, out, err = finish(an)
    assert code == 130, err
    assert "analyze --mcap interrupted: the stats cover the messages read until then" in err
    assert "--record was not written (a file already there is kept)" in err
    totals = last_json(out)["stats"]["totals"]
    assert 0 < totals["poses"]
    assert old.read_bytes() == b"an older recording"
    assert [p.name for p in tmp_path.iterdir()] == ["old.mcap"]


def test_a_replay_stopped_while_sending_still_has_what_it_sent_confirmed():
    one = RECORDINGS / "20121127-HIROSA-S-02.mcap"
    ep = f"tcp/127.0.0.1:{free_port()}"
    an = start("analyze", "--listen", ep)
    try:
        wait_line(an, "analyzing")
        rep = start("replay", str(one), "--rate", "1", "--expect", "1", "--connect", ep)
        try:
            wait_line(rep, "sending")
            time.sleep(1.0)
        finally:
            code, out, err = finish(rep)
    finally:
        finish(an)
    assert code == 130, err
    said = re.search(r"sent (\d+) messages for 1 robots \(stopped before the end\); (\d+) confirmed", out)
    assert said and 0 < int(said[1]) == int(said[2]), out


def test_a_replay_stopped_while_it_waits_for_subscribers_ends_at_once_with_130():
    one = RECORDINGS / "20121127-HIROSA-S-02.mcap"
    rep = start("replay", str(one), "--listen", f"tcp/127.0.0.1:{free_port()}", "--wait", "60")
    wait_handler(rep)  # its stop handlers are in: next it waits for a subscriber that never comes
    time.sleep(1.0)
    t0 = time.monotonic()
    code, _, err = finish(rep)
    assert code == 130 and time.monotonic() - t0 < 10, err
    assert "replay interrupted before the end: 0 messages sent" in err


STUCK = """
import signal, time
from pagstream.recorders.commands import stop_event
stop = stop_event()
signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})  # another thread takes it: as if inside a library
print("waiting", flush=True)
time.sleep(60)  # the main thread does not run Python (its handlers) until this returns
"""


def test_a_second_signal_ends_the_process_while_the_main_thread_waits_inside_a_library():
    proc = subprocess.Popen([sys.executable, "-c", STUCK], cwd=ROOT, stdout=subprocess.PIPE, text=True)
    try:
        assert read_line(proc, 30) == "waiting"
        time.sleep(0.3)  # inside the sleep: a signal before it would run the Python handler there
        proc.send_signal(signal.SIGINT)
        time.sleep(0.3)
        assert proc.poll() is None  # the first only asks it to stop
        t0 = time.monotonic()
        proc.send_signal(signal.SIGINT)
        assert proc.wait(10) == 128 + signal.SIGINT and time.monotonic() - t0 < 5
    finally:
        proc.kill()
        proc.wait(10)


def test_a_replay_whose_analyzer_dies_stops_waiting_for_its_confirmations():
    """SIGKILL of the only analyzer while a replay sends: its liveliness token goes, so the replay
    does not wait out --drain (30 s) for answers that cannot come (10 s after the token went, it
    stops); it names what was not confirmed."""
    one = RECORDINGS / "20121127-HIROSA-S-02.mcap"
    ep = f"tcp/127.0.0.1:{free_port()}"
    an = start("analyze", "--listen", ep)
    rep = None
    try:
        wait_line(an, "analyzing")
        rep = start("replay", str(one), "--rate", "4", "--expect", "1", "--connect", ep)
        wait_line(rep, "sending")
        time.sleep(1.0)
        an.kill()
        an.wait(10)
        t_kill = time.monotonic()
        code, out, err = finish(rep, sig=signal.SIGCONT, timeout=60)  # let it end by itself
    finally:
        finish(an)
        if rep is not None and rep.poll() is None:
            finish(rep)
    assert code == 3 and time.monotonic() - t_kill < 25, err
    assert "not confirmed by the analyzers" in err and "no analyzer serves hiro" in err, err
