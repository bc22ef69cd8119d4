"""Streaming equals batch: for every chunking, and after every push (the prefix property)."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pagstream import Grammar, encode, make_encoder
from pagstream.recorders.sources import read_run

from .conftest import REAL_SUCCESS

CONFIGS = [(e, b) for e in ("ff", "aff") for b in (7, 19, 91)]


def assert_same(a: Grammar, b: Grammar) -> None:
    for f in Grammar._fields:
        assert np.array_equal(getattr(a, f), getattr(b, f)), f


@st.composite
def messy_streams(draw):
    """Random walks with rest, jumps, NaNs and out-of-order times, and a random chunking."""
    n = draw(st.integers(2, 400))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    scale = draw(st.sampled_from([1e-5, 1e-4, 5e-4, 2e-3]))
    steps = rng.normal(0, scale, (n, 3)) + rng.normal(0, scale, 3)  # drift + noise
    steps[rng.random(n) < 0.1] = 0.0  # rest
    steps[rng.random(n) < 0.02] += rng.normal(0, 0.05, 3)  # jumps
    xyz = np.cumsum(steps, axis=0)
    xyz[rng.random(n) < 0.03] = np.nan
    t = np.arange(n, dtype=np.int64) * 5_000_000
    back = rng.random(n) < 0.03
    t[back] -= rng.integers(0, 20, back.sum()) * 5_000_000
    cuts = sorted(set(draw(st.lists(st.integers(0, n), max_size=12))))
    return t, xyz, [0, *cuts, n]


@pytest.mark.parametrize("encoder,base", CONFIGS)
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=messy_streams(), step=st.sampled_from([2e-4, 1e-3, 3e-3]))
def test_any_chunking_equals_batch_and_every_prefix(encoder, base, data, step):
    t, xyz, bounds = data
    whole = encode(xyz, encoder, base, step, t=t)
    enc = make_encoder(encoder, base, step)
    parts = []
    for lo, hi in zip(bounds[:-1], bounds[1:], strict=True):
        parts.append(enc.push(t[lo:hi], xyz[lo:hi]))
        # prefix property: what has come out so far is the batch grammar of the prefix
        assert_same(Grammar.concat(parts), encode(xyz[:hi], encoder, base, step, t=t[:hi]))
    stats = dict(enc.stats)
    parts.append(enc.flush())
    assert_same(Grammar.concat(parts), whole)
    assert enc.run_stats == stats and stats["samples"] == len(t)


@pytest.mark.parametrize("encoder,base", CONFIGS)
@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=messy_streams(), step=st.sampled_from([2e-4, 1e-3]), float_time=st.booleans())
def test_one_sample_at_a_time_equals_batch(encoder, base, data, step, float_time):
    t, xyz, _ = data
    if float_time:
        t = t / 1e9
    enc = make_encoder(encoder, base, step)
    parts = [enc.push(t[i] if float_time else int(t[i]), xyz[i]) for i in range(len(t))]
    stats = dict(enc.stats)
    assert_same(Grammar.concat(parts + [enc.flush()]), encode(xyz, encoder, base, step, t=t))
    batch = make_encoder(encoder, base, step)
    batch.push(t, xyz)
    assert stats == batch.stats


@pytest.mark.parametrize("encoder", ["ff", "aff"])
def test_real_trial_one_sample_at_a_time_and_in_random_chunks(encoder):
    run = read_run(REAL_SUCCESS)
    whole = encode(run.xyz, encoder, 19, t=run.t)
    assert whole.symbol.size > 100
    enc = make_encoder(encoder, 19)
    one = Grammar.concat([enc.push(run.t[i], run.xyz[i]) for i in range(len(run.t))] + [enc.flush()])
    assert_same(one, whole)
    assert enc.run_stats["jumps"] == 1  # the logger's frame change at the start of the rotation
    rng = np.random.default_rng(7)
    bounds = np.unique(np.r_[0, rng.integers(0, len(run.t), 60), len(run.t)])
    enc = make_encoder(encoder, 19)
    parts = [enc.push(run.t[lo:hi], run.xyz[lo:hi]) for lo, hi in zip(bounds[:-1], bounds[1:], strict=True)]
    assert_same(Grammar.concat(parts + [enc.flush()]), whole)


def test_flush_resets_for_the_next_run():
    run = read_run(REAL_SUCCESS)
    enc = make_encoder("aff", 19)
    first = Grammar.concat([enc.push(run.t, run.xyz), enc.flush()])
    second = Grammar.concat([enc.push(run.t, run.xyz), enc.flush()])
    assert_same(first, second)
