"""The daemon's own account of itself: mode changes with their reasons (rate-limited) and
streams that go quiet for a second and come back, on recorded inputs through the tick."""

from __future__ import annotations

import logging

import pytest

from onboard.core.config import CycleConfig
from onboard.core.detector import NO_REPORT
from onboard.core.messages import Beacon, CycleInputs, EgoSample, RadarSample
from onboard.runtime.monitor import MODE_LINES_PER_S, Monitor
from onboard.runtime.tick import Cycle, RecordedEdges

DT = 0.01


class Silent:
    def score(self, features: object, cycle: int) -> object:
        return NO_REPORT


def _inputs(k: int, beacons: bool = True, sensors: bool = True) -> CycleInputs:
    t = k * DT
    sent = (Beacon(2, k + 1, t, 100.0, 25.0, 0.0), Beacon(1, k + 1, t, 200.0, 25.0, 0.0))
    return CycleInputs(t, sent if beacons else (),
                       RadarSample(2.0, 0.0, True, t) if sensors else None,
                       EgoSample(25.0, 0.0, t) if sensors else None)


def _run(rows: list[CycleInputs]) -> None:
    edges = RecordedEdges(rows)
    cycle = Cycle(CycleConfig(), Silent(), edges, 0.0)
    monitor = Monitor(0.0, ["platoon/1/v2v/1", "platoon/1/v2v/2"], "vehicle3")
    for _ in rows:
        now = edges.now_s()
        out = cycle.tick(now)
        monitor(cycle.state, out, now)


def _messages(caplog: pytest.LogCaptureFixture) -> list[str]:
    return [r.getMessage() for r in caplog.records]


def test_mode_changes_and_a_quiet_stream_coming_back(caplog: pytest.LogCaptureFixture) -> None:
    rows = [_inputs(k) for k in range(100)]
    rows += [_inputs(k, beacons=False) for k in range(100, 250)]  # 1.5 s without beacons
    rows += [_inputs(k) for k in range(250, 300)]
    with caplog.at_level(logging.INFO):
        _run(rows)
    said = _messages(caplog)
    assert said[0] == "mode start -> CACC (no reason: all inputs fine)"
    assert "mode CACC -> ACC (BEACON_LOSS)" in said
    assert any(m.startswith("no beacon (on platoon/1/v2v/1, platoon/1/v2v/2) for 1 s")
               for m in said)
    assert any(m.startswith("beacon arriving again, after 1.") for m in said)
    assert "mode ACC -> CACC (no reason: all inputs fine)" in said


def test_chattering_is_rate_limited(caplog: pytest.LogCaptureFixture) -> None:
    """Beacons gone for 0.12 s out of every 0.14 s for two seconds: the mode flips ~14 times
    a second; at most MODE_LINES_PER_S lines a second say so, and the rest are counted."""
    rows = [_inputs(k) for k in range(100)]
    rows += [_inputs(k, beacons=k % 14 >= 12) for k in range(100, 300)]
    rows += [_inputs(k) for k in range(300, 420)]
    with caplog.at_level(logging.INFO):
        _run(rows)
    said = _messages(caplog)
    lines = [m for m in said if m.startswith("mode ")]
    assert len(lines) <= 3 * MODE_LINES_PER_S
    assert any("more mode changes in the last second" in m for m in said)
