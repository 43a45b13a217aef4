"""Controllers and dynamics in closed loop: ACC string stability, CACC holds its gap."""

from __future__ import annotations

import numpy as np
import pytest

from sim_harness.attack import AttackConfig, AttackKind
from sim_harness.controllers import AccGains, CaccGains
from sim_harness.dynamics import VehicleParams, advance, clamp_command, engine_alpha
from sim_harness.string_stability import analytic_gain, measured_gain
from sim_harness.traffic import TrafficLevel
from sim_harness.world import DefenceConfig, WorldConfig, run

TAU_S = VehicleParams().engine_tau_s
OMEGAS = (0.1, 0.3, 0.5, 0.85, 1.5)


@pytest.mark.parametrize("headway_s", [1.2, 0.8])
@pytest.mark.parametrize("omega", OMEGAS)
def test_acc_closed_loop_gain_matches_analytic(headway_s: float, omega: float) -> None:
    gains = AccGains(headway_s=headway_s)
    measured = measured_gain(gains, VehicleParams(), omega)
    assert measured == pytest.approx(analytic_gain(gains, TAU_S, omega), rel=0.01)


def test_acc_string_stable_above_two_tau_unstable_below() -> None:
    omegas = np.logspace(-2, 1, 400)
    for h in (1.0 + 1e-6, 1.2, 1.5):
        assert max(analytic_gain(AccGains(headway_s=h), TAU_S, w) for w in omegas) <= 1.0
    for h in (0.6, 0.8, 0.95):
        assert max(analytic_gain(AccGains(headway_s=h), TAU_S, w) for w in omegas) > 1.0
    # and the closed loop agrees where the analytic gain peaks
    assert measured_gain(AccGains(headway_s=0.8), VehicleParams(), 0.85) > 1.02
    assert measured_gain(AccGains(headway_s=1.2), VehicleParams(), 0.85) < 1.0


def test_cacc_coefficients_are_path_defaults() -> None:
    a1, a2, a3, a4, a5 = CaccGains().coefficients
    assert (a1, a2) == (0.5, 0.5)
    assert a3 == pytest.approx(-(2 - 0.5) * 0.2)
    assert a4 == pytest.approx(-0.5 * 0.2)
    assert a5 == pytest.approx(-0.04)


def _no_attack() -> AttackConfig:
    return AttackConfig(kind=AttackKind.NONE)


def _undefended() -> DefenceConfig:
    return DefenceConfig(defended=())


def test_cacc_settles_to_and_holds_two_metres() -> None:
    world = WorldConfig(distance_m=1200.0)
    result = run(world, _no_attack(), _undefended(), seed=3)
    assert not result.collided
    trace = result.trace
    assert trace is not None
    settled = trace.t_s > 30.0
    gaps = trace.gap_m[settled]
    assert np.abs(gaps.mean(axis=0) - 2.0).max() < 0.02
    assert np.abs(gaps - 2.0).max() < 0.1
    # started from rest with gaps > 2.5 m
    assert (trace.gap_m[0] > 2.5).all()
    assert (trace.speed_mps[0] == 0.0).all()


def test_cacc_holds_the_gap_through_heavy_traffic_braking() -> None:
    world = WorldConfig(distance_m=3000.0, cruise_mps=25.0, traffic=TrafficLevel.HEAVY)
    result = run(world, _no_attack(), _undefended(), seed=11)
    assert not result.collided
    trace = result.trace
    assert trace is not None
    assert trace.speed_mps[:, 0].min() < 20.0  # the leader really braked
    assert np.abs(trace.gap_m[trace.t_s > 30.0] - 2.0).max() < 0.15


def test_engine_lag_and_limits() -> None:
    alpha = engine_alpha(0.01, 0.5)
    assert alpha == pytest.approx(0.01 / 0.51)
    params = VehicleParams()
    assert clamp_command(100.0, params) == params.max_accel_mps2
    assert clamp_command(-100.0, params) == -params.max_decel_mps2
    assert clamp_command(float("nan"), params) == -params.max_decel_mps2
    # a step command: after tau the lagged acceleration reaches ~63%
    x, v, a = 0.0, 10.0, 0.0
    for _ in range(50):
        x, v, a = advance(x, v, a, 1.0, alpha, 0.01)
    assert a == pytest.approx(1 - np.exp(-1), abs=0.01)
    # speed never goes negative
    x, v, a = advance(0.0, 0.05, -5.0, -9.0, alpha, 0.01)
    assert v == 0.0
