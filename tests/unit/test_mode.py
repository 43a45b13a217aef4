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
