"""PNG plots of runs, like the paper's Figures 3 and 4. matplotlib is the `plot` extra."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from onboard.runtime.plotting import pyplot
from sim_harness.world import RunResult


def _pyplot() -> Any:  # the matplotlib.pyplot module
    return pyplot()


def plot_compare(results: dict[str, RunResult], title: str, out_dir: Path,
                 target_index: int = 1) -> list[Path]:
    """gap.png (vehicle 3's gap per baseline) and p_acc.png (P(acc|nr), P(a) of the game)."""
    plt = _pyplot()
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []

    onset = next((r.trace.onset_time_s for r in results.values()
                  if r.trace is not None and r.trace.onset_time_s is not None), None)
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5), width_ratios=(3, 2))
    for ax in axes:
        for name, result in results.items():
            trace = result.trace
            if trace is None:
                continue
            ax.plot(trace.t_s, trace.gap_m[:, target_index], label=name, lw=1.2)
            if result.collision_time_s is not None:
                ax.plot([result.collision_time_s], [0.0], "x", color="k", ms=8)
        if onset is not None:
            ax.axvline(onset, color="grey", ls="--", lw=0.8, label="attack onset")
        ax.set_xlabel("time (s)")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("gap of vehicle 3 to vehicle 2 (m)")
    axes[0].set_ylim(bottom=-0.1)
    axes[0].set_title(f"{title}: gap (x = collision)")
    axes[0].legend(loc="upper left", fontsize=8)
    if onset is not None:
        axes[1].set_xlim(onset - 2.0, onset + 14.0)
        axes[1].set_ylim(-0.1, 3.0)
        axes[1].set_title("around the attack")
    fig.tight_layout()
    path = out_dir / "gap.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    written.append(path)

    game_runs = {n: r for n, r in results.items()
                 if r.trace is not None and np.isfinite(r.trace.p_acc_given_nr).any()}
    if game_runs:
        fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
        for name, result in game_runs.items():
            trace = result.trace
            assert trace is not None
            axes[0].plot(trace.t_s, trace.p_acc_given_nr, label=f"{name} P(acc|nr)", lw=1)
            axes[1].plot(trace.t_s, trace.p_attack, label=f"{name} P(a)", lw=1)
        for ax in axes:
            if onset is not None:
                ax.axvline(onset, color="grey", ls="--", lw=0.8)
            ax.grid(alpha=0.3)
            ax.legend(loc="upper left", fontsize=8)
            ax.set_ylim(-0.05, 1.05)
        axes[0].set_ylabel("P(acc | nr)")
        axes[1].set_ylabel("P(a)")
        axes[1].set_xlabel("time (s)")
        axes[0].set_title(f"{title}: the defender's equilibrium over time")
        fig.tight_layout()
        path = out_dir / "p_acc.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)
    return written
