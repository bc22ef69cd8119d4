"""Classifiers of grammars: offline models per segment and per run, and the rolling (online) classifier.

* Behavior of a segment: edit-distance nearest neighbours on the segment's grammar, with the
  segment's duration, path length and the path before it as extras.
* Outcome of a run: a length-invariant profile (symbol frequencies in equal parts of the path)
  and a linear SVM.
* Rolling classifier: after every symbol, the current behavior *without* the transition stream
  (a window classifier filtered by a left-to-right hidden Markov model over the task's behavior
  order) and an outcome score from the grammar so far; its final call is the whole-run model's.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from sklearn.linear_model import LogisticRegression
from sklearn.pipeline import Pipeline, make_pipeline
from sklearn.preprocessing import StandardScaler
from sklearn.svm import SVC

from .dataset import EXTRAS
from .errors import EncodingError, ModelError
from .features import EditDistanceClassifier, PhaseCounts, PhaseHistogram, pad_grammars
from .records import Annotation

__all__ = [
    "make_behavior_model",
    "make_outcome_model",
    "make_kind_model",
    "window_features",
    "BehaviorTracker",
    "OutcomeScorer",
    "RollingClassifier",
    "sigmoid",
]


def make_behavior_model(extra_weight: float = 0.3) -> EditDistanceClassifier:
    """Behavior of a segment grammar whose rows start with the ``EXTRAS`` columns."""
    return EditDistanceClassifier(n_neighbors=1, normalize=True, n_extra=len(EXTRAS), extra_weight=extra_weight)


def make_outcome_model(base: int = 19, n_phases: int = 8, C: float = 0.1) -> Pipeline:
    """Outcome of a whole-run grammar (rows without extras): phase profile, scaling, linear SVM."""
    return make_pipeline(
        PhaseHistogram(n_phases=n_phases, n_symbols=base),
        StandardScaler(),
        SVC(kernel="linear", C=C, class_weight="balanced"),
    )


def make_kind_model(base: int = 19, n_phases: int = 4, C: float = 1.0) -> Pipeline:
    """Failure kind of a failed run's grammar: the same profile, a one-vs-one linear SVM."""
    return make_pipeline(PhaseHistogram(n_phases=n_phases, n_symbols=base), StandardScaler(), SVC(kernel="linear", C=C))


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
        return state


def window_features(symbols: np.ndarray, times_s: np.ndarray, base: int, window: int) -> np.ndarray:
    """Per-symbol features for online behavior: the last ``window`` symbols' frequencies, path so far
    (symbols), and seconds since the first symbol. Row k uses symbols ``0..k`` only."""
    n = len(symbols)
    onehot = np.zeros((n + 1, base))
    onehot[np.arange(1, n + 1), np.clip(symbols, 0, base - 1)] = 1.0
    cum = np.cumsum(onehot, axis=0)
    lo = np.maximum(np.arange(1, n + 1) - window, 0)
    hist = (cum[1:] - cum[lo]) / np.minimum(np.arange(1, n + 1), window)[:, None]
    t = np.asarray(times_s, float)
    return np.c_[hist, np.log1p(np.arange(n)), np.log1p(np.maximum(t - (t[0] if n else 0.0), 0.0))]


