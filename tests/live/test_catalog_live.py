"""The threat catalog live: `platoon-attack` processes running attacks of the catalog by
name against a real `onboard run` daemon that guards with the core's plausibility checks.

A falsified acceleration, a feigned brake and a flood each make the daemon leave CACC (the
checks report; the rule baseline holds ACC); the ghosts of a grid Sybil are refused by the
core as unknown senders and counted, and the platoon drives on in CACC."""

from __future__ import annotations

import subprocess
from dataclasses import replace
from pathlib import Path

import numpy as np

from onboard.core.messages import Reason
from sim_harness.live.daemons import DaemonSpec
from sim_harness.live.harness import LiveConfig, StepView
from sim_harness.live.rig import LiveRig
from sim_harness.plan.scenarios import scenario

# (attack, its parameters, start s, stop s); each injector needs ~1 s to attach
PLAN = [("AccelOffset", [], 3.0, 6.5), ("FeignedBraking", ["--param", "duration_s=1.5"],
                                        9.0, 12.5),
        ("GridSybil", [], 15.0, 18.5), ("DoS", [], 21.0, 24.5)]


def test_catalog_attacks_against_a_daemon_that_runs_the_checks(tmp_path: Path) -> None:
    cfg = LiveConfig(replace(scenario("S1").world, distance_m=480.0), seed=5)
    procs: dict[str, subprocess.Popen[str]] = {}
    seen: dict[str, list[float]] = {}
    spec = DaemonSpec(3, defender="rule", model=Path("legacy"))
    with LiveRig(cfg, tmp_path, [spec]) as rig:
        def on_step(view: StepView) -> None:
            for name, params, begin, end in PLAN:
                if name not in procs and view.t_s >= begin:
                    procs[name] = rig.start_injector(["--link", "2:3", name, *params])
                    seen[name] = [view.t_s]
                elif name in procs and view.t_s >= end and len(seen[name]) == 1:
                    procs[name].terminate()
                    seen[name].append(view.t_s)

        result = rig.run(on_step)
        stats = rig.stop_daemons()[3]
        for p in procs.values():
            p.wait(timeout=10)
    assert stats is not None and set(seen) == {name for name, *_ in PLAN}
    assert all(len(w) == 2 for w in seen.values()), seen
    t, reason = result.trace.t_s, result.trace.reason
    policy = (reason & int(Reason.POLICY)) != 0

    def window(name: str) -> np.ndarray:
        start, end = seen[name]
        return policy[(t > start + 1.5) & (t < end)]

    for name in ("AccelOffset", "FeignedBraking", "DoS"):
        assert window(name).any(), f"{name}: the checks never made the daemon leave CACC"
    assert not window("GridSybil").any()
    # the Sybil's pseudonyms hold no certificate: refused at the edge as unauthenticated
    # (without signatures they would be refused there for claiming another sender than
    # vehicle 2's key; in the virtual world, with no keys, the core refuses them as unknown
    # senders)
    assert stats["rejects_by_reason"].get("BEACON_UNAUTHENTICATED", 0) > 100, stats
    assert not policy[t < PLAN[0][2]].any()  # nothing before the first attack
    assert result.live.links[(2, 3)].falsified > 100
    assert not result.collided
