"""``onboard``: run the daemon, print its configuration, profile it, replay a recording,
make and inspect the platoon's certificates."""

from __future__ import annotations

import argparse
import json
import logging
import signal
import sys
from pathlib import Path
from typing import Any

from onboard.core.schema import ConfigError
from onboard.runtime import export, keys_cli, profile, replay
from onboard.runtime.cliutil import ArgumentParser, non_negative_float, positive_int
from onboard.runtime.signals import stop_on_signals


def _errors() -> tuple[type[Exception], ...]:
    """What the commands report in one line with exit status 2 (no traceback)."""
    from onboard.runtime.beacon_wire import KeyFileError  # and pki.PkiError, a subclass
    from onboard.runtime.can_codec import CanCodecError
    from onboard.runtime.can_edge import CanEdgeError
    from onboard.runtime.exclusive import AlreadyRunning
    from onboard.runtime.model_card import ModelCardError
    from onboard.runtime.plotting import PlotUnavailable
    from onboard.runtime.recorder import RecordingError
    from onboard.runtime.resources import ResourceError
    from onboard.viz.sink import VizError

    return (ConfigError, CanCodecError, CanEdgeError, ModelCardError, RecordingError,
            KeyFileError, PlotUnavailable, ResourceError, AlreadyRunning, VizError)


def build_parser() -> argparse.ArgumentParser:
    parser = ArgumentParser(prog="onboard", description="The platoon-guard daemon.")
    parser.add_argument("-v", "--verbose", action="store_true",
                        help="log at DEBUG (run logs at INFO: what it does, mode changes)")
    parser.add_argument("-q", "--quiet", action="store_true",
                        help="log warnings and errors only")
    sub = parser.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="run the daemon until SIGTERM or SIGINT")
    r.add_argument("--config", type=Path, required=True, help="the daemon's TOML file")
    r.add_argument("--cycles", type=positive_int, help="stop after this many cycles")
    r.add_argument("--stats-json", type=Path, metavar="FILE",
                   help="at exit, write the loop's latency figures and reject counts here")
    r.add_argument("--fault-stall-ms", type=non_negative_float, default=0.0, metavar="MS",
                   help="fault injection for tests and rigs: each SIGUSR1 makes the next "
                   "cycle this much slower (default 0: SIGUSR1 is not handled)")
    r.set_defaults(func=run_main)
    c = sub.add_parser("config", help="print a configuration with every key, its value and "
                       "meaning (the defaults without --config)")
    c.add_argument("--config", type=Path, help="a daemon TOML file to check and print")
    c.set_defaults(func=config_main)
    profile.add_parser(sub)
    replay.add_parser(sub)
    export.add_parser(sub)
    keys_cli.add_parser(sub)
    return parser


def run_main(args: argparse.Namespace) -> int:
    from onboard.runtime import daemon_config
    from onboard.runtime.daemon import Daemon

    daemon = Daemon(daemon_config.load(args.config))
    stop_on_signals(daemon.stop)
    if args.fault_stall_ms > 0:
        daemon.stall_s = args.fault_stall_ms / 1e3
        signal.signal(signal.SIGUSR1, lambda *_: daemon.stall_request.set())
    try:
        stats = daemon.run(args.cycles)
    finally:
        daemon.close()
    summary = {**profile.loop_summary(stats, daemon.state),
               "realtime": daemon.realtime.to_dict(),
               # other daemons' claim tokens not believed, by reason (onboard.runtime.exclusive)
               "claims_ignored": dict(daemon.claim.ignored),
               # misbehaviour reports published (onboard.runtime.misbehaviour)
               "misbehaviour_reports": daemon.reporter.sent}
    if daemon.recorder is not None:
        summary["recorder"] = {"path": str(daemon.recorder.path),
                               "cycles": daemon.recorder.written,
                               "dropped": daemon.recorder.dropped}
    if daemon.mcap_recorder is not None:
        summary["mcap"] = {"path": str(daemon.mcap_recorder.path),
                           "cycles": daemon.mcap_recorder.written,
                           "dropped": daemon.mcap_recorder.dropped}
    if args.stats_json is not None:
        tmp = args.stats_json.with_suffix(args.stats_json.suffix + ".tmp")
        tmp.write_text(json.dumps(summary, indent=2))
        tmp.replace(args.stats_json)  # whole or not at all, for whoever waits on it
    print(f"onboard: {summary['cycles']} cycles, {summary['deadline_misses']} deadline misses, "
          f"total p99 {summary['total']['p99_us']:.0f} us", file=sys.stderr)
    return 0


def config_main(args: argparse.Namespace) -> int:
    from onboard.core.schema import to_toml
    from onboard.runtime import daemon_config

    if args.config is None:
        cfg: Any = daemon_config.DaemonConfig()
    else:
        cfg = daemon_config.load(args.config)
    if args.config is not None:  # the key files as the daemon would read them, or one
        from onboard.runtime.credentials import load_credentials  # line why not

        creds = load_credentials(cfg.auth, cfg.platoon_id, cfg.cycle.vehicle_id,
                                 (cfg.cycle.predecessor_id, cfg.cycle.leader_id))
        if cfg.can.secoc_keys:
            from onboard.runtime.can_codec import CanCodec
            from onboard.runtime.secoc import SecOc, load_secoc_keys

            SecOc(load_secoc_keys(cfg.can.secoc_keys), CanCodec(cfg.can.dbc or None))
            print(f"onboard: CAN: authenticated frames, keys {cfg.can.secoc_keys} (owner-only, "
                  "RADAR, EGO and GUARD)", file=sys.stderr)
        else:
            print("onboard: CAN: frames NOT authenticated (CRC and counter only)",
                  file=sys.stderr)
        print(f"onboard: auth: {creds.summary}; every sender heard has "
              f"{'a key' if creds.scheme == 'hmac' else 'a certificate'}"
              if creds.scheme != "none" else f"onboard: auth: {creds.summary}",
              file=sys.stderr)
    print(to_toml(cfg, docs=True), end="")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    default = logging.INFO if args.command == "run" else logging.WARNING
    level = logging.DEBUG if args.verbose else logging.WARNING if args.quiet else default
    logging.basicConfig(level=level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        return int(args.func(args) or 0)
    except _errors() as err:
        print(f"onboard: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
