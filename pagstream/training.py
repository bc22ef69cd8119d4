"""Fitting pagstream's models from labelled runs (pure: runs in, fitted estimators out)."""

from __future__ import annotations

import dataclasses
import hashlib
import warnings
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from sklearn.dummy import DummyClassifier
from sklearn.exceptions import ConvergenceWarning, FitFailedWarning
from sklearn.linear_model import LogisticRegression
from sklearn.model_selection import GridSearchCV, KFold, StratifiedKFold
from sklearn.pipeline import make_pipeline
from sklearn.preprocessing import StandardScaler

from .classifiers import BehaviorTracker, OutcomeScorer, make_outcome_model, make_segment_model
from .dataset import TASKS, LabelledRun, feature_matrix, task_samples
from .errors import InputError
from .features import PhaseHistogram, pad_grammars
from .progress import bar
from .run import behavior_at
from .task import FEW_RUNS, Task, choose_max_speed, no_symbols_reason

__all__ = [
    "TaskModel",
    "fit_task",
    "fit_kind",
    "expected_fit_warnings",
    "data_hash",
    "prefix_scores",
    "cv_splitter",
    "GRIDS",
    "RunAugmenter",
]

GRIDS: dict[str, dict[str, list]] = {
    "behavior": {"extra_weight": [0.0, 0.1, 0.3, 1.0, 3.0]},  # the edit-distance 1-NN (evaluate's protocol)
    "segment": {"phasehistogram__n_phases": [1, 2, 4]},  # the behavior model train makes
    "outcome": {"svc__C": [0.01, 0.1, 1.0]},
}
_GRID_OF = {"behavior": "segment", "outcome": "outcome"}
_needs = {
    "behavior": "needs /pag/<robot>/transition messages",
    "outcome": "needs each run's outcome: a /pag/<robot>/outcome message or pag.run metadata",
    "kind": "needs failed runs with a kind",
}
PREFIX_FRACTIONS = tuple(np.linspace(0.1, 1.0, 10).round(2))
SCORE_EVERY = 4


@dataclass
class TaskModel:
    """A fitted model of one task and what it needs to be used on new data."""

    task: str
    encoder: str
    base: int
    step: float
    estimator: Any  # segment behavior / whole-run outcome / failure kind classifier
    classes: list[str]
    extras: bool
    params: dict[str, Any] = field(default_factory=dict)
    tracker: BehaviorTracker | None = None  # behavior: the online tracker
    scorer: OutcomeScorer | None = None  # outcome: the online prefix scorer
    n_samples: int = 0
    data_sha256: str = ""
    robot_task: Task | None = None  # the task the model was trained on: behaviors, scale, rate
    kind_settings: Any = None  # kind: how its features are computed (pagstream.kind.KindSettings)
    path: str = ""  # the file it was loaded from ("" when fitted in this process); never saved


def data_hash(runs: Sequence[LabelledRun]) -> str:
    """SHA-256 over the training runs' ids and grammars, in id order."""
    h = hashlib.sha256()
    for lr in sorted(runs, key=lambda r: r.run.run_id):
        h.update(lr.run.run_id.encode() + b"\0")
        h.update(np.ascontiguousarray(lr.grammar.symbol, dtype=np.int64).tobytes())
    return h.hexdigest()


