"""The cycle core on hand-built inputs: validity, fail-safes, decisions, replay."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from onboard.core.config import (
    ConfigError,
    CycleConfig,
    DecisionRule,
    DefenderKind,
    PolicyConfig,
    SpacingConfig,
    ValidityConfig,
)
from onboard.core.cycle import CycleState, initial_state, step
from onboard.core.features import Features
from onboard.core.messages import Beacon, CycleInputs, EgoSample, Mode, RadarSample, Reason, Reject
from onboard.core.payoffs import PayoffConfig

DT = 0.01
SPEED = 25.0


class Silent:
    """A scorer that never reports (an honest world)."""

    def score(self, features: Features, cycle: int):
        from onboard.core.detector import NO_REPORT

        return NO_REPORT


class Always:
    def score(self, features: Features, cycle: int):
        from onboard.core.detector import DetectorOutput

        return DetectorOutput(1.0, True)


def inputs(k: int, gap_m: float = 2.0, beacons: tuple | None = None,
           radar: RadarSample | None = None) -> CycleInputs:
    t = k * DT
    if beacons is None:
        beacons = (Beacon(2, k + 1, t, 1000.0 + SPEED * t, SPEED, 0.0),
                   Beacon(1, k + 1, t, 1100.0 + SPEED * t, SPEED, 0.0))
    if radar is None:
        radar = RadarSample(gap_m, 0.0, True, t)
    return CycleInputs(t, beacons, radar, EgoSample(SPEED, 0.0, t))


def drive(cfg: CycleConfig, n: int, make=inputs, scorer=None, state: CycleState | None = None,
          start: int = 0):
    scorer = scorer or Silent()
    state = state or initial_state(0.0)
    outs = []
    for k in range(start, start + n):
        state, out = step(state, make(k), cfg, scorer)
        outs.append(out)
    return state, outs


def test_honest_steady_state_is_cacc_with_the_expected_equilibrium() -> None:
    state, outs = drive(CycleConfig(), 50)
    assert all(o.mode is Mode.CACC for o in outs)
    last = outs[-1]
    assert last.profile is not None
    assert (last.profile.p_attack, last.profile.p_acc_given_nr) == (1, 0)
    assert last.beta_s == -25.0
    assert sum(state.rejects) == 0
    assert state.cycle == 50


def test_malformed_beacon_is_rejected_counted_and_the_cycle_goes_on() -> None:
    cfg = CycleConfig()
    state, _ = drive(cfg, 10)

    def bad(k: int) -> CycleInputs:
        good = inputs(k)
        nan = good.beacons[0]._replace(speed_mps=float("nan"), seq=k + 1)
        return good._replace(beacons=(nan, good.beacons[1]))

    state, outs = drive(cfg, 5, bad, state=state, start=10)
    assert all(o.rejected == (Reject.BEACON_NOT_FINITE,) for o in outs)
    assert state.rejects[Reject.BEACON_NOT_FINITE] == 5
    # the last good predecessor beacon is 3 intervals old at the third bad one: still fresh,
    # still CACC; older than that, the beacon fail-safe
    assert [o.mode for o in outs] == [Mode.CACC] * 3 + [Mode.ACC] * 2
    assert outs[-1].reason & Reason.BEACON_LOSS


def test_the_beacon_time_out_counts_beacon_intervals() -> None:
    """At 10 Hz (an 802.11p radio) a beacon every 10 cycles is fresh; 3 missed are not."""
    cfg = CycleConfig(validity=ValidityConfig(beacon_interval_s=0.1))
    assert cfg.validity.beacon_timeout_s == pytest.approx(0.3)

    def every_tenth(k: int) -> CycleInputs:
        got = inputs(k)
        return got if k % 10 == 0 else got._replace(beacons=())

    state, outs = drive(cfg, 100, every_tenth)
    assert all(o.mode is Mode.CACC for o in outs[20:])  # the radar filter warm: CACC

    def silent(k: int) -> CycleInputs:
        return inputs(k)._replace(beacons=())

    state, outs = drive(cfg, 40, silent, state=state, start=100)
    # the last beacon came at cycle 90: fresh until 0.3 s later (cycle 120), then ACC
    modes = [o.mode for o in outs]
    assert modes[:20] == [Mode.CACC] * 20
    assert modes[21:] == [Mode.ACC] * 19


@pytest.mark.parametrize(("mutate", "reason"), [
    (lambda b, t: b._replace(sender_id=9), Reject.BEACON_UNKNOWN_SENDER),
    (lambda b, t: b._replace(seq=1), Reject.BEACON_REPLAYED),
    (lambda b, t: b._replace(sent_s=t - 1.0), Reject.BEACON_STALE),
    (lambda b, t: b._replace(sent_s=t + 1.0), Reject.BEACON_FROM_FUTURE),
    (lambda b, t: b._replace(speed_mps=-3.0), Reject.BEACON_OUT_OF_RANGE),
    (lambda b, t: b._replace(accel_mps2=80.0), Reject.BEACON_OUT_OF_RANGE),
    (lambda b, t: b._replace(position_m=float("inf")), Reject.BEACON_NOT_FINITE),
    (lambda b, t: b._replace(speed_conf_mps=float("nan")), Reject.BEACON_NOT_FINITE),
    (lambda b, t: b._replace(position_conf_m=-1.0), Reject.BEACON_OUT_OF_RANGE),
])
def test_each_beacon_reject_reason(mutate, reason: Reject) -> None:
    cfg = CycleConfig()
    state, _ = drive(cfg, 5)
    good = inputs(5)
    bad = good._replace(beacons=(mutate(good.beacons[0], good.now_s), good.beacons[1]))
    state, out = step(state, bad, cfg, Silent())
    assert out.rejected == (reason,)
    assert state.rejects[reason] == 1


# --- freshness that recovers: the sequence window, the stale reset, the clock skew --------

def _with_seq(offset: int, restart_at: int | None = None):
    """The honest inputs, their sequence numbers moved by ``offset``; from cycle
    ``restart_at`` on the senders count from 1 again (a restarted sender)."""
    def make(k: int) -> CycleInputs:
        got = inputs(k)
        seq = k + 1 + offset if restart_at is None or k < restart_at else k - restart_at + 1
        return got._replace(beacons=tuple(b._replace(seq=seq % 2**32) for b in got.beacons))
    return make


def test_a_far_future_sequence_number_cannot_lock_a_link_out() -> None:
    cfg = CycleConfig()
    state, _ = drive(cfg, 30)
    good = inputs(30)
    for far in (2**32 - 1, 31 + cfg.validity.max_seq_jump + 1):  # past half the space, past
        forged = good.beacons[0]._replace(seq=far)                # the window
        state, out = step(state, good._replace(beacons=(forged,)), cfg, Silent())
        assert out.rejected == ((Reject.BEACON_REPLAYED,) if far == 2**32 - 1
                                else (Reject.BEACON_SEQ_JUMP,))
    # the genuine sender goes on, never refused, never out of CACC
    state, outs = drive(cfg, 100, state=state, start=31)
    assert all(o.mode is Mode.CACC and not o.rejected for o in outs)


def test_one_accepted_number_ahead_holds_a_link_for_the_time_out_at_most() -> None:
    """An insider's beacon within the window but far ahead is taken; the genuine ones after
    it are refused as old until the link has been stale for the time-out, then believed."""
    cfg = CycleConfig()
    state, _ = drive(cfg, 30)
    good = inputs(30)
    ahead = good.beacons[0]._replace(seq=30 + cfg.validity.max_seq_jump)  # the last was 30
    state, _ = step(state, good._replace(beacons=(ahead, good.beacons[1])), cfg, Silent())
    state, outs = drive(cfg, 100, state=state, start=31)
    refused = [k for k, o in enumerate(outs) if Reject.BEACON_REPLAYED in o.rejected]
    timeout_cycles = round(cfg.validity.beacon_timeout_s / DT)
    # refused from the first, until the taken one is older than the time-out: then reset
    assert refused == list(range(len(refused))) and 1 <= len(refused) <= timeout_cycles
    assert all(not o.rejected for o in outs[len(refused):])
    assert all(o.mode is Mode.CACC for o in outs[timeout_cycles + 1:])


def test_a_sender_that_restarts_its_counter_is_back_in_cacc_within_timeout_and_dwell() -> None:
    cfg = CycleConfig(policy=PolicyConfig(acc_dwell_s=0.2))
    state, _ = drive(cfg, 100, _with_seq(5000))
    state, outs = drive(cfg, 100, _with_seq(5000, restart_at=100), state=state, start=100)
    refused = [k for k, o in enumerate(outs) if o.rejected]
    assert outs[0].rejected == (Reject.BEACON_REPLAYED,) * 2  # old to the fresh link
    assert refused == list(range(len(refused)))
    assert len(refused) <= round(cfg.validity.beacon_timeout_s / DT)
    bound = round((cfg.validity.beacon_timeout_s + cfg.policy.acc_dwell_s) / DT) + 1
    assert all(o.mode is Mode.CACC for o in outs[bound:])


def test_sequence_numbers_wrap_as_serial_numbers() -> None:
    _, outs = drive(CycleConfig(), 60, _with_seq(2**32 - 30))
    assert all(not o.rejected for o in outs)  # 2^32-1 is followed by 0, 1, ...
    assert all(o.mode is Mode.CACC for o in outs[20:])


def test_the_clock_skew_is_a_stated_bound() -> None:
    strict = CycleConfig(validity=ValidityConfig(clock_skew_s=0.0))
    for cfg, ahead_s, refused in ((CycleConfig(), 0.04, False), (CycleConfig(), 0.06, True),
                                  (strict, 0.005, True)):
        state, _ = drive(cfg, 5)
        good = inputs(5)
        early = good.beacons[0]._replace(seq=7, sent_s=good.now_s + ahead_s)
        _, out = step(state, good._replace(beacons=(early, good.beacons[1])), cfg, Silent())
        assert (out.rejected == (Reject.BEACON_FROM_FUTURE,)) is refused


def test_a_window_smaller_than_the_time_out_is_refused() -> None:
    with pytest.raises(ConfigError, match="max_seq_jump"):
        ValidityConfig(beacon_timeout_intervals=50, max_seq_jump=10)


@pytest.mark.parametrize(("radar", "reason"), [
    (RadarSample(float("nan"), 0.0, True, 0.05), Reject.RADAR_NOT_FINITE),
    (RadarSample(2.0, 0.0, False, 0.05), Reject.RADAR_SENSOR_FAULT),
    (RadarSample(-1.0, 0.0, True, 0.05), Reject.RADAR_OUT_OF_RANGE),
    (RadarSample(2.0, 500.0, True, 0.05), Reject.RADAR_OUT_OF_RANGE),
])
def test_invalid_radar_is_rejected_and_leads_to_fault(radar: RadarSample, reason: Reject
                                                      ) -> None:
    cfg = CycleConfig()
    state, _ = drive(cfg, 5)
    outs = []
    for k in range(5, 20):
        state, out = step(state, inputs(k, radar=radar._replace(t_s=k * DT)), cfg, Silent())
        outs.append(out)
    assert all(o.rejected == (reason,) for o in outs)
    # the last valid sample goes stale after radar_timeout_s (50 ms), then FAULT
    assert outs[0].mode is Mode.CACC
    assert outs[-1].mode is Mode.FAULT and outs[-1].reason is Reason.RADAR_INVALID
    # valid radar again: FAULT holds for fault_recovery_s (0.2 s), then CACC
    state, back = drive(cfg, 30, state=state, start=20)
    modes = [o.mode for o in back]
    assert modes[0] is Mode.FAULT
    assert modes[-1] is Mode.CACC
    assert modes.index(Mode.CACC) == pytest.approx(20, abs=1)


def test_beacon_loss_forces_acc_within_the_timeout_and_recovers() -> None:
    cfg = CycleConfig()
    state, _ = drive(cfg, 20)
    lost = []
    for k in range(20, 60):
        state, out = step(state, inputs(k, beacons=()), cfg, Silent())
        lost.append(out)
    first_acc = next(i for i, o in enumerate(lost) if o.mode is Mode.ACC)
    # last beacon sent at k = 19; time-out 3 intervals of 0.01 s -> ACC from k = 23 on
    assert first_acc * DT + 0.2 == pytest.approx(0.23, abs=1e-9)
    assert lost[-1].reason is Reason.BEACON_LOSS
    state, back = drive(cfg, 5, state=state, start=60)
    assert back[0].mode is Mode.CACC


@pytest.mark.parametrize("mode, detached", [(Mode.ACC, False), (Mode.DCACC, False),
                                            (Mode.FAULT, False), (Mode.CACC, True)])
def test_behind_a_split_the_predecessor_leads(mode: Mode, detached: bool) -> None:
    """A predecessor whose beacons say it drives out of CACC, or is detached, leads the
    vehicle's string: the leader's beacons are then not needed to stay in CACC, and the
    detector's leader features are the predecessor's (as the controller then follows it).
    Once it says CACC behind the leader again, the leader's beacons count again."""
    cfg = CycleConfig(validity=ValidityConfig(beacon_interval_s=DT))

    def split(k: int, leader: bool) -> CycleInputs:
        t = k * DT
        pred = Beacon(2, k + 1, t, 1000.0 + SPEED * t, SPEED, 0.0, mode=mode,
                      detached=detached)
        lead = Beacon(1, k + 1, t, 1100.0 + SPEED * t, SPEED, 0.0)
        return inputs(k, beacons=(pred, lead) if leader else (pred,))

    state, outs = drive(cfg, 40, make=lambda k: split(k, leader=k < 20))
    assert all(o.mode is Mode.CACC for o in outs[25:])  # no leader beacon since k = 19
    assert outs[-1].features is not None
    assert outs[-1].features.leader_position_m == outs[-1].features.pred_position_m
    assert outs[-1].features.leader_speed_mps == SPEED
    # the predecessor back in CACC behind the leader: the leader's are stale, a loss
    state, back = drive(cfg, 5, state=state, start=40, make=lambda k: inputs(
        k, beacons=(Beacon(2, k + 1, k * DT, 1000.0 + SPEED * k * DT, SPEED, 0.0),)))
    assert back[-1].mode is Mode.ACC and back[-1].reason & Reason.BEACON_LOSS
    # a predecessor in CACC behind the leader: the leader's features are the leader's
    state, outs = drive(cfg, 40)
    assert outs[-1].features is not None
    assert outs[-1].features.leader_position_m != outs[-1].features.pred_position_m


