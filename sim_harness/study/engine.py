"""Running a study on Dask, into one Parquet file that a later invocation resumes.

Every run is an independent task; runs are batched so that a task is about a second of work
or more (the first run, timed in this process, says how many that is), and Dask reschedules
the tasks of a worker that dies. Each finished batch is in ``runs.parquet`` within two
seconds (the file is rewritten whole, atomically: a reader or a crash never sees half of
it), so an interrupted study keeps every run it finished and the next invocation runs only
the rest.
"""

from __future__ import annotations

import math
import os
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from sim_harness.plan.params import PlanError
from sim_harness.study.run import model_sha256, plain, run_batch, run_key
from sim_harness.study.spec import Study
from sim_harness.study.version import code_version

RESULTS = "runs.parquet"
IDENTITY = ("key", "code_version", "study", "scenario", "defender", "seed", "cell")


class Interrupted(Exception):
    """Ctrl-C during a sweep: the finished runs are in the file."""

    def __init__(self, outcome: SweepOutcome) -> None:
        super().__init__("interrupted")
        self.outcome = outcome


@dataclass(slots=True)
class SweepOutcome:
    runs_total: int
    runs_cached: int
    runs_new: int = 0
    runs_failed: int = 0
    wall_s: float = 0.0
    workers: int = 0
    batch_runs: int = 0
    scheduler: str = "none"
    failures: list[str] = field(default_factory=list)

    def as_json(self) -> dict[str, Any]:
        return {"runs_total": self.runs_total, "runs_new": self.runs_new,
                "runs_cached": self.runs_cached, "runs_failed": self.runs_failed,
                "wall_s": round(self.wall_s, 3), "workers": self.workers,
                "batch_runs": self.batch_runs, "scheduler": self.scheduler}


def tasks(study: Study, version: str | None = None) -> list[dict[str, Any]]:
    """Every run of the study with its key (at this code version, or ``version``) and the
    columns that say what it is."""
    version = version or code_version()
    cells = {c.index: c for c in study.cells}
    models: dict[tuple[int, str], str | None] = {}
    out = []
    for spec in study.runs():
        cell = cells[spec.cell]
        if (spec.cell, spec.defender) not in models:
            models[spec.cell, spec.defender] = model_sha256(study.scenario, spec.defender,
                                                            cell.params)
        key = run_key(study.scenario, spec.defender, cell.params, spec.seed, version,
                      models[spec.cell, spec.defender])
        out.append({"key": key, "scenario": study.scenario.upper(), "defender": spec.defender,
                    "params": cell.params, "seed": spec.seed, "cell": spec.cell})
    return out


def identity(study: Study, task: dict[str, Any]) -> dict[str, Any]:
    cell = study.cells[task["cell"]]
    row: dict[str, Any] = {"key": task["key"], "code_version": code_version(),
                           "study": study.name, "scenario": task["scenario"],
                           "defender": task["defender"], "seed": task["seed"],
                           "cell": task["cell"]}
    for axis in study.axes:  # a linked axis by its case's name; parameters by their value
        if not axis.is_parameter:
            row[axis.name] = cell.labels[axis.name]
    row.update({k: plain(v) for k, v in sorted(cell.params.items())})
    return row


class Store:
    """``DIR/runs.parquet``: one row per finished run, rows of other studies kept."""

    def __init__(self, directory: Path) -> None:
        self.path = directory / RESULTS
        self.rows: dict[str, dict[str, Any]] = {}
        self._dirty = False
        self._flushed = time.monotonic()
        if self.path.exists():
            for row in read_rows(self.path):
                self.rows[row["key"]] = row

    def add(self, rows: list[dict[str, Any]]) -> None:
        for row in rows:
            self.rows[row["key"]] = row
        self._dirty = bool(rows) or self._dirty

    def flush(self, every_s: float = 0.0) -> None:
        if not self._dirty or time.monotonic() - self._flushed < every_s:
            return
        write_rows(self.path, list(self.rows.values()))
        self._dirty = False
        self._flushed = time.monotonic()


def require() -> None:
    """Refuses a sweep where the study extra is not installed, before anything runs."""
    import importlib.util

    missing = [m for m in ("dask.distributed", "pyarrow")
               if importlib.util.find_spec(m.split(".")[0]) is None
               or importlib.util.find_spec(m) is None]
    if missing:
        raise PlanError(f"a sweep needs {' and '.join(missing)}: "
                         "pip install 'platoon-guard[study]'")


