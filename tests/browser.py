"""Headless Chromium driven through its DevTools protocol, for screenshots of the web viewer.

Every host but 127.0.0.1 is blocked, so the page cannot reach the network.
"""

from __future__ import annotations

import base64
import itertools
import json
import shutil
import subprocess
import time
import urllib.request
from collections.abc import Callable
from pathlib import Path

CANDIDATES = ("/usr/lib/chromium/chromium-headless-shell", "/usr/bin/chromium-headless-shell")
INSTALL_HINT = "install it with: apt-get install chromium-headless-shell (Debian)"


def chromium() -> str | None:
    for c in CANDIDATES:
        if Path(c).exists():
            return c
    return shutil.which("chromium-headless-shell")


def screenshot(
    url: str,
    out: Path,
    *,
    debug_port: int,
    wait_s: float = 60.0,
    ready: Callable[[bytes], bool] | None = None,
    size=(1600, 900),
) -> Path:
    """Load ``url`` and save a PNG of the page to ``out``: the first screenshot (one a second) that
    ``ready`` accepts (the wasm viewer has drawn what the test looks for), else the one taken after
    ``wait_s`` seconds."""
    import websocket

    exe = chromium()
    if exe is None:
        raise RuntimeError(f"chromium-headless-shell not found; {INSTALL_HINT}")
    proc = subprocess.Popen(
        [
            exe,
            "--no-sandbox",
            "--use-angle=swiftshader",
            "--enable-unsafe-swiftshader",
            "--disable-background-networking",
            "--disable-component-update",
            "--no-first-run",
            "--host-resolver-rules=MAP * ~NOTFOUND, EXCLUDE 127.0.0.1",
            f"--window-size={size[0]},{size[1]}",
            "--remote-debugging-address=127.0.0.1",
            f"--remote-debugging-port={debug_port}",
            "about:blank",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        deadline = time.monotonic() + 20
        pages = []
        while time.monotonic() < deadline and not pages:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{debug_port}/json", timeout=2) as r:
                    pages = [p for p in json.load(r) if p["type"] == "page"]
            except OSError:
                time.sleep(0.3)
        if not pages:
            raise RuntimeError("chromium did not open its DevTools port")
        ws = websocket.create_connection(pages[0]["webSocketDebuggerUrl"], timeout=120)
        try:
            ws.send(json.dumps({"id": 1, "method": "Page.navigate", "params": {"url": url}}))
            end = time.monotonic() + wait_s
            for shot in itertools.count(2):
                time.sleep(1.0)
                png = _capture(ws, shot)
                if time.monotonic() > end or (ready is not None and ready(png)):
                    break
            out.write_bytes(png)
        finally:
            ws.close()
    finally:
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(10)
    return out


def _capture(ws, msg_id: int) -> bytes:
    ws.send(json.dumps({"id": msg_id, "method": "Page.captureScreenshot", "params": {"format": "png"}}))
    for _ in range(1000):
        m = json.loads(ws.recv())
        if m.get("id") == msg_id:
            return base64.b64decode(m["result"]["data"])
    raise RuntimeError("chromium never answered the screenshot request")
