"""The jump rule is a speed, applied with the actual time between samples, so it holds at any rate.

A sample is a jump (a change of reference, bridged: no path) when its displacement from the previous
accepted sample exceeds ``min(max_jump, max_speed * dt * time_unit)``. A distance per sample (the old
rule, 10 mm) threw real motion away at low rates: at 10 Hz it is 0.1 m/s.
"""

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pagstream import EncodingError, Grammar, Run, encode, frenet_frames, make_encoder
from pagstream.encoders import (
    DEFAULT_MAX_JUMP,
    DEFAULT_MAX_JUMP_DISTANCE_ONLY,
    DEFAULT_MAX_SPEED,
    DEFAULT_TIME_UNIT,
)
from pagstream.pipeline import RobotPipeline, analyze_run
from pagstream.recorders.sources import read_run

from .conftest import RECORDINGS

MS = 1_000_000  # ns
I64 = np.iinfo(np.int64)
LOGGER_JUMP = np.array([0.002, -0.01, 0.055])  # the HIRO logger's ~56 mm frame change


def assert_same(a: Grammar, b: Grammar) -> None:
    for f in Grammar._fields:
        assert np.array_equal(getattr(a, f), getattr(b, f)), f


def on_helix(s: np.ndarray, r: float = 0.2, c: float = 0.05) -> np.ndarray:
    """Points at arc length ``s`` (metres) along a helix of radius r rising c per radian."""
    th = np.asarray(s) / math.hypot(r, c)
    return np.c_[r * np.cos(th), r * np.sin(th), c * th]


def path(xyz: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(xyz, axis=0), axis=1).sum())


def symbols_for(length: float, step: float = 1e-3) -> float:
    """Symbols a curve of this length gives: one per unit step but the first (it has no frame before)."""
    return length / step - 1


def encode_with_stats(xyz, t, encoder="aff", base=19, **kw) -> tuple[Grammar, dict]:
    enc = make_encoder(encoder, base, **kw)
    g = Grammar.concat([enc.push(t, xyz), enc.flush()])
    return g, enc.run_stats


