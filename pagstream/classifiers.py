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
from .errors import EncodingError, InputError, ModelError
from .features import EditDistanceClassifier, PhaseCounts, PhaseHistogram, pad_grammars
from .records import Annotation

__all__ = [
    "make_behavior_model",
    "make_outcome_model",
    "make_kind_model",
    "window_features",
    "WindowFeatures",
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


class WindowFeatures:
    """Per-symbol features for online behavior, as symbols arrive: the symbol frequencies of the
    last ``window`` symbols, of the last ``4 * window``, and of the whole run so far, then
    log(1 + symbols so far) (path, in unit steps) and log(1 + seconds since the first symbol).

    ``push(symbol, t_ns)`` gives one row (scalar arithmetic), ``chunk(symbols, t_ns)`` a row per
    symbol (array arithmetic); both give the same bits, so any chunking of a run gives the same
    features, and training (``window_features``) sees exactly what the live classifier sees.
    """

    def __init__(self, base: int, window: int):
        self.base, self.window, self.long = int(base), int(window), 4 * int(window)
        self._recent: deque[int] = deque(maxlen=self.long)
        self._short = np.zeros(self.base)
        self._wide = np.zeros(self.base)
        self._all = np.zeros(self.base)
        self._n = 0
        self._t0: int | None = None
        self._row = np.zeros((1, self.width))

    @property
    def width(self) -> int:
        return 3 * self.base + 2

    def push(self, symbol: int, t_ns: int) -> np.ndarray:
        """The row (shape (1, width)) after one more symbol; a view, overwritten by the next push."""
        r, w, b = self._recent, self.window, self.base
        if self._t0 is None:
            self._t0 = int(t_ns)
        if len(r) == r.maxlen:
            self._wide[r[0]] -= 1
        r.append(symbol)
        self._wide[symbol] += 1
        if len(r) > w:
            self._short[r[-w - 1]] -= 1
        self._short[symbol] += 1
        self._all[symbol] += 1
        self._n += 1
        n, f = self._n, self._row
        np.divide(self._short, min(n, w), out=f[0, :b])
        np.divide(self._wide, min(n, self.long), out=f[0, b : 2 * b])
        np.divide(self._all, n, out=f[0, 2 * b : 3 * b])
        f[0, -2], f[0, -1] = math.log1p(n - 1), math.log1p(max((int(t_ns) - self._t0) / 1e9, 0.0))
        return f

    def chunk(self, symbols: np.ndarray, t_ns: np.ndarray) -> np.ndarray:
        """A row per symbol (shape (n, width)), as ``push`` would give them one by one."""
        s = np.asarray(symbols, dtype=np.int64)
        if not s.size:
            return np.zeros((0, self.width))
        if self._t0 is None:
            self._t0 = int(t_ns[0])
        b, w, L, n0 = self.base, self.window, self.long, self._n
        prev = np.fromiter(self._recent, dtype=np.int64, count=len(self._recent))
        ext = np.concatenate([prev, s])
        onehot = np.zeros((ext.size + 1, b))
        onehot[np.arange(1, ext.size + 1), ext] = 1.0
        cum = np.cumsum(onehot, axis=0)
        hi = np.arange(prev.size + 1, ext.size + 1)
        seen = n0 + np.arange(1, s.size + 1)
        short = (cum[hi] - cum[np.maximum(hi - w, 0)]) / np.minimum(seen, w)[:, None]
        wide = (cum[hi] - cum[np.maximum(hi - L, 0)]) / np.minimum(seen, L)[:, None]
        whole = (self._all + (cum[hi] - cum[prev.size])) / seen[:, None]
        t = [math.log1p(max((v - self._t0) / 1e9, 0.0)) for v in np.asarray(t_ns, dtype=np.int64).tolist()]
        rows = np.c_[short, wide, whole, [math.log1p(n0 + k) for k in range(s.size)], t]  # math: push's bits
        self._recent.extend(s[-L:].tolist())
        recent = np.fromiter(self._recent, dtype=np.int64, count=len(self._recent))
        self._wide = np.bincount(recent, minlength=b).astype(float)
        self._short = np.bincount(recent[-w:], minlength=b).astype(float)
        self._all += np.bincount(s, minlength=b)
        self._n += s.size
        return rows


def window_features(symbols: np.ndarray, t_ns: np.ndarray, base: int, window: int) -> np.ndarray:
    """``WindowFeatures`` rows of a whole grammar (symbol times in int ns). Row k uses symbols 0..k only."""
    return WindowFeatures(base, window).chunk(np.clip(np.asarray(symbols), 0, base - 1), t_ns)


class BehaviorTracker(_LinearCache):
    """Online behavior from the grammar alone: a window classifier filtered by a hidden Markov model.

    The states are the task's behaviors, named as in the training transitions; which behavior
    follows which, and how long each lasts, is learned from the training runs (symbol-level
    transition counts, with a small floor ``smoothing`` for what was never seen), so any number of
    behaviors, any order, repeats and cycles work. A behavior that lasted no symbol in a run (the
    HIRO logger's one-sample rotations) shows up as its neighbours following each other directly.

    Parameters
    ----------
    base : int
        Alphabet size.
    window : int
        Symbols in the sliding window.
    C : float
        Inverse regularisation of the window classifier (logistic regression).
    smoothing : float
        Probability mass of every transition never seen in training (relative to a row's counts).
    features : {"auto", "compact", "full"}
        Window features the classifier uses (see ``_columns``); ``auto`` chooses on the training runs.
    """

    def __init__(
        self, base: int = 19, window: int = 12, C: float = 1.0, smoothing: float = 1e-4, features: str = "auto"
    ):
        self.base = base
        self.window = window
        self.C = C
        self.smoothing = smoothing
        self.features = features

    def _columns(self, name: str) -> np.ndarray:
        """``WindowFeatures`` columns of a feature set: ``compact`` (the last ``window`` symbols'
        frequencies, symbols and seconds so far) or ``full`` (all of them)."""
        b = self.base
        if name == "compact":
            return np.r_[np.arange(b), [3 * b, 3 * b + 1]]
        if name == "full":
            return np.arange(3 * b + 2)
        raise InputError(f"features must be 'auto', 'compact' or 'full', not {name!r}")

    def fit(self, sequences: Sequence[tuple[np.ndarray, np.ndarray]], labels: Sequence[np.ndarray]):
        """``sequences``: (symbols, their times in int ns) per run; ``labels``: the true behavior of
        every symbol (``""`` before the first transition: not learned from). With ``features="auto"``
        the feature set is the one that tracks held-out training runs best (3 folds over runs): few
        runs favour the compact set, many the full one."""
        pairs = [(seq, np.asarray(lab)) for seq, lab in zip(sequences, labels, strict=True) if len(lab)]
        runs = [
            (window_features(s, t, self.base, self.window)[lab != ""], lab[lab != ""]) for (s, t), lab in pairs
        ]  # before the first transition: unknown, not learned from
        runs = [(X, lab) for X, lab in runs if len(lab)]
        if not runs:
            raise InputError("no run has both symbols and transitions to learn behaviors from")
        states: list[str] = []
        for _, lab in runs:
            states += [b for b in dict.fromkeys(lab.tolist()) if b not in states]
        chosen = self.features
        if chosen == "auto":
            chosen = "full"
            if len(states) > 1 and len(runs) >= 6:
                scores = {name: self._held_out_accuracy(runs, states, name) for name in ("compact", "full")}
                chosen = "compact" if scores["compact"] >= scores["full"] else "full"
        self.features_ = chosen
        self._fit_runs(runs, states, self._columns(chosen))
        return self

    def _held_out_accuracy(self, runs, states: list[str], name: str) -> float:
        """Symbol-level accuracy of the filtered behavior on held-out runs (3 folds over runs)."""
        hits = total = 0
        for fold in range(3):
            train = [r for i, r in enumerate(runs) if i % 3 != fold]
            test = [r for i, r in enumerate(runs) if i % 3 == fold]
            if not {b for _, lab in train for b in lab.tolist()} >= set(states):
                continue
            probe = BehaviorTracker(self.base, self.window, self.C, self.smoothing, name)
            probe._fit_runs(train, states, probe._columns(name))
            for X, lab in test:
                post = probe.filter(probe.emissions(X))
                hits += int((np.array(states)[post.argmax(axis=1)] == lab).sum())
                total += lab.size
        return hits / total if total else 0.0

    def _fit_runs(self, runs, states: list[str], columns: np.ndarray) -> None:
        """The window classifier on ``columns`` of the runs' features, and the learned HMM."""
        self.states_ = list(states)
        self.columns_ = columns
        y = np.concatenate([lab for _, lab in runs])
        self.clf_ = None
        if len(states) > 1:
            X = np.concatenate([X[:, columns] for X, _ in runs])
            self.clf_ = make_pipeline(StandardScaler(), LogisticRegression(C=self.C, max_iter=5000)).fit(X, y)
            cls = list(self.clf_.classes_)
            self._cols = np.array([cls.index(b) for b in states])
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
        start = first + self.smoothing * max(first.sum(), 1.0)
        self.start_ = start / start.sum()

    @property
    def first_behavior(self) -> str:
        """What the tracker says before the first symbol: its most likely first behavior (learned)."""
        return self.states_[int(np.argmax(self.start_))]

    def emissions(self, feats: np.ndarray) -> np.ndarray:
        """Scaled likelihoods p(state | x) / p(state), shape (n, states)."""
        if self.clf_ is None:  # one behavior: nothing to tell apart
            return np.ones((feats.shape[0], 1))
        mean, scale, coef, intercept = self._linear(self.clf_)
        z = ((feats[:, self.columns_] - mean) / scale) @ coef.T + intercept
        if z.shape[1] == 1:  # two behaviors: a binary model's one logit is class 1's against class 0's
            z = np.concatenate([np.zeros_like(z), z], axis=1)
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
    one push of every symbol, then flush. Either part may be absent: without a tracker the
    annotations carry no behavior (``""``, no scores), without an outcome model no outcome (``""``).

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
        self._symbols: list[int] = []
        self._window = WindowFeatures(self.base, self.tracker.window) if self.tracker is not None else None
        self._t0: int | None = None
        self._t_last: int | None = None
        self._alpha: np.ndarray | None = None
        self._score = 0.0
        self._n = 0
        self._phases = self.scorer.phase_counts() if self.scorer is not None else None
        self._last: Annotation | None = None

    def _behavior_posteriors(self, s_arr: np.ndarray, t_arr: np.ndarray) -> np.ndarray | None:
        """The tracker's posterior after each symbol of a chunk (None without a tracker)."""
        if self.tracker is None:
            return None
        if s_arr.size == 1:
            emissions = self.tracker.emissions(self._window.push(int(s_arr[0]), int(t_arr[0])))
        else:  # features at once; emissions row by row, so any chunking gives the same bits
            feats = self._window.chunk(s_arr, t_arr)
            emissions = np.concatenate([self.tracker.emissions(feats[k : k + 1]) for k in range(s_arr.size)])
        return self.tracker.filter(emissions, self._alpha)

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
        if s_arr.min() < 0 or s_arr.max() >= self.base:
            raise EncodingError(f"symbols must lie in 0..{self.base - 1} (the model's alphabet)")
        if self._t0 is None:
            self._t0 = int(t_arr[0])
        alphas = self._behavior_posteriors(s_arr, t_arr)
        out = []
        for k, (sym, t) in enumerate(zip(s_arr.tolist(), t_arr.tolist(), strict=True)):
            if alphas is not None:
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
        self._n += 1
        if self.scorer is None:
            return
        self._symbols.append(symbol)
        self._phases.push(symbol)
        if len(self._symbols) > self.max_symbols:
            half = len(self._symbols) // 2
            self._symbols = self._symbols[:half:2] + self._symbols[half:]
            self._phases.flush()
            for s in self._symbols:
                self._phases.push(s)
        if self._n % self.score_every == 0 and len(self._symbols) >= self.scorer.min_symbols:
            self._score = self.scorer.score_features(self._phases.profile())

    def _annotation(self, t_ns: int, score: float, outcome: str | None = None, final: bool = False) -> Annotation:
        behavior, scores = "", {}
        if self.tracker is not None:
            states = self.tracker.states_
            alpha = self._alpha if self._alpha is not None else self.tracker.start_
            behavior = states[int(np.argmax(alpha))]
            scores = {b: float(p) for b, p in zip(states, alpha, strict=True)}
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