def read_rows(path: Path) -> list[dict[str, Any]]:
    require()
    import pyarrow.parquet as pq

    try:
        table = pq.read_table(path)
    except (OSError, ValueError) as err:  # ArrowInvalid is a ValueError
        raise PlanError(f"{path}: not a study's results ({err}); move it away to start "
                         "afresh") from None
    if "key" not in table.column_names:
        raise PlanError(f"{path}: has no key column: not a study's results")
    return table.to_pylist()


def write_rows(path: Path, rows: list[dict[str, Any]]) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    rows = sorted(rows, key=lambda r: (str(r.get("study")), r.get("cell", 0),
                                       str(r.get("defender")), r.get("seed", 0), r["key"]))
    columns: dict[str, None] = {}
    for row in rows:
        columns.update(dict.fromkeys(row))
    table = pa.table({c: [row.get(c) for row in rows] for c in columns})
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    pq.write_table(table, tmp)
    os.replace(tmp, path)


def batches(todo: list[dict[str, Any]], run_s: float, workers: int,
            target_s: float = 1.5) -> list[list[dict[str, Any]]]:
    """Tasks of about ``target_s`` of work each, but never so few that a worker idles
    while another has several left (at least two per worker while runs last), and the
    last round of each worker's in quarters, so that the workers finish together."""
    size = max(1, math.ceil(target_s / max(run_s, 1e-3)))
    if not todo:
        return []
    size = min(size, max(1, math.ceil(len(todo) / (2 * workers))))
    tail = min(len(todo), workers * size) if size >= 4 else 0
    head = len(todo) - tail
    small = max(1, size // 4)
    return ([todo[i:min(i + size, head)] for i in range(0, head, size)]
            + [todo[i:i + small] for i in range(head, len(todo), small)])


@contextmanager
def dask_client(scheduler: str | None, workers: int | None) -> Iterator[Any]:
    """A client of ``scheduler``, or of a local cluster of one worker process per core."""
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError:
        raise PlanError("a sweep runs on Dask: pip install 'platoon-guard[study]'"
                         ) from None
    import dask

    # a batch whose worker dies is rerun elsewhere, up to three deaths (then KilledWorker);
    # and the local workers' own housekeeping kept out of the runs' way: the statistical
    # profiler (a stack sample every 10 ms) and the 20 ms event-loop tick cost a pure-Python
    # run 10-15 % here (bench/bench_sweep.py)
    with dask.config.set({"distributed.scheduler.allowed-failures": 3,
                          "distributed.worker.profile.enabled": False,
                          "distributed.admin.tick.interval": "1s",
                          "distributed.admin.system-monitor.interval": "5s",
                          "distributed.worker.memory.monitor-interval": "1s"}):
        if scheduler is None:
            n = workers or os.cpu_count() or 1
            # the workers' logs at CRITICAL: a run's failure comes back as its row's error,
            # and at shutdown a worker's last heartbeat can race the closing scheduler
            # (an ERROR with a traceback, harmless, that would end every short matrix)
            cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                   dashboard_address=":0", silence_logs=50)
            client = Client(cluster)
        else:
            cluster = None
            try:
                if Path(scheduler).is_file():  # dask scheduler --scheduler-file FILE
                    client = Client(scheduler_file=scheduler, timeout="10s")
                else:
                    client = Client(scheduler, timeout="10s")
            except (OSError, TimeoutError, ValueError) as err:
                raise PlanError(f"no Dask scheduler at {scheduler}: {err}") from None
        try:
            yield client
        finally:
            client.close()
            if cluster is not None:
                cluster.close()


