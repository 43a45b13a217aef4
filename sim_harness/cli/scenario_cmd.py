"""``platoon-sim run``, ``compare`` and ``table1``."""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
from enum import Enum
from pathlib import Path
from typing import Any

from onboard.core.config import DefenderKind
from onboard.core.payoffs import PayoffConfig
from onboard.runtime.cliutil import UsageError, int_at_least, positive_int
from onboard.runtime.plotting import PlotUnavailable
from sim_harness.cli.args import (
    add_channel_arguments,
    add_detector_argument,
    add_scenario_arguments,
    chance_rates_from_args,
    channel_from_args,
    channel_label,
    channel_overrides,
    cli_job,
    detector_model_from_args,
    overrides_from_args,
    sensor_overrides,
    vehicle_overrides,
    with_mcap,
)
from sim_harness.experiments.pool import Job, run_jobs, seeds
from sim_harness.model.channel import PROFILES, stationary_loss
from sim_harness.model.metrics import window_utilities
from sim_harness.model.result import RunResult
from sim_harness.plan.baselines import ALIASES, BASELINES, NAMES
from sim_harness.reporting.plots import plot_compare
from sim_harness.virtual.summary import seeds_summary

PAPER_S1 = {name: b.paper_s1 for name, b in BASELINES.items()}
PAPER_TABLE1 = {("greedy", "rule"): (-7.1, 7.1), ("greedy", "game"): (-11.0, 9.3),
                ("intelligent", "rule"): (-8.8, 8.8), ("intelligent", "game"): (-10.4, 9.0)}


