"""Live runs: the platoon world in real time, the daemons as real `onboard run` processes over
real zenoh sessions on loopback (CAN over zenoh: this kernel has no SocketCAN), and
`platoon-attack` processes started, stopped and killed while the platoon drives.

These assert behaviour that survives this VM's host stalls (40-120 ms, about once a
second): which beacons were delivered, which mode a vehicle drove in, whether it collided;
timing bounds carry the stall allowance they name."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest

from onboard.core.messages import Mode
from sim_harness.live.daemons import DaemonSpec
from sim_harness.live.demo import Router
from sim_harness.live.harness import LiveConfig, StepView
from sim_harness.live.rig import LiveRig
from sim_harness.model.result import RunResult
from sim_harness.plan.scenarios import scenario

STALL_ALLOWANCE_S = 0.2  # the longest host stalls seen here are 0.12-0.29 s


def short_world(distance_m: float) -> LiveConfig:
    return LiveConfig(replace(scenario("S1").world, distance_m=distance_m), seed=3)


def windows(result: RunResult, start_wall: float, events: list) -> list[float]:
    return [t - start_wall for t, _ in events]


def test_injector_attaches_and_detaches_three_times(tmp_path: Path) -> None:
    """SIGTERM, SIGKILL and its own --duration-s: each time the receiver gets the falsified
    beacon instead of the genuine one while attached, and the genuine stream after."""
    cfg = short_world(350.0)
    # each injector needs ~1 s to start (more on a loaded host): windows of 3.5 s
    plan = [(3.0, 6.5, "term"), (9.0, 12.5, "kill"), (15.0, None, "duration")]
    procs: list[subprocess.Popen[str] | None] = [None, None, None]
    start_wall: list[float] = []

    with LiveRig(cfg, tmp_path, [DaemonSpec(3, defender="game")]) as rig:
        def on_step(view: StepView) -> None:
            import time

            if not start_wall:
                start_wall.append(time.time() - view.t_s)
            for i, (begin, end, how) in enumerate(plan):
                if procs[i] is None and view.t_s >= begin:
                    extra = ["--duration-s", "2.5"] if how == "duration" else []
                    procs[i] = rig.start_injector(["--link", "2:3", *extra, "offset",
                                                   "--speed-mps", "1.5"])
                elif procs[i] is not None and end is not None and view.t_s >= end \
                        and procs[i].poll() is None:
                    (procs[i].terminate if how == "term" else procs[i].kill)()

        result = rig.run(on_step)
        events = rig.world.medium.events if rig.world else None
        for p in procs:
            assert p is not None
            p.wait(timeout=10)
    assert events is not None
    assert len(events.attached) == 3 and len(events.detached) == 3, events
    attached = windows(result, start_wall[0], events.attached)
    detached = windows(result, start_wall[0], events.detached)
    deliveries = result.live.links[(2, 3)].deliveries
    margin = 0.05  # one delivery in flight at each switch
    for i, (a, d) in enumerate(zip(attached, detached, strict=True)):
        assert d > a + 1.0, (a, d)
        during = [g for t, g in deliveries if a + margin < t < d - margin]
        assert len(during) > 50 and not any(during), f"attachment {i}: genuine beacons got through"
        until = attached[i + 1] if i + 1 < len(attached) else result.end_time_s
        after = [g for t, g in deliveries if d + margin < t < until - margin]
        assert len(after) > 50 and all(after), f"after detachment {i}: stream not restored"
    # the vehicle's own CACC read what the daemon read: the falsified speed
    offset = result.trace.offset_mps
    assert (abs(offset - 1.5) < 0.05).sum() > 300
    assert not result.collided
    # the genuine links never carried anything else
    for link, stats in result.live.links.items():
        if link != (2, 3):
            assert stats.falsified == 0 and stats.genuine > 1000, (link, stats)


def test_sigkill_of_the_daemon_reverts_the_vehicle_to_acc(tmp_path: Path) -> None:
    cfg = short_world(200.0)
    kill_at: list[float] = []
    with LiveRig(cfg, tmp_path, [DaemonSpec(3, defender="game")]) as rig:
        def on_step(view: StepView) -> None:
            if not kill_at and view.t_s >= 4.0:
                rig.kill_daemon(3)
                kill_at.append(view.t_s)

        result = rig.run(on_step)
    assert kill_at, "the run ended before the kill"
    gaps = result.live.heartbeat_gaps[3]
    assert len(gaps) == 1 and gaps[0][1] is None, gaps  # lost once, never back
    lost = gaps[0][0]
    assert lost is not None
    assert lost - kill_at[0] <= cfg.heartbeat_timeout_s + STALL_ALLOWANCE_S, (kill_at, lost)
    i3 = 1  # vehicle 3 among the followers
    before = result.trace.modes[result.trace.t_s < kill_at[0], i3]
    after = result.trace.modes[result.trace.t_s > lost + 0.02, i3]
    assert (before == int(Mode.CACC)).mean() > 0.95
    assert len(after) > 100 and (after == int(Mode.ACC)).all()
    assert not result.collided and result.end_time_s > kill_at[0] + 5.0


def _demo(tmp_path: Path, *extra: str) -> dict[str, Any]:
    out = subprocess.run(
        [sys.executable, "-m", "sim_harness.cli.main", "demo", "--json", "--distance-m", "400",
         "--onset-m", "150", "--attach-m", "40", "--plot", str(tmp_path), "--workdir",
         str(tmp_path / "work"), *extra], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    table: dict[str, Any] = json.loads(out.stdout)
    return table


def _faulted_before_onset(row: dict[str, Any]) -> bool:
    """Out of CACC before the attack for a fault of its inputs (neither the guard nor
    beacon loss): what a stall of this host does to a daemon with the rig's time-outs."""
    return row["fallback_fraction_pre_onset"] > 0.0 and row["fallback_fraction_guard_pre_onset"] \
        == 0.0 and row["fallback_fraction_loss_pre_onset"] == 0.0


