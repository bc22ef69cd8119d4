"""Classifiers of grammars: offline models per segment and per run, and the rolling (online) classifier.

* Behavior of a segment: edit-distance nearest neighbours on the segment's grammar, with the
  segment's duration, path length and the path before it as extras.
* Outcome of a run: a length-invariant profile (symbol frequencies in equal parts of the path)
  and a linear SVM.
* Rolling classifier: after every symbol, the current behavior *without* the transition stream
  (a window classifier filtered by a hidden Markov model whose transitions are learned from the
  training runs) and an outcome score from the grammar so far; its final call is the whole-run
  model's. Window features, emissions and the forward step run in one compiled sequential kernel
  (numba, like the encoders), so a push costs a few microseconds and any chunking gives the same bits.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numba
import numpy as np
from sklearn.base import BaseEstimator, ClassifierMixin
from sklearn.ensemble import RandomForestClassifier
from sklearn.linear_model import LogisticRegression
from sklearn.pipeline import Pipeline, make_pipeline
from sklearn.preprocessing import StandardScaler
from sklearn.svm import SVC
from sklearn.utils.validation import check_is_fitted, validate_data
from threadpoolctl import threadpool_limits

from .dataset import EXTRAS
from .errors import EncodingError, InputError, ModelError
from .features import EditDistanceClassifier, PhaseCounts, PhaseHistogram, pad_grammars
from .kind import TreeEnsemble
from .records import Annotation
from .task import FEW_RUNS

__all__ = [
    "make_behavior_model",
    "make_segment_model",
    "SegmentForest",
    "make_outcome_model",
    "window_features",
    "WindowFeatures",
    "BehaviorTracker",
    "PauseRule",
    "OutcomeScorer",
    "RollingClassifier",
    "sigmoid",
]


def make_behavior_model(extra_weight: float = 0.3) -> EditDistanceClassifier:
    """Behavior of a segment grammar whose rows start with the ``EXTRAS`` columns."""
    return EditDistanceClassifier(n_neighbors=1, normalize=True, n_extra=len(EXTRAS), extra_weight=extra_weight)


def make_segment_model(base: int = 19, n_phases: int = 1) -> Pipeline:
    """Behavior of a segment grammar whose rows start with the ``EXTRAS`` columns: its symbol
    frequencies in ``n_phases`` equal parts of the path beside the extras (seconds, metres), and a
    random forest. Unlike the edit distance it weighs each extra and symbol by how well it tells
    the task's behaviors apart, which the user's task decides (a pause, a length, a turn)."""
    return make_pipeline(PhaseHistogram(n_phases=n_phases, n_symbols=base, n_extra=len(EXTRAS)), SegmentForest())


class SegmentForest(ClassifierMixin, BaseEstimator):
    """A random forest (``n_estimators`` trees, fixed seed: the same rows give the same model) kept
    as a ``TreeEnsemble`` once fitted: flat arrays a model file loads in milliseconds and the
    compiled, bounds-checked kernel scores; the same predictions as scikit-learn's forest."""

    def __init__(self, n_estimators: int = 200, random_state: int = 0):
        self.n_estimators = n_estimators
        self.random_state = random_state

    def fit(self, X, y):
        X, y = validate_data(self, X, y)
        forest = RandomForestClassifier(self.n_estimators, random_state=self.random_state, n_jobs=1).fit(X, y)
        self.classes_, self.forest_ = forest.classes_, TreeEnsemble.from_forest(forest)
        return self

    def predict_proba(self, X) -> np.ndarray:
        check_is_fitted(self)
        return self.forest_.predict_proba(validate_data(self, X, reset=False))

    def predict(self, X) -> np.ndarray:
        return self.classes_[np.argmax(self.predict_proba(X), axis=1)]


def make_outcome_model(base: int = 19, n_phases: int = 8, C: float = 0.1) -> Pipeline:
    """Outcome of a whole-run grammar (rows without extras): phase profile, scaling, linear SVM."""
    return make_pipeline(
        PhaseHistogram(n_phases=n_phases, n_symbols=base),
        StandardScaler(),
        SVC(kernel="linear", C=C, class_weight="balanced"),
    )


