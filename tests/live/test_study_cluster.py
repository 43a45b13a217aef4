"""A study on a Dask cluster started apart (``dask scheduler``, ``dask worker``): the same
rows as on the embedded one, and a worker killed mid-study loses no run."""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

pytest.importorskip("dask.distributed")
pytest.importorskip("pyarrow")

from sim_harness.study.engine import RESULTS, read_rows, sweep
from sim_harness.study.spec import load

STUDY = """
[study]
name = "apart"
scenario = "S1"
defenders = ["rule", "game"]
seeds = {seeds}
seed = 11
[fixed]
"payoffs.k_c" = "auto"
"world.distance_m" = 600
"attack.onset_m" = 300
[grid]
"attack.vmax_kmh" = [5, 12]
"payoffs.alpha_m" = [10, 30]
"""

METRICS = ("min_gap_m", "min_gap_target_m", "collided", "collision_time_s",
           "fallback_fraction_pre_onset", "fallback_fraction_post_onset",
           "first_fallback_after_onset_s", "first_report_after_onset_s", "mode_switches")


def _dask_cli() -> list[str]:
    exe = shutil.which("dask")
    if exe is None:
        pytest.skip("the dask command is not installed")
    return [exe]


@pytest.fixture(scope="module")
def cluster(tmp_path_factory: pytest.TempPathFactory
            ) -> Iterator[tuple[str, subprocess.Popen[bytes], Path]]:
    """A scheduler and a worker of two processes, each its own command as a user starts them."""
    dask = _dask_cli()
    info = tmp_path_factory.mktemp("dask") / "scheduler.json"
    procs = [subprocess.Popen([*dask, "scheduler", "--host", "127.0.0.1", "--port", "0",
                               "--no-dashboard", "--scheduler-file", str(info)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                              start_new_session=True)]
    try:
        deadline = time.monotonic() + 30
        while not info.exists():
            assert time.monotonic() < deadline, "the scheduler never wrote its address"
            time.sleep(0.1)
        time.sleep(0.2)
        address = json.loads(info.read_text())["address"]
        procs.append(subprocess.Popen(
            [*dask, "worker", address, "--nworkers", "2", "--nthreads", "1",
             "--no-dashboard"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
            start_new_session=True))
        from dask.distributed import Client

        with Client(address, timeout="10s") as client:
            client.wait_for_workers(2, timeout=60)
        yield address, procs[1], info
    finally:
        for proc in reversed(procs):
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGTERM)
        for proc in procs:
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()


def test_a_worker_on_other_code_is_refused() -> None:
    from sim_harness.plan.params import PlanError
    from sim_harness.study.engine import _same_code
    from sim_harness.study.version import code_version

    class Workers:  # what Client.run answers: each worker's return value by its address
        def __init__(self, versions: dict[str, str]) -> None:
            self.versions = versions

        def run(self, func: object) -> dict[str, str]:
            assert func is code_version
            return self.versions

    _same_code(Workers({"tcp://a:1": code_version(), "tcp://b:1": code_version()}))
    with pytest.raises(PlanError, match=r"1 of 2 Dask workers run other code.*tcp://b:1"):
        _same_code(Workers({"tcp://a:1": code_version(), "tcp://b:1": "0.1.0+old"}))


def _metrics(rows: list[dict[str, object]]) -> dict[object, tuple[object, ...]]:
    return {r["key"]: tuple(r[m] for m in METRICS) for r in rows}


def test_a_separate_scheduler_gives_the_embedded_rows(
        tmp_path: Path, cluster: tuple[str, subprocess.Popen[bytes], Path]) -> None:
    path = tmp_path / "apart.toml"
    path.write_text(STUDY.format(seeds=2), encoding="utf-8")
    # by the file dask scheduler --scheduler-file wrote (as on Slurm); the next test by address
    info = str(cluster[2])
    cmd = [sys.executable, "-m", "sim_harness.cli.main", "sweep", str(path), "--out",
           str(tmp_path / "remote"), "--scheduler", info, "--no-plots", "--json"]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    said = json.loads(done.stdout)
    assert said["scheduler"] == info and said["workers"] == 2
    assert (said["runs_total"], said["runs_new"]) == (16, 16)

    embedded = sweep(load(path), tmp_path / "local", workers=2)
    assert embedded.runs_new == 16
    remote = read_rows(tmp_path / "remote" / RESULTS)
    local = read_rows(tmp_path / "local" / RESULTS)
    assert _metrics(remote) == _metrics(local)  # bit for bit, keys and metrics alike
    assert {r["host"].split(":")[1] for r in remote} != {r["host"].split(":")[1] for r in local}


def test_a_killed_worker_loses_no_run(tmp_path: Path,
                                      cluster: tuple[str, subprocess.Popen[bytes], Path]
                                      ) -> None:
    address, worker, _ = cluster
    path = tmp_path / "apart.toml"
    path.write_text(STUDY.format(seeds=6), encoding="utf-8")  # 48 runs
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "sim_harness.cli.main", "sweep", str(path), "--out", str(out),
           "--scheduler", address, "--no-plots"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stderr is not None
    # the nanny's children are the worker processes: kill one once a tenth of the study is
    # done, its batch under way
    children = _children(worker.pid)
    assert len(children) == 2, children
    done = 0
    while done < 4:  # progress lines like "[##....] 4/48 runs (0 cached) ..."
        line = proc.stderr.readline()
        assert line, proc.communicate()
        got = re.search(r"(\d+)/48 runs", line)
        done = int(got.group(1)) if got else done
    assert proc.poll() is None and done < 48
    os.kill(children[0], signal.SIGKILL)
    stdout, stderr = proc.communicate(timeout=180)
    assert proc.returncode == 0, stderr  # 1 had a run failed
    assert stdout.startswith("apart: 48 runs, 48 new, 0 already done"), stdout
    rows = read_rows(out / RESULTS)
    assert len(rows) == 48 and len({r["key"] for r in rows}) == 48


def _children(pid: int) -> list[int]:
    """The worker processes of a ``dask worker`` (its multiprocessing children that run a
    worker, not its resource tracker)."""
    found = subprocess.run(["pgrep", "-P", str(pid)], capture_output=True, text=True)
    pids = []
    for child in found.stdout.split():
        cmdline = Path(f"/proc/{child}/cmdline").read_bytes().replace(b"\0", b" ")
        if b"resource_tracker" not in cmdline:
            pids.append(int(child))
    return sorted(pids)
