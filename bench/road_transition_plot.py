"""One road run drawn where it leaves and rejoins CACC: the gaps, the target's mode and why,
its command against the manoeuvre's bounds, P(acc), and how old the beacons it holds are.

    python bench/road_transition_plot.py [--scenario road] [--channel bursty] [--seed 3]
                                          [--no-attack] [--out docs/img/road/transition.png]

The target is the scenario's attacked follower (vehicle 3); the attack is the scenario's
(BoilingFrog on 2->3 after 4 km) unless --no-attack.
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

import numpy as np

from onboard.core.messages import Mode, Reason
from sim_harness.attack.strategy import AttackKind
from sim_harness.model.platoon import drive
from sim_harness.plan.params import coerce, plan
from sim_harness.virtual.world import CoreModes, InProcessLink, Platoon, VirtualClock


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="road")
    ap.add_argument("--channel", default="bursty")
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--no-attack", action="store_true")
    ap.add_argument("--out", type=Path, default=Path("docs/img/road/transition.png"))
    args = ap.parse_args()
    params = {"channel.profile": coerce("channel.profile", args.channel)}
    p = plan(args.scenario, "game_am30", params, args.seed)
    world, attack = p.scenario.world, p.scenario.attack
    if args.no_attack:
        attack = replace(attack, kind=AttackKind.NONE)
    target = attack.receiver_id
    link = InProcessLink(attack, args.seed, world.n_vehicles, world.channel, world.dt_s)
    modes = CoreModes(p.defence, args.seed, world.n_vehicles, target,
                      world.channel.beacon_interval_s, world.spacing_policy,
                      world.sensors.radar_timeout_s(world.dt_s), world.lengths_m,
                      world.stated_radar_noise, world.lags_s)
    platoon = Platoon(world, args.seed, target)
    rows: list[tuple[float, ...]] = []
    commands = [0.0]

    def record(pl: Platoon, lk: InProcessLink, ms: CoreModes) -> None:
        pred, _ = lk.received(target)
        out = ms.outputs_of(target)
        age = np.nan if pred is None else pl.t_s - pred.sent_s
        rows.append((pl.t_s, *pl.gaps, float(pl.modes[target - 1] is not Mode.CACC),
                     0 if out is None else int(out.reason), 0.0 if out is None else out.p_acc,
                     age, commands[0], pl.v[target - 2], lk.attacker_p()))

    advance = platoon.advance

    def advanced(u: list[float]) -> None:
        commands[0] = u[target - 1]
        advance(u)

    platoon.advance = advanced  # type: ignore[method-assign]
    outcome = drive(platoon, link, modes, VirtualClock(), record)  # type: ignore[arg-type]
    data = np.array(rows)
    t, n = data[:, 0], world.n_vehicles - 1
    gaps, out, reason, p_acc = data[:, 1:1 + n], data[:, 1 + n], data[:, 2 + n], data[:, 3 + n]
    age, cmd = data[:, 4 + n], data[:, 5 + n]
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(4, 1, figsize=(11, 10), sharex=True,
                             height_ratios=(3, 1.2, 2, 1.6))
    for j in range(n):
        axes[0].plot(t, gaps[:, j], lw=1, label=f"{j + 2}:{j + 1}")
    axes[0].set_ylabel("gap (m)")
    axes[0].legend(loc="upper right", fontsize=8, ncol=n)
    onset = None if attack.kind is AttackKind.NONE else link.onset_s()
    causes = (("loss", int(Reason.BEACON_LOSS), "tab:orange"),
              ("hold", int(Reason.RETURN_HOLD), "tab:purple"),
              ("guard", int(Reason.POLICY | Reason.DWELL), "tab:red"))
    for name, bits, colour in causes:
        mask = (out > 0) & ((reason.astype(int) & bits) != 0)
        axes[1].fill_between(t, 0, 1, where=mask, color=colour, step="post", lw=0,
                             label=f"out of CACC: {name}")
    axes[1].set_yticks([])
    axes[1].legend(loc="upper right", fontsize=8, ncol=3)
    axes[1].set_ylabel(f"vehicle {target}")
    gains = world.manoeuvre
    axes[2].plot(t, cmd, lw=0.8, color="k", label=f"vehicle {target}'s command")
    axes[2].axhline(-gains.open_decel_mps2, color="tab:red", ls=":", lw=0.8,
                    label=f"opening bound below the predecessor (-{gains.open_decel_mps2:g})")
    axes[2].axhline(gains.close_accel_mps2, color="tab:green", ls=":", lw=0.8,
                    label=f"closing bound above it (+{gains.close_accel_mps2:g})")
    axes[2].plot(t, p_acc, lw=0.8, color="tab:blue", label="P(acc)")
    axes[2].set_ylabel("m/s^2 ; P(acc)")
    axes[2].legend(loc="lower right", fontsize=8, ncol=2)
    axes[3].plot(t, age, lw=0.6, color="tab:gray", label="age of the held predecessor beacon")
    timeout = world.cacc_timeout_s
    axes[3].axhline(timeout, color="tab:orange", ls="--", lw=0.8,
                    label=f"time-out {timeout:g} s")
    axes[3].set_ylabel("s")
    axes[3].set_xlabel("time (s)")
    axes[3].legend(loc="upper right", fontsize=8)
    for ax in axes:
        ax.grid(alpha=0.3)
        if onset is not None:
            ax.axvline(onset, color="grey", ls="--", lw=0.8)
    axes[0].set_title(f"{args.scenario} on {args.channel}, seed {args.seed}, game alpha_m 30 "
                      f"on vehicle {target}: {outcome}"
                      + ("" if onset is None else f", attack from {onset:.1f} s (dashed)"))
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=100)
    print(f"{args.out}: {outcome}, min gap {platoon.metrics.min_gap_m:.2f} m")


if __name__ == "__main__":
    main()
