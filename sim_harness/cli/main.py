"""``platoon-sim``: the virtual-time simulator and the game solver from the shell."""

from __future__ import annotations

import argparse
import sys

from sim_harness.cli import detector_cmd, game_cmd, live_cmd, scenario_cmd


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="platoon-sim",
        description="Simulate a 4-vehicle platoon under a boiling-frog V2V attack, with the "
        "security-game defender and its baselines, in virtual time.")
    sub = parser.add_subparsers(dest="command", required=True)
    scenario_cmd.add_parsers(sub)
    game_cmd.add_parser(sub)
    detector_cmd.add_parser(sub)
    live_cmd.add_parsers(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
