"""``platoon-sim attacks``: the threat catalog, every attack with its parameters; and
``platoon-sim matrix``: every attack against every defender."""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable
from pathlib import Path

from onboard.runtime.cliutil import UsageError, int_at_least, positive_int
from sim_harness.attack.catalog import CATALOG, ThreatError, ThreatSpec, threat_spec
from sim_harness.cli.args import (
    add_channel_arguments,
    add_controller_arguments,
    add_detector_argument,
    chance_rates_from_args,
    channel_label,
    detector_model_from_args,
    world_overrides,
)
from sim_harness.experiments.matrix import (
    DEFENDERS,
    NO_ATTACK,
    MatrixSpec,
    attack_names,
    heatmap,
    markdown,
    run_matrix,
    sweep_matrix,
    text_table,
    write_csv,
)
from sim_harness.plan.scenarios import ScenarioError, scenario


def add_parsers(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser("attacks", help="the threat catalog: every attack, its parameters and "
                       "their defaults")
    p.add_argument("name", nargs="?", help="one attack (default: all)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=attacks_main)

    p = sub.add_parser("matrix", help="every attack of the catalog against every defender: "
                       "what the vehicles suffer and what the detector sees")
    p.add_argument("--scenario", default="S1", help="the world (default S1)")
    p.add_argument("--attacks", default="all", metavar="all|A,B",
                   help="attacks of the catalog (default all; platoon-sim attacks lists them)")
    p.add_argument("--defenders", default=",".join(DEFENDERS), metavar="D,D",
                   help=f"baselines (default {','.join(DEFENDERS)})")
    p.add_argument("--seeds", type=positive_int, default=20, help="seeds a cell (default 20)")
    p.add_argument("--seed", type=int_at_least(0), default=0, help="first seed (default 0)")
    p.add_argument("--workers", type=positive_int, help="processes (default: all cores; with "
                   "--sweep, the local Dask cluster's workers)")
    p.add_argument("--sweep", metavar="DIR", help="run on the sweep engine (Dask, the study "
                   "extra), its runs kept in DIR/runs.parquet: an interrupted matrix goes on "
                   "where it stopped, and a finished one is not run again")
    p.add_argument("--scheduler", metavar="ADDR", help="with --sweep: a Dask scheduler "
                   "(tcp://HOST:PORT or a scheduler file) instead of a local cluster")
    add_detector_argument(p, matrix=True)
    add_channel_arguments(p)
    add_controller_arguments(p, fallback=False)
    p.add_argument("--json", action="store_true",
                   help="print {attack: {defender: {...}}} as one JSON object")
    p.add_argument("--out", metavar="DIR", help="write matrix.csv, matrix.md, matrix.png and "
                   "matrix.json into DIR")
    p.set_defaults(func=matrix_main)


def spec_json(spec: ThreatSpec) -> dict[str, object]:
    return {"family": spec.family.value, "summary": spec.summary,
            "needs_keys": spec.needs_keys,
            "params": {p.name: {"default": p.default, "doc": p.doc,
                                **({"choices": list(p.choices)} if p.choices else
                                   {"min": p.lo, "max": p.hi})}
                       for p in spec.params}}


def attacks_main(args: argparse.Namespace) -> int:
    try:
        specs = [threat_spec(args.name)] if args.name else list(CATALOG.values())
    except ThreatError as err:
        raise UsageError(str(err)) from None
    if args.json:
        print(json.dumps({s.name: spec_json(s) for s in specs}, indent=2))
        return 0
    for spec in specs:
        keys = "  (injects pseudonyms: refused under [auth])" if spec.needs_keys else ""
        print(f"{spec.name}  [{spec.family.value}]{keys}\n    {spec.summary}")
        for p in spec.params:
            default = p.default if isinstance(p.default, str) else f"{p.default:g}"
            values = f"one of {', '.join(p.choices)}" if p.choices else f"{p.lo:g}..{p.hi:g}"
            print(f"    {p.name} = {default}  ({values}): {p.doc}")
    if not args.name:
        print("\nplatoon-sim run|compare SCENARIO --attack NAME --attack-param KEY=VALUE; "
              "every attack is greedy (each beacon from the onset) or --attacker intelligent "
              "(each beacon with the game's P(a)), on --link S->R or --all-links")
    return 0


def _defenders(text: str) -> tuple[str, ...]:
    names = tuple(dict.fromkeys(p.strip() for p in text.split(",") if p.strip()))
    bad = [n for n in names if n not in DEFENDERS]
    if not names or bad:
        raise UsageError(f"--defenders {text!r}: known defenders are "
                         f"{', '.join(DEFENDERS)}")
    return names


def matrix_progress(total: int, label: str = "matrix") -> Callable[[str], None]:
    """Runs done of ``total``: one line redrawn on a terminal, every twentieth elsewhere."""
    start = time.monotonic()
    count = [0]

    def say(_message: str) -> None:
        count[0] += 1
        if sys.stderr.isatty() or count[0] % max(1, total // 20) == 0 or count[0] == total:
            end = "\n" if not sys.stderr.isatty() or count[0] == total else ""
            print(f"\r{label}: {count[0]}/{total} runs, {time.monotonic() - start:.0f} s",
                  end=end, file=sys.stderr, flush=True)
    return say


def _on_the_engine(args: argparse.Namespace, spec: MatrixSpec) -> dict:
    from sim_harness.plan.params import PlanError
    from sim_harness.study.engine import Interrupted, progress_printer

    if args.scheduler and args.workers:
        raise UsageError("--workers sizes the local cluster; with --scheduler the cluster has "
                         "the workers it has")
    out = Path(args.sweep)
    try:
        matrix, outcome = sweep_matrix(spec, out, args.scheduler,
                                       args.workers, None if args.json else progress_printer())
    except Interrupted as stop:
        o = stop.outcome
        print(f"\nplatoon-sim: interrupted: {o.runs_cached + o.runs_new} of {o.runs_total} "
              f"runs are in {out / 'runs.parquet'}; the same command runs the rest",
              file=sys.stderr)
        raise SystemExit(130) from None
    except PlanError as err:
        raise UsageError(f"matrix --sweep: {err}") from None
    if not args.json:
        print(f"matrix on the sweep engine: {outcome.runs_total} runs, {outcome.runs_new} new, "
              f"{outcome.runs_cached} already in {out / 'runs.parquet'}, "
              f"{outcome.workers} workers ({outcome.scheduler})", file=sys.stderr)
    return matrix


def matrix_main(args: argparse.Namespace) -> int:
    try:
        attacks = attack_names(args.attacks)
        sc = scenario(args.scenario)
    except (ThreatError, ScenarioError) as err:
        raise UsageError(str(err)) from None
    defenders = _defenders(args.defenders)
    model = detector_model_from_args(args)
    spec = MatrixSpec(sc.name, attacks, defenders, args.seeds, args.seed, model,
                      chance_rates_from_args(args, model, (NO_ATTACK, *attacks)),
                      world_overrides(args))
    total = (len(attacks) + 1) * len(defenders) * args.seeds
    started = time.monotonic()
    if args.sweep:
        matrix = _on_the_engine(args, spec)
    else:
        if args.scheduler:
            raise UsageError("--scheduler runs the matrix on a Dask cluster: give --sweep DIR "
                             "for its runs")
        matrix = run_matrix(spec, matrix_progress(total), args.workers)
    wall = time.monotonic() - started
    judge = "game_am30" if "game_am30" in defenders else defenders[-1]
    title = (f"{sc.name}, {args.seeds} seeds, detector {args.detector}, channel "
             f"{channel_label(args)}: least gap (X: collisions)")
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        write_csv(matrix, out / "matrix.csv")
        (out / "matrix.md").write_text(
            f"{title}; detection metrics of {judge}'s target; * injects pseudonyms\n\n"
            + markdown(matrix, defenders, judge))
        (out / "matrix.json").write_text(json.dumps(matrix, indent=1) + "\n")
        heatmap(matrix, defenders, title, out / "matrix.png")
    if args.json:
        print(json.dumps(matrix))
        return 0
    print(f"{title}; detection metrics of {judge}'s target; * injects pseudonyms")
    print(text_table(matrix, defenders, judge))
    print("fallback without attack: " + ", ".join(
        f"{d} {matrix['none'][d]['fallback_fraction_post_onset']:.4f}" for d in defenders))
    print(f"{total} runs in {wall:.0f} s ({wall / total * 1000:.0f} ms a run of wall time)")
    return 0
