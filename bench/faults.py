"""Fault injection in live runs: what the defended vehicle does, how fast it reaches the safe
mode and how fast it recovers, and whether the daemon's recording lost anything.

    python bench/faults.py [--json] [--out docs/perf/faults.json]

Two live S1 runs (vehicle 3's daemon as a real process, the game defender, the daemon's
*vehicle* time-outs: beacons 0.1 s, radar 0.05 s; heartbeat 0.3 s; the daemon records).
Run 1, peer-to-peer, one fault after another with normal driving between: random beacon
loss, burst loss, delayed beacons, CAN silence, a CAN flood at full bus load, an injected
slow cycle, the daemon killed (SIGKILL) and restarted. Run 2, every session a client of a
zenoh router, which is killed and restarted. Times are what the harness observes (it reads
the mode frames every 10 ms), in seconds of the run.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from onboard.core.messages import Mode, Reason  # noqa: E402
from sim_harness.live.daemons import DaemonSpec  # noqa: E402
from sim_harness.live.demo import Router  # noqa: E402
from sim_harness.live.harness import LiveConfig, StepView  # noqa: E402
from sim_harness.live.rig import LiveRig  # noqa: E402
from sim_harness.model.result import RunResult  # noqa: E402
from sim_harness.plan.scenarios import scenario  # noqa: E402

CACC = int(Mode.CACC)


def first_after(t: np.ndarray, ok: np.ndarray, t0: float) -> float | None:
    idx = np.nonzero((t >= t0) & ok)[0]
    return None if len(idx) == 0 else float(t[idx[0]])


def settled_after(t: np.ndarray, mode: np.ndarray, t0: float, hold_s: float = 0.5
                  ) -> float | None:
    """First time from t0 on that the vehicle is in CACC and stays there hold_s."""
    cacc = mode == CACC
    for i in np.nonzero((t >= t0) & cacc)[0]:
        window = (t >= t[i]) & (t < t[i] + hold_s)
        if cacc[window].all():
            return float(t[i])
    return None


def fault_row(name: str, what: str, r: RunResult, begin: float, end: float,
              safe_from: float | None = None, expect: int | None = None) -> dict[str, Any]:
    """``expect``: the Reason bits the safe mode must carry (0: the heartbeat, no daemon
    to give one; None: no safe mode is expected, the fault must be ridden out)."""
    t, mode, reason = r.trace.t_s, r.trace.modes[:, 1], r.trace.reason
    during = (t >= begin) & (t < end + 0.3)
    reasons = sorted({Reason(int(x)).name or "NONE" for x in np.unique(reason[during])
                      if x})
    lost = [g for g in r.live.heartbeat_gaps.get(3, []) if g[0] is not None
            and begin <= g[0] <= end + 1.0]
    if lost:
        reasons.append("HEARTBEAT_LOST")
    reasons = reasons or ["NONE"]
    if expect is None:
        safe = None
    elif expect == 0:
        safe = next((g[0] for g in r.live.heartbeat_gaps.get(3, []) if g[0] is not None
                     and g[0] >= begin), None)
    else:
        safe = first_after(t, (mode != CACC) & ((reason & expect) != 0), begin)
    back = settled_after(t, mode, end)
    ref = begin if safe_from is None else safe_from
    return {"fault": name, "what": what, "begin_s": round(begin, 3), "end_s": round(end, 3),
            "safe_mode_reason": None if expect is None else
            ("HEARTBEAT_LOST" if expect == 0 else Reason(expect).name),
            "fallback_fraction_during": round(
                float((mode[(t >= begin) & (t < end)] != CACC).mean()), 3)
            if ((t >= begin) & (t < end)).any() else None,
            "reasons": reasons,
            "time_to_safe_s": None if safe is None or safe > end + 1.0 else round(safe - ref, 3),
            "time_to_recover_s": None if back is None else round(back - end, 3)}


def injector_onset(proc: subprocess.Popen[str], start_wall_s: float) -> float:
    """Scenario time of the injector's onset, from the line it prints."""
    import re

    out, _ = proc.communicate(timeout=30)
    m = re.search(r"onset on .*wall clock (\d+\.\d+)", out)
    if m is None:
        raise RuntimeError(f"the injector printed no onset:\n{out}")
    return float(m.group(1)) - start_wall_s


