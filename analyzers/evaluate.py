"""Offline evaluation: the paper's protocol, held-out model scores, and the online (rolling) metrics."""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Any

import numpy as np
from sklearn.base import clone
from sklearn.linear_model import LogisticRegression
from sklearn.metrics import accuracy_score, balanced_accuracy_score, confusion_matrix
from sklearn.model_selection import GridSearchCV
from sklearn.neighbors import KNeighborsClassifier
from sklearn.pipeline import make_pipeline
from sklearn.preprocessing import StandardScaler
from sklearn.svm import SVC, LinearSVC

from pagstream.classifiers import RollingClassifier
from pagstream.dataset import EXTRAS, LabelledRun, dedupe_runs, feature_matrix, task_samples
from pagstream.encoders import DEFAULT_MAX_COORDINATE, DEFAULT_MAX_SPEED, DEFAULT_STEP
from pagstream.errors import InputError
from pagstream.features import SymbolAligner
from pagstream.options import step_text
from pagstream.pipeline import RobotPipeline, RunResult, analyze_run
from pagstream.recorders.sources import read_runs
from pagstream.run import Run, behavior_at
from pagstream.training import GRIDS, TaskModel, cv_splitter, expected_fit_warnings, inner_cv

__all__ = [
    "PAPER",
    "load_labelled",
    "label_runs",
    "paper_methods",
    "protocol",
    "evaluate_model",
    "online_metrics",
    "format_protocol",
    "cross_validated_online",
    "summarize",
    "frame_accuracy",
    "format_online",
    "kind_report",
    "format_kind_report",
    "evaluate_kind_model",
    "axis_accuracy",
]

# The paper's published averages (FF, DCC19, SVC linear kernel).
PAPER = {"behavior": 0.72, "outcome": 0.86}
PAPER_SETS = {"C": "real_success", "B": "sim_failure", "F": "real_failure"}
"""The paper's letters for the HIRO data sets (the ``source`` names ``pagstream import hiro`` writes)."""
DATASETS = {"behavior": ["C", "B", "F", "BC", "CF", "BCF"], "outcome": ["BC", "CF", "BCF"]}


def data_sets(runs: Sequence[LabelledRun], task: str) -> dict[str, list[LabelledRun]]:
    """The data sets the protocol runs on: the paper's (C, B, F and unions) for HIRO's sets, else
    every ``source`` on its own and, with several, all of them together."""
    sources = sorted({lr.run.source for lr in runs})
    if set(sources) <= set(PAPER_SETS.values()):
        return {n: [lr for lr in runs if lr.run.source in {PAPER_SETS[c] for c in n}] for n in DATASETS[task]}
    out = {src or "(no source)": [lr for lr in runs if lr.run.source == src] for src in sources}
    if len(sources) > 1:
        out["all"] = list(runs)
    return out


def label_runs(
    runs: Sequence[Run],
    encoder: str = "aff",
    base: int = 19,
    step: float = DEFAULT_STEP,
    max_speed: float | None = None,
) -> list[LabelledRun]:
    """Runs with their grammars and encoding faults; runs with identical trajectories kept once."""
    speed = DEFAULT_MAX_SPEED if max_speed is None else max_speed
    out = []
    for r in runs:
        stats: dict[str, int] = {}
        grammar = r.encode(encoder, base, step, max_speed=speed, stats=stats)
        stats["duplicate"] = _duplicate_stamps(r)
        stats["backwards"] -= stats["duplicate"]
        faults = {k: int(stats[k]) for k in ENCODING_FAULTS if stats.get(k)}
        out.append(LabelledRun(r, grammar, step, faults))
    return dedupe_runs(out)


ENCODING_FAULTS = ("jumps", "duplicate", "backwards", "nonfinite", "out_of_range")
"""The encoder's counters that are faults: samples bridged (``jumps``) or refused (the others;
``duplicate`` and ``backwards`` as the pipeline and ``review`` name them: the encoder counts both
as ``backwards``)."""


def _duplicate_stamps(run: Run) -> int:
    """How many of the samples the encoder refuses as not later than the last accepted one have
    exactly its time (a repeated stamp: ``duplicate``, not ``backwards``). The encoder accepts a
    finite in-range sample later than every earlier such sample, so that maximum is the last
    accepted time."""
    ok = np.all(np.abs(run.xyz) <= DEFAULT_MAX_COORDINATE, axis=1)  # NaN fails too
    t = run.t[ok]
    if t.size < 2:
        return 0
    return int(np.count_nonzero(t[1:] == np.maximum.accumulate(t)[:-1]))


def encoding_summary(
    faults: Sequence[dict[str, int]],
    step: float | Sequence[float],
    max_speed: float | Sequence[float] | None,
    symbols: Sequence[int] = (),
    how: str = "",
) -> dict[str, Any]:
    """What the encoding did to some runs, for a report: the step (m), the jump speed (m/s), per
    fault (one dict of counts per run: ``jumps`` bridged, any other kind refused) the samples and
    the runs it hit (a bridged jump is a change of reference, not motion), and how many runs gave no
    symbol (``symbols``: each run's count; a step longer than a run's path says nothing about it).
    ``step`` and ``max_speed`` may be one value per CV fold; ``how`` says where they came from."""
    out: dict[str, dict[str, int]] = {"jumps": {"samples": 0, "runs": 0}}
    for run in faults:
        for k, v in run.items():
            if v:
                f = out.setdefault(k, {"samples": 0, "runs": 0})
                f["samples"] += int(v)
                f["runs"] += 1
    speed = DEFAULT_MAX_SPEED if max_speed is None else max_speed
    silent = sum(1 for n in symbols if n == 0)
    said = {"runs": len(faults), "step_m": step, "max_speed_m_s": speed, "faults": out, "runs_without_symbols": silent}
    return {**said, "how": how} if how else said


def _values_text(v: float | Sequence[float], fmt) -> str:
    """One value, or one per fold (``2 mm``; ``2 mm in every fold``; ``2 mm / 2.5 mm by fold``)."""
    if not isinstance(v, list | tuple):
        return fmt(v)
    if len(set(v)) == 1:
        return f"{fmt(v[0])} in every fold"
    return f"{' / '.join(fmt(x) for x in v)} by fold"


