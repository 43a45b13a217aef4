"""``platoon-sim live`` as a user runs it: one process runs the platoon and its daemons and
prints where it is; ``platoon-attack`` is dropped in by hand from another, taken out again;
Ctrl-C ends the run within 2 s, every daemon stopped, and the summary is still written."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import IO

LIVE = [sys.executable, "-m", "sim_harness.cli.main", "live"]
ATTACK = [sys.executable, "-m", "sim_harness.live.injector"]


def _read_until(stream: IO[str], prefix: str, timeout_s: float = 60.0) -> str:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        line = stream.readline()
        if not line:
            break
        if line.startswith(prefix):
            return line
    raise AssertionError(f"no line starting {prefix!r}")


def test_attach_by_hand_detach_and_ctrl_c(tmp_path: Path) -> None:
    workdir = tmp_path / "work"
    proc = subprocess.Popen([*LIVE, "S1", "--json", "--plot", str(tmp_path),
                             "--workdir", str(workdir)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stderr is not None
        line = _read_until(proc.stderr, "attack: platoon-attack --connect ")
        endpoint = line.split("--connect ", 1)[1].split()[0]
        certs = line.split("--certs ", 1)[1].split()[0]  # the line makes it an insider
        _read_until(proc.stderr, "t=")  # the platoon is driving
        attack = subprocess.run([*ATTACK, "--connect", endpoint, "--certs", certs,
                                 "--link", "2:3",
                                 "--duration-s", "4", "--quiet", "offset", "--speed-mps",
                                 "2"], capture_output=True, text=True, timeout=60)
        assert attack.returncode == 0, attack.stdout + attack.stderr
        assert "attached to 2->3" in attack.stdout and "detached from 2->3" in attack.stdout
        time.sleep(3.0)  # genuine again for a while
        t0 = time.monotonic()
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=30)
        stopped_s = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    # the run, the daemons, the summary and the plot: 2.05 s measured once on a guest where
    # importing matplotlib.pyplot alone takes 1.4 s
    assert stopped_s < 3.0, stopped_s
    report = json.loads(out)
    assert report["outcome"] == "interrupted" and not report["collided"]
    (attachment,) = report["injectors"]["2->3"]
    assert attachment["detached_s"] is not None
    assert attachment["falsified_while_attached"] > 100
    assert attachment["falsified_after"] == 0
    assert report["falsified_beacons"] == attachment["falsified_while_attached"]
    assert 0.0 < report["first_fallback_after_falsified_s"] < 1.0  # the detector, the game
    assert report["links"]["2->3"]["falsified"] > 100
    daemon = report["daemons"]["3"]
    assert daemon is not None and daemon["cycles"] > 500 and "detect" in daemon["stages"]
    assert (tmp_path / "live.png").stat().st_size > 10_000
    left = subprocess.run(["pgrep", "-f", str(workdir)], capture_output=True, text=True)
    assert left.stdout.strip() == "", left.stdout  # every daemon stopped


def test_bad_flags_are_one_line() -> None:
    for argv, message in ((["--listen", "tcp/192.0.2.1:7447"], "cannot open a zenoh"),
                          (["--defend", "5"], "followers are vehicles 2, 3 and 4"),
                          (["S9"], "unknown scenario 'S9'")):
        done = subprocess.run([*LIVE, *argv, "--plot", ""], capture_output=True, text=True,
                              timeout=60)
        assert done.returncode == 2, (argv, done.stderr)
        lines = done.stderr.strip().splitlines()
        assert len(lines) == 1 and message in lines[0], (argv, done.stderr)


def test_the_road_live_agrees_with_its_virtual_run(tmp_path: Path) -> None:
    """``platoon-sim live road`` (trucks, production sensors, the road's guard, Plexe's
    radio with bursts) with a real daemon on vehicle 3, on the wall clock, against the
    virtual run of the same plan and seed: the same outcome. The radio's fates are the
    same draws in both, so both meet the same two loss bursts; the daemon's time-outs are
    the road's (10 beacon intervals), as the virtual core's."""
    from sim_harness.experiments.pool import job
    from sim_harness.virtual.world import run

    seed, distance_m = 9, 800.0
    live = subprocess.run([*LIVE, "road", "--channel", "bursty", "--distance-m",
                           str(distance_m), "--seed", str(seed), "--json", "--plot", "",
                           "--workdir", str(tmp_path / "work")],
                          capture_output=True, text=True, timeout=240)
    assert live.returncode == 0, live.stderr[-2000:]
    report = json.loads(live.stdout)
    planned = job("road", "game", seed, {"attack.kind": "none", "defended": [3],
                                         "world.distance_m": distance_m,
                                         "channel.profile": "bursty"}).plan
    virtual = run(planned.scenario.world, planned.scenario.attack, planned.defence, seed)
    assert report["outcome"] == "ended" and not report["collided"] and not virtual.collided
    assert virtual.mode_switches_by_vehicle == {"2": 0, "3": 4, "4": 0}  # two bursts
    for vid, switches in virtual.mode_switches_by_vehicle.items():
        assert abs(report["mode_switches_by_vehicle"][vid] - switches) <= 1, vid
    assert abs(report["min_gap_m"] - virtual.min_gap_m) < 0.25
    for key, fraction in virtual.fallback_fractions.items():
        assert abs(report[key] - fraction) < 0.004, key  # 32 s: 0.4 % is 13 cycles
    assert report["daemons"]["3"]["cycles"] >= 0.9 * virtual.end_time_s / 0.01  # all along
