"""Detector metrics over generated runs: per class, per hour, and the delay that matters."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

DT_S = 0.01  # one beacon per 10 ms cycle


def evaluate(scores: np.ndarray, threshold: float, columns: dict[str, np.ndarray]
             ) -> dict[str, Any]:
    """Metrics of ``scores >= threshold`` against the labels of ``columns``."""
    label = columns["label"].astype(bool)
    report = scores >= threshold
    benign = ~label
    n_attack, n_benign = int(label.sum()), int(benign.sum())
    true_pos = int((report & label).sum())
    false_pos = int((report & benign).sum())
    delays: list[float | None] = []
    runs = columns["run"]
    t = columns["t_s"]
    for r in np.unique(runs):
        attacked = np.flatnonzero((runs == r) & label)
        if attacked.size == 0:
            continue
        hits = attacked[report[attacked]]
        delays.append(float(t[hits[0]] - t[attacked[0]]) if hits.size else None)
    found = [d for d in delays if d is not None]
    hours = n_benign * DT_S / 3600.0
    return {
        "attack_recall": true_pos / n_attack if n_attack else math.nan,
        "benign_recall": 1.0 - false_pos / n_benign if n_benign else math.nan,
        "benign_false_alarm_rate": false_pos / n_benign if n_benign else math.nan,
        "false_alarms_per_hour": false_pos / hours if hours else math.nan,
        "precision": true_pos / (true_pos + false_pos) if true_pos + false_pos else math.nan,
        "median_delay_s": float(np.median(found)) if found else None,
        "max_delay_s": float(max(found)) if found else None,
        "delays_s": delays,
        "detected_runs": len(found),
        "attacked_runs": len(delays),
        "attacked_samples": n_attack,
        "benign_samples": n_benign,
    }


def roc_pr_curves(scores: np.ndarray, label: np.ndarray) -> dict[str, np.ndarray]:
    order = np.argsort(-scores, kind="stable")
    y = label[order].astype(bool)
    tp = np.cumsum(y)
    fp = np.cumsum(~y)
    positives, negatives = max(int(y.sum()), 1), max(int((~y).sum()), 1)
    return {"fpr": fp / negatives, "tpr": tp / positives,
            "precision": tp / np.maximum(tp + fp, 1), "recall": tp / positives}


def auc(x: np.ndarray, y: np.ndarray) -> float:
    """Area under a curve given by points in x order (the trapezoid rule)."""
    xs = np.concatenate([[0.0], x])
    ys = np.concatenate([[y[0] if len(y) else 0.0], y])
    return float(np.sum(np.diff(xs) * (ys[1:] + ys[:-1]) / 2.0))


def operating_point(scores: np.ndarray, label: np.ndarray, threshold: float
                    ) -> dict[str, float]:
    """Where the model's threshold puts it on both curves."""
    report = scores >= threshold
    y = label.astype(bool)
    tp, fp = int((report & y).sum()), int((report & ~y).sum())
    return {"fpr": fp / max(int((~y).sum()), 1), "tpr": tp / max(int(y.sum()), 1),
            "precision": tp / (tp + fp) if tp + fp else 1.0}


def evaluation_figures(results: dict[str, tuple[np.ndarray, dict[str, np.ndarray], dict]],
                       settings: str = "", thresholds: dict[str, float] | None = None
                       ) -> tuple[Any, Any]:
    """The ROC / PR figure and the delay histogram of one or more models (name -> (scores,
    columns, metrics)); ``thresholds`` marks each model's operating point."""
    from sim_harness.reporting.plots import _pyplot

    plt = _pyplot()
    thresholds = thresholds or {}
    fig, (roc, pr) = plt.subplots(1, 2, figsize=(11, 4.8))
    for i, (name, (scores, columns, _)) in enumerate(results.items()):
        colour = f"C{i}"
        curves = roc_pr_curves(scores, columns["label"])
        area = auc(curves["fpr"], curves["tpr"])
        roc.plot(curves["fpr"], curves["tpr"], color=colour, label=f"{name} (AUC {area:.3f})")
        pr.plot(curves["recall"], curves["precision"], color=colour, label=name)
        if name in thresholds:
            op = operating_point(scores, columns["label"], thresholds[name])
            roc.plot([op["fpr"]], [op["tpr"]], "o", color=colour, ms=7,
                     label=f"{name} at its threshold {thresholds[name]:g}")
            pr.plot([op["tpr"]], [op["precision"]], "o", color=colour, ms=7,
                    label=f"{name} at its threshold {thresholds[name]:g}")
    roc.set_xscale("symlog", linthresh=1e-5)
    roc.set_xlabel("false alarm rate (per benign sample)")
    roc.set_ylabel("attack recall (per sample)")
    roc.set_title("ROC")
    pr.set_xlabel("recall")
    pr.set_ylabel("precision")
    pr.set_title("precision-recall")
    for ax in (roc, pr):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="lower right")
    fig.suptitle("detector on freshly simulated runs" + (f": {settings}" if settings else ""),
                 fontsize=10)
    fig.tight_layout()

    delay_fig, ax = plt.subplots(figsize=(7, 4.2))
    for name, (_, _, metrics) in results.items():
        delays = [d for d in metrics["delays_s"] if d is not None]
        missed = metrics["attacked_runs"] - len(delays)
        if delays:
            ax.hist(delays, bins=20, alpha=0.6,
                    label=f"{name}: {len(delays)} runs detected, {missed} missed")
    ax.set_xlabel("delay from attack onset to first detection (s)")
    ax.set_ylabel("runs")
    ax.yaxis.get_major_locator().set_params(integer=True)  # runs are counted, not measured
    ax.set_title("time to the first detection, per attacked run"
                 + (f"\n{settings}" if settings else ""), fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    delay_fig.tight_layout()
    return fig, delay_fig


def plot_evaluation(results: dict[str, tuple[np.ndarray, dict[str, np.ndarray], dict]],
                    out_dir: Path, settings: str = "",
                    thresholds: dict[str, float] | None = None) -> list[Path]:
    """roc_pr.png and delay.png (see :func:`evaluation_figures`)."""
    from sim_harness.reporting.plots import _pyplot

    plt = _pyplot()
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = [out_dir / "roc_pr.png", out_dir / "delay.png"]
    for fig, path in zip(evaluation_figures(results, settings, thresholds), paths, strict=True):
        fig.savefig(path, dpi=110)
        plt.close(fig)
    return paths