def format_encoding_summary(summary: dict[str, Any]) -> str:
    """One line: ``encoding: 12 runs, step 2 mm, jumps above 2 m/s: 1 jump bridged (1 run); ...``."""
    step = f"step {_values_text(summary['step_m'], step_text)}"
    said = []
    for k, f in summary["faults"].items():
        if f["samples"]:
            what = "sample(s) bridged as jumps" if k == "jumps" else f"sample(s) refused ({k.replace('_', ' ')})"
            said.append(f"{f['samples']} {what} in {f['runs']} run(s)")
    speed = _values_text(summary["max_speed_m_s"], lambda v: f"{v:g} m/s")
    head = f"encoding: {summary['runs']} runs, {step}, jumps above {speed}"
    if summary.get("how"):
        head += f" ({summary['how']})"
    line = f"{head}: {'; '.join(said) if said else 'no sample bridged or refused'}"
    silent = summary.get("runs_without_symbols", 0)
    if silent:
        line += f"; {silent} run(s) gave no symbol (is the unit step longer than their motion?)"
    return line


def load_labelled(
    paths: Sequence[str | os.PathLike],
    encoder: str = "aff",
    base: int = 19,
    step: float = DEFAULT_STEP,
    max_speed: float | None = None,
) -> list[LabelledRun]:
    """Every run of the recordings with its grammar; runs with identical trajectories kept once."""
    from pagstream.progress import bar

    runs = [r for p in bar(paths, desc="reading", unit="file") for r in read_runs(p)]
    return label_runs(runs, encoder, base, step, max_speed)


def paper_methods() -> dict[str, Any]:
    """The paper's classifiers on aligned grammars: {cut, interp} x {SVC linear/poly/rbf, LinearSVC}."""
    kernels = {
        "svc-linear": lambda: SVC(kernel="linear"),
        "svc-poly": lambda: SVC(kernel="poly"),
        "svc-rbf": lambda: SVC(kernel="rbf"),
        "linearsvc": lambda: LinearSVC(),
    }
    return {
        f"paper {a} {k}": make_pipeline(SymbolAligner(a), StandardScaler(), f())
        for a in ("cut", "interp")
        for k, f in kernels.items()
    }


def _baseline(task: str) -> Any:
    """What the extras alone reach: a fair yardstick for any grammar method."""
    if task == "behavior":
        return make_pipeline(StandardScaler(), KNeighborsClassifier(1))
    return make_pipeline(StandardScaler(), LogisticRegression(class_weight="balanced"))


def frame_accuracy(run: Run, result: RunResult, before: str = "") -> float | None:
    """Fraction of the run's accepted pose samples whose predicted behavior equals the true one.

    The prediction at a sample is the latest annotation at or before it (``before`` until the
    first); the truth comes from the run's transitions (None without them or without annotations)."""
    if not run.transitions or not result.annotations:
        return None
    truth = behavior_at(result.t_ns, run.transitions)
    ann_t = np.array([a.t_ns for a in result.annotations], dtype=np.int64)
    k = np.searchsorted(ann_t, result.t_ns, side="right") - 1
    labels = np.array([*(a.behavior for a in result.annotations), before], dtype=object)
    return float((labels[np.where(k >= 0, k, len(result.annotations))] == truth).mean())


def _cv_scores(fold_predict, y: np.ndarray, ks: Sequence[int], repeats: int, rng_seed: int = 0) -> dict[str, Any]:
    """Accuracy and balanced accuracy over k-fold CV for every k, ``repeats`` shuffles each.

    ``fold_predict(train_idx, test_idx)`` returns the predictions for the test rows; it must
    learn from the training rows only."""
    accs, baccs, per_k = [], [], {}
    for k in [k for k in ks if k <= len(y)]:
        ka = []
        for r in range(repeats):
            pred = np.empty(len(y), dtype=object)
            for tr, te in cv_splitter(y, k, seed=rng_seed + 1000 * k + r).split(np.zeros(len(y)), y):
                pred[te] = fold_predict(tr, te)
            accs.append(accuracy_score(y, pred.astype(str)))
            baccs.append(balanced_accuracy_score(y, pred.astype(str)))
            ka.append(accs[-1])
        per_k[k] = float(np.mean(ka))
    return {
        "avg": float(np.mean(accs)),
        "min": float(np.min(accs)),
        "max": float(np.max(accs)),
        "balanced_avg": float(np.mean(baccs)),
        "per_k": per_k,
    }


def _estimator_scores(
    est, X: np.ndarray, y: np.ndarray, ks: Sequence[int], repeats: int, nested: bool
) -> dict[str, Any]:
    """``_cv_scores`` of a scikit-learn estimator (a GridSearchCV when ``nested``: its inner CV is
    rebuilt on each training fold, which is all it ever sees)."""

    def fold_predict(tr: np.ndarray, te: np.ndarray) -> np.ndarray:
        seen = np.unique(y[tr])
        if seen.size < 2:  # a small set's training fold with one label: that label is all it can say
            return np.full(te.size, seen[0], dtype=object)
        m = clone(est)
        if nested:
            m.set_params(cv=inner_cv(y[tr]))
        try:
            return m.fit(X[tr], y[tr]).predict(X[te])
        except ValueError:
            if not nested:
                raise
            return clone(est.estimator).fit(X[tr], y[tr]).predict(X[te])  # every inner fit failed

    return _cv_scores(fold_predict, y, ks, repeats)


class PrecomputedBehaviorKnn:
    """Our behavior method for the protocol, on precomputed distances (same maths as
    ``EditDistanceClassifier(1, extra_weight=w)``, with ``w`` chosen by an inner CV on the
    training fold only; the extras are standardised with the training fold's spread)."""

    def __init__(self, X: np.ndarray, weights: Sequence[float] = GRIDS["behavior"]["extra_weight"]):
        from pagstream.features import edit_distances, unpad

        seqs = [unpad(r) for r in X[:, len(EXTRAS) :]]
        self.edit = edit_distances(seqs, seqs, normalize=True)
        ex = X[:, : len(EXTRAS)]
        self.absdiff = np.abs(ex[:, None, :] - ex[None, :, :])  # (n, n, extras)
        self.extras = ex
        self.weights = list(weights)

    def _predict(self, train: np.ndarray, test: np.ndarray, y: np.ndarray, w: float) -> np.ndarray:
        sd = self.extras[train].std(axis=0)
        sd = np.where(sd > 0, sd, 1.0)
        d = self.edit[np.ix_(test, train)] + w * (self.absdiff[np.ix_(test, train)] / sd).mean(axis=2)
        return y[train][np.argmin(d, axis=1)]

    def fit_predict(self, train: np.ndarray, test: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, float]:
        inner = inner_cv(y[train])
        best, best_w = -1.0, self.weights[0]
        for w in self.weights:
            pred = np.empty(len(train), dtype=object)
            for itr, ite in inner.split(train, y[train]):
                pred[ite] = self._predict(train[itr], train[ite], y, w)
            score = balanced_accuracy_score(y[train], pred.astype(str))
            if score > best + 1e-12:
                best, best_w = score, w
        return self._predict(train, test, y, best_w), best_w