class BehaviorTracker(_LinearCache):
    """Online behavior from the grammar alone: window classifier + left-to-right HMM filter.

    The task's behaviors happen in a fixed order (approach, rotation, insertion, mating); a
    behavior may last no symbol at all (the HIRO logger's one-sample rotations), so the model
    may also skip one state. Stay probabilities come from the mean segment lengths in training.

    Parameters
    ----------
    base : int
        Alphabet size.
    window : int
        Symbols in the sliding window.
    C : float
        Inverse regularisation of the window classifier (logistic regression).
    """

    def __init__(self, base: int = 19, window: int = 12, C: float = 1.0):
        self.base = base
        self.window = window
        self.C = C

    def fit(
        self, sequences: Sequence[tuple[np.ndarray, np.ndarray]], labels: Sequence[np.ndarray], order: Sequence[str]
    ):
        """``sequences``: (symbols, times in s) per run; ``labels``: the true behavior of every symbol."""
        X = np.concatenate([window_features(s, t, self.base, self.window) for s, t in sequences])
        y = np.concatenate([np.asarray(lab) for lab in labels])
        self.states_ = [b for b in order if b in set(y.tolist())]
        self.clf_ = make_pipeline(StandardScaler(), LogisticRegression(C=self.C, max_iter=5000))
        self.clf_.fit(X, y)
        self.__dict__.pop("_linear_cache", None)
        cls = list(self.clf_.classes_)
        self._cols = np.array([cls.index(b) for b in self.states_])
        prior = np.array([(y == b).mean() for b in self.states_])
        self.prior_ = prior / prior.sum()
        k = len(self.states_)
        lengths = {b: [] for b in self.states_}
        for lab in labels:
            lab = list(lab)
            i = 0
            while i < len(lab):
                j = i
                while j < len(lab) and lab[j] == lab[i]:
                    j += 1
                lengths[lab[i]].append(j - i)
                i = j
        A = np.zeros((k, k))
        for i, b in enumerate(self.states_):
            mean_len = max(np.mean(lengths[b]) if lengths[b] else 1.0, 1.0)
            leave = 1.0 / mean_len if i < k - 1 else 0.0
            A[i, i] = 1.0 - leave
            if i + 1 < k:
                A[i, i + 1] = leave * (0.8 if i + 2 < k else 1.0)
            if i + 2 < k:
                A[i, i + 2] = leave * 0.2
        self.transitions_ = A
        self.start_ = np.eye(k)[0]
        return self

    def emissions(self, feats: np.ndarray) -> np.ndarray:
        """Scaled likelihoods p(state | x) / p(state), shape (n, states)."""
        mean, scale, coef, intercept = self._linear(self.clf_)
        z = ((feats - mean) / scale) @ coef.T + intercept
        z = np.exp(z - z.max(axis=1, keepdims=True))
        p = (z / z.sum(axis=1, keepdims=True))[:, self._cols]
        return np.maximum(p, 1e-9) / self.prior_

    def filter(self, emissions: np.ndarray, alpha: np.ndarray | None = None) -> np.ndarray:
        """Forward filtering: posterior over states after each symbol, shape (n, states)."""
        out = np.empty_like(emissions)
        a = self.start_ if alpha is None else alpha
        for k, e in enumerate(emissions):
            a = (a @ self.transitions_) * e if (alpha is not None or k > 0) else self.start_ * e
            a = a / a.sum()
            out[k] = a
        return out


