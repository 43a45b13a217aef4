"""What every follower did around a moment of a run: its mode and why, the beacons it held
and how old, eq. 6's filtered spacing error and bs, P(acc), its command and its gap.

    python bench/trace_run.py S3 --channel plexe --no-attack --seed 1 --around collision
    python bench/trace_run.py S3 --channel bursty --no-attack --seed 4714 --defender none

Prints one row every ``--every`` steps in the ``--window`` seconds before the moment
(``collision``, or a time in seconds).
"""

from __future__ import annotations

import argparse
from dataclasses import replace

from sim_harness.attack.strategy import AttackKind
from sim_harness.cli.args import _toml_value
from sim_harness.model.platoon import Platoon, VirtualClock, drive
from sim_harness.plan.params import coerce, plan
from sim_harness.virtual.world import CoreModes, InProcessLink


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scenario")
    ap.add_argument("--defender", default="game_am30")
    ap.add_argument("--channel", help="default: the scenario's")
    ap.add_argument("--sensors", help="default: the scenario's")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--no-attack", action="store_true")
    ap.add_argument("--around", default="collision")
    ap.add_argument("--window", type=float, default=6.0)
    ap.add_argument("--every", type=int, default=20)
    ap.add_argument("--set", action="append", default=[], metavar="NAME=VALUE")
    args = ap.parse_args()
    params: dict = {}
    if args.channel:
        params["channel.profile"] = args.channel
    if args.sensors:
        params["sensors.profile"] = args.sensors
    for item in args.set:
        name, _, value = item.partition("=")
        params[name] = coerce(name, _toml_value(value))
    rp = plan(args.scenario, args.defender, params, args.seed)
    world, attack = rp.scenario.world, rp.scenario.attack
    if args.no_attack:
        attack = replace(attack, kind=AttackKind.NONE)
    link = InProcessLink(attack, args.seed, world.n_vehicles, world.channel, world.dt_s)
    modes = CoreModes(rp.defence, args.seed, world.n_vehicles, attack.receiver_id,
                      world.channel.beacon_interval_s, world.spacing_policy,
                      world.sensors.radar_timeout_s(world.dt_s), world.lengths_m,
                      world.stated_radar_noise, world.lags_s)
    platoon = Platoon(world, args.seed, attack.receiver_id)
    rows: list[str] = []
    u_last: list[float] = [0.0] * world.n_vehicles

    def record(p: Platoon, lk: InProcessLink, ms: CoreModes) -> None:
        t = p.t_s
        cells = [f"{t:7.2f}"]
        for vid in range(2, p.n + 1):
            pred, lead = lk.received(vid)
            age_p = "  -  " if pred is None else f"{t - pred.sent_s:5.2f}"
            age_l = "  -  " if lead is None else f"{t - lead.sent_s:5.2f}"
            out = ms.outputs_of(vid)
            extra = ""
            if out is not None:
                eps = "   -  " if out.eps_filt_m is None else f"{out.eps_filt_m:+6.2f}"
                extra = f" r{int(out.reason):02x} eps{eps} p{out.p_acc:4.2f}"
            cells.append(f"| {vid} {p.modes[vid - 1].name:5s} gap{p.gaps[vid - 2]:5.2f} "
                         f"v{p.v[vid - 1]:5.2f} u{u_last[vid - 1]:+5.2f} "
                         f"age {age_p}/{age_l}{extra}")
        rows.append(" ".join(cells))

    original = platoon.advance

    def advance(u: list[float]) -> None:
        u_last[:] = u
        original(u)

    platoon.advance = advance  # type: ignore[method-assign]
    outcome = drive(platoon, link, modes, VirtualClock(), record)  # type: ignore[arg-type]
    dt = world.dt_s
    end = (len(rows) - 1) if args.around == "collision" else int(float(args.around) / dt)
    start = max(0, end - int(args.window / dt))
    print(f"outcome {outcome} at {platoon.t_s:.2f} s; pairs "
          f"{ {k: round(v, 3) for k, v in platoon.metrics.pairs().items()} }")
    print("t | vehicle mode gap speed command(prev) age(pred/leader) reason eps_filt p_acc")
    for row in rows[start:end + 1:args.every]:
        print(row)
    print(rows[min(end, len(rows) - 1)])


if __name__ == "__main__":
    main()
