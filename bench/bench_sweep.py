"""Sweeps at scale: the same 200-run study in one process, on an embedded cluster of 1 and
of 2 workers (speed-up, and what Dask costs per run), and a committed study on a cluster
started apart (``dask scheduler`` and ``dask worker`` processes, as a user starts them),
compared row by row with the results the embedded cluster wrote.

    python bench/bench_sweep.py [--runs-only] [--study studies/boundary.toml
                                 --against docs/studies/boundary] [--json] [--out FILE]

Targets (issue 14): speed-up of 2 workers over 1 >= 1.8x on a 2-core machine; scheduling
overhead per run <= 5 % of a run (against a plain process pool of as many processes: what
Dask adds; from cold, the fixed start-up of processes and cluster included, and warm, per
run alone); the separate cluster's rows equal the embedded one's on every metric, bit for
bit.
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


def _timed_batch(part: list[dict[str, Any]]) -> float:
    from sim_harness.study.run import run_batch

    return sum(r["wall_s"] for r in run_batch(part))


def pool(study: Any, processes: int) -> dict[str, Any]:
    """The runs on a plain process pool, no Dask, from cold (the processes started and their
    imports done in the time, as a sweep's are): what this machine gives ``processes``
    processes at all, the ceiling under any scheduler's speed-up."""
    import multiprocessing

    from sim_harness.study.engine import tasks

    every = tasks(study)
    parts = [every[i:i + 10] for i in range(0, len(every), 10)]
    start = time.perf_counter()
    with multiprocessing.get_context("spawn").Pool(processes) as p:
        busy = sum(p.map(_timed_batch, parts, chunksize=1))
        wall = time.perf_counter() - start
    return {"processes": processes, "wall_s": wall, "run_mean_s": busy / len(every)}


def warm(study: Any, workers: int) -> dict[str, Any]:
    """The sweep on a local cluster already up and warm (its workers have imported and run
    once), against a warm plain pool: Dask's cost per run without any fixed start-up."""
    import multiprocessing

    from dask.distributed import Client, LocalCluster

    from sim_harness.study.engine import RESULTS, read_rows, sweep, tasks

    every = tasks(study)
    with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                      dashboard_address=":0", silence_logs=40) as cluster, \
            Client(cluster) as client:
        client.run(_timed_batch, every[:2])  # imports and a first run on every worker
        with tempfile.TemporaryDirectory() as tmp:
            outcome = sweep(study, Path(tmp), scheduler=cluster.scheduler_address)
            rows = read_rows(Path(tmp) / RESULTS)
    parts = [every[i:i + 10] for i in range(0, len(every), 10)]
    with multiprocessing.get_context("spawn").Pool(workers) as p:
        p.map(_timed_batch, [every[:2]] * workers)
        start = time.perf_counter()
        busy = sum(p.map(_timed_batch, parts, chunksize=1))
        pool_wall = time.perf_counter() - start
    over = (outcome.wall_s - pool_wall) * workers / len(every)
    run_s = busy / len(every)
    return {"workers": workers, "wall_s": outcome.wall_s, "pool_wall_s": pool_wall,
            "run_mean_s": sum(r["wall_s"] for r in rows) / len(rows), "pool_run_mean_s": run_s,
            "overhead_s": over, "overhead_share": over / run_s}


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
            remote = {_identity(r): r for r in read_rows(out / RESULTS)}
        finally:
            for proc in reversed(procs):
                if proc.poll() is None:
                    os.killpg(proc.pid, signal.SIGTERM)
                    proc.wait(timeout=30)
    local = {_identity(r): r for r in read_rows(against / RESULTS)}
    shared = sorted(set(remote) & set(local))
    # rows matched by what they are (cell, defender, seed); keys and code versions compared
    # apart, as committed results may be of an earlier code version with the same numbers
    differ = [k for k in shared
              if set(remote[k]) != set(local[k])
              or any(not _same(remote[k][c], local[k][c])
                     for c in set(remote[k]) - PLACE - {"key", "code_version"})]
    versions = sorted({r["code_version"] for r in [*remote.values(), *local.values()]})
    return {"study": str(study_path), "against": str(against), "address": said["scheduler"],
            "workers": said["workers"], "runs": said["runs_total"], "wall_s": said["wall_s"],
            "rows_remote": len(remote), "rows_embedded": len(local),
            "keys_in_both": len(shared), "rows_differing": len(differ),
            "code_versions": versions,
            "identical": len(shared) == len(remote) == len(local) and not differ}


