"""What a study found: ``summary.md`` (per cell and defender: mean and spread over seeds,
collisions, fallback without attack) and heatmaps, from the rows of ``runs.parquet``."""

from __future__ import annotations

import math
from collections import Counter, defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from sim_harness.study.engine import tasks
from sim_harness.study.spec import Heatmap, Study
from sim_harness.study.version import code_version

_MAX_CATEGORIES = 10  # a sampled number with more distinct values is binned for a heatmap
_BINS = 6


def study_rows(study: Study, rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The rows of this study at this code version (others in the file are left out)."""
    by_key = {r["key"]: r for r in rows}
    return [by_key[t["key"]] for t in tasks(study) if t["key"] in by_key]


def results_version(study: Study, rows: list[dict[str, Any]]
                    ) -> tuple[list[dict[str, Any]], str]:
    """The rows to report and the code version they are of: this code's where the file has
    any of this study at it, else the version the file has most of this study's runs at
    (results of older code, shown as they are under this code's keys; a sweep would run
    them again)."""
    here = code_version()
    if study_rows(study, rows):
        return rows, here
    counts = Counter(r.get("code_version") for r in rows if r.get("study") == study.name)
    if not counts:
        return rows, here
    version = str(counts.most_common(1)[0][0])
    by_key = {r["key"]: r for r in rows}
    moved = []
    for now, then in zip(tasks(study), tasks(study, version), strict=True):
        if then["key"] in by_key:
            moved.append({**by_key[then["key"]], "key": now["key"]})
    return moved, version


def _n(count: int, noun: str) -> str:
    return f"{count} {noun}" if count == 1 else f"{count} {noun}s"


def _fmt(value: float | None, digits: int = 2) -> str:
    if value is None or not math.isfinite(value):
        return "-"
    return f"{value:.{digits}f}"


def _values(rows: list[dict[str, Any]], metric: str) -> np.ndarray:
    vals = [float(r[metric]) for r in rows if r.get(metric) is not None]
    return np.asarray(vals, dtype=float)


def cell_stats(rows: list[dict[str, Any]]) -> dict[str, Any]:
    gaps = _values(rows, "min_gap_m")
    late = _values(rows, "first_fallback_after_onset_s")
    return {
        "runs": len(rows),
        "min_gap_mean_m": float(gaps.mean()) if gaps.size else None,
        "min_gap_sd_m": float(gaps.std(ddof=1)) if gaps.size > 1 else None,
        "min_gap_worst_m": float(gaps.min()) if gaps.size else None,
        "collided": sum(bool(r["collided"]) for r in rows),
        "acc_pre_onset": float(_values(rows, "fallback_fraction_pre_onset").mean())
        if rows else None,
        "first_fallback_after_onset_s": float(late.mean()) if late.size else None,
        "fallback_runs": int(late.size),
        "switches": float(_values(rows, "mode_switches").mean()) if rows else None,
    }


def _grouped(study: Study, rows: list[dict[str, Any]]) -> dict[tuple[int, str],
                                                                 list[dict[str, Any]]]:
    groups: dict[tuple[int, str], list[dict[str, Any]]] = defaultdict(list)
    for r in rows:
        groups[r["cell"], r["defender"]].append(r)
    return groups


def summary_markdown(study: Study, rows: list[dict[str, Any]],
                     images: list[Path] | None = None, version: str | None = None) -> str:
    rows = study_rows(study, rows)
    groups = _grouped(study, rows)
    total = len(study.runs())
    lines = [f"# Study {study.name}: {study.scenario}, {', '.join(study.defenders)}", ""]
    if study.description:
        lines += [study.description, ""]
    lines += [f"{_n(len(study.cells), 'cell')} x {_n(len(study.defenders), 'defender')} x "
              f"{_n(study.seeds, 'seed')} (from {study.seed}) = {_n(total, 'run')}; "
              f"{len(rows)} in the results"
              + ("" if len(rows) == total else f", {total - len(rows)} not yet run") + ".", ""]
    here = code_version()
    if version and version != here:
        lines += [f"Results of code version `{version}`; this code is `{here}`, and "
                  "`platoon-sim sweep` would run them again.", ""]
    elif rows:
        lines += [f"Code version `{here}`.", ""]
    if study.fixed:
        lines += ["Fixed: " + ", ".join(f"`{k} = {v}`" for k, v in study.fixed.items()), ""]
    lines += ["Per cell and defender, over seeds: min gap over every pair (mean, sd, worst), "
              "runs that collided, the fraction of the time in ACC before the attack "
              "(fallback without attack), seconds from onset to the first fallback (mean over "
              "the runs that fell back, and how many), mode switches.", ""]
    for image in images or []:
        lines += [f"![{image.stem}]({image.name})", ""]
    if len(study.defenders) >= 2:
        lines += _overall(study, groups)
    axes = study.axis_names
    head = [*axes, "defender", "min gap m", "sd", "worst m", "collided", "ACC pre-onset",
            "1st fallback s", "switches"]
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for cell in study.cells:
        for d in study.defenders:
            s = cell_stats(groups.get((cell.index, d), []))
            if not s["runs"]:
                continue
            labels = [str(cell.labels[a]) if not isinstance(cell.labels[a], float)
                      else f"{cell.labels[a]:.4g}" for a in axes]
            row = [*labels, d, _fmt(s["min_gap_mean_m"], 3), _fmt(s["min_gap_sd_m"], 3),
                   _fmt(s["min_gap_worst_m"], 3), f"{s['collided']}/{s['runs']}",
                   _fmt(s["acc_pre_onset"], 3),
                   f"{_fmt(s['first_fallback_after_onset_s'])} ({s['fallback_runs']})",
                   _fmt(s["switches"], 0)]
            lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines) + "\n"


def _overall(study: Study, groups: dict[tuple[int, str], list[dict[str, Any]]]) -> list[str]:
    """Each defender against the first other one: in how many cells it has the larger mean
    min gap, and fewer collisions."""
    first = study.defenders[0]
    lines = ["| defender | vs | cells with a larger mean min gap | fewer collisions | "
             "more | mean difference m |", "|---|---|---|---|---|---|"]
    for d in study.defenders[1:]:
        wins = fewer = more = n = 0
        diffs = []
        for cell in study.cells:
            a, b = groups.get((cell.index, d), []), groups.get((cell.index, first), [])
            if not a or not b:
                continue
            sa, sb = cell_stats(a), cell_stats(b)
            if sa["min_gap_mean_m"] is None or sb["min_gap_mean_m"] is None:
                continue
            n += 1
            diff = sa["min_gap_mean_m"] - sb["min_gap_mean_m"]
            diffs.append(diff)
            wins += diff > 0
            fewer += sa["collided"] < sb["collided"]
            more += sa["collided"] > sb["collided"]
        lines.append(f"| {d} | {first} | {wins}/{n} | {fewer} | {more} | "
                     f"{_fmt(float(np.mean(diffs)) if diffs else None, 3)} |")
    return [*lines, ""]


# ---------------------------------------------------------------------------- heatmaps

def _axis_keys(study: Study, rows: list[dict[str, Any]], axis: str
               ) -> tuple[dict[int, Any], list[Any], list[str]]:
    """Per cell the category of ``axis``, the categories in order, and their labels."""
    values = {c.index: c.labels[axis] for c in study.cells}
    distinct = sorted(set(values.values()), key=_order)
    numeric = all(isinstance(v, int | float) and not isinstance(v, bool) for v in distinct)
    if numeric and len(distinct) > _MAX_CATEGORIES:
        rng = next((r for r in study.ranges if r.name == axis), None)
        lo, hi = min(distinct), max(distinct)
        log = rng is not None and rng.log
        edges = (np.geomspace(lo, hi, _BINS + 1) if log else np.linspace(lo, hi, _BINS + 1))
        cat = {i: int(min(np.searchsorted(edges, v, side="right") - 1, _BINS - 1))
               for i, v in values.items()}
        labels = [f"{edges[k]:.3g}-{edges[k + 1]:.3g}" for k in range(_BINS)]
        return cat, list(range(_BINS)), labels
    order = {v: k for k, v in enumerate(distinct)}
    return ({i: order[v] for i, v in values.items()}, list(range(len(distinct))),
            [f"{v:.4g}" if isinstance(v, float) else str(v) for v in distinct])


def _order(value: Any) -> tuple[int, Any]:
    if isinstance(value, int | float) and not isinstance(value, bool):
        return (0, value)
    return (1, str(value))


def heatmap_grid(study: Study, rows: list[dict[str, Any]], spec: Heatmap
                 ) -> dict[tuple[int, int], dict[str, Any]]:
    """Per facet (row, col): the matrix of the colour, the collisions, labels."""
    rows = study_rows(study, rows)
    groups = _grouped(study, rows)
    xs, x_order, x_labels = _axis_keys(study, rows, spec.x)
    ys, y_order, y_labels = _axis_keys(study, rows, spec.y)
    fr = _axis_keys(study, rows, spec.rows) if spec.rows else ({c.index: 0 for c in
                                                                study.cells}, [0], [""])
    fc = _axis_keys(study, rows, spec.cols) if spec.cols else ({c.index: 0 for c in
                                                                study.cells}, [0], [""])
    defenders = list(spec.compare) if spec.compare else [spec.defender]
    pooled: dict[tuple[int, int, int, int, str], list[dict[str, Any]]] = defaultdict(list)
    for cell in study.cells:
        at = (fr[0][cell.index], fc[0][cell.index], ys[cell.index], xs[cell.index])
        for d in defenders:
            pooled[(*at, d)].extend(groups.get((cell.index, d), []))
    out = {}
    for i in fr[1]:
        for j in fc[1]:
            value = np.full((len(y_order), len(x_order)), np.nan)
            crashes = np.zeros((len(defenders), len(y_order), len(x_order)), dtype=int)
            runs = np.zeros_like(crashes)
            for yi in y_order:
                for xi in x_order:
                    means = []
                    for k, d in enumerate(defenders):
                        got = pooled.get((i, j, yi, xi, d), [])
                        v = _values(got, spec.metric)
                        means.append(float(v.mean()) if v.size else np.nan)
                        crashes[k, yi, xi] = sum(bool(r["collided"]) for r in got)
                        runs[k, yi, xi] = len(got)
                    value[yi, xi] = means[0] - means[1] if spec.compare else means[0]
            out[i, j] = {"value": value, "collided": crashes, "runs": runs,
                         "x_labels": x_labels, "y_labels": y_labels,
                         "row_label": fr[2][i], "col_label": fc[2][j]}
    return out


_METRIC_WORDS = {"min_gap_m": "min gap over every pair, m",
                 "min_gap_target_m": "min gap of the attacked vehicle, m",
                 "fallback_fraction_pre_onset": "fraction in ACC before the attack",
                 "fallback_fraction_post_onset": "fraction in ACC after onset",
                 "first_fallback_after_onset_s": "s from onset to the first fallback",
                 "collided": "fraction of runs that collided",
                 "mode_switches": "mode switches",
                 "fallback_fraction_loss_pre_onset": "fraction out of CACC before the attack "
                 "for beacon loss",
                 "fallback_fraction_guard_pre_onset": "fraction out of CACC before the attack "
                 "by the guard",
                 "fallback_fraction_loss_post_onset": "fraction out of CACC after onset for "
                 "beacon loss",
                 "fallback_fraction_guard_post_onset": "fraction out of CACC after onset by "
                 "the guard",
                 "string_stable": "fraction of runs string stable"}


_FRACTIONS = frozenset({"fallback_fraction_pre_onset", "fallback_fraction_post_onset", "collided",
                        "fallback_fraction_loss_pre_onset", "fallback_fraction_guard_pre_onset",
                        "fallback_fraction_loss_post_onset",
                        "fallback_fraction_guard_post_onset", "string_stable"})


def heatmap_figure(study: Study, rows: list[dict[str, Any]], spec: Heatmap) -> Any:
    from onboard.runtime.plotting import pyplot

    plt = pyplot()
    grid = heatmap_grid(study, rows, spec)
    n_rows = max(i for i, _ in grid) + 1
    n_cols = max(j for _, j in grid) + 1
    first = grid[0, 0]
    fig, axes = plt.subplots(n_rows, n_cols, squeeze=False, sharex=True, sharey=True,
                             layout="constrained",
                             figsize=(1.0 + 0.75 * len(first["x_labels"]) * n_cols + 1.5,
                                      0.9 + 0.55 * len(first["y_labels"]) * n_rows + 0.8))
    values = np.concatenate([g["value"].ravel() for g in grid.values()])
    finite = values[np.isfinite(values)]
    words = _METRIC_WORDS.get(spec.metric, spec.metric)
    if spec.compare:
        lim = float(np.abs(finite).max()) if finite.size else 1.0
        lim = lim or 1.0
        cmap, vmin, vmax = "RdBu", -lim, lim
        label = f"{spec.compare[0]} - {spec.compare[1]}: {words}"
    elif spec.metric in _FRACTIONS:  # a share of time or of runs: on its whole scale
        cmap, vmin, vmax = "viridis", 0.0, 1.0
        label = f"{spec.defender}: {words}"
    else:
        cmap = "viridis"
        vmin = float(finite.min()) if finite.size else 0.0
        vmax = float(finite.max()) if finite.size else 1.0
        if vmax <= vmin:
            vmin, vmax = vmin - 0.5, vmax + 0.5
        label = f"{spec.defender}: {words}"
    image = None
    for (i, j), g in grid.items():
        ax = axes[i][j]
        image = ax.imshow(g["value"], origin="lower", cmap=cmap, vmin=vmin, vmax=vmax,
                          aspect="auto")
        for yi in range(g["value"].shape[0]):
            for xi in range(g["value"].shape[1]):
                v, crashed = g["value"][yi, xi], g["collided"][:, yi, xi]
                text = "" if not math.isfinite(v) else f"{v:.2f}"
                if crashed.any():
                    text += "\n\u00d7" + "|".join(str(int(c)) for c in crashed)
                ax.text(xi, yi, text, ha="center", va="center", fontsize=7,
                        color=_ink(image, v), fontweight="bold" if crashed.any() else "normal")
        ax.set_xticks(range(len(g["x_labels"])), g["x_labels"], rotation=30, fontsize=8)
        ax.set_yticks(range(len(g["y_labels"])), g["y_labels"], fontsize=8)
        title = ", ".join(t for t in (f"{spec.rows} {g['row_label']}" if spec.rows else "",
                                      f"{spec.cols} {g['col_label']}" if spec.cols else "")
                          if t)
        if title:
            ax.set_title(title, fontsize=8)
        if i == n_rows - 1:
            ax.set_xlabel(spec.x)
        if j == 0:
            ax.set_ylabel(spec.y)
    pooled = [a for a in study.axis_names if a not in (spec.x, spec.y, spec.rows, spec.cols)]
    marks = (f"\u00d7a|b: runs of {spec.compare[0]} | {spec.compare[1]} that collided"
             if spec.compare else "\u00d7n: runs that collided")
    fig.suptitle(f"{study.name} ({study.scenario}): {label}\nmean over seeds"
                 f"{' and ' + ', '.join(pooled) if pooled else ''}; {marks}", fontsize=9)
    assert image is not None
    fig.colorbar(image, ax=axes, shrink=0.8, label=label if len(label) < 50 else words)
    return fig


def _ink(image: Any, value: float) -> str:
    """Black on a light cell, white on a dark one."""
    if not math.isfinite(value):
        return "black"
    r, g, b, _ = image.cmap(image.norm(value))
    return "white" if 0.299 * r + 0.587 * g + 0.114 * b < 0.45 else "black"


def heatmap_name(spec: Heatmap, index: int) -> str:
    if spec.name:
        return spec.name
    what = f"{spec.compare[0]}-vs-{spec.compare[1]}" if spec.compare else str(spec.defender)
    return f"heatmap{index + 1}_{spec.metric}_{what}"


def write_reports(study: Study, rows: list[dict[str, Any]], out: Path,
                  plots: bool = True) -> list[Path]:
    """``out/summary.md`` and one PNG per heatmap of the study; the paths written."""
    rows, version = results_version(study, rows)
    images: list[Path] = []
    if plots and study_rows(study, rows):
        from onboard.runtime.plotting import PlotUnavailable, pyplot

        try:
            plt = pyplot()
        except PlotUnavailable:
            plt = None
        if plt is not None:
            for k, spec in enumerate(study.heatmaps):
                fig = heatmap_figure(study, rows, spec)
                path = out / f"{heatmap_name(spec, k)}.png"
                fig.savefig(path, dpi=110, bbox_inches="tight")
                plt.close(fig)
                images.append(path)
    summary = out / "summary.md"
    summary.write_text(summary_markdown(study, rows, images, version), encoding="utf-8")
    return [summary, *images]