def test_spacing_error_moves_the_game_and_the_filter_lags() -> None:
    cfg = CycleConfig(payoffs=PayoffConfig(alpha_m=30.0),
                      policy=PolicyConfig(rule=DecisionRule.THRESHOLD, threshold=0.5))
    _, outs = drive(cfg, 400, lambda k: inputs(k, gap_m=2.0 if k < 100 else 1.5))
    # the filtered error reaches eps_max = 0.1 m a while after the step (tau = 1 s)
    crossing = next(i for i, o in enumerate(outs) if o.eps_filt_m > 0.1)
    assert 100 + 15 < crossing < 100 + 40
    assert outs[crossing].profile.p_acc_given_nr > 0.5
    assert outs[crossing].mode is Mode.ACC
    assert outs[-1].eps_filt_m == pytest.approx(0.5, abs=0.05)


def test_a_time_gap_policy_measures_the_error_against_r_plus_h_v() -> None:
    """Ploeg's r + h v (2 m + 0.5 s): at 25 m/s the law keeps 14.5 m, which is no error; the
    constant 2 m of PATH would read it as 12.5 m too far. Without an ego sample the
    error is not updated: the desired gap needs the speed."""
    ploeg = CycleConfig(spacing=SpacingConfig(desired_gap_m=2.0, time_gap_s=0.5))
    state, outs = drive(ploeg, 200, lambda k: inputs(k, gap_m=14.5))
    assert outs[-1].eps_filt_m == pytest.approx(0.0, abs=1e-9)
    _, path = drive(CycleConfig(), 200, lambda k: inputs(k, gap_m=14.5))
    assert path[-1].eps_filt_m == pytest.approx(-12.5)
    moved, out = step(state, inputs(200, gap_m=13.5), ploeg, Silent())
    assert moved.eps_samples == state.eps_samples + 1 and out.eps_filt_m > 0.0
    # no ego sample yet (none held either): the radar is taken, the error is not
    first = initial_state(0.0)
    later, out = step(first, inputs(0, gap_m=14.5)._replace(ego=None), ploeg, Silent())
    assert later.radar is not None and later.eps_samples == 0 and out.eps_filt_m is None
    _, out = step(first, inputs(0, gap_m=1.5)._replace(ego=None), CycleConfig(), Silent())
    assert out.eps_filt_m == pytest.approx(0.5)  # a constant gap needs no speed