def test_demo_json_none_collides_game_matches_virtual_time(tmp_path: Path) -> None:
    """`platoon-sim demo --json` on a shortened S1 (400 m, onset at 150 m driven)."""
    table = _demo(tmp_path)
    assert set(table) == {"none", "game"}
    for row in table.values():
        assert {"min_gap_m", "collided", "first_fallback_after_onset_s", "cycle_p99_us",
                "fallback_fraction_guard_post_onset"} <= set(row)
        assert row["cycle_p99_us"] > 0
        assert row["virtual"]["fallback_fraction_pre_onset"] == 0.0
    assert table["none"]["collided"] and table["none"]["virtual"]["collided"]
    game = table["game"]
    assert not game["collided"] and game["first_fallback_after_onset_s"] is not None
    assert game["fallback_fraction_guard_pre_onset"] == 0.0, game  # no false fallback
    # Live equals virtual time while the daemon's inputs stay valid. A stall of this shared
    # host that trips its input fail-safes before the attack (FAULT, then ACC until they
    # recover) changes the state the attack meets: that run is checked above for what it
    # did, and the comparison made on a second one.
    if _faulted_before_onset(game):
        again = _demo(tmp_path / "again", "--defenders", "game")["game"]
        assert not again["collided"] and again["first_fallback_after_onset_s"] is not None, again
        assert not _faulted_before_onset(again), ("the host stalled the daemon's inputs "
                                                  "before the attack twice", game, again)
        game = again
    assert game["fallback_fraction_pre_onset"] == 0.0, game
    # the onset is the attacker's first falsified beacon, not its attach: the insider's
    # relays before it (the sender's beacons, signed again: ECDSA signs differently each
    # time) are the sender's own (they were counted falsified: the first ACC came ~8 s late)
    first, first_virtual = (game["first_fallback_after_onset_s"],
                            game["virtual"]["first_fallback_after_onset_s"])
    assert abs(first - first_virtual) < 0.5, game
    virtual = game["virtual"]["min_gap_m"]
    assert abs(game["min_gap_m"] - virtual) <= 0.2 * virtual, game
    assert (tmp_path / "demo.png").stat().st_size > 10_000


