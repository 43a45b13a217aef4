"""``platoon-sim dataset export``: VeReMi-style logs of the catalog's attacks."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from onboard.runtime.cliutil import UsageError, int_at_least, positive_int
from sim_harness.attack.catalog import ThreatError
from sim_harness.cli.args import (
    add_channel_arguments,
    add_controller_arguments,
    world_overrides,
)
from sim_harness.experiments.matrix import DEFENDERS, attack_names
from sim_harness.experiments.veremi import ExportSpec, export, manifest_digest
from sim_harness.plan.scenarios import ScenarioError, scenario


def add_parsers(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser("dataset", help="datasets in the field's formats")
    dsub = p.add_subparsers(dest="dataset_command", required=True)
    e = dsub.add_parser("export", help="VeReMi-style logs (per receiver, one JSON object a "
                        "line) with ground truth and a manifest")
    e.add_argument("--format", choices=["veremi"], default="veremi", help="(veremi)")
    e.add_argument("--out", type=Path, required=True, help="the directory to write")
    e.add_argument("--scenario", default="S1", help="the world (default S1)")
    e.add_argument("--attacks", default="all", metavar="all|A,B",
                   help="attacks of the catalog (default all)")
    e.add_argument("--runs", type=positive_int, default=1, help="runs an attack (default 1)")
    e.add_argument("--seed", type=int_at_least(0), default=0, help="first seed (default 0)")
    e.add_argument("--defender", choices=DEFENDERS, default="none",
                   help="who guards vehicle 3 while the logs are taken (default none)")
    add_channel_arguments(e)
    add_controller_arguments(e, fallback=False)
    e.set_defaults(func=export_main)


def export_main(args: argparse.Namespace) -> int:
    try:
        attacks = attack_names(args.attacks)
        sc = scenario(args.scenario)
    except (ThreatError, ScenarioError, ValueError) as err:
        raise UsageError(str(err)) from None
    out: Path = args.out
    if out.exists() and any(out.iterdir()):
        raise UsageError(f"--out {out}: not empty (a dataset is written whole)")
    started = time.monotonic()

    def progress(message: str) -> None:
        print(f"dataset: {message}", file=sys.stderr)

    manifest = export(ExportSpec(sc.name, attacks, args.runs, args.seed, args.defender,
                                 world_overrides(args)), out, progress)
    files = sum(len(r["files"]) for r in manifest["runs"])
    print(f"wrote {out}: {len(manifest['runs'])} runs, {files} files in "
          f"{time.monotonic() - started:.0f} s; sha256 {manifest_digest(out)[:16]}")
    return 0