def test_sample_policy_draws_per_cycle_and_replays_identically() -> None:
    cfg = CycleConfig(payoffs=PayoffConfig(alpha_m=30.0),
                      policy=PolicyConfig(seed=5), spacing=SpacingConfig(filter_tau_s=0.0))
    _, first = drive(cfg, 300, lambda k: inputs(k, gap_m=1.6))
    _, again = drive(cfg, 300, lambda k: inputs(k, gap_m=1.6))
    assert first == again
    acc = np.mean([o.mode is Mode.ACC for o in first[10:]])
    p = first[-1].profile.p_acc_given_nr
    assert 0 < p < 1
    assert acc == pytest.approx(p, abs=0.1)
    other_seed = replace(cfg, policy=PolicyConfig(seed=6))
    _, other = drive(other_seed, 300, lambda k: inputs(k, gap_m=1.6))
    assert [o.mode for o in other] != [o.mode for o in first]


def test_dwell_holds_acc() -> None:
    cfg = CycleConfig(policy=PolicyConfig(defender=DefenderKind.RULE, rule_hold_s=0.0,
                                          acc_dwell_s=0.5))
    state, outs = drive(cfg, 10, scorer=Always())
    assert outs[-1].mode is Mode.ACC and outs[-1].reason is Reason.POLICY
    # ACC was entered at t = 0: the dwell holds it to t = 0.5 s (cycle 50) after the wish ends
    state, outs = drive(cfg, 80, state=state, start=10)
    modes = [o.mode for o in outs]
    assert modes[:40] == [Mode.ACC] * 40
    assert outs[0].reason is Reason.DWELL
    assert modes[40:] == [Mode.CACC] * 40