def _candidates(task: str, X: np.ndarray, base: int, methods: Sequence[str]) -> list[tuple[str, Any, np.ndarray, bool]]:
    """``(method name, estimator or precomputed kNN tag, features, nested)`` of one protocol cell."""
    grammar = X[:, len(EXTRAS) :]
    cands: list[tuple[str, Any, np.ndarray, bool]] = []
    if "paper" in methods:
        cands += [(n, m, grammar, False) for n, m in paper_methods().items()]
    if "ours" in methods and task == "behavior":
        cands += [("ours", "knn", X, True), ("ours, grammar only", "knn-grammar", X, True)]
    elif "ours" in methods:
        from pagstream.features import PhaseHistogram

        phase = PhaseHistogram(8, base).fit(grammar).transform(grammar)  # stateless
        svm = make_pipeline(StandardScaler(), SVC(kernel="linear", class_weight="balanced"))
        grid = {"svc__C": GRIDS["outcome"]["svc__C"]}
        cands.append(("ours", GridSearchCV(svm, grid, cv=3, scoring="balanced_accuracy"), phase, True))
    if "baseline" in methods:
        extra = X[:, : len(EXTRAS)] if task == "behavior" else X[:, :2]
        cands.append(("extras only" if task == "behavior" else "duration+path only", _baseline(task), extra, False))
    return cands


def _protocol_cell(enc, task, ds, name, est, feats, y, nested, ks, repeats) -> dict[str, Any]:
    with expected_fit_warnings():
        if isinstance(est, str):
            knn = PrecomputedBehaviorKnn(
                feats, weights=[0.0] if est == "knn-grammar" else GRIDS["behavior"]["extra_weight"]
            )
            res = _cv_scores(lambda tr, te: knn.fit_predict(tr, te, y)[0], y, ks, repeats)
        else:
            res = _estimator_scores(est, feats, y, ks, repeats, nested)
    return {"encoder": enc.upper(), "task": task, "dataset": ds, "method": name, "n": int(len(y)), **res}


def protocol(
    runs_by_encoder: dict[str, list[LabelledRun]],
    *,
    base: int = 19,
    ks: Sequence[int] = range(2, 21),
    repeats: int = 10,
    tasks: Sequence[str] = ("behavior", "outcome"),
    methods: Sequence[str] = ("paper", "ours", "baseline"),
    progress: bool = True,
    n_jobs: int = 1,
) -> list[dict[str, Any]]:
    """The paper's table: every encoder, data set, task and method, k-fold CV for each k."""
    from joblib import Parallel, delayed
    from tqdm import tqdm

    jobs = []
    for enc, runs in runs_by_encoder.items():
        for task in tasks:
            for ds, subset in data_sets(runs, task).items():
                samples = task_samples(subset, task)
                if len({s.label for s in samples}) < 2:
                    continue
                X, y, _ = feature_matrix(samples, extras=True)
                for name, est, feats, nested in _candidates(task, X, base, methods):
                    jobs.append((enc, task, ds, name, est, feats, y, nested, ks, repeats))
    it = tqdm(jobs, desc="protocol", unit="cell", disable=None if progress else True)
    return list(Parallel(n_jobs=n_jobs)(delayed(_protocol_cell)(*j) for j in it))


def format_protocol(rows: list[dict[str, Any]]) -> str:
    """The table, with the paper's published figures beside the rows they correspond to (HIRO's
    data sets only: the paper measured nothing else)."""
    w = max([4] + [len(r["dataset"]) for r in rows])
    head = f"{'task':<9} {'set':<{w}} {'enc':<4} {'method':<26} {'n':>4}"
    lines = [f"{head} {'avg':>6} {'min':>6} {'max':>6} {'bal.':>6}  paper"]
    paper_sets = {n for names in DATASETS.values() for n in names}
    for r in rows:
        paper = ""
        method = r["method"]
        if r["encoder"] == "FF" and method.startswith("paper") and method.endswith("svc-linear"):
            paper = f"{PAPER[r['task']]:.0%} (overall avg)" if r["dataset"] in paper_sets else ""
        lines.append(
            f"{r['task']:<9} {r['dataset']:<{w}} {r['encoder']:<4} {method:<26} {r['n']:>4} "
            f"{r['avg']:6.1%} {r['min']:6.1%} {r['max']:6.1%} {r['balanced_avg']:6.1%}  {paper}"
        )
    return "\n".join(lines)


def evaluate_model(model: TaskModel, runs: Sequence[LabelledRun]) -> dict[str, Any]:
    """Accuracy, balanced accuracy and confusion matrix of a trained model on these runs."""
    if model.task == "kind" and model.kind_settings is not None:
        return evaluate_kind_model(model, runs)
    samples = task_samples(runs, model.task)
    if not samples:
        raise InputError(f"no {model.task} samples in these recordings")
    X, y, _ = feature_matrix(samples, extras=model.extras)
    pred = np.asarray(model.estimator.predict(X)).astype(str)
    labels = sorted(set(model.classes) | set(y.tolist()))
    return {
        "task": model.task,
        "n": int(len(y)),
        "accuracy": float(accuracy_score(y, pred)),
        "balanced_accuracy": float(balanced_accuracy_score(y, pred)),
        "labels": labels,
        "confusion": confusion_matrix(y, pred, labels=labels).tolist(),
        "by_source": {
            src: float(accuracy_score(y[m], pred[m]))
            for src in sorted({s.source for s in samples})
            for m in [np.array([s.source == src for s in samples])]
        },
        "baselines": _baselines(samples, y),
    }


def _baselines(samples: Sequence, y: np.ndarray) -> dict[str, float | None]:
    """What needs no grammar, on the same samples: the most frequent label's share (majority), and
    a 1-nearest-neighbour on duration alone, cross-validated over runs (5 folds, runs kept whole)."""
    from sklearn.model_selection import GroupKFold

    _, counts = np.unique(y, return_counts=True)
    out: dict[str, float | None] = {"majority": float(counts.max() / len(y)), "duration_only": None}
    groups = np.array([s.group for s in samples])
    k = min(5, len(set(groups.tolist())))
    if k >= 2 and len(set(y.tolist())) > 1:
        d = np.array([[s.duration_s] for s in samples])
        pred = np.empty(len(y), dtype=object)
        for tr, te in GroupKFold(k).split(d, y, groups):
            pred[te] = KNeighborsClassifier(1).fit(d[tr], y[tr]).predict(d[te])
        out["duration_only"] = float(accuracy_score(y, pred.astype(str)))
    return out


