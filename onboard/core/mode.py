"""The mode state machine: CACC, ACC and the fault state, with fail-safe overrides.

Priority, highest first:
1. radar invalid (stale, out of range, sensor fault) or ego state invalid -> FAULT, and the
   fault state is left only after the inputs stay valid for ``fault_recovery_s``;
2. no fresh beacon from predecessor or leader -> ACC (CACC has nothing to follow);
3. the decision policy wants ACC -> ACC;
4. in ACC for less than the minimum dwell -> ACC;
5. out of CACC after having been in it, and the beacons fresh for less than the link
   hold time or the policy content for less than the return hold time -> ACC
   (hysteresis: a return to CACC waits until the link and the guard have been healthy
   that long, so a flickering link or a hesitant policy does not chatter; joining the
   first time does not wait);
6. otherwise CACC.
"""

from __future__ import annotations

from typing import NamedTuple

from onboard.core.messages import Mode, Reason


class ModeState(NamedTuple):
    mode: Mode
    since_s: float  # when the current mode was entered
    sensors_valid_since_s: float | None  # start of the current run of valid radar + ego
    was_valid: bool = False  # the inputs have been valid at least once since start-up
    link_since_s: float | None = None  # start of the current run of fresh beacons
    wished_s: float | None = None  # the last cycle the policy wanted ACC (None: never)
    joined: bool = False  # in CACC at least once: leaving it since is a return's to make


class ModeInputs(NamedTuple):
    now_s: float
    sensors_valid: bool
    beacons_fresh: bool
    policy_wants_acc: bool


def next_mode(state: ModeState, inputs: ModeInputs, dwell_s: float, recovery_s: float,
              return_hold_s: float = 0.0, link_hold_s: float = 0.0
              ) -> tuple[ModeState, Reason]:
    now = inputs.now_s
    valid_since = state.sensors_valid_since_s
    link_since = state.link_since_s
    if not inputs.beacons_fresh:
        link_since = None
    elif link_since is None:
        link_since = now
    wished = now if inputs.policy_wants_acc else state.wished_s
    if not inputs.sensors_valid:
        valid_since = None
    elif valid_since is None:
        valid_since = now

    # Start-up (no valid input seen yet) leaves FAULT on the first valid cycle; a fault
    # that interrupted valid inputs needs them valid for ``recovery_s`` (hysteresis).
    recovered = valid_since is not None and (
        state.mode is not Mode.FAULT or not state.was_valid or now - valid_since >= recovery_s)
    if not recovered:
        mode, reason = Mode.FAULT, Reason.RADAR_INVALID
    elif not inputs.beacons_fresh:
        mode, reason = Mode.ACC, Reason.BEACON_LOSS
    elif inputs.policy_wants_acc:
        mode, reason = Mode.ACC, Reason.POLICY
    elif state.mode is Mode.ACC and now - state.since_s < dwell_s:
        mode, reason = Mode.ACC, Reason.DWELL
    elif (state.mode is not Mode.CACC and state.joined
          and ((link_hold_s > 0.0 and (link_since is None or now - link_since < link_hold_s))
               or (return_hold_s > 0.0 and wished is not None
                   and now - wished < return_hold_s))):
        mode, reason = Mode.ACC, Reason.RETURN_HOLD
    else:
        mode, reason = Mode.CACC, Reason.NONE

    since = state.since_s if mode is state.mode else now
    return _new(ModeState, (mode, since, valid_since, state.was_valid or recovered,
                            link_since, wished, state.joined or mode is Mode.CACC)), reason


_new = tuple.__new__  # the NamedTuple without its Python-level __new__ (every cycle)
