"""Helper processes pagstream starts (the Rerun viewer, bench peers): free ports on 127.0.0.1, and
ending a process by its PID, bounded in time."""

from __future__ import annotations

import signal
import socket
import subprocess
import time

__all__ = ["free_port", "stop", "wait_listening"]


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port nothing listens on right now, on ``host`` (loopback by default)."""
    with socket.socket() as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def stop(proc: subprocess.Popen, timeout: float = 10.0) -> None:
    """End a process we started, by its PID: SIGTERM, then SIGKILL after ``timeout`` s."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout)


def wait_listening(port: int, proc: subprocess.Popen, timeout: float = 30.0) -> bool:
    """Whether ``proc`` (a process we started) listens on 127.0.0.1:``port`` within ``timeout`` s;
    False at once when it exits first."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and proc.poll() is None:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=1).close()
            return True
        except OSError:
            time.sleep(0.05)
    return False