def test_rule_baseline_holds_after_a_report_and_none_never_switches() -> None:
    rule = CycleConfig(policy=PolicyConfig(defender=DefenderKind.RULE, rule_hold_s=0.3))
    state, outs = drive(rule, 5, scorer=Always())
    assert outs[-1].mode is Mode.ACC and outs[-1].p_acc == 1.0
    _, outs = drive(rule, 40, state=state, start=5)
    modes = [o.mode for o in outs]
    assert modes[:29] == [Mode.ACC] * 29 and modes[-1] is Mode.CACC
    none = CycleConfig(policy=PolicyConfig(defender=DefenderKind.NONE))
    _, outs = drive(none, 20, scorer=Always())
    assert all(o.mode is Mode.CACC for o in outs)


def test_config_errors_name_the_field() -> None:
    with pytest.raises(ConfigError, match="threshold"):
        PolicyConfig(threshold=2.0)
    from onboard.core.config import ValidityConfig

    with pytest.raises(ConfigError, match="beacon_timeout_intervals"):
        ValidityConfig(beacon_timeout_intervals=0.5)
    with pytest.raises(ConfigError, match="beacon_interval_s"):
        ValidityConfig(beacon_interval_s=0.0)
    with pytest.raises(ConfigError, match="vehicle_id"):
        CycleConfig(vehicle_id=2)
    with pytest.raises(ConfigError, match="tpr"):
        from onboard.core.config import DetectorRates

        DetectorRates(tpr=1.2)


