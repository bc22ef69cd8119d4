"""PNG figures people look at: the codemap, confusion matrices, accuracy against k (matplotlib, Agg)."""

from __future__ import annotations

import os
import textwrap
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from pagstream.codemap import codemap_image, codemap_order  # noqa: E402
from pagstream.recorders.outputs import replacing  # noqa: E402

__all__ = ["plot_codemap", "plot_confusion", "plot_accuracy_vs_k", "evaluation_plots"]


def plot_codemap(
    rows: Sequence[np.ndarray], labels: Sequence[str], outcomes: Sequence[str], base: int, path, step: str = ""
) -> Path:
    """The paper's Fig. 5: one row per run, one column per symbol, colour = symbol, grouped by outcome;
    ``step`` (e.g. ``"1 mm"``) is named in the title."""
    order = codemap_order(outcomes, [""] * len(rows), labels)
    img = codemap_image([rows[i] for i in order], base)
    h = max(3.0, 0.22 * len(rows) + 1.2)
    fig, ax = plt.subplots(figsize=(12, h), dpi=100)
    ax.imshow(img, aspect="auto", interpolation="nearest")
    ax.set_yticks(range(len(order)))
    ax.set_yticklabels([f"{labels[i]} ({outcomes[i]})" for i in order], fontsize=7)
    ax.set_xlabel("symbol index along the path (1 symbol = 1 unit step)")
    at = f", step {step}" if step else ""
    ax.set_title(f"codemap: DCC{base} symbols per run{at}, successes first (grey = t, straight on; black = no symbol)")
    n_success = sum(o == "success" for o in outcomes)
    if 0 < n_success < len(rows):
        ax.axhline(n_success - 0.5, color="white", linewidth=2)
    fig.tight_layout()
    return _save(fig, path)


def plot_confusion(labels: Sequence[str], matrix: Sequence[Sequence[int]], title: str, path) -> Path:
    m = np.asarray(matrix, dtype=float)
    frac = m / np.maximum(m.sum(axis=1, keepdims=True), 1)
    fig, ax = plt.subplots(figsize=(max(4.8, 1.6 + 0.7 * len(labels)), 1.6 + 0.6 * len(labels)), dpi=100)
    ax.imshow(frac, cmap="Blues", vmin=0, vmax=1)
    for i in range(len(labels)):
        for j in range(len(labels)):
            ax.text(
                j, i, int(m[i, j]), ha="center", va="center", color="white" if frac[i, j] > 0.5 else "black", fontsize=8
            )
    ax.set_xticks(range(len(labels)))
    ax.set_xticklabels(labels, rotation=45, ha="right", fontsize=8)
    ax.set_yticks(range(len(labels)))
    ax.set_yticklabels(labels, fontsize=8)
    ax.set_xlabel("predicted")
    ax.set_ylabel("true")
    ax.set_title(textwrap.fill(title, 48), fontsize=9)
    fig.tight_layout()
    return _save(fig, path)


def plot_accuracy_vs_k(rows: Sequence[dict[str, Any]], task: str, path) -> Path:
    """Mean accuracy for each k of the paper protocol, one line per (method, encoder), one panel per data set."""
    rows = [r for r in rows if r["task"] == task]
    sets = sorted({r["dataset"] for r in rows}, key=lambda s: ["C", "B", "F", "BC", "CF", "BCF"].index(s))
    fig, axes = plt.subplots(1, len(sets), figsize=(4 * len(sets), 3.6), dpi=100, sharey=True, squeeze=False)
    for ax, ds in zip(axes[0], sets, strict=True):
        for r in rows:
            if r["dataset"] != ds or not (
                r["method"] in ("ours", "paper cut svc-linear", "paper interp svc-rbf") or "only" in r["method"]
            ):
                continue
            ks = sorted(int(k) for k in r["per_k"])
            ax.plot(
                ks,
                [r["per_k"][str(k)] if str(k) in r["per_k"] else r["per_k"][k] for k in ks],
                marker=".",
                label=f"{r['method']} ({r['encoder']})",
            )
        ax.set_title(f"{task}, set {ds}")
        ax.set_xlabel("k (folds)")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("accuracy")
    axes[0][-1].legend(fontsize=6, loc="lower right")
    fig.tight_layout()
    return _save(fig, path)


def _save(fig, path) -> Path:
    """Write the figure as ``path`` (in place only once complete); OutputError naming it if it cannot be."""
    p = Path(os.fspath(path))
    try:
        with replacing(p) as tmp:
            fig.savefig(tmp, format=p.suffix.lstrip(".") or "png")
    finally:
        plt.close(fig)
    return p


def evaluation_plots(paths, out: dict[str, Any], folder: Path, encoding) -> list[Path]:
    """PNGs of an evaluation: the recordings' codemap (``encoding``: ``pagstream.options.Encoding``),
    and whatever the evaluation ``out`` holds (confusion matrices of ``models``, accuracy against k
    of ``protocol``)."""
    from pagstream.options import step_text

    from .evaluate import load_labelled

    runs = load_labelled(paths, *encoding)
    base = encoding.base
    made = [
        plot_codemap(
            [r.grammar.symbol for r in runs],
            [r.run.run_id for r in runs],
            [r.run.outcome or "?" for r in runs],
            base,
            folder / "codemap.png",
            step_text(encoding.step),
        )
    ]
    for task, res in out.get("models", {}).items():
        if "confusion" in res:
            title = f"{task}: accuracy {res['accuracy']:.1%}, balanced {res['balanced_accuracy']:.1%} (n={res['n']})"
            made.append(plot_confusion(res["labels"], res["confusion"], title, folder / f"confusion-{task}.png"))
    if "protocol" in out:
        for task in ("behavior", "outcome"):
            made.append(plot_accuracy_vs_k(out["protocol"]["rows"], task, folder / f"accuracy-vs-k-{task}.png"))
    return made
