"""``onboard``: run the daemon, profile it, replay a recording through the same core."""

from __future__ import annotations

import argparse
import json
import logging
import resource
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

from onboard.core.config import ConfigError
from onboard.runtime.resources import DEFAULT_MODEL_NAME
from onboard.runtime.signals import stop_on_signals
from onboard.runtime.zenoh_config import free_loopback_port


def _errors() -> tuple[type[Exception], ...]:
    from onboard.runtime.beacon_wire import KeyFileError
    from onboard.runtime.can_codec import CanCodecError
    from onboard.runtime.can_edge import CanEdgeError
    from onboard.runtime.model_card import ModelCardError
    from onboard.runtime.plotting import PlotUnavailable
    from onboard.runtime.recorder import RecordingError
    from onboard.runtime.resources import ResourceError
    from onboard.runtime.zenoh_config import ZenohConfigError

    return (ConfigError, CanCodecError, CanEdgeError, ModelCardError, RecordingError,
            ZenohConfigError, KeyFileError, PlotUnavailable, ResourceError)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="onboard", description="The platoon-guard daemon.")
    parser.add_argument("-v", "--verbose", action="store_true")
    sub = parser.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="run the daemon until SIGTERM or SIGINT")
    r.add_argument("--config", type=Path, required=True, help="the daemon's TOML file")
    r.add_argument("--cycles", type=int, help="stop after this many cycles")
    r.add_argument("--stats-json", type=Path, metavar="FILE",
                   help="at exit, write the loop's latency figures and reject counts here")
    r.add_argument("--fault-stall-ms", type=float, default=0.0, metavar="MS",
                   help="fault injection for tests and rigs: each SIGUSR1 makes the next "
                   "cycle this much slower (default 0: SIGUSR1 is not handled)")
    r.set_defaults(func=run_main)
    p = sub.add_parser("profile", help="run N cycles and report per-stage latency")
    p.add_argument("--cycles", type=int, default=6000)
    p.add_argument("--config", type=Path,
                   help="live inputs as configured (default: loopback inputs of its own)")
    p.add_argument("--recording", type=Path,
                   help="time the core on a recording's inputs instead (no I/O)")
    p.add_argument("--fifo", type=int, default=0, help="SCHED_FIFO priority (default off)")
    p.add_argument("--cpu", type=int, default=-1,
                   help="pin the loop to this CPU, the zenoh threads to the others")
    p.add_argument("--lock-memory", action="store_true", help="mlockall the daemon")
    p.add_argument("--warm-us", type=float, default=0.0,
                   help="wake this early and rerun the last cycle to warm the caches")
    p.add_argument("--spin-us", type=float, default=0.0,
                   help="busy-wait this long before each deadline (default 0: sleep)")
    p.add_argument("--model", default=DEFAULT_MODEL_NAME,
                   help="a shipped detector by name, or a path to an .onnx with its card "
                   f"(default {DEFAULT_MODEL_NAME})")
    p.add_argument("--json", action="store_true")
    p.add_argument("--plot", type=Path, help="write a latency histogram PNG")
    p.set_defaults(func=profile_main)
    y = sub.add_parser("replay", help="feed a recording through the core; compare outputs")
    y.add_argument("recording", type=Path)
    y.set_defaults(func=replay_main)
    return parser


def _install_stop(daemon: Any) -> None:
    stop_on_signals(daemon.stop)


def run_main(args: argparse.Namespace) -> int:
    from onboard.runtime import daemon_config
    from onboard.runtime.daemon import Daemon

    daemon = Daemon(daemon_config.load(args.config))
    _install_stop(daemon)
    if args.fault_stall_ms > 0:
        daemon.stall_s = args.fault_stall_ms / 1e3
        signal.signal(signal.SIGUSR1, lambda *_: daemon.stall_request.set())
    try:
        stats = daemon.run(args.cycles)
    finally:
        daemon.close()
    summary = {**loop_summary(stats, daemon.state), "realtime": daemon.realtime.to_dict()}
    if args.stats_json is not None:
        tmp = args.stats_json.with_suffix(args.stats_json.suffix + ".tmp")
        tmp.write_text(json.dumps(summary, indent=2))
        tmp.replace(args.stats_json)  # whole or not at all, for whoever waits on it
    print(f"onboard: {summary['cycles']} cycles, {summary['deadline_misses']} deadline misses, "
          f"total p99 {summary['total']['p99_us']:.0f} us", file=sys.stderr)
    return 0