def add_parsers(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("run", help="run one baseline of a scenario")
    add_scenario_arguments(p)
    p.add_argument("--defender", choices=NAMES, default="game_am30",
                   help="which baseline defends vehicle 3 (default game_am30)")
    p.set_defaults(func=run_main)

    p = sub.add_parser("compare", help="every baseline of a scenario side by side")
    add_scenario_arguments(p)
    p.set_defaults(func=compare_main)

    p = sub.add_parser("table1", help="Table 1: utilities of attacker x defender pairings")
    p.add_argument("--seed", type=int_at_least(0), default=0, help="first seed")
    p.add_argument("--seeds", type=positive_int, default=3, help="number of seeds")
    add_detector_argument(p)
    add_channel_arguments(p)
    p.add_argument("--json", action="store_true", help="print one JSON list")
    p.set_defaults(func=table1_main)

    p = sub.add_parser("channel", help="the V2V channel profiles and every parameter")
    p.add_argument("profile", nargs="?", help="one profile, or a TOML file, in full "
                   "(default: every profile, what each sets over ideal)")
    p.add_argument("--channel-set", action="append", default=[], metavar="KEY=VALUE",
                   help="a parameter over the profile (repeatable)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=channel_main)

    p = sub.add_parser("sensors", help="the sensor profiles and every parameter")
    p.add_argument("profile", nargs="?", help="one profile, or a TOML file, in full "
                   "(default: every profile, what each sets over paper)")
    p.add_argument("--sensors-set", action="append", default=[], metavar="KEY=VALUE",
                   help="a parameter over the profile (repeatable)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=sensors_main)

    p = sub.add_parser("baselines", help="the defenders runs are compared with (one table for "
                       "run, compare, table1, matrix, sweep, demo and live)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=baselines_main)


def _jobs(args: argparse.Namespace, baselines: tuple[str, ...]) -> tuple[list[Job], list[str]]:
    overrides = overrides_from_args(args)
    jobs = [cli_job(args.scenario, baseline, seed, overrides, record=bool(args.plot))
            for baseline in baselines for seed in seeds(args.seed, args.seeds)]
    jobs = with_mcap(jobs, args.mcap)
    return jobs, [j.plan.defender for j in jobs]


def _grouped(names: list[str], results: list[RunResult]) -> dict[str, list[RunResult]]:
    grouped: dict[str, list[RunResult]] = {}
    for name, result in zip(names, results, strict=True):
        grouped.setdefault(name, []).append(result)
    return grouped


def _print_table(summaries: dict[str, dict], paper: dict[str, str] | None,
                 loss: bool = False) -> None:
    """``loss``: with the share of the ACC time each side of onset that beacon loss caused."""
    header = (f"{'baseline':10s} {'min gap m':>9s} {'target m':>8s} {'collided':>8s} "
              f"{'coll. after onset s':>19s} {'ACC pre':>8s} {'ACC post':>8s} {'1st ACC s':>9s} "
              f"{'switches':>8s}")
    if loss:
        header += f" {'loss pre':>8s} {'loss post':>9s}"
    if paper:
        header += "  paper"
    print(header)
    print("(min gap: over every follower pair; target: the attacked follower to its "
          "predecessor" + ("; loss: the time in ACC for want of fresh beacons)" if loss else ")"))
    for name, s in summaries.items():
        after = s["collision_after_onset_s"]
        first = s["first_fallback_after_onset_s"]
        line = (f"{name:10s} {s['min_gap_m']:9.3f} {s['min_gap_target_m']:8.3f} "
                f"{('yes' if s['collided'] else 'no'):>8s} "
                f"{'-' if after is None else f'{after:.2f}':>19s} "
                f"{100 * s['fallback_fraction_pre_onset']:7.3f}% "
                f"{100 * s['fallback_fraction_post_onset']:7.2f}% "
                f"{'-' if first is None else f'{first:.2f}':>9s} {s['mode_switches']:8.0f}")
        if loss:
            line += (f" {100 * s['fallback_fraction_loss_pre_onset']:7.3f}% "
                     f"{100 * s['fallback_fraction_loss_post_onset']:8.2f}%")
        if paper:
            line += f"  {paper.get(name, '')}"
        print(line)


def _print_string_stability(summaries: dict[str, dict]) -> None:
    """The manoeuvres' measures: per follower the largest spacing error and the speed
    amplification over its predecessor (L2), and whether the run was string stable."""
    print(f"\n{'baseline':10s} {'max spacing error, followers 2/3/4':>36s} "
          f"{'speed amplification L2':>24s} {'string stable':>13s}")
    for name, s in summaries.items():
        ss = s["string_stability"]
        followers = ss["followers"].values()
        errors = " / ".join(f"{1000 * f['max_spacing_error_m']:.0f}" for f in followers)
        amps = " / ".join(f"{f['speed_amplification']['l2']:.3f}" for f in followers)
        print(f"{name:10s} {errors + ' mm':>36s} {amps:>24s} "
              f"{('yes' if ss['string_stable'] else 'no'):>13s}")


def _maybe_plot(args: argparse.Namespace, runs: dict[str, RunResult], title: str) -> None:
    if not args.plot:
        return
    try:
        written = plot_compare(runs, title, Path(args.plot))
    except PlotUnavailable as err:
        raise UsageError(f"{err}") from err
    if not args.json:
        for path in written:
            print(f"wrote {path}")


def _said_mcap(args: argparse.Namespace, jobs: list[Job]) -> None:
    if args.mcap and not args.json:
        for job in jobs:
            print(f"wrote {job.mcap}")


def run_main(args: argparse.Namespace) -> int:
    jobs, _ = _jobs(args, (args.defender,))
    results = run_jobs(jobs)
    _said_mcap(args, jobs)
    summary = seeds_summary(results, args.seed)
    if args.json:
        print(json.dumps({args.defender: summary}, indent=2))
    else:
        world = jobs[0].plan.scenario.world
        _print_table({args.defender: summary}, None, loss=world.channel != PROFILES["ideal"])
        if world.duration_s is not None:
            _print_string_stability({args.defender: summary})
    _maybe_plot(args, {args.defender: results[0]}, f"{args.scenario.upper()} seed {args.seed}")
    return 0


def compare_main(args: argparse.Namespace) -> int:
    jobs, names = _jobs(args, tuple(BASELINES))
    results = run_jobs(jobs)
    _said_mcap(args, jobs)
    grouped = _grouped(names, results)
    summaries = {name: seeds_summary(rs, args.seed) for name, rs in grouped.items()}
    if args.json:
        print(json.dumps(summaries, indent=2))
    else:
        sc = jobs[0].plan.scenario
        print(f"{sc.name}: {sc.description}; channel {channel_label(args)}; seeds "
              f"{args.seed}..{args.seed + args.seeds - 1}")
        ideal = sc.world.channel == PROFILES["ideal"]
        # the paper's figures are of its radio, which loses nothing
        paper = PAPER_S1 if sc.name == "S1" and not args.no_attack and ideal else None
        _print_table(summaries, paper, loss=not ideal)
        if sc.world.duration_s is not None:  # one of the field's manoeuvres
            _print_string_stability(summaries)
    _maybe_plot(args, {name: rs[0] for name, rs in grouped.items()},
                f"{args.scenario.upper()} seed {args.seed}")
    return 0


def table1_rows(first_seed: int, n_seeds: int, detector_model: str | None = None,
                channel: dict[str, Any] | None = None, chance_rates: str = "card"
                ) -> list[dict]:
    """``channel``: ``channel.*`` overrides (``args.channel_overrides``)."""
    overrides: dict[str, Any] = {"detector.model": detector_model or "stochastic",
                                 "detector.chance_rates": chance_rates, **(channel or {})}
    utilities = PayoffConfig(alpha_m=30.0)
    pairings = [(atk, dfn) for atk in ("greedy", "intelligent") for dfn in ("rule", "game")]
    jobs = [cli_job("S1", dfn, seed, {**overrides, "attack.kind": atk}, record=True)
            for atk, dfn in pairings for seed in seeds(first_seed, n_seeds)]
    results = run_jobs(jobs)
    tpr, fpr = 0.34, 0.0
    if detector_model is not None:
        from onboard.runtime.scorers import chance_rates_of

        tpr, fpr = chance_rates_of(detector_model, chance_rates)
    rows = []
    for i, (atk, dfn) in enumerate(pairings):
        chunk = results[i * n_seeds:(i + 1) * n_seeds]
        kind = DefenderKind.RULE if dfn == "rule" else DefenderKind.GAME
        ws = [window_utilities(r.trace, utilities, kind, tpr, fpr) for r in chunk
              if r.trace is not None]

        def mean(values: list[float]) -> float:
            return round(sum(values) / len(values), 2)

        rows.append({
            "attacker": atk, "defender": dfn,
            "realized": [mean([w.attacker_realized for w in ws]),
                         mean([w.defender_realized for w in ws])],
            "expected": [mean([w.attacker_expected for w in ws]),
                         mean([w.defender_expected for w in ws])],
            "paper": list(PAPER_TABLE1[(atk, dfn)]),
            "min_gap_m": round(sum(r.min_gap_m for r in chunk) / len(chunk), 3),
            "collided_runs": sum(r.collided for r in chunk),
        })
    return rows


def table1_main(args: argparse.Namespace) -> int:
    model = detector_model_from_args(args)
    rows = table1_rows(args.seed, args.seeds, model,
                       {**channel_overrides(args), **sensor_overrides(args),
                        **vehicle_overrides(args)},
                       chance_rates_from_args(args, model))
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    print("Table 1 analog, S1, mean over 200-step windows after onset "
          f"(attacker, defender); channel {channel_label(args)}; seeds "
          f"{args.seed}..{args.seed + args.seeds - 1}")
    print(f"{'attacker':12s} {'defender':8s} {'realized':>16s} {'expected':>16s} {'paper':>14s}"
          f" {'min gap m':>9s}")
    for r in rows:
        print(f"{r['attacker']:12s} {r['defender']:8s} "
              f"{'(%.1f, %.1f)' % tuple(r['realized']):>16s} "
              f"{'(%.1f, %.1f)' % tuple(r['expected']):>16s} "
              f"{'(%.1f, %.1f)' % tuple(r['paper']):>14s} {r['min_gap_m']:9.3f}")
    return 0


def _plain(value: object) -> object:
    if isinstance(value, Enum):
        return value.value
    if isinstance(value, float) and math.isinf(value):
        return "inf"
    return value


def baselines_main(args: argparse.Namespace) -> int:
    """The baseline table: each defender, its alpha_m, whether it is attacked, the paper's
    S1 figure; the aliases after it."""
    rows = {name: {"defender": b.defender.value, "alpha_m": b.alpha_m, "attacked": b.attacked,
                   "summary": b.summary, "paper_s1": b.paper_s1}
            for name, b in BASELINES.items()}
    if args.json:
        print(json.dumps({"baselines": rows, "aliases": ALIASES}, indent=2))
        return 0
    print(f"{'baseline':<10} {'defender':<8} {'alpha_m':>7}  {'attacked':<8}  "
          f"{'paper S1':<26}  meaning")
    for name, row in rows.items():
        print(f"{name:<10} {row['defender']:<8} {row['alpha_m']:>7g}  "
              f"{'yes' if row['attacked'] else 'no':<8}  {row['paper_s1']:<26}  "
              f"{row['summary']}")
    for alias, name in ALIASES.items():
        print(f"{alias} is {name}")
    return 0


def sensors_main(args: argparse.Namespace) -> int:
    """Every sensor profile and what it sets over paper, or one profile (or file) in full."""
    from sim_harness.cli.args import checked_sensors, sensor_table_from_args
    from sim_harness.model.sensors import PROFILES as SENSORS

    paper = SENSORS["paper"]
    if args.profile is None and args.sensors_set:
        raise UsageError("--sensors-set needs a profile to set it over")
    if args.profile is None:
        chosen = dict(SENSORS)
    else:
        chosen = {args.profile: checked_sensors(args.profile, sensor_table_from_args(
            argparse.Namespace(sensors=args.profile, sensors_set=args.sensors_set)))}
    out = {name: {f.name: _plain(getattr(cfg, f.name)) for f in dataclasses.fields(cfg)
                  if args.profile is not None or getattr(cfg, f.name) != getattr(paper, f.name)}
           for name, cfg in chosen.items()}
    if args.json:
        print(json.dumps(out, indent=2))
        return 0
    for name, params in out.items():
        print(f"{name}:" + ("" if params else " (the paper's: the default)"))
        for key, value in params.items():
            print(f"  {key} = {value}")
    if args.profile is None:
        print("(each profile: what it sets over paper; platoon-sim sensors PROFILE: all of its "
              "parameters; docs/design.md gives their sources)")
    return 0


def channel_main(args: argparse.Namespace) -> int:
    """Every profile and what it sets over ideal, or one profile (or file) in full."""
    ideal = PROFILES["ideal"]
    if args.profile is None and args.channel_set:
        raise UsageError("--channel-set needs a profile to set it over")
    if args.profile is None:
        chosen = dict(PROFILES)
    else:
        chosen = {args.profile: channel_from_args(argparse.Namespace(
            channel=args.profile, channel_set=args.channel_set))}
    out = {}
    for name, cfg in chosen.items():
        params = {f.name: _plain(getattr(cfg, f.name)) for f in dataclasses.fields(cfg)
                  if args.profile is not None or getattr(cfg, f.name) != getattr(ideal, f.name)}
        out[name] = {"parameters": params, "airtime_s": cfg.airtime_s,
                     "random_loss": stationary_loss(cfg)}
    if args.json:
        print(json.dumps(out, indent=2))
        return 0
    for name, entry in out.items():
        cfg = chosen[name]
        print(f"{name}: a beacon every {cfg.beacon_interval_s:g} s, airtime "
              f"{1e6 * cfg.airtime_s:.0f} us, random loss {entry['random_loss']:.3g}")
        for key, value in entry["parameters"].items():
            print(f"  {key} = {value}")
    if args.profile is None:
        print("(each profile: what it sets over ideal; platoon-sim channel PROFILE: all of "
              "its parameters)")
    return 0