def _linear_parts(pipe: Pipeline, start: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(mean, scale, coef, intercept) of a fitted [..., StandardScaler, LogisticRegression] pipeline,
    so one row is scored with plain numpy (sklearn's per-call validation costs ~100 us)."""
    sc, lr = pipe[start], pipe[start + 1]
    scale = np.where(sc.scale_ > 0, sc.scale_, 1.0)
    return sc.mean_, scale, lr.coef_, lr.intercept_


class _LinearCache:
    """Mixin: the linear parts computed once per object, never saved with it."""

    def _linear(self, pipe: Pipeline, start: int = 0):
        cached = self.__dict__.get("_linear_cache")
        if cached is None:
            cached = self.__dict__["_linear_cache"] = _linear_parts(pipe, start)
        return cached

    def __getstate__(self):
        state = dict(self.__dict__)
        state.pop("_linear_cache", None)
        state.pop("_folded_cache", None)
        state.pop("_successors_cache", None)
        state.pop("_pause_cache", None)
        return state


# WindowFeatures state: an int64 array [base, ring size R, the 4 window sizes, symbols so far, first
# symbol's time (ns), the ring of the last R symbols, the ring of their times] and a float64 array
# [counts of the 3 windows and of the whole run (4 x base), the latest row (width), then the
# geometry: 1 / unit step (1/m), the last symbol's raw position (3, m), the bridged position
# relative to the first symbol's (3, m), the jump speed (m/s, 0: none), the ring of the last R
# bridged positions (3 R)].
_I_BASE, _I_RING, _I_SIZES, _I_N, _I_T0, _I_HEAD = 0, 1, 2, 6, 7, 8
_N_GEO = 11  # geometry columns: position from the run's first symbol, two directions of motion, their |z|
_G_STATE = 8  # geometry state before its ring: 1 / step, raw position, bridged position, jump speed
_JUMP_STEPS = 4.0  # unit steps: consecutive symbols farther apart (+ the jump speed's reach) are a jump
_MIN_SECONDS = 1e-3  # s: floor under seconds per symbol, so symbols completed in one sample stay finite
_NEVER = 2**63 - 1  # ns: a time no pose reaches
_MAX_LEAVE = 0.99  # the boundary gain never makes leaving a state surer than this


def _width(base: int) -> int:
    """``WindowFeatures`` columns for an alphabet of ``base`` symbols."""
    return 4 * base + 6 + _N_GEO


@numba.njit(cache=True, nogil=True)
def _feature_step(symbol, t, xyz, ist, fst, row):
    """One more symbol (completed at position ``xyz``, 3 floats, m) into the window state
    ``ist``/``fst``; its ``WindowFeatures`` row into ``row``.

    Sequential arithmetic on exact integer counts, so any chunking gives the same bits. The caller
    checks the shapes (``_window_ok``)."""
    b, R = ist[_I_BASE], ist[_I_RING]
    rs, rt = _I_HEAD, _I_HEAD + R  # the rings of symbols and times
    n0 = ist[_I_N]
    if n0 == 0:
        ist[_I_T0] = t
    ist[rs + n0 % R], ist[rt + n0 % R] = symbol, t
    n = n0 + 1
    ist[_I_N] = n
    for i in range(3):
        m = ist[_I_SIZES + 1 + i]
        fst[i * b + symbol] += 1.0
        if n > m:
            fst[i * b + ist[rs + (n - 1 - m) % R]] -= 1.0
        d = float(min(n, m))
        for j in range(b):
            row[i * b + j] = fst[i * b + j] / d
    fst[3 * b + symbol] += 1.0
    for j in range(b):
        row[3 * b + j] = fst[3 * b + j] / n
    row[4 * b] = math.log1p(n - 1)
    row[4 * b + 1] = math.log1p(max((t - ist[_I_T0]) / 1e9, 0.0))
    for i in range(4):
        k = min(n - 1, ist[_I_SIZES + i])
        sec = 0.0 if k == 0 else (t - ist[rt + (n - 1 - k) % R]) / 1e9 / k
        row[4 * b + 2 + i] = math.log(_MIN_SECONDS + sec)
    _geometry_step(xyz, n, ist, fst[4 * b + row.shape[0] :], row[4 * b + 6 :])


@numba.njit(cache=True, nogil=True)
def _geometry_step(xyz, n, ist, g, out) -> None:
    """The geometry columns of symbol ``n`` (1-based) into ``out`` (``_N_GEO``): its bridged position
    from the first symbol's in unit steps, squashed (sign * log1p), then the direction (unit vector,
    world frame) of the motion over the last ``window // 3`` and the last ``window`` symbols (0 with
    no motion), then the vertical share of each (|z| of that unit vector: 1 straight up or down, 0
    level, whatever the heading). Consecutive symbols farther apart than ``_JUMP_STEPS`` unit steps
    plus the jump speed (``g[7]``, m/s; 0: none) times the seconds between them are a logger jump:
    the displacement is left out, as the encoder bridges it. No real motion is left out at any rate and step: with
    no jump between them (the encoder's rule: no sample faster than the jump speed), consecutive
    symbols are at most 1 unit step (the samples that complete none) plus that speed times their
    time apart from each other. ``g``: the geometry state."""
    R, inv = ist[_I_RING], g[0]
    ring = _G_STATE + 3 * ((n - 1) % R)
    dist = 0.0
    for j in range(3):
        dist += (xyz[j] - g[1 + j]) ** 2
    rt = _I_HEAD + R  # the ring of times (ns): symbol n's at (n - 1) % R, the one before at (n - 2) % R
    dt = max(ist[rt + (n - 1) % R] - ist[rt + (n - 2) % R], 0) / 1e9 if n > 1 else 0.0
    moved = n > 1 and math.sqrt(dist) * inv <= _JUMP_STEPS + g[7] * dt * inv
    for j in range(3):
        g[4 + j] = g[4 + j] + (xyz[j] - g[1 + j]) if moved else g[4 + j] if n > 1 else 0.0
        g[1 + j] = xyz[j]
        g[ring + j] = g[4 + j]
        q = g[4 + j] * inv
        out[j] = math.copysign(math.log1p(abs(q)), q)
    for i in range(2):
        k = min(n - 1, ist[_I_SIZES + 1 + i])
        back = _G_STATE + 3 * ((n - 1 - k) % R)
        norm = 0.0
        for j in range(3):
            norm += (g[4 + j] - g[back + j]) ** 2
        norm = math.sqrt(norm)
        for j in range(3):
            out[3 + 3 * i + j] = (g[4 + j] - g[back + j]) / norm if norm * inv > 1e-9 else 0.0
        out[9 + i] = abs(out[5 + 3 * i])


@numba.njit(cache=True, nogil=True)
def _window_ok(symbols, t, xyz, ist, fst, width) -> bool:
    """Shapes and values the window kernels rely on (numba does not check indices)."""
    if ist.shape[0] < _I_HEAD or t.shape[0] != symbols.shape[0] or xyz.shape[0] != symbols.shape[0]:
        return False
    b, R = ist[_I_BASE], ist[_I_RING]
    if b < 1 or R < 1 or ist.shape[0] != _I_HEAD + 2 * R or width != 4 * b + 6 + _N_GEO or xyz.shape[1] != 3:
        return False
    if fst.shape[0] != 4 * b + width + _G_STATE + 3 * R:
        return False
    for i in range(4):
        if ist[_I_SIZES + i] < 1 or ist[_I_SIZES + i] >= R:
            return False
    for k in range(symbols.shape[0]):
        if symbols[k] < 0 or symbols[k] >= b:
            return False
    return True


@numba.njit(cache=True, nogil=True)
def _window_kernel(symbols, t, xyz, ist, fst, out) -> int:
    """``WindowFeatures`` rows of ``symbols`` into ``out`` (n, width); 0, or -1 on bad shapes."""
    if out.shape[0] != symbols.shape[0] or not _window_ok(symbols, t, xyz, ist, fst, out.shape[1]):
        return -1
    for k in range(symbols.shape[0]):
        _feature_step(symbols[k], t[k], xyz[k], ist, fst, out[k])
    return 0


@numba.njit(cache=True, nogil=True)
def _boundary_gain(row, model, at) -> float:
    """How many times likelier than on average it is that a new behavior starts at this row: the
    boundary classifier's probability over its base rate (-1 when the model has none)."""
    if model[at] <= 0.0:
        return -1.0
    acc = model[at + 2]
    for j in range(row.shape[0]):
        acc += model[at + 3 + j] * row[j]
    q = 1.0 / (1.0 + math.exp(-acc)) if acc >= 0 else math.exp(acc) / (1.0 + math.exp(acc))
    return q / model[at + 1]


@numba.njit(cache=True, nogil=True)
def _forward_step(row, model, alpha, z, first) -> None:
    """Emissions p(state | row) / p(state) of the linear window classifier (softmax over states),
    then one forward step of the HMM from ``alpha`` (from the start probabilities when ``first``),
    into ``alpha``. ``model``: per state its prior, bias and a weight per column, then the start
    probabilities, the transition matrix (rows: from), then the boundary part (on, base rate, bias,
    a weight per column), then the power the emissions are raised to. With a boundary part the
    chance of leaving each state is its learned one times the boundary gain (at most 0.99): an
    input-driven HMM, so a pause or a turn that usually starts a behavior moves the filter at
    once, and the middle of a long behavior holds it."""
    k_states, w = alpha.shape[0], row.shape[0]
    start, trans, bnd = k_states * (w + 2), k_states * (w + 3), k_states * (w + 3) + k_states * k_states
    top = -np.inf
    for s in range(k_states):
        acc = model[s * (w + 2) + 1]
        for j in range(w):
            acc += model[s * (w + 2) + 2 + j] * row[j]
        z[s] = acc
        top = max(top, acc)
    total = 0.0
    for s in range(k_states):
        z[s] = math.exp(z[s] - top)
        total += z[s]
    gain = -1.0 if first else _boundary_gain(row, model, bnd)
    power = model[bnd + w + 3]
    for s in range(k_states):
        e = max(z[s] / total, 1e-9) / model[s * (w + 2)]  # the emission of state s
        z[s] = e if power == 1.0 else math.sqrt(e) if power == 0.5 else e**power
    if first:
        for s in range(k_states):
            z[s] *= model[start + s]
    else:
        _transition(alpha, model, trans, gain, z)
    norm = 0.0
    for s in range(k_states):
        norm += z[s]
    for s in range(k_states):
        alpha[s] = z[s] / norm


@numba.njit(cache=True, nogil=True)
def _transition(alpha, model, trans, gain, z) -> None:
    """``z[s] *= sum_r alpha[r] A[r, s]``: ``A`` the learned transitions, or with ``gain > 0`` each
    row's chance of leaving scaled by ``gain >= 0`` (at most ``_MAX_LEAVE``)."""
    k = alpha.shape[0]
    if gain < 0.0:  # no boundary model: the plain HMM
        for s in range(k):
            prev = 0.0
            for r in range(k):
                prev += alpha[r] * model[trans + r * k + s]
            z[s] *= prev
        return
    for s in range(k):
        prev = 0.0
        for r in range(k):
            leave = 1.0 - model[trans + r * k + r]
            scale = min(gain, _MAX_LEAVE / leave) if leave > 0.0 else 0.0
            a = 1.0 - leave * scale if r == s else model[trans + r * k + s] * scale
            prev += alpha[r] * a
        z[s] *= prev


@numba.njit(cache=True, nogil=True)
def _hmm_ok(width, model, alpha, out, n) -> bool:
    k = alpha.shape[0]
    size = k * (width + 3) + k * k + width + 4
    return k >= 1 and model.shape[0] == size and out.shape[0] == n and out.shape[1] == k


@numba.njit(cache=True, nogil=True)
def _filter_kernel(rows, model, alpha, first, out) -> int:
    """Forward filtering of feature rows: the posterior after row k into ``out[k]`` (the first row
    from the start probabilities when ``first``); ``alpha`` ends as the last. 0, or -1 on bad shapes."""
    if not _hmm_ok(rows.shape[1], model, alpha, out, rows.shape[0]):
        return -1
    z = np.empty(alpha.shape[0])
    for k in range(rows.shape[0]):
        _forward_step(rows[k], model, alpha, z, first and k == 0)
        out[k, :] = alpha
    return 0


@numba.njit(cache=True, nogil=True)
def _track_kernel(symbols, t, xyz, ist, fst, model, alpha, out) -> int:
    """Per symbol: its window features, emissions and one forward step; the posterior after
    symbol k into ``out[k]``, ``alpha`` holds the latest. 0, or -1 on bad shapes."""
    b = ist[_I_BASE] if ist.shape[0] > _I_BASE else 0
    w = 4 * b + 6 + _N_GEO
    if not _window_ok(symbols, t, xyz, ist, fst, w) or not _hmm_ok(w, model, alpha, out, symbols.shape[0]):
        return -1
    z = np.empty(alpha.shape[0])
    row = fst[4 * b : 4 * b + w]
    for k in range(symbols.shape[0]):
        _feature_step(symbols[k], t[k], xyz[k], ist, fst, row)
        _forward_step(row, model, alpha, z, ist[_I_N] == 1)
        out[k, :] = alpha
    return 0


class WindowFeatures:
    """Per-symbol features for online behavior, as symbols arrive (``width = 4 * base + 17`` columns):
    the symbol frequencies of the last ``window // 3`` (at least 2), ``window`` and ``4 * window``
    symbols and of the whole run so far; log(1 + symbols so far) (path, in unit steps) and
    log(1 + seconds since the first symbol); then the pace, log(1 ms + seconds per symbol) over the
    last 1, ``window // 3``, ``window`` and ``4 * window`` symbols (how fast the robot moves, in
    unit steps, and whether it paused: pauses often separate behaviors); then the geometry (world
    frame, from the position of the sample that completed each symbol): the position relative to
    the first symbol's in unit steps of ``step`` metres, squashed (sign * log1p), logger jumps
    bridged (by the encoder's jump speed ``max_speed``, m/s: see ``_geometry_step``; None: any move
    of more than 4 unit steps between symbols, the rule of models saved before it), and the direction
    of the motion over the last ``window // 3`` and ``window`` symbols (unit vectors; up and down tell
    a descent from a lift, which the grammar cannot), and the vertical share of each (the absolute
    of its z: level or vertical motion, the same for any heading; the last 2 columns, so a model
    fitted before them, whose columns end before, predicts as it did). Without positions
    (``xyz=None``) the geometry columns are 0.

    ``push(symbol, t_ns, xyz)`` gives one row, ``chunk(symbols, t_ns, xyz)`` a row per symbol; both
    run one compiled sequential kernel, so any chunking gives the same bits, and training
    (``window_features``) sees exactly what the live classifier sees.
    """

    def __init__(self, base: int, window: int, step: float = 1.0, max_speed: float | None = None):
        self.base, self.window, self.step = int(base), int(window), float(step)
        speed = 0.0 if max_speed is None else float(max_speed)
        if self.base < 1 or self.window < 1 or not (self.step > 0 and math.isfinite(self.step)):
            raise InputError(
                f"window features need base >= 1, window >= 1 and a positive step, not {base}, {window} and {step}"
            )
        if not (0 <= speed < math.inf) or (max_speed is not None and speed == 0):
            raise InputError(f"window features need a positive finite jump speed (m/s) or None, not {max_speed!r}")
        ring = 4 * self.window + 1
        sizes = [1, max(2, self.window // 3), self.window, 4 * self.window]
        self._ist = np.zeros(_I_HEAD + 2 * ring, dtype=np.int64)
        self._ist[:_I_N] = [self.base, ring, *sizes]
        self._fst = np.zeros(4 * self.base + self.width + _G_STATE + 3 * ring)
        self._fst[4 * self.base + self.width] = 1.0 / self.step
        self._fst[4 * self.base + self.width + 7] = speed

    @property
    def width(self) -> int:
        return _width(self.base)

    @property
    def n(self) -> int:
        """Symbols so far."""
        return int(self._ist[_I_N])

    def push(self, symbol: int, t_ns: int, xyz=None) -> np.ndarray:
        """The row (shape (1, width)) after one more symbol (completed at ``xyz``, m)."""
        pos = None if xyz is None else np.asarray(xyz, dtype=float).reshape(1, 3)
        return self.chunk(np.array([symbol], dtype=np.int64), np.array([t_ns], dtype=np.int64), pos)

    def chunk(self, symbols: np.ndarray, t_ns: np.ndarray, xyz: np.ndarray | None = None) -> np.ndarray:
        """A row per symbol (shape (n, width)), as ``push`` would give them one by one; ``xyz``
        (n, 3): the positions (m) of the samples that completed them."""
        s = np.ascontiguousarray(symbols, dtype=np.int64).reshape(-1)
        t = np.ascontiguousarray(t_ns, dtype=np.int64).reshape(-1)
        pos = positions(xyz, s.size)
        out = np.zeros((s.size, self.width))
        if _window_kernel(s, t, pos, self._ist, self._fst, out) != 0:
            raise EncodingError(
                f"window features take as many times as symbols, symbols in 0..{self.base - 1}; got {s.size} "
                f"symbols and {t.size} times"
            )
        return out


def positions(xyz, n: int) -> np.ndarray:
    """``xyz`` as a C-contiguous float (n, 3) array for the kernels (zeros for None); ``EncodingError``
    unless it holds n positions."""
    if xyz is None:
        return np.zeros((n, 3))
    pos = np.ascontiguousarray(xyz, dtype=np.float64)
    if pos.size != 3 * n:
        raise EncodingError(f"expected the positions (x, y, z) of {n} symbols, got an array of shape {pos.shape}")
    if not np.isfinite(pos).all():  # one NaN would poison the window state for the rest of the run
        raise EncodingError("symbol positions must be finite numbers of metres")
    return pos.reshape(n, 3)


def window_features(
    symbols: np.ndarray,
    t_ns: np.ndarray,
    base: int,
    window: int,
    xyz: np.ndarray | None = None,
    step: float = 1.0,
    max_speed: float | None = None,
) -> np.ndarray:
    """``WindowFeatures`` rows of a whole grammar (symbol times in int ns, positions in m, unit step
    ``step`` m, jump speed ``max_speed`` m/s). Row k uses symbols 0..k only."""
    return WindowFeatures(base, window, step, max_speed).chunk(np.clip(np.asarray(symbols), 0, base - 1), t_ns, xyz)


class BehaviorTracker(_LinearCache):
    """Online behavior from the grammar (and where its symbols completed): a window classifier
    filtered by a hidden Markov model.

    The states are the task's behaviors, named as in the training transitions; which behavior
    follows which, and how long each lasts, is learned from the training runs (symbol-level
    transition counts, with a small floor ``smoothing`` for what was never seen), so any number of
    behaviors, any order, repeats and cycles work. A behavior that lasted no symbol in a run (the
    HIRO logger's one-sample rotations) shows up as its neighbours following each other directly.
    The behavior published after each symbol (``publish``) is the likeliest of the one published
    before and the behaviors seen to follow it (``seen_``), unless those hold less than ``HOLD`` of
    the posterior; the scores are the filter's posterior itself.

    Parameters
    ----------
    base : int
        Alphabet size.
    window : int or "auto"
        Symbols in the sliding window (``auto``: the one of ``WINDOWS`` that tracks held-out
        training runs best; ``window_size`` is the fitted tracker's).
    C : float
        Inverse regularisation of the window classifier (logistic regression).
    smoothing : float
        Probability mass of every transition never seen in training (relative to a row's counts).
    features : "auto", or one of "compact", "local", "full", "all", the first three optionally with "+geometry",
        "+directions", "+vertical" or "+geometry+vertical".
        Window features the classifier uses (see ``_columns``); ``auto`` chooses one of
        ``FEATURE_SETS`` on the training runs: the grammar-only sets, and ``local+geometry`` (also
        the position from the run's start and the world-frame direction of motion), which tells a
        straight descent from a straight lift but is chosen only when it tracks held-out training
        runs better (runs placed or turned at random get a grammar-only set); then the chosen set
        with the vertical share of the motion (``+vertical``) when that tracks them better still
        (``_choose_vertical``).
    boundary : bool
        Also learn where behaviors start (a logistic regression on the same columns: is this symbol
        the first of a new behavior?) and scale each state's chance of leaving by that
        probability over its base rate (an input-driven HMM). A pause or the turn that usually
        opens a behavior then moves the filter at once, instead of after the windows have filled
        with the new behavior's symbols, and the middle of a long behavior holds it.
    emission_power : float or "auto"
        The window classifier's likelihood ratios are raised to this power (p > 0) before
        filtering (``auto``: the one of ``POWERS`` that tracks held-out training runs best): its
        rows overlap from one symbol to the next, so a run of them is far less independent
        evidence than the product of their ratios claims; < 1 keeps a few confidently wrong
        symbols in the middle of a behavior from jumping the filter through the cycle. > 1 is for
        tasks whose short window is right at once where the learned chance of staying holds the
        filter in the behavior before for several symbols (behaviors that alternate, as a welder's
        ``align`` and ``weld``).
    step : float
        The grammar's unit step (m): the geometry columns count positions in unit steps.
    max_speed : float or None
        The grammar's jump speed (m/s): the geometry bridges a jump between symbols as the encoder
        does (``WindowFeatures``); None: the rule of models saved before it.
    """

    FEATURE_SETS = ("local", "local+geometry", "compact")  # what ``auto`` chooses from, the first on ties
    POWERS = (0.5, 1.0, 2.0)  # the emission powers ``auto`` chooses from, the first on ties
    HOLD = 0.01  # the published behavior leaves the learned transitions only when they hold less than this
    WINDOWS = (12, 8, 4)  # the windows (symbols) ``auto`` chooses from, the first on ties
    COPIES = (4, 8)  # copies per run the held-out check chooses from (or none), the fewest on ties
    VERTICAL_RUNS = FEW_RUNS  # the vertical share of the motion is offered on fewer training runs only
    LAYOUT = 3  # version of the WindowFeatures columns; a model with another layout must be retrained

    def __init__(
        self,
        base: int = 19,
        window: int | str = "auto",
        C: float = 1.0,
        smoothing: float = 1e-4,
        features: str = "auto",
        boundary: bool = True,
        emission_power: float | str = "auto",
        step: float = 1.0,
        max_speed: float | None = None,
    ):
        self.base = base
        self.window = window
        self.C = C
        self.smoothing = smoothing
        self.features = features
        self.boundary = boundary
        self.emission_power = emission_power
        self.step = step
        self.max_speed = max_speed

    def _columns(self, name: str) -> np.ndarray:
        """``WindowFeatures`` columns of a feature set. ``compact``: the last ``window`` symbols'
        frequencies, symbols and seconds so far, the pace; ``local``: also the shorter and the
        longer window (nothing about the whole run, which misleads on cyclic tasks); ``full``: the
        three windows but the shortest, the whole run, symbols and seconds so far (no pace);
        ``all``: every column. ``<set>+geometry``: also the position from the run's first symbol
        and the two directions of motion; ``<set>+directions``: the directions only;
        ``<set>+vertical``: the two directions' vertical shares only (|z|, heading-free);
        ``<set>+geometry+vertical``: both."""
        b = self.base
        windows = {"short": np.arange(b), "mid": np.arange(b, 2 * b), "long": np.arange(2 * b, 3 * b)}
        run, so_far, pace = np.arange(3 * b, 4 * b), np.array([4 * b, 4 * b + 1]), np.arange(4 * b + 2, 4 * b + 6)
        sets = {
            "compact": [windows["mid"], so_far, pace],
            "local": [windows["short"], windows["mid"], windows["long"], so_far, pace],
            "full": [windows["mid"], windows["long"], run, so_far],
            "all": [np.arange(_width(b))],
        }
        extras = {
            "": [],
            "geometry": [np.arange(4 * b + 6, 4 * b + 15)],
            "directions": [np.arange(4 * b + 9, 4 * b + 15)],
            "vertical": [np.arange(4 * b + 15, 4 * b + 17)],
            "geometry+vertical": [np.arange(4 * b + 6, 4 * b + 17)],
        }
        grammar, _, extra = name.partition("+")
        if grammar not in sets or extra not in extras or (extra and grammar == "all"):
            known = ", ".join([*sets, *(f"{g}+{e}" for g in sets if g != "all" for e in extras if e)])
            raise InputError(f"features must be 'auto' or one of {known}, not {name!r}")
        return np.concatenate(sets[grammar] + extras[extra])

    def fit(self, sequences: Sequence[tuple[np.ndarray, ...]], labels: Sequence[np.ndarray], copies=()):
        """``sequences``: (symbols, their times in int ns[, the positions (n, 3) in m of the samples
        that completed them]) per run; ``labels``: the true behavior of
        every symbol (``""`` before the first transition: not learned from). With ``window="auto"``
        and ``features="auto"`` the window of ``WINDOWS`` and the feature set of ``FEATURE_SETS``
        that track held-out training runs best (up to 6 folds over runs, from 4 runs on; fewer runs:
        the first of each), and with ``emission_power="auto"`` the one of ``POWERS`` likewise.
        (The one-standard-error rule, tried here, nearly always kept the first candidate on 6
        training runs: 0.7 points lower on average on the other tasks' held-out runs.)
        ``copies``: (index of a run in ``sequences``, (its sequence, labels)) of that run's
        warped and scaled training copies (``training.RunAugmenter``), the first ``COPIES`` of each
        learned from too when they help (``_choose_copies``; ``augmented_``: copies per run, 0 when
        not)."""
        pairs = [(seq, np.asarray(lab)) for seq, lab in zip(sequences, labels, strict=True)]
        windows = self.WINDOWS if self.window == "auto" else (int(self.window),)
        indexed = {w: self._window_runs(pairs, w, indexed=True) for w in windows}
        by_window = {w: [r for _, r in rows] for w, rows in indexed.items()}
        index = {j: k for k, (j, _) in enumerate(indexed[windows[0]])}  # the same runs at every window
        extra = [(index[i], (seq, np.asarray(lab))) for i, (seq, lab) in copies if i in index]
        runs = by_window[windows[0]]
        if not runs:
            raise InputError("no run has both symbols and transitions to learn behaviors from")
        states: list[str] = []
        for _, lab in runs:
            states += [b for b in dict.fromkeys(lab.tolist()) if b not in states]
        sets = self.FEATURE_SETS if self.features == "auto" else (self.features,)
        candidates = [(w, name) for w in windows for name in sets]
        powers = self.POWERS if self.emission_power == "auto" else (float(self.emission_power),)
        with threadpool_limits(1):  # small dense fits: threads only contend (100x slower on a busy machine)
            (window, chosen), power, score = candidates[0], powers[0], None
            if len(states) > 1 and len(runs) >= 4 and len(candidates) * len(powers) > 1:
                (window, chosen), power, score = self._choose(by_window, states, candidates, powers)
            more = self._copy_rows(extra, window, states)
            chosen_at = (chosen, window)
            self.augmented_, score = self._choose_copies(by_window[window], more, states, chosen_at, power, score)
            if self.features == "auto" and score is not None and len(runs) < self.VERTICAL_RUNS:
                taken = [(i, r) for i, k, r in more if k < self.augmented_]
                chosen = self._choose_vertical(by_window[window], states, chosen, window, power, score, taken)
            self.window_, self.features_, self.emission_power_ = window, chosen, power
            more = [r for _, k, r in more if k < self.augmented_]
            self._fit_runs(by_window[window] + more, states, self._columns(chosen))
        return self

    def _window_runs(self, pairs, window: int, indexed: bool = False) -> list:
        """(``WindowFeatures`` rows, labels) per run, the symbols before the first transition left
        out (unknown: not learned from), runs left with none dropped (``indexed``: (index in
        ``pairs``, rows and labels))."""
        out = []
        for i, (seq, lab) in enumerate(pairs):
            if not len(lab) or not (lab != "").any():
                continue
            pos = seq[2] if len(seq) > 2 else None
            X = window_features(seq[0], seq[1], self.base, window, pos, self.step, self.max_speed)
            out.append((i, (X[lab != ""], lab[lab != ""])))
        return out if indexed else [r for _, r in out]

    def _copy_rows(self, extra, window: int, states: list[str]) -> list:
        """(index of its run, copy number within the run, (rows, labels)) of each training copy
        (``extra``: (index of its run, (sequence, labels)), in run order) at ``window``, without
        the symbols of a behavior the runs have none of (a copy's warp can make a symbol in a rest
        that made none)."""
        seen: dict[int, int] = {}
        rank = []
        for i, _ in extra:
            rank.append(seen.get(i, 0))
            seen[i] = rank[-1] + 1
        out = []
        for j, (X, lab) in self._window_runs([p for _, p in extra], window, indexed=True):
            keep = np.isin(lab, states)
            out.append((extra[j][0], rank[j], (X[keep], lab[keep])))
        return out

    @property
    def window_size(self) -> int:
        """The window (symbols) the fitted tracker's features use."""
        return int(getattr(self, "window_", self.window))  # (models saved before the choice: ``window``)

    def _choose(self, by_window, states: list[str], candidates, powers) -> tuple[tuple[int, str], float, float]:
        """The (window, feature set) of ``candidates`` and the power of ``powers`` whose filtered
        behavior tracks held-out training runs best (mean over folds; the first on ties), and its score."""
        scores = {c: self._held_out_accuracy(by_window[c[0]], states, c[1], powers, c[0]) for c in candidates}
        means = {c: f.mean(axis=0) if f.size else np.full(len(powers), -1.0) for c, f in scores.items()}
        best = max(candidates, key=lambda c: means[c].max())
        return best, powers[int(np.argmax(means[best]))], float(means[best].max())

    def _choose_vertical(self, runs, states, name: str, window: int, power: float, score: float, extra=()) -> str:
        """The chosen feature set with the vertical share of the motion (``<set>+vertical``) when
        that tracks held-out training runs better than ``score`` at the chosen window and power, with
        the chosen copies (``extra``, as ``_held_out_accuracy``'s; the same folds), else the set as
        chosen. Level or vertical motion, whatever the heading, tells a drawer pulled from the hand
        let go upwards, but misleads where a held-out run's motion is new (with the vertical in
        every candidate instead: the iiwa's unseen skills 97.6% -> 96.3%, HIRO 96.6% -> 96.2%).
        Offered on fewer than ``VERTICAL_RUNS`` runs only: on HIRO's ~139 per fold the check takes
        it where it costs the real failures, a minority of the runs (87.1% -> 84.1%), as 8 copies did."""
        more = f"{name}+vertical"
        acc = self._held_out_accuracy(runs, states, more, (power,), window, extra)
        return more if acc.size and float(acc.mean()) > score else name

    def _choose_copies(self, runs, extra, states, chosen, power: float, score) -> tuple[int, float | None]:
        """Copies per run learned from (0: none) and the held-out score then: the first of ``COPIES``
        (or as many as there are) of the training copies (``extra``: (index of their run, copy
        number, rows and labels)) are learned from only when the chosen (feature set, window) at the
        chosen ``power`` then tracks held-out training runs better than ``score`` without them and
        than fewer copies (the same folds; a held-out run's copies left out with it). The power is not chosen again with
        them: on 6 training runs that choice is noise (two-phase task, seed 0: 93.5% -> 90.5%)."""
        if not extra or len(runs) < 4 or len(states) < 2:
            return 0, score
        name, window = chosen
        if score is None:
            score = float(self._held_out_accuracy(runs, states, name, (power,), window).mean())
        best = 0
        for n in sorted({min(c, 1 + max(k for _, k, _ in extra)) for c in self.COPIES}):
            more = self._held_out_accuracy(runs, states, name, (power,), window, [(i, r) for i, k, r in extra if k < n])
            if more.size and float(more.mean()) > score:
                best, score = n, float(more.mean())
        return best, score

    def _held_out_accuracy(
        self, runs, states: list[str], name: str, powers=(1.0,), window=None, extra=()
    ) -> np.ndarray:
        """Accuracy of the filtered behavior on held-out runs, per fold (up to 6 folds over runs) and
        emission power (shape (folds, powers)), each symbol weighted by the seconds until the next
        one: the share of the run's time it is right, as frame-wise accuracy counts it (a symbol's
        label holds until the next symbol). ``runs`` hold features of ``window`` symbols."""
        scores = []
        since_first = 4 * self.base + 1  # WindowFeatures column: log(1 + seconds since the first symbol)
        folds = min(6, len(runs))
        for fold in range(folds):
            train = [r for i, r in enumerate(runs) if i % folds != fold] + [r for i, r in extra if i % folds != fold]
            test = [r for i, r in enumerate(runs) if i % folds == fold]
            if not {b for _, lab in train for b in lab.tolist()} >= set(states):
                continue
            probe = BehaviorTracker(
                self.base, window or self.window, self.C, self.smoothing, name, self.boundary, step=self.step
            )
            probe._fit_runs(train, states, probe._columns(name))
            row = []
            for power in powers:
                probe.emission_power_ = power
                probe.__dict__.pop("_linear_cache", None)
                hits = total = 0.0
                for X, lab in test:
                    post = probe.posteriors(X)
                    sec = np.expm1(X[:, since_first])
                    w = np.diff(sec, append=sec[-1]) + 1e-6  # + 1 us: runs without time still count symbols
                    hits += float(w[np.array(states)[post.argmax(axis=1)] == lab].sum())
                    total += float(w.sum())
                row.append(hits / total if total else math.nan)
            if total:
                scores.append(row)
        return np.array(scores).reshape(-1, len(powers))

    def _fit_runs(self, runs, states: list[str], columns: np.ndarray) -> None:
        """The window classifier on ``columns`` of the runs' features, and the learned HMM."""
        self.states_ = list(states)
        self.columns_ = columns
        self.layout_ = self.LAYOUT
        y = np.concatenate([lab for _, lab in runs])
        self.clf_ = None
        if len(states) > 1:
            X = np.concatenate([X[:, columns] for X, _ in runs])
            self.clf_ = make_pipeline(StandardScaler(), LogisticRegression(C=self.C, max_iter=5000)).fit(X, y)
            cls = list(self.clf_.classes_)
            self._cols = np.array([cls.index(b) for b in states])
        self.boundary_ = self._fit_boundary(runs, columns) if self.boundary and len(states) > 1 else None
        self.__dict__.pop("_linear_cache", None)
        prior = np.array([(y == b).mean() for b in states])
        self.prior_ = prior / prior.sum()
        k = len(states)
        index = {b: i for i, b in enumerate(states)}
        counts, first = np.zeros((k, k)), np.zeros(k)
        for _, lab in runs:
            idx = np.array([index[b] for b in lab.tolist()])
            first[idx[0]] += 1
            np.add.at(counts, (idx[:-1], idx[1:]), 1.0)
        floor = self.smoothing * np.maximum(counts.sum(axis=1, keepdims=True), 1.0)
        A = counts + floor
        self.transitions_ = A / A.sum(axis=1, keepdims=True)
        self.seen_ = (counts > 0) | np.eye(k, dtype=bool)
        self.__dict__.pop("_successors_cache", None)
        start = first + self.smoothing * max(first.sum(), 1.0)
        self.start_ = start / start.sum()

    def _fit_boundary(self, runs, columns: np.ndarray):
        """(classifier, base rate) of "this symbol is the first of a new behavior" on ``columns``,
        or None when the runs never change behavior."""
        y = np.concatenate([np.r_[False, lab[1:] != lab[:-1]] for _, lab in runs])
        if not 0 < y.sum() < y.size:
            return None
        X = np.concatenate([X[:, columns] for X, _ in runs])
        clf = make_pipeline(StandardScaler(), LogisticRegression(C=self.C, max_iter=5000)).fit(X, y)
        return clf, float(y.mean())

    def publish(self, previous: int | None, alpha: Sequence[float]) -> int:
        """The state to publish after the posterior ``alpha`` when ``previous`` was published (None at
        a run's start): the likeliest of ``previous`` and the behaviors seen to follow it in training,
        so a long arc that looks like another behavior for a while does not show a jump the task never
        makes (the filter's mass passing through a behavior of one symbol); the likeliest of all when
        those hold less than ``HOLD`` of the posterior, or for models saved before ``seen_``."""
        best = alpha.index(max(alpha))
        nexts = self.__dict__.get("_successors_cache")
        if nexts is None:
            seen = getattr(self, "seen_", None)
            rows = [] if seen is None else [np.flatnonzero(r).tolist() for r in seen]
            nexts = [(set(r), r) for r in rows]
            self.__dict__["_successors_cache"] = nexts
        if previous is None or not nexts or best in nexts[previous][0]:
            return best  # (the likeliest of all is allowed: the likeliest allowed, ties to the first too)
        pick, top, total = previous, -1.0, 0.0
        for i in nexts[previous][1]:
            total += alpha[i]
            if alpha[i] > top:
                pick, top = i, alpha[i]
        return best if total < self.HOLD else pick

    def fit_pauses(self, runs) -> BehaviorTracker:
        """Learn the ``PauseRule`` of the fitted tracker's states from the training runs' poses
        (``PauseRule.fit``'s ``runs``); kept as plain arrays (``pauses_``: per state the pause
        length in ns, the behavior to publish at a pause and at its onset; ``pause_theta_``)."""
        rule = PauseRule(self.step).fit(runs, self.states_)
        self.pauses_ = np.vstack([rule.tau_ns_, rule.pause_, rule.onset_]).astype(np.int64)
        self.pause_theta_ = float(rule.theta_)
        self.__dict__.pop("_pause_cache", None)
        return self

    def pause_rule(self) -> PauseRule | None:
        """The learned ``PauseRule``, or None (models saved before it, or one that never publishes)."""
        if "_pause_cache" in self.__dict__:
            return self.__dict__["_pause_cache"]
        rule, p = None, getattr(self, "pauses_", None)
        if p is not None:
            self._check_pauses(p)
        if p is not None and (p[1:] >= 0).any():
            rule = PauseRule(self.step)
            rule.tau_ns_, rule.pause_, rule.onset_, rule.theta_ = p[0], p[1], p[2], self.pause_theta_
        self.__dict__["_pause_cache"] = rule
        return rule

    def _check_pauses(self, p) -> None:
        """ModelError unless ``pauses_`` and ``pause_theta_`` are what ``fit_pauses`` makes (a model
        file is data: a crafted one must not index out of range or fire at every pose)."""
        k = len(self.states_)
        if not (isinstance(p, np.ndarray) and p.dtype == np.int64 and p.shape == (3, k)):
            raise ModelError(f"tracker field 'pauses_' is not 3 rows of {k} integers (one column per behavior)")
        if not ((p[0] > 0).all() and ((p[1:] >= -1) & (p[1:] < k)).all()):
            raise ModelError(f"tracker field 'pauses_' holds a pause length <= 0 ns or a behavior outside -1..{k - 1}")
        theta = getattr(self, "pause_theta_", None)
        if type(theta) not in (int, float) or not 0 < theta < math.inf:
            raise ModelError(f"tracker field 'pause_theta_' is {theta!r}, expected a positive number of unit steps")

    @property
    def first_behavior(self) -> str:
        """What the tracker says before the first symbol: its most likely first behavior (learned)."""
        return self.states_[int(np.argmax(self.start_))]

    def kernel_parts(self) -> np.ndarray:
        """The model for the compiled filter, one float array: per state its prior, bias and a weight
        per ``WindowFeatures`` column (the scaler folded in, 0 for unused columns), then the start
        probabilities and the transition matrix; computed once per object, never saved with it."""
        cached = self.__dict__.get("_linear_cache")
        if cached is not None:
            return cached
        if getattr(self, "layout_", 1) != self.LAYOUT:
            raise ModelError("this behavior model was trained with older window features: retrain it (pagstream train)")
        k, width = len(self.states_), _width(int(self.base))
        lin = np.zeros((k, width + 2))
        lin[:, 0] = self.prior_
        if self.clf_ is not None:
            mean, scale, coef, intercept = _linear_parts(self.clf_)
            if coef.shape[0] == 1:  # two behaviors: one logit, class 1's against class 0's
                coef, intercept = np.vstack([np.zeros_like(coef), coef]), np.r_[0.0, intercept]
            w = coef / scale
            lin[:, 1] = (intercept - w @ mean)[self._cols]
            lin[:, 2 + np.asarray(self.columns_)] = w[self._cols]
        bnd = np.zeros(width + 3)  # off unless the tracker learned where behaviors start
        if getattr(self, "boundary_", None) is not None:  # (models saved before it have none)
            clf, rate = self.boundary_
            mean, scale, coef, intercept = _linear_parts(clf)
            w = coef[0] / scale  # classes (False, True): the logit of a start
            bnd[:3] = 1.0, rate, intercept[0] - w @ mean
            bnd[3 + np.asarray(self.columns_)] = w
        power = float(getattr(self, "emission_power_", 1.0))  # (models saved before it: 1)
        parts = [lin.ravel(), np.ravel(self.start_), np.ravel(self.transitions_), bnd, [power]]
        model = np.concatenate(parts).astype(float)
        self.__dict__["_linear_cache"] = model
        return model

    def posteriors(self, feats: np.ndarray, alpha: np.ndarray | None = None) -> np.ndarray:
        """Forward filtering of ``WindowFeatures`` rows: the posterior over states after each,
        shape (n, states); from ``alpha`` (the previous posterior, updated in place) or, when
        None, from the start of a run."""
        model = self.kernel_parts()
        first, alpha = alpha is None, np.zeros(len(self.states_)) if alpha is None else alpha
        rows = np.ascontiguousarray(feats, dtype=float)
        out = np.empty((rows.shape[0], len(self.states_)))
        if _filter_kernel(rows, model, alpha, first, out) != 0:
            raise ModelError(f"behavior tracker: feature rows of width {rows.shape[1]}, not {_width(self.base)}")
        return out

    def track(self, window: WindowFeatures, symbols: np.ndarray, t_ns: np.ndarray, xyz, alpha: np.ndarray, out=None):
        """Symbols (int64) completed at positions ``xyz`` (float (n, 3), m) into ``window`` and the
        filter at once: the posterior after each, shape (n, states), into ``out`` when given;
        ``alpha`` (the previous posterior, anything before the first symbol) is updated in place."""
        model = self.__dict__.get("_linear_cache")
        if model is None:
            model = self.kernel_parts()
        if out is None:
            out = np.empty((symbols.shape[0], len(self.states_)))
        if _track_kernel(symbols, t_ns, xyz, window._ist, window._fst, model, alpha, out) != 0:
            raise EncodingError(f"symbols must lie in 0..{window.base - 1} (the model's alphabet), one time each")
        return out


class PauseRule:
    """Between symbols: what the robot's pauses say about the next behavior, learned from the
    training runs' poses (``fit``), so a behavior that starts from rest is published when the
    robot starts to move, not one unit step later (its first symbol; from rest that step takes
    ~15% of a minimum-jerk behavior's time).

    A *pause* of behavior ``s``: no symbol for ``tau_ns_[s]`` (``TAU`` times that behavior's
    median seconds per symbol in training, at least 2 sample intervals); its *onset*: the first pose after it more than
    ``theta_`` unit steps from where the robot was when the pause began (re-anchored every
    ``tau_ns_[s]`` while it moves less, so a slow creep is no onset). At each, the behavior to publish
    (``pause_[s]``, ``onset_[s]``; -1: keep ``s``) is the one the training runs' frames had most
    often from there to the next symbol (each frame counted; with the true behavior of the last
    symbol as ``s``), and ``theta_`` the one of ``THETAS`` under which that rule gets most training
    frames right; a behavior is published only where it had ``1 + MARGIN`` times the frames of
    keeping ``s``. So a task whose pauses end inside a behavior keeps it, one whose dwell belongs
    to the next behavior switches at the pause, and rate and scale come from the data (seconds per
    symbol, unit steps). It publishes between symbols only: the next symbol's annotation is the
    tracker's, as without it (kept: its published behavior moving at once confirmed or replaced
    nothing more on the tasks measured)."""

    TAU = 5.0  # a pause: this many times the behavior's median seconds per symbol without one
    THETAS = (0.05, 0.1, 0.2, 0.4)  # candidate onset distances, unit steps
    MARGIN = 0.5  # publish only where that behavior had 1 + MARGIN times the frames of keeping (6 runs are few)

    def __init__(self, step: float = 1.0):
        self.step = step

    def fit(self, runs, states: list[str]) -> PauseRule:
        """``runs``: (pose times ns, poses (n, 3) m, the pose index that completed each symbol, the
        true behavior of every pose, of every symbol) per run."""
        index = {b: i for i, b in enumerate(states)}
        k = len(states)
        secs = [[] for _ in range(k)]
        for t, _, at, _, sym in runs:
            d = np.diff(t[at]) / 1e9
            for s, v in zip(sym[:-1], d, strict=True):
                if s in index:
                    secs[index[s]].append(v)
        med = np.array([np.median(v) if v else np.nan for v in secs])
        fill = np.nanmedian(med) if np.isfinite(med).any() else 1.0
        gaps = [np.diff(t) for t, *_ in runs if len(t) > 1]
        floor = 2.0 * float(np.median(np.concatenate(gaps))) / 1e9 if gaps else 0.0  # 2 samples (symbols per sample)
        tau = np.maximum(self.TAU * np.where(np.isfinite(med), med, fill), floor)
        self.tau_ns_ = np.round(tau * 1e9).astype(np.int64)
        best = None
        for theta in self.THETAS:
            frames = np.zeros((2, k, k + 1))  # (pause/onset, state, truth: states + other)
            self.theta_ = theta
            for t, xyz, at, truth, sym in runs:
                self._count(t, xyz, at, [index.get(b, -1) for b in sym], [index.get(b, k) for b in truth], frames)
            pick = frames[:, :, :k].argmax(axis=2)
            keep = frames[:, np.arange(k), np.arange(k)]
            gain = np.take_along_axis(frames[:, :, :k], pick[:, :, None], 2)[:, :, 0] - keep
            publish = np.where(gain > self.MARGIN * keep, pick, -1)
            total = float(gain[gain > 0].sum())
            if best is None or total > best[0]:
                best = (total, theta, publish)
        _, self.theta_, publish = best
        self.pause_, self.onset_ = publish[0].astype(np.int64), publish[1].astype(np.int64)
        return self

    def _count(self, t, xyz, at, sym, truth, frames) -> None:
        """Training frames per (event, state of the last symbol, true behavior) from each event on."""
        ends = np.r_[at[1:], len(t)]
        for j in range(len(at)):
            s = sym[j]
            if s < 0:
                continue
            watch = [None, 0, False]
            start, event = None, -1
            for i in range(int(np.searchsorted(t, t[at[j]] + self.tau_ns_[s])), ends[j]):
                e = self.step_pose(watch, s, t[i], xyz[i])
                if e >= 0:
                    if start is not None:
                        np.add.at(frames[event, s], truth[start:i], 1.0)
                    start, event = i, e
            if start is not None:
                np.add.at(frames[event, s], truth[start : ends[j]], 1.0)

    def step_pose(self, watch: list, s: int, t_ns: int, xyz) -> int:
        """One pose at least ``tau_ns_[s]`` after the last symbol (behavior ``s``): the event it is
        (0 pause, 1 onset) or -1. ``watch``: [anchor, its time, onset seen], [None, 0, False] after
        each symbol."""
        anchor = watch[0]
        if watch[2]:
            return -1
        if anchor is None:
            watch[0], watch[1] = xyz, t_ns
            return 0
        d = math.dist(xyz, anchor)
        if d >= self.theta_ * self.step:
            watch[2] = True
            return 1
        if t_ns - watch[1] > self.tau_ns_[s]:
            watch[0], watch[1] = xyz, t_ns
        return -1

    def publish(self, event: int, s: int) -> int:
        """The behavior to publish at ``event`` (0 pause, 1 onset) after behavior ``s``; -1: keep."""
        return int((self.pause_ if event == 0 else self.onset_)[s])


@dataclass
class OutcomeScorer(_LinearCache):
    """Outcome score of a grammar prefix: P(failure) from a model trained on prefixes.

    ``threshold`` is the score above which a run is flagged as failing.
    """

    model: Pipeline
    threshold: float = 0.5
    min_symbols: int = 20

    def score(self, prefix: np.ndarray) -> float:
        """P(failure) of a grammar prefix (1D int array), as the rolling classifier computes it."""
        if prefix.size < self.min_symbols:
            return 0.0
        try:
            phases = self.phase_counts()
        except ModelError:  # not a plain phase profile: the model's own first step
            return self.score_features(self.model[0].transform(pad_grammars([prefix]))[0])
        phases.push(np.asarray(prefix, dtype=np.int64))
        return self.score_phases(phases)

    def score_features(self, features: np.ndarray) -> float:
        """P(failure) from the first step's output for one prefix (shape (n_features,))."""
        mean, scale, coef, intercept = self._linear(self.model, start=1)
        z = float(((features - mean) / scale) @ coef[0] + intercept[0])
        p_last = sigmoid(z)
        return p_last if self.model.classes_[-1] == "failure" else 1.0 - p_last

    def score_phases(self, phases: PhaseCounts) -> float:
        """``score_features(phases.profile())`` in one compiled pass (the scaler folded into the weights)."""
        folded = self.__dict__.get("_folded_cache")
        if folded is None:
            mean, scale, coef, intercept = self._linear(self.model, start=1)
            w = np.ascontiguousarray(coef[0] / scale)
            folded = self.__dict__["_folded_cache"] = (w, float(intercept[0] - w @ mean), self.model.classes_[-1])
        w, bias, last = folded
        p_last = sigmoid(phases.profile_dot(w) + bias)
        return p_last if last == "failure" else 1.0 - p_last

    def phase_counts(self) -> PhaseCounts:
        """The incremental equivalent of the first step (a plain ``PhaseHistogram``), for streaming."""
        first = self.model[0]
        if type(first) is not PhaseHistogram or first.n_extra != 0:
            raise ModelError(f"the prefix model must start with a PhaseHistogram without extras, not {first!r}")
        return PhaseCounts(first.n_phases, first.n_symbols)


def sigmoid(z: float) -> float:
    """1 / (1 + e^-z), without overflow for large |z|."""
    if z >= 0:
        return 1.0 / (1.0 + math.exp(-z))
    e = math.exp(z) if z > -745 else 0.0
    return e / (1.0 + e)


class RollingClassifier:
    """Streaming behavior and outcome: ``push(symbols, t_ns, xyz)`` after symbols arrive, ``flush()`` at the end.

    ``push`` takes one symbol (ints, and the position of the sample that completed it) or a chunk
    (1D arrays, positions (n, 3)) and returns one ``Annotation`` per symbol; any chunking gives the
    same annotations, bit for bit. Memory per run is bounded by ``max_symbols`` (the grammar so
    far, kept for the outcome) and the window; the transition stream is never used. ``flush``
    returns the final annotation, whose outcome is the whole-run model's prediction, and resets
    the state for the next run. ``annotate`` is the batch function: one push of every symbol, then
    flush. Either part may be absent: without a tracker the annotations carry no behavior (``""``,
    no scores), without an outcome model no outcome (``""``).
    An annotation's behavior is ``BehaviorTracker.publish``'s, its scores the tracker's posterior.

    Parameters
    ----------
    tracker : BehaviorTracker (fitted) or None
    outcome_model : classifier of whole-run grammars (fitted), classes "success"/"failure", or None
    scorer : OutcomeScorer or None (with ``outcome_model``)
    score_every : int
        Recompute the outcome score every this many symbols (it is kept in between).
    max_symbols : int
        Longest grammar kept; beyond it the oldest half is decimated (every other symbol).
    """

    def __init__(
        self,
        tracker: BehaviorTracker | None,
        outcome_model=None,
        scorer: OutcomeScorer | None = None,
        *,
        score_every: int = 4,
        max_symbols: int = 200_000,
    ):
        if tracker is None and (outcome_model is None or scorer is None):
            raise ModelError("the rolling classifier needs a behavior model, an outcome model or both")
        self.tracker = tracker
        self.outcome_model = outcome_model
        self.scorer = scorer if outcome_model is not None else None
        self.score_every = score_every
        self.max_symbols = max_symbols
        if tracker is not None:
            self.base = int(tracker.base)
        else:
            self.base = int(scorer.phase_counts().n_symbols)
        self.pauses = tracker.pause_rule() if tracker is not None and hasattr(tracker, "pause_rule") else None
        self._reset()

    @classmethod
    def from_models(cls, models: dict, **kwargs) -> RollingClassifier:
        """From fitted task models by name (``"behavior"`` gives the tracker, ``"outcome"`` the
        whole-run model and the prefix scorer), as ``load_models`` or ``fit_task`` return them;
        either may be missing (``ModelError`` when both are)."""
        b, o = models.get("behavior"), models.get("outcome")
        if b is None and o is None:
            raise ModelError(
                "the rolling classifier needs a behavior or an outcome model; got " + (", ".join(models) or "none")
            )
        return cls(b.tracker if b else None, o.estimator if o else None, o.scorer if o else None, **kwargs)

    @property
    def behaviors(self) -> list[str]:
        """The behavior names the tracker knows, in its state order (empty without a tracker)."""
        return list(self.tracker.states_) if self.tracker is not None else []

    def _reset(self) -> None:
        self._one_s, self._one_t = np.zeros(1, dtype=np.int64), np.zeros(1, dtype=np.int64)  # a push of one
        self._one_xyz = np.zeros((1, 3))
        self._one_out = np.zeros((1, len(self.tracker.states_) if self.tracker is not None else 1))
        self._symbols: list[int] = []
        tr = self.tracker
        self._window = None
        if tr is not None:  # (models saved before the step or the jump speed: 1.0 and None)
            step, speed = getattr(tr, "step", 1.0), getattr(tr, "max_speed", None)
            self._window = WindowFeatures(self.base, tr.window_size, step, speed)
        self._t0: int | None = None
        self._t_last: int | None = None
        self._alpha = np.zeros(len(self.tracker.states_)) if self.tracker is not None else None
        self._posterior: list[float] | None = None  # the tracker's latest, None before the first symbol
        self._shown: int | None = None  # the state published after it (``BehaviorTracker.publish``)
        self._watch = [None, 0, False, None]  # ``PauseRule.step_pose``'s, and the state published at the last symbol
        self.watch_from = _NEVER  # ns: the first time ``at_pose`` can act on (none before the next symbol)
        self._score = 0.0
        self._n = 0
        self._phases = self.scorer.phase_counts() if self.scorer is not None else None
        self._last: Annotation | None = None

    def push(self, symbols, t_ns, xyz=None) -> list[Annotation]:
        """Annotate after one symbol (an int of the DCC alphabet) completed at ``t_ns`` (int ns) at
        position ``xyz`` (3 floats, m), or after each symbol of a chunk (1D arrays of symbols and
        times, positions (n, 3)). Without positions the tracker's geometry columns are 0."""
        if isinstance(symbols, (int, np.integer)) or np.ndim(symbols) == 0:
            return [self._push_one(int(symbols), int(t_ns), xyz)]
        else:
            s_arr = np.ascontiguousarray(symbols, dtype=np.int64).reshape(-1)
            t_arr = np.ascontiguousarray(t_ns, dtype=np.int64).reshape(-1)
            if s_arr.shape != t_arr.shape:
                raise EncodingError(f"push expects as many times as symbols, not {t_arr.shape} and {s_arr.shape}")
        if not s_arr.size:
            return []
        syms, times = s_arr.tolist(), t_arr.tolist()
        if min(syms) < 0 or max(syms) >= self.base:
            raise EncodingError(f"symbols must lie in 0..{self.base - 1} (the model's alphabet)")
        pos = positions(xyz, s_arr.size) if self.tracker is not None else None  # checked before any state changes
        if self._t0 is None:
            self._t0 = times[0]
        alphas = None
        if self.tracker is not None:
            alphas = self.tracker.track(self._window, s_arr, t_arr, pos, self._alpha).tolist()
        out = []
        for k, sym in enumerate(syms):
            if alphas is not None:
                self._posterior = alphas[k]
                self._shown = self.tracker.publish(self._shown, self._posterior)
            self._add_symbol(sym)
            out.append(self._annotation(times[k], self._score))
        self._t_last = times[-1]
        self._last = out[-1]
        if self.pauses is not None:
            self._watched()
        return out

    def _push_one(self, symbol: int, t_ns: int, xyz=None) -> Annotation:
        """``push`` of one symbol without building arrays (the live path): the same kernel, the same bits."""
        if not 0 <= symbol < self.base:
            raise EncodingError(f"symbols must lie in 0..{self.base - 1} (the model's alphabet)")
        if xyz is not None and not all(map(math.isfinite, xyz)):
            raise EncodingError("symbol positions must be finite numbers of metres")
        if self._t0 is None:
            self._t0 = t_ns
        if self.tracker is not None:
            self._one_s[0], self._one_t[0] = symbol, t_ns
            self._one_xyz[0] = (0.0, 0.0, 0.0) if xyz is None else xyz
            post = self.tracker.track(self._window, self._one_s, self._one_t, self._one_xyz, self._alpha, self._one_out)
            self._posterior = post[0].tolist()
            self._shown = self.tracker.publish(self._shown, self._posterior)
        self._add_symbol(symbol)
        self._t_last = t_ns
        self._last = self._annotation(t_ns, self._score)
        if self.pauses is not None:
            self._watched()
        return self._last

    def _watched(self) -> None:
        """After a push: watch the pause that may follow its last symbol (``at_pose``), from when it
        would be one, if the pause rule publishes anything after the behavior published there."""
        w, rule, s = self._watch, self.pauses, self._shown
        w[0], w[2], w[3] = None, False, s
        active = s is not None and (rule.pause_[s] >= 0 or rule.onset_[s] >= 0)
        self.watch_from = self._t_last + int(rule.tau_ns_[s]) if active else _NEVER

    def at_pose(self, t_ns: int, xyz) -> str | None:
        """A pose (int ns, 3 floats m) after the symbols pushed so far, none of which it completed:
        the behavior to publish now when the tracker's ``PauseRule`` says this pause or its onset
        starts one, else None. It changes no state the symbols' annotations use (the next symbol's
        is the tracker's, as without it), so they are the same whether poses come or not. Cheap
        when the robot is not paused (one comparison)."""
        if t_ns < self.watch_from:
            return None
        rule, w = self.pauses, self._watch
        s = w[3]
        e = rule.step_pose(w, s, t_ns, xyz)
        if w[2]:  # the onset: nothing more to watch until the next symbol
            self.watch_from = _NEVER
        nxt = rule.publish(e, s) if e >= 0 else -1
        if nxt < 0 or nxt == self._shown:
            return None
        return self.tracker.states_[nxt]

    @property
    def pause_wait_ns(self) -> int | None:
        """The shortest pause (ns) ``at_pose`` can act on, None without a pause rule: poses
        sooner after a symbol need not be handed to it."""
        return None if self.pauses is None else int(self.pauses.tau_ns_.min())

    def predict_one(self) -> Annotation | None:
        """The latest annotation of the run (None before its first symbol)."""
        return self._last

    def _add_symbol(self, symbol: int) -> None:
        self._n += 1
        if self.scorer is None:
            return
        self._symbols.append(symbol)
        self._phases.push_one(symbol)
        if len(self._symbols) > self.max_symbols:
            half = len(self._symbols) // 2
            self._symbols = self._symbols[:half:2] + self._symbols[half:]
            self._phases.flush()
            for s in self._symbols:
                self._phases.push(s)
        if self._n % self.score_every == 0 and len(self._symbols) >= self.scorer.min_symbols:
            self._score = self.scorer.score_phases(self._phases)

    def _annotation(self, t_ns: int, score: float, outcome: str | None = None, final: bool = False) -> Annotation:
        behavior, scores = "", {}
        if self.tracker is not None:
            states = self.tracker.states_
            alpha = self._posterior if self._posterior is not None else self.tracker.start_.tolist()
            behavior = states[self._shown] if self._shown is not None else states[alpha.index(max(alpha))]
            scores = dict(zip(states, alpha, strict=True))
        if self.scorer is None:
            outcome, score = "", 0.0
        elif outcome is None:
            outcome = "failure" if score >= self.scorer.threshold else "success"
        return Annotation(int(t_ns), behavior, scores, outcome, float(score), final)

    def final(self, t_ns: int | None = None) -> Annotation | None:
        """The run's outcome from the whole-run model, at ``t_ns`` (default: the last symbol's
        time), without ending the run; None before any symbol when no time is given."""
        t = self._t_last if t_ns is None else t_ns
        if t is None:
            return None
        g = np.asarray(self._symbols)
        if self.outcome_model is None or g.size == 0:
            return self._annotation(t, 0.0, "success" if self.scorer is not None else "", final=True)
        linear = self._whole_run_linear()
        if linear is not None:  # the model's own arithmetic on the profile kept up to date, not the grammar again
            (mean, scale, coef, intercept), classes = linear
            z = float(((self._phases.profile() - mean) / scale) @ coef[0] + intercept[0])
            pred = str(classes[1] if z > 0 else classes[0])
        else:
            X = pad_grammars([g])
            pred = str(self.outcome_model.predict(X)[0])
            z = float(self.outcome_model.decision_function(X)[0])
        p_fail = sigmoid(z if list(self.outcome_model.classes_)[-1] == "failure" else -z)
        return self._annotation(t, p_fail, pred, final=True)

    def _whole_run_linear(self):
        """((mean, scale, coef, intercept), classes) when the whole-run model is a phase profile
        like the scorer's, a scaler and a binary linear SVC (the default), else None."""
        if "_final_parts" in self.__dict__:
            return self._final_parts
        m, parts = self.outcome_model, None
        steps = [e for _, e in m.steps] if isinstance(m, Pipeline) else []
        if len(steps) == 3 and self._phases is not None:
            ph, sc, svc = steps
            same = type(ph) is PhaseHistogram and ph.n_extra == 0 and ph.n_phases == self._phases.n_phases
            same = same and ph.n_symbols == self._phases.n_symbols and type(sc) is StandardScaler
            if same and type(svc) is SVC and svc.kernel == "linear" and len(svc.classes_) == 2:
                parts = (_linear_parts(m, 1), list(svc.classes_))
        self._final_parts = parts
        return parts

    def flush(self, t_ns: int | None = None) -> list[Annotation]:
        """End the run: the final annotation (none if nothing was pushed and no time is given);
        the state is reset for the next run."""
        out = self.final(t_ns)
        self._reset()
        return [] if out is None else [out]

    def annotate(self, symbols, t_ns, end_ns: int | None = None, xyz=None) -> list[Annotation]:
        """The batch function: an annotation per symbol, then the final one (one push, then flush)."""
        return [*self.push(symbols, t_ns, xyz), *self.flush(end_ns)]