def _online_row(
    model: TaskModel, rc: RollingClassifier, lr: LabelledRun, threshold: float | None, kind=None
) -> dict[str, Any]:
    """One run through the pipeline with the rolling classifier (and ``kind``, a KindTracker):
    frame accuracy, transition delays, final call, lead or false alarm, the kind online."""
    run = lr.run
    speed = model.robot_task.max_speed if model.robot_task is not None else DEFAULT_MAX_SPEED
    pipe = RobotPipeline(model.encoder.lower(), model.base, model.step, max_speed=speed, classifier=rc, kind=kind)
    res = analyze_run(run, pipe)
    seq = [a.behavior for a in res.annotations]
    times = [a.t_ns for a in res.annotations]
    row: dict[str, Any] = {
        "run": run.run_id,
        "source": run.source,
        "outcome": run.outcome,
        "final": res.final.outcome if res.final else None,
        "threshold": threshold,
        "frame_accuracy": frame_accuracy(run, res, rc.tracker.first_behavior) if rc.tracker is not None else None,
        "delays_s": [],
    }
    if row["frame_accuracy"] is not None:
        row["start_behavior"] = rc.tracker.first_behavior
        row["frames"] = int(res.t_ns.size)
        row["frames_before_first_symbol"] = int(np.searchsorted(res.t_ns, times[0], side="left"))
    if row["frame_accuracy"] is not None:
        for t0, b in run.transitions[1:]:
            hit = next((i for i in range(len(seq)) if times[i] >= t0 and seq[i] == b), None)
            if hit is not None:
                row["delays_s"].append((times[hit] - t0) / 1e9)
    if kind is not None and run.outcome == "failure" and run.kind:
        first = next((a for a in res.annotations if a.kind), None)
        row["kind"] = {
            "truth": run.kind,
            "final": res.final.kind if res.final else "",
            "first": first.kind if first else "",
            "first_s": (first.t_ns - int(run.t[0])) / 1e9 if first else None,
        }
    if threshold is None:
        return row
    cross = np.flatnonzero(np.array([a.outcome_score for a in res.annotations]) >= threshold)
    if run.outcome == "failure":
        row["lead_s"] = (int(run.t[-1]) - times[cross[0]]) / 1e9 if cross.size else 0.0
    elif run.outcome == "success":
        row["false_alarm"] = bool(cross.size)
    return row


def summarize(per_run: list[dict[str, Any]]) -> dict[str, Any]:
    """The online figures over runs (rows of ``_online_row``)."""

    def mean(values):
        values = list(values)
        return float(np.mean(values)) if values else None

    frame = [r for r in per_run if r["frame_accuracy"] is not None]
    delays = [d for r in per_run for d in r["delays_s"]]
    failed = [r for r in per_run if "lead_s" in r]
    kinds = [r["kind"] for r in per_run if "kind" in r]
    scored = [r for r in per_run if r["threshold"] is not None]  # runs an outcome model saw
    return {
        "runs": len(per_run),
        "kind_runs": len(kinds),
        "kind_final_accuracy": mean(k["final"] == k["truth"] for k in kinds),
        "kind_published_before_end": mean(bool(k["first"]) for k in kinds),
        "kind_first_accuracy": mean(k["first"] == k["truth"] for k in kinds if k["first"]),
        "kind_first_s_mean": mean(k["first_s"] for k in kinds if k["first_s"] is not None),
        "frame_accuracy_all": mean(r["frame_accuracy"] for r in frame),
        "frames_before_first_symbol_share": (
            sum(r["frames_before_first_symbol"] for r in frame) / max(1, sum(r["frames"] for r in frame))
            if frame
            else None
        ),
        "start_behaviors": sorted({r["start_behavior"] for r in frame}),
        "frame_accuracy_by_source": {
            src: mean(r["frame_accuracy"] for r in frame if r["source"] == src)
            for src in sorted({r["source"] for r in frame})
        },
        "transition_delay_s_median": float(np.median(delays)) if delays else None,
        "transitions_detected": len(delays),
        "final_outcome_accuracy": (
            mean(r["final"] == r["outcome"] for r in scored if r["outcome"])
            if any(r["final"] for r in scored)
            else None
        ),
        "outcome_runs": len(scored),
        "failure_lead_s_mean": mean(r["lead_s"] for r in failed),
        "failure_lead_s_by_source": {
            src: mean(r["lead_s"] for r in failed if r["source"] == src)
            for src in sorted({r["source"] for r in failed})
        },
        "failures_flagged": mean(r["lead_s"] > 0 for r in failed),
        "false_alarm_rate": mean(r["false_alarm"] for r in per_run if "false_alarm" in r),
        "threshold": mean(r["threshold"] for r in per_run if r["threshold"] is not None),
        "per_run": per_run,
    }


def online_metrics(models: dict[str, TaskModel], runs: Sequence[LabelledRun]) -> dict[str, Any]:
    """Frame-wise behavior accuracy, transition delays, final outcome accuracy, failure lead and false alarms."""
    from pagstream.kind import KindTracker

    rc = RollingClassifier.from_models(models)
    thr = models["outcome"].scorer.threshold if "outcome" in models else None
    any_model = models.get("behavior") or models["outcome"]
    return summarize([_online_row(any_model, rc, lr, thr, KindTracker.from_models(models)) for lr in runs])


