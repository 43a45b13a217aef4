"""The cycle core: ``step(state, inputs, config, scorer) -> (state, outputs)``.

Pure: every input, the time included, is an argument, and the randomness is a function of
(seed, cycle). The virtual-time simulator, replay and the live daemon all call this.

validated inputs -> features -> detector -> payoffs (eq. 2-6) -> game -> policy -> mode
-> output guard
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

from onboard.core.checks import (
    EMPTY_CHECKS,
    RADAR_ACCEL_GAP_S,
    CheckState,
    RadarAccel,
    check_beacon_track,
    failed_checks,
    radar_accel_residual,
    radar_accel_step,
    radar_accel_z,
    radar_gap_z,
    radar_speed_z,
)
from onboard.core.config import (
    CycleConfig,
    DefenderKind,
    Fallback,
    SpacingEstimator,
    ValidityConfig,
)
from onboard.core.detector import NO_REPORT, DetectorOutput, Scorer
from onboard.core.features import (
    EMPTY_WINDOW,
    Features,
    WindowState,
    claimed_gap_m,
    make_features,
    speed_residual_mps,
    update_window,
    window_mean_mps,
)
from onboard.core.game import Profile
from onboard.core.guard import ModeCommand, guard
from onboard.core.messages import (
    N_REJECT_REASONS,
    Beacon,
    CycleInputs,
    EgoSample,
    Mode,
    RadarSample,
    Reason,
    Reject,
    leads_split,
)
from onboard.core.mode import ModeInputs, ModeState, next_mode
from onboard.core.payoffs import beta_s, solve_paper_cached
from onboard.core.policy import wants_acc
from onboard.core.spacing import (
    GapTrack,
    filter_step,
    policy_gap_m,
    significant_error_m,
    spacing_error_m,
    track_step,
    warmed_up,
)
from onboard.core.validity import check_beacon, check_ego, check_radar


class CycleState(NamedTuple):
    cycle: int
    pred: Beacon | None  # newest accepted beacon of the predecessor
    leader: Beacon | None
    radar: RadarSample | None  # newest valid radar sample
    ego: EgoSample | None
    eps_filt_m: float | None  # filtered spacing error
    last_report_s: float | None  # the detector's last report (for the rule baseline)
    mode: ModeState
    rejects: tuple[int, ...]  # cumulative, indexed by Reject
    window: WindowState = EMPTY_WINDOW  # the detector's window over the radar cross-check
    eps_samples: int = 0  # radar samples the spacing filter has taken in
    checks: CheckState = EMPTY_CHECKS  # the plausibility checks of the predecessor's track
    radar_accel: RadarAccel | None = None  # the acceleration-against-radar check
    # the kalman estimator's gap and relative speed, and their covariance (the spacing
    # error's variance is the gap's, p_gg)
    track: GapTrack | None = None


class CycleOutputs(NamedTuple):
    mode: Mode  # as guarded: what the vehicle drives
    reason: Reason
    p_acc: float  # the probability of ACC the decision came from
    profile: Profile | None  # the selected equilibrium (game defender only)
    beta_s: float | None
    eps_filt_m: float | None
    detection: DetectorOutput
    rejected: tuple[Reject, ...]  # what this cycle refused
    features: Features | None  # what the detector scored this cycle (None: nothing to score)
    command: ModeCommand  # the guarded outputs, as the mode frame carries them


def initial_state(now_s: float = 0.0) -> CycleState:
    return CycleState(0, None, None, None, None, None, None,
                      ModeState(Mode.FAULT, now_s, None), (0,) * N_REJECT_REASONS)


def _count(rejects: tuple[int, ...], reasons: list[Reject]) -> tuple[int, ...]:
    if not reasons:
        return rejects
    counts = list(rejects)
    for reason in reasons:
        counts[reason] += 1
    return tuple(counts)


def _accept_beacons(state: CycleState, inputs: CycleInputs, cfg: CycleConfig,
                    rejected: list[Reject]
                    ) -> tuple[Beacon | None, Beacon | None, CheckState]:
    pred, leader, checks = state.pred, state.leader, state.checks
    for beacon in inputs.beacons:
        if beacon.sender_id == cfg.predecessor_id:
            last = pred
        elif beacon.sender_id == cfg.leader_id:
            last = leader
        else:
            rejected.append(Reject.BEACON_UNKNOWN_SENDER)
            continue
        reason = check_beacon(beacon, inputs.now_s, last, cfg.validity)
        if reason is not None:
            rejected.append(reason)
            continue
        if beacon.sender_id == cfg.predecessor_id:
            pred = beacon
            checks = check_beacon_track(checks, beacon, cfg.validity.beacon_interval_s,
                                        cfg.checks)
        if beacon.sender_id == cfg.leader_id:  # a leader that is also the predecessor
            leader = beacon
    return pred, leader, checks


# Stage marks for an optional probe (the daemon's timer): the core itself reads no clock.
STAGE_FEATURES, STAGE_DETECT, STAGE_SOLVE = 1, 2, 3


class _Spacing(NamedTuple):
    radar: RadarSample | None
    eps_filt_m: float | None
    eps_samples: int
    track: GapTrack | None


def _take_radar(state: CycleState, inputs: CycleInputs, cfg: CycleConfig,
                rejected: list[Reject], ego: EgoSample | None) -> _Spacing:
    """The newest valid radar sample and the spacing error it updates: filtered
    exponentially (the paper's world), or the Kalman filter's gap and relative speed and the
    error's variance. Under a time-gap policy the desired gap needs the ego speed: without a
    valid ego sample the estimate is held, not updated against a guessed speed."""
    radar, eps_filt, eps_samples = state.radar, state.eps_filt_m, state.eps_samples
    track = state.track
    held = _new_tuple(_Spacing, (radar, eps_filt, eps_samples, track))
    if inputs.radar is None:
        return held
    reason = check_radar(inputs.radar, cfg.validity)
    if reason is not None:
        rejected.append(reason)
        return held
    if radar is None or inputs.radar.t_s - radar.t_s > cfg.validity.radar_timeout_s:
        eps_filt, eps_samples, track = None, 0, None  # after a gap the old one is stale
    spacing = cfg.spacing
    if spacing.time_gap_s > 0.0 and ego is None:
        return _new_tuple(_Spacing, (inputs.radar, eps_filt, eps_samples, track))
    v_mps = 0.0 if ego is None else ego.speed_mps  # no ego sample: a constant gap's policy
    desired = policy_gap_m(spacing.desired_gap_m, spacing.time_gap_s, v_mps)
    if spacing.estimator is SpacingEstimator.KALMAN:
        track = track_step(track, inputs.radar.gap_m, inputs.radar.rel_speed_mps,
                           inputs.radar.t_s, 0.0 if ego is None else ego.accel_mps2,
                           spacing.radar_gap_sd_m, spacing.radar_rel_sd_mps,
                           spacing.accel_sd_mps2)
        return _new_tuple(_Spacing, (inputs.radar, spacing_error_m(desired, track.gap_m),
                                     eps_samples + 1, track))
    raw = spacing_error_m(desired, inputs.radar.gap_m)
    # each sample weighs one period: samples that arrive bunched after a delay carry no
    # more information than samples on time
    eps_filt = filter_step(eps_filt, raw, cfg.period_s, spacing.filter_tau_s, eps_samples)
    return _new_tuple(_Spacing, (inputs.radar, eps_filt, eps_samples + 1, track))


def _take_ego(state: CycleState, inputs: CycleInputs, cfg: CycleConfig,
              rejected: list[Reject]) -> EgoSample | None:
    if inputs.ego is None:
        return state.ego
    reason = check_ego(inputs.ego, cfg.validity)
    if reason is not None:
        rejected.append(reason)
        return state.ego
    return inputs.ego


def _solve(eps_filt: float | None, eps_samples: int, radar_ok: bool, cfg: CycleConfig,
           track: GapTrack | None = None, ego: EgoSample | None = None
           ) -> tuple[float | None, Profile | None]:
    """bs of eq. 6 and, for the game defender, the selected equilibrium."""
    if eps_filt is None or not radar_ok:
        return None, None
    spacing = cfg.spacing
    eps_var_m2 = 0.0 if track is None else track.p_gg
    if spacing.reference_gap_m > 0.0:  # the error as a part of the desired gap
        scale = spacing.reference_gap_m / policy_gap_m(
            spacing.desired_gap_m, spacing.time_gap_s, 0.0 if ego is None else ego.speed_mps)
        eps_filt, eps_var_m2 = eps_filt * scale, eps_var_m2 * scale * scale
    # Until the filter has one time constant of samples the spacing error is not yet known:
    # bs is as with no error (-kc), so only a detector report can lead to ACC. The Kalman
    # estimate carries its own uncertainty: eq. 6 judges its significant part at once.
    if spacing.estimator is SpacingEstimator.KALMAN:
        bs = beta_s(significant_error_m(eps_filt, eps_var_m2, spacing.significance_z),
                    cfg.payoffs)
    elif warmed_up(eps_samples, spacing.filter_tau_s, cfg.period_s):
        bs = beta_s(eps_filt, cfg.payoffs)
    else:
        bs = -cfg.payoffs.k_c
    if cfg.policy.defender is not DefenderKind.GAME:
        return bs, None
    u = cfg.payoffs
    return bs, solve_paper_cached(u.alpha_d, u.alpha_f, u.alpha_m, u.beta_t, bs,
                                  cfg.rates.tpr, cfg.rates.fpr)


class InputHealth(NamedTuple):
    """Whether each input stream is valid and fresh at a given time (what the status frame's
    flags report, and what the mode machine's fail-safes act on)."""

    radar_valid: bool
    ego_valid: bool
    beacons_fresh: bool  # both the predecessor's and the leader's


def _health(pred: Beacon | None, leader: Beacon | None, radar: RadarSample | None,
            ego: EgoSample | None, now: float, validity: ValidityConfig) -> InputHealth:
    return _new_tuple(InputHealth, (
        radar is not None and now - radar.t_s <= validity.radar_timeout_s,
        ego is not None and now - ego.t_s <= validity.ego_timeout_s,
        pred is not None and leader is not None
        and now - pred.sent_s <= validity.beacon_timeout_s
        and now - leader.sent_s <= validity.beacon_timeout_s))


def string_leader(pred: Beacon | None, leader: Beacon | None) -> Beacon | None:
    """The leader of the string the vehicle is in: the platoon's, or, where the
    predecessor's beacon says it leads a split (:func:`onboard.core.messages.leads_split`),
    the predecessor, as the vehicle's controller then follows it. The guard judges the
    leader's freshness and the detector's leader features by it."""
    return pred if pred is not None and leads_split(pred) else leader


def input_health(state: CycleState, now_s: float, cfg: CycleConfig) -> InputHealth:
    """The streams' health in a state, judged at ``now_s``, by the same rules as ``step``."""
    return _health(state.pred, string_leader(state.pred, state.leader), state.radar,
                   state.ego, now_s, cfg.validity)


_new_tuple = tuple.__new__


def step(state: CycleState, inputs: CycleInputs, cfg: CycleConfig, scorer: Scorer,
         probe: Callable[[int], None] | None = None) -> tuple[CycleState, CycleOutputs]:
    """One 10 ms cycle of the guard, the same in the daemon, the simulator and replay.

    Takes the state the previous cycle returned (``initial_state`` at start), this cycle's
    inputs (``now_s``, every beacon and the newest radar and ego samples drained since the
    last cycle, and what the I/O edges already refused), the configuration and the
    detector. Each beacon and sample is checked (range, freshness, order, replay) and a
    refused one is counted by reason in ``outputs.rejected``, never raised; the valid ones
    update the held beacons, the filtered spacing error (against the law's spacing policy,
    ``cfg.spacing``), the detector's window and its report; eq. 2-6 and the game give P(acc)
    given r and nr; the policy and the mode machine (fail-safes first: stale beacons ACC,
    invalid sensors FAULT) give the mode; the output guard replaces anything non-finite or
    out of range. Returns the next state and the outputs, whose ``command`` is what goes on
    the bus. Pure: no clock, no I/O, no global state; randomness is a function of (policy
    seed, cycle). ``probe``, where given, is called with each stage's id as it ends (the
    daemon's stage timing). Assumes cycles in time order, one per period."""
    now = inputs.now_s
    validity = cfg.validity
    rejected: list[Reject] = list(inputs.edge_rejects)

    pred, leader, checks = _accept_beacons(state, inputs, cfg, rejected)
    ego = _take_ego(state, inputs, cfg, rejected)
    radar, eps_filt, eps_samples, track = _take_radar(state, inputs, cfg, rejected, ego)
    lead = string_leader(pred, leader)  # behind a split, the predecessor

    radar_ok, ego_ok, beacons_fresh = _health(pred, lead, radar, ego, now, validity)
    radar_accel = state.radar_accel
    if radar_ok and ego_ok and pred is not None and radar is inputs.radar:
        assert radar is not None and ego is not None  # a new valid radar sample
        radar_accel = radar_accel_step(radar_accel, radar, ego.accel_mps2, pred.accel_mps2,
                                       cfg.checks, max(RADAR_ACCEL_GAP_S,
                                                       validity.radar_timeout_s))

    detection = NO_REPORT
    features: Features | None = None
    window = state.window
    if beacons_fresh and radar_ok and ego_ok:
        assert pred is not None and lead is not None and radar is not None and ego is not None
        # the predecessor's claimed speed carried forward to now by its claimed
        # acceleration: at 10 Hz a beacon is up to 0.1 s old when the radar is read
        age = now - pred.sent_s
        residual = speed_residual_mps(pred, radar, ego, age)
        gap = claimed_gap_m(pred, ego, cfg.checks.vehicle_length_m, age)
        accel_residual = radar_accel_residual(radar_accel, cfg.checks)
        z_accel = radar_accel_z(accel_residual, cfg.checks)
        # no ego position: the gap terms are not known (0 as features, its CUSUM held)
        gap_residual = None if gap is None else gap - radar.gap_m
        window = update_window(window, residual, pred.seq, cfg.window, gap_residual,
                               accel_residual)
        mean = window_mean_mps(window)
        zs = (*checks.z, radar_speed_z(mean, len(window.residuals), cfg.window.samples,
                                       cfg.checks),
              0.0 if gap_residual is None else radar_gap_z(gap_residual, cfg.checks,
                                                           pred.position_conf_m),
              checks.kalman_z, z_accel)
        features = make_features(
            pred, lead, ego, residual, window, mean,
            0.0 if gap is None else gap - policy_gap_m(
                cfg.spacing.desired_gap_m, cfg.spacing.time_gap_s, ego.speed_mps),
            0.0 if gap_residual is None else gap_residual,
            0.0 if accel_residual is None else accel_residual, zs)
        if probe is not None:
            probe(STAGE_FEATURES)
        detection = scorer.score(features, state.cycle)
    else:
        window = EMPTY_WINDOW  # a gap in the inputs starts the window afresh
        if probe is not None:
            probe(STAGE_FEATURES)
    if probe is not None:
        probe(STAGE_DETECT)
    last_report_s = now if detection.report else state.last_report_s

    bs, profile = _solve(eps_filt, eps_samples, radar_ok, cfg, track, ego)
    if probe is not None:
        probe(STAGE_SOLVE)
    policy = cfg.policy
    wish, p_acc = False, 0.0
    if policy.defender is not DefenderKind.GAME or profile is not None:
        wish, p_acc = wants_acc(policy, detection.report, profile, now, last_report_s,
                                state.cycle)

    mode_state, reason = next_mode(
        state.mode, _new_tuple(ModeInputs, (now, radar_ok and ego_ok, beacons_fresh, wish)),
        policy.acc_dwell_s, validity.fault_recovery_s, policy.return_hold_s,
        policy.link_hold_s)
    if mode_state.mode is Mode.FAULT and radar_ok and not ego_ok:
        reason = Reason.EGO_INVALID

    # tuple.__new__: the NamedTuples without their Python-level __new__ (every cycle)
    new_state = _new_tuple(CycleState, (state.cycle + 1, pred, leader, radar, ego, eps_filt,
                                        last_report_s, mode_state,
                                        _count(state.rejects, rejected), window, eps_samples,
                                        checks, radar_accel, track))
    mode = mode_state.mode
    if mode is Mode.ACC and policy.fallback is Fallback.DCACC:
        mode = Mode.DCACC  # the same decision, driven on the radar's degraded CACC
    command = guard(mode, reason, p_acc, detection.score,
                    0.0 if profile is None else float(profile.p_attack),
                    0 if features is None else failed_checks(features))
    outputs = _new_tuple(CycleOutputs, (command.mode, command.reason, p_acc, profile, bs,
                                        eps_filt, detection, tuple(rejected), features,
                                        command))
    return new_state, outputs
