"""``platoon-sim sweep`` (a study on Dask) and ``platoon-sim study show`` (its reports)."""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

from onboard.runtime.cliutil import UsageError, positive_int

STUDY_COPY = "study.toml"


def add_parsers(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "sweep", help="run a study (a grid or random sample of parameters) on Dask",
        description="Run every run of a study file that DIR's results do not hold yet, on "
        "an embedded local Dask cluster (one worker process per core) or an existing one "
        "(--scheduler), into DIR/runs.parquet (one row per run), then write DIR/summary.md "
        "and its heatmaps. Interrupted, it keeps every finished run: run it again to do "
        "the rest.")
    p.add_argument("study", nargs="?", help="the study file (TOML); see docs/studies.md")
    p.add_argument("--out", metavar="DIR", help="results and reports (created if absent)")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="an existing Dask scheduler, e.g. tcp://HOST:8786 (default: a local "
                   "cluster for this sweep)")
    p.add_argument("--workers", type=positive_int,
                   help="worker processes of the local cluster (default: one per core)")
    p.add_argument("--dry-run", action="store_true",
                   help="check the study and say how many runs it has and are done")
    p.add_argument("--no-plots", action="store_true", help="summary.md without heatmaps")
    p.add_argument("--parameters", action="store_true",
                   help="list every parameter a study can set, with its type and its value "
                   "in S1 (or in the scenario given as STUDY: S2, S3), and exit")
    p.add_argument("--json", action="store_true",
                   help="print runs_total, runs_new, runs_cached, wall_s, workers as JSON")
    p.set_defaults(func=sweep_main)

    show = sub.add_parser("study", help="the reports of a study's results",
                          description="Reports of a study directory written by sweep.")
    actions = show.add_subparsers(dest="action", required=True)
    s = actions.add_parser("show", help="reprint summary.md and redraw its heatmaps",
                           description="Rewrite DIR/summary.md and its heatmaps from "
                           "DIR/runs.parquet and DIR/study.toml, and print the summary.")
    s.add_argument("dir", metavar="DIR", help="a directory sweep wrote")
    s.add_argument("--no-plots", action="store_true", help="summary.md without heatmaps")
    s.add_argument("--json", action="store_true",
                   help="per cell and defender statistics as JSON instead")
    s.set_defaults(func=show_main)


def _study(path: str):  # type: ignore[no-untyped-def]
    from sim_harness.study.spec import load

    return load(path)


def parameter_table(scenario_name: str) -> list[str]:
    """Every parameter a study can set: its name, type and value in ``scenario_name`` with
    the game defender (alpha_m 30), as --parameters prints them."""
    from enum import Enum

    from onboard.core.schema import describe
    from sim_harness.attack.strategy import KMH
    from sim_harness.model.channel import PROFILES
    from sim_harness.plan.params import PARAMETERS, WORLD_SECTIONS, plan

    p = plan(scenario_name, "game", {}, 0)
    world, attack, defence = p.scenario.world, p.scenario.attack, p.defence

    def value(name: str) -> object:
        space, _, field = name.partition(".")
        if name == "attack.vmax_kmh":
            return round(attack.vmax_mps / KMH, 6)
        if name == "defended":
            return list(defence.defended)
        if name == "detector.chance_rates":
            return defence.chance_rates
        if space == "detector":
            got = getattr(defence, f"detector_{field}")
            return "stochastic" if field == "model" and got is None else got
        if space == "world":
            return getattr(world, field)
        if name == "vehicle.type":
            from sim_harness.model.dynamics import VEHICLES

            return next((n for n, c in VEHICLES.items() if c == world.vehicle), "(custom)")
        if name == "vehicles":
            return list(world.vehicles) or "-"
        if name == "guard.profile":
            return dict(p.scenario.defaults).get("guard.profile", "auto")
        if space in WORLD_SECTIONS:
            return getattr(getattr(world, space), field)
        if name == "channel.profile":
            return next((n for n, c in PROFILES.items() if c == world.channel), "(custom)")
        if space == "channel":
            return getattr(world.channel, field)
        if name == "sensors.profile":
            from sim_harness.model.sensors import PROFILES as SENSOR_PROFILES

            return next((n for n, c in SENSOR_PROFILES.items() if c == world.sensors),
                        "(custom)")
        if space == "sensors":
            return getattr(world.sensors, field)
        if space == "attack":
            return getattr(attack, field)
        if space == "threat":  # of the scenario's attack, where it takes that parameter
            return attack.resolved().get(field, "-")
        if space == "payoffs":
            return getattr(defence.cycle.payoffs, field)
        return getattr(getattr(defence.cycle, space), field)

    lines = [f"{'parameter':<34} {'type':<40} {scenario_name} with the game"]
    for name, tp in sorted(PARAMETERS.items()):
        v = value(name)
        shown = v.value if isinstance(v, Enum) else v
        lines.append(f"{name:<34} {describe(tp):<40} {shown}")
    return lines


