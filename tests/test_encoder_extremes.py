"""Extreme inputs: absurd coordinates, huge jumps, subnormals, extreme times.

The compiled kernel does not check indices, so one sample completing more unit steps than the
output room would write out of bounds (a sample at x = 1e17 used to abort the process). These
tests check the documented bound (at most ``floor(max_jump / step) + 2`` symbols per sample, whatever
the jump speed rule and the times), that rejected samples are counted and act as if absent, and that
streaming still equals batch.
"""

import math
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pagstream import EncodingError, Grammar, encode, make_encoder
from pagstream.encoders import (
    _BLOCK,
    _ERR_STATE,
    _I_N_DIRS,
    _I_POS,
    _I_STOPS,
    _I_USED,
    _STOPPED,
    DEFAULT_MAX_COORDINATE,
    DEFAULT_MAX_JUMP,
    _encode_kernel,
    _push_entry_points,
)

from .conftest import ROOT

I64 = np.iinfo(np.int64)
EXTREMES = [1e300, -1e300, 1e17, -1e17, 1e15, -1e15, 1e6, 1.0000001e5, 5e-324, -5e-324, 1e-310, 0.0, 1e5, -1e5]
TIME_KINDS = ["int", "int_max", "int_min", "float", "float_huge", "float_tiny"]
T5 = 5_000_000  # 200 Hz in int ns, the encoder's default time unit
# seconds per unit that make each kind of times 5 ms apart (None: not representable, speed rule off)
KIND_UNITS = {"int": 1e-9, "int_max": 5e-3, "int_min": 5e-3, "float": 1.0, "float_huge": None, "float_tiny": None}
SPEEDS = [None, 2.0, 0.05, 1e3]
UNITS = [1e-9, 5e-3, 1.0, 1e-306]