def sweep(study: Study, out: Path, scheduler: str | None = None, workers: int | None = None,
          progress: Callable[[int, int, int, float], None] | None = None) -> SweepOutcome:
    """Every run of ``study`` not yet in ``out``'s results, on Dask; the outcome counts.

    ``progress(done, total, cached, elapsed_s)`` is called as runs finish. The local
    cluster starts its workers by spawning: a script that calls this must do so under
    ``if __name__ == "__main__":``."""
    require()
    start = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    store = Store(out)
    every = tasks(study)
    todo = [t for t in every if t["key"] not in store.rows]
    outcome = SweepOutcome(len(every), len(every) - len(todo))
    report = progress or (lambda *_: None)
    report(outcome.runs_cached, outcome.runs_total, outcome.runs_cached, 0.0)

    def finished(results: list[dict[str, Any]], batch: list[dict[str, Any]]) -> None:
        by_key = {t["key"]: t for t in batch}
        good = []
        for r in results:
            if "error" in r:
                outcome.runs_failed += 1
                outcome.failures.append(r["error"])
            else:
                good.append({**identity(study, by_key[r["key"]]), **r,
                             "finished_utc": datetime.now(UTC).isoformat(timespec="seconds")})
        outcome.runs_new += len(good)
        store.add(good)
        store.flush(every_s=2.0)
        report(outcome.runs_cached + outcome.runs_new + outcome.runs_failed,
               outcome.runs_total, outcome.runs_cached, time.perf_counter() - start)

    try:
        if todo:
            # the first run here, timed: how many make a task of a second or more
            first = todo.pop(0)
            t0 = time.perf_counter()
            finished(run_batch([first]), [first])
            run_s = time.perf_counter() - t0
            if todo:
                with dask_client(scheduler, workers) as client:
                    outcome.workers = len(client.scheduler_info(n_workers=-1)["workers"])
                    outcome.scheduler = scheduler or "local"
                    if outcome.workers == 0:
                        raise PlanError(f"the Dask scheduler {scheduler} has no workers")
                    _same_code(client)
                    parts = batches(todo, run_s, outcome.workers)
                    outcome.batch_runs = len(parts[0])
                    _gather(client, parts, finished, outcome)
    except KeyboardInterrupt:
        store.flush()
        outcome.wall_s = time.perf_counter() - start
        raise Interrupted(outcome) from None
    store.flush()
    outcome.wall_s = time.perf_counter() - start
    return outcome


def _same_code(client: Any) -> None:
    """Refuses workers that would run other code than the version the rows are keyed by."""
    here = code_version()
    theirs = client.run(code_version)
    other = {addr: v for addr, v in theirs.items() if v != here}
    if other:
        addr, version = sorted(other.items())[0]
        raise PlanError(f"{len(other)} of {len(theirs)} Dask workers run other code than this "
                         f"one ({addr}: {version}, here: {here}); install the same "
                         f"platoon-guard on every worker")


def _gather(client: Any, parts: list[list[dict[str, Any]]],
            finished: Callable[[list[dict[str, Any]], list[dict[str, Any]]], None],
            outcome: SweepOutcome) -> None:
    from dask.distributed import as_completed

    futures = client.map(run_batch, parts, pure=False)
    batch_of = {f.key: part for f, part in zip(futures, parts, strict=True)}
    try:
        for future in as_completed(futures):
            part = batch_of[future.key]
            try:
                results = future.result()
            except Exception as err:
                # a batch whose workers died three times (KilledWorker), or a bug: its runs
                # are not in the file, and the next invocation tries them again
                results = [{"key": t["key"], "error": f"{type(err).__name__}: {err}"}
                           for t in part]
            finished(results, part)
    finally:
        client.cancel(futures)


def progress_printer(stream: Any = None) -> Callable[[int, int, int, float], None]:
    """Runs done of all, the rate and the time left: one line redrawn on a terminal, a line
    every tenth (or 30 s) elsewhere."""
    stream = stream or sys.stderr
    tty = stream.isatty()
    state = {"last": -1.0, "tenth": -1}

    def show(done: int, total: int, cached: int, elapsed: float) -> None:
        new = done - cached
        rate = new / elapsed if elapsed > 0 and new > 0 else 0.0
        left = (total - done) / rate if rate > 0 else float("nan")
        width = 24
        filled = int(width * done / total) if total else width
        bar = "#" * filled + "." * (width - filled)
        eta = f"{left:.0f} s left" if math.isfinite(left) else "-- s left"
        line = (f"[{bar}] {done}/{total} runs ({cached} cached) {rate:.1f} runs/s, {eta}"
                if done < total else
                f"[{bar}] {done}/{total} runs ({cached} cached) in {elapsed:.1f} s")
        if tty:
            print(f"\r{line}", end="\n" if done >= total else "", file=stream, flush=True)
            return
        tenth = int(10 * done / total) if total else 10
        if tenth != state["tenth"] or elapsed - state["last"] >= 30 or done >= total:
            state["tenth"], state["last"] = tenth, elapsed
            print(line, file=stream, flush=True)

    return show
