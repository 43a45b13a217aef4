"""``platoon-sim demo`` (the live S1 run) and ``platoon-sim router`` (a zenoh router)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from onboard.runtime.cliutil import UsageError, int_at_least, non_negative_float, positive_float
from sim_harness.cli.args import (
    add_channel_arguments,
    add_controller_arguments,
    add_detector_argument,
    detector_model_from_args,
    vehicle_ids,
    world_overrides,
)
from sim_harness.plan.baselines import LIVE_DEFENDERS


def add_parsers(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "demo", help="the live S1 run: daemons as processes, the attacker dropped in",
        description="Runs S1 in real time: the platoon simulated at 10 ms, the defended "
        "follower's daemon as a real `onboard run` process (beacons over zenoh, sensor and "
        "mode frames over its CAN bus: vcan0 where the kernel has it, else CAN over zenoh), "
        "and `platoon-attack` started while the platoon drives. Once per defender, beside "
        "the same scenario in virtual time.")
    p.add_argument("--defenders", default="none,game",
                   help=f"comma-separated, of {', '.join(LIVE_DEFENDERS)} (default none,game)")
    p.add_argument("--seed", type=int_at_least(0), default=0,
                   help="of the world (radar noise, traffic) and the daemons' draws")
    p.add_argument("--all", action="store_true",
                   help="one daemon per follower (vehicles 2, 3, 4), each with its own bus")
    p.add_argument("--defend", type=vehicle_ids, metavar="IDS",
                   help="which followers run a daemon (default 3; --all: 2,3,4)")
    p.add_argument("--distance-m", type=positive_float,
                   help="end of the run (default: S1's 1000 m)")
    p.add_argument("--onset-m", type=non_negative_float,
                   help="attack onset, m driven (default 500)")
    p.add_argument("--attach-m", type=non_negative_float, default=300.0,
                   help="start the injector when the target has driven this far (default 300)")
    p.add_argument("--router", metavar="ENDPOINT",
                   help="every session a client of this zenoh router (e.g. "
                   "tcp/127.0.0.1:7447 from `platoon-sim router`)")
    p.add_argument("--listen", metavar="ENDPOINT",
                   help="peer-to-peer: the harness's zenoh endpoint, for bus viewers and "
                   "injectors to connect to (default: a free port on 127.0.0.1, printed)")
    p.add_argument("--with-router", action="store_true",
                   help="start a router of our own on loopback and use it")
    p.add_argument("--auth", choices=("ecdsa", "hmac", "none"), default="ecdsa",
                   help="how the rig's beacons are authenticated: ecdsa (a throwaway platoon's "
                   "certificates, as shipped), hmac (a shared key file) or none")
    p.add_argument("--can", choices=("auto", "zenoh", "vcan"), default="auto",
                   help="auto: vcan0 where present, else CAN frames over zenoh")
    p.add_argument("--timeouts", choices=("rig", "vehicle"), default="rig",
                   help="the daemons' input time-outs: rig (0.3 s, for hosts that stall; "
                   "default) or vehicle (the defaults: beacons 0.1 s, radar 0.05 s)")
    p.add_argument("--heartbeat-timeout-s", type=positive_float, default=0.3,
                   help="a vehicle whose daemon is silent this long drives ACC (default 0.3)")
    add_detector_argument(p, live=True)
    add_channel_arguments(p)
    add_controller_arguments(p)
    p.add_argument("--can-log", type=Path, metavar="DIR",
                   help="each daemon logs its CAN bus into DIR (DEFENDER-vehicleN.log, "
                   "candump format through python-can's can.Logger)")
    p.add_argument("--mcap", type=Path, metavar="DIR", help="record every topic of each "
                   "run, live and virtual, to DIR/demo-DEFENDER-{live,virtual}.mcap (the viz "
                   "extra)")
    p.add_argument("--foxglove", type=int_at_least(0), nargs="?", const=8765, metavar="PORT",
                   help="serve the live runs' topics over Foxglove's WebSocket protocol on "
                   "127.0.0.1 (default port 8765; 0: any free port, printed)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--plot", metavar="DIR", default="out/demo",
                   help="write demo.png here (default out/demo; '' for none)")
    p.add_argument("--workdir", type=Path, help="daemon configs, logs and stats (default: tmp)")
    p.set_defaults(func=demo_main)

    lv = sub.add_parser(
        "live", help="the platoon live with its daemons, for platoon-attack to drop into",
        description="Runs a scenario in real time with a real `onboard run` daemon per "
        "defended follower and no attacker of its own. It prints first where it is and the "
        "platoon-attack line to use; shows the platoon as it goes; stops when the route ends, "
        "after --duration-s, or at Ctrl-C; and writes a summary and live.png.")
    lv.add_argument("scenario", nargs="?", default="S1", help="S1, S2 or S3")
    lv.add_argument("--defend", type=vehicle_ids, default=(3,), metavar="IDS",
                    help="followers that run a daemon, e.g. 2,3,4")
    lv.add_argument("--defender", choices=LIVE_DEFENDERS, default="game",
                    help="the daemons' policy (game: am = 30)")
    lv.add_argument("--listen", metavar="ENDPOINT",
                    help="peer-to-peer: the harness's zenoh endpoint (default: a free port on "
                    "127.0.0.1, printed)")
    lv.add_argument("--with-router", action="store_true",
                    help="start a router of our own on loopback; every session its client")
    lv.add_argument("--auth", choices=("ecdsa", "hmac", "none"), default="ecdsa",
                    help="how the rig's beacons are authenticated: ecdsa (a throwaway platoon's "
                    "certificates, as shipped), hmac (a shared key file) or none")
    lv.add_argument("--router", metavar="ENDPOINT", help="every session a client of this "
                    "zenoh router")
    lv.add_argument("--can", choices=("auto", "zenoh", "vcan"), default="auto",
                    help="auto: vcan0.. where present, else CAN frames over zenoh")
    until = lv.add_mutually_exclusive_group()
    until.add_argument("--duration-s", type=positive_float, help="stop after this long "
                       "(default: when the route ends)")
    until.add_argument("--distance-m", type=positive_float,
                       help="the route's length (default: the scenario's)")
    lv.add_argument("--seed", type=int_at_least(0), default=0,
                    help="of the world (radar noise, traffic) and the daemons' draws")
    lv.add_argument("--timeouts", choices=("rig", "vehicle"), default="rig",
                    help="the daemons' input time-outs: rig (0.3 s, for hosts that stall) or "
                    "vehicle (beacons 0.1 s, radar 0.05 s)")
    add_detector_argument(lv, live=True)
    add_channel_arguments(lv)
    add_controller_arguments(lv)
    lv.add_argument("--can-log", type=Path, metavar="DIR",
                    help="each daemon logs its CAN bus into DIR (vehicleN.log, candump "
                    "format through python-can's can.Logger)")
    add_viz_arguments(lv)
    lv.add_argument("--json", action="store_true",
                    help="the summary as one JSON object on stdout (the view on stderr)")
    lv.add_argument("--plot", metavar="DIR", default="out/live",
                    help="write live.png here ('' for none)")
    lv.add_argument("--workdir", type=Path, help="daemon configs, logs and stats (default: a "
                    "temporary folder)")
    lv.set_defaults(func=live_main)

    rt = sub.add_parser(
        "redteam", help="attacks on the runtime itself, each against a live rig",
        description="Runs each probe of the red team (sim_harness.live.redteam) against a "
        "fresh live rig (S1, authenticated beacons, a real daemon on vehicle 3) and says "
        "whether it was refused, whether every daemon kept running, how long until vehicle "
        "3 drove CACC again, and whether the platoon stayed safe. Exit status 1 where any "
        "probe got through.")
    rt.add_argument("--only", metavar="NAMES", help="comma-separated probe names "
                    "(default: all; --list names them)")
    rt.add_argument("--list", action="store_true", help="the probes, and stop")
    rt.add_argument("--seed", type=int_at_least(0), default=0,
                    help="of the rigs' worlds and the daemons' draws (default 0)")
    rt.add_argument("--json", action="store_true", help="one JSON object on stdout")
    rt.add_argument("--workdir", type=Path, help="the rigs' configs, logs and recordings "
                    "(default: a temporary folder)")
    rt.set_defaults(func=redteam_main)

    r = sub.add_parser("router", help="a zenoh router on one endpoint, until Ctrl-C",
                       description="Opens a zenoh session in router mode (the router code of "
                       "zenohd, through the Python bindings) listening on the endpoint.")
    r.add_argument("--listen", action="append", required=True, metavar="ENDPOINT",
                   help="where the router listens, e.g. tcp/127.0.0.1:7447 (repeatable)")
    r.add_argument("--zenoh-config", metavar="FILE", help="json5 (access control, auth)")
    r.set_defaults(func=router_main)


def demo_main(args: argparse.Namespace) -> int:
    from onboard.runtime.plotting import PlotUnavailable
    from sim_harness.live.demo import DemoConfig, Router, plot, run_demo, summary
    from sim_harness.live.harness import LiveError

    defended = args.defend or ((2, 3, 4) if args.all else (3,))
    if 3 not in defended:
        raise UsageError("demo: the attacked vehicle 3 must run a daemon")
    model = detector_model_from_args(args)
    if model is None:
        raise UsageError("demo: the daemon needs an ONNX detector "
                         "(--detector residual_cusum, paper_dnn or a path)")
    from sim_harness.plan.scenarios import scenario

    base = scenario("S1")
    distance = base.world.distance_m if args.distance_m is None else args.distance_m
    onset = base.attack.onset_m if args.onset_m is None else args.onset_m
    if onset >= distance:
        raise UsageError(f"demo: the attack could never start: its onset ({onset:g} m driven) "
                         f"is not before the end of the run ({distance:g} m)")
    say = (lambda line: print(line, file=sys.stderr, flush=True)) if args.json else print
    _check_viz(args)
    if args.mcap is not None and args.mcap.suffix == ".mcap":
        raise UsageError(f"demo: --mcap {args.mcap}: a directory (the demo makes one file "
                         "a run)")
    router = None
    server = None
    try:
        if args.foxglove is not None:
            from onboard.viz.sink import Sink

            server = Sink(port=args.foxglove)
            say(f"foxglove: open ws://127.0.0.1:{server.port} in Foxglove or Lichtblick "
                "(Open connection, Foxglove WebSocket); layout docs/foxglove/platoon.json")
        if args.with_router:
            router = Router()
            say(f"zenoh router on {router.endpoint}")
        cfg = DemoConfig(defenders=tuple(d.strip() for d in args.defenders.split(",") if d),
                         seed=args.seed, defended=defended, attach_m=args.attach_m,
                         onset_m=args.onset_m, distance_m=args.distance_m,
                         model=Path(model), can=args.can,
                         rig_timeouts=args.timeouts == "rig",
                         overrides=world_overrides(args), fallback=args.fallback,
                         can_log=_absolute(args.can_log),
                         heartbeat_timeout_s=args.heartbeat_timeout_s, listen=args.listen,
                         router=router.endpoint if router else args.router, auth=args.auth,
                         mcap_dir=_absolute(args.mcap), server=server)
        say(f"live {cfg.scenario}, seed {cfg.seed}: boiling frog on 2->3 from "
            f"{onset:.0f} m driven; the run takes about a minute per defender")
        outs = run_demo(cfg, say, args.workdir)
    except LiveError as err:
        print(f"platoon-sim demo: {err}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:  # every daemon and injector stopped on the way out
        print("platoon-sim demo: interrupted", file=sys.stderr)
        return 130
    finally:
        if router is not None:
            router.close()
        if server is not None:
            server.close()
    table = {name: summary(out) for name, out in outs.items()}
    if args.plot:
        try:
            plot(outs, Path(args.plot) / "demo.png", 3)
        except PlotUnavailable as err:
            say(f"no plot: {err}")
            args.plot = ""
    if args.json:
        print(json.dumps(table, indent=2))
        return 0
    print(f"\n{'defender':9s} {'min gap m':>9s} {'collided':>8s} {'1st ACC s':>9s} "
          f"{'daemon p99 us':>13s} | virtual time: {'min gap m':>9s} {'collided':>8s}")
    for name, s in table.items():
        after = s["first_fallback_after_onset_s"]
        first = "-" if after is None else f"{after:.2f}"
        p99 = "-" if s["cycle_p99_us"] is None else f"{s['cycle_p99_us']:.0f}"
        v = s["virtual"]
        print(f"{name:9s} {s['min_gap_m']:9.2f} {('yes' if s['collided'] else 'no'):>8s} "
              f"{first:>9s} {p99:>13s} | {'':14s}{v['min_gap_m']:9.2f} "
              f"{('yes' if v['collided'] else 'no'):>8s}")
    print("(1st ACC: seconds from the first falsified beacon to the first ACC command)")
    for name, s in table.items():
        stages = s["daemon"]["stages"] or {}
        if stages:
            print(f"{name} daemon, per stage p50/p99 us: " + ", ".join(
                f"{k} {v['p50_us']:.0f}/{v['p99_us']:.0f}" for k, v in stages.items()))
    if args.plot:
        print(f"plot: {Path(args.plot) / 'demo.png'}")
    return 0


def live_main(args: argparse.Namespace) -> int:
    import tempfile

    from onboard.runtime.zenoh_config import ZenohConfigError
    from sim_harness.live.demo import Router
    from sim_harness.live.harness import LiveError
    from sim_harness.live.session import SessionConfig, run_session
    from sim_harness.plan.scenarios import scenario

    sc = scenario(args.scenario)  # an unknown one: one line, exit 2
    _check_viz(args)
    if args.distance_m is not None and args.distance_m <= sc.world.initial_gap_m:
        raise UsageError(f"live: --distance-m {args.distance_m:g} is no route")
    model = detector_model_from_args(args)
    if model is None:
        raise UsageError("live: the daemon needs an ONNX detector (--detector residual_cusum, "
                         "paper_dnn or a path)")
    stream = sys.stderr if args.json else sys.stdout

    def say(line: str) -> None:
        print(line, file=stream, flush=True)

    workdir = args.workdir or Path(tempfile.mkdtemp(prefix="platoon-live-"))
    router = None
    try:
        if args.with_router:
            router = Router()
        cfg = SessionConfig(scenario=sc.name, defended=args.defend, defender=args.defender,
                            seed=args.seed, duration_s=args.duration_s,
                            distance_m=args.distance_m, listen=args.listen,
                            router=router.endpoint if router else args.router, can=args.can,
                            rig_timeouts=args.timeouts == "rig", model=Path(model),
                            overrides=world_overrides(args), fallback=args.fallback,
                            can_log=_absolute(args.can_log), auth=args.auth,
                            mcap=_absolute(args.mcap), foxglove_port=args.foxglove)
        report = run_session(cfg, workdir, say, stream, rich=stream.isatty(),
                             plot_dir=Path(args.plot) if args.plot else None)
    except ZenohConfigError as err:
        raise UsageError(f"live: {err}") from None
    except LiveError as err:
        print(f"platoon-sim live: {err}", file=sys.stderr)
        return 1
    finally:
        if router is not None:
            router.close()
    if args.json:
        print(json.dumps(report, indent=2))
        return 0
    gap = report["min_gap_m"]
    fallback = report["first_fallback_after_falsified_s"]
    print(f"\n{report['outcome']} after {report['end_time_s']:.1f} s: min gap "
          f"{'-' if gap is None else f'{gap:.2f} m'} (every pair), "
          f"{'collided' if report['collided'] else 'no collision'}; "
          f"{report['falsified_beacons']} falsified beacons delivered"
          + ("" if fallback is None else f", first fallback {fallback:.2f} s after the first"))
    for link, rows in report["injectors"].items():
        for row in rows:
            off = row["detached_s"]
            print(f"  injector on {link}: attached at {row['attached_s']:.1f} s, detached at "
                  f"{'-' if off is None else f'{off:.1f} s'}, "
                  f"{row['falsified_while_attached']} falsified while attached, "
                  f"{row['falsified_after']} after")
    if "plot" in report:
        print(f"plot: {report['plot']}")
    return 0


def router_main(args: argparse.Namespace) -> int:
    from onboard.runtime.signals import stop_on_signals
    from onboard.runtime.zenoh_config import ZenohConfig, ZenohConfigError, open_session

    try:
        session = open_session(ZenohConfig(mode="router", listen=tuple(args.listen),
                                           config_file=args.zenoh_config or ""))
    except ZenohConfigError as err:
        print(f"platoon-sim router: {err}", file=sys.stderr)
        return 2
    done = stop_on_signals()
    print(f"zenoh router listening on {', '.join(args.listen)}", flush=True)
    try:
        done.wait()
    finally:
        session.close()
    return 0


def add_viz_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--mcap", type=Path, metavar="FILE",
                   help="record every topic to this MCAP file (Foxglove, PlotJuggler; the viz "
                   "extra)")
    p.add_argument("--foxglove", type=int_at_least(0), nargs="?", const=8765, metavar="PORT",
                   help="serve the same topics live over Foxglove's WebSocket protocol on "
                   "127.0.0.1 (default port 8765; 0: any free port, printed)")


def _check_viz(args: argparse.Namespace) -> None:
    if args.mcap is not None or args.foxglove is not None:
        from onboard.viz.sink import require_sdk

        require_sdk()


def _absolute(path: Path | None) -> Path | None:
    """The daemons run in their own work directories: a relative DIR is the caller's."""
    return None if path is None else path.resolve()


