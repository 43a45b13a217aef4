"""Sweeps at scale: the same 200-run study in one process, on an embedded cluster of 1 and
of 2 workers (speed-up, and what Dask costs per run), and a committed study on a cluster
started apart (``dask scheduler`` and ``dask worker`` processes, as a user starts them),
compared row by row with the results the embedded cluster wrote.

    python bench/bench_sweep.py [--runs-only] [--study studies/boundary.toml
                                 --against docs/studies/boundary] [--json] [--out FILE]

Targets (issue 14): speed-up of 2 workers over 1 >= 1.8x on a 2-core machine; scheduling
overhead per run <= 5 % of a run; the separate cluster's rows equal the embedded one's on
every metric, bit for bit.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]

# 5 attack strengths x 2 defenders x 20 seeds of S1 (about 0.2 s a run here)
STUDY_200 = """
[study]
name = "bench200"
scenario = "S1"
defenders = ["rule", "game"]
seeds = 20
seed = 100
[fixed]
"payoffs.k_c" = "auto"
[grid]
"attack.vmax_kmh" = [5, 8, 11, 14, 17]
"""

# what differs between two runs of the same key by design: where and when it ran
PLACE = frozenset({"wall_s", "host", "finished_utc"})


def serial(study: Any) -> dict[str, float]:
    """Every run in this process, one after another: the work without any scheduler."""
    from sim_harness.study.engine import tasks
    from sim_harness.study.run import run_one

    every = tasks(study)
    run_one(every[0])  # loads and warms what a worker loads once
    start = time.perf_counter()
    runs = [run_one(t)["wall_s"] for t in every]
    return {"runs": len(runs), "wall_s": time.perf_counter() - start,
            "run_mean_s": sum(runs) / len(runs)}


def embedded(study: Any, workers: int) -> dict[str, Any]:
    from sim_harness.study.engine import RESULTS, dask_client, read_rows, sweep

    t0 = time.perf_counter()
    with dask_client(None, workers):
        pass
    startup_s = time.perf_counter() - t0
    with tempfile.TemporaryDirectory() as tmp:
        outcome = sweep(study, Path(tmp), workers=workers)
        rows = read_rows(Path(tmp) / RESULTS)
    busy_s = sum(r["wall_s"] for r in rows)
    return {"workers": outcome.workers, "runs": outcome.runs_new, "wall_s": outcome.wall_s,
            "cluster_startup_s": startup_s, "batch_runs": outcome.batch_runs,
            "run_mean_s": busy_s / len(rows), "busy_s": busy_s}


def apart(study_path: Path, against: Path, workers: int) -> dict[str, Any]:
    """The study on a scheduler and a worker of ``workers`` processes started as commands,
    its rows compared with ``against``'s."""
    from sim_harness.study.engine import RESULTS, read_rows

    dask = shutil.which("dask")
    if dask is None:
        raise SystemExit("bench_sweep: the dask command is not installed")
    with tempfile.TemporaryDirectory() as tmp:
        info = Path(tmp) / "scheduler.json"
        procs = [subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1", "--port", "0",
                                   "--no-dashboard", "--scheduler-file", str(info)],
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                  start_new_session=True)]
        try:
            while not info.exists():
                time.sleep(0.1)
            time.sleep(0.2)
            address = json.loads(info.read_text())["address"]
            procs.append(subprocess.Popen(
                [dask, "worker", address, "--nworkers", str(workers), "--nthreads", "1",
                 "--no-dashboard"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                start_new_session=True))
            from dask.distributed import Client

            with Client(address, timeout="10s") as client:
                client.wait_for_workers(workers, timeout=60)
            out = Path(tmp) / "out"
            done = subprocess.run(
                [sys.executable, "-m", "sim_harness.cli.main", "sweep", str(study_path),
                 "--out", str(out), "--scheduler", address, "--no-plots", "--json"],
                capture_output=True, text=True, check=False)
            if done.returncode != 0:
                raise SystemExit(f"bench_sweep: the sweep failed:\n{done.stderr}")
            said = json.loads(done.stdout)
            remote = {r["key"]: r for r in read_rows(out / RESULTS)}
        finally:
            for proc in reversed(procs):
                if proc.poll() is None:
                    os.killpg(proc.pid, signal.SIGTERM)
                    proc.wait(timeout=30)
    local = {r["key"]: r for r in read_rows(against / RESULTS)}
    shared = sorted(set(remote) & set(local))
    differ = [k for k in shared
              if set(remote[k]) != set(local[k])
              or any(not _same(remote[k][c], local[k][c]) for c in set(remote[k]) - PLACE)]
    return {"study": str(study_path), "against": str(against), "address": said["scheduler"],
            "workers": said["workers"], "runs": said["runs_total"], "wall_s": said["wall_s"],
            "rows_remote": len(remote), "rows_embedded": len(local),
            "keys_in_both": len(shared), "rows_differing": len(differ),
            "identical": len(shared) == len(remote) == len(local) and not differ}


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, float) and isinstance(b, float) and a != a and b != b:
        return True  # both NaN
    return a == b


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs-only", action="store_true",
                        help="the 200-run study only, not the separate cluster")
    parser.add_argument("--study", type=Path, default=ROOT / "studies" / "boundary.toml")
    parser.add_argument("--against", type=Path, default=ROOT / "docs" / "studies" / "boundary",
                        help="the results directory the embedded sweep of --study wrote")
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()

    import tomllib

    from sim_harness.study.spec import parse

    study = parse(tomllib.loads(STUDY_200), "bench200")
    out: dict[str, Any] = {"cpus": os.cpu_count()}
    print("serial ...", file=sys.stderr)
    out["serial"] = serial(study)
    for n in (1, 2):
        print(f"embedded, {n} worker(s) ...", file=sys.stderr)
        out[f"embedded_{n}"] = embedded(study, n)
    one, two, ser = out["embedded_1"], out["embedded_2"], out["serial"]
    out["speedup_2_over_1"] = one["wall_s"] / two["wall_s"]
    out["speedup_2_over_1_after_startup"] = ((one["wall_s"] - one["cluster_startup_s"])
                                             / (two["wall_s"] - two["cluster_startup_s"]))
    runs = ser["runs"]
    for n in (1, 2):
        e = out[f"embedded_{n}"]
        # wall time on n workers beyond the runs' own time, per run, as a share of a run
        over = (e["wall_s"] * n - e["busy_s"]) / runs
        out[f"overhead_per_run_{n}"] = {"s": over, "share": over / ser["run_mean_s"],
                                        "share_after_startup":
                                        (over - e["cluster_startup_s"] * n / runs)
                                        / ser["run_mean_s"]}
    if not args.runs_only:
        print(f"separate scheduler and 2 workers: {args.study} ...", file=sys.stderr)
        out["apart"] = apart(args.study, args.against, 2)
    text = json.dumps(out, indent=2)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + "\n", encoding="utf-8")
    if args.json:
        print(text)
    else:
        print(f"200 runs of S1, {ser['run_mean_s'] * 1e3:.0f} ms a run in one process "
              f"({ser['wall_s']:.1f} s)")
        for n in (1, 2):
            e, o = out[f"embedded_{n}"], out[f"overhead_per_run_{n}"]
            print(f"  embedded, {n} worker(s): {e['wall_s']:.1f} s (cluster start "
                  f"{e['cluster_startup_s']:.1f} s, {e['batch_runs']} runs a task); Dask per "
                  f"run {o['s'] * 1e3:.1f} ms = {o['share']:.1%} of a run "
                  f"({o['share_after_startup']:.1%} after start-up)")
        print(f"  speed-up 2 over 1: {out['speedup_2_over_1']:.2f}x "
              f"({out['speedup_2_over_1_after_startup']:.2f}x after start-up)")
        if "apart" in out:
            a = out["apart"]
            print(f"{a['study']} on {a['address']} ({a['workers']} workers): {a['runs']} runs "
                  f"in {a['wall_s']:.1f} s; {a['keys_in_both']} keys in both, "
                  f"{a['rows_differing']} rows differ: "
                  f"{'identical' if a['identical'] else 'NOT identical'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
