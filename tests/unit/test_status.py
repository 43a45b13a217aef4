"""GUARD_STATUS tells the truth: each flag from the state it names (the streams' own
validity and freshness), not from the mode's reason; a table over the input states."""

from __future__ import annotations

import itertools

import pytest

from onboard.core.config import CycleConfig
from onboard.core.detector import NO_REPORT
from onboard.core.messages import Beacon, CycleInputs, EgoSample, RadarSample
from onboard.runtime.tick import Cycle, RecordedEdges

DT = 0.01
STATES = {"STARTING": 0, "RUNNING": 1, "DEGRADED": 2, "STOPPING": 3}


class Silent:
    def score(self, features: object, cycle: int) -> object:
        return NO_REPORT


def _inputs(k: int, radar: bool, ego: bool, beacons: bool) -> CycleInputs:
    t = k * DT
    sent = (Beacon(2, k + 1, t, 100.0, 25.0, 0.0), Beacon(1, k + 1, t, 200.0, 25.0, 0.0))
    return CycleInputs(t, sent if beacons else (),
                       RadarSample(2.0, 0.0, True, t) if radar else None,
                       EgoSample(25.0, 0.0, t) if ego else None)


def _status_after(rows: list[CycleInputs]) -> dict[str, float]:
    edges = RecordedEdges(rows)
    cycle = Cycle(CycleConfig(), Silent(), edges, 0.0, status_every=1)
    for _ in rows:
        cycle.tick(edges.now_s())
    return edges.statuses[-1]


@pytest.mark.parametrize(("radar", "ego", "beacons"),
                         list(itertools.product((True, False), repeat=3)))
def test_every_flag_follows_its_stream(radar: bool, ego: bool, beacons: bool) -> None:
    """One second with everything, then one second in the tested state (each stream that
    stops stops for longer than its time-out)."""
    rows = [_inputs(k, True, True, True) for k in range(100)]
    rows += [_inputs(k, radar, ego, beacons) for k in range(100, 200)]
    status = _status_after(rows)
    assert status["radar_valid"] == int(radar)
    assert status["beacons_fresh"] == int(beacons)
    everything = radar and ego and beacons
    assert status["state"] == STATES["RUNNING" if everything else "DEGRADED"]
    assert status["model_loaded"] == 1


def test_no_beacon_ever_is_not_fresh() -> None:
    """The case found: sensors fine, no beacon ever received; the old frame said fresh."""
    status = _status_after([_inputs(k, True, True, False) for k in range(100)])
    assert status["beacons_fresh"] == 0 and status["radar_valid"] == 1
    assert status["state"] == STATES["DEGRADED"]


def test_nothing_yet_is_starting() -> None:
    status = _status_after([_inputs(k, False, False, True) for k in range(50)])
    assert status["state"] == STATES["STARTING"]
    assert status["radar_valid"] == 0 and status["beacons_fresh"] == 1


def test_a_radar_fault_flag_is_the_radar_not_the_mode() -> None:
    """Radar reporting its own fault while ego and beacons are fine: radar_valid 0."""
    rows = [_inputs(k, True, True, True) for k in range(100)]
    rows += [row._replace(radar=row.radar._replace(sensor_ok=False))
             for row in (_inputs(k, True, True, True) for k in range(100, 120))]
    status = _status_after(rows)
    assert status["radar_valid"] == 0 and status["beacons_fresh"] == 1


def test_nothing_ever_received_says_so() -> None:
    """The case the review found: a daemon alone, nothing arriving. The mode is FAULT (its
    reason RADAR_INVALID), and the beacons are not fresh either."""
    status = _status_after([CycleInputs(k * DT, (), None, None) for k in range(30)])
    assert status["beacons_fresh"] == 0 and status["radar_valid"] == 0
    assert status["state"] == STATES["STARTING"]
