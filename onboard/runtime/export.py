"""``onboard export``: a recording ([recorder] path) in the field's formats."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any


def add_parser(sub: Any) -> None:
    e = sub.add_parser("export", help="a recording as MCAP, for Foxglove and PlotJuggler "
                       "(the viz extra)")
    e.add_argument("recording", type=Path, help="a recording ([recorder] path of a daemon)")
    e.add_argument("--mcap", type=Path, required=True, metavar="FILE",
                   help="the MCAP file to write (replaced if it exists)")
    e.set_defaults(func=export_main)


def export_main(args: argparse.Namespace) -> int:
    from onboard.viz.recording import export_mcap
    from onboard.viz.sink import require_sdk

    require_sdk()
    counts = export_mcap(args.recording, args.mcap)
    total = sum(counts.values())
    print(f"wrote {args.mcap}: {total} messages on {len(counts)} topics")
    for topic, n in sorted(counts.items()):
        print(f"  {topic:28s} {n:8d}")
    return 0
