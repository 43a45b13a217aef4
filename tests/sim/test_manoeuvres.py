"""Leaving and rejoining CACC as manoeuvres (sim_harness.model.controllers.ManoeuvreGains):
the gap opens at a bounded deceleration, closes at a bounded acceleration, and neither
bound ever holds back braking that the predecessor's braking needs."""

from __future__ import annotations

import pytest

from onboard.core.messages import Mode
from sim_harness.model.controllers import (
    ManoeuvreGains,
    closed_extra_gap_m,
    fallback_accel,
    opened_gap_ref_m,
)
from sim_harness.model.maneuvers import LeaderManeuver, Maneuver
from sim_harness.model.platoon import Platoon, WorldConfig
from sim_harness.model.sensors import sensor_config

GAINS = ManoeuvreGains(enabled=True)


def _world(brake_at_s: float = 1000.0, decel_mps2: float = 3.0) -> WorldConfig:
    return WorldConfig(leader=LeaderManeuver(Maneuver.BRAKING, start_s=brake_at_s,
                                             decel_mps2=decel_mps2),
                       duration_s=80.0, sensors=sensor_config("ideal"), manoeuvre=GAINS)


def _drive(world: WorldConfig, out_of_cacc: tuple[float, float], until_s: float
           ) -> tuple[list[float], list[float], list[float], list[float]]:
    """Vehicle 3 told ACC over ``out_of_cacc`` (the others CACC on an ideal radio): the
    times, its commands and gaps, and its predecessor's commands."""
    platoon = Platoon(world, seed=5, target=3)
    t, u3, gap3, u2 = [], [], [], []
    while platoon.t_s < until_s:
        sent = platoon.beacons(platoon.t_s)
        modes = [Mode.CACC] * 4
        if out_of_cacc[0] <= platoon.t_s < out_of_cacc[1]:
            modes[2] = Mode.ACC
        u = platoon.control(modes, lambda vid, s=sent: (s[vid - 2], s[0]))
        t.append(platoon.t_s)
        u3.append(u[2])
        u2.append(u[1])
        gap3.append(platoon.gaps[1])
        platoon.advance(u)
    return t, u3, gap3, u2


def test_the_opening_stays_within_its_deceleration_and_reaches_the_time_gap() -> None:
    t, u3, gap3, _ = _drive(_world(), (2.0, 40.0), 40.0)
    opening = [u for ti, u in zip(t, u3, strict=True) if ti >= 2.0]
    assert min(opening) >= -GAINS.open_decel_mps2 - 0.02  # the predecessor cruises
    assert min(opening) < -0.8 * GAINS.open_decel_mps2  # and the bound is what shapes it
    assert gap3[-1] == pytest.approx(GAINS.target_gap_m(25.0), abs=0.5)


def test_the_return_closes_within_its_acceleration_back_to_the_cacc_gap() -> None:
    t, u3, gap3, _ = _drive(_world(), (2.0, 30.0), 80.0)
    closing = [u for ti, u in zip(t, u3, strict=True) if ti >= 30.0]
    assert max(closing) <= GAINS.close_accel_mps2 + 0.02
    assert max(closing) > 0.8 * GAINS.close_accel_mps2
    assert gap3[-1] == pytest.approx(2.0, abs=0.1)
    assert min(gap3) > 1.9  # it never closes beyond its own gap


def test_braking_ahead_is_followed_whatever_the_bounds() -> None:
    """The leader brakes at 3 m/s^2 to a stop while vehicle 3 is opening its gap: vehicle 3
    brakes as hard as its predecessor does, and keeps clear."""
    _, u3, gap3, u2 = _drive(_world(brake_at_s=4.0), (2.0, 80.0), 25.0)
    assert min(u2) < -2.5
    assert min(u3) < min(u2) + 0.5  # not held at -1
    assert min(gap3) > 1.95  # it had 2 m when it left CACC, and keeps them