def _named_copy(path: Path, name: str) -> str:
    """The study file's text, with its name written in when it took it from the file's name
    (so that ``study show DIR`` calls it as sweep did)."""
    import tomllib

    text = path.read_text(encoding="utf-8")
    if "name" in tomllib.loads(text).get("study", {}):
        return text
    line = f"name = {json.dumps(name)}"
    return re.sub(r"(?m)^\[study\][ \t]*(#.*)?$", lambda m: f"{m.group(0)}\n{line}", text,
                  count=1)


def sweep_main(args: argparse.Namespace) -> int:
    if args.parameters:
        print("\n".join(parameter_table(args.study or "S1")))
        return 0
    if not args.study:
        raise UsageError("sweep needs a study file (or --parameters)")
    if not args.out and not args.dry_run:
        raise UsageError("sweep needs --out DIR for its results")
    if args.scheduler and args.workers:
        raise UsageError("--workers sizes the local cluster; with --scheduler the cluster "
                         "has the workers it has")
    from sim_harness.study.engine import Interrupted, Store, progress_printer, sweep, tasks
    from sim_harness.study.report import write_reports

    study = _study(args.study)
    if args.dry_run:
        every = tasks(study)
        done = sum(t["key"] in Store(Path(args.out)).rows for t in every) if args.out else 0
        out = {"study": study.name, "cells": len(study.cells), "runs_total": len(every),
               "runs_cached": done, "runs_to_run": len(every) - done}
        print(json.dumps(out) if args.json else
              f"{study.name}: {out['cells']} cells, {out['runs_total']} runs, "
              f"{done} already in the results, {out['runs_to_run']} to run")
        return 0
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / STUDY_COPY).write_text(_named_copy(Path(args.study), study.name),
                                      encoding="utf-8")
    progress = None if args.json and not sys.stderr.isatty() else progress_printer()
    try:
        outcome = sweep(study, out_dir, args.scheduler, args.workers, progress)
    except Interrupted as stop:
        o = stop.outcome
        print(f"\nplatoon-sim: interrupted: {o.runs_cached + o.runs_new} of {o.runs_total} "
              f"runs are in {out_dir / 'runs.parquet'}; the same command runs the rest",
              file=sys.stderr)
        return 130
    store = Store(out_dir)
    written = write_reports(study, list(store.rows.values()), out_dir, not args.no_plots)
    if args.json:
        print(json.dumps(outcome.as_json()))
    else:
        print(f"{study.name}: {outcome.runs_total} runs, {outcome.runs_new} new, "
              f"{outcome.runs_cached} already done, in {outcome.wall_s:.1f} s on "
              f"{outcome.workers} workers ({outcome.scheduler}); "
              f"{', '.join(str(p) for p in written)}")
    if outcome.runs_failed:
        for line in outcome.failures[:5]:
            print(f"platoon-sim: run failed: {line}", file=sys.stderr)
        print(f"platoon-sim: {outcome.runs_failed} runs failed and are not in the results",
              file=sys.stderr)
        return 1
    return 0


def show_main(args: argparse.Namespace) -> int:
    from sim_harness.study.engine import RESULTS, Store
    from sim_harness.study.report import (
        _grouped,
        cell_stats,
        results_version,
        study_rows,
        write_reports,
    )

    out_dir = Path(args.dir)
    if not (out_dir / STUDY_COPY).is_file() or not (out_dir / RESULTS).is_file():
        raise UsageError(f"{out_dir}: not a study directory (needs {STUDY_COPY} and "
                         f"{RESULTS}, as sweep --out writes them)")
    study = _study(str(out_dir / STUDY_COPY))
    rows = list(Store(out_dir).rows.values())
    if args.json:
        rows, _ = results_version(study, rows)
        groups = _grouped(study, study_rows(study, rows))
        cells = [{**c.labels, "defender": d, **cell_stats(groups.get((c.index, d), []))}
                 for c in study.cells for d in study.defenders]
        print(json.dumps({"study": study.name, "cells": cells}))
        return 0
    written = write_reports(study, rows, out_dir, not args.no_plots)
    print(written[0].read_text(encoding="utf-8"), end="")
    return 0
