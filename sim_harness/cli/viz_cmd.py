"""``platoon-sim view`` (what a recording holds, and its figure) and ``platoon-sim layout``
(the Foxglove layout of a platoon)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from onboard.runtime.cliutil import UsageError, positive_int
from sim_harness.cli.args import vehicle_ids


def add_parsers(sub: argparse._SubParsersAction) -> None:
    v = sub.add_parser("view", help="what an MCAP recording holds; --plot draws its figure",
                       description="Reads an MCAP recording (platoon-sim run/compare/live/demo "
                       "--mcap, onboard export, [recorder] mcap) with the mcap library: each "
                       "topic's schema, messages and time span, and the run's metadata; "
                       "--plot draws the gaps, speeds, a guard's mode and P(acc) and its "
                       "beacons from the file alone.")
    v.add_argument("recording", type=Path, help="an .mcap file")
    v.add_argument("--plot", type=Path, metavar="PNG", help="draw the figure here")
    v.add_argument("--vehicle", type=positive_int, help="whose guard the figure shows "
                   "(default: the first recorded)")
    v.add_argument("--json", action="store_true", help="print one JSON object")
    v.set_defaults(func=view_main)

    lay = sub.add_parser("layout", help="the Foxglove layout for a platoon's recordings",
                         description="Writes the layout (Foxglove's format) that "
                         "docs/foxglove/platoon.json is for the default platoon: the "
                         "platoon in 3D, gaps and speeds, modes, each guard's P(acc), "
                         "checks and beacons. Import it in Foxglove: Layouts, Import.")
    lay.add_argument("--vehicles", type=positive_int, default=4, help="platoon size "
                     "(default 4)")
    lay.add_argument("--defend", type=vehicle_ids, default=(3,), metavar="IDS",
                     help="the vehicles with a guard (default 3)")
    lay.add_argument("--out", type=Path, metavar="FILE", help="write here (default: stdout)")
    lay.set_defaults(func=layout_main)


def view_main(args: argparse.Namespace) -> int:
    from sim_harness.viz.look import describe

    info = describe(args.recording)
    if args.plot is not None:
        from sim_harness.reporting.mcap_figure import write_figure

        write_figure(args.recording, args.plot, args.vehicle)
    if args.json:
        print(json.dumps(info, indent=2))
        return 0
    print(f"{info['path']}: {info['messages']} messages, {info['start_s']:.2f} to "
          f"{info['end_s']:.2f} s (log time)")
    for name, record in info["metadata"].items():
        shown = ", ".join(f"{k} {v if isinstance(v, str) else json.dumps(v)}"
                          for k, v in record.items() if k != "messages")
        print(f"  {name}: {shown}")
    print(f"\n{'topic':30s} {'schema':30s} {'encoding':9s} {'messages':>9s} {'from s':>8s} "
          f"{'to s':>8s}")
    for topic, t in info["topics"].items():
        print(f"{topic:30s} {t['schema'] or '-':30s} {t['encoding']:9s} {t['messages']:9d} "
              f"{t.get('first_s', float('nan')):8.2f} {t.get('last_s', float('nan')):8.2f}")
    if args.plot is not None:
        print(f"\nplot: {args.plot}")
    return 0


def layout_main(args: argparse.Namespace) -> int:
    from onboard.viz.sink import require_sdk
    from sim_harness.viz.layout import platoon_layout

    require_sdk()
    if any(not 2 <= v <= args.vehicles for v in args.defend):
        raise UsageError(f"layout: --defend {','.join(map(str, args.defend))}: followers of a "
                         f"{args.vehicles}-platoon are 2..{args.vehicles}")
    text = json.dumps(platoon_layout(args.vehicles, args.defend), indent=2) + "\n"
    if args.out is None:
        print(text, end="")
    else:
        args.out.write_text(text)
        print(f"wrote {args.out}")
    return 0