@dataclass
class OutcomeScorer(_LinearCache):
    """Outcome score of a grammar prefix: P(failure) from a model trained on prefixes.

    ``threshold`` is the score above which a run is flagged as failing.
    """

    model: Pipeline
    threshold: float = 0.5
    min_symbols: int = 20

    def score(self, prefix: np.ndarray) -> float:
        """P(failure) of a grammar prefix (1D int array)."""
        if prefix.size < self.min_symbols:
            return 0.0
        return self.score_features(self.model[0].transform(pad_grammars([prefix]))[0])

    def score_features(self, features: np.ndarray) -> float:
        """P(failure) from the first step's output for one prefix (shape (n_features,))."""
        mean, scale, coef, intercept = self._linear(self.model, start=1)
        z = float(((features - mean) / scale) @ coef[0] + intercept[0])
        p_last = sigmoid(z)
        return p_last if self.model.classes_[-1] == "failure" else 1.0 - p_last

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
    """Streaming behavior and outcome: ``push(symbols, t_ns)`` after symbols arrive, ``flush()`` at the end.

    ``push`` takes one symbol (ints) or a chunk (1D arrays) and returns one ``Annotation`` per
    symbol; any chunking gives the same annotations, bit for bit. Memory per run is bounded by
    ``max_symbols`` (the grammar so far, kept for the outcome) and the window; the transition
    stream is never used. ``flush`` returns the final annotation, whose outcome is the whole-run
    model's prediction, and resets the state for the next run. ``annotate`` is the batch function:
    one push of every symbol, then flush.

    Parameters
    ----------
    tracker : BehaviorTracker (fitted)
    outcome_model : classifier of whole-run grammars (fitted), classes "success"/"failure"
    scorer : OutcomeScorer
    score_every : int
        Recompute the outcome score every this many symbols (it is kept in between).
    max_symbols : int
        Longest grammar kept; beyond it the oldest half is decimated (every other symbol).
    """

    def __init__(
        self,
        tracker: BehaviorTracker,
        outcome_model,
        scorer: OutcomeScorer,
        *,
        score_every: int = 4,
        max_symbols: int = 200_000,
    ):
        self.tracker = tracker
        self.outcome_model = outcome_model
        self.scorer = scorer
        self.score_every = score_every
        self.max_symbols = max_symbols
        self._reset()

    @classmethod
    def from_models(cls, models: dict, **kwargs) -> RollingClassifier:
        """From fitted task models by name (``"behavior"`` gives the tracker, ``"outcome"`` the
        whole-run model and the prefix scorer), as ``load_models`` or ``fit_task`` return them."""
        missing = [t for t in ("behavior", "outcome") if t not in models]
        if missing:
            raise ModelError(
                f"the rolling classifier needs a behavior and an outcome model; missing: {', '.join(missing)}"
            )
        b, o = models["behavior"], models["outcome"]
        return cls(b.tracker, o.estimator, o.scorer, **kwargs)

    @property
    def behaviors(self) -> list[str]:
        """The behavior names the tracker knows, in its state order."""
        return list(self.tracker.states_)

    def _reset(self) -> None:
        self._symbols: list[int] = []
        self._window: deque[int] = deque(maxlen=self.tracker.window)
        self._counts = np.zeros(self.tracker.base)
        self._t0: int | None = None
        self._t_last: int | None = None
        self._alpha: np.ndarray | None = None
        self._score = 0.0
        self._n = 0
        self._phases = self.scorer.phase_counts()
        self._feats = np.zeros((1, self.tracker.base + 2))
        self._last: Annotation | None = None

    def _features(self, symbol: int, t_ns: int) -> np.ndarray:
        if len(self._window) == self._window.maxlen:
            self._counts[self._window[0]] -= 1
        self._window.append(symbol)
        self._counts[symbol] += 1
        t = (t_ns - self._t0) / 1e9
        f = self._feats
        np.divide(self._counts, len(self._window), out=f[0, :-2])
        f[0, -2], f[0, -1] = math.log1p(self._n), math.log1p(max(t, 0.0))
        return f

    def _chunk_features(self, s: np.ndarray, t_ns: np.ndarray) -> np.ndarray:
        """The rows ``_features`` would give for each symbol of a chunk, computed at once."""
        prev = np.fromiter(self._window, dtype=np.int64, count=len(self._window))
        ext = np.concatenate([prev, s])
        w, base = self.tracker.window, self.tracker.base
        onehot = np.zeros((ext.size + 1, base))
        onehot[np.arange(1, ext.size + 1), ext] = 1.0
        cum = np.cumsum(onehot, axis=0)
        hi = np.arange(prev.size + 1, ext.size + 1)
        lo = np.maximum(hi - w, 0)
        hist = (cum[hi] - cum[lo]) / np.minimum(self._n + np.arange(1, s.size + 1), w)[:, None]
        t = ((t_ns - self._t0) / 1e9).tolist()
        log_n = [math.log1p(self._n + k) for k in range(s.size)]  # math, not numpy: the scalar path's bits
        return np.c_[hist, log_n, [math.log1p(max(v, 0.0)) for v in t]]

    def push(self, symbols, t_ns) -> list[Annotation]:
        """Annotate after one symbol (an int of the DCC alphabet) completed at ``t_ns`` (int ns), or
        after each symbol of a chunk (1D arrays of symbols and times)."""
        if np.ndim(symbols) == 0:
            s_arr = np.array([int(symbols)], dtype=np.int64)
            t_arr = np.array([int(t_ns)], dtype=np.int64)
        else:
            s_arr = np.asarray(symbols, dtype=np.int64).reshape(-1)
            t_arr = np.asarray(t_ns, dtype=np.int64).reshape(-1)
            if s_arr.shape != t_arr.shape:
                raise EncodingError(f"push expects as many times as symbols, not {t_arr.shape} and {s_arr.shape}")
        if not s_arr.size:
            return []
        if s_arr.min() < 0 or s_arr.max() >= self.tracker.base:
            raise EncodingError(f"symbols must lie in 0..{self.tracker.base - 1} (the model's alphabet)")
        if self._t0 is None:
            self._t0 = int(t_arr[0])
        if s_arr.size == 1:
            emissions = self.tracker.emissions(self._features(int(s_arr[0]), int(t_arr[0])))
        else:  # features at once; emissions row by row, so any chunking gives the same bits
            feats = self._chunk_features(s_arr, t_arr)
            emissions = np.concatenate([self.tracker.emissions(feats[k : k + 1]) for k in range(s_arr.size)])
            for sym in s_arr[max(0, s_arr.size - self.tracker.window) :].tolist():
                if len(self._window) == self._window.maxlen:
                    self._counts[self._window[0]] -= 1
                self._window.append(sym)
                self._counts[sym] += 1
        alphas = self.tracker.filter(emissions, self._alpha)
        out = []
        for k, (sym, t) in enumerate(zip(s_arr.tolist(), t_arr.tolist(), strict=True)):
            self._alpha = alphas[k]
            self._add_symbol(sym)
            out.append(self._annotation(t, self._score))
        self._t_last = int(t_arr[-1])
        self._last = out[-1]
        return out

    def predict_one(self) -> Annotation | None:
        """The latest annotation of the run (None before its first symbol)."""
        return self._last

    def _add_symbol(self, symbol: int) -> None:
        self._symbols.append(symbol)
        self._phases.push(symbol)
        if len(self._symbols) > self.max_symbols:
            half = len(self._symbols) // 2
            self._symbols = self._symbols[:half:2] + self._symbols[half:]
            self._phases.flush()
            for s in self._symbols:
                self._phases.push(s)
        self._n += 1
        if self._n % self.score_every == 0 and len(self._symbols) >= self.scorer.min_symbols:
            self._score = self.scorer.score_features(self._phases.profile())

    def _annotation(self, t_ns: int, score: float, outcome: str | None = None, final: bool = False) -> Annotation:
        states = self.tracker.states_
        alpha = self._alpha if self._alpha is not None else self.tracker.start_
        return Annotation(
            t_ns=int(t_ns),
            behavior=states[int(np.argmax(alpha))],
            behavior_scores={b: float(p) for b, p in zip(states, alpha, strict=True)},
            outcome=outcome or ("failure" if score >= self.scorer.threshold else "success"),
            outcome_score=float(score),
            final=final,
        )

    def final(self, t_ns: int | None = None) -> Annotation | None:
        """The run's outcome from the whole-run model, at ``t_ns`` (default: the last symbol's
        time), without ending the run; None before any symbol when no time is given."""
        t = self._t_last if t_ns is None else t_ns
        if t is None:
            return None
        g = np.asarray(self._symbols)
        if g.size == 0:
            return self._annotation(t, 0.0, "success", final=True)
        X = pad_grammars([g])
        pred = str(self.outcome_model.predict(X)[0])
        z = float(self.outcome_model.decision_function(X)[0])
        p_fail = sigmoid(z if list(self.outcome_model.classes_)[-1] == "failure" else -z)
        return self._annotation(t, p_fail, pred, final=True)

    def flush(self, t_ns: int | None = None) -> list[Annotation]:
        """End the run: the final annotation (none if nothing was pushed and no time is given);
        the state is reset for the next run."""
        out = self.final(t_ns)
        self._reset()
        return [] if out is None else [out]

    def annotate(self, symbols, t_ns, end_ns: int | None = None) -> list[Annotation]:
        """The batch function: an annotation per symbol, then the final one (one push, then flush)."""
        return [*self.push(symbols, t_ns), *self.flush(end_ns)]
