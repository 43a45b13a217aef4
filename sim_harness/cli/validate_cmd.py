"""``platoon-sim validate sumo``: the controllers against SUMO's CC model."""

from __future__ import annotations

import argparse
import json
import sys

from onboard.runtime.cliutil import UsageError


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("validate", help="cross-check the platoon model against a reference "
                       "simulator")
    vsub = p.add_subparsers(dest="reference", required=True)
    s = vsub.add_parser("sumo", help="the same manoeuvre in SUMO's CC car-following model "
                        "(Plexe's controllers; needs the sumo extra)")
    s.add_argument("--scenario", choices=("sinusoidal", "braking"), action="append",
                   help="the manoeuvre (repeatable; default both)")
    s.add_argument("--controller", choices=("path", "ploeg"), action="append",
                   help="the cooperative law (repeatable; default both)")
    s.add_argument("--json", action="store_true", help="print one JSON list")
    s.set_defaults(func=sumo_main)


def sumo_main(args: argparse.Namespace) -> int:
    import importlib.util

    from sim_harness.experiments.validate_sumo import SumoUnavailable, validate
    from sim_harness.model.controllers import Cooperative

    try:
        missing = importlib.util.find_spec("libsumo") is None
    except ValueError:  # a module entry without a spec: as good as missing
        missing = True
    if missing:  # said before running anything of ours
        raise UsageError("validate sumo needs libsumo and eclipse-sumo: pip install "
                         "'platoon-guard[sumo]'")
    scenarios = args.scenario or ["sinusoidal", "braking"]
    controllers = args.controller or ["path", "ploeg"]
    results = []
    try:
        for name in scenarios:
            for law in controllers:
                if not args.json:
                    print(f"{name}, {law}: running ours and SUMO's ...", file=sys.stderr,
                          flush=True)
                results.append(validate(name, Cooperative(law)))
    except SumoUnavailable as err:
        raise UsageError(str(err)) from None
    if args.json:
        print(json.dumps(results, indent=2))
    else:
        print(f"{'scenario':11s} {'controller':10s} {'follower':>8s} {'ours mm':>9s} "
              f"{'SUMO mm':>9s} {'difference':>10s}")
        for r in results:
            for vid, f in r["followers"].items():
                e = f["max_spacing_error_m"]
                print(f"{r['scenario']:11s} {r['controller']:10s} {vid:>8s} "
                      f"{1000 * e['ours']:9.2f} {1000 * e['sumo']:9.2f} "
                      f"{100 * f['relative_difference']:9.2f}%")
        print(f"(max spacing error per follower, step {results[0]['step_s']} s, engine lag "
              f"{results[0]['engine_tau_s']} s, {results[0]['sumo']}; agreement "
              f"criterion {100 * results[0]['criterion']:.0f}%)")
    return 0 if all(r["agrees"] for r in results) else 1