def room(step: float, max_jump: float = DEFAULT_MAX_JUMP) -> int:
    """The documented bound on the symbols one sample completes."""
    return int(max_jump // step) + 2


def per_sample_max(g: Grammar) -> int:
    return int(np.bincount(g.sample).max()) if g.sample.size else 0


def assert_same(a: Grammar, b: Grammar) -> None:
    for f in Grammar._fields:
        assert np.array_equal(getattr(a, f), getattr(b, f)), f


def times(kind: str, n: int) -> np.ndarray:
    i = np.arange(n)
    return {
        "int": i.astype(np.int64) * 5_000_000,
        "int_max": I64.max - (n - 1) + i.astype(np.int64),  # ends exactly at int64 max
        "int_min": I64.min + i.astype(np.int64),
        "float": i * 0.005,
        "float_huge": np.linspace(1e300, 1.7e308, n),
        "float_tiny": i * 5e-324,  # subnormal times, still strictly increasing
    }[kind]


@st.composite
def extreme_streams(draw):
    """A real-looking random walk (drift, rest, jumps) with extreme values mixed in, and a chunking."""
    n = draw(st.integers(2, 300))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    scale = draw(st.sampled_from([1e-5, 1e-4, 5e-4, 3e-3]))
    origin = np.asarray(draw(st.sampled_from([(0, 0, 0), (0.4, -0.2, 0.9), (9.9e4, -9.9e4, 1.0)])), float)
    steps = rng.normal(0, scale, (n, 3)) + rng.normal(0, scale, 3)
    steps[rng.random(n) < 0.1] = 0.0
    steps[rng.random(n) < 0.03] += rng.normal(0, 0.05, 3)  # ordinary jumps (frame changes)
    xyz = origin + np.cumsum(steps, axis=0)
    mode = draw(st.sampled_from(["sprinkle", "alternate", "all"]))
    values = draw(st.lists(st.sampled_from(EXTREMES), min_size=1, max_size=4))
    if mode == "alternate":  # 0/1e17/0/1e17...-style: every other sample is extreme
        hit = np.arange(n) % 2 == 1
    elif mode == "all":
        hit = np.ones(n, bool)
    else:
        hit = rng.random(n) < draw(st.sampled_from([0.02, 0.2]))
    for i in np.flatnonzero(hit):
        axes = rng.random(3) < 0.5
        axes[rng.integers(3)] = True
        xyz[i, axes] = rng.choice(values, axes.sum())
    xyz[rng.random(n) < 0.02] = np.nan
    t = times(draw(st.sampled_from(TIME_KINDS)), n)
    back = np.flatnonzero(rng.random(n) < 0.03)
    t[back] = t[np.maximum(back - rng.integers(0, 5, back.size), 0)]  # duplicate/backwards times
    cuts = sorted(set(draw(st.lists(st.integers(0, n), max_size=10))))
    return t, xyz, [0, *cuts, n]


def expected_rejects(t, xyz, max_coordinate=DEFAULT_MAX_COORDINATE):
    nonfinite = ~np.isfinite(xyz).all(axis=1) | ~np.isfinite(t)
    out_of_range = ~nonfinite & (np.abs(np.nan_to_num(xyz)) > max_coordinate).any(axis=1)
    return nonfinite, out_of_range


@pytest.mark.parametrize("encoder", ["ff", "aff"])
@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    data=extreme_streams(),
    base=st.sampled_from([7, 19, 91]),
    step=st.sampled_from([2e-4, 1e-3, 3e-3]),
    speed=st.sampled_from(SPEEDS),
    unit=st.sampled_from(UNITS),
)
def test_extremes_are_bounded_counted_and_stream_like_batch(encoder, data, base, step, speed, unit):
    t, xyz, bounds = data
    kw = {"max_speed": speed, "time_unit": unit}
    whole = encode(xyz, encoder, base, step, t=t, **kw)
    enc = make_encoder(encoder, base, step, **kw)
    assert per_sample_max(whole) <= room(step, enc.max_jump)  # its cap follows the jump speed
    # chunked streaming equals batch, and so does one sample at a time
    parts = [enc.push(t[lo:hi], xyz[lo:hi]) for lo, hi in zip(bounds[:-1], bounds[1:], strict=True)]
    for p in parts:
        assert per_sample_max(p) <= room(step, enc.max_jump)
    stats = enc.stats
    assert_same(Grammar.concat(parts + [enc.flush()]), whole)
    one = make_encoder(encoder, base, step, **kw)
    singles = [one.push(t[i], xyz[i]) for i in range(len(t))]
    assert max(p.symbol.size for p in singles) <= room(step, enc.max_jump)
    assert one.stats == stats
    assert_same(Grammar.concat(singles + [one.flush()]), whole)
    # rejected samples are counted, and act exactly as if they were not there
    nonfinite, out_of_range = expected_rejects(t, xyz)
    assert stats["samples"] == len(t)
    assert stats["nonfinite"] == nonfinite.sum() and stats["out_of_range"] == out_of_range.sum()
    assert stats["accepted"] + stats["nonfinite"] + stats["out_of_range"] + stats["backwards"] == len(t)
    kept = np.flatnonzero(~nonfinite & ~out_of_range)
    clean = encode(xyz[kept], encoder, base, step, t=t[kept], **kw)
    assert np.array_equal(whole.symbol, clean.symbol) and np.array_equal(whole.time, clean.time)
    assert np.array_equal(whole.sample, kept[clean.sample])


@pytest.mark.parametrize("encoder", ["ff", "aff"])
@pytest.mark.parametrize("huge", [1e300, -1e300, 1e17, 1e15, 1.5e5])
def test_one_absurd_pose_in_a_real_looking_walk(encoder, huge):
    # the attacker's case: a walk near a robot's workspace, then one absurd pose, one sample at a time
    rng = np.random.default_rng(0)
    xyz = np.cumsum(rng.normal(0, 1e-4, (2000, 3)), axis=0) + [0.4, -0.2, 0.9]
    bad = xyz.copy()
    bad[1000] = [huge, 0.1, 0.3]
    bad[1001] = [huge + 7.3, 2.1, -5.0]
    enc = make_encoder(encoder, 19)
    got = [enc.push(i * T5, bad[i]) for i in range(len(bad))]
    assert max(g.symbol.size for g in got) <= room(1e-3)
    assert enc.stats["out_of_range"] == 2 and enc.stats["jumps"] == 0
    ref = encode(np.delete(xyz, [1000, 1001], axis=0), encoder, 19)
    assert np.array_equal(Grammar.concat(got).symbol, ref.symbol)


