"""``onboard profile``: the daemon's loop for N cycles with per-stage latency, on live inputs
(a loopback feeder process of its own, or a config's), or the cycle on a recording's."""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from onboard.core.schema import ConfigError, to_toml
from onboard.runtime.cliutil import int_at_least, non_negative_float, positive_int
from onboard.runtime.resources import DEFAULT_MODEL_NAME
from onboard.runtime.signals import stop_on_signals

QUANTILES = ("p50_us", "p99_us", "p999_us", "p9999_us", "max_us")


def add_parser(sub: Any) -> None:
    p = sub.add_parser("profile", help="run N cycles and report per-stage latency")
    p.add_argument("--cycles", type=positive_int, default=6000, help="cycles to run and time")
    p.add_argument("--config", type=Path,
                   help="live inputs as configured (default: loopback inputs of its own)")
    p.add_argument("--recording", type=Path,
                   help="time the cycle on a recording's inputs instead (no I/O)")
    p.add_argument("--fifo", type=int, default=0, choices=range(0, 100), metavar="PRIORITY",
                   help="SCHED_FIFO priority 1-99 (default 0: off)")
    p.add_argument("--cpu", type=int_at_least(-1), default=-1,
                   help="pin the loop to this CPU, the zenoh threads to the others")
    p.add_argument("--lock-memory", action="store_true", help="mlockall the daemon")
    p.add_argument("--warm-us", type=non_negative_float, default=0.0,
                   help="wake this early and rerun the last cycle to warm the caches")
    p.add_argument("--spin-us", type=non_negative_float, default=0.0,
                   help="busy-wait this long before each deadline (default 0: sleep)")
    p.add_argument("--model", default=DEFAULT_MODEL_NAME,
                   help="a shipped detector by name, or a path to an .onnx with its card "
                   f"(default {DEFAULT_MODEL_NAME})")
    p.add_argument("--auth", choices=("ecdsa", "hmac", "none"), default="ecdsa",
                   help="how the loopback feeder's beacons are authenticated (a throwaway "
                   "platoon's certificates, or key file), as the daemon verifies them; "
                   "unless none, its CAN frames too (SecOC-style MAC frames)")
    p.add_argument("--record", type=Path, metavar="FILE",
                   help="record the cycles as the daemon does ([recorder] path, JSON lines)")
    p.add_argument("--mcap", type=Path, metavar="FILE",
                   help="record the cycles' topics as MCAP ([recorder] mcap; the viz extra)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--plot", type=Path, help="write a latency histogram PNG")
    p.set_defaults(func=profile_main)


def rss_mb() -> float:
    try:
        with open("/proc/self/statm") as fh:
            pages = int(fh.read().split()[1])
        return pages * os.sysconf("SC_PAGE_SIZE") / 2**20
    except (OSError, ValueError):
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def loop_summary(stats: Any, state: Any) -> dict[str, Any]:
    """The figures ``onboard profile --json`` prints and ``run --stats-json`` writes."""
    from onboard.core.messages import Reject

    report = stats.report()
    return {"stages": {k: {q: v[q] for q in QUANTILES} for k, v in report["stages"].items()},
            "total": {q: report["total"][q] for q in QUANTILES},
            "wake_lateness": {q: report["wake_lateness"][q] for q in QUANTILES},
            # what recording ([recorder] path, mcap) took a cycle, after the frames went out
            "record": ({q: report["record"][q] for q in QUANTILES}
                       if stats.record.count else None),
            "cycles": report["cycles"], "deadline_misses": report["deadline_misses"],
            "skipped_deadlines": report["skipped_deadlines"], "rss_mb": round(rss_mb(), 1),
            "first_cycle_s": report["first_cycle_s"],
            "cpu_percent": round(report["cpu_percent"], 1),
            "rejects": int(sum(state.rejects)),
            "rejects_by_reason": {Reject(i).name: n for i, n in enumerate(state.rejects) if n}}


def loopback_config(model: str, v2v_port: int, can_port: int, realtime: Any,
                    auth: Any = None, secoc_keys: str = "", recorder: Any = None) -> Any:
    """Vehicle 3's daemon listening on two loopback ports, for the feeder to connect to.
    ``auth``: its [auth] (default: none, said); ``secoc_keys``: its CAN keys (default:
    counter-only); ``recorder``: its [recorder] (default: none)."""
    from onboard.runtime.can_edge import CanConfig
    from onboard.runtime.daemon_config import (
        AuthConfig,
        AuthScheme,
        DaemonConfig,
        RecorderConfig,
        V2VConfig,
        parse,
    )

    cfg = DaemonConfig(model=model, zenoh=V2VConfig(listen=(f"tcp/127.0.0.1:{v2v_port}",)),
                       can=CanConfig(interface="zenoh", channel="vehicle3", options=(
                           ("listen", (f"tcp/127.0.0.1:{can_port}",)),),
                           secoc_keys=secoc_keys),
                       realtime=realtime, auth=auth or AuthConfig(scheme=AuthScheme.NONE),
                       recorder=recorder or RecorderConfig())
    return parse(to_toml(cfg))  # as a user's file would be: resolved, checked, kept


