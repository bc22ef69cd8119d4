"""One generic check for every class with ``push``/``flush`` (river's ``checks`` style): for any
chunking, the outputs so far after every push equal the batch function on that prefix, and all the
outputs with ``flush``'s equal the batch function on the whole input."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pagstream import Grammar, PoseBatch, RobotPipeline, encode, make_encoder
from pagstream.analyzers.model_files import load_models
from pagstream.classifiers import RollingClassifier
from pagstream.features import PhaseCounts, PhaseHistogram, pad_grammars
from pagstream.pipeline import Fault


@dataclass
class StreamCase:
    """How to drive one streaming class: make one, feed it a chunk, end it, and the batch function
    (``batch(data) -> (outputs before the end, outputs of the end)``); ``norm`` makes outputs comparable."""

    make: Callable[[], Any]
    feed: Callable[[Any, Any], list]
    end: Callable[[Any], list]
    batch: Callable[[Any], tuple[list, list]]
    take: Callable[[Any, int, int], Any]  # data[lo:hi]
    norm: Callable[[list], Any]


def check_stream(case: StreamCase, data, n: int, cuts: list[int]) -> None:
    obj = case.make()
    got: list = []
    bounds = [0, *sorted(set(c for c in cuts if 0 < c < n)), n]
    for lo, hi in zip(bounds[:-1], bounds[1:], strict=True):
        got += case.feed(obj, case.take(data, lo, hi))
        assert case.norm(got) == case.norm(case.batch(case.take(data, 0, hi))[0]), f"prefix {hi}"
    got += case.end(obj)
    before, after = case.batch(data)
    assert case.norm(got) == case.norm(before + after)


# -- data -------------------------------------------------------------------------------------
def messy_walk(seed: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    """A random walk (metres) with rest, jumps, NaNs and repeated or backwards times (int ns)."""
    rng = np.random.default_rng(seed)
    steps = rng.normal(0, 4e-4, (n, 3)) + rng.normal(0, 4e-4, 3)
    steps[rng.random(n) < 0.1] = 0.0
    steps[rng.random(n) < 0.02] += rng.normal(0, 0.05, 3)
    xyz = np.cumsum(steps, axis=0)
    xyz[rng.random(n) < 0.03] = np.nan
    t = np.arange(n, dtype=np.int64) * 5_000_000
    back = rng.random(n) < 0.03
    t[back] -= rng.integers(0, 3, back.sum()) * 5_000_000
    return t, xyz


def _grammar_norm(parts: list[Grammar]) -> tuple:
    g = Grammar.concat(parts)
    return tuple(a.tolist() for a in g)


def encoder_case(name: str) -> StreamCase:
    return StreamCase(
        make=lambda: make_encoder(name, 19, 1e-3),
        feed=lambda enc, d: [enc.push(d[0], d[1])],
        end=lambda enc: [enc.flush()],
        batch=lambda d: ([encode(d[1], name, 19, 1e-3, t=d[0])], []),
        take=lambda d, lo, hi: (d[0][lo:hi], d[1][lo:hi]),
        norm=_grammar_norm,
    )


def phase_counts_case() -> StreamCase:
    def batch(s):
        return [], [PhaseHistogram(8, 19).fit_transform(pad_grammars([s]))[0]] if len(s) else [np.zeros(8 * 19)]

    return StreamCase(
        make=lambda: PhaseCounts(8, 19),
        feed=lambda pc, s: [pc.push(int(x)) for x in s] and [],
        end=lambda pc: [pc.flush()],
        batch=batch,
        take=lambda s, lo, hi: s[lo:hi],
        norm=lambda out: [np.asarray(o).tolist() for o in out],
    )


@pytest.fixture(scope="module")
def models():
    return load_models()


def rolling_case(models) -> StreamCase:
    def batch(d):
        rc = RollingClassifier.from_models(models)
        out = rc.annotate(d[0], d[1])
        return (out[:-1], out[-1:]) if len(d[0]) else ([], [])

    return StreamCase(
        make=lambda: RollingClassifier.from_models(models),
        feed=lambda rc, d: rc.push(d[0], d[1]),
        end=lambda rc: rc.flush(),
        batch=batch,
        take=lambda d, lo, hi: (d[0][lo:hi], d[1][lo:hi]),
        norm=lambda out: list(out),
    )


def _event_norm(events: list) -> tuple:
    """Events as comparable rows: accepted poses one by one, symbols and annotations, fault totals."""
    rows, faults = [], {}
    for sample, r in events:
        if isinstance(r, PoseBatch):
            rows += [("pose", sample + k, t) for k, t in enumerate(r.t_ns.tolist())]
        elif isinstance(r, Fault):
            faults[r.kind] = faults.get(r.kind, 0) + r.count
        elif hasattr(r, "xyz"):
            rows.append(("pose", sample, r.t_ns))
        else:
            rows.append((type(r).__name__, sample, r))
    # a batch's accepted poses come as one event before its symbols: order by sample, poses first
    rows.sort(key=lambda row: (row[1], row[0] != "pose"))
    return tuple(rows), faults


def pipeline_case(models, classify: bool) -> StreamCase:
    def make():
        return RobotPipeline("aff", 19, 1e-3, classifier=RollingClassifier.from_models(models) if classify else None)

    def batch(d):
        p = make()
        return p.push(PoseBatch(d[0], d[1])) if len(d[0]) else [], p.flush()

    return StreamCase(
        make=make,
        feed=lambda p, d: p.push(PoseBatch(d[0], d[1])) if len(d[0]) else [],
        end=lambda p: p.flush(),
        batch=batch,
        take=lambda d, lo, hi: (d[0][lo:hi], d[1][lo:hi]),
        norm=_event_norm,
    )


CHECK = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
cuts = st.lists(st.integers(0, 300), max_size=10)


@pytest.mark.parametrize("name", ["ff", "aff"])
@CHECK
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(2, 300), cuts=cuts)
def test_encoders_pass_the_stream_check(name, seed, n, cuts):
    check_stream(encoder_case(name), messy_walk(seed, n), n, cuts)


@CHECK
@given(symbols=st.lists(st.integers(0, 18), min_size=1, max_size=200), cuts=cuts)
def test_phase_counts_pass_the_stream_check(symbols, cuts):
    s = np.array(symbols)
    check_stream(phase_counts_case(), s, len(s), cuts)


@CHECK
@given(symbols=st.lists(st.integers(1, 18), min_size=1, max_size=150), gaps=st.integers(1, 10**9), cuts=cuts)
def test_rolling_classifier_passes_the_stream_check(models, symbols, gaps, cuts):
    s = np.array(symbols, dtype=np.int64)
    t = np.cumsum(np.full(s.size, gaps, dtype=np.int64))
    check_stream(rolling_case(models), (s, t), s.size, cuts)


@pytest.mark.parametrize("classify", [False, True])
@CHECK
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(2, 300), cuts=cuts)
def test_the_robot_pipeline_passes_the_stream_check(models, classify, seed, n, cuts):
    t, xyz = messy_walk(seed, n)
    if seed % 3 == 0:
        t[n // 2] += 10**17  # one far-future stamp: held, then refused
    check_stream(pipeline_case(models, classify), (t, xyz), n, cuts)


def test_the_check_fails_on_a_class_that_depends_on_chunking():
    class Chunky:
        def push(self, s):
            return [len(s)]

        def flush(self):
            return []

    case = StreamCase(Chunky, lambda o, d: o.push(d), lambda o: o.flush(), lambda d: ([len(d)], []),
                      lambda d, lo, hi: d[lo:hi], list)  # fmt: skip
    with pytest.raises(AssertionError):
        check_stream(case, list(range(10)), 10, [4])
