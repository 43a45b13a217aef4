"""The road's spacing-error estimate (onboard.core.spacing.track_step): a Kalman filter on
the radar's gap and relative speed with the radar's stated noise, whose error matches its own
covariance, and eq. 6 judging the error where it is significant and as a part of the gap."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from onboard.core.config import (
    CycleConfig,
    DecisionRule,
    PolicyConfig,
    SpacingConfig,
    SpacingEstimator,
)
from onboard.core.cycle import initial_state, step
from onboard.core.features import Features
from onboard.core.messages import Beacon, CycleInputs, EgoSample, RadarSample
from onboard.core.spacing import significant_error_m, track_step

SPEED = 25.0


def test_the_filters_error_matches_its_covariance_on_a_long_draw() -> None:
    """10^5 tracks of a target whose relative acceleration is white (the filter's own
    model, 1 m/s^2), read every 72 ms with 0.4 m and 0.2 m/s of noise: the gap's and the
    relative speed's errors have the variances the filter states (10 %), and the normalised
    error squared averages the state's dimension, 2 (5 %)."""
    rng = np.random.default_rng(11)
    n, dt, q, sd_g, sd_r = 100_000, 0.072, 1.0, 0.4, 0.2
    gap, rel = 40.0, 0.0
    track = None
    err_g, err_r, p_gg, p_rr, nees = [], [], [], [], []
    for k in range(n):
        # the truth: white acceleration held over the step, exactly as the filter's Q
        # (discretised white noise): draw it from Q's own distribution
        if k:
            cov = q * np.array([[dt**4 / 4, dt**3 / 2], [dt**3 / 2, dt**2]])
            w = rng.multivariate_normal([0.0, 0.0], cov)
            gap, rel = gap + dt * rel + w[0], rel + w[1]
        track = track_step(track, gap + sd_g * rng.standard_normal(),
                           rel + sd_r * rng.standard_normal(), k * dt, 0.0, sd_g, sd_r, q)
        if k < 100:
            continue
        e = np.array([track.gap_m - gap, track.rel_mps - rel])
        p = np.array([[track.p_gg, track.p_gr], [track.p_gr, track.p_rr]])
        err_g.append(e[0])
        err_r.append(e[1])
        p_gg.append(track.p_gg)
        p_rr.append(track.p_rr)
        nees.append(float(e @ np.linalg.solve(p, e)))
    assert np.var(err_g) == pytest.approx(np.mean(p_gg), rel=0.1)
    assert np.var(err_r) == pytest.approx(np.mean(p_rr), rel=0.1)
    assert np.mean(nees) == pytest.approx(2.0, rel=0.05)
    assert abs(np.mean(err_g)) < 0.01  # unbiased


def test_the_ego_acceleration_moves_the_prediction() -> None:
    """The ego brakes at 2 m/s^2 behind a target at constant speed: the relative speed grows
    by 2 m/s a second, the gap by its integral, before any reading says so."""
    track = track_step(None, 20.0, 0.0, 0.0, 0.0, 0.01, 0.01, 0.001)
    moved = track_step(track, 20.0 + 0.25, 1.0, 0.5, -2.0, 0.01, 0.01, 0.001)
    assert moved.rel_mps == pytest.approx(1.0, abs=0.01)
    assert moved.gap_m == pytest.approx(20.25, abs=0.01)


def test_significance_takes_the_bound() -> None:
    assert significant_error_m(0.2, 0.06**2, 1.645) == pytest.approx(0.2 - 1.645 * 0.06)
    assert significant_error_m(0.2, 0.0, 1.645) == 0.2


class _Silent:
    def score(self, features: Features, cycle: int):
        from onboard.core.detector import NO_REPORT

        return NO_REPORT


def _run(cfg: CycleConfig, gap_m: float, n: int = 300, noise_m: float = 0.0) -> list:
    rng = np.random.default_rng(3)
    state, outs = initial_state(0.0), []
    for k in range(n):
        t = k * 0.01
        beacons = (Beacon(2, k + 1, t, 1000.0 + SPEED * t, SPEED, 0.0),
                   Beacon(1, k + 1, t, 1100.0 + SPEED * t, SPEED, 0.0))
        radar = RadarSample(gap_m + noise_m * rng.standard_normal(), 0.0, True, t)
        state, out = step(state, CycleInputs(t, beacons, radar, EgoSample(SPEED, 0.0, t)),
                          cfg, _Silent())
        outs.append(out)
    return outs


KALMAN = SpacingConfig(estimator=SpacingEstimator.KALMAN, radar_gap_sd_m=0.3,
                       radar_rel_sd_mps=0.3)
THRESHOLD = PolicyConfig(rule=DecisionRule.THRESHOLD)


def test_eq6_fires_on_a_significant_error_only() -> None:
    """With the radar's 0.3 m noise the estimate keeps an sd of some 8 cm (the predecessor's
    acceleration unknown): 0.15 m too close at 2 m is over eps_max (0.1 m) but not
    significantly, so bs stays -kc, where the paper's filter fires; 0.3 m too close is
    significant. Judged as a part of the gap (reference 1 m: eps_max is 0.2 m at 2 m) 0.2 m
    no longer counts and 0.5 m does."""
    cfg = CycleConfig(spacing=KALMAN, policy=THRESHOLD)
    outs = _run(cfg, 1.85, noise_m=0.3)
    assert outs[0].beta_s == -25.0
    assert outs[-1].eps_filt_m == pytest.approx(0.15, abs=0.05)
    assert outs[-1].beta_s == -25.0
    assert _run(CycleConfig(policy=THRESHOLD), 1.85, noise_m=0.3)[-1].beta_s > -25.0
    assert _run(cfg, 1.7, noise_m=0.3)[-1].beta_s > -25.0
    scaled = CycleConfig(spacing=replace(KALMAN, reference_gap_m=1.0), policy=THRESHOLD)
    assert _run(scaled, 1.8, noise_m=0.3)[-1].beta_s == -25.0
    assert _run(scaled, 1.5, noise_m=0.3)[-1].beta_s > -25.0


def test_a_time_gap_error_is_judged_as_a_part_of_its_gap() -> None:
    """Ploeg's 2 m + 1.5 s at 25 m/s: 39.5 m. 1.5 m too close is 3.8 % of it, under eq. 6's
    10 % (reference 1 m); 5 m too close is 12.7 % and counts."""
    cfg = CycleConfig(spacing=SpacingConfig(desired_gap_m=2.0, time_gap_s=1.5,
                                            estimator=SpacingEstimator.KALMAN,
                                            reference_gap_m=1.0), policy=THRESHOLD)
    assert _run(cfg, 38.0)[-1].beta_s == -25.0
    five = _run(cfg, 34.5)[-1]
    assert five.eps_filt_m == pytest.approx(5.0, abs=0.01)
    # eq. 6 on 5 / 39.5 of the 1 m reference, less its (small) uncertainty
    assert -25.0 < five.beta_s <= float(int(6 * math.log2(10 * 5.0 / 39.5)))
