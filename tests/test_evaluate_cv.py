"""``evaluate``'s cross-validated online figures and its encoding line on a task that is not HIRO:
folds whose training runs have one outcome, the step and jump speed chosen as ``train`` chooses
them, samples refused under the names ``review`` gives them, steps readable at every scale."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from pagstream.analyzers.evaluate import encoding_summary, format_encoding_summary, label_runs
from pagstream.options import step_text
from pagstream.pipeline import RobotPipeline, analyze_run

from .conftest import REAL_SUCCESS, RECORDINGS
from .proc import call


def _faulty(run, seed: int = 0):
    """The run with repeated stamps, earlier stamps, NaN and out-of-range positions mixed in."""
    rng = np.random.default_rng(seed)
    t, xyz = run.t.copy(), run.xyz.copy()
    i = rng.choice(np.arange(1, t.size), 40, replace=False)
    t[i[:15]] = t[i[:15] - 1]  # duplicate
    t[i[15:25]] = t[i[15:25] - 1] - 3_000_000  # backwards
    xyz[i[25:32]] = np.nan
    xyz[i[32:]] = 2e5  # beyond the 100 km workspace bound
    return dataclasses.replace(run, t=t, xyz=xyz)


def test_evaluate_names_refused_samples_as_the_pipeline_and_review_do():
    from pagstream.recorders.sources import read_run

    run = _faulty(read_run(REAL_SUCCESS))
    faults = label_runs([run])[0].faults
    pipe = analyze_run(run, RobotPipeline("aff", 19, 0.001, max_speed=2.0)).faults
    assert faults["duplicate"] > 0 and faults["backwards"] > 0 and faults["out_of_range"] > 0
    assert faults == {("jumps" if k == "jump" else k): v for k, v in pipe.items()}
    line = format_encoding_summary(encoding_summary([faults], 0.001, 2.0))
    assert f"{faults['duplicate']} sample(s) refused (duplicate)" in line
    assert f"{faults['backwards']} sample(s) refused (backwards)" in line


def test_evaluate_with_a_model_says_duplicate_stamps_are_duplicates(tmp_path):
    from pagstream.recorders.mcap_io import write_run
    from pagstream.recorders.sources import read_run

    run = read_run(REAL_SUCCESS)
    idx = np.sort(np.r_[np.arange(run.t.size), [100, 200, 300]])  # three samples sent twice, same stamp
    write_run(dataclasses.replace(run, t=run.t[idx], xyz=run.xyz[idx], quat=run.quat[idx]), tmp_path / "dup.mcap")
    r = call("evaluate", str(tmp_path / "dup.mcap"), "--model", str(RECORDINGS / "models" / "outcome.pagmodel"))
    assert r.returncode == 0, r.stderr
    line = next(ln for ln in r.stdout.splitlines() if ln.startswith("encoding:"))
    assert "3 sample(s) refused (duplicate) in 1 run(s)" in line and "backwards" not in line, line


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