def cross_validated_online(
    runs: Sequence[LabelledRun],
    *,
    encoder: str,
    base: int,
    step: float | None = None,
    max_speed: float | None = None,
    folds: int = 5,
    progress: bool = True,
) -> dict[str, Any]:
    """Online metrics with models trained on the other folds' runs only (dev-data estimate);
    ``threshold`` is then the folds' mean. The step (m) and jump speed (m/s) not given are chosen
    from each fold's training runs, as ``train`` on them would (``fold_encodings``); ``encoding``
    is what that did to each run where it was held out. The outcome model is trained only in
    folds whose training runs have both outcomes: the outcome figures cover the other folds'
    held-out runs (``folds_without_outcome`` counts the rest). ``progress``: a bar on stderr (a
    TTY only), three steps per fold (two models trained, the held-out runs)."""
    from sklearn.model_selection import KFold

    from pagstream.progress import bar
    from pagstream.task import Task

    rows, encodings, faults, symbols, skipped = [], [], [], [], 0
    with bar(desc="online cv", unit="step", total=3 * folds, enabled=progress) as steps:
        for k, (tr, te) in enumerate(KFold(folds, shuffle=True, random_state=0).split(np.arange(len(runs)))):
            train_runs = [runs[i].run for i in tr]
            task = Task.from_runs(train_runs, step=step, max_speed=max_speed)
            enc = (encoder, base, task.step, task.max_speed)
            encodings.append({"step_m": task.step, "max_speed_m_s": task.max_speed})
            train, held = label_runs(train_runs, *enc), label_runs([runs[i].run for i in te], *enc)
            faults += [lr.faults for lr in held]
            symbols += [lr.grammar.symbol.size for lr in held]
            models = _fold_models(train, enc, steps, f"fold {k + 1}/{folds}")
            skipped += "outcome" not in models
            steps.set_postfix_str(f"fold {k + 1}/{folds}: online on {len(held)} held-out runs")
            rows.extend(online_metrics(models, held)["per_run"])
            steps.update()
    out = {**summarize(rows), "folds": folds, "folds_without_outcome": skipped, "fold_encodings": encodings}
    out["encoding"] = encoding_summary(
        faults, [e["step_m"] for e in encodings], [e["max_speed_m_s"] for e in encodings], symbols
    )
    return out


def _fold_models(train: Sequence[LabelledRun], enc: tuple, steps, fold: str) -> dict[str, TaskModel]:
    """One fold's models: behavior always, outcome when the training runs have both outcomes,
    kind when their failures have two kinds or more (``enc``: encoder, base, step, max_speed)."""
    from pagstream.training import fit_task

    encoder, base, step, max_speed = enc
    tasks = ["behavior"]
    if len({lr.run.outcome for lr in train if lr.run.outcome}) > 1:
        tasks.append("outcome")
    else:
        steps.set_postfix_str(f"{fold}: no outcome model (the training runs have one outcome class or none)")
        steps.update()
    if len({lr.run.kind for lr in train if lr.run.outcome == "failure" and lr.run.kind}) > 1:
        tasks.append("kind")
    models = {}
    for t in tasks:
        steps.set_postfix_str(f"{fold}: training the {t} model on {len(train)} runs")
        models[t] = fit_task(train, t, encoder=encoder.upper(), base=base, step=step, max_speed=max_speed)
        steps.update(1 if t != "kind" else 0)
    return models


def _no_outcome_line(on: dict) -> str:
    """The line of ``cross_validated_online``'s folds that had no outcome model, and what the
    outcome figures then cover."""
    n, folds = on["folds_without_outcome"], on["folds"]
    which, whose = ("any", "their") if n == folds else (str(n), "its" if n == 1 else "their")
    what = (
        "no outcome figures"
        if n == folds
        else f"outcome figures over the other folds' {on['outcome_runs']} held-out runs"
    )
    why = f"{whose} training runs have one outcome class or none"
    return f"  no outcome model in {which} of the {folds} folds ({why}): {what}"


def format_online(on: dict) -> str:
    """The online figures as lines of text."""

    def pct(v):
        return "n/a" if v is None else f"{v:.1%}"

    def sec(v):
        return "n/a" if v is None else f"{v:.2f} s"

    by_src = ", ".join(f"{k or '?'} {pct(v)}" for k, v in on["frame_accuracy_by_source"].items())
    lines = [
        f"online, {on['runs']} runs (no transitions used):",
        f"  frame-wise behavior accuracy: all {pct(on['frame_accuracy_all'])}" + (f" ({by_src})" if by_src else ""),
        f"  transitions detected: {on['transitions_detected']}, median delay {sec(on['transition_delay_s_median'])}",
    ]
    if on.get("frames_before_first_symbol_share") is not None:
        lines.insert(
            2,
            f"  the {pct(on['frames_before_first_symbol_share'])} of frames before a run's first symbol (nothing "
            f"published yet) are scored as the tracker's start behavior ({', '.join(on['start_behaviors'])})",
        )
    if on.get("kind_runs"):
        lines.append(
            f"  failure kind online, {on['kind_runs']} failed runs with a kind: published before the end of "
            f"{pct(on['kind_published_before_end'])} (first contact seen by the tracker), right at the first "
            f"publication {pct(on['kind_first_accuracy'])} (mean {sec(on['kind_first_s_mean'])} after the start); "
            f"final {pct(on['kind_final_accuracy'])}"
        )
    if on.get("folds_without_outcome"):
        lines.append(_no_outcome_line(on))
    if on["threshold"] is not None:
        leads = ", ".join(f"{k or '?'} {sec(v)}" for k, v in on["failure_lead_s_by_source"].items())
        lines += [
            f"  outcome at the end of the run: {pct(on['final_outcome_accuracy'])}",
            f"  failures flagged {pct(on['failures_flagged'])}, mean lead before the end "
            f"{sec(on['failure_lead_s_mean'])}"
            + (f" ({leads})" if leads else "")
            + f"; threshold {on['threshold']:.3f}",
            f"  false alarms on successful runs: {pct(on['false_alarm_rate'])}",
        ]
    return "\n".join(lines)


def format_model_scores(task: str, res: dict[str, Any]) -> str:
    """``evaluate_model``'s figures, its baselines and the confusion matrix as lines of text."""
    b = res["baselines"]
    dur = "n/a" if b["duration_only"] is None else f"{b['duration_only']:.1%}"
    lines = [
        f"{task}: {res['n']} samples, accuracy {res['accuracy']:.1%}, balanced accuracy {res['balanced_accuracy']:.1%};"
        " by set " + ", ".join(f"{k or '?'} {v:.1%}" for k, v in res["by_source"].items()),
    ]
    if res.get("axis_accuracy"):
        lines.append("  per-axis sign accuracy: " + ", ".join(f"{a} {v:.1%}" for a, v in res["axis_accuracy"].items()))
    lines += [
        f"  baselines on the same samples: majority {b['majority']:.1%}, duration only {dur} (5-fold over runs)",
    ]
    for cut, s in res.get("how_early", {}).items():
        lines.append(_kind_line(f"cut at {cut}", s))
    lines.append(f"  confusion (rows true, columns predicted: {', '.join(res['labels'])}):")
    for lab, row in zip(res["labels"], res["confusion"], strict=True):
        lines.append(f"    {lab:<10} {' '.join(f'{v:4d}' for v in row)}")
    return "\n".join(lines)