def check_recording(path: Path | None) -> dict[str, Any]:
    if path is None or not path.exists():
        return {"path": None}
    from onboard.runtime.recorder import read

    header, rows = read(path)
    ks = [row["k"] for row in rows]
    done = subprocess.run([sys.executable, "-m", "onboard", "replay", str(path)],
                          capture_output=True, text=True, timeout=600)
    return {"path": str(path), "rows": len(rows), "contiguous": ks == list(range(len(ks))),
            "complete": header["complete"], "replays_bit_for_bit": done.returncode == 0}


def run_peer(workdir: Path) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    cfg = LiveConfig(scenario("S1").world, seed=5)
    spec = DaemonSpec(3, defender="game", validity=(), record=True, fault_stall_ms=200.0)
    plan = {"drop": (3.0, 6.0), "burst": (9.0, 13.0), "delay": (16.0, 19.0),
            "silence": (22.0, 23.0), "flood": (26.0, 29.0), "stall": (32.0, 32.2),
            "kill": (35.0, 37.0)}
    marks: dict[str, float] = {}
    injectors: dict[str, subprocess.Popen[str]] = {}
    with LiveRig(cfg, workdir, [spec]) as rig:
        first = rig.daemons[3]
        world = rig.world
        assert world is not None

        def on_step(v: StepView) -> None:
            t = v.t_s
            for name, args in (("drop", ["drop", "--p", "0.5"]),
                               ("burst", ["burst", "--burst-s", "0.5", "--period-s", "2"]),
                               ("delay", ["replay", "--delay-s", "0.3"])):
                begin, end = plan[name]
                if name not in injectors and t >= begin - 1.5:  # it takes ~1 s to start
                    injectors[name] = rig.start_injector(["--link", "2:3", "--seed", "5",
                                                          *args, "--onset-s", "1.5"],
                                                         quiet=True)
                elif name in injectors and t >= end and f"{name}-end" not in marks:
                    injectors[name].terminate()
                    marks[f"{name}-end"] = t
            b, e = plan["silence"]
            if t >= b and "silence" not in marks:
                world.can_silent_until[3] = e
                marks["silence"] = t
            b, e = plan["flood"]
            if b <= t < e:
                world.can_flood_per_step[3] = 40  # ~4,000 frames/s: a 500 kbit/s bus full
            elif t >= e:
                world.can_flood_per_step.pop(3, None)
            if t >= plan["stall"][0] and "stall" not in marks:
                rig.daemons[3].stall()
                marks["stall"] = t
            if t >= plan["kill"][0] and "kill" not in marks:
                rig.kill_daemon(3)
                marks["kill"] = t
            if t >= plan["kill"][1] and "restart" not in marks:
                rig.restart_daemon(3, record_as="restarted")
                marks["restart"] = t

        result = rig.run(on_step)
        second = rig.daemons[3]
        stats = rig.stop_daemons()[3]
    rows = []
    for name, what in (("drop", "random beacon loss, p = 0.5 (platoon-attack drop)"),
                       ("burst", "burst loss, 0.5 s of every 2 s (platoon-attack burst)"),
                       ("delay", "every beacon 0.3 s late (platoon-attack replay)")):
        begin = plan[name][0]
        end = marks.get(f"{name}-end", plan[name][1])
        onset = injector_onset(injectors[name], result.live.start_wall_s)
        rows.append(fault_row(name, what, result, min(begin, onset), end, safe_from=onset,
                              expect=None if name == "drop" else int(Reason.BEACON_LOSS)))
    rows.append(fault_row("can_silence", "no radar or ego frames for 1 s", result,
                          *plan["silence"], expect=int(Reason.RADAR_INVALID)))
    rows.append(fault_row("can_flood", "40 junk frames every 10 ms beside the sensors "
                          "(~4,000 frames/s, a 500 kbit/s bus full) for 3 s", result,
                          *plan["flood"]))
    rows.append(fault_row("slow_cycle", "one cycle 200 ms long (SIGUSR1, --fault-stall-ms)",
                          result, marks["stall"], marks["stall"] + 0.2))
    lost = result.live.heartbeat_gaps[3]
    kill_row = fault_row("daemon_kill", "SIGKILL of the daemon, a new one started 2 s later",
                         result, marks["kill"], marks["restart"], expect=0)
    kill_row["heartbeat_lost_after_kill_s"] = (round(lost[0][0] - marks["kill"], 3)
                                               if lost else None)
    kill_row["heartbeat_timeout_s"] = cfg.heartbeat_timeout_s
    rows.append(kill_row)
    quiet = np.ones(len(result.trace.t_s), bool)
    for b, e in [*plan.values(), (marks["stall"], marks["stall"] + 0.2)]:
        quiet &= ~((result.trace.t_s > b - 2.0) & (result.trace.t_s < e + 2.0))
    quiet &= result.trace.t_s > 1.0
    extra = {"fallback_fraction_quiet":
             round(float((result.trace.modes[quiet, 1] != CACC).mean()), 4),
             "quiet_reasons": sorted({Reason(int(x)).name for x in
                                      np.unique(result.trace.reason[quiet]) if x}),
             "killed_daemon_recording": check_recording(first.recording),
             "restarted_daemon_recording": check_recording(second.recording),
             "restarted_daemon_cycles": None if stats is None else stats["cycles"],
             "collided": result.collided, "min_gap_m": round(result.min_gap_m, 3),
             "late_harness_steps": result.live.late_steps,
             "max_harness_lag_s": result.live.max_lag_s}
    return rows, extra


