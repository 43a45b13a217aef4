"""The mode state machine, table-driven."""

from __future__ import annotations

import pytest

from onboard.core.messages import Mode, Reason
from onboard.core.mode import ModeInputs, ModeState, next_mode

DWELL_S = 1.0
RECOVERY_S = 0.2
NOW = 10.0

# (name, mode, since_s, valid_since_s, was_valid, sensors_valid, beacons_fresh, wants_acc,
#  expected mode, expected reason)
TABLE = [
    ("cacc stays cacc", Mode.CACC, 0.0, 0.0, True, True, True, False, Mode.CACC, Reason.NONE),
    ("policy asks acc", Mode.CACC, 0.0, 0.0, True, True, True, True, Mode.ACC, Reason.POLICY),
    ("beacon loss forces acc", Mode.CACC, 0.0, 0.0, True, True, False, False, Mode.ACC,
     Reason.BEACON_LOSS),
    ("beacon loss beats policy", Mode.CACC, 0.0, 0.0, True, True, False, True, Mode.ACC,
     Reason.BEACON_LOSS),
    ("radar loss -> fault", Mode.CACC, 0.0, 0.0, True, False, True, False, Mode.FAULT,
     Reason.RADAR_INVALID),
    ("radar loss beats beacon loss", Mode.ACC, 0.0, 0.0, True, False, False, True, Mode.FAULT,
     Reason.RADAR_INVALID),
    ("acc within dwell stays", Mode.ACC, NOW - 0.5, 0.0, True, True, True, False, Mode.ACC,
     Reason.DWELL),
    ("acc after dwell returns", Mode.ACC, NOW - 1.5, 0.0, True, True, True, False, Mode.CACC,
     Reason.NONE),
    ("fault holds during recovery", Mode.FAULT, 0.0, NOW - 0.1, True, True, True, False,
     Mode.FAULT, Reason.RADAR_INVALID),
    ("fault leaves after recovery", Mode.FAULT, 0.0, NOW - 0.3, True, True, True, False,
     Mode.CACC, Reason.NONE),
    ("fault recovers into beacon loss", Mode.FAULT, 0.0, NOW - 0.3, True, True, False, False,
     Mode.ACC, Reason.BEACON_LOSS),
    ("start-up leaves fault at once", Mode.FAULT, 0.0, None, False, True, True, False,
     Mode.CACC, Reason.NONE),
    ("start-up with no inputs stays fault", Mode.FAULT, 0.0, None, False, False, True, False,
     Mode.FAULT, Reason.RADAR_INVALID),
    ("first valid cycle after a fault waits", Mode.FAULT, 0.0, None, True, True, True, False,
     Mode.FAULT, Reason.RADAR_INVALID),
]


@pytest.mark.parametrize("row", TABLE, ids=[r[0] for r in TABLE])
def test_mode_table(row: tuple) -> None:
    (_, mode, since, valid_since, was_valid, sensors_valid, fresh, wants, expect_mode,
     expect_reason) = row
    state = ModeState(mode, since, valid_since, was_valid)
    new, reason = next_mode(state, ModeInputs(NOW, sensors_valid, fresh, wants), DWELL_S,
                            RECOVERY_S)
    assert (new.mode, reason) == (expect_mode, expect_reason)
    assert new.since_s == (since if expect_mode is mode else NOW)
    if not sensors_valid:
        assert new.sensors_valid_since_s is None


def test_dwell_zero_returns_immediately() -> None:
    state = ModeState(Mode.ACC, NOW, 0.0, True)
    new, _ = next_mode(state, ModeInputs(NOW, True, True, False), 0.0, RECOVERY_S)
    assert new.mode is Mode.CACC


def _hold_run(steps: list[tuple[bool, bool]], hold_s: float, link_s: float = 0.0,
              dt_s: float = 0.01) -> list[tuple[Mode, Reason]]:
    """Cycles from CACC: each (beacons fresh, policy wants ACC), sensors valid."""
    state = ModeState(Mode.CACC, 0.0, 0.0, True, joined=True)
    out = []
    for k, (fresh, wants) in enumerate(steps):
        state, reason = next_mode(state, ModeInputs(k * dt_s, True, fresh, wants), 0.0,
                                  RECOVERY_S, hold_s, link_s)
        out.append((state.mode, reason))
    return out


def _back(out: list[tuple[Mode, Reason]]) -> int:
    return next(k for k, (m, _) in enumerate(out) if k > 0 and m is Mode.CACC)


def test_a_return_after_the_guard_waits_its_hold_time() -> None:
    """One cycle of policy ACC, then content: CACC again only after 2 s, held with
    RETURN_HOLD meanwhile; a loss of a cycle meanwhile needs only the link hold."""
    out = _hold_run([(True, True)] + [(True, False)] * 300, hold_s=2.0, link_s=0.3)
    assert out[0][0] is Mode.ACC
    assert {r for _, r in out[1:200]} == {Reason.RETURN_HOLD}
    assert _back(out) == 200  # 2 s after the wish at cycle 0
    out = _hold_run([(True, True)] + [(True, False)] * 150 + [(False, False)]
                    + [(True, False)] * 250, hold_s=2.0, link_s=0.3)
    assert _back(out) == 200  # the lost cycle 151 is 0.49 s before: the link hold is met


def test_a_return_after_a_loss_waits_its_link_hold() -> None:
    """A loss: back once the beacons have been fresh for the link hold (0.3 s), the return
    hold does not count (the policy never wished ACC); a relapse restarts it."""
    out = _hold_run([(False, False)] + [(True, False)] * 100, hold_s=2.0, link_s=0.3)
    assert out[0] == (Mode.ACC, Reason.BEACON_LOSS)
    assert {r for _, r in out[1:31]} == {Reason.RETURN_HOLD}
    assert _back(out) == 31  # fresh from cycle 1: 0.3 s later
    steps = [(False, False)] + [(True, False)] * 20 + [(False, False)] + [(True, False)] * 50
    assert _back(_hold_run(steps, hold_s=2.0, link_s=0.3)) == 22 + 30


def test_no_hold_is_the_papers_immediate_return() -> None:
    out = _hold_run([(True, True), (True, False)], hold_s=0.0)
    assert [m for m, _ in out] == [Mode.ACC, Mode.CACC]
    out = _hold_run([(False, False), (True, False)], hold_s=0.0)
    assert [m for m, _ in out] == [Mode.ACC, Mode.CACC]


def test_joining_the_first_time_does_not_wait() -> None:
    state = ModeState(Mode.FAULT, 0.0, None, False)
    state, _ = next_mode(state, ModeInputs(0.0, True, False, False), 0.0, RECOVERY_S, 2.0)
    assert state.mode is Mode.ACC  # no beacon yet
    state, reason = next_mode(state, ModeInputs(0.01, True, True, False), 0.0, RECOVERY_S, 2.0)
    assert (state.mode, reason) == (Mode.CACC, Reason.NONE)
    assert state.joined
