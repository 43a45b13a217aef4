"""Every benchmark the project has, one after another, into a markdown report with plots.

    python bench/report.py [--out docs/perf] [--quick]

Runs: the daemon under live loopback inputs, normal, SCHED_FIFO and pinned (per-stage and
total latency, wake-up lateness, misses, RSS, start-up; this machine's own stalls before
and after), a latency CDF from ``onboard profile --plot``, the detectors (single row and
batch), the solver against pygambit, the simulator's speed, the fuzzers' long run, and the
live fault injection. Each benchmark's JSON lands beside ``REPORT.md``; rerun it on your rig
and compare. ``--quick`` shortens the daemon runs (6,000 cycles instead of 60,000) and the
fuzzing (100,000 instead of a million of each): for a first look, not for the record.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "bench"


REUSE = False  # --reuse: a benchmark whose JSON is already there is not run again


def run_json(args: list[str], out: Path, label: str) -> dict[str, Any]:
    if REUSE and out.exists():
        return json.loads(out.read_text())
    print(f"report: {label} ...", file=sys.stderr, flush=True)
    t0 = time.monotonic()
    done = subprocess.run([sys.executable, *args, "--json"], capture_output=True, text=True,
                          cwd=ROOT)
    if done.returncode not in (0, 1):
        raise SystemExit(f"report: {label} failed ({done.returncode}):\n{done.stderr[-3000:]}")
    data = json.loads(done.stdout)
    data["_wall_s"] = round(time.monotonic() - t0, 1)
    data["_exit_status"] = done.returncode
    out.write_text(json.dumps(data, indent=2) + "\n")
    print(f"report: {label} done in {data['_wall_s']:.0f} s", file=sys.stderr, flush=True)
    return data


def stage_plot(daemon: dict[str, Any], path: Path) -> None:
    from sim_harness.reporting.plots import _pyplot

    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(9, 5.5))
    names = [*daemon["normal"]["stages"], "total"]
    runs = [(k, RUN_LABELS[k]) for k in RUN_LABELS if k in daemon]
    width = 0.8 / (3 * len(runs))
    colours = ("tab:blue", "tab:orange", "tab:green")
    for j, (key, label) in enumerate(runs):
        run = daemon[key]
        rows = [*run["stages"].values(), run["total"]]
        for i, (q, alpha) in enumerate((("p50_us", 1.0), ("p99_us", 0.65),
                                        ("p9999_us", 0.35))):
            xs = [n + (j * 3 + i - (3 * len(runs) - 1) / 2) * width
                  for n in range(len(names))]
            ax.bar(xs, [r[q] for r in rows], width, alpha=alpha, color=colours[j],
                   label=f"{label} {q[:-3].replace('p9999', 'p99.99')}")
    ax.set_yscale("log")
    ax.set_xticks(range(len(names)), names, rotation=20)
    ax.set_ylabel("latency per cycle (us)")
    ax.axhline(500, color="k", lw=0.8, ls="--")
    ax.text(len(names) - 0.5, 520, "p99 target 0.5 ms", ha="right", fontsize=8)
    ax.set_title("onboard daemon, per stage: p50 / p99 / p99.99")
    ax.legend(fontsize=7, ncol=3, loc="upper center", bbox_to_anchor=(0.5, -0.2))
    ax.grid(alpha=0.3, axis="y")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def fmt(x: float | None, unit: str = "", digits: int = 0) -> str:
    return "-" if x is None else f"{x:.{digits}f}{unit}"


RUN_LABELS = {"normal": "normal scheduler", "sched_fifo": "SCHED_FIFO",
              "sched_fifo_pinned": "SCHED_FIFO, pinned, locked, warmed"}


def startup_lines(startup: dict[str, list[float]] | None) -> list[str]:
    if not startup:
        return []
    return ["`onboard run` from process start to its first cycle (no inputs, as in a car "
            "before the sensors are up): "
            + "; ".join(f"{key} config {min(v):.2f}-{max(v):.2f} s ({len(v)} starts)"
                        for key, v in startup.items()) + " (target 1.5 s).", ""]


def daemon_section(daemon: dict[str, Any], cycles: int) -> list[str]:
    runs = {k: daemon[k] for k in RUN_LABELS if k in daemon}
    r = list(runs.values())

    def row(label: str, cell: Any, target: str = "") -> str:
        return f"| {label} | " + " | ".join(cell(x) for x in r) + f" | {target} |"

    def q3(x: dict[str, Any]) -> str:
        t = x["total"]
        return f"{fmt(t['p50_us'], ' us')} / {fmt(t['p99_us'], ' us')} / " \
               f"{fmt(t['p9999_us'], ' us')}"

    pinned = daemon.get("sched_fifo_pinned", {}).get("realtime", {})
    w = daemon.get("wake_penalty")
    before, after = daemon["stalls_before"], daemon["stalls_after"]
    lines = [
        "## The daemon under live loopback inputs (`bench/bench_daemon.py`)",
        "",
        f"{cycles:,} cycles at 100 Hz each, inputs from a separate feeder process over zenoh,"
        " the `residual_cusum` model, game defender."
        + (f" Pinned: the loop on CPU {pinned.get('loop_cpu')}, the zenoh threads on "
           f"{pinned.get('helper_cpus')}, memory locked {pinned.get('memory_locked')}, "
           f"caches warmed {daemon.get('warm_us', 500)} us before each deadline (the last "
           "cycle's decode and core once more, results dropped)."
           if pinned else ""),
        "",
        "| | " + " | ".join(RUN_LABELS[k] for k in runs) + " | target |",
        "|---|" + "---|" * len(runs) + "---|",
        row("total p50 / p99 / p99.99", q3, "p99 <= 500 us, p99.99 <= 2000 us"),
        row("wake-up lateness p50 / p99", lambda x: f"{fmt(x['wake_lateness']['p50_us'], ' us')}"
            f" / {fmt(x['wake_lateness']['p99_us'], ' us')}"),
        row("deadline misses", lambda x: f"{x['deadline_misses']}", "0 with FIFO"),
        row("RSS", lambda x: f"{x['rss_mb']} MB", "<= 100 MB"),
        row("first cycle after start" if "inputs_wait_s" in r[0] else
            "first cycle after start, with the wait for the feeder",
            lambda x: fmt(x["first_cycle_s"], " s", 2), "<= 1.5 s"),
        row("CPU, whole process", lambda x: fmt(x.get("cpu_percent"), " %", 1)),
        "",
        *startup_lines(daemon.get("startup")),
        "Per stage, p50 / p99 / p99.99 (us):",
        "",
        "| stage | " + " | ".join(RUN_LABELS[k] for k in runs) + " |",
        "|---|" + "---|" * len(runs),
        *[f"| {name} | " + " | ".join(
            f"{fmt(x['stages'][name]['p50_us'])} / {fmt(x['stages'][name]['p99_us'])} / "
            f"{fmt(x['stages'][name]['p9999_us'])}" for x in r) + " |"
          for name in r[0]["stages"]],
        "",
        "The floor this machine puts under those figures: a thread that only reads the clock "
        f"saw {before['stalls_over_1ms']} gaps over 1 ms in {before['seconds']:.0f} s before "
        f"the runs (longest {before['longest_us'] / 1e3:.0f} ms) and "
        f"{after['stalls_over_1ms']} after (longest {after['longest_us'] / 1e3:.0f} ms).",
    ]
    if w:
        lines[-1] += (
            f" And the same code is slower right after a 10 ms sleep than back to back: the "
            f"cycle core with the ONNX detector {w['core_back_to_back_p50_us']:.0f} us -> "
            f"{w['core_after_sleep_p50_us']:.0f} us ({w['core_slowdown']:.1f}x), one system "
            f"call {w['syscall_back_to_back_p50_us']:.2f} us -> "
            f"{w['syscall_after_sleep_p50_us']:.1f} us ({w['syscall_slowdown']:.0f}x): the "
            "host takes an idle vCPU away and gives it back with cold caches.")
    lines += ["No scheduling inside a guest hides a vCPU that is not running: on such a host "
              "the tails and misses are the host's.", ""]
    return lines


def sim_split_lines(split: dict[str, Any] | None) -> list[str]:
    if split is None:
        return []
    return [f"Where the time goes ({split['scenario']}; 250x real time allows "
            f"{split['step_us_at_250x']:.0f} us a 10 ms step):", "",
            "| | us a step | real time |", "|---|---|---|",
            *[f"| {name} | {us:.1f} | {split['real_time_factor'][name]:.0f}x |"
              for name, us in split["step_us"].items()],
            f"| each defended follower's cycle core | {split['core_us_per_follower']:.1f} | |",
            f"| of which `step` alone, on recorded inputs | "
            f"{split['cycle_step_alone_us']:.1f} | |", ""]


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=ROOT / "docs" / "perf")
    p.add_argument("--quick", action="store_true")
    p.add_argument("--reuse", action="store_true",
                   help="keep the JSON already in --out (rewrite the report from it)")
    args = p.parse_args()
    global REUSE
    REUSE = args.reuse
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    cycles = 6_000 if args.quick else 60_000
    fuzz_n = 100_000 if args.quick else 1_000_000
    t0 = time.monotonic()

    daemon = run_json([str(BENCH / "bench_daemon.py"), "--cycles", str(cycles), "--out",
                       str(out / "bench_daemon.json")], out / "bench_daemon.json",
                      f"daemon, 3 x {cycles} cycles (normal, SCHED_FIFO, pinned)")
    print("report: latency CDF ...", file=sys.stderr, flush=True)
    if not (REUSE and (out / "latency_cdf.png").exists()):
        subprocess.run([sys.executable, "-m", "onboard", "profile", "--cycles",
                        str(min(cycles, 12_000)), "--plot", str(out / "latency_cdf.png")],
                       check=True, capture_output=True, cwd=ROOT)
    detector = run_json([str(BENCH / "bench_detector.py")], out / "bench_detector.json",
                        "detectors")
    solver = run_json([str(BENCH / "bench_solver.py")], out / "bench_solver.json",
                      "solver vs pygambit")
    sim = run_json([str(BENCH / "bench_sim.py")], out / "bench_sim.json", "simulator")
    fuzz = run_json([str(BENCH / "fuzz_long.py"), "--frames", str(fuzz_n), "--beacons",
                     str(fuzz_n)], out / "fuzz_long.json", f"fuzzing, {fuzz_n} of each")
    faults = run_json([str(BENCH / "faults.py")], out / "faults.json", "fault injection")
    stage_plot(daemon, out / "daemon_stages.png")

    took_s = sum(d.get("_wall_s", 0) for d in (daemon, detector, solver, sim, fuzz, faults))
    lines = [
        "# Performance report",
        "",
        (f"`python bench/report.py --reuse`, {time.strftime('%Y-%m-%d')}: rewritten from the "
         "JSON beside this file, each figure as its benchmark last measured it"
         + (f" (the simulator's on {sim['measured']})" if "measured" in sim else "") + "."
         if REUSE else
         f"`python bench/report.py{' --quick' if args.quick else ''}`, "
         f"{time.strftime('%Y-%m-%d')}, on {platform.machine()} with {os.cpu_count()} cores, "
         f"Python {platform.python_version()}, {platform.platform()}; the benchmarks took "
         f"{took_s / 60:.0f} minutes. Every figure's JSON is beside this file."),
        "",
        *daemon_section(daemon, cycles),
        "![per stage](daemon_stages.png)",
        "",
        "![latency CDF](latency_cdf.png)",
        "",
        "## Detectors (`bench/bench_detector.py`)",
        "",
        "| model | single row p50 / p99 | batch 1024, one core |",
        "|---|---|---|",
        *[f"| {m} | {detector[m]['single_row']['p50_us']:.1f} / "
          f"{detector[m]['single_row']['p99_us']:.1f} us | "
          f"{detector[m]['batch_1024_rows_per_s'] / 1e6:.1f} M rows/s |"
          for m in ("paper_dnn", "residual_cusum")],
        "",
        "## The game solver against pygambit (`bench/bench_solver.py`)",
        "",
        "| case | closed form | pygambit lcp (float) | speed-up |",
        "|---|---|---|---|",
        *[f"| {label} | {row['closed_form']['min_us']:.2f} us | "
          + (f"{row['gambit_lcp_float']['min_us']:.0f} us | "
             f"{row['speedup_vs_lcp_float']['median']:.0f}x |" if "gambit_lcp_float" in row
             else f"{row.get('gambit')} | - |")
          for label, row in solver["per_call"].items()],
        "",
        "Batch solver: " + ", ".join(f"{k} {v * 1e3:.0f} ns per game"
                                      for k, v in solver["batch_per_game_us"].items())
        + f"; the whole cycle-core step p50 {solver['cycle_step']['p50_us']:.1f} us, "
        f"p99 {solver['cycle_step']['p99_us']:.1f} us.",
        "",
        "## The simulator (`bench/bench_sim.py`)",
        "",
        *([f"Measured {sim['measured']} ({sim['machine']})."] if "measured" in sim else []),
        "",
        *[f"- {k}: {v['real_time_factor_median']:.0f}x real time "
          f"({v['sim_s']:.0f} s simulated)" for k, v in sim["single_run"].items()],
        f"- S3 x {sim['all_cores']['runs']} seeds on all cores: "
        f"{sim['all_cores']['seed_seconds_per_wall_second']:.0f} simulated s per wall s",
        "",
        *sim_split_lines(sim.get("where_the_time_goes")),
        "## Fuzzing (`bench/fuzz_long.py`)",
        "",
        f"{fuzz['hostile_frames']:,} hostile CAN frames and {fuzz['hostile_beacons']:,} "
        f"hostile beacons over {fuzz['cycles']:,} cycles (seed {fuzz['seed']}): "
        f"{fuzz['crashes']} crashes, {fuzz['invalid_input_in_state']} invalid inputs in the "
        f"state, {fuzz['mode_frames_outside_dbc']} mode frames outside the DBC, "
        f"{fuzz['over_10ms_because_of_input']} cycles over 10 ms because of the input "
        f"({fuzz['over_10ms_host_stall']} host stalls). Cycle p50 / p99 / p99.99: "
        f"{fuzz['cycle_us']['p50']:.0f} / {fuzz['cycle_us']['p99']:.0f} / "
        f"{fuzz['cycle_us']['p9999']:.0f} us.",
        "",
        "| reason | must be counted | counted |",
        "|---|---|---|",
        *[f"| {k} | {fuzz['rejects_expected'].get(k, 0):,} | "
          f"{fuzz['rejects_counted'].get(k, 0):,} |"
          for k in sorted(set(fuzz["rejects_expected"]) | set(fuzz["rejects_counted"]))],
        "",
        "## Fault injection in live runs (`bench/faults.py`)",
        "",
        "Vehicle 3's daemon with its vehicle time-outs (beacons 0.1 s, radar 0.05 s), the "
        "harness's heartbeat time-out 0.3 s; times as the harness observes them (it reads the "
        "mode frames every 10 ms).",
        "",
        "| fault | what | safe mode | time to safe | time to recover | ACC during | "
        "reasons seen |",
        "|---|---|---|---|---|---|---|",
        *[f"| {r['fault']} | {r['what']} | {r['safe_mode_reason'] or 'none expected'} | "
          f"{fmt(r['time_to_safe_s'], ' s', 3)} | {fmt(r['time_to_recover_s'], ' s', 3)} | "
          f"{fmt(r['fallback_fraction_during'], '', 2)} | {', '.join(r['reasons'])} |"
          for r in faults["faults"]],
        "",
        f"Between the faults the vehicle was in ACC {faults['fallback_fraction_quiet']:.1%} of the "
        "time" + (f" ({', '.join(faults['quiet_reasons'])}: with the vehicle radar time-out "
                  "of 50 ms, this host's stalls trip the radar fault now and then). "
                  if faults["fallback_fraction_quiet"] else ". ")
        + "Times vary from run to run by the host's stalls and the processes' start-up. "
        f"Collided: {faults['collided']}. The killed daemon's recording: "
        f"{faults['killed_daemon_recording'].get('rows')} cycles, contiguous "
        f"{faults['killed_daemon_recording'].get('contiguous')}, replays bit for bit "
        f"{faults['killed_daemon_recording'].get('replays_bit_for_bit')} (no trailer: it was "
        "killed); the restarted one's: "
        f"{faults['restarted_daemon_recording'].get('rows')} cycles of "
        f"{faults['restarted_daemon_cycles']} run, complete "
        f"{faults['restarted_daemon_recording'].get('complete')}, replays bit for bit "
        f"{faults['restarted_daemon_recording'].get('replays_bit_for_bit')}.",
        "",
    ]
    (out / "REPORT.md").write_text("\n".join(lines))
    print(f"report: {out / 'REPORT.md'} ({(time.monotonic() - t0) / 60:.0f} min)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