@pytest.mark.parametrize("encoder", ["ff", "aff"])
def test_alternating_huge_jumps(encoder):
    n = 1001
    far = np.zeros((n, 3))
    far[1::2, 0] = 1e17  # 0, 1e17, 0, 1e17 ...: every far sample is out of range
    enc = make_encoder(encoder, 19)
    g = Grammar.concat([enc.push(np.arange(n) * T5, far), enc.flush()])
    assert g.symbol.size == 0 and enc.run_stats["out_of_range"] == n // 2 and enc.run_stats["jumps"] == 0
    near = np.zeros((n, 3))
    near[1::2, 0] = DEFAULT_MAX_COORDINATE  # the same inside the bound: every sample is a jump, no path
    enc = make_encoder(encoder, 19)
    g = Grammar.concat([enc.push(np.arange(n) * T5, near), enc.flush()])
    assert g.symbol.size == 0 and enc.run_stats["jumps"] == n - 1 and enc.run_stats["out_of_range"] == 0


@pytest.mark.parametrize("encoder", ["ff", "aff"])
@pytest.mark.parametrize("offset", [2.0**16, -(2.0**16), 0.0625])
def test_frame_changes_far_away_are_bridged_exactly(encoder, offset):
    # a walk on a 2**-20 m grid (about 1 um, like HIRO's quantisation) whose frame switches back and
    # forth by `offset` every 300 samples, at rest while it switches (a jump sample adds no path):
    # differences are exact, so the bridged curve is the walk itself, however far the frames
    rng = np.random.default_rng(5)
    steps = np.round(rng.normal(0, 2e-4, (3000, 3)) * 2**20) / 2**20
    steps[::300] = 0.0
    walk = np.cumsum(steps, axis=0)
    shifted = walk.copy()
    shifted[(np.arange(3000) // 300) % 2 == 1] += offset
    enc = make_encoder(encoder, 19)
    g = Grammar.concat([enc.push(np.arange(3000) * T5, shifted), enc.flush()])
    assert enc.run_stats["jumps"] == 9
    assert_same(g, encode(walk, encoder, 19, t=np.arange(3000) * T5))
    assert np.array_equal(g.symbol, encode(shifted, encoder, 19).symbol)  # without times: 10 mm per sample


def test_coordinates_at_the_bound_and_subnormals():
    edge = DEFAULT_MAX_COORDINATE
    xyz = np.array([[edge, -edge, edge], [np.nextafter(edge, np.inf), 0, 0], [5e-324, -5e-324, 0.0], [0, 0, 1e-310]])
    enc = make_encoder("ff", 19)
    enc.push(np.arange(4) * T5, xyz)
    assert enc.stats["out_of_range"] == 1 and enc.stats["accepted"] == 3 and enc.stats["jumps"] == 1


@pytest.mark.parametrize("kind", TIME_KINDS)
def test_extreme_times(kind):
    rng = np.random.default_rng(1)
    xyz = np.cumsum(rng.normal(0, 3e-4, (500, 3)), axis=0)
    t = times(kind, 500)
    unit = KIND_UNITS[kind]
    kw = {"max_speed": None} if unit is None else {"time_unit": unit}
    g = encode(xyz, "aff", 19, t=t, **kw)
    assert g.symbol.size > 20 and np.array_equal(g.time, t[g.sample])
    assert np.array_equal(g.symbol, encode(xyz, "aff", 19).symbol)  # 5 ms apart: as without times
    t2 = t.copy()
    t2[250:] = t2[249]  # stuck at the last time (int64 max, 1.7e308...): everything after is a duplicate
    enc = make_encoder("aff", 19, **kw)
    enc.push(t2, xyz)
    assert enc.stats["backwards"] == 250


def test_nonfinite_float_times_are_counted():
    xyz = np.zeros((4, 3))
    enc = make_encoder("ff", 19)
    enc.push(np.array([0.0, np.inf, np.nan, -np.inf]), xyz)
    assert enc.stats["nonfinite"] == 3 and enc.stats["accepted"] == 1


def test_bad_max_coordinate_is_refused():
    for bad in (0.0, -1.0, math.inf, math.nan):
        with pytest.raises(EncodingError, match="max_coordinate"):
            make_encoder("ff", 19, max_coordinate=bad)
    with pytest.raises(EncodingError, match="float spacing"):
        make_encoder("ff", 19, 1e-3, max_coordinate=1e12)  # spacing 1.2e-4 m: a tenth of the step
    smallest = make_encoder("ff", 19, 1e-8, 1e-2)  # the smallest step allowed (max_jump / step <= 10^6)
    assert smallest.max_coordinate == DEFAULT_MAX_COORDINATE


@pytest.mark.parametrize("encoder", ["ff", "aff"])
def test_kernel_stops_before_a_sample_that_does_not_fit(encoder):
    # the check that makes memory safety independent of the bound: with output room for 3 symbols,
    # a sample completing ~20 steps must be left wholly unprocessed, and resuming gives batch output
    enc = make_encoder(encoder, 19, 1e-3, 0.05, max_speed=None)  # distance only: sample 3 is no jump
    xyz = np.array([[0, 0, 0], [0.001, 0, 0], [0.0015, 0.0005, 0], [0.02, 0.01, 0.004], [0.03, 0.01, 0]])
    ts = np.arange(5, dtype=np.int64)
    out, tbuf = np.zeros((2, 3), np.int64), np.zeros(4, np.int64)
    got = []
    k = _encode_kernel(ts, xyz, enc._f, enc._st, tbuf, out, np.empty((0, 9)))
    n = _STOPPED - k  # stopped, after writing n symbols
    got += out[0, :n].tolist()
    used = int(enc._st[_I_USED])
    assert used == 3 and 0 <= n <= 3
    f, s = enc._f.copy(), enc._st.copy()
    assert _encode_kernel(ts[used:], xyz[used:], enc._f, enc._st, tbuf, out, np.empty((0, 9))) == _STOPPED
    assert enc._st[_I_STOPS] == s[_I_STOPS] + 1 and enc._st[_I_USED] == 0
    s[_I_STOPS], s[_I_USED] = enc._st[_I_STOPS], 0
    assert np.array_equal(enc._f, f) and np.array_equal(enc._st, s)  # nothing of it was processed
    rest = enc.push(ts[used:], xyz[used:])
    assert got + rest.symbol.tolist() == encode(xyz, encoder, 19, 1e-3, max_jump=0.05).symbol.tolist()


def test_kernel_refuses_malformed_buffers():
    enc = make_encoder("ff", 19)
    args = (np.arange(2), np.zeros((2, 3)))
    assert _encode_kernel(*args, enc._f[:10], enc._st, enc._tbuf, enc._out, np.empty((0, 9))) == -2
    assert _encode_kernel(*args, enc._f, enc._st[:4], enc._tbuf, enc._out, np.empty((0, 9))) == -2
    assert _encode_kernel(*args, enc._f, enc._st, enc._tbuf[:0], enc._out, np.empty((0, 9))) == -2
    assert _encode_kernel(*args, enc._f, enc._st, enc._tbuf, enc._out, np.empty((5, 4))) == -2


def test_push_kernel_refuses_a_malformed_state_buffer():
    # push hands the compiled kernel one buffer (state, then the output block); one that does not
    # have the layout of its directions (cut short, a slot more, a corrupted count) is refused
    entry = _push_entry_points()[np.dtype(np.int64)]
    enc = make_encoder("ff", 19)
    enc.push(np.arange(3), np.zeros((3, 3)))
    t, xyz = np.arange(5), np.cumsum(np.full((5, 3), 1e-3), axis=0)
    good = enc._buf.copy()
    for bad in (good[:-1], np.r_[good, 0], good[:10], good[:0]):
        assert entry(t, xyz, bad) == _ERR_STATE
    for n_dirs in (0, -1, 91, 2**62):
        bad = good.copy()
        bad[_I_N_DIRS] = n_dirs
        assert entry(t, xyz, bad) == _ERR_STATE
    assert entry(t, xyz, good) >= 0


@pytest.mark.parametrize("encoder", ["ff", "aff"])
def test_strided_inputs_across_blocks_stream_like_batch(encoder):
    # column views (as HIRO's readers give), reversed and Fortran-ordered arrays take the compiled
    # call without a copy; a run of several output blocks in 64-sample pushes equals batch, and
    # what earlier pushes returned is never overwritten by later ones
    rng = np.random.default_rng(3)
    n = 6000
    table = np.empty((n, 7))
    table[:, 1:4] = np.cumsum(rng.normal(0, 2e-4, (n, 3)) + 1e-4, axis=0)
    t = np.arange(n, dtype=np.int64) * 5_000_000
    whole = encode(table[:, 1:4].copy(), encoder, 19, 2e-4, t=t)
    assert whole.symbol.size > 2 * _BLOCK
    rev = np.ascontiguousarray(table[::-1, 1:4])[::-1]
    for xyz in (table[:, 1:4], rev, np.asfortranarray(table[:, 1:4])):
        assert not xyz.flags.c_contiguous
        enc = make_encoder(encoder, 19, 2e-4)
        parts, kept = [], []  # what each push returned, and a copy taken at once
        for i in range(0, n, 64):
            parts.append(enc.push(t[i : i + 64], xyz[i : i + 64]))
            kept.append(Grammar(*(a.copy() for a in parts[-1])))
        for got in (Grammar.concat(parts), Grammar.concat(kept)):
            for f in Grammar._fields:
                assert np.array_equal(getattr(got, f), getattr(whole, f)), f
        assert np.array_equal(encode(xyz, encoder, 19, 2e-4, t=t).symbol, whole.symbol)
    secs = make_encoder(encoder, 19, 2e-4, time_unit=1.0)
    got = Grammar.concat([secs.push(t[i : i + 64] / 1e9, rev[i : i + 64]) for i in range(0, n, 64)])
    assert got.time.dtype == np.float64 and np.array_equal(got.symbol, whole.symbol)


def test_a_broken_bound_is_refused_not_written():
    # simulate a wrong bound (room 0): a 9 m sample needs ~9,000 slots; the push must refuse it
    # cleanly (state intact) after growing a little, never write out of bounds or grow forever
    enc = make_encoder("ff", 19, 1e-3, 10.0, max_speed=None)  # distance only: 9 m is no jump
    enc.push(np.arange(3), np.array([[0, 0, 0], [0.001, 0, 0], [0.002, 0, 0]]))
    before = enc.stats
    enc._room = 0  # the blocks it reserves (4096, then 8192 slots) cannot hold the sample
    with pytest.raises(EncodingError, match="unit steps"):
        enc.push(3, [9.0, 0, 0])
    assert enc.stats == before
    enc._st[_I_POS] = enc._out.shape[1] + 1  # a write position past the block is refused, not used
    assert _encode_kernel(np.arange(1), np.zeros((1, 3)), enc._f, enc._st, enc._tbuf, enc._out, np.empty((0, 9))) == -2


EXTREME_SCRIPT = textwrap.dedent(
    """
    import numpy as np
    from pagstream import Grammar, encode, make_encoder

    rng = np.random.default_rng(0)
    walk = np.cumsum(rng.normal(0, 1e-4, (2000, 3)), axis=0) + [0.4, -0.2, 0.9]
    for enc_name in ("ff", "aff"):
        for huge in (1e300, -1e300, 1e17, -1e17, 1e15, 5e-324):
            bad = walk.copy()
            bad[1000] = [huge, 0.1, 0.3]
            bad[1001] = [huge + 7.3, 2.1, -5.0]
            bad[1500::7, 0] = huge
            enc = make_encoder(enc_name, 19)
            one = [enc.push(i * 5_000_000, bad[i]) for i in range(len(bad))]
            assert max(g.symbol.size for g in one) <= 12  # 5 ms at 2 m/s: at most 10 mm, 12 symbols
            whole = encode(bad, enc_name, 19, t=np.arange(len(bad)) * 5_000_000)
            assert np.array_equal(Grammar.concat(one).symbol, whole.symbol)
        alt = np.zeros((4001, 3))
        alt[1::2] = 1e17
        assert encode(alt, enc_name, 19).symbol.size == 0
        t = np.iinfo(np.int64).max - 2000 + np.arange(2001)
        encode(np.r_[walk, [[1e17, 0, 0]]], enc_name, 19, t=t)
        encode(np.r_[walk, [[1e17, 0, 0]]], enc_name, 19, t=t, time_unit=5e-3)  # moving, not all jumps
        encode(np.r_[walk, [[1e300, 0, 0]]], enc_name, 19, t=np.linspace(1e300, 1e301, 2001))
    print("ok")
    """
)


def test_extreme_stream_in_a_subprocess_does_not_abort():
    # an out-of-bounds write aborts the interpreter (free(): invalid pointer, SIGABRT/SIGSEGV):
    # in a child process that is a failed test instead of a dead test run
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    r = subprocess.run(
        [sys.executable, "-c", EXTREME_SCRIPT], cwd=ROOT, env=env, capture_output=True, text=True, timeout=60
    )
    assert r.returncode == 0, (r.returncode, r.stderr[-2000:])
    assert r.stdout.strip() == "ok"