def loop_summary(stats: Any, state: Any) -> dict[str, Any]:
    """The figures ``onboard profile --json`` prints and ``run --stats-json`` writes."""
    from onboard.core.messages import Reject

    report = stats.report()
    keys = ("p50_us", "p99_us", "p999_us", "p9999_us", "max_us")
    return {"stages": {k: {q: v[q] for q in keys} for k, v in report["stages"].items()},
            "total": {q: report["total"][q] for q in keys},
            "wake_lateness": {q: report["wake_lateness"][q] for q in keys},
            "cycles": report["cycles"], "deadline_misses": report["deadline_misses"],
            "skipped_deadlines": report["skipped_deadlines"], "rss_mb": round(rss_mb(), 1),
            "first_cycle_s": report["first_cycle_s"],
            "cpu_percent": round(report["cpu_percent"], 1),
            "rejects": int(sum(state.rejects)),
            "rejects_by_reason": {Reject(i).name: n for i, n in enumerate(state.rejects) if n}}



LOOPBACK_CONFIG = """
vehicle_id = 3
predecessor_id = 2
leader_id = 1
model = "{model}"
[zenoh]
listen = ["tcp/127.0.0.1:{v2v}"]
[can]
interface = "zenoh"
channel = "vehicle3"
options = {{ listen = ["tcp/127.0.0.1:{can}"] }}
[realtime]
sched_fifo_priority = {fifo}
spin_us = {spin}
warm_us = {warm}
cpu = {cpu}
lock_memory = {lock}
"""


def rss_mb() -> float:
    try:
        with open("/proc/self/statm") as fh:
            pages = int(fh.read().split()[1])
        import os

        return pages * os.sysconf("SC_PAGE_SIZE") / 2**20
    except (OSError, ValueError):
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def profile_main(args: argparse.Namespace) -> int:
    from onboard.runtime import daemon_config
    from onboard.runtime.daemon import Daemon

    if args.recording is not None:
        result = profile_recording(args.recording, args.cycles)
        print(json.dumps(result, indent=2) if args.json else
              "\n".join(f"{name:10s} p50 {row['p50_us']:7.1f} us  p99 {row['p99_us']:7.1f} us"
                        for name, row in [*result["stages"].items(),
                                          ("total", result["total"])]))
        return 0
    feeder = None
    if args.config is not None:
        cfg = daemon_config.load(args.config)
    else:
        v2v_port, can_port = free_loopback_port(), free_loopback_port()
        cfg = daemon_config.parse(LOOPBACK_CONFIG.format(model=args.model, v2v=v2v_port,
                                                         can=can_port, fifo=args.fifo,
                                                         spin=args.spin_us, cpu=args.cpu,
                                                         warm=args.warm_us,
                                                         lock=str(args.lock_memory).lower()))
        feeder = subprocess.Popen(
            [sys.executable, "-m", "onboard.runtime.loopback", "--v2v-connect",
             f"tcp/127.0.0.1:{v2v_port}", "--can-connect", f"tcp/127.0.0.1:{can_port}"],
            stdout=subprocess.DEVNULL)
    try:
        daemon = Daemon(cfg)
        _install_stop(daemon)
        waited_s = 0.0
        if feeder is not None:
            t_wait = time.monotonic()
            _wait_for_inputs(daemon)
            waited_s = time.monotonic() - t_wait
        try:
            stats = daemon.run(args.cycles)
        finally:
            daemon.close()
    finally:
        if feeder is not None:
            feeder.terminate()
            feeder.wait(timeout=5)
    out = {**loop_summary(stats, daemon.state), "sched_fifo": args.fifo,
           "spin_us": args.spin_us, "realtime": daemon.realtime.to_dict(),
           "inputs_wait_s": round(waited_s, 3)}
    if out["first_cycle_s"] is not None:  # the daemon's own start-up, not its feeder's
        out["first_cycle_s"] = max(0.0, out["first_cycle_s"] - waited_s)
    if args.plot:
        _plot(stats, args.plot)
    if args.json:
        print(json.dumps(out, indent=2))
        return 0
    print(f"{out['cycles']} cycles, deadline misses {out['deadline_misses']}, RSS "
          f"{out['rss_mb']} MB, first cycle {out['first_cycle_s']:.2f} s after start, CPU "
          f"{out['cpu_percent']:.1f}% of one core")
    rt = daemon.realtime
    print(f"scheduler {'SCHED_FIFO' if rt.sched_fifo else 'normal'}; loop "
          + (f"on CPU {rt.loop_cpu}, zenoh threads on {list(rt.helper_cpus)}"
             if rt.loop_cpu is not None else "not pinned")
          + f"; memory {'locked' if rt.memory_locked else 'not locked'}")
    print(f"{'stage':12s} {'p50 us':>8s} {'p99 us':>8s} {'p99.9 us':>9s} {'p99.99 us':>10s} "
          f"{'max us':>8s}")
    for name, row in [*out["stages"].items(), ("total", out["total"]),
                      ("wake late", out["wake_lateness"])]:
        print(f"{name:12s} {row['p50_us']:8.1f} {row['p99_us']:8.1f} {row['p999_us']:9.1f} "
              f"{row['p9999_us']:10.1f} {row['max_us']:8.1f}")
    return 0


