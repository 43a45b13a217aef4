"""What the live driver adds to the shared loop, checked alone: ``LiveWorld`` runs the same
``drive`` as ``world.run``, so handed the in-process link, cores and clock it must give the
same trajectory and metrics, bit for bit; what this checks is its own bookkeeping (its
per-step record, its result and metrics, a collision's end). Whether the live radio and
the daemons give the virtual world's beacons and modes is tests/live/test_channel_live.py's
and the demo test's question."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from sim_harness.live.harness import LiveConfig, LiveWorld
from sim_harness.model.platoon import VirtualClock
from sim_harness.plan.scenarios import defence_for, scenario, scenario_for_baseline
from sim_harness.virtual.world import CoreModes, InProcessLink, run

# a run that ends at the route's end with every follower defended, and one that collides
CASES = [("S1", "game_am30", 0, (2, 3, 4)), ("S1", "none", 1, (3,))]


@pytest.mark.parametrize(("name", "baseline", "seed", "defended"), CASES)
def test_live_driver_in_virtual_time_is_the_virtual_world(name: str, baseline: str, seed: int,
                                                          defended: tuple[int, ...]) -> None:
    sc = scenario_for_baseline(scenario(name), baseline)
    defence = defence_for(baseline, seed=seed, defended=defended)
    virtual = run(sc.world, sc.attack, defence, seed, record=True)
    n, target = sc.world.n_vehicles, sc.attack.receiver_id
    live = LiveWorld(LiveConfig(sc.world, seed=seed, defended=defended, target=target),
                     link=InProcessLink(sc.attack, seed, n),
                     modes=CoreModes(defence, seed, n, target), clock=VirtualClock())
    result = live.run()
    assert result.live is not None and virtual.live is None
    trace, mine = virtual.trace, result.trace
    assert trace is not None and mine is not None
    for f in dataclasses.fields(trace):  # one recorder: every column the same, bit for bit
        a, b = getattr(mine, f.name), getattr(trace, f.name)
        same = np.array_equal(a, b, equal_nan=a.dtype.kind == "f") \
            if isinstance(a, np.ndarray) else a == b
        assert same, f.name
    for f in dataclasses.fields(virtual):  # one result type: every metric the same
        if f.name not in ("trace", "live"):
            assert getattr(result, f.name) == getattr(virtual, f.name), f.name
    if name == "S1":
        assert virtual.collided == (baseline == "none")
