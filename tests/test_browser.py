"""The web viewer, served by `pagstream review --serve-web` on 127.0.0.1, drawn in headless Chromium."""

import io
import re
import signal
import subprocess
import sys
import time
import urllib.request

import numpy as np
import pytest

from pagstream.analyzers.processes import free_port

from .browser import INSTALL_HINT, chromium, screenshot
from .conftest import RECORDINGS

pytestmark = pytest.mark.skipif(chromium() is None, reason=f"chromium-headless-shell not found; {INSTALL_HINT}")


SUBSET = ["20121127-HIROSA-S-02.mcap", "20121127-HIROSA-S-23.mcap", "20160930-HIRO_ERROR-06.mcap", "XX-r0.1745.mcap"]


def distinct_colours(img: np.ndarray) -> int:
    q = (img[..., :3] // 8).reshape(-1, 3)  # ignore anti-aliasing shades
    return len(np.unique(q[:, 0].astype(np.int64) * 1024 + q[:, 1] * 32 + q[:, 2]))


def drawn(png: bytes) -> tuple[bool, bool]:
    """Whether the 3D view (left) and the time-series plots (middle) of a viewer screenshot are drawn."""
    from PIL import Image

    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))
    h, w, _ = img.shape
    view3d = img[int(0.06 * h) : int(0.7 * h), : int(0.38 * w)]
    plots = img[int(0.06 * h) : int(0.95 * h), int(0.41 * w) : int(0.79 * w)]
    return distinct_colours(view3d) > 40, distinct_colours(plots) > 40


def test_review_serve_web_draws_the_blueprint(tmp_path):
    from PIL import Image

    web = free_port()
    subset = [RECORDINGS / f for f in SUBSET]
    proc = subprocess.Popen(
        [sys.executable, "-m", "pagstream", "review", *map(str, subset), "--serve-web", str(web)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        url = None
        deadline = time.monotonic() + 60
        while url is None and time.monotonic() < deadline and proc.poll() is None:
            line = proc.stdout.readline()
            m = re.search(r"(http://127\.0\.0\.1:\d+/\S+)", line)
            url = m.group(1) if m else None
        assert url, f"no viewer URL printed: {proc.stderr.read() if proc.poll() is not None else ''}"
        assert f"127.0.0.1:{web}" in url
        with urllib.request.urlopen(f"http://127.0.0.1:{web}/", timeout=10) as r:
            assert r.status == 200
        png = screenshot(url, tmp_path / "viewer.png", debug_port=free_port(), ready=lambda b: all(drawn(b)))
    finally:
        proc.send_signal(signal.SIGTERM)  # ends the viewer server it started, too
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(10)
    assert proc.returncode == 0
    with pytest.raises(OSError):
        urllib.request.urlopen(f"http://127.0.0.1:{web}/", timeout=3)  # the web server is gone
    assert np.asarray(Image.open(png)).shape[:2] == (900, 1600)
    trajectories, series = drawn(png.read_bytes())
    assert trajectories, "the 3D view shows coloured trajectories"
    assert series, "the time series are drawn"