# -- any rate ---------------------------------------------------------------------------------
def fast_10hz(seconds: float = 20.0, speed: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """A robot at 0.5 m/s along a helix, sampled at 10 Hz: 50 mm and a 0.24 rad turn per sample."""
    t = np.arange(int(seconds * 10) + 1, dtype=np.int64) * 100 * MS
    return t, on_helix(speed * t * 1e-9)


@pytest.mark.parametrize("encoder", ["ff", "aff"])
def test_fast_robot_at_10_hz_loses_no_motion(encoder):
    t, xyz = fast_10hz()
    g, stats = encode_with_stats(xyz, t, encoder)
    assert stats["jumps"] == 0
    assert abs(g.symbol.size - symbols_for(path(xyz))) <= 1  # all ~10 m of path encoded
    assert_same(g, encode(xyz, encoder, t=t))
    # the old rule, 10 mm per sample, bridged every sample: nothing was left of the motion
    old, old_stats = encode_with_stats(xyz, t, encoder, max_speed=None, max_jump=DEFAULT_MAX_JUMP_DISTANCE_ONLY)
    assert old.symbol.size == 0 and old_stats["jumps"] == len(t) - 1


@pytest.mark.parametrize("encoder", ["ff", "aff"])
def test_logger_jump_in_a_fast_10_hz_stream_is_still_bridged(encoder):
    # 5 ms after sample k the logger changes frame by 56 mm (11 m/s); the arm goes on from there
    t, xyz = fast_10hz()
    k = 80
    tj = np.r_[t[: k + 1], t[k] + 5 * MS, t[k + 1 :]]
    xj = np.r_[xyz[: k + 1], xyz[k : k + 1] + LOGGER_JUMP, xyz[k + 1 :] + LOGGER_JUMP]
    g, stats = encode_with_stats(xj, tj, encoder)
    assert stats["jumps"] == 1
    ref = encode(xyz, encoder, t=t)  # the bridged curve is the stream without the jump, exactly
    assert np.array_equal(g.symbol, ref.symbol) and np.array_equal(g.time, ref.time)
    assert np.array_equal(g.sample, ref.sample + (ref.sample > k))


@pytest.mark.parametrize("encoder", ["ff", "aff"])
def test_baxter_gaps_of_40_ms_with_15_mm_moves_are_motion(encoder):
    # 200 Hz at 5 cm/s, with three 40 ms gaps in which the arm moved 15 mm (0.375 m/s)
    dt, ds = [], []
    for _ in range(3):
        dt += [5 * MS] * 200 + [40 * MS]
        ds += [0.05 * 0.005] * 200 + [0.015]
    t = np.r_[0, np.cumsum(dt)].astype(np.int64)
    xyz = on_helix(np.r_[0.0, np.cumsum(ds)])
    g, stats = encode_with_stats(xyz, t, encoder)
    assert stats["jumps"] == 0
    assert abs(g.symbol.size - symbols_for(path(xyz))) <= 1
    old, old_stats = encode_with_stats(xyz, t, encoder, max_speed=None)  # the old rule lost 45 mm
    assert old_stats["jumps"] == 3 and abs(old.symbol.size - symbols_for(path(xyz) - 0.045)) <= 2
    # Baxter's own rate, 25 Hz: every sample a 15 mm move
    t25 = np.arange(101, dtype=np.int64) * 40 * MS
    x25 = on_helix(np.arange(101) * 0.015)
    g, stats = encode_with_stats(x25, t25, encoder)
    assert stats["jumps"] == 0 and abs(g.symbol.size - symbols_for(path(x25))) <= 1


def test_max_jump_caps_a_sample_whatever_the_gap():
    # after a 10 s dropout the speed rule allows 20 m: the 0.5 m cap still calls 0.6 m a jump
    t = np.array([0, 5 * MS, 10_005 * MS, 10_010 * MS], np.int64)
    for move, jumps in ((0.4, 0), (0.6, 1)):
        xyz = np.array([[0, 0, 0], [0.001, 0, 0], [0.001 + move, 0, 0], [0.002 + move, 0, 0]])
        g, stats = encode_with_stats(xyz, t, "ff")
        assert stats["jumps"] == jumps
        assert abs(g.symbol.size - symbols_for(0.002 + move * (1 - jumps))) <= 1  # 402 mm of path, or 2 mm


def test_without_times_only_max_jump_applies():
    # sample indices say nothing of the rate: 10 mm per sample, unless max_jump says otherwise
    t, xyz = fast_10hz()
    assert encode(xyz, "aff").symbol.size == 0  # 50 mm per sample: all bridged
    wide = encode(xyz, "aff", max_jump=0.1)
    assert abs(wide.symbol.size - symbols_for(path(xyz))) <= 1
    assert np.array_equal(wide.symbol, encode(xyz, "aff", t=t).symbol)
    # max_speed is checked but has no effect without times
    assert np.array_equal(encode(xyz, "aff", max_jump=0.1, max_speed=1e-3).symbol, wide.symbol)
    with pytest.raises(EncodingError, match="max_speed"):
        encode(xyz, "aff", max_speed=-1.0)
    # frenet_frames follows the same rule
    assert frenet_frames(xyz)[0].shape[0] == 0
    tf, nf, bf = frenet_frames(xyz, t=t)
    assert abs(tf.shape[0] - path(xyz) / 1e-3) <= 1


def test_float_seconds_with_time_unit_one_equal_int_ns():
    t, xyz = fast_10hz()
    g_ns = encode(xyz, "aff", t=t)
    g_s = encode(xyz, "aff", t=t / 1e9, time_unit=1.0)
    assert g_s.time.dtype == np.float64
    assert np.array_equal(g_ns.symbol, g_s.symbol) and np.array_equal(g_ns.sample, g_s.sample)


def test_the_pipeline_and_runs_use_the_speed_rule():
    t, xyz = fast_10hz(seconds=5)
    run = Run(robot="fast", run_id="fast-10hz", t=t, xyz=xyz)
    g = run.encode()
    assert abs(g.symbol.size - symbols_for(path(xyz))) <= 1
    result = analyze_run(run, RobotPipeline())
    assert np.array_equal(result.grammar.symbol, g.symbol) and np.array_equal(result.grammar.time, g.time)


# -- time arithmetic --------------------------------------------------------------------------
@pytest.mark.parametrize(
    "t",
    [
        np.array([I64.min, I64.max], np.int64),  # 2**64 ns apart: an int64 difference would wrap
        np.array([I64.min, -1, 0, I64.max], np.int64),
        np.array([-(2**62), 2**62], np.int64),  # 2**63 ns apart: one more than int64 holds
        np.array([-1.7e308, 1.7e308]),  # the float difference overflows to inf
    ],
)
def test_time_differences_do_not_overflow(t):
    # the last sample moves 0.4 m after a gap of centuries: motion (under the 0.5 m cap), not a jump
    xyz = np.zeros((t.size, 3))
    xyz[-1] = [0.4, 0, 0]
    g, stats = encode_with_stats(xyz, t, "ff")
    assert stats["jumps"] == 0 and stats["accepted"] == t.size
    assert g.symbol.size == 399


def test_times_of_mixed_sign_are_10_ms_apart():
    # -5 ms to +5 ms is 10 ms: 2 m/s allows 20 mm
    t = np.array([-5 * MS, 5 * MS], np.int64)
    for move, jumps in ((0.015, 0), (0.025, 1)):
        assert encode_with_stats(np.array([[0, 0, 0], [move, 0, 0]]), t, "ff")[1]["jumps"] == jumps


def test_defaults_and_bad_parameters():
    enc = make_encoder("aff", 19)
    assert (enc.max_jump, enc.max_speed, enc.time_unit) == (DEFAULT_MAX_JUMP, DEFAULT_MAX_SPEED, DEFAULT_TIME_UNIT)
    assert (DEFAULT_MAX_JUMP, DEFAULT_MAX_SPEED, DEFAULT_TIME_UNIT) == (0.5, 2.0, 1e-9)
    assert enc._room == int(0.5 // 1e-3) + 2 == 501  # the output bound (0.5 / 0.001 is 499.99... in floats)
    assert make_encoder("aff", 19, max_speed=None).max_jump == DEFAULT_MAX_JUMP_DISTANCE_ONLY == 0.01
    assert make_encoder("aff", 19, max_jump=0.03, max_speed=None).max_jump == 0.03
    assert "max_speed=2.0" in repr(enc) and "time_unit=1e-09" in repr(enc)
    for bad in (0, 0.0, -1.0, math.inf, -math.inf, math.nan, "2", True):
        with pytest.raises(EncodingError, match="max_speed"):
            make_encoder("ff", 19, max_speed=bad)
    for bad in (0, -1e-9, math.inf, math.nan, None, "ns"):
        with pytest.raises(EncodingError, match="time_unit"):
            make_encoder("ff", 19, time_unit=bad)
    with pytest.raises(EncodingError, match="max_speed \\* time_unit"):
        make_encoder("ff", 19, max_speed=1e-200, time_unit=1e-200)  # underflows to 0
    with pytest.raises(EncodingError, match="max_speed \\* time_unit"):
        make_encoder("ff", 19, max_speed=1e200, time_unit=1e200)  # overflows to inf
    with pytest.raises(EncodingError, match="is too small: a sample may move up to"):
        make_encoder("ff", 19, 1e-7)  # 0.5 m / 0.1 um: 5 * 10^6 symbols from one sample
    assert make_encoder("ff", 19, 1e-7, 0.05).max_jump == 0.05


# -- HIRO unchanged ---------------------------------------------------------------------------
@pytest.mark.parametrize("path_", sorted(RECORDINGS.glob("*.mcap")), ids=lambda p: p.stem)
def test_bundled_recordings_are_unchanged(path_):
    # At 200 Hz, 2 m/s is exactly the old 10 mm per sample: every bundled grammar (and jump count) is
    # the one of the distance rule, ``max_speed=None`` with its 10 mm default, which is the old code.
    # (Checked at the change against the previous encoder too: 0 of 156 grammars differ.)
    run = read_run(path_)
    for encoder in ("ff", "aff"):
        for base in (7, 19, 91):
            new, new_stats = encode_with_stats(run.xyz, run.t, encoder, base)
            old, old_stats = encode_with_stats(run.xyz, run.t, encoder, base, max_speed=None, max_jump=0.01)
            assert_same(new, old)
            assert new_stats == old_stats
            assert_same(new, encode(run.xyz, encoder, base, t=run.t))
    assert new_stats["jumps"] == (1 if path_.stem.startswith("20") else 0)  # the logger's frame change


# -- streaming equals batch, with random times and speeds ---------------------------------------
@st.composite
def timed_streams(draw):
    """Random times (duplicates, backwards, 1-100 ms, gaps up to an hour) and speeds (rest, motion,
    jumps), NaNs; int ns or float seconds; a chunking."""
    n = draw(st.integers(2, 250))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    kind = rng.choice(4, n, p=[0.1, 0.03, 0.82, 0.05])  # duplicate, backwards, ordinary, long gap
    dt = np.where(kind == 2, rng.uniform(1e-3, 0.1, n), np.where(kind == 3, rng.uniform(1.0, 3600.0, n), 0.0))
    dt[kind == 1] = -rng.uniform(0, 0.05, (kind == 1).sum())
    speed = rng.choice([0.0, 0.05, 0.5, 1.9, 2.1, 10.0, 100.0], n) * rng.uniform(0.5, 1.5, n)
    d = rng.normal(0, 1, (n, 3))
    d *= (np.minimum(speed * np.maximum(dt, 0.005), 2.0) / np.linalg.norm(d, axis=1))[:, None]
    xyz = np.cumsum(d, axis=0) + rng.normal(0, 1, 3)
    xyz[rng.random(n) < 0.03] = np.nan
    seconds = np.cumsum(dt) + draw(st.sampled_from([0.0, 1.7e9]))
    float_time = draw(st.booleans())
    t = seconds if float_time else np.round(seconds * 1e9).astype(np.int64)
    cuts = sorted(set(draw(st.lists(st.integers(0, n), max_size=12))))
    return t, xyz, [0, *cuts, n], 1.0 if float_time else 1e-9


def reference_jumps(t, xyz, max_jump, max_speed, time_unit, max_coordinate=1e5) -> int:
    """The jump rule in plain Python (same float operations as the kernel)."""
    k = math.inf if max_speed is None else max_speed * time_unit
    jumps, tp, xp = 0, None, None
    for tv, x in zip(t.tolist(), xyz.tolist(), strict=True):
        if not (all(abs(c) <= max_coordinate for c in x) and math.isfinite(tv)):
            continue
        if tp is not None and not tv > tp:
            continue
        if xp is not None:
            e = [a - b for a, b in zip(x, xp, strict=True)]
            chord = math.sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2])
            dt = float(tv - tp) if (tp >= 0 or tv < 0) else float(tv) - float(tp)
            reach = k * dt
            if not reach < max_jump:
                reach = max_jump
            jumps += not chord <= reach
        tp, xp = tv, x
    return jumps


