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
from .features import EditDistanceClassifier, PhaseCounts, PhaseHistogram, pad_grammars

__all__ = [
    "make_behavior_model",
    "make_outcome_model",
    "make_kind_model",
    "window_features",
    "BehaviorTracker",
    "OutcomeScorer",
    "RollingClassifier",
    "Annotation",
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
        p_last = 1.0 / (1.0 + math.exp(-z)) if z > -700 else 0.0
        return p_last if self.model.classes_[-1] == "failure" else 1.0 - p_last

    def phase_counts(self) -> PhaseCounts:
        """The incremental equivalent of the first step (a plain ``PhaseHistogram``), for streaming."""
        first = self.model[0]
        if type(first) is not PhaseHistogram or first.n_extra != 0:
            raise ValueError(f"the prefix model must start with a PhaseHistogram without extras, not {first!r}")
        return PhaseCounts(first.n_phases, first.n_symbols)


class Annotation(dict):
    """What the rolling classifier says after a symbol: behavior, behavior_scores, outcome, outcome_score."""


class RollingClassifier:
    """Streaming behavior and outcome: ``push(symbol, t_ns)`` after every symbol, ``flush()`` at the end.

    Memory per run is bounded by ``max_symbols`` (the grammar so far, kept for the outcome) and the
    window; the transition stream is never used. ``flush`` returns the final annotation, whose
    outcome is the whole-run model's prediction, and resets the state for the next run.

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
        score_every: int = 4,
        max_symbols: int = 200_000,
    ):
        self.tracker = tracker
        self.outcome_model = outcome_model
        self.scorer = scorer
        self.score_every = score_every
        self.max_symbols = max_symbols
        self._reset()

    def _reset(self) -> None:
        self._symbols: list[int] = []
        self._window: deque[int] = deque(maxlen=self.tracker.window)
        self._counts = np.zeros(self.tracker.base)
        self._t0: int | None = None
        self._alpha: np.ndarray | None = None
        self._score = 0.0
        self._n = 0
        self._last: Annotation | None = None
        self._phases = self.scorer.phase_counts()
        self._feats = np.zeros((1, self.tracker.base + 2))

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

    def push(self, symbol: int, t_ns: int) -> Annotation:
        """Annotate after one symbol (an int of the DCC alphabet) completed at ``t_ns``."""
        symbol = int(symbol)
        if not 0 <= symbol < self.tracker.base:
            raise ValueError(f"symbol {symbol} is outside the alphabet of {self.tracker.base}")
        if self._t0 is None:
            self._t0 = int(t_ns)
        e = self.tracker.emissions(self._features(symbol, int(t_ns)))
        self._alpha = self.tracker.filter(e, self._alpha)[-1]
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
        self._last = self._annotation(self._score)
        return self._last

    def _annotation(self, score: float, outcome: str | None = None) -> Annotation:
        states = self.tracker.states_
        alpha = self._alpha if self._alpha is not None else self.tracker.start_
        return Annotation(
            behavior=states[int(np.argmax(alpha))],
            behavior_scores={b: float(p) for b, p in zip(states, alpha, strict=True)},
            outcome=outcome or ("failure" if score >= self.scorer.threshold else "success"),
            outcome_score=float(score),
        )

    def predict_one(self) -> Annotation | None:
        """The latest annotation (None before the first symbol)."""
        return self._last

    def final(self) -> Annotation:
        """The run's outcome from the whole-run model (without ending the run)."""
        g = np.asarray(self._symbols)
        if g.size == 0:
            return self._annotation(0.0, "success")
        pred = str(self.outcome_model.predict(pad_grammars([g]))[0])
        score = float(self.outcome_model.decision_function(pad_grammars([g]))[0])
        cls = list(self.outcome_model.classes_)
        p_fail = 1.0 / (1.0 + np.exp(-score if cls[-1] == "failure" else score))
        return self._annotation(p_fail, pred)

    def flush(self) -> Annotation:
        """End the run: the final annotation; the state is reset for the next run."""
        out = self.final()
        self._reset()
        return out
