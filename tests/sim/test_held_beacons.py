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
                        (None, None), [held] * 4)
    v, _, _ = platoon.ego(2)
    gap, _ = platoon.radar(2)
    carried = 25.0 - 2.0 * 0.08
    expected = cacc_accel(WORLD.cacc.coefficients, v, gap, 2.0, carried, -2.0, carried, -2.0)
    assert u[1] == pytest.approx(expected, rel=1e-12)
    assert platoon.modes[1] is Mode.CACC
    # the same beacon fresh: the law on its claims as they stand
    fresh = _held(0.0)
    u = platoon.control([Mode.CACC] * 4, lambda vid: (fresh, fresh) if vid == 2 else
                        (None, None), [fresh] * 4)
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
    platoon.control([Mode.CACC] * 4, lambda vid: (held, held), [held] * 4)
    assert (platoon.modes[1] is Mode.CACC) is followed
    assert platoon.no_beacons[1] is (not followed)


def test_the_time_out_is_refused_below_one_interval() -> None:
    with pytest.raises(ValueError, match="cacc_timeout_intervals"):
        WorldConfig(cacc_timeout_intervals=0.5)
