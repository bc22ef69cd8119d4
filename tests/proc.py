"""Starting pagstream commands as real processes, and always ending them (by PID, bounded in time)."""

from __future__ import annotations

import contextlib
import io
import json
import logging
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from mcap.reader import make_reader

from .conftest import ROOT


def start(*args: str) -> subprocess.Popen:
    """A pagstream command as a process of its own; Python's fault handler is on in it, so a process
    that ``finish`` finds hung prints every thread's stack before it is killed."""
    env = {**os.environ, "PYTHONFAULTHANDLER": "1"}
    return subprocess.Popen(
        [sys.executable, "-m", "pagstream", *args],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
    )  # fmt: skip


def wait_line(proc: subprocess.Popen, needle: str, timeout: float = 30.0) -> None:
    """Read stderr until a line containing ``needle`` (the command says it is ready)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        line = proc.stderr.readline()
        if needle in line:
            return
        if not line and proc.poll() is not None:
            break
    raise AssertionError(f"{proc.args[3]} never said {needle!r} (exit {proc.poll()})")


def wait_handler(proc: subprocess.Popen, sig: int = signal.SIGTERM, timeout: float = 30.0) -> None:
    """Wait until ``proc`` catches ``sig`` (its ``SigCgt`` mask in /proc): SIGTERM is caught once a
    command has installed its stop handlers (``stop_event``), which Python does not do by itself."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and proc.poll() is None:
        with contextlib.suppress(OSError):
            for line in Path(f"/proc/{proc.pid}/status").read_text().splitlines():
                if line.startswith("SigCgt:") and int(line.split()[1], 16) >> (sig - 1) & 1:
                    return
        time.sleep(0.02)
    raise AssertionError(f"{proc.args[3]} never caught signal {sig} (exit {proc.poll()})")


def finish(proc: subprocess.Popen, sig: int = signal.SIGINT, timeout: float = 60.0) -> tuple[int, str, str]:
    """Signal a process we started and collect its output; kill it if it does not end in time."""
    with contextlib.suppress(ProcessLookupError):
        proc.send_signal(sig)
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:  # hung: SIGABRT has the fault handler print where, then it ends
        proc.send_signal(signal.SIGABRT)
        try:
            out, err = proc.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, err = proc.communicate(timeout=10)
    return proc.returncode, out, err


def run(*args: str, timeout: float = 120.0) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "pagstream", *args], cwd=ROOT, capture_output=True, text=True, timeout=timeout
    )


def call(*args: str) -> subprocess.CompletedProcess:
    """Run a pagstream command in this process (``pagstream.cli.main``), for tests where the process
    boundary is not the point: the exit code, stdout and stderr (the CLI's log lines included, as
    ``run`` would get them) without a new interpreter's start-up (seconds on a loaded 2-core CI)."""
    from pagstream.cli import main

    out, err = io.StringIO(), io.StringIO()
    handler = logging.StreamHandler(err)
    handler.setFormatter(logging.Formatter("pagstream: %(levelname)s: %(message)s"))  # the CLI's format
    root = logging.getLogger()
    level = root.level
    root.addHandler(handler)
    root.setLevel(logging.DEBUG if "-v" in args or "--verbose" in args else logging.INFO)
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                code = main(list(args))
            except SystemExit as e:  # argparse's usage errors
                code = e.code if isinstance(e.code, int) else 1
    finally:
        root.removeHandler(handler)
        root.setLevel(level)
    return subprocess.CompletedProcess(["pagstream", *args], code, out.getvalue(), err.getvalue())


def last_json(text: str) -> dict:
    return json.loads([ln for ln in text.splitlines() if ln.startswith("{")][-1])


def outputs_by_robot(path: Path) -> dict[str, dict[str, list]]:
    """Grammar and annotation payloads of a recording, per robot, in file order."""
    out: dict[str, dict[str, list]] = {}
    with open(path, "rb") as f:
        for _, ch, m in make_reader(f).iter_messages(log_time_order=False):
            _, robot, stream = ch.topic.strip("/").split("/")
            if stream in ("grammar", "annotation"):
                out.setdefault(robot, {"grammar": [], "annotation": []})[stream].append(json.loads(m.data))
    return out


def topic_counts(path: Path) -> dict[str, int]:
    with open(path, "rb") as f:
        summ = make_reader(f).get_summary()
    return {summ.channels[c].topic.lstrip("/"): n for c, n in summ.statistics.channel_message_counts.items()}
