"""The other tasks' fixtures: BIRL recordings (tests/data/birl) and the synthetic tasks (tests/tasks.py).

Sanity only: they load as pagstream runs, their behaviors are the documented ones, their clocks
and scales are what they claim, and ``pagstream encode`` takes them. Nothing here says how well
pagstream classifies them.
"""

import json
import subprocess
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from pagstream.cli import main
from pagstream.recorders.sources import read_run, recording_paths

from . import tasks
from .conftest import ROOT

BIRL = Path(__file__).resolve().parent / "data" / "birl"
BIRL_SOURCE = ROOT.parent / "shared" / "data" / "birl"
SKILLS = [f"skill-{k}" for k in range(1, 7)]


def runs_in(folder: str):
    return [read_run(p) for p in recording_paths([BIRL / folder])]


def median_dt_ms(run) -> float:
    dt = np.diff(run.t)
    return float(np.median(dt[dt > 0])) / 1e6


def path_m(run) -> float:
    return float(np.linalg.norm(np.diff(run.xyz, axis=0), axis=1).sum())


def behaviors(run) -> list[str]:
    return [b for _, b in run.transitions]


def test_the_birl_fixtures_keep_their_licence_and_stay_small():
    assert "Redistribution and use in source and binary forms" in (BIRL / "LICENSE.txt").read_text()
    assert sum(p.stat().st_size for p in BIRL.rglob("*") if p.is_file()) < 4 * 2**20


def test_the_whole_iiwa_run_is_cyclic_with_transfer_between_the_six_skills():
    (run,) = runs_in("iiwa-whole")
    assert (run.robot, run.source, run.frame_id, run.outcome) == ("iiwa", "birl_iiwa", "iiwa_link_0", None)
    assert behaviors(run) == ["transfer", *[x for s in SKILLS for x in (s, "transfer")]]
    assert run.t.size == 3012 and np.all(np.diff(run.t) >= 0) and int((np.diff(run.t) == 0).sum()) == 36
    assert median_dt_ms(run) == pytest.approx(8.0, abs=0.5) and path_m(run) == pytest.approx(3.53, abs=0.01)
    assert run.wrench is not None and run.wrench.shape[1] == 6 and np.all(np.diff(run.wrench_t) > 0)


def test_the_iiwa_cycles_are_skill_then_transfer_out_and_back_without_overlap():
    runs = runs_in("iiwa-cycles")
    assert [r.metadata["skill_tag"] for r in runs] == ["2", "3", "4", "5", "6"]
    for a, b in zip(runs, runs[1:], strict=False):
        assert a.t[-1] < b.t[0]
    for r in runs:
        assert behaviors(r) == ["skill", "transfer"] and r.source == "birl_iiwa"
        assert np.linalg.norm(r.xyz[-1] - r.xyz[0]) < 2e-3  # back at the rest pose
        assert path_m(r) > 0.4


def test_the_baxter_trials_each_hold_one_skill():
    runs = runs_in("baxter")
    assert Counter(behaviors(r)[0] for r in runs) == {"skill-3": 12, "skill-7": 15}
    for r in runs:
        assert len(r.transitions) == 1 and r.transitions[0][0] == r.t[0]
        assert (r.robot, r.source, r.frame_id, r.outcome) == ("baxter", "birl_baxter", "base", "success")
        assert r.metadata["skill_tag"] == behaviors(r)[0].removeprefix("skill-")
        assert 490 <= r.t.size <= 1230 and 0.5 < path_m(r) < 1.8
    dup = sum(int((np.diff(r.t) == 0).sum()) for r in runs) / sum(r.t.size for r in runs)
    assert dup == pytest.approx(0.22, abs=0.01)  # kept: the encoder drops and counts them


@pytest.mark.skipif(not BIRL_SOURCE.is_dir(), reason="../shared/data/birl is not here")
def test_the_birl_fixtures_are_what_the_script_makes(tmp_path):
    script = Path(__file__).resolve().parent / "data" / "make_birl_fixtures.py"
    r = subprocess.run(
        [sys.executable, str(script), "--out", str(tmp_path)], capture_output=True, text=True, timeout=120
    )
    assert r.returncode == 0, r.stderr
    made = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*") if p.is_file())
    assert made == sorted(p.relative_to(BIRL) for p in BIRL.rglob("*") if p.is_file())
    for p in made:
        if p.suffix != ".mcap":
            assert (tmp_path / p).read_text() == (BIRL / p).read_text(), p
            continue
        new, old = read_run(tmp_path / p), read_run(BIRL / p)  # the same runs, whatever the MCAP writer's bytes
        for field in ("t", "xyz", "quat", "wrench_t", "wrench"):
            assert np.array_equal(getattr(new, field), getattr(old, field)), (p, field)
        for field in ("transitions", "metadata", "outcome", "frame_id", "source", "run_id"):
            assert getattr(new, field) == getattr(old, field), (p, field)


NOMINAL_DT_MS = {"pick_and_place": 10.0, "two_phase": 20.0, "one_phase": 10.0, "fast_10hz": 100.0}