@contextmanager
def expected_fit_warnings() -> Iterator[None]:
    """Silence the warnings that small, unbalanced robot data sets give by design, and only those:
    unconverged linear models (``ConvergenceWarning``), classes with fewer members than folds, and
    balanced accuracy on a fold that lacks a class or has a single one, and grid-search fits that fail
    on an inner training fold with a single class (the search keeps the others)."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", category=ConvergenceWarning)
        warnings.filterwarnings("ignore", message="The least populated class in y", category=UserWarning)
        warnings.filterwarnings("ignore", message="y_pred contains classes not in y_true", category=UserWarning)
        warnings.filterwarnings("ignore", message="A single label was found", category=UserWarning)
        warnings.filterwarnings("ignore", category=FitFailedWarning)
        warnings.filterwarnings("ignore", message="One or more of the test scores are non-finite", category=UserWarning)
        yield


def cv_splitter(y: np.ndarray, k: int, *, seed: int = 0, shrink: bool = False):
    """k-fold splits of labels ``y``: stratified when every class has ``k`` members, else shuffled
    plain k-fold. ``shrink`` (inner CV of a training fold) lowers ``k`` to the smallest class
    instead, down to 2, so small training sets stay stratified where they can."""
    smallest = int(min(np.unique(y, return_counts=True)[1]))
    if shrink and smallest >= 2:
        k = max(2, min(k, smallest))
    if smallest >= k:
        return StratifiedKFold(k, shuffle=True, random_state=seed)
    return KFold(max(2, min(k, len(y))), shuffle=True, random_state=seed)


def inner_cv(y: np.ndarray, folds: int = 3):
    """The inner CV that chooses hyper-parameters on a training set."""
    return cv_splitter(y, folds, shrink=True)


def prefix_scores(
    model, symbols: np.ndarray, every: int = SCORE_EVERY, min_symbols: int = 20
) -> tuple[np.ndarray, np.ndarray]:
    """P(failure) of a prefix model after symbols ``min_symbols-1, +every, ...``: (indices, scores)."""
    idx = np.arange(every - 1, symbols.size, every)
    idx = idx[idx >= min_symbols - 1]
    if not idx.size:
        return idx, np.zeros(0)
    M = pad_grammars([symbols[: k + 1] for k in idx])
    return idx, model.predict_proba(M)[:, list(model.classes_).index("failure")]


def _fit_prefix_scorer(runs: Sequence[LabelledRun], base: int) -> OutcomeScorer:
    samples = task_samples(runs, "outcome")
    P, Y = [], []
    for s in samples:
        for f in PREFIX_FRACTIONS:
            P.append(s.symbols[: max(1, int(round(s.symbols.size * f)))])
            Y.append(s.label)
    model = make_pipeline(
        PhaseHistogram(8, base), StandardScaler(), LogisticRegression(C=0.01, class_weight="balanced", max_iter=5000)
    ).fit(pad_grammars(P), np.array(Y))
    # threshold: 95th percentile of the highest score each training success reaches
    highs = [
        sc.max() for s in samples if s.label == "success" for _, sc in [prefix_scores(model, s.symbols)] if sc.size
    ]
    thr = float(min(0.99, np.quantile(highs, 0.95) + 1e-6)) if highs else 0.5
    return OutcomeScorer(model, threshold=thr, min_symbols=20)


def _search(est, task: str, X, y: np.ndarray, steps) -> tuple[Any, dict[str, Any]]:
    """Grid search of ``GRIDS[_GRID_OF[task]]`` by the inner CV (balanced accuracy). The scorer also steps
    the progress bar ``steps`` once per candidate and fold (scores unchanged: sklearn's own scorer)."""
    from sklearn.metrics import get_scorer
    from sklearn.model_selection import ParameterGrid

    cv, grid = inner_cv(y), GRIDS[_GRID_OF[task]]
    folds, candidates = cv.get_n_splits(X, y), len(ParameterGrid(grid))
    steps.total = candidates * folds + 1
    steps.set_postfix_str(f"{candidates} candidates x {folds} folds")
    score = get_scorer("balanced_accuracy")

    def counted(estimator, X_, y_) -> float:
        steps.update()
        return score(estimator, X_, y_)

    search = GridSearchCV(est, grid, cv=cv, scoring=counted).fit(X, y)
    return search.best_estimator_, dict(search.best_params_)


class RunAugmenter:
    """Extra training copies of labelled runs, each run's ``n_copies`` copies time-warped and scaled
    the ways held-out runs of one task differ from the training ones: overall speed and its drift
    within a run, motion scale, dwell lengths (a warped dwell lasts longer or shorter). Seeded and
    deterministic (one generator per run index and copy), labels carried by time (the transitions
    warped with the samples), re-encoded at the model's own step.

    Parameters
    ----------
    n_copies : int
        Copies per run (0: none). 4: on seven synthetic tasks 2 and 3 copies gained less (mean
        online frame-wise 91.5% and 91.7% against 92.1%; 90.3% without), see docs/any-task.md.
    few_copies : int
        Copies per run when there are fewer than ``few_runs`` runs (its first ``n_copies`` are the
        same copies): the behavior tracker chooses among none, ``n_copies`` and these. 8: the
        drawers on 6 training runs 87.7% -> 89.5% online; on HIRO's 139-run folds the same choice
        lowered the real failures 87.1% -> 82.9% (docs/any-task.md).
    few_runs : int
        That bound (runs).
    speed : (float, float)
        Range of the speed factor (log-uniform, 1 = as recorded): 0.75-1.33, a quarter slower to a
        third faster, the spread of a robot's runs at one program speed (not tuned: wider ranges,
        0.6-1.67 with scale 0.75-1.33, helped two tasks and hurt two others).
    scale : (float, float)
        Range of the motion scale about the run's first sample (log-uniform): 0.85-1.15, parts and
        fixtures of one task that differ by ±15%.
    knots : int
        Speed-factor knots over a run, interpolated in log speed (1: one factor for the whole run).
    random_state : int
        Seed.
    """

    def __init__(
        self,
        n_copies: int = 4,
        few_copies: int = 8,
        few_runs: int = FEW_RUNS,
        speed: tuple[float, float] = (0.75, 1.33),
        scale: tuple[float, float] = (0.85, 1.15),
        knots: int = 4,
        random_state: int = 0,
    ):
        self.n_copies = n_copies
        self.few_copies = few_copies
        self.few_runs = few_runs
        self.speed = speed
        self.scale = scale
        self.knots = knots
        self.random_state = random_state

    def transform(
        self, runs: Sequence[LabelledRun], encoder: str, base: int, max_speed: float | None
    ) -> list[tuple[int, LabelledRun]]:
        """(index of the run in ``runs``, its copy) for every copy, in run order."""
        out = []
        n = max(self.n_copies, self.few_copies if len(runs) < self.few_runs else 0)
        for i, lr in enumerate(runs):
            for j in range(n):
                rng = np.random.default_rng([self.random_state, i, j])
                run = self._copy(lr.run, rng, j)
                if run is None:
                    continue
                out.append(
                    (i, LabelledRun(run, run.encode(encoder.lower(), base, lr.step, max_speed=max_speed), lr.step))
                )
        return out

    def _copy(self, run, rng: np.random.Generator, j: int):
        """One warped and scaled copy of ``run`` (times ns, positions m); None when its slowed-down
        clock would pass the end of int64 ns (a run stamped centuries long: no copy, not a wrapped one)."""
        t = (run.t - run.t[0]).astype(float)  # relative: absolute ns do not fit a float's 53 bits
        knots = rng.uniform(*np.log(self.speed), max(1, self.knots))
        f = np.exp(np.interp(np.r_[0.0, 0.5 * (t[1:] + t[:-1])], np.linspace(0.0, t[-1], knots.size), knots))
        warped = np.cumsum(np.r_[0.0, np.diff(t)] / f)
        if float(run.t[0]) + warped.max() >= 2.0**63 - 2.0**20:
            return None
        c = float(np.exp(rng.uniform(*np.log(self.scale))))
        anchor = self._anchor(run.xyz)
        moved = [(int(run.t[0]) + self._warp(int(tt - run.t[0]), t, warped), b) for tt, b in run.transitions]
        return dataclasses.replace(
            run,
            run_id=f"{run.run_id}~{j}",
            t=run.t[0] + np.round(warped).astype(np.int64),
            xyz=anchor + c * (run.xyz - anchor),
            transitions=moved,
            wrench=None,
            wrench_t=None,
        )

    @staticmethod
    def _anchor(xyz: np.ndarray) -> np.ndarray:
        """Where the run starts (m): its first finite sample (the origin when it has none)."""
        ok = np.flatnonzero(np.isfinite(xyz).all(axis=1))
        return xyz[ok[0]] if ok.size else np.zeros(3)

    @staticmethod
    def _warp(tt: int, t: np.ndarray, warped: np.ndarray) -> int:
        """A time relative to the run's start (ns) on the warped clock: interpolated inside the
        run, shifted outside it."""
        if tt <= 0:
            return tt
        if tt >= t[-1]:
            return int(tt - t[-1] + round(warped[-1]))
        return int(round(float(np.interp(tt, t, warped))))


DEFAULT_AUGMENTER = RunAugmenter()


def _copies(runs: Sequence[LabelledRun], augmenter: RunAugmenter | None, encoder: str, base: int, max_speed: float):
    """``augmenter``'s copies of the runs with transitions and symbols: (index among those, copy)."""
    if augmenter is None or not augmenter.n_copies:
        return []
    return augmenter.transform(
        [lr for lr in runs if lr.run.transitions and lr.grammar.symbol.size], encoder, base, max_speed
    )


def _first(copies: list, n: int) -> list:
    """The first ``n`` copies of each run of ``copies`` ((index of the run, copy), in run order)."""
    seen: dict[int, int] = {}
    out = []
    for i, lr in copies:
        seen[i] = seen.get(i, 0) + 1
        if seen[i] <= n:
            out.append((i, lr))
    return out


def _refit_with_copies(est, samples: list, copies: list, augmenter: RunAugmenter | None) -> dict[str, int]:
    """Fit the segment model (its hyper-parameters as chosen on the runs alone) on the runs' and
    their first ``augmenter.n_copies`` copies' segments; returns ``{"copies": copies per run}`` ({}
    and no fit without copies). Always when there are copies: its inner CV is over segments, where
    a held-out segment's copies would leak."""
    copies = _first(copies, augmenter.n_copies) if augmenter is not None else []
    if not copies:
        return {}
    est.fit(*feature_matrix(samples + task_samples([lr for _, lr in copies], "behavior"), extras=True)[:2])
    return {"copies": round(len(copies) / len({i for i, _ in copies}))}


def _tracker_run(lr: LabelledRun) -> tuple[tuple[np.ndarray, ...], np.ndarray]:
    """(symbols, times ns, positions m) of a run's grammar and each symbol's true behavior."""
    g = lr.grammar
    return (g.symbol, g.time, lr.run.xyz[g.sample]), behavior_at(g.time, lr.run.transitions)


def _fit_online(model: TaskModel, runs: Sequence[LabelledRun], base: int, copies=()) -> None:
    """The online part of a model: the behavior tracker (``copies``: (index in the runs with
    transitions and symbols, copy), offered to it), or the outcome prefix scorer."""
    if model.task == "behavior":
        with_t = [lr for lr in runs if lr.run.transitions and lr.grammar.symbol.size]
        pairs = [_tracker_run(lr) for lr in with_t]
        labels = [lab for _, lab in pairs]
        speed = model.robot_task.max_speed if model.robot_task is not None else None
        extra = [(i, _tracker_run(lr)) for i, lr in copies if lr.grammar.symbol.size]
        t = model.tracker = BehaviorTracker(base=base, step=model.step, max_speed=speed)
        t.fit([seq for seq, _ in pairs], labels, copies=extra)
        poses = [(lr.run.t, lr.run.xyz, lr.grammar.sample, behavior_at(lr.run.t, lr.run.transitions)) for lr in with_t]
        t.fit_pauses([(*p, lab) for p, lab in zip(poses, labels, strict=True)])
        boundary = "boundary " + ("on" if t.boundary_ is not None else "off")  # what it chose, for train's report
        taken = f"copies {t.augmented_}" if t.augmented_ else "no copies"
        model.params["tracker"] = (
            f"window {t.window_size}, {t.features_}, power {t.emission_power_:g}, {boundary}, {taken}"
        )
    elif model.task == "outcome":
        model.scorer = _fit_prefix_scorer(runs, base)


def fit_task(
    runs: Sequence[LabelledRun],
    task: str,
    *,
    encoder: str,
    base: int,
    step: float,
    max_speed: float | None = None,
    tune: bool = True,
    progress: bool = False,
    augmenter: RunAugmenter | None = DEFAULT_AUGMENTER,
) -> TaskModel:
    """Fit the model of ``task`` on ``runs`` (encoded with ``step`` metres; ``max_speed`` m/s is the
    jump threshold, chosen from the runs when None); hyper-parameters by cross-validation on these
    runs only (``progress``: a bar on stderr, on a TTY only: one step per candidate and fold, one for
    the online part; ``augmenter``: the behavior models' training copies, None for none)."""
    if task not in TASKS:
        raise InputError(f"task must be one of {', '.join(TASKS)}, not {task!r}")
    if task == "kind":
        return fit_kind(runs, encoder=encoder, base=base, step=step, max_speed=max_speed)
    if runs and not any(lr.grammar.symbol.size for lr in runs):
        why = no_symbols_reason([lr.run for lr in runs], step, max_speed or choose_max_speed([lr.run for lr in runs]))
        raise InputError(f"task {task}: no training run gives a symbol {why}")
    samples = task_samples(runs, task)
    if not samples:
        raise InputError(f"task {task}: the training runs have no {task} labels ({_needs[task]})")
    extras = task == "behavior"
    X, y, _ = feature_matrix(samples, extras=extras)
    classes = set(y.tolist())
    if len(classes) < 2 and task != "behavior":
        raise InputError(f"task {task}: the training runs have only one class ({', '.join(sorted(classes))})")
    est = {"behavior": make_segment_model, "outcome": make_outcome_model}[task](base)
    if len(classes) < 2:  # a one-behavior task: every segment is that behavior
        est = DummyClassifier(strategy="most_frequent")
    params: dict[str, Any] = {}
    with bar(desc=f"train {task}", unit="step", total=2, enabled=progress) as steps:
        if tune and len(classes) > 1 and int(min(np.unique(y, return_counts=True)[1])) >= 2:
            est, params = _search(est, task, X, y, steps)
        else:
            est.fit(X, y)
            steps.update()
        model = TaskModel(
            task=task,
            encoder=encoder,
            base=base,
            step=step,
            estimator=est,
            classes=[str(c) for c in est.classes_],
            extras=extras,
            params=params,
            n_samples=len(y),
            data_sha256=data_hash(runs),
            robot_task=Task.from_runs([lr.run for lr in runs], step=step, max_speed=max_speed),
        )
        copies = _copies(runs, augmenter if task == "behavior" else None, encoder, base, model.robot_task.max_speed)
        params.update(_refit_with_copies(est, samples, copies, augmenter) if len(classes) > 1 else {})
        steps.set_postfix_str({"behavior": "the online tracker", "outcome": "the prefix scorer"}.get(task, "done"))
        _fit_online(model, runs, base, copies)
        steps.update()
    return model


def fit_kind(
    runs: Sequence[LabelledRun],
    *,
    encoder: str,
    base: int,
    step: float,
    max_speed: float | None = None,
    wrench: bool = False,
    timing: bool = True,
) -> TaskModel:
    """The failure-kind model (``pagstream.kind``): task-frame geometry (and timing, the wrench,
    the grammar profile) of each failed run with a kind, one random forest per signed axis. Fixed
    hyper-parameters and seeds, so the same runs give the same model. ``wrench`` is off by
    default: on HIRO it did not help (see the README)."""
    from .kind import KindClassifier, KindSettings, default_columns, kind_matrix

    robot_task = Task.from_runs([lr.run for lr in runs], step=step, max_speed=max_speed)
    settings = KindSettings(max_speed=robot_task.max_speed, max_jump=robot_task.max_jump, base=base)
    X, y, _ = kind_matrix(runs, settings)
    if not y.size:
        raise InputError(f"task kind: the training runs have no kind labels ({_needs['kind']})")
    if len(set(y.tolist())) < 2:
        raise InputError(f"task kind: the training runs have only one class ({y[0]})")
    est = KindClassifier(columns=default_columns(wrench=wrench, timing=timing, settings=settings), combine="any")
    est.fit(X, y)
    return TaskModel(
        task="kind",
        encoder=encoder,
        base=base,
        step=step,
        estimator=est,
        classes=[str(c) for c in est.classes_],
        extras=False,
        params={"wrench": wrench, "timing": timing, "axes": ",".join(est.axes_) or "(labels)"},
        n_samples=int(y.size),
        data_sha256=data_hash(runs),
        robot_task=robot_task,
        kind_settings=settings,
    )
