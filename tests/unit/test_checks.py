"""The plausibility checks: each fires on the attack it is for and stays quiet on honest
heavy traffic."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from onboard.core.checks import (
    CHECK_NAMES,
    EMPTY_CHECKS,
    CheckConfig,
    ChecksScorer,
    CheckState,
    check_beacon_track,
    confidence_score,
    radar_speed_z,
)
from onboard.core.features import CHECK_FEATURES, FEATURE_NAMES, Features
from onboard.core.messages import Beacon
from sim_harness.attack.catalog import make_threat
from sim_harness.attack.strategy import AttackConfig, AttackKind
from sim_harness.model.channel import channel_config
from sim_harness.plan.scenarios import defence_for, scenario
from sim_harness.virtual.world import run

DT = 0.01
CFG = CheckConfig()
Z = {name: i for i, name in enumerate(CHECK_NAMES)}


def cruising(k: int, v: float = 25.0, a: float = 0.0) -> Beacon:
    """An honest predecessor at constant acceleration ``a`` from ``v`` (the platoon
    model's lag settled: the command equals the acceleration)."""
    t = k * DT
    return Beacon(2, k + 1, t, 100.0 + v * t + 0.5 * a * t * t, v + a * t, a)


def worst(name: str, steps: int = 300, **params: object) -> list[float]:
    """The largest statistic of each check over a stream transformed by the attack from
    beacon 100 on (after an honest warm-up)."""
    threat = make_threat(name, params, 0, DT)
    state, peak = EMPTY_CHECKS, [0.0] * 6
    for k in range(steps):
        b = cruising(k)
        threat.hear(b._replace(sender_id=1, position_m=b.position_m + 6.0))
        threat.hear(b._replace(sender_id=3, position_m=b.position_m - 6.0))
        threat.observe(b)
        for x in (threat.emit(b, k) if k >= 100 else [b]):
            if x.sender_id != 2:
                continue
            state = check_beacon_track(state, x, DT, CFG)
            peak = [max(p, z) for p, z in zip(peak, track_z(state), strict=True)]
    return dict(zip(TRACK_CHECKS, peak, strict=True))


TRACK_CHECKS = (*CHECK_NAMES[:5], "kalman")  # the checks of the beacons alone


def track_z(state: CheckState) -> tuple[float, ...]:
    return (*state.z, state.kalman_z)


def test_honest_tracks_pass_every_check() -> None:
    for a in (0.0, 2.0, -6.0):
        state = EMPTY_CHECKS
        for k in range(300):
            state = check_beacon_track(state, cruising(k, a=a), DT, CFG)
            assert max(state.z[:4]) < 0.2, (a, k, state.z)
            assert state.kalman_z < 0.2, (a, k, state.kalman_z)
            assert state.z[Z["frequency"]] <= 0.51  # the nominal rate is half the bound


@pytest.mark.parametrize("attack,check,params", [
    ("RandomPos", "position", {}),
    ("RandomPosOffset", "position", {}),
    ("Disruptive", "position", {}),
    ("RandomSpeedOffset", "speed", {}),
    ("EventualStop", "speed", {"stop_probability": 1.0}),
    ("ConstSpeedOffset", "position_speed", {}),
    ("ConstPos", "position_speed", {}),
    ("FeignedBraking", "position_speed", {}),
    ("BoilingFrog", "position_speed", {"gamma": 0.01}),
    ("AccelOffset", "accel_speed", {}),
    ("BoilingFrog", "accel_speed", {"field": "accel", "gamma": 0.01}),
    ("DoS", "frequency", {}),
    ("DoSRandom", "frequency", {}),
    ("ConstPosOffset", "kalman", {}),
    ("ConstSpeed", "kalman", {}),
    ("RandomSpeedOffset", "kalman", {}),
    ("DataReplay", "kalman", {}),
    ("StaleMessages", "kalman", {}),
])
def test_a_check_fires_on_the_attack_it_is_for(attack: str, check: str, params: dict
                                               ) -> None:
    peak = worst(attack, **params)
    assert peak[check] > 1.0, peak


def test_the_kalman_check_finds_a_slow_speed_drift() -> None:
    """The paper's boiling frog (gamma 0.001 a beacon) passes the windowless checks; the
    filter's innovation grows past its gate within 9 s of the onset."""
    peak = worst("BoilingFrog", steps=1000)
    assert peak["kalman"] > 1.0 and peak["speed"] == 0.0, peak


def test_the_window_checks_hold_a_failure_past_the_windows_restart() -> None:
    threat = make_threat("ConstSpeedOffset", {}, 0, DT)
    state = EMPTY_CHECKS
    fired = []
    for k in range(400):
        b = cruising(k)
        state = check_beacon_track(state, threat.emit(b, k)[0] if k >= 100 else b, DT, CFG)
        fired.append(state.z[Z["position_speed"]] > 1.0)
    first = fired.index(True)
    assert all(fired[first:])  # no gap at each 1 s restart


def test_the_radar_check_is_the_windows_mean_residual() -> None:
    assert radar_speed_z(0.0, 10, 50, CFG) == 0.0  # not half full: no verdict
    assert radar_speed_z(0.6, 25, 50, CFG) == pytest.approx(2.0)
    noise = np.random.default_rng(0).normal(0.0, 0.3, 50)
    assert radar_speed_z(float(noise.mean()), 50, 50, CFG) < 0.5


def test_the_rules() -> None:
    base = Features(*([0.0] * len(FEATURE_NAMES)))
    at = FEATURE_NAMES.index(CHECK_FEATURES[0])
    legacy, catch = ChecksScorer("legacy"), ChecksScorer("catch")

    def with_z(*z: float) -> Features:
        return base._replace(**dict(zip(CHECK_FEATURES, z, strict=False)))

    assert at == 19 and len(CHECK_FEATURES) == len(CHECK_NAMES)
    assert legacy.score(with_z(0.9, 0.9, 0.9), 0).report is False
    assert legacy.score(with_z(0.0, 1.01), 0) == (1.0, True)
    # two checks near their tolerance together: the confidence-weighted rule reports
    assert catch.score(with_z(0.9, 0.9), 0).report is True
    assert catch.score(with_z(0.9), 0).report is False
    assert confidence_score((0.0,) * 6) == 0.0 and confidence_score((2.0,)) == 1.0
    with pytest.raises(ValueError, match="unknown check rule 'strict'"):
        ChecksScorer("strict")


def test_bad_check_parameters_are_refused_by_name() -> None:
    with pytest.raises(ValueError, match="window_s"):
        CheckConfig(window_s=0.0)


@pytest.mark.slow
@pytest.mark.parametrize("channel", ["ideal", "plexe"])
def test_the_checks_stay_quiet_on_honest_heavy_traffic_over_20_seeds(channel: str) -> None:
    """S3's merges, 800 m, no attack: no check fails on any follower-3 cycle, 20 seeds."""
    sc = scenario("S3")
    world = replace(sc.world, distance_m=800.0, channel=channel_config(channel))
    defence = defence_for("rule", detector_model="legacy")
    peak = np.zeros(len(CHECK_FEATURES))
    for seed in range(20):
        result = run(world, AttackConfig(kind=AttackKind.NONE), defence, seed)
        assert result.trace is not None
        f = result.trace.features[:, FEATURE_NAMES.index(CHECK_FEATURES[0]):]
        scored = ~np.isnan(f[:, 0])
        peak = np.maximum(peak, f[scored].max(axis=0))
        assert result.detection_counts["fp"] == 0
    assert (peak <= 1.0).all(), dict(zip(CHECK_NAMES, peak, strict=True))


def test_the_mode_frame_says_which_check_fired() -> None:
    """GUARD_MODE's checks signal: bit i for check i, through the codec and the DBC."""
    from onboard.core.checks import failed_checks
    from onboard.core.guard import guard
    from onboard.core.messages import Mode
    from onboard.core.messages import Reason as R
    from onboard.runtime.can_codec import CanCodec
    from onboard.runtime.can_edge import mode_values

    base = Features(*([0.0] * len(FEATURE_NAMES)))
    f = base._replace(check_speed_z=3.0, check_frequency_z=1.5, check_position_z=0.9)
    bits = failed_checks(f)
    assert bits == (1 << Z["speed"]) | (1 << Z["frequency"])
    codec = CanCodec()
    data = codec.encode("GUARD_MODE", mode_values(guard(Mode.ACC, R.POLICY, 1.0, 1.0, 0.0,
                                                        bits)), 0)
    assert codec.decode(codec.frame_id("GUARD_MODE"), data).values["checks"] == bits


def _cycle(offset_m: float, with_position: bool, cycles: int = 150, accel_offset: float = 0.0,
           onset: int = 100) -> list:
    """The cycle core on an honest cruise 2 m behind the predecessor (radar noise-free),
    the predecessor's claimed position moved by ``offset_m`` from cycle 100."""
    from onboard.core.config import CycleConfig
    from onboard.core.cycle import initial_state, step
    from onboard.core.messages import CycleInputs, EgoSample, RadarSample

    cfg, scorer = CycleConfig(), ChecksScorer("legacy")
    state, outs = initial_state(0.0), []
    for k in range(cycles):
        t = k * DT
        pred = cruising(k)
        if k >= onset:
            pred = pred._replace(position_m=pred.position_m + offset_m,
                                 accel_mps2=pred.accel_mps2 + accel_offset)
        leader = pred._replace(sender_id=1, position_m=pred.position_m + 6.0)
        ego_x = cruising(k).position_m - 4.0 - 2.0
        ego = EgoSample(25.0, 0.0, t, ego_x if with_position else None)
        state, out = step(state, CycleInputs(t, (leader, pred), RadarSample(2.0, 0.0, True, t),
                                             ego), cfg, scorer)
        outs.append(out)
    return outs


def test_the_gap_check_compares_the_claimed_gap_with_the_radar() -> None:
    honest = _cycle(0.0, True)
    assert all(o.features.check_gap_radar_z < 0.01 for o in honest[5:])
    assert all(abs(o.features.gap_error_m) < 0.01 for o in honest[5:])  # at the 2 m gap
    moved = _cycle(3.0, True)
    f = moved[100].features
    assert f.gap_residual_m == pytest.approx(3.0) and f.check_gap_radar_z == pytest.approx(1.5)
    assert moved[100].command.checks & (1 << Z["gap_radar"])
    assert moved[100].detection.report
    # without the ego's position the gap terms are unknown: 0, and the check does not judge
    blind = _cycle(3.0, False)
    assert blind[100].features.check_gap_radar_z == 0.0
    assert blind[100].features.gap_error_m == 0.0
    assert not blind[100].command.checks & (1 << Z["gap_radar"])


def test_a_position_attack_fails_the_gap_check_in_the_platoon() -> None:
    """ConstPosOffset (F2MD's, 70 m at most) on S1: the consistency checks see only its
    onset; the gap against the radar fails on every scored cycle after it."""
    sc = scenario("S1")
    world = replace(sc.world, distance_m=600.0)
    attack = AttackConfig(threat="ConstPosOffset", onset_m=300.0)
    result = run(world, attack, defence_for("rule", detector_model="legacy"), 0)
    assert result.trace is not None
    col = FEATURE_NAMES.index("check_gap_radar_z")
    z = result.trace.features[:, col]
    onset = result.onset_time_s
    assert onset is not None
    after = (result.trace.t_s > onset + 0.05) & ~np.isnan(z)
    before = (result.trace.t_s < onset) & ~np.isnan(z)
    assert after.any() and (z[after] > 1.0).mean() > 0.99
    assert (z[before] < 1.0).all()


def test_the_gap_residual_has_its_cusum_beside_the_speeds() -> None:
    """Per beacon, once: a 1 m gap residual grows the upper statistic by 1 - 0.3 m; a gap
    not known (no ego position) leaves both where they were."""
    from onboard.core.features import EMPTY_WINDOW, WindowConfig, update_window

    cfg = WindowConfig()
    w = EMPTY_WINDOW
    for seq in range(1, 11):
        w = update_window(w, 0.0, seq, cfg, 1.0)
        w = update_window(w, 0.0, seq, cfg, 1.0)  # the same beacon again: nothing
    assert w.gap_up_m == pytest.approx(7.0) and w.gap_down_m == 0.0
    assert update_window(w, 0.0, 11, cfg).gap_up_m == pytest.approx(7.0)
    w = update_window(w, 0.0, 12, cfg, -20.0)
    assert w.gap_up_m == 0.0 and w.gap_down_m == pytest.approx(19.7)


def test_the_acceleration_check_compares_the_claim_with_the_radar() -> None:
    """A claimed +2 m/s^2 the radar does not see (its relative speed stays 0): through the
    engine lag and the two filters the residual passes the 1 m/s^2 tolerance 1.05 s after
    the onset; honest, it stays at 0. It judges once its filters have settled (2.1 s), and
    says so in the mode frame's checks_ext."""
    from onboard.runtime.can_codec import CanCodec
    from onboard.runtime.can_edge import mode_values

    honest = _cycle(0.0, True, cycles=400)
    assert all(o.features.check_accel_radar_z < 0.01 for o in honest[5:])
    early = _cycle(0.0, True, cycles=210, accel_offset=2.0, onset=0)
    assert max(o.features.check_accel_radar_z for o in early[:209]) == 0.0  # not settled
    late = _cycle(0.0, True, cycles=450, accel_offset=2.0, onset=300)
    assert max(o.features.check_accel_radar_z for o in late[:300]) < 0.01
    fired = next(i for i, o in enumerate(late) if o.features.check_accel_radar_z > 1.0)
    assert 380 < fired <= 410, fired
    bit = 1 << Z["accel_radar"]
    assert late[fired].command.checks & bit
    values = mode_values(late[fired].command)
    assert values["checks_ext"] & 1 and values["checks"] == late[fired].command.checks & 0xFF
    codec = CanCodec()
    data = codec.encode("GUARD_MODE", values, 0)
    assert codec.decode(codec.frame_id("GUARD_MODE"), data).values["checks_ext"] & 1


def test_the_acceleration_check_settles_on_a_slower_radar_that_drops_samples() -> None:
    """A production radar tracks at 72 ms and drops one sample in a hundred: the check
    settles 2.1 s after its first sample (its filters' three time constants, in time, not
    in samples of the cycle's period), a dropped sample does not start it afresh (the gap is
    within the radar's time-out), and a claimed +2 m/s^2 the radar does not see fails it."""
    from onboard.core.checks import radar_accel_residual, radar_accel_step, radar_accel_z
    from onboard.core.messages import RadarSample

    cfg = CheckConfig()
    period, timeout = 0.072, 3 * 0.072
    state = None
    settled_at = None
    z = []
    for k in range(140):  # 10 s
        if k in (40, 90):  # dropped samples: a 0.144 s gap
            continue
        t = k * period
        command = 2.0 if t >= 6.0 else 0.0  # claimed, never done (relative speed stays 0)
        state = radar_accel_step(state, RadarSample(10.0, 0.0, True, t), 0.0, command, cfg,
                                 timeout)
        residual = radar_accel_residual(state, cfg)
        if residual is not None and settled_at is None:
            settled_at = t
        z.append((t, radar_accel_z(residual, cfg)))
    assert settled_at == pytest.approx(2.16, abs=1e-9)  # the first sample at or past 2.1 s
    assert max(v for t, v in z if t < 6.0) == 0.0
    fired = next(t for t, v in z if v > 1.0)
    assert 6.0 < fired < 7.5, fired
    # a gap past the time-out starts the check afresh
    restarted = radar_accel_step(state, RadarSample(10.0, 0.0, True, 140 * period + 0.3),
                                 0.0, 2.0, cfg, timeout)
    assert radar_accel_residual(restarted, cfg) is None


def test_the_checks_judge_with_the_senders_confidences() -> None:
    """A GNSS fix that jumps 3 m (at 25 m/s, 0.1 s apart) fails position consistency at its
    1 m margin, and passes from a sender that states 2 m of position confidence a beacon
    (the margin is the pair's, 4 m); the same for a speed step against its stated 0.5 m/s."""
    def pair(conf_m: float, conf_mps: float, jump_m: float, dv_mps: float) -> tuple:
        a = Beacon(2, 1, 0.0, 100.0, 25.0, 0.0, conf_m, conf_mps)
        b = Beacon(2, 2, 0.1, 100.0 + 70.0 * 0.1 + jump_m, 25.0 + dv_mps + 5.0 * 0.1, 0.0,
                   conf_m, conf_mps)
        state = check_beacon_track(check_beacon_track(EMPTY_CHECKS, a, 0.1, CFG), b, 0.1, CFG)
        return state.z[0], state.z[1]

    z_pos, _ = pair(0.0, 0.0, 3.0, 0.0)
    assert z_pos == pytest.approx(3.0 / CFG.position_tolerance_m)
    z_pos, _ = pair(2.0, 0.0, 3.0, 0.0)
    assert z_pos == pytest.approx(3.0 / 4.0)
    _, z_speed = pair(0.0, 0.0, 0.0, 0.8)
    assert z_speed > 1.0
    _, z_speed = pair(0.0, 0.5, 0.0, 0.8)
    assert z_speed == pytest.approx(0.8 / 1.0)
