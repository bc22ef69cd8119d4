import numpy as np
import pytest

from pagstream import AffEncoder, EncodingError, FfEncoder, Grammar, dcc_base, encode, frenet_frames

ENCODERS = ["ff", "aff"]
T5 = 5_000_000  # HIRO's sample period, int ns (the encoder's default time unit)


def ns(n: int) -> np.ndarray:
    """Times of n samples at 200 Hz, int ns: what a stream gives the encoder (not sample indices)."""
    return np.arange(n, dtype=np.int64) * T5


def square(side=1.0, n=400):
    c = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 0]], float) * side
    pts = [a + np.linspace(0, 1, n, endpoint=False)[:, None] * (b - a) for a, b in zip(c[:-1], c[1:], strict=True)]
    return np.concatenate(pts + [c[-1:]])


def helix(handed=1, turns=3, a=0.05, c=0.05, n=6001):
    th = np.linspace(0, 2 * np.pi * turns, n)
    return np.c_[a * np.cos(th), handed * a * np.sin(th), c * th]


def circle(r=0.05, turns=2, n=4001):
    th = np.linspace(0, 2 * np.pi * turns, n)
    return np.c_[r * np.cos(th), r * np.sin(th), 0 * th]


@pytest.mark.parametrize("encoder", ENCODERS)
@pytest.mark.parametrize("direction", [(1, 0, 0), (0, 0, -1), (1, 2, -3)])
def test_straight_line_is_all_t(encoder, direction):
    d = np.asarray(direction, float) / np.linalg.norm(direction)
    line = np.linspace(0, 0.05, 2001)[:, None] * d
    g = encode(line, encoder, 19, step=0.001)
    assert g.symbol.size == 49  # 50 unit steps, the first has no previous frame
    assert set(g.symbol.tolist()) == {1}


@pytest.mark.parametrize("encoder", ENCODERS)
def test_planar_square_turns_once_per_corner(encoder):
    g = encode(square(), encoder, 19, step=0.25)
    # 16 quarter-side steps -> 15 symbols. Eq. 1: b = t_{k-1} x t_k is the turn axis (+z) and
    # n = b x t points into the turn, so every left turn is n (2), the first one included (the
    # first frame takes the first defined binormal, no world axis).
    assert g.symbol.tolist() == [1, 1, 1, 2, 1, 1, 1, 2, 1, 1, 1, 2, 1, 1]


def test_ff_circle_with_large_steps_is_one_in_plane_symbol():
    b = dcc_base(3)
    g = encode(circle(), "ff", 91, step=0.03)
    s = set(g.symbol[1:].tolist())
    assert len(s) == 1
    (sym,) = s
    assert b[sym][2] == 0 and b[sym][1] > 0 and b[sym][0] > 0  # planar: no b part, into the turn (n), forward


def test_ff_helix_shows_torsion_and_handedness():
    b = dcc_base(3)
    right = encode(helix(+1), "ff", 91, step=0.05).symbol[2:]
    left = encode(helix(-1), "ff", 91, step=0.05).symbol[2:]
    (r,), (l_,) = set(right.tolist()), set(left.tolist())
    assert b[r][2] > 0 > b[l_][2], "torsion leaves the osculating plane (along b), the mirror image the other way"
    assert b[r][0] == b[l_][0] and b[r][1] == b[l_][1] > 0


@pytest.mark.parametrize("step", [0.002, 0.005])
def test_aff_sees_a_slow_turn_that_ff_misses(step):
    # per-step turn below pi/8: FF (previous frame) sees only "straight on"; AFF accumulates the
    # turn and emits one turn symbol each time it passes alpha.
    c = circle()
    ff = encode(c, "ff", 19, step=step).symbol
    aff = encode(c, "aff", 19, step=step).symbol
    assert set(ff.tolist()) == {1}
    turns = aff[aff != 1]
    assert len(set(turns.tolist())) == 1 and dcc_base(2)[turns[0]][2] == 0  # in the plane: t+n
    per_step = step / 0.05  # radians
    total = 4 * np.pi
    assert total / (np.pi / 8 + per_step) - 1 <= turns.size <= total / (np.pi / 8) + 1


def test_frames_are_orthonormal_and_right_handed():
    rng = np.random.default_rng(3)
    curve = np.cumsum(rng.normal(0, 1e-4, (5000, 3)), axis=0)
    for c in (curve, helix(), square()):
        t, n, b = frenet_frames(c, step=0.001)
        m = np.stack([t, n, b], axis=1)
        assert m.shape[0] > 10
        assert np.allclose(m @ m.transpose(0, 2, 1), np.eye(3), atol=1e-12)
        assert np.allclose(np.linalg.det(m), 1.0)


@pytest.mark.parametrize("encoder", ENCODERS)
def test_rest_emits_nothing(encoder):
    c = helix(n=3001)
    resting = np.concatenate([c[:1500], np.repeat(c[1500:1501], 1000, axis=0), c[1501:]])
    g, h = encode(c, encoder), encode(resting, encoder)
    assert np.array_equal(g.symbol, h.symbol)
    late = g.sample > 1500
    assert np.array_equal(h.sample[late], g.sample[late] + 999)  # the 999 extra rest samples add no symbol
    assert np.array_equal(h.sample[~late], g.sample[~late])