def _identity(row: dict[str, Any]) -> tuple[Any, ...]:
    return (row["study"], row["cell"], row["defender"], row["seed"])


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, float) and isinstance(b, float) and a != a and b != b:
        return True  # both NaN
    return a == b


def _idle(wall_s: float, slots: int, busy_s: float) -> float:
    """Time the worker slots spent not running a run, as a share of the runs' own time.
    Both sides are measured in the same execution, so the share holds however fast the
    (shared, drifting) machine was at that moment."""
    return (wall_s * slots - busy_s) / busy_s


def summarise(out: dict[str, Any]) -> None:
    """Medians over rounds: wall times, and the drift-proof shares of idle worker time."""
    rounds, runs = out["rounds"], out["serial"]["runs"]
    m: dict[str, float] = {}
    for n in (1, 2):
        e, p, w = (f"embedded_{n}", f"pool_{n}", f"warm_{n}")
        m[f"{e}_wall_s"] = _median([g[e]["wall_s"] for g in rounds])
        m[f"{p}_wall_s"] = _median([g[p]["wall_s"] for g in rounds])
        m[f"idle_cold_dask_{n}"] = _median([_idle(g[e]["wall_s"], n, g[e]["busy_s"])
                                            for g in rounds])
        m[f"idle_cold_pool_{n}"] = _median([_idle(g[p]["wall_s"], n,
                                                  g[p]["run_mean_s"] * runs) for g in rounds])
        m[f"idle_warm_dask_{n}"] = _median([_idle(g[w]["wall_s"], n,
                                                  g[w]["run_mean_s"] * runs) for g in rounds])
        m[f"idle_warm_pool_{n}"] = _median([_idle(g[w]["pool_wall_s"], n,
                                                  g[w]["pool_run_mean_s"] * runs)
                                            for g in rounds])
    # what 2 workers give over 1 with runs of equal speed: the engine's own speed-up
    m["speedup_equal_runs"] = _median([2 * (1 + _idle(g["embedded_1"]["wall_s"], 1,
                                                      g["embedded_1"]["busy_s"]))
                                       / (1 + _idle(g["embedded_2"]["wall_s"], 2,
                                                    g["embedded_2"]["busy_s"]))
                                       for g in rounds])
    m["speedup_wall"] = _median([g["speedup"] for g in rounds])
    m["pool_speedup_wall"] = _median([g["pool_speedup"] for g in rounds])
    m["cluster_startup_s"] = _median([g[f"embedded_{n}"]["cluster_startup_s"]
                                      for g in rounds for n in (1, 2)])
    out["median"] = m


def report(out: dict[str, Any]) -> None:
    m, ser, rounds = out["median"], out["serial"], out["rounds"]
    print(f"200 runs of S1, {ser['run_mean_s'] * 1e3:.0f} ms a run in one process "
          f"({ser['wall_s']:.1f} s); medians of {len(rounds)} rounds")
    print("  worker time not spent in a run, as a share of the runs' time:")
    for n in (1, 2):
        print(f"    {n} worker(s): sweep {m[f'idle_warm_dask_{n}']:.1%} on a warm cluster "
              f"(a warm plain pool {m[f'idle_warm_pool_{n}']:.1%}); "
              f"{m[f'idle_cold_dask_{n}']:.1%} from cold, the cluster's start "
              f"({m['cluster_startup_s']:.1f} s) and the workers' imports included "
              f"(a plain pool from cold {m[f'idle_cold_pool_{n}']:.1%})")
    each = ", ".join(f"{g['speedup']:.2f}" for g in rounds)
    print(f"  speed-up of 2 workers over 1: {m['speedup_equal_runs']:.2f}x with runs of equal "
          f"speed; by wall time {m['speedup_wall']:.2f}x (rounds {each}; a plain pool's "
          f"{m['pool_speedup_wall']:.2f}x: this shared machine drifts)")
    for n in (1, 2):
        print(f"  wall: embedded {n}: {m[f'embedded_{n}_wall_s']:.1f} s, a plain pool of {n}: "
              f"{m[f'pool_{n}_wall_s']:.1f} s")
    if "apart" in out:
        a = out["apart"]
        print(f"{a['study']} on {a['address']} ({a['workers']} workers): {a['runs']} runs "
              f"in {a['wall_s']:.1f} s; {a['keys_in_both']} runs in both, "
              f"{a['rows_differing']} rows differ: "
              f"{'identical' if a['identical'] else 'NOT identical'}"
              f" (code versions: {', '.join(a.get('code_versions', []))})")