def test_the_reference_gap_governor() -> None:
    """Holding the reference gives the hold command; the step opens until the command meets
    the bound; a lower target (the speed fell) closes in within the acceleration bound."""
    gap, rel, a_pred = 10.0, 0.0, 0.0
    ref = opened_gap_ref_m(GAINS, 25.0, gap, rel, a_pred, 10.0)
    assert fallback_accel(GAINS, gap, rel, a_pred, ref) == pytest.approx(-1.0)
    assert opened_gap_ref_m(GAINS, 25.0, gap, rel, a_pred, 10.0, max_gap_m=12.0) == 12.0
    # closing fast already: the hold command is below the bound, the reference holds
    assert opened_gap_ref_m(GAINS, 25.0, gap, -3.0, a_pred, 10.0) == 10.0
    # the target under the reference: it comes down as far as +0.5 m/s^2 allows
    ref = opened_gap_ref_m(GAINS, 1.0, 20.0, 0.0, 0.0, 20.0)
    assert fallback_accel(GAINS, 20.0, 0.0, 0.0, ref) == pytest.approx(0.5)
    # the closing's extra gap: as far as the command stays within +0.5 m/s^2
    left = closed_extra_gap_m(GAINS, 10.0, 0.0, 1.0, 0.0)
    assert left == pytest.approx(5.0)
    assert closed_extra_gap_m(GAINS, 10.0, 0.0, 0.2, 0.0) == 0.0
    assert closed_extra_gap_m(GAINS, 10.0, 0.3, 0.1, 0.0) == 0.0  # closing lowers it


@pytest.mark.parametrize("name, value", [("time_gap_s", 0.0), ("open_decel_mps2", -1.0),
                                         ("close_accel_mps2", float("nan")),
                                         ("standstill_m", -1.0)])
def test_bad_bounds_are_refused_by_name(name: str, value: float) -> None:
    with pytest.raises(ValueError, match=f"manoeuvre.{name}"):
        ManoeuvreGains(**{name: value})


def test_the_fallbacks_estimate_of_the_predecessors_acceleration() -> None:
    """Behind a predecessor at constant speed, on the paper's radar (white 0.3 m/s every
    10 ms): the estimate's sd is a few tenths of m/s^2 (a raw difference through one 0.1 s
    filter, dCACC's, gives several m/s^2), and the ego's own braking does not move it; a
    predecessor braking at 2 m/s^2 reads as that within half a second."""
    import numpy as np

    from sim_harness.model.controllers import (
        DcaccGains,
        estimated_pred_accel,
        smoothed_pred_accel,
    )

    rng = np.random.default_rng(2)
    dt, n = 0.01, 3000
    speed_f, accel_f, dcacc, prev_rel = None, 0.0, 0.0, 0.0
    ours, theirs = [], []
    v_ego = 25.0
    for k in range(n):
        a_ego = -1.0 if 1000 <= k < 1300 else 0.0  # the ego brakes, the predecessor not
        v_ego += a_ego * dt
        rel = (25.0 - v_ego) + 0.3 * rng.standard_normal()
        speed_f, accel_f = smoothed_pred_accel(GAINS, speed_f, accel_f, v_ego + rel, dt)
        dcacc = estimated_pred_accel(DcaccGains(), dcacc, a_ego, rel, prev_rel, dt)
        prev_rel = rel
        if k > 200:
            ours.append(accel_f)
            theirs.append(dcacc)
    assert np.std(ours) < 0.4
    assert np.std(theirs) > 4 * np.std(ours)
    assert abs(np.mean(ours[800:1100])) < 0.15  # while the ego brakes
    # a predecessor braking at 2 m/s^2, exact radar
    speed_f, accel_f = None, 0.0
    for k in range(100):
        speed_f, accel_f = smoothed_pred_accel(GAINS, speed_f, accel_f, 25.0 - 2.0 * k * dt,
                                               dt)
    assert accel_f == pytest.approx(-2.0, abs=0.2)
