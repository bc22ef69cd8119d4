import contextlib
import io
import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
RECORDINGS = ROOT / "recordings"
HIRO_FIXTURES = Path(__file__).resolve().parent / "data" / "hiro"
REAL_SUCCESS = RECORDINGS / "20121127-HIROSA-S-02.mcap"


@pytest.fixture(scope="session")
def bundled() -> list[Path]:
    return sorted(RECORDINGS.glob("*.mcap"))


@pytest.fixture(scope="session")
def evaluation(tmp_path_factory) -> tuple[dict, Path]:
    """One ``pagstream evaluate`` of the bundled recordings with everything the tests check (the
    bundled models, online metrics, the paper protocol at k 2,3 for FF and AFF, and plots): its JSON
    output and the plots folder. Each part is what that option alone gives; running the protocol
    once instead of in three tests saves about a minute of CI."""
    from pagstream.cli import main

    plots = tmp_path_factory.mktemp("evaluation") / "plots"
    args = ["evaluate", str(RECORDINGS), "--model", "--online", "--protocol", "paper", "--ks", "2,3", "--repeats", "1"]
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert main([*args, "--plots", str(plots), "--json"]) == 0
    return json.loads(out.getvalue()), plots


@pytest.fixture(scope="session")
def demo(tmp_path_factory) -> tuple[Path, str]:
    """``pagstream demo -o DIR/pagstream-demo.rrd`` run once: the .rrd and what it printed."""
    from pagstream.cli import main

    rrd = tmp_path_factory.mktemp("demo") / "pagstream-demo.rrd"
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert main(["demo", "-o", str(rrd)]) == 0
    return rrd, out.getvalue()