@pytest.mark.parametrize("encoder", ["ff", "aff"])
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    data=timed_streams(),
    base=st.sampled_from([7, 19, 91]),
    step=st.sampled_from([2e-4, 1e-3, 3e-3]),
    max_speed=st.sampled_from([None, 0.1, 2.0, 50.0]),
    max_jump=st.sampled_from([None, 0.01, 0.5]),
)
def test_streaming_equals_batch_with_random_times_and_speeds(encoder, data, base, step, max_speed, max_jump):
    t, xyz, bounds, unit = data
    kw = {"max_jump": max_jump, "max_speed": max_speed, "time_unit": unit}
    whole = encode(xyz, encoder, base, step, t=t, **kw)
    enc = make_encoder(encoder, base, step, **kw)
    room = int(enc.max_jump // step) + 2
    parts = []
    for lo, hi in zip(bounds[:-1], bounds[1:], strict=True):
        parts.append(enc.push(t[lo:hi], xyz[lo:hi]))
        assert_same(Grammar.concat(parts), encode(xyz[:hi], encoder, base, step, t=t[:hi], **kw))  # every prefix
    stats = enc.stats
    assert_same(Grammar.concat(parts + [enc.flush()]), whole)
    one = make_encoder(encoder, base, step, **kw)
    scalar = float if unit == 1.0 else int
    singles = [one.push(scalar(t[i]), xyz[i]) for i in range(len(t))]
    assert one.stats == stats
    assert_same(Grammar.concat(singles + [one.flush()]), whole)
    assert max(g.symbol.size for g in singles) <= room
    assert stats["jumps"] == reference_jumps(t, xyz, enc.max_jump, max_speed, unit)


def test_review_and_evaluate_report_the_jumps_they_bridged(tmp_path):
    """A 0.3 m jump added to a bundled run (which has the HIRO logger's own): both bridged, and
    said by ``review`` and ``evaluate``."""
    import dataclasses
    import json

    from pagstream.recorders.mcap_io import write_run

    from .proc import call

    src = read_run(sorted(RECORDINGS.glob("*.mcap"))[0])
    xyz = src.xyz.copy()
    xyz[xyz.shape[0] // 2 :] += [0.3, 0.0, 0.0]
    write_run(dataclasses.replace(src, xyz=xyz), tmp_path / "jump.mcap")
    r = call("review", str(tmp_path / "jump.mcap"), "-o", str(tmp_path / "j.rrd"))
    assert r.returncode == 0, r.stderr
    assert "jumps above 2 m/s: 2 sample(s) bridged as jumps in 1 run(s)" in r.stdout
    r = call("evaluate", str(tmp_path / "jump.mcap"), "--model", "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["encoding"]["faults"]["jumps"] == {"samples": 2, "runs": 1}


def test_a_step_outside_its_range_is_refused_and_one_longer_than_the_motion_is_reported(tmp_path):
    """``--step 1e300`` (or 1e-9) is a one-line usage error; a step longer than every run's motion
    is legal but its silence is said: the runs that gave no symbol are counted."""
    from .proc import call

    rec = str(sorted(RECORDINGS.glob("*.mcap"))[0])
    for bad in ("1e300", "1e-9"):
        r = call("encode", rec, "--step", bad)
        assert r.returncode == 2 and "--step: expected a unit step of 5e-07 to 100000 m" in r.stderr, r.stderr
        assert r.stderr.strip().splitlines()[-1].startswith("pagstream encode: error: argument --step"), r.stderr
    r = call("review", rec, "--step", "20", "-o", str(tmp_path / "s.rrd"))
    assert r.returncode == 0, r.stderr
    assert "1 run(s) gave no symbol (is the unit step longer than their motion?)" in r.stdout


# -- the cap of one sample follows the jump speed (issue 13: a fast robot at 10 Hz) -----------------
def fast_run(i: int, speed: float = 7.0, seconds: float = 20.0) -> Run:
    """A 10 Hz robot at 7 m/s (0.7 m per sample, beyond a fixed 0.5 m cap) on a wide helix, two
    behaviors of its own; ``i`` shifts it."""
    t = np.arange(int(seconds * 10), dtype=np.int64) * 100 * MS + i * 10**12
    xyz = on_helix(speed * (t - t[0]) * 1e-9, r=5.0, c=1.0) + [i, 0, 0]
    half = int(t[t.size // 2])
    return Run("fast", f"fast-{i}", t, xyz, transitions=[(int(t[0]), "sweep"), (half, "return")])


def test_a_fast_robot_at_10_hz_keeps_its_real_motion_and_a_logger_jump_is_still_bridged():
    from pagstream.task import Task

    task = Task.from_runs([fast_run(i) for i in range(3)])
    assert task.max_speed == pytest.approx(70.0, rel=1e-3)  # ten times its 7 m/s
    assert task.max_jump >= 10 * 0.7  # well above its largest real move (the old cap: 0.5 m)
    held = fast_run(3)
    k = 120  # from sample k on the logger's frame is 30 m away (300 m/s)
    held.xyz[k:] += [30.0, 0.0, 0.0]
    moves = np.linalg.norm(np.diff(held.xyz, axis=0), axis=1)
    real = float(moves.sum() - moves[k - 1])
    pipe = RobotPipeline("aff", 19, task.step, max_speed=task.max_speed)  # as analyze and evaluate build it
    res = analyze_run(held, pipe)
    assert pipe.jumps == 1
    assert abs(res.grammar.symbol.size - symbols_for(real, task.step)) <= 2  # all ~139 m of real motion
    stats: dict[str, int] = {}
    g = held.encode("aff", 19, task.step, max_speed=task.max_speed, stats=stats)  # what training encodes
    assert stats["jumps"] == 1 and np.array_equal(g.symbol, res.grammar.symbol)
    # a fixed 0.5 m cap (the rule before) bridged every real sample: no motion left
    old = held.encode("aff", 19, task.step, max_jump=DEFAULT_MAX_JUMP, max_speed=task.max_speed, stats=stats)
    assert old.symbol.size == 0 and stats["jumps"] == len(moves)


def test_the_cap_follows_the_jump_speed_and_still_bounds_the_output():
    from pagstream.encoders import JUMP_HORIZON_S, default_max_jump

    assert make_encoder().max_jump == default_max_jump(DEFAULT_MAX_SPEED) == DEFAULT_MAX_JUMP == 0.5  # unchanged
    assert make_encoder(max_speed=None).max_jump == DEFAULT_MAX_JUMP_DISTANCE_ONLY
    assert make_encoder(max_speed=0.1).max_jump == DEFAULT_MAX_JUMP  # never below 0.5 m
    step, speed = 0.01, 70.0
    cap = speed * JUMP_HORIZON_S  # 17.5 m
    assert make_encoder("ff", 19, step, max_speed=speed).max_jump == cap
    t = np.array([0, 100 * MS, 10_100 * MS, 10_200 * MS], np.int64)  # a 10 s dropout
    for move, jumps in ((17.0, 0), (18.0, 1)):
        xyz = np.array([[0, 0, 0], [0.5, 0, 0], [0.5 + move, 0, 0], [1.0 + move, 0, 0]])
        enc = make_encoder("ff", 19, step, max_speed=speed)
        singles = [enc.push(t[i : i + 1], xyz[i : i + 1]) for i in range(4)]
        assert enc.stats["jumps"] == jumps
        assert max(g.symbol.size for g in singles) <= int(cap // step) + 2  # the output bound holds
    assert make_encoder("ff", 19, 1e-6, max_speed=speed).max_jump == 1.0  # at most 10^6 steps a sample


def glitchy(runs: list[Run], value: float, every: int) -> list[Run]:
    """Copies of ``runs`` with x = ``value`` on one pose in ``every`` (a logger's isolated glitches)."""
    import dataclasses

    out = []
    for r in runs:
        xyz = r.xyz.copy()
        xyz[20::every, 0] = value
        out.append(dataclasses.replace(r, xyz=xyz))
    return out


@pytest.mark.parametrize("value, every", [(50.0, 40), (50.0, 500), (1e300, 40), (-1e300, 500)])
def test_isolated_glitch_samples_do_not_choose_the_step_or_the_jump_speed(value, every):
    """Every glitch is two 50 m moves in 4 ms (12,500 m/s): without the running median they set the
    jump speed (1.24e5 m/s), and their path the step (5 m); 1e300 overflowed in a RuntimeWarning."""
    import warnings

    from pagstream.task import Task

    def run(i: int) -> Run:  # 250 Hz, 0.1-0.25 m/s, two behaviors
        t = np.arange(2500, dtype=np.int64) * 4 * MS
        s = 0.1 * t * 1e-9 + 0.015 * np.sin(t * 1e-9 * (1 + 0.1 * i))
        return Run("arm", f"arm-{i}", t, on_helix(s), transitions=[(0, "reach"), (int(t[1200]), "wipe")])

    clean = [run(i) for i in range(4)]
    want = Task.from_runs(clean)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no RuntimeWarning leaks
        got = Task.from_runs(glitchy(clean, value, every))
        assert got.mismatches(glitchy(clean, value, every)) == []
    assert got.step == want.step == 0.005  # a 0.5 m segment on 4 runs: ~80 steps
    assert got.max_speed == pytest.approx(want.max_speed, rel=0.05)
    assert got.path_m == pytest.approx(want.path_m, rel=0.05)
    assert got.sample_dt_s == want.sample_dt_s


def test_a_training_without_symbols_says_the_step_and_why():
    from pagstream.analyzers.evaluate import label_runs
    from pagstream.errors import InputError
    from pagstream.training import fit_task

    raw = [fast_run(i) for i in range(2)]
    runs = label_runs(raw, "aff", 19, 1000.0, 70.0)
    for task in ("behavior", "outcome"):
        with pytest.raises(
            InputError,
            match=r"no training run gives a symbol at the 1000 m unit step \(given\): the runs' median behavior "
            r"segment travels 69.[0-9] m \(jumps above 70 m/s left out\); a 1 m step gives it about 80 symbols",
        ):
            fit_task(runs, task, encoder="AFF", base=19, step=1000.0, max_speed=70.0)


def test_a_task_a_model_file_could_not_hold_is_refused_at_training():
    """Samples alternating 4 km apart every 4 ms (no isolated glitch: the median keeps them) would
    choose a 10^7 m/s jump speed, which no model file may hold: refused before any training."""
    from pagstream.errors import ModelError
    from pagstream.task import Task

    t = np.arange(1000, dtype=np.int64) * 4 * MS
    xyz = on_helix(0.1 * t * 1e-9)
    xyz[::2, 0] += 4000.0
    with pytest.raises(ModelError, match=r"^the task of the training runs: robot_task field 'max_speed' is 99999"):
        Task.from_runs([Run("arm", "bad", t, xyz)])