# -- failure kind -------------------------------------------------------------------------------
KIND_CUTS_S = (1.0, 2.0, 3.0, 4.0, 5.0, 6.0)
"""Fixed times (s from the run's start) at which "how early" cuts the runs."""


def axis_accuracy(y: Sequence[str], pred: Sequence[str]) -> dict[str, float]:
    """Per signed axis, the fraction of runs whose sign (-, 0, +) on that axis is right (empty
    unless every true and predicted kind is a signed-axis set)."""
    from pagstream.kind import parse_kind, signed_axes

    axes = signed_axes(list(y))
    parsed = [(parse_kind(a), parse_kind(b)) for a, b in zip(y, pred, strict=True)]
    if axes is None or any(p is None for pair in parsed for p in pair):
        return {}
    return {ax: float(np.mean([t.get(ax, 0) == p.get(ax, 0) for t, p in parsed])) for ax in axes}


def _kind_scores(y: np.ndarray, pred: np.ndarray) -> dict[str, Any]:
    pred = np.asarray(pred).astype(str)
    return {
        "accuracy": float(accuracy_score(y, pred)),
        "balanced_accuracy": float(balanced_accuracy_score(y, pred)),
        "axis_accuracy": axis_accuracy(y.tolist(), pred.tolist()),
    }


def _kind_fold(est, X, y, tr, te, Xcuts):
    """Predictions of a clone of ``est`` fitted on ``tr``: on ``X[te]`` and on each cut matrix."""
    m = clone(est).fit(X[tr], y[tr])
    return te, m.predict(X[te]), [m.predict(C[te]) for C in Xcuts]


def _majority(y_train: np.ndarray, n: int) -> np.ndarray:
    vals, counts = np.unique(y_train, return_counts=True)
    return np.full(n, vals[np.argmax(counts)])


def kind_cv(
    X: np.ndarray, y: np.ndarray, estimators: dict[str, Any], *, repeats: int = 5, folds: int = 5,
    cuts: Sequence[np.ndarray] = (), n_jobs: int = 1, subset: np.ndarray | None = None,
) -> dict[str, Any]:  # fmt: skip
    """Stratified ``folds``-fold CV repeated ``repeats`` times (seeds 0..repeats-1) of every
    estimator, the training folds' majority beside them; the first estimator is also scored on
    each matrix of ``cuts`` (the same runs cut earlier) and, given ``subset`` (a boolean mask of
    the runs), on those runs only (trained on the same folds, all runs). Kinds with fewer
    members than folds are spread over the folds they can fill (scikit-learn's StratifiedKFold)."""
    from joblib import Parallel, delayed
    from sklearn.model_selection import KFold, StratifiedKFold

    folds = min(folds, len(y))
    stratify = int(np.unique(y, return_counts=True)[1].max()) >= folds
    split = StratifiedKFold if stratify else KFold  # KFold: no kind has ``folds`` runs
    splits = [
        (r, tr, te)
        for r in range(repeats)
        for tr, te in split(folds, shuffle=True, random_state=r).split(np.zeros(len(y)), y)
    ]
    names = list(estimators)
    with expected_fit_warnings():
        jobs = [(n, r, tr, te) for n in names for r, tr, te in splits]
        res = Parallel(n_jobs=n_jobs)(
            delayed(_kind_fold)(estimators[n], X, y, tr, te, cuts if n == names[0] else ()) for n, r, tr, te in jobs
        )
    out: dict[str, Any] = {"repeats": repeats, "folds": folds, "n": int(len(y)), "methods": {}}
    for n in names:
        per = []
        cut_pred = [[np.empty(len(y), dtype=object) for _ in cuts] for _ in range(repeats)]
        preds = [np.empty(len(y), dtype=object) for _ in range(repeats)]
        for (m, r, _, _), (te, p, pc) in zip(jobs, res, strict=True):
            if m == n:
                preds[r][te] = p
                for c, q in enumerate(pc):
                    cut_pred[r][c][te] = q
        per = [_kind_scores(y, p) for p in preds]
        out["methods"][n] = _mean_scores(per)
        if n == names[0] and subset is not None and subset.any():
            out["subset"] = _mean_scores([_kind_scores(y[subset], p[subset]) for p in preds])
        if n == names[0] and len(cuts):
            out["cuts"] = [
                _mean_scores([_kind_scores(y, cut_pred[r][c]) for r in range(repeats)]) for c in range(len(cuts))
            ]
    maj = [np.empty(len(y), dtype=object) for _ in range(repeats)]
    for r, tr, te in splits:
        maj[r][te] = _majority(y[tr], len(te))
    out["methods"]["majority"] = _mean_scores([_kind_scores(y, p) for p in maj])
    return out


def _mean_scores(per: list[dict[str, Any]]) -> dict[str, Any]:
    axes = per[0]["axis_accuracy"].keys()
    return {
        "accuracy": float(np.mean([p["accuracy"] for p in per])),
        "accuracy_min": float(np.min([p["accuracy"] for p in per])),
        "balanced_accuracy": float(np.mean([p["balanced_accuracy"] for p in per])),
        "axis_accuracy": {a: float(np.mean([p["axis_accuracy"][a] for p in per])) for a in axes},
    }


def kind_cut_times(runs: Sequence[LabelledRun]) -> tuple[list[str], list[list[int | None]]]:
    """Cut points of "how early", per failed run with a kind: fixed times from its start
    (``KIND_CUTS_S``), then the end of each behavior segment (``boundary 1`` = first contact)."""
    chosen = [lr for lr in runs if lr.run.outcome == "failure" and lr.run.kind]
    names = [f"{s:g} s" for s in KIND_CUTS_S]
    depth = max([len(lr.run.transitions) for lr in chosen] + [1])
    names += [f"end of segment {j}" for j in range(1, depth)]
    cuts = []
    for lr in chosen:
        t0 = int(lr.run.t[0])
        row = [t0 + int(s * 1e9) for s in KIND_CUTS_S]
        starts = [t for t, _ in lr.run.transitions[1:]]
        row += [starts[j] if j < len(starts) else None for j in range(depth - 1)]
        cuts.append(row)
    return names, cuts