def redteam_main(args: argparse.Namespace) -> int:
    import logging
    import tempfile

    from sim_harness.live.redteam import PROBES, run_probe, table

    if args.list:
        for probe in PROBES:
            print(f"{probe.name}: {probe.adversary}; {probe.what}")
        return 0
    names = [n.strip() for n in args.only.split(",")] if args.only else [p.name for p in PROBES]
    known = {p.name for p in PROBES}
    unknown = [n for n in names if n not in known]
    if unknown:
        raise UsageError(f"redteam: no probe {', '.join(map(repr, unknown))}; the probes: "
                         f"{', '.join(sorted(known))}")
    # the probes' own garbage, as the rig's buses log it, is not news here
    logging.getLogger("onboard.runtime.can_zenoh").setLevel(logging.ERROR)
    workdir = args.workdir or Path(tempfile.mkdtemp(prefix="platoon-redteam-"))
    stream = sys.stderr if args.json else sys.stdout
    rows = []
    for k, probe in enumerate(p for p in PROBES if p.name in names):
        print(f"[{k + 1}/{len(names)}] {probe.name} ({probe.adversary}) ...", file=stream,
              flush=True)
        row = run_probe(probe, workdir / probe.name.replace(" ", "-"), args.seed)
        rows.append(row)
        print(f"    refused: {'yes' if row['refused'] else 'NO'}, daemons running: "
              f"{'yes' if row['daemons_running'] else 'NO'}, rejects {row['rejects']}",
              file=stream, flush=True)
    if args.json:
        print(json.dumps({"probes": rows}, indent=2))
    else:
        print(table(rows))
    return 0 if all(r["refused"] and r["daemons_running"] and r["safe"] for r in rows) else 1
