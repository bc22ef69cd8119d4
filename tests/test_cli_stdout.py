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