def kind_report(
    runs: Sequence[LabelledRun], *, base: int, max_speed: float, max_jump: float | None = None, repeats: int = 5,
    n_jobs: int = 1, holdout: float = 0.3, estimator=None,
) -> dict[str, Any]:  # fmt: skip
    """The failure-kind figures on dev runs: CV of the model beside the majority and duration-only
    baselines and the ablations (no timing, with the wrench, no grammar, training kinds only),
    "how early", and a held-out split (train on ``1 - holdout`` of the runs, test on the rest).
    ``estimator``: the per-axis classifier (default: the model's random forest). ``max_jump``: the
    jump cap of one sample (m; default: ``max_speed``'s, as the model's task has it)."""
    from pagstream.encoders import default_max_jump
    from pagstream.kind import KindClassifier, KindSettings, default_columns, feature_names, kind_matrix

    jump = default_max_jump(max_speed) if max_jump is None else max_jump
    settings = KindSettings(max_speed=max_speed, max_jump=jump, base=base)
    X, y, groups = kind_matrix(runs, settings)
    if len(set(y.tolist())) < 2:
        raise InputError(f"the kind report needs failed runs of two kinds or more; these have {len(set(y.tolist()))}")
    cut_names, cut_ends = kind_cut_times(runs)
    cuts = [kind_matrix(runs, settings, end_ns=[row[c] for row in cut_ends])[0] for c in range(len(cut_names))]
    dur = [feature_names(True).index("duration_s")]
    variants = {
        "kind model": ({}, "any"),
        "without timing": ({"timing": False}, "any"),
        "with wrench": ({"wrench": True}, "any"),
        "without grammar": ({"grammar": False}, "any"),
        "training kinds only": ({}, "known"),
        "with roll/pitch/yaw": ({"euler": True}, "any"),
    }
    est = {
        n: KindClassifier(estimator, columns=default_columns(**kw, settings=settings), combine=c)
        for n, (kw, c) in variants.items()
    }
    est["duration only"] = KindClassifier(estimator, columns=dur, combine="any")
    flags = kind_label_check(X, y, default_columns(settings=settings))
    consistent = ~np.isin(np.arange(y.size), [f["row"] for f in flags])
    out = kind_cv(X, y, est, repeats=repeats, cuts=cuts, n_jobs=n_jobs, subset=consistent)
    out["label_flags"] = [{**f, "run": str(groups[f["row"]]), "kind": str(y[f["row"]])} for f in flags]
    out["cut_names"] = cut_names
    out["holdout"] = kind_holdout(X, y, est["kind model"], holdout, seeds=repeats, subset=consistent)
    out["kinds"] = {k: int(v) for k, v in zip(*np.unique(y, return_counts=True), strict=True)}
    out["magnitude"] = kind_magnitudes(runs, X, default_columns(settings=settings), repeats=repeats)
    return out


def kind_magnitudes(runs: Sequence[LabelledRun], X: np.ndarray, columns: Sequence[int], repeats: int = 5) -> dict:
    """The bonus: each axis's deviation size (the runs' ``deviation`` metadata, m or rad) regressed
    from the kind features of the runs where that axis is active (5-fold CV over them, ``repeats``
    seeds), against the training folds' median; mean and median absolute errors. The regressor is
    robust to a mislabelled size (HIRO has ``+x0.100``, 100 mm among 7-10 mm): a random forest of
    200 trees with at least 3 runs per leaf whose answer is the median of its trees, not the mean."""
    from sklearn.ensemble import RandomForestRegressor
    from sklearn.model_selection import KFold

    from pagstream.kind import parse_deviation

    chosen = [lr for lr in runs if lr.run.outcome == "failure" and lr.run.kind]
    dev = [parse_deviation(lr.run.metadata.get("deviation", "")) or {} for lr in chosen]
    out = {}
    for axis in dict.fromkeys(a for d in dev for a in d):
        rows = np.array([i for i, d in enumerate(dev) if axis in d])
        if rows.size < 10:
            continue
        target = np.array([abs(dev[i][axis]) for i in rows])
        errs, base = [], []
        for r in range(repeats):
            for tr, te in KFold(5, shuffle=True, random_state=r).split(rows):
                reg = RandomForestRegressor(200, min_samples_leaf=3, random_state=0)
                reg.fit(X[rows[tr]][:, columns], target[tr])
                Xte = X[rows[te]][:, columns]
                errs.append(np.abs(np.median([t.predict(Xte) for t in reg.estimators_], axis=0) - target[te]))
                base.append(np.abs(np.median(target[tr]) - target[te]))
        e, b = np.concatenate(errs), np.concatenate(base)
        out[axis] = {"n": int(rows.size), "mae": float(e.mean()), "median_mae": float(b.mean()),
                     "medae": float(np.median(e)), "median_medae": float(np.median(b)),
                     "beats_median": bool(e.mean() < b.mean())}  # fmt: skip
    return out


LABEL_CHECK_P = 0.3
"""A run's label is flagged when the other runs' forest (out of bag) gives its sign on some axis
less than this probability."""


def kind_label_check(X: np.ndarray, y: np.ndarray, columns: Sequence[int], p_min: float = LABEL_CHECK_P) -> list[dict]:
    """Runs whose motion says another sign than their label on some axis (signed-axis kinds): per
    axis a random forest (200 trees, seed 0) on all runs, and each run scored by the trees that
    did not see it (out of bag); flagged when P(its label's sign) < ``p_min``. Evidence of label
    noise, not a proof: a rare, genuinely different run can be flagged too. One dict per flag:
    row, axis, label sign, the likeliest sign and P(label)."""
    from sklearn.ensemble import RandomForestClassifier

    from pagstream.kind import parse_kind, signed_axes

    axes = signed_axes(np.unique(y).tolist())
    if axes is None or y.size < 10:
        return []
    lab = np.array([[parse_kind(k).get(a, 0) for a in axes] for k in y.tolist()])
    out = []
    for j, axis in enumerate(axes):
        if len(set(lab[:, j].tolist())) < 2:
            continue
        rf = RandomForestClassifier(200, max_features=0.3, oob_score=True, random_state=0)
        with expected_fit_warnings(), np.errstate(all="ignore"):
            oob = rf.fit(X[:, list(columns)], lab[:, j]).oob_decision_function_
        oob = np.nan_to_num(oob, nan=1.0 / len(rf.classes_))  # a run every tree saw: no verdict
        p = oob[np.arange(y.size), np.searchsorted(rf.classes_, lab[:, j])]
        for i in np.flatnonzero(p < p_min).tolist():
            best = int(rf.classes_[int(np.argmax(oob[i]))])
            out.append({"row": i, "axis": axis, "label": int(lab[i, j]), "motion": best, "p_label": float(p[i])})
    return out