@pytest.mark.parametrize("encoder", ENCODERS)
def test_nonfinite_samples_are_dropped_and_counted(encoder):
    c = helix(n=3001)
    bad = c.copy()
    bad[[10, 500, 501, 2000]] = [np.nan, 0, 0]
    bad[700] = [np.inf, 1, 1]
    enc = FfEncoder() if encoder == "ff" else AffEncoder()
    g = Grammar.concat([enc.push(ns(len(bad)), bad), enc.flush()])
    assert enc.run_stats["nonfinite"] == 5
    clean = np.delete(c, [10, 500, 501, 2000, 700], axis=0)
    assert np.array_equal(g.symbol, encode(clean, encoder).symbol)
    assert np.isfinite(g.symbol).all()


@pytest.mark.parametrize("encoder", ENCODERS)
def test_duplicate_and_backwards_times_are_dropped(encoder):
    c = helix(n=3001)
    t = np.arange(len(c), dtype=np.int64) * 5_000_000
    tt, cc = t.copy(), c.copy()
    tt[100] = tt[99]  # duplicate
    tt[200] = tt[150]  # backwards
    cc[[100, 200]] = [5.0, 5.0, 5.0]  # would be a huge excursion if used
    enc = FfEncoder() if encoder == "ff" else AffEncoder()
    g = Grammar.concat([enc.push(tt, cc), enc.flush()])
    assert enc.run_stats["backwards"] == 2 and enc.run_stats["jumps"] == 0
    ref = encode(np.delete(c, [100, 200], axis=0), encoder)
    assert np.array_equal(g.symbol, ref.symbol)


@pytest.mark.parametrize("encoder", ENCODERS)
def test_one_sample_jump_is_bridged_not_encoded(encoder):
    c = helix(n=3001)
    jumped = c.copy()
    jumped[1200:] += [0.002, -0.01, 0.055]  # ~56 mm logger frame change, as in the real trials
    enc = FfEncoder() if encoder == "ff" else AffEncoder()
    g = Grammar.concat([enc.push(ns(len(c)), jumped), enc.flush()])
    assert enc.run_stats["jumps"] == 1  # 56 mm in 5 ms is 11 m/s, beyond max_speed
    assert np.array_equal(g.symbol, encode(c, encoder).symbol)
    # without times only max_jump applies, 10 mm per sample by default: bridged as well
    assert np.array_equal(encode(jumped, encoder).symbol, encode(c, encoder).symbol)
    # a lower threshold makes ordinary motion count as jumps: the parameter is honoured
    assert encode(c, encoder, max_jump=1e-5).symbol.size == 0


def test_bad_parameters_are_refused():
    with pytest.raises(EncodingError):
        encode(np.zeros((3, 3)), "xff")
    with pytest.raises(EncodingError):
        encode(np.zeros((3, 3)), base=20)
    with pytest.raises(EncodingError):
        encode(np.zeros((3, 2)))
    with pytest.raises(EncodingError):
        FfEncoder(step=0)
    with pytest.raises(EncodingError):
        FfEncoder().push(np.arange(2), np.zeros((3, 3)))
    with pytest.raises(EncodingError, match="is too small: a sample may move up to"):
        FfEncoder(step=1e-9)  # up to 10^7 symbols from one 10 mm sample
    with pytest.raises(EncodingError):
        AffEncoder().push(0, [1.0, 2.0])
    with pytest.raises(EncodingError):
        AffEncoder().push(np.array(["a", "b"]), np.zeros((2, 3)))


def test_symbols_are_timestamped_by_the_sample_that_completed_them():
    c = helix(n=3001)
    t = 1_700_000_000_000_000_000 + np.arange(len(c), dtype=np.int64) * 5_000_000
    g = encode(c, "aff", t=t)
    assert g.time.dtype == np.int64 and np.array_equal(g.time, t[g.sample])
    s = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(c, axis=0), axis=1))])
    # the completing sample is the first whose arc length reaches the step's end
    ends = (np.arange(g.symbol.size) + 2) * 0.001
    assert np.all(s[g.sample] >= ends - 1e-12) and np.all(s[g.sample - 1] < ends)


def test_frames_before_the_first_turn_take_its_binormal_and_a_line_has_none():
    ell = np.r_[np.linspace([0, 0, 0], [0.01, 0, 0], 101), np.linspace([0.01, 0, 0], [0.01, 0.01, 0], 101)[1:]]
    t, n, b = frenet_frames(ell, step=0.001)
    assert np.allclose(b, [0, 0, 1])  # a left turn about +z, the frames of the first leg included
    assert np.allclose(n[:9], [0, 1, 0]) and np.allclose(n[-5:], [-1, 0, 0])  # n points into the turn
    t, n, b = frenet_frames(np.linspace([0, 0, 0], [0.01, 0.02, 0], 101), step=0.001)
    assert t.shape == (22, 3) and np.isnan(n).all() and np.isnan(b).all()  # no turn, no frame
