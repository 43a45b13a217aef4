"""The guard's topics from a daemon's cycles: ``[recorder] mcap`` (the cycle's own recorder),
``onboard export --mcap`` (a JSON-lines recording), each beacon's verdict the core's own,
and a daemon that loads nothing of the viz extra unless asked."""

from __future__ import annotations

import subprocess
import sys
from collections import Counter
from dataclasses import replace
from pathlib import Path

import pytest

from onboard.core.config import CycleConfig
from onboard.core.cycle import initial_state, step
from onboard.core.messages import Beacon, CycleInputs, EgoSample, RadarSample, Reject
from onboard.runtime.cli import main
from onboard.runtime.daemon_config import DaemonConfig
from onboard.runtime.recorder import encode_outputs
from onboard.runtime.scorers import open_scorer
from onboard.runtime.tick import Cycle, RecordedEdges
from onboard.viz.guard_topics import BeaconVerdicts
from onboard.viz.recording import McapRecorder
from tests.unit.test_recording import _inputs, record

pytest.importorskip("foxglove")
from tests.support.mcap_read import read


def test_an_exported_recording_holds_every_cycle(tmp_path: Path,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    rec_path = tmp_path / "daemon.jsonl"
    record(rec_path, 300).flush()
    out = tmp_path / "daemon.mcap"
    assert main(["export", str(rec_path), "--mcap", str(out)]) == 0
    said = capsys.readouterr().out
    assert f"wrote {out}: 1500 messages on 4 topics" in said
    rec = read(out, keep=("/vehicle/3/",))
    assert rec.invalid == []
    assert rec.counts == Counter({"/vehicle/3/guard": 300, "/vehicle/3/measured": 300,
                                  "/vehicle/3/can/GUARD_MODE": 300,
                                  "/vehicle/3/beacons": 600})
    # the daemon's clock (the recording's t0 = 1000 s, one cycle each 10 ms)
    assert rec.log_times["/vehicle/3/guard"][:2] == [1_000_000_000_000, 1_000_010_000_000]
    assert {b["verdict"] for b in rec.messages["/vehicle/3/beacons"]} == {"ACCEPTED"}
    assert rec.metadata["recording"]["cycles"] == "300"


def test_a_bad_recording_is_refused_by_name(tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "not.jsonl"
    bad.write_text("hello\n")
    assert main(["export", str(bad), "--mcap", str(tmp_path / "x.mcap")]) == 2
    assert str(bad) in capsys.readouterr().err


def test_the_cycles_recorder_keeps_its_first_max_cycles(tmp_path: Path) -> None:
    cfg = DaemonConfig()
    scorer, _ = open_scorer("legacy", cfg.cycle.window, "card")
    path = tmp_path / "cycles.mcap"
    recorder = McapRecorder(path, cfg.cycle, 100, {"t0": 1000.0})
    edges = RecordedEdges([_inputs(k) for k in range(150)])
    cycle = Cycle(cfg.cycle, scorer, edges, 1000.0, recorder=recorder)
    for _ in range(150):
        cycle.tick(edges.now_s())
    recorder.flush()
    recorder.flush()  # idempotent
    rec = read(path)
    assert rec.counts["/vehicle/3/guard"] == 100
    assert rec.metadata["end"] == {"cycles": "100", "dropped": "50"}


def _beacon(sender: int, seq: int, t: float) -> Beacon:
    return Beacon(sender, seq, t, 100.0 if sender == 2 else 200.0, 25.0, 0.0)


def test_each_beacons_verdict_is_the_cores(tmp_path: Path) -> None:
    """Replays, stale, future, unknown and non-finite beacons among good ones: the verdicts
    given beacon by beacon add up to the core's own reject counts, and accept what it
    holds."""
    cfg = replace(CycleConfig(), vehicle_id=3, predecessor_id=2, leader_id=1)
    scorer, _ = open_scorer("legacy", cfg.window, "card")
    verdicts = BeaconVerdicts(cfg)
    state = initial_state(1000.0)
    counted: Counter[Reject] = Counter()
    accepted_last = None
    for k in range(200):
        t = 1000.0 + k * 0.01
        beacons = [_beacon(2, k + 1, t), _beacon(1, k + 1, t)]
        if k % 7 == 3:
            beacons.append(_beacon(2, k, t))  # the one before, again
        if k % 11 == 5:
            beacons.append(_beacon(2, k + 2, t - 5.0))  # stale
        if k % 13 == 6:
            beacons.append(_beacon(9, 1, t))  # nobody it listens to
        if k % 17 == 8:
            beacons.append(_beacon(1, k + 50, t + 3.0))  # from the future
        if k % 19 == 9:
            beacons.append(Beacon(2, k + 60, t, float("nan"), 25.0, 0.0))
        inputs = CycleInputs(t, tuple(beacons), RadarSample(2.0, 0.0, True, t),
                             EgoSample(25.0, 0.0, t))
        judged = verdicts.judge(inputs)
        counted.update(v for v in judged if v is not None)
        state, _ = step(state, inputs, cfg, scorer)
        accepted = [b for b, v in zip(beacons, judged, strict=True) if v is None
                    and b.sender_id == 2]
        accepted_last = accepted[-1] if accepted else accepted_last
        assert state.pred == accepted_last
    assert len(counted) >= 4  # the kinds above were all refused for some reason
    core = {Reject(i): n for i, n in enumerate(state.rejects) if n}
    assert dict(counted) == core


def test_the_daemon_loads_no_viz_library_unless_asked() -> None:
    code = ("import sys, onboard.runtime.daemon, onboard.runtime.cli; "
            "print(sorted(m for m in ('foxglove', 'mcap') if m in sys.modules))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          check=True)
    assert done.stdout.strip() == "[]", done.stdout


def test_hostile_inputs_are_recorded_as_they_came_and_valid(tmp_path: Path) -> None:
    """Non-finite radar, ego and beacon fields (what a hostile frame or beacon carries): the
    guard refuses them, the recording shows them as null with each beacon's reason, and
    every message still validates against its schema."""
    import jsonschema

    from onboard.viz.guard_topics import GuardTopics
    from onboard.viz.schemas import schema_of

    cfg = replace(CycleConfig(), vehicle_id=3, predecessor_id=2, leader_id=1)
    scorer, _ = open_scorer("legacy", cfg.window, "card")
    topics = GuardTopics(3, cfg)
    state = initial_state(1000.0)
    nan, inf = float("nan"), float("inf")
    seen: Counter[str] = Counter()
    for k in range(50):
        t = 1000.0 + k * 0.01
        bad = k % 5 == 4
        inputs = CycleInputs(
            t, (_beacon(2, k + 1, t), Beacon(2, k + 100, t, nan if bad else 100.0, 25.0, 0.0),
                _beacon(1, k + 1, t)),
            RadarSample(nan if bad else 2.0, 0.0, True, t),
            EgoSample(inf if bad else 25.0, 0.0, t))
        state, out = step(state, inputs, cfg, scorer)
        for _, topic, message in topics.cycle(k, inputs, encode_outputs(out)):
            jsonschema.validate(message, schema_of(topic)[1])
            if topic.endswith("/beacons"):
                seen[message["verdict"]] += 1
            if topic.endswith("/measured") and bad:
                assert message["radar"]["gap_m"] is None
                assert message["ego"]["speed_mps"] is None
    assert seen["BEACON_NOT_FINITE"] == 10
    assert seen["ACCEPTED"] >= 90