def kind_holdout(
    X: np.ndarray, y: np.ndarray, est, fraction: float, seeds: int = 5, subset: np.ndarray | None = None
) -> dict[str, Any] | None:
    """Train on a stratified ``1 - fraction`` of the runs, test on the rest (kinds with one run
    stay in training), for seeds 0..seeds-1; the mean figures and the test size, and given
    ``subset`` (a boolean mask of the runs) the figures on the test runs in it (``"subset"``)."""
    from sklearn.model_selection import train_test_split

    vals, counts = np.unique(y, return_counts=True)
    single = np.isin(y, vals[counts < 2])
    idx = np.flatnonzero(~single)
    if (counts >= 2).sum() < 2 or round(fraction * idx.size) < (counts >= 2).sum():
        return None  # too few runs per kind to hold some out
    per, sub = [], []
    with expected_fit_warnings():
        for s in range(seeds):
            tr, te = train_test_split(idx, test_size=fraction, stratify=y[idx], random_state=s)
            tr = np.r_[tr, np.flatnonzero(single)]
            pred = np.asarray(clone(est).fit(X[tr], y[tr]).predict(X[te])).astype(str)
            per.append(_kind_scores(y[te], pred))
            keep = np.ones(te.size, bool) if subset is None else subset[te]
            sub.append(_kind_scores(y[te][keep], pred[keep]))
    out = {**_mean_scores(per), "test_runs": int(len(te)), "train_runs": int(len(tr)), "seeds": seeds}
    if subset is not None:
        out["subset"] = _mean_scores(sub)
    return out


def _kind_line(name: str, s: dict[str, Any]) -> str:
    axes = ", ".join(f"{a} {v:.1%}" for a, v in s["axis_accuracy"].items())
    return f"  {name:<20} accuracy {s['accuracy']:6.1%}  balanced {s['balanced_accuracy']:6.1%}" + (
        f"  per-axis sign: {axes}" if axes else ""
    )


def _magnitude_lines(mag: dict[str, Any]) -> list[str]:
    """``kind_magnitudes``'s figures as lines of text (m or rad)."""
    if not mag:
        return []
    lines = ["deviation size per active axis (runs' deviation metadata; 5-fold CV; absolute errors, m or rad):"]
    for a, m in mag.items():
        verdict = "beats" if m["beats_median"] else "does not beat"
        lines.append(
            f"  {a:<4} {m['n']:>3} runs: mean {m['mae']:.4g} vs {m['median_mae']:.4g} (training median; {verdict} it);"
            f" median {m['medae']:.4g} vs {m['median_medae']:.4g}"
        )
    return lines


def _flag_lines(rep: dict[str, Any]) -> list[str]:
    """The label check's flags and the kind model's figures on the runs not flagged."""
    flags = rep.get("label_flags") or []
    if not flags:
        return []
    sign = {-1: "-", 0: "0", 1: "+"}
    n_flagged = len({f["run"] for f in flags})
    lines = [f"runs whose motion disagrees with their label (out-of-bag forest per axis, P(label) < {LABEL_CHECK_P}):"]
    lines += [
        f"  {f['run']} ({f['kind']}): {f['axis']} labelled {sign[f['label']]}, moves like {sign[f['motion']]} "
        f"(P(label) {f['p_label']:.2f})"
        for f in flags
    ]
    if "subset" in rep:
        lines.append(
            f"kind model scored on the other {rep['n'] - n_flagged} runs only (same CV):"
            + _kind_line("", rep["subset"])[22:]
        )
    return lines


def format_kind_report(rep: dict[str, Any]) -> str:
    """``kind_report``'s figures as lines of text."""
    lines = [
        f"failure kind: {rep['n']} failed runs, {len(rep['kinds'])} kinds "
        f"({', '.join(f'{k} {v}' for k, v in rep['kinds'].items())})",
        f"stratified {rep['folds']}-fold CV, {rep['repeats']} repeats (seeds 0..{rep['repeats'] - 1}):",
    ]
    lines += [_kind_line(n, s) for n, s in rep["methods"].items()]
    lines += _flag_lines(rep)
    h = rep["holdout"]
    if h is not None:
        lines.append(
            f"held out ({h['train_runs']} runs to train, {h['test_runs']} to test, {h['seeds']} splits):"
            + _kind_line("", h)[22:]
        )
        if rep.get("label_flags") and "subset" in h:
            lines.append("  the same, scored on the test runs not flagged above:" + _kind_line("", h["subset"])[22:])
    lines += _magnitude_lines(rep.get("magnitude") or {})
    if "cuts" in rep:
        lines.append("how early (kind model trained on whole runs, tested on the runs cut at):")
        lines += [_kind_line(n, s) for n, s in zip(rep["cut_names"], rep["cuts"], strict=True)]
    return "\n".join(lines)


def evaluate_kind_model(model: TaskModel, runs: Sequence[LabelledRun]) -> dict[str, Any]:
    """A kind model on these runs: accuracy, balanced accuracy, per-axis sign accuracy, confusion,
    the majority and duration-only baselines (cross-validated on these runs), and how early."""
    from pagstream.kind import KindClassifier, feature_names, kind_matrix

    X, y, _ = kind_matrix(runs, model.kind_settings)
    sources = np.array([lr.run.source for lr in runs if lr.run.outcome == "failure" and lr.run.kind], dtype=str)
    if not y.size:
        raise InputError("no failed runs with a kind in these recordings")
    pred = np.asarray(model.estimator.predict(X)).astype(str)
    labels = sorted(set(model.classes) | set(y.tolist()))
    cut_names, cut_ends = kind_cut_times(runs)
    early = []
    for c in range(len(cut_names)):
        Xc = kind_matrix(runs, model.kind_settings, end_ns=[row[c] for row in cut_ends])[0]
        early.append(_kind_scores(y, model.estimator.predict(Xc)))
    base: dict[str, float | None] = {"majority": float(np.unique(y, return_counts=True)[1].max() / y.size)}
    base["duration_only"] = None
    if len(set(y.tolist())) > 1 and y.size >= 4:
        dur = KindClassifier(columns=[feature_names(True).index("duration_s")], combine="any")
        base["duration_only"] = kind_cv(X, y, {"d": dur}, repeats=1, folds=min(5, y.size))["methods"]["d"]["accuracy"]
    return {
        "task": "kind",
        "n": int(y.size),
        **_kind_scores(y, pred),
        "labels": labels,
        "confusion": confusion_matrix(y, pred, labels=labels).tolist(),
        "by_source": {
            src: float(accuracy_score(y[sources == src], pred[sources == src])) for src in sorted(set(sources))
        },
        "baselines": base,
        "how_early": dict(zip(cut_names, early, strict=True)),
    }