def test_a_noisy_first_radar_reading_does_not_start_the_game_in_acc() -> None:
    """Start-up: one reading 0.3 m too close must not hold the filtered error above
    eps_max for a second (the filter starts as a running mean and is trusted after tau)."""
    cfg = CycleConfig(payoffs=PayoffConfig(alpha_m=30.0), policy=PolicyConfig(seed=3))
    gaps = [1.7] + [2.0] * 299
    _, outs = drive(cfg, 300, lambda k: inputs(k, gap_m=gaps[k]))
    assert all(o.mode is Mode.CACC for o in outs)
    assert all(o.beta_s == -25.0 for o in outs[:100])  # not yet trusted: as no error
    assert abs(outs[5].eps_filt_m) < 0.06  # the running mean of 6 readings, not 0.3


def test_the_spacing_filter_restarts_after_a_radar_gap() -> None:
    """A reading after a gap longer than the radar timeout starts the filter afresh (and
    its warm-up) instead of jumping the old estimate by a time-weighted step."""
    cfg = CycleConfig()
    state, _ = drive(cfg, 200, lambda k: inputs(k, gap_m=2.0))
    assert state.eps_samples == 200
    late = inputs(260, gap_m=1.5)
    state, out = step(state, late, cfg, Silent())
    assert state.eps_samples == 1 and out.eps_filt_m == pytest.approx(0.5)
    assert out.beta_s == -25.0  # not trusted until warmed up again


