"""``evaluate``'s cross-validated online figures and its encoding line on a task that is not HIRO:
folds whose training runs have one outcome, the step and jump speed chosen as ``train`` chooses
them, samples refused under the names ``review`` gives them, steps readable at every scale."""

from __future__ import annotations

import pytest

from pagstream.analyzers.evaluate import encoding_summary, format_encoding_summary
from pagstream.options import step_text

from .conftest import REAL_SUCCESS, RECORDINGS
from .proc import call


@pytest.mark.parametrize(
    "metres, text",
    [(5e-7, "0.5 µm"), (5e-5, "50 µm"), (1e-4, "0.1 mm"), (0.001, "1 mm"), (0.0015, "1.5 mm"), (0.5, "500 mm"),
     (1.0, "1 m"), (250.0, "250 m"), (1e3, "1 km"), (1e5, "100 km")],
)  # fmt: skip
def test_a_step_reads_in_the_unit_of_its_scale(metres, text):
    assert step_text(metres) == text
    assert f"step {text}," in format_encoding_summary(encoding_summary([{}], metres, 2.0))


def test_every_encoding_line_prints_a_100_km_step_as_100_km():
    rec = str(REAL_SUCCESS)
    for args in (["encode", rec], ["evaluate", rec, "--model", str(RECORDINGS / "models" / "outcome.pagmodel")]):
        r = call(*args, "--step", "1e5")
        assert r.returncode == 0, r.stderr
        assert "step 100 km" in r.stdout and "e+" not in r.stdout, r.stdout  # was: step 1e+08 mm
