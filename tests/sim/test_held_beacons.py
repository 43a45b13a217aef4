"""What a follower's CACC controller makes of the beacons it holds: carried forward by their
age, and not followed at all once older than its time-out, defended or not."""

from __future__ import annotations

import pytest

from onboard.core.messages import Beacon, Mode
from sim_harness.model.channel import channel_config
from sim_harness.model.controllers import cacc_accel
from sim_harness.model.platoon import Platoon, WorldConfig
from sim_harness.model.sensors import sensor_config

WORLD = WorldConfig(channel=channel_config("plexe"), sensors=sensor_config("ideal"))


def _platoon() -> Platoon:
    platoon = Platoon(WORLD, seed=3, target=3)
    platoon.beacons(0.0)
    return platoon


def _held(age_s: float, speed_mps: float = 25.0, accel_mps2: float = -2.0,
          position_m: float = 100.0) -> Beacon:
    return Beacon(1, 7, -age_s, position_m, speed_mps, accel_mps2)


def test_a_held_beacon_is_carried_forward_by_its_age() -> None:
    platoon = _platoon()
    held = _held(0.08)
    u = platoon.control([Mode.CACC] * 4, lambda vid: (held, held) if vid == 2 else
                        (None, None))
    v, _, _ = platoon.ego(2)
    gap, _ = platoon.radar(2)
    carried = 25.0 - 2.0 * 0.08
    expected = cacc_accel(WORLD.cacc.coefficients, v, gap, 2.0, carried, -2.0, carried, -2.0)
    assert u[1] == pytest.approx(expected, rel=1e-12)
    assert platoon.modes[1] is Mode.CACC
    # the same beacon fresh: the law on its claims as they stand
    fresh = _held(0.0)
    u = platoon.control([Mode.CACC] * 4, lambda vid: (fresh, fresh) if vid == 2 else
                        (None, None))
    assert u[1] == pytest.approx(cacc_accel(WORLD.cacc.coefficients, v, gap, 2.0, 25.0,
                                            -2.0, 25.0, -2.0), rel=1e-12)


@pytest.mark.parametrize("age_s, followed", [(0.29, True), (0.31, False)])
def test_a_beacon_older_than_the_time_out_is_not_followed(age_s: float, followed: bool
                                                         ) -> None:
    """Three 0.1 s beacon intervals: the follower's CACC controller drives its sensor law
    (a loss fallback) though its mode says CACC (an undefended follower has no guard)."""
    assert WORLD.cacc_timeout_s == pytest.approx(0.3)
    platoon = _platoon()
    held = _held(age_s)
    platoon.control([Mode.CACC] * 4, lambda vid: (held, held))
    assert (platoon.modes[1] is Mode.CACC) is followed
    assert platoon.no_beacons[1] is (not followed)


def test_the_time_out_is_refused_below_one_interval() -> None:
    with pytest.raises(ValueError, match="cacc_timeout_intervals"):
        WorldConfig(cacc_timeout_intervals=0.5)


def test_a_split_is_learnt_from_the_beacons() -> None:
    """Vehicle 3 leaves CACC: its next beacon says so, and vehicle 4 then takes it as its
    leader (the cooperative law's leader terms are vehicle 3's) and says it is detached;
    before that beacon vehicle 4 still follows the platoon's leader. When vehicle 3
    rejoins, its next beacon says CACC behind the leader, and vehicle 4 follows the
    leader again."""
    platoon = Platoon(WorldConfig(sensors=sensor_config("ideal")), seed=3, target=3)
    received: dict[int, tuple[Beacon, Beacon]] = {}

    def law(vid: int, lead: Beacon) -> float:
        v, _, _ = platoon.ego(vid)
        gap, _ = platoon.radar(vid)
        pred = received[vid][0]
        return cacc_accel(platoon.coefficients, v, gap, 2.0, pred.speed_mps,
                          pred.accel_mps2, lead.speed_mps, lead.accel_mps2)

    def step(modes: list[Mode]) -> tuple[float, float, float, list[Beacon]]:
        """Vehicle 4's command, and the law's with the predecessor and with the leader
        as its leader."""
        sent = platoon.beacons(platoon.t_s)
        for vid in range(2, 5):
            received[vid] = (sent[vid - 2], sent[0])
        u = platoon.control(modes, lambda vid: received[vid])
        by_pred, by_leader = law(4, sent[2]), law(4, sent[0])
        platoon.advance(u)
        return u[3], by_pred, by_leader, sent

    cacc, acc = [Mode.CACC] * 4, [Mode.CACC, Mode.CACC, Mode.ACC, Mode.CACC]
    for _ in range(20):
        step(cacc)
    u, by_pred, by_leader, sent = step(acc)  # vehicle 3 in ACC; its beacon said CACC
    assert sent[2].mode is Mode.CACC and not sent[2].detached
    assert platoon.modes[2] is Mode.ACC and platoon.detached == [False, False, True, False]
    assert u == pytest.approx(by_leader, abs=1e-12) and abs(by_pred - by_leader) > 1e-6
    u, by_pred, by_leader, sent = step(acc)
    assert sent[2].mode is Mode.ACC and sent[2].detached and not sent[3].detached
    assert platoon.detached == [False, False, True, True]
    assert u == pytest.approx(by_pred, abs=1e-12) and abs(by_pred - by_leader) > 1e-6
    *_, sent = step(cacc)
    assert sent[3].detached  # vehicle 4 told of the split
    u, by_pred, by_leader, sent = step(cacc)  # vehicle 3 back in CACC, and its beacon says it
    assert sent[2].mode is Mode.CACC and not sent[2].detached
    assert platoon.detached == [False, False, False, False]
    assert u == pytest.approx(by_leader, abs=1e-12)


def test_joining_is_not_a_switch() -> None:
    """A follower that starts out of CACC (no beacon heard yet on a 10 Hz radio) joins
    without a switch; every change after that is one."""
    from sim_harness.model.platoon import RunMetrics

    metrics = RunMetrics(target=3, n_followers=3)
    acc, cacc = Mode.ACC, Mode.CACC
    steps = [[cacc, acc, acc, cacc], [cacc, acc, cacc, cacc], [cacc, cacc, cacc, cacc],
             [cacc, cacc, acc, cacc], [cacc, cacc, cacc, cacc]]
    for k, modes in enumerate(steps):
        metrics.step(k * 0.01, [2.0, 2.0, 2.0], modes, None, False)
    assert metrics.switches() == {"2": 0, "3": 2, "4": 0}
    assert metrics.acc_pre == 2  # the target's steps out of CACC, joining included
