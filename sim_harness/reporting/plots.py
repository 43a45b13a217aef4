"""PNG plots of runs, like the paper's Figures 3 and 4. matplotlib is the `plot` extra."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from onboard.runtime.plotting import pyplot
from sim_harness.model.result import RunResult


def _pyplot() -> Any:  # the matplotlib.pyplot module
    return pyplot()


def coinciding(curves: dict[str, np.ndarray]) -> list[list[str]]:
    """Groups of names whose curves are the same, point for point (one hides the others)."""
    groups: list[list[str]] = []
    for name, curve in curves.items():
        for group in groups:
            first = curves[group[0]]
            if first.shape == curve.shape and np.allclose(first, curve, atol=1e-9):
                group.append(name)
                break
        else:
            groups.append([name])
    return [g for g in groups if len(g) > 1]


def compare_figures(results: dict[str, RunResult], title: str, target_index: int = 1
                    ) -> tuple[Any, Any | None]:
    """The gap figure (the target's gap per baseline, the whole run and around the attack)
    and, where a game was played, the equilibrium figure (P(acc | nr) and P(a))."""
    plt = _pyplot()
    traced = {n: r for n, r in results.items() if r.trace is not None}
    onset = next((r.trace.onset_time_s for r in traced.values()
                  if r.trace is not None and r.trace.onset_time_s is not None), None)
    vehicle = target_index + 2
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.8), width_ratios=(3, 2))
    for ax in axes:
        for name, result in traced.items():
            trace = result.trace
            assert trace is not None
            ax.plot(trace.t_s, trace.gap_m[:, target_index], label=name, lw=1.2)
            if result.collision_time_s is not None:
                ax.plot([result.collision_time_s], [0.0], "x", color="k", ms=8, mew=2,
                        clip_on=False, zorder=5)
        if onset is not None:
            ax.axvline(onset, color="grey", ls="--", lw=0.8, label="attack onset")
        ax.set_xlabel("time (s)")
        ax.set_ylabel(f"gap of vehicle {vehicle} to vehicle {vehicle - 1} (m)")
        ax.grid(alpha=0.3)
    axes[0].set_ylim(bottom=-0.1)
    axes[0].set_title(f"{title}: gap (x = collision)")
    axes[0].legend(loc="upper left", fontsize=8)
    if onset is not None:
        axes[1].set_xlim(onset - 2.0, onset + 14.0)
        axes[1].set_ylim(-0.1, 3.0)
        axes[1].set_title("around the attack")
    hidden = coinciding({n: r.trace.gap_m[:, target_index] for n, r in traced.items()
                         if r.trace is not None})
    if hidden:
        note = "; ".join(" = ".join(g) for g in hidden)
        axes[0].text(0.99, 0.02, f"the same curve: {note}", transform=axes[0].transAxes,
                     ha="right", va="bottom", fontsize=8,
                     bbox={"facecolor": "white", "alpha": 0.8, "edgecolor": "none"})
    fig.tight_layout()

    game_runs = {n: r for n, r in traced.items()
                 if r.trace is not None and np.isfinite(r.trace.p_acc_given_nr).any()}
    if not game_runs:
        return fig, None
    eq, (ax_acc, ax_a) = plt.subplots(2, 1, figsize=(9, 6.4), sharex=True)
    for name, result in game_runs.items():
        trace = result.trace
        assert trace is not None
        ax_acc.plot(trace.t_s, trace.p_acc_given_nr, label=f"{name} P(acc|nr)", lw=1)
        ax_a.plot(trace.t_s, trace.p_attack, label=f"{name} P(a)", lw=1)
    for ax in (ax_acc, ax_a):
        if onset is not None:
            ax.axvline(onset, color="grey", ls="--", lw=0.8, label="attack onset")
        ax.grid(alpha=0.3)
        ax.legend(loc="upper left", fontsize=8)
        ax.set_ylim(-0.05, 1.05)
    ax_acc.set_ylabel("P(acc | nr)")
    ax_a.set_ylabel("P(a)")
    ax_a.set_xlabel("time (s)")
    ax_acc.set_title(f"{title}: the defender's equilibrium over time")
    eq.text(0.5, 0.005, "P(a) = 1 before the onset is the equilibrium, not an attack: with no "
            "spacing error (bs = -kc) the attacker's best reply is to attack and the "
            "defender's, at nr, CACC", ha="center", va="bottom", fontsize=7.5, wrap=True)
    eq.tight_layout(rect=(0, 0.04, 1, 1))
    return fig, eq


def plot_compare(results: dict[str, RunResult], title: str, out_dir: Path,
                 target_index: int = 1) -> list[Path]:
    """gap.png and p_acc.png (see :func:`compare_figures`)."""
    plt = _pyplot()
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for fig, name in zip(compare_figures(results, title, target_index), ("gap.png",
                                                                         "p_acc.png"),
                         strict=True):
        if fig is None:
            continue
        path = out_dir / name
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)
    return written