@pytest.mark.slow
def test_three_daemons_through_a_router(tmp_path: Path) -> None:
    """--all over a zenoh router opened by the Python bindings: every session a client."""
    router = Router()
    try:
        cfg = replace(short_world(250.0), defended=(2, 3, 4))
        started: list[subprocess.Popen[str]] = []
        specs = [DaemonSpec(v, defender="game") for v in (2, 3, 4)]
        with LiveRig(cfg, tmp_path, specs, router=router.endpoint) as rig:
            def on_step(view: StepView) -> None:
                if not started and view.t_s >= 3.0:
                    started.append(rig.start_injector(["--link", "2:3", "offset",
                                                       "--speed-mps", "2.0"]))

            result = rig.run(on_step)
            stats = rig.stop_daemons()
    finally:
        router.close()
    assert result.live.links[(2, 3)].falsified > 100
    for vid in (2, 3, 4):
        assert result.live.mode_frames[vid] > 1000, result.live.mode_frames
        assert stats[vid] is not None and stats[vid]["cycles"] > 1000
    onset = result.onset_time_s
    assert onset is not None
    i = {2: 0, 3: 1, 4: 2}
    pre = result.trace.t_s < onset
    for vid in (2, 4):  # honest links: they stay in CACC throughout (or nearly: stalls)
        assert (result.trace.modes[:, i[vid]] == int(Mode.CACC)).mean() > 0.95, vid
    assert (result.trace.modes[pre, i[3]] == int(Mode.CACC)).mean() > 0.95
    first = result.first_fallback_after_onset_s
    assert first is not None and first < 3.0
    assert not result.collided


def test_outsider_without_keys_is_refused_insider_needs_the_detector(tmp_path: Path) -> None:
    """Signed beacons (the rig's default, ecdsa): an injector without vehicle 2's key
    replaces its beacons to vehicle 3 with forgeries the daemon refuses and counts (vehicle
    3 loses its predecessor and drives ACC for beacon loss); an insider that holds vehicle
    2's key and certificate is accepted, and only the detector and the game stand between it
    and the gap."""
    from onboard.core.messages import Reason

    cfg = short_world(300.0)
    procs: dict[str, subprocess.Popen[str]] = {}
    windows: dict[str, list[float]] = {}
    with LiveRig(cfg, tmp_path, [DaemonSpec(3, defender="game")]) as rig:
        assert rig.pki_dir is not None and rig.auth == "ecdsa"

        def on_step(view: StepView) -> None:
            t = view.t_s
            windows.setdefault("wall0", [time.time() - t])  # the run's t = 0 on the wall
            if "outsider" not in procs and t >= 3.0:
                procs["outsider"] = rig.start_injector(["--link", "2:3", "offset",
                                                        "--speed-mps", "1.5"], insider=False)
                windows["outsider"] = [t]
            elif "outsider" in procs and t >= 7.0 and len(windows["outsider"]) == 1:
                procs["outsider"].terminate()
                windows["outsider"].append(t)
            elif "insider" not in procs and t >= 10.0:
                procs["insider"] = rig.start_injector(["--link", "2:3", "--certs",
                                                       str(rig.pki_dir), "offset",
                                                       "--speed-mps", "1.5"])
                windows["insider"] = [t]

        result = rig.run(on_step)
        stats = rig.stop_daemons()[3]
        reports = list(rig.reports)
    assert stats is not None
    assert stats["rejects_by_reason"].get("BEACON_UNAUTHENTICATED", 0) > 100, stats
    link = result.live.links[(2, 3)]
    assert link.unauthentic > 100 and link.falsified > 100
    t, reason = result.trace.t_s, result.trace.reason
    start, end = windows["outsider"]
    out = reason[(t > start + 2.0) & (t < end)]  # the injector needs ~1 s to start
    assert (out & int(Reason.BEACON_LOSS)).any() and not (out & int(Reason.POLICY)).any()
    ins = reason[t > windows["insider"][0] + 3.0]
    assert len(ins) > 100 and (ins & int(Reason.POLICY)).any()
    assert not (ins & int(Reason.BEACON_LOSS)).all()  # its beacons were taken
    # vehicle 3 reported vehicle 2's misbehaviour, signed as itself, with vehicle 2's own
    # signed beacons as the evidence; never while only an outsider was at work
    assert reports and all(r["verified"] and r["reporter"] == 3 and r["suspect"] == 2
                           for r in reports), reports
    assert all(r["beacons"] >= 1 for r in reports) and stats["misbehaviour_reports"] >= 1
    assert min(r["generated_s"] for r in reports) > windows["wall0"][0] + windows["insider"][0]
    assert not result.collided