def run_router(workdir: Path) -> dict[str, Any]:
    router = Router()
    cfg = LiveConfig(replace(scenario("S1").world, distance_m=400.0), seed=6)
    marks: dict[str, float] = {}
    try:
        with LiveRig(cfg, workdir, [DaemonSpec(3, defender="game", validity=())],
                     router=router.endpoint) as rig:
            def on_step(v: StepView) -> None:
                nonlocal router
                if v.t_s >= 5.0 and "kill" not in marks:
                    router.proc.kill()
                    router.proc.wait()
                    marks["kill"] = v.t_s
                if v.t_s >= 6.0 and "restart" not in marks:
                    router = Router(router.endpoint)
                    marks["restart"] = v.t_s

            result = rig.run(on_step)
    finally:
        router.close()
    row = fault_row("router_restart", "the zenoh router killed, restarted 1 s later on the "
                    "same endpoint (every session its client)", result, marks["kill"],
                    marks["restart"], expect=0)
    after = [t for t, g in result.live.links[(2, 3)].deliveries if g and t > marks["restart"]]
    row["beacons_back_after_restart_s"] = (round(after[0] - marks["restart"], 3) if after
                                           else None)
    row["collided"] = result.collided
    return row


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--json", action="store_true")
    p.add_argument("--out", type=Path, help="also write the JSON here")
    p.add_argument("--workdir", type=Path, default=Path("/tmp/platoon-faults"))
    args = p.parse_args()
    t0 = time.monotonic()
    rows, extra = run_peer(args.workdir / "peer")
    rows.append(run_router(args.workdir / "router"))
    out = {"faults": rows, **extra, "wall_s": round(time.monotonic() - t0, 1)}
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(out, indent=2))
    if args.json:
        print(json.dumps(out, indent=2))
        return 0
    print(f"{'fault':15s} {'to safe s':>9s} {'recover s':>9s} {'ACC during':>10s}  reasons seen")
    for r in rows:
        safe = "-" if r["time_to_safe_s"] is None else f"{r['time_to_safe_s']:.3f}"
        back = "-" if r["time_to_recover_s"] is None else f"{r['time_to_recover_s']:.3f}"
        during = r["fallback_fraction_during"]
        acc = "-" if during is None else f"{during:.2f}"
        print(f"{r['fault']:15s} {safe:>9s} {back:>9s} {acc:>10s}  {','.join(r['reasons'])}")
    print(json.dumps(extra, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
