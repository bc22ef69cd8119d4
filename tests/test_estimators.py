"""scikit-learn conventions for pagstream's estimators, and hygiene of the evaluation."""

import numpy as np
import pytest
from sklearn.base import BaseEstimator, ClassifierMixin, clone
from sklearn.model_selection import GridSearchCV, StratifiedKFold
from sklearn.pipeline import make_pipeline
from sklearn.preprocessing import StandardScaler
from sklearn.svm import SVC
from sklearn.utils.estimator_checks import parametrize_with_checks

from pagstream.analyzers.evaluate import PrecomputedBehaviorKnn, _estimator_scores
from pagstream.features import (
    EditDistanceClassifier,
    NgramHistogram,
    PhaseHistogram,
    SymbolAligner,
    edit_distances,
    pad_grammars,
)

WIDTH = "grammar rows are padded to any width: transform/predict accept other widths on purpose"
SYMBOLS = "inputs are symbol grammars (rounded to ints, 0 = padding), not continuous features"
EXPECTED = {
    "check_n_features_in_after_fitting": WIDTH,
    "check_transformer_general": WIDTH,
    "check_classifiers_train": SYMBOLS,
}


def expected_failures(est):
    return {k: v for k, v in EXPECTED.items() if k != "check_classifiers_train" or isinstance(est, ClassifierMixin)}


@parametrize_with_checks(
    [SymbolAligner(), SymbolAligner("interp"), NgramHistogram(), PhaseHistogram(), EditDistanceClassifier()],
    expected_failed_checks=expected_failures,
)
def test_sklearn_estimator_checks(estimator, check):
    check(estimator)


def test_pipeline_clone_and_grid_search_work():
    rng = np.random.default_rng(0)
    a = [rng.choice([1, 1, 1, 7], size=rng.integers(20, 60)) for _ in range(30)]
    b = [rng.choice([1, 8, 8, 9], size=rng.integers(20, 60)) for _ in range(30)]
    X, y = pad_grammars(a + b), np.array(["a"] * 30 + ["b"] * 30)
    pipe = make_pipeline(NgramHistogram((1, 2)), StandardScaler(), SVC(kernel="linear"))
    search = GridSearchCV(pipe, {"svc__C": [0.1, 1.0]}, cv=3).fit(X, y)
    assert search.best_score_ > 0.95
    assert clone(EditDistanceClassifier(n_neighbors=3)).get_params()["n_neighbors"] == 3
    assert (EditDistanceClassifier().fit(X, y).predict(X) == y).all()


def test_alignments_cut_and_interp():
    X = pad_grammars([np.array([1, 2, 3, 4, 5, 6]), np.array([7, 8, 9])])
    cut = SymbolAligner("cut").fit(X)
    assert cut.length_ == 3 and cut.transform(X).tolist() == [[1, 2, 3], [7, 8, 9]]
    interp = SymbolAligner("interp", length=3).fit(X)
    assert interp.transform(X).tolist() == [[2, 4, 6], [7, 8, 9]]  # the symbol mid-way along each third


def test_phase_histogram_ignores_length_but_not_order():
    s = np.array([1] * 30 + [7] * 10)
    X = pad_grammars([s, np.repeat(s, 3), s[::-1]])
    f = PhaseHistogram(n_phases=4, n_symbols=19).fit(X).transform(X)
    assert np.allclose(f[0], f[1]), "three times as long, same motion: same profile"
    assert not np.allclose(f[0], f[2])


class FitRecorder(ClassifierMixin, BaseEstimator):
    """Remembers the rows it was fitted on (an ordinary estimator, for the leakage test)."""

    seen: list = []

    def fit(self, X, y):
        FitRecorder.seen.append(set(map(tuple, np.asarray(X).tolist())))
        self.classes_ = np.unique(y)
        self.majority_ = self.classes_[0]
        return self

    def predict(self, X):
        return np.full(len(X), self.majority_)


def test_cross_validation_never_fits_on_test_rows():
    X = np.arange(60, dtype=float).reshape(30, 2)
    y = np.array(["a", "b"] * 15)
    FitRecorder.seen = []
    _estimator_scores(FitRecorder(), X, y, ks=[3], repeats=1, nested=False)
    assert len(FitRecorder.seen) == 3
    rows = [set(map(tuple, X.tolist()))]
    for fitted in FitRecorder.seen:
        assert len(fitted) == 20 and fitted < rows[0]
    assert set.union(*[rows[0] - f for f in FitRecorder.seen]) == rows[0], "every row is a test row once"


def test_nested_selection_does_not_see_the_test_fold(bundled):
    """Poisoning the test fold's labels must change nothing that is chosen or predicted."""
    from pagstream.analyzers.evaluate import load_labelled
    from pagstream.dataset import feature_matrix, task_samples

    runs = load_labelled(bundled[:16])
    X, y, _ = feature_matrix(task_samples(runs, "behavior"), extras=True)
    knn = PrecomputedBehaviorKnn(X)
    tr, te = next(StratifiedKFold(3, shuffle=True, random_state=1).split(X, y))
    pred, w = knn.fit_predict(tr, te, y)
    poisoned = y.copy()
    poisoned[te] = np.roll(poisoned[te], 1)
    pred2, w2 = knn.fit_predict(tr, te, poisoned)
    assert w == w2 and (pred == pred2).all()
    # and the precomputed path is the estimator's own maths
    est = EditDistanceClassifier(1, n_extra=3, extra_weight=w).fit(X[tr], y[tr])
    assert (est.predict(X[te]) == pred).all()


def test_edit_distance_matches_the_textbook_recurrence():
    def lev(a, b):
        d = np.zeros((len(a) + 1, len(b) + 1), int)
        d[:, 0], d[0, :] = range(len(a) + 1), range(len(b) + 1)
        for i in range(1, len(a) + 1):
            for j in range(1, len(b) + 1):
                d[i, j] = min(d[i - 1, j] + 1, d[i, j - 1] + 1, d[i - 1, j - 1] + (a[i - 1] != b[j - 1]))
        return d[-1, -1]

    rng = np.random.default_rng(1)
    seqs = [rng.integers(1, 5, rng.integers(0, 25)) for _ in range(24)]
    got = edit_distances(seqs[:12], seqs[12:], normalize=False)
    assert got.tolist() == [[lev(a, b) for b in seqs[12:]] for a in seqs[:12]]


@pytest.mark.parametrize("bad", [{"alignment": "bogus"}])
def test_bad_parameters_raise_at_fit(bad):
    with pytest.raises(ValueError):
        SymbolAligner(**bad).fit(np.ones((3, 4)))
