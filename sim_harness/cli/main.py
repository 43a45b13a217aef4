"""``platoon-sim``: the virtual-time simulator and the game solver from the shell."""

from __future__ import annotations

import argparse
import sys

from onboard.runtime.cliutil import ArgumentParser, UsageError
from sim_harness.cli import (
    dataset_cmd,
    detector_cmd,
    game_cmd,
    live_cmd,
    scenario_cmd,
    study_cmd,
    threat_cmd,
    validate_cmd,
    viz_cmd,
)


def build_parser() -> argparse.ArgumentParser:
    parser = ArgumentParser(
        prog="platoon-sim",
        description="Simulate a 4-vehicle platoon under V2V attacks (the paper's boiling frog "
        "and the field's catalog), with the security-game defender and its baselines, in "
        "virtual time.")
    sub = parser.add_subparsers(dest="command", required=True)
    scenario_cmd.add_parsers(sub)
    game_cmd.add_parser(sub)
    detector_cmd.add_parser(sub)
    live_cmd.add_parsers(sub)
    study_cmd.add_parsers(sub)
    validate_cmd.add_parser(sub)
    threat_cmd.add_parsers(sub)
    dataset_cmd.add_parsers(sub)
    viz_cmd.add_parsers(sub)
    return parser


def _errors() -> tuple[type[Exception], ...]:
    """What the commands report in one line with exit status 2 (no traceback)."""
    from onboard.core.game import GameError
    from onboard.core.schema import ConfigError
    from onboard.runtime.model_card import ModelCardError
    from onboard.runtime.plotting import PlotUnavailable
    from onboard.runtime.resources import ResourceError
    from onboard.viz.sink import VizError
    from sim_harness.plan.params import PlanError
    from sim_harness.plan.scenarios import ScenarioError
    from sim_harness.viz.look import LookError

    return (UsageError, ConfigError, GameError, ModelCardError, PlotUnavailable,
            ResourceError, ScenarioError, PlanError, VizError, LookError)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except _errors() as err:
        print(f"platoon-sim: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
