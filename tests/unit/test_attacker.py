"""One attacker for both worlds: what it takes in is beacons and a clock, never the world's
truth, and the live injector's falsifier decides beacon for beacon what the virtual link's
attacker decides on the same air."""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import pytest

from onboard.core.messages import Beacon
from sim_harness.attack.attacker import Attacker, Onset
from sim_harness.attack.strategy import AttackKind
from sim_harness.live.falsify import Falsification, Falsifier, FalsifierConfig
from sim_harness.model.platoon import initial_positions
from sim_harness.plan.scenarios import defence_for, scenario
from sim_harness.virtual.world import run

RUN_SEED = 0  # the virtual link seeds its attacker with seed * 7919 + 1


def _recorded_run(monkeypatch: pytest.MonkeyPatch, name: str, threat: str = "BoilingFrog",
                  params: tuple = ()) -> tuple[list[tuple[str, tuple]], Any]:
    """A run of scenario ``name`` with every call into the attacker recorded, in order."""
    calls: list[tuple[str, tuple]] = []
    hear, emit = Attacker.hear, Attacker.emit

    def heard(self: Attacker, beacon: Beacon) -> None:
        calls.append(("hear", (beacon,)))
        hear(self, beacon)

    def emitted(self: Attacker, genuine: Beacon, number: int, now_s: float):
        out = emit(self, genuine, number, now_s)
        calls.append(("emit", (genuine, number, now_s, out)))
        return out

    monkeypatch.setattr(Attacker, "hear", heard)
    monkeypatch.setattr(Attacker, "emit", emitted)
    sc = scenario(name)
    attack = replace(sc.attack, threat=threat, params=params)
    result = run(sc.world, attack, defence_for("game_am30"), RUN_SEED, record=False)
    monkeypatch.undo()
    return calls, (sc, attack, result)


def test_the_attackers_inputs_are_beacons_and_a_clock(monkeypatch: pytest.MonkeyPatch) -> None:
    """S2's intelligent attacker, which plays the game on the spacing error it estimates:
    every value handed to it is a beacon, a beacon number or a time, and what it keeps
    holds nothing of the world (no platoon, no configuration of the world)."""
    calls, (_, _, result) = _recorded_run(monkeypatch, "S2")
    assert result.onset_time_s is not None and calls
    for kind, args in calls:
        inputs = args if kind == "hear" else args[:3]
        assert isinstance(inputs[0], Beacon), (kind, inputs)
        assert all(isinstance(a, int | float) for a in inputs[1:]), (kind, inputs)
    attacker = Attacker(scenario("S2").attack, Onset(), 0.0, 0.01)
    allowed = (int, float, str, bool, type(None), Beacon, tuple, dict, list)
    for name in attacker.__slots__ if hasattr(attacker, "__slots__") else vars(attacker):
        value = getattr(attacker, name)
        module = type(value).__module__
        assert not module.startswith(("sim_harness.model", "sim_harness.virtual")), name
        assert isinstance(value, allowed) or module.startswith(("sim_harness.attack",
                                                                 "collections")), name


@pytest.mark.parametrize(("name", "threat", "params"), [
    ("S2", "BoilingFrog", ()),  # intelligent: its P(a) from the gap it estimates
    ("S1", "AccelOffset", ()),
    ("S1", "GridSybil", ()),  # ghosts placed by the receiver's position, as heard
])
def test_the_live_falsifier_decides_as_the_virtual_attacker(monkeypatch: pytest.MonkeyPatch,
                                                            name: str, threat: str,
                                                            params: tuple) -> None:
    """The virtual run's air (every beacon its attacker heard and every genuine beacon of
    the sender, in order) replayed into the injector's falsifier, configured as
    ``platoon-attack`` would be for that run: the same beacons out, beacon by beacon."""
    calls, (sc, attack, _) = _recorded_run(monkeypatch, name, threat, params)
    start_m = initial_positions(sc.world)[attack.receiver_id - 1]
    kind = Falsification.BOILING_FROG if threat == "BoilingFrog" else Falsification.CATALOG
    cfg = FalsifierConfig(kind=kind, strategy=attack.kind, gamma=attack.gamma,
                          vmax_mps=attack.vmax_mps, onset_m=start_m + attack.onset_m,
                          seed=RUN_SEED * 7919 + 1, threat="" if kind is Falsification.BOILING_FROG
                          else threat, threat_params=params)
    falsifier = Falsifier(cfg, attached_s=0.0, receiver_id=attack.receiver_id)
    attacked = 0
    for call, args in calls:
        if call == "hear":
            falsifier.hear(args[0])
            continue
        genuine, _, now_s, virtual_out = args
        live_out = falsifier.transform(genuine, now_s)
        assert live_out == ([genuine] if virtual_out is None else virtual_out), now_s
        attacked += virtual_out is not None
    status = falsifier.status
    assert status.onset_s is not None
    offered = sum(1 for call, args in calls if call == "emit" and args[2] >= status.onset_s)
    assert status.falsified == attacked > 1000
    if attack.kind is AttackKind.INTELLIGENT:  # it eased off once the error grew
        assert attacked < 0.9 * offered
    else:
        assert attacked == offered