def throwaway_auth(scheme: str, folder: Path) -> tuple[Any, str, list[str]]:
    """A throwaway platoon's credentials in ``folder`` for vehicle 3's daemon (its [auth],
    its CAN keys: authenticated frames unless ``none``) and the feeder's flags that sign (or
    tag) vehicles 1 and 2's beacons and authenticate the sensor frames alike."""
    from onboard.runtime.daemon_config import AuthConfig, AuthScheme

    if scheme == "none":
        return AuthConfig(scheme=AuthScheme.NONE), "", []
    from onboard.runtime.secoc import write_secoc_keys

    can_keys = folder / "can-keys.toml"
    write_secoc_keys(str(can_keys))
    if scheme == "ecdsa":
        from onboard.runtime.pki import auth_files, make_platoon

        make_platoon(folder, (1, 2, 3))
        return (AuthConfig(scheme=AuthScheme.ECDSA, **auth_files(folder, 3)), str(can_keys),
                ["--pki", str(folder), "--can-keys", str(can_keys)])
    from onboard.runtime.beacon_wire import write_keys

    keys = folder / "beacon-keys.toml"
    write_keys(str(keys), {v: os.urandom(32) for v in (1, 2, 3)})
    return (AuthConfig(scheme=AuthScheme.HMAC, beacon_keys=str(keys)), str(can_keys),
            ["--keys", str(keys), "--can-keys", str(can_keys)])


def profile_main(args: argparse.Namespace) -> int:
    from onboard.runtime import daemon_config
    from onboard.runtime.daemon import Daemon
    from onboard.runtime.zenoh_config import free_loopback_port

    if args.recording is not None:
        result = profile_recording(args.recording, args.cycles)
        print(json.dumps(result, indent=2) if args.json else
              "\n".join(f"{name:10s} p50 {row['p50_us']:7.1f} us  p99 {row['p99_us']:7.1f} us"
                        for name, row in [*result["stages"].items(),
                                          ("total", result["total"])]))
        return 0
    feeder = None
    import tempfile

    scratch = tempfile.TemporaryDirectory(prefix="onboard-profile-")
    if args.config is not None:
        cfg = daemon_config.load(args.config)
    else:
        realtime = daemon_config.RealtimeConfig(
            sched_fifo_priority=args.fifo, cpu=args.cpu, lock_memory=args.lock_memory,
            spin_us=args.spin_us, warm_us=args.warm_us)
        v2v_port, can_port = free_loopback_port(), free_loopback_port()
        auth, can_keys, signing = throwaway_auth(args.auth, Path(scratch.name))
        recorder = daemon_config.RecorderConfig(
            path="" if args.record is None else str(args.record.resolve()),
            mcap="" if args.mcap is None else str(args.mcap.resolve()))
        cfg = loopback_config(args.model, v2v_port, can_port, realtime, auth, can_keys,
                              recorder)
        feeder = subprocess.Popen(
            [sys.executable, "-m", "onboard.runtime.loopback", "--v2v-connect",
             f"tcp/127.0.0.1:{v2v_port}", "--can-connect", f"tcp/127.0.0.1:{can_port}",
             *signing], stdout=subprocess.DEVNULL)
    try:
        daemon = Daemon(cfg)
        stop_on_signals(daemon.stop)
        waited_s = 0.0
        if feeder is not None:
            t_wait = time.monotonic()
            wait_for_inputs(daemon)
            waited_s = time.monotonic() - t_wait
        try:
            stats = daemon.run(args.cycles)
        finally:
            daemon.close()
    finally:
        if feeder is not None:
            feeder.terminate()
            feeder.wait(timeout=5)
        scratch.cleanup()
    out = {**loop_summary(stats, daemon.state), "auth": str(cfg.auth.scheme),
           "can_auth": "secoc" if cfg.can.secoc_keys else "counter-only",
           "sched_fifo": cfg.realtime.sched_fifo_priority,
           "spin_us": cfg.realtime.spin_us, "realtime": daemon.realtime.to_dict(),
           "inputs_wait_s": round(waited_s, 3)}
    if out["first_cycle_s"] is not None:  # the daemon's own start-up, not its feeder's
        out["first_cycle_s"] = max(0.0, out["first_cycle_s"] - waited_s)
    if args.plot:
        plot_stages(stats, args.plot)
    if args.json:
        print(json.dumps(out, indent=2))
        return 0
    print_table(out, daemon.realtime)
    return 0


def print_table(out: dict[str, Any], rt: Any) -> None:
    print(f"{out['cycles']} cycles, deadline misses {out['deadline_misses']}, RSS "
          f"{out['rss_mb']} MB, first cycle {out['first_cycle_s']:.2f} s after start, CPU "
          f"{out['cpu_percent']:.1f}% of one core")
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


def wait_for_inputs(daemon: Any, timeout_s: float = 10.0) -> None:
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


def profile_recording(path: Path, cycles: int) -> dict[str, Any]:
    """The cycle's stages on recorded inputs, back to back (no I/O, no deadlines)."""
    from onboard.runtime.replay import recorded_cycle

    cycle, edges, rows, _ = recorded_cycle(path, cycles)
    for _ in rows:
        cycle.tick(edges.now_s())
    report = cycle.stats.report()
    stages = {n: report["stages"][n] for n in ("features", "detect", "solve", "decide")}
    return {"stages": stages, "total": report["total"], "cycles": len(rows),
            "recording": str(path)}


def plot_stages(stats: Any, path: Path) -> None:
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