def test_ego_has_a_time_out_of_its_own() -> None:
    """Ego samples every 0.1 s beside a radar every cycle: a fault under the default ego
    time-out (0.05 s), fine once ego_timeout_s allows for its rate; the radar's is unmoved."""

    def slow_ego(k: int) -> CycleInputs:
        base = inputs(k)
        return base._replace(ego=base.ego if k % 10 == 0 else None)

    _, outs = drive(CycleConfig(), 200, slow_ego)
    assert any(o.mode is Mode.FAULT and o.reason is Reason.EGO_INVALID for o in outs[100:])
    tolerant = CycleConfig(validity=ValidityConfig(ego_timeout_s=0.15))
    _, outs = drive(tolerant, 200, slow_ego)
    assert all(o.mode is Mode.CACC for o in outs[50:])
    # and a radar at the same slow rate still faults: the two time-outs are separate
    _, outs = drive(tolerant, 200, lambda k: inputs(k)._replace(
        radar=inputs(k).radar if k % 10 == 0 else None))
    assert any(o.mode is Mode.FAULT and o.reason is Reason.RADAR_INVALID for o in outs[100:])


class NaNScorer:
    def score(self, features: Features, cycle: int):
        from onboard.core.detector import DetectorOutput

        return DetectorOutput(float("nan"), False)


def test_the_output_guard_is_the_cores_last_stage() -> None:
    """A scorer that returns NaN: what leaves the core is FAULT with OUTPUT_GUARD, and the
    command carries only values the bus can hold; so the simulator drives the same."""
    _, outs = drive(CycleConfig(), 30, scorer=NaNScorer())
    guarded = [o for o in outs if o.features is not None]
    assert guarded and all(o.mode is Mode.FAULT and o.reason & Reason.OUTPUT_GUARD
                           for o in guarded)
    assert all(o.command.mode is o.mode and 0.0 <= o.command.score <= 1.0 for o in outs)


def test_fallback_dcacc_says_dcacc_where_acc_would_be_and_the_frame_carries_it() -> None:
    from onboard.core.config import Fallback
    from onboard.runtime.can_codec import MODE, CanCodec

    acc = CycleConfig(policy=PolicyConfig(defender=DefenderKind.RULE))
    dcacc = CycleConfig(policy=PolicyConfig(defender=DefenderKind.RULE,
                                            fallback=Fallback.DCACC))
    _, outs_acc = drive(acc, 30, scorer=Always())
    _, outs_dcacc = drive(dcacc, 30, scorer=Always())
    assert [o.mode for o in outs_acc[5:]] == [Mode.ACC] * 25
    assert [o.mode for o in outs_dcacc[5:]] == [Mode.DCACC] * 25
    assert outs_dcacc[-1].reason == outs_acc[-1].reason == Reason.POLICY
    # beacon loss: the fail-safe falls back the same way; a radar fault is still FAULT
    state, _ = drive(dcacc, 20)
    state, lost = drive(dcacc, 10, lambda k: inputs(k, beacons=()), state=state, start=20)
    assert lost[-1].mode is Mode.DCACC and lost[-1].reason & Reason.BEACON_LOSS
    codec = CanCodec()
    frame = codec.encode(MODE, {"mode": int(Mode.DCACC), "reason": int(Reason.POLICY),
                                "p_acc": 1.0, "score": 1.0, "p_attack": 0.0, "checks": 0,
                                "checks_ext": 0}, 0)
    assert codec.decode(codec.ids.mode, frame).values["mode"] == int(Mode.DCACC)
