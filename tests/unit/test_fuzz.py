"""Fuzzing the daemon's input boundaries (hypothesis, seeded): CAN frames and beacons of
every hostile class beside the genuine inputs, plus arbitrary bytes. The properties: the
cycle never raises; every refused input is counted, by the very reason it must get; the
state the mode frame is built from only ever holds genuine inputs; every mode frame encodes
within the DBC; no cycle is over its 10 ms because of its input. The long run (a million of
each) is ``python bench/fuzz_long.py``."""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from onboard.core.config import CycleConfig
from onboard.runtime.onnx_scorer import OnnxScorer
from onboard.runtime.resources import model_path
from tests.support.fuzz_rig import (
    BEACON_CLASSES,
    FRAME_CLASSES,
    VALUE_CLASSES,
    FuzzRig,
    run_fuzz,
)

SCORER = OnnxScorer(model_path(), CycleConfig().window)

cycle_inputs = st.tuples(
    st.lists(st.sampled_from(FRAME_CLASSES), max_size=12),
    st.lists(st.sampled_from(BEACON_CLASSES), max_size=12),
    st.lists(st.tuples(st.integers(0, 0x7FF), st.binary(max_size=8)), max_size=4),
    st.lists(st.binary(max_size=80), max_size=4))


@settings(derandomize=True, max_examples=60, deadline=None, database=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, 2**16), st.lists(cycle_inputs, min_size=1, max_size=40))
def test_every_hostile_input_is_refused_by_its_reason(seed: int, cycles: list) -> None:
    rig = FuzzRig(seed, SCORER)
    try:
        for _ in range(5):  # honest start-up: the core gets to CACC and runs the detector
            rig.cycle([], [])
        for frames, beacons, raw_frames, raw_payloads in cycles:
            rig.cycle(frames, beacons, raw_frames, raw_payloads)
        report = rig.finish()
    finally:
        rig.close()
    assert report.mismatched == {}, report.mismatched
    assert report.bad_state == [] and report.bad_frames == []
    assert report.mode_frames == report.cycles  # one mode frame a cycle, read back off the bus
    assert report.over_budget_input == 0


def test_seeded_long_run_in_small() -> None:
    """The long-run mode, 20,000 hostile frames and beacons (every class, floods included)."""
    report = run_fuzz(seed=0, frames=20_000, beacons=20_000)
    assert report.frames >= 20_000 and report.beacons >= 20_000
    assert report.mismatched == {}, report.mismatched
    assert report.bad_state == [] and report.bad_frames == []
    assert report.over_budget_input == 0
    assert set(report.counted) >= {"CAN_UNKNOWN_ID", "CAN_BAD_LENGTH", "CAN_BAD_CHECKSUM",
                                   "CAN_COUNTER_JUMP", "CAN_FOREIGN_OWN_ID",
                                   "RADAR_OUT_OF_RANGE", "RADAR_SENSOR_FAULT",
                                   "EGO_OUT_OF_RANGE", "BEACON_MALFORMED",
                                   "BEACON_UNAUTHENTICATED", "BEACON_NOT_FINITE",
                                   "BEACON_OUT_OF_RANGE", "BEACON_REPLAYED", "BEACON_STALE",
                                   "BEACON_FROM_FUTURE", "BEACON_UNKNOWN_SENDER"}


@pytest.mark.parametrize("kind", FRAME_CLASSES)
def test_each_frame_class_alone(kind: str) -> None:
    rig = FuzzRig(7, SCORER)
    try:
        for _ in range(4):
            rig.cycle([], [])
        for _ in range(10):
            rig.cycle([kind], [])
        report = rig.finish()
    finally:
        rig.close()
    assert report.mismatched == {} and report.bad_state == []
    assert sum(report.expected.values()) >= (3 if kind in VALUE_CLASSES else 10)