def _median(values: list[float]) -> float:
    return float(sorted(values)[len(values) // 2])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs-only", action="store_true",
                        help="the 200-run study only, not the separate cluster")
    parser.add_argument("--rounds", type=int, default=3,
                        help="alternating rounds of 1 and 2 workers and pools (medians)")
    parser.add_argument("--study", type=Path, default=ROOT / "studies" / "boundary.toml")
    parser.add_argument("--against", type=Path, default=ROOT / "docs" / "studies" / "boundary",
                        help="the results directory the embedded sweep of --study wrote")
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--out", type=Path)
    parser.add_argument("--apart-only", action="store_true",
                        help="only the study on a separately started cluster, compared")
    parser.add_argument("--summarise", type=Path, metavar="JSON",
                        help="recompute the medians of a saved run and print them; no runs")
    args = parser.parse_args()
    if args.apart_only:
        got = {"apart": apart(args.study, args.against, 2)}
        print(json.dumps(got["apart"], indent=2))
        if args.out:
            args.out.write_text(json.dumps(got, indent=2) + "\n", encoding="utf-8")
        return 0
    if args.summarise:
        saved = json.loads(args.summarise.read_text(encoding="utf-8"))
        summarise(saved)
        if args.out:
            args.out.write_text(json.dumps(saved, indent=2) + "\n", encoding="utf-8")
        report(saved)
        return 0

    import tomllib

    from sim_harness.study.spec import parse

    study = parse(tomllib.loads(STUDY_200), "bench200")
    out: dict[str, Any] = {"cpus": os.cpu_count(), "rounds": []}
    print("serial ...", file=sys.stderr)
    out["serial"] = serial(study)
    runs = out["serial"]["runs"]
    # a shared machine's speed drifts by 10 % within minutes: the four settings alternate,
    # and each figure is a median over rounds of figures taken within one round
    for r in range(args.rounds):
        got: dict[str, Any] = {}
        for n in (1, 2):
            print(f"round {r + 1}: embedded, {n} worker(s) ...", file=sys.stderr)
            got[f"embedded_{n}"] = embedded(study, n)
            print(f"round {r + 1}: plain process pool of {n} ...", file=sys.stderr)
            got[f"pool_{n}"] = pool(study, n)
            print(f"round {r + 1}: warm cluster and warm pool of {n} ...", file=sys.stderr)
            got[f"warm_{n}"] = warm(study, n)
        for n in (1, 2):
            e, p = got[f"embedded_{n}"], got[f"pool_{n}"]
            # the sweep's wall time beyond a plain pool's on as many processes, both from
            # cold, per run and as a share of a run: what Dask and the engine add (scheduler,
            # nannies, batching, the Parquet file)
            over = (e["wall_s"] - p["wall_s"]) * n / runs
            got[f"overhead_{n}"] = {"s": over, "share": over / p["run_mean_s"]}
        got["speedup"] = got["embedded_1"]["wall_s"] / got["embedded_2"]["wall_s"]
        got["speedup_after_startup"] = (
            (got["embedded_1"]["wall_s"] - got["embedded_1"]["cluster_startup_s"])
            / (got["embedded_2"]["wall_s"] - got["embedded_2"]["cluster_startup_s"]))
        got["pool_speedup"] = got["pool_1"]["wall_s"] / got["pool_2"]["wall_s"]
        out["rounds"].append(got)
    summarise(out)
    if not args.runs_only:
        print(f"separate scheduler and 2 workers: {args.study} ...", file=sys.stderr)
        out["apart"] = apart(args.study, args.against, 2)
    text = json.dumps(out, indent=2)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + "\n", encoding="utf-8")
    if args.json:
        print(text)
        return 0
    report(out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