@pytest.fixture(scope="module")
def task_runs():
    return {name: f(4, seed=7) for name, f in tasks.TASKS.items()}


@pytest.mark.parametrize("name", sorted(tasks.TASKS))
def test_a_synthetic_task_has_its_own_behaviors_clock_and_logger_quantum(task_runs, name):
    names, dt_ms = list(tasks.PHASES[name]), NOMINAL_DT_MS[name]
    for run in task_runs[name]:
        seq = behaviors(run)
        assert list(dict.fromkeys(seq)) == names and run.source == f"synthetic_{name}"
        assert run.transitions[0][0] == run.t[0] and np.all(np.diff(run.t) > 0)
        assert median_dt_ms(run) == pytest.approx(dt_ms, rel=0.02)
        assert np.abs(run.xyz / tasks.QUANTUM - np.round(run.xyz / tasks.QUANTUM)).max() < 1e-3
        assert np.allclose(np.linalg.norm(run.quat, axis=1), 1.0, atol=1e-8)
        for (t0, _), (t1, _) in zip(run.transitions, run.transitions[1:], strict=False):
            assert np.count_nonzero((run.t >= t0) & (run.t < t1)) >= 10  # every phase is many samples


def test_pick_and_place_repeats_its_cycle(task_runs):
    for run in task_runs["pick_and_place"]:
        seq = behaviors(run)
        cycles = int(run.metadata["cycles"])
        assert cycles in (2, 3) and seq == list(tasks.PHASES["pick_and_place"]) * cycles


@pytest.mark.parametrize("name", sorted(tasks.TASKS))
def test_runs_differ_but_a_seed_repeats_them_whatever_the_number_of_runs(task_runs, name):
    runs = task_runs[name]
    again = tasks.TASKS[name](2, seed=7)
    for a, b in zip(runs, again, strict=False):  # the first two
        assert np.array_equal(a.t, b.t) and np.array_equal(a.xyz, b.xyz) and a.transitions == b.transitions
    assert len({r.t.size for r in runs}) > 1 and len({round(path_m(r), 3) for r in runs}) == len(runs)
    other = tasks.TASKS[name](1, seed=8)[0]
    assert not np.array_equal(other.xyz[:10], runs[0].xyz[:10])


def test_motion_scales_match_each_task(task_runs):
    steps = {
        n: np.concatenate([np.linalg.norm(np.diff(r.xyz, axis=0), axis=1) for r in rs]) for n, rs in task_runs.items()
    }
    for n in ("pick_and_place", "two_phase", "one_phase"):
        assert steps[n].max() < 0.009  # below pagstream's default max_jump (10 mm)
    speed = steps["fast_10hz"] / 0.1
    assert 0.5 < np.quantile(speed, 0.99) and speed.max() < 1.3


def test_fast_10hz_carries_one_5_cm_jump_inside_inspect(task_runs):
    for run in task_runs["fast_10hz"]:
        j = int(run.metadata["jump_index"])
        offset = np.array([float(v) for v in run.metadata["jump_offset_m"].split(",")])
        assert np.linalg.norm(offset) == pytest.approx(0.05, abs=1e-5)
        starts = dict((b, t) for t, b in run.transitions)
        assert starts["inspect"] < run.t[j - 1] and run.t[j] < starts["return"]
        step = run.xyz[j] - run.xyz[j - 1]
        assert np.linalg.norm(step - offset) < 0.025  # the jump is larger than the scan's own step


def test_write_task_writes_one_recording_per_run(task_runs, tmp_path):
    paths = tasks.write_task(task_runs["two_phase"], tmp_path / "two")
    assert [p.name for p in paths] == [f"{r.run_id}.mcap" for r in task_runs["two_phase"]]
    for p, r in zip(paths, task_runs["two_phase"], strict=True):
        back = read_run(p)
        assert np.array_equal(back.t, r.t) and np.allclose(back.xyz, r.xyz, rtol=0, atol=1e-12)
        assert back.transitions == r.transitions and back.source == r.source and back.metadata["seed"] == "7"


@pytest.mark.parametrize("folder", ["iiwa-whole", "iiwa-cycles", "baxter"])
def test_pagstream_encode_takes_the_birl_fixtures(folder, capsys):
    assert main(["encode", str(BIRL / folder), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert len(out) == len(list((BIRL / folder).glob("*.mcap")))
    for run in out:
        assert len(run["symbols"]) > 200
        assert [s["behavior"] for s in run["segments"]][0] in ("transfer", "skill", "skill-3", "skill-7")


def test_pagstream_encode_takes_every_synthetic_task(task_runs, tmp_path, capsys):
    for name, runs in task_runs.items():
        tasks.write_task(runs[:2], tmp_path / name)
        assert main(["encode", str(tmp_path / name), "--json"]) == 0
        out = json.loads(capsys.readouterr().out)
        assert len(out) == 2
        for run in out:
            assert run["symbols"] and [s["behavior"] for s in run["segments"]][0] == tasks.PHASES[name][0]