def _wait_for_inputs(daemon: Any, timeout_s: float = 10.0) -> None:
    """Until the loopback feeder's beacons and frames arrive (its sessions connect)."""
    deadline = time.monotonic() + timeout_s
    beacons = frames = False
    while time.monotonic() < deadline and not (beacons and frames):
        b, _ = daemon.v2v.drain()
        radar, _, _ = daemon.can.drain(time.time())
        beacons = beacons or bool(b)
        frames = frames or radar is not None
        time.sleep(0.01)
    if not (beacons and frames):
        raise ConfigError("the loopback inputs did not arrive within 10 s")


def _plot(stats: Any, path: Path) -> None:
    from onboard.runtime.plotting import pyplot

    plt = pyplot()
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for name, hist in [*stats.stages.items(), ("total", stats.total)]:
        buckets = hist.buckets()
        if not buckets:
            continue
        edges = [b[0] for b in buckets]
        counts = [b[1] for b in buckets]
        total = sum(counts)
        cdf = [sum(counts[: i + 1]) / total for i in range(len(counts))]
        ax.step(edges, cdf, where="post", label=name, lw=2 if name == "total" else 1)
    ax.set_xscale("log")
    ax.set_xlabel("latency (us)")
    ax.set_ylabel("fraction of cycles")
    ax.set_title("onboard: per-stage latency CDF")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _load_recording(path: Path) -> tuple[dict[str, Any], list[dict[str, Any]], Any, Any]:
    """Header, rows, and the cycle config and scorer the recording was made with."""
    import hashlib

    from onboard.core.config import DetectorRates
    from onboard.runtime import daemon_config
    from onboard.runtime.onnx_scorer import OnnxScorer
    from onboard.runtime.recorder import RecordingError, read

    header, rows = read(path)
    cfg = daemon_config.parse(header["config"])
    model = Path(header.get("model_path", cfg.model))
    if hashlib.sha256(model.read_bytes()).hexdigest() != header["model_sha256"]:
        raise RecordingError(f"{model} is not the model the recording was made with")
    scorer = OnnxScorer(model, cfg.cycle.window)
    cycle_cfg = replace(cfg.cycle, rates=DetectorRates(scorer.card.tpr, scorer.card.fpr))
    return header, rows, cycle_cfg, scorer


def replay_main(args: argparse.Namespace) -> int:
    from onboard.core.cycle import initial_state, step
    from onboard.runtime.recorder import decode_inputs, encode_outputs

    header, rows, cycle_cfg, scorer = _load_recording(args.recording)
    state = initial_state(header["t0"])
    for row in rows:
        state, out = step(state, decode_inputs(row["in"]), cycle_cfg, scorer)
        replayed = json.dumps(encode_outputs(out))
        if replayed != json.dumps(row["out"]):
            print(f"cycle {row['k']}: outputs differ\n  recorded {row['out']}\n  replayed "
                  f"{json.loads(replayed)}", file=sys.stderr)
            return 1
    print(f"{args.recording}: {len(rows)} cycles reproduced bit for bit")
    return 0


def profile_recording(path: Path, cycles: int) -> dict[str, Any]:
    """The core's stages on recorded inputs, back to back (no I/O, no deadlines)."""
    from onboard.core.cycle import STAGE_DETECT, STAGE_FEATURES, STAGE_SOLVE, initial_state, step
    from onboard.runtime.recorder import decode_inputs
    from onboard.runtime.timing import LatencyHistogram

    header, rows, cycle_cfg, scorer = _load_recording(path)
    inputs = [decode_inputs(r["in"]) for r in rows[:cycles]]
    names = ("features", "detect", "solve", "decide")
    hists = {n: LatencyHistogram() for n in names}
    total = LatencyHistogram()
    marks = [0, 0, 0, 0]
    clock = time.perf_counter_ns

    def probe(stage: int) -> None:
        marks[stage] = clock()

    state = initial_state(header["t0"])
    for inp in inputs:
        t0 = clock()
        state, _ = step(state, inp, cycle_cfg, scorer, probe)
        t1 = clock()
        for name, ns in zip(names, (marks[STAGE_FEATURES] - t0,
                                    marks[STAGE_DETECT] - marks[STAGE_FEATURES],
                                    marks[STAGE_SOLVE] - marks[STAGE_DETECT],
                                    t1 - marks[STAGE_SOLVE]), strict=True):
            hists[name].record(ns)
        total.record(t1 - t0)
    return {"stages": {n: h.summary() for n, h in hists.items()}, "total": total.summary(),
            "cycles": len(inputs), "recording": str(path)}


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        return int(args.func(args) or 0)
    except _errors() as err:
        print(f"onboard: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
