"""A command's stdout carries only what pagstream prints: zenoh's own log lines go to stderr."""

import json
import os
import subprocess
import sys

from .proc import ROOT


def test_zenoh_log_lines_stay_out_of_json_stdout():
    env = {**os.environ, "RUST_LOG": "info"}  # zenoh logs its session start at info level
    cmd = [sys.executable, "-m", "pagstream", "status", "--json", "--mode", "peer", "--listen", "tcp/127.0.0.1:0"]
    p = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    assert json.loads(p.stdout) == {"analyzers": [], "groups": {}, "status": {}}
    assert "zenoh::net::runtime" in p.stderr


def test_a_reader_that_leaves_is_not_an_error_and_a_full_disk_is_one_line():
    rec = str(ROOT / "recordings" / "20121127-HIROSA-S-02.mcap")
    cmd = f"set -o pipefail; '{sys.executable}' -m pagstream encode '{rec}' '{rec}' | head -c 10 > /dev/null"
    p = subprocess.run(["bash", "-c", cmd], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0 and "Exception" not in p.stderr, p.stderr
    with open("/dev/full", "w") as full:
        p = subprocess.run(
            [sys.executable, "-m", "pagstream", "encode", rec], cwd=ROOT, stdout=full, stderr=subprocess.PIPE,
            text=True, timeout=120,
        )  # fmt: skip
    assert p.returncode == 2 and p.stderr.strip().splitlines() == ["pagstream: error: stdout: No space left on device"]
