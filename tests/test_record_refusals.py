"""``pagstream record`` keeps its file readable: a message that is not a valid record on a robot's
input stream is counted, said and left out (reading the file would stop at it), exit 1."""

import json
import signal
import time

import zenoh

from pagstream import records as rec
from pagstream.analyzers.processes import free_port
from pagstream.recorders.sources import read_run
from pagstream.recorders.zenoh_io import reliable_publisher, wait_matching, zenoh_config

from .conftest import RECORDINGS
from .proc import finish, last_json, run, start, topic_counts, wait_line


def test_invalid_records_are_counted_and_left_out_and_the_file_stays_readable(tmp_path):
    ep = f"tcp/127.0.0.1:{free_port()}"
    out = tmp_path / "r.mcap"
    src = read_run(sorted(RECORDINGS.glob("*.mcap"))[0])
    proc = start("record", "-o", str(out), "--listen", ep, "--json")
    try:
        wait_line(proc, "recording")
        s = zenoh.open(zenoh_config(connect=[ep]))
        pose, log = reliable_publisher(s, "pag/A/pose"), reliable_publisher(s, "pag/A/log")
        assert wait_matching([pose, log], 10)
        for i in range(50):
            pose.put(rec.dumps(rec.Pose(int(src.t[i]), tuple(src.xyz[i])).to_json()))
            if i in (10, 20):
                pose.put(b"\x00\xffnot json" if i == 10 else json.dumps({"timestamp": 5}).encode())
        log.put(b"free text: not an input stream, recorded as it came")
        time.sleep(1.0)
        s.close()
    finally:
        code, stdout, err = finish(proc, signal.SIGINT)
    assert code == 1, err
    assert "2 invalid message(s) not recorded: pag/A/pose 2" in err
    assert (
        sum("pag/A/pose: a message that is not a valid record is not recorded" in line for line in err.splitlines())
        == 1
    )
    assert last_json(stdout) == {"recorded": {"/pag/A/pose": 50, "/pag/A/log": 1}, "refused": {"pag/A/pose": 2}}
    assert topic_counts(out) == {"pag/A/pose": 50, "pag/A/log": 1}
    r = run("encode", str(out))
    assert r.returncode == 0, r.stderr
    assert read_run(out).t.tolist() == src.t[:50].tolist()
