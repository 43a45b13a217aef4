"""A virtual run's MCAP recording, read back with the `mcap` library: every message valid
against the schema the file carries, the counts those of the run (steps, beacons, mode
changes, the attacker's beacons), the guard's values the run's own, and the run itself
unchanged by being recorded."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest

from onboard.core.messages import Mode
from sim_harness.cli.main import main
from sim_harness.experiments.pool import job, run_job
from sim_harness.model.platoon import v2v_links
from sim_harness.viz.virtual import recorded_run
from sim_harness.viz.world_topics import SCENE_EVERY
from tests.support.mcap_read import read

pytest.importorskip("foxglove")
pytestmark = pytest.mark.slow  # recorded closed-loop runs: the default run's, not the quick one's

SHORT = {"world.distance_m": 650.0}  # S1 to 650 m: the attack from 500 m, 15 s of it


@pytest.fixture(scope="module")
def s1(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, object, object]:
    path = tmp_path_factory.mktemp("mcap") / "s1.mcap"
    j = job("S1", "game_am30", 4711, SHORT)
    return path, recorded_run(j.plan, path), run_job(j)


def test_recording_a_run_changes_nothing_of_it(s1: tuple) -> None:
    _, recorded, plain = s1
    assert recorded.min_gap_m == plain.min_gap_m
    assert recorded.mode_switches_by_vehicle == plain.mode_switches_by_vehicle
    assert recorded.fallback_fractions == plain.fallback_fractions
    assert np.array_equal(recorded.trace.p_acc, plain.trace.p_acc, equal_nan=True)


def test_every_message_is_valid_and_counted_as_the_run(s1: tuple) -> None:
    path, result, _ = s1
    rec = read(path, keep=("/vehicle/3/", "/attacker", "/vehicle/1/state"))
    assert rec.invalid == []
    steps = len(result.trace.t_s)
    for v in (1, 2, 3, 4):
        assert rec.counts[f"/vehicle/{v}/state"] == steps
    for leaf in ("guard", "measured", "can/GUARD_MODE"):
        assert rec.counts[f"/vehicle/3/{leaf}"] == steps  # one a cycle
    assert "/vehicle/2/guard" not in rec.counts  # only the defended vehicle has a guard
    # the ideal radio: every beacon of every link, each step
    links = sum(len(r) for r in v2v_links(4).values())
    assert rec.counts["/channel/fates"] == links * steps
    assert rec.counts["/vehicle/3/beacons"] == 2 * steps  # its predecessor's and the leader's
    assert rec.counts["/platoon/scene"] == -(-steps // SCENE_EVERY)
    assert rec.summary_counts == dict(rec.counts)  # the file's own index says the same
    assert rec.topics["/vehicle/3/guard"] == "platoon_guard.Guard"
    assert rec.topics["/platoon/scene"] == "foxglove.SceneUpdate"
    assert rec.encodings["/vehicle/3/guard"] == ("json", "jsonschema")
    assert rec.encodings["/platoon/scene"] == ("protobuf", "protobuf")


def test_the_guard_topic_is_the_runs_own(s1: tuple) -> None:
    path, result, _ = s1
    rec = read(path, keep=("/vehicle/3/",))
    guard = rec.messages["/vehicle/3/guard"]
    trace = result.trace
    assert [g["mode"] for g in guard] == [Mode(m).name for m in trace.modes[:, 1]]
    assert [g["p_acc"] for g in guard] == pytest.approx(trace.p_acc.tolist())
    assert [g["t_s"] for g in guard] == pytest.approx(trace.t_s.tolist())
    # log time is the run's time
    assert rec.log_times["/vehicle/3/guard"][:3] == [0, 10_000_000, 20_000_000]
    changes = sum(1 for a, b in itertools.pairwise(guard) if a["mode"] != b["mode"])
    assert changes >= result.mode_switches_by_vehicle["3"]  # from its first CACC on
    assert any(g["p_attack"] is not None for g in guard)  # the game was solved
    frames = rec.messages["/vehicle/3/can/GUARD_MODE"]
    assert [f["mode"] for f in frames] == [g["mode"] for g in guard]  # what went on CAN
    assert all(f["signals"]["p_acc"] == pytest.approx(g["p_acc"], abs=0.004)
               for f, g in zip(frames, guard, strict=True))


def test_falsified_beacons_are_the_attackers_and_after_its_onset(s1: tuple) -> None:
    path, result, _ = s1
    rec = read(path, keep=("/vehicle/3/beacons", "/attacker"))
    beacons = rec.messages["/vehicle/3/beacons"]
    bad = [b for b in beacons if b["falsified"]]
    assert bad and all(b["sender"] == 2 for b in bad)
    assert min(b["t_s"] for b in bad) >= result.onset_time_s - 1e-9
    assert all(b["falsified"] is False for b in beacons if b["sender"] == 1)
    events = rec.messages["/attacker"]
    attach = [e for e in events if e["event"] == "attach"]
    assert len(attach) == 1 and attach[0]["t_s"] == pytest.approx(result.onset_time_s)
    falsify = [e for e in events if e["event"] == "falsify"]
    assert len(falsify) == len(bad)  # each beacon the target got from the attacker
    assert all("speed_mps" in e["fields"] for e in falsify)  # the boiling frog's field
    genuine, sent = falsify[-1]["fields"]["speed_mps"]
    assert sent > genuine  # the frog claims a faster predecessor


def test_a_lossy_channel_and_real_sensors_say_what_was_lost(tmp_path: Path) -> None:
    path = tmp_path / "lossy.mcap"
    j = job("S1", "game_am30", 3, {**SHORT, "channel.profile": "lossy",
                                   "sensors.profile": "production", "attack.kind": "none"})
    result = recorded_run(j.plan, path)
    rec = read(path, keep=("/channel/fates", "/vehicle/3/guard", "/vehicle/3/beacons",
                           "/vehicle/1/state"))
    assert rec.invalid == []
    fates = rec.messages["/channel/fates"]
    assert {f["cause"] for f in fates if not f["delivered"]}  # some lost, each with why
    assert all(f["arrive_s"] is None for f in fates if not f["delivered"])
    # every beacon that reached vehicle 3 is in its beacons topic (10 Hz: held between)
    delivered = sum(1 for f in fates if f["delivered"] and f["receiver"] == 3)
    assert rec.counts["/vehicle/3/beacons"] == delivered
    assert "/attacker" not in rec.counts
    # the guard's log time is the run's, not the vehicle's own (drifting) clock
    assert rec.log_times["/vehicle/3/guard"] == rec.log_times["/vehicle/1/state"]
    ages = [b["age_s"] for b in rec.messages["/vehicle/3/beacons"]]
    assert max(ages) > 0.0
    assert rec.counts["/vehicle/3/guard"] == len(result.trace.t_s)


def test_the_cli_records_one_file_a_run(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                        ) -> None:
    one = tmp_path / "run.mcap"
    assert main(["run", "S1", "--seed", "2", "--onset-m", "50", "--mcap", str(one)]) == 0
    assert f"wrote {one}" in capsys.readouterr().out
    rec = read(one)
    assert rec.invalid == [] and rec.metadata["run"]["scenario"] == "S1"
    assert rec.metadata["run"]["seed"] == "2"
    folder = tmp_path / "seeds"
    assert main(["run", "S1", "--defender", "none", "--seeds", "2", "--onset-m", "50",
                 "--mcap", str(folder)]) == 0
    files = sorted(p.name for p in folder.glob("*.mcap"))
    assert files == ["S1_none_seed0.mcap", "S1_none_seed1.mcap"]  # compare names them alike
    assert main(["compare", "S1", "--mcap", str(tmp_path / "x.mcap")]) == 2
    assert "need a directory" in capsys.readouterr().err


def test_the_shipped_layout_reads_only_what_a_recording_has(s1: tuple) -> None:
    """docs/foxglove/platoon.json is what ``platoon-sim layout`` writes, and every message
    path in it names a topic (and a field) of a recording."""
    import json

    from sim_harness.viz.layout import message_paths, platoon_layout

    root = Path(__file__).resolve().parents[2]
    shipped = json.loads((root / "docs/foxglove/platoon.json").read_text())
    assert shipped == platoon_layout()
    path, _, _ = s1
    rec = read(path, keep=("/vehicle/", "/attacker"))
    paths = message_paths(shipped)
    assert len(paths) > 15
    for p in paths:
        topic, _, field = p.partition(".")
        assert topic in rec.topics, p
        if field and rec.messages.get(topic):
            assert field in rec.messages[topic][0], p


def test_view_says_what_the_file_holds_and_draws_it(s1: tuple, tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("matplotlib")
    path, result, _ = s1
    png = tmp_path / "look.png"
    assert main(["view", str(path), "--plot", str(png)]) == 0
    said = capsys.readouterr().out
    assert "/vehicle/3/guard" in said and "platoon_guard.Guard" in said
    assert png.stat().st_size > 20_000
    assert main(["view", str(path), "--json"]) == 0
    info = __import__("json").loads(capsys.readouterr().out)
    assert info["topics"]["/vehicle/3/guard"]["messages"] == len(result.trace.t_s)
    assert info["metadata"]["result"]["min_gap_m"] == pytest.approx(result.min_gap_m)
    not_mcap = tmp_path / "x.mcap"
    not_mcap.write_bytes(b"not an mcap file at all")
    assert main(["view", str(not_mcap)]) == 2
    assert "not an MCAP file" in capsys.readouterr().err


def test_the_scene_puts_each_vehicle_where_the_world_has_it(s1: tuple) -> None:
    """Decoded from the file's own protobuf descriptors: each vehicle's box centred half its
    length behind its front bumper, in the leader's frame, coloured by the mode it drives."""
    from sim_harness.plan.scenarios import scenario

    path, _, _ = s1
    rec = read(path, keep=("/platoon/scene", "/vehicle/"))
    lengths = scenario("S1").world.lengths_m
    states = {v: dict(zip(rec.log_times[f"/vehicle/{v}/state"],
                          rec.messages[f"/vehicle/{v}/state"], strict=True))
              for v in (1, 2, 3, 4)}
    checked = 0
    for log_time, scene in rec.scenes[::50]:
        boxes = {e.id: e for e in scene.entities}
        assert set(boxes) == {"vehicle-1", "vehicle-2", "vehicle-3", "vehicle-4", "lane"}
        lead = states[1][log_time]["position_m"]
        for v in (1, 2, 3, 4):
            state = states[v][log_time]
            cube = boxes[f"vehicle-{v}"].cubes[0]
            assert cube.pose.position.x == pytest.approx(
                state["position_m"] - lead - lengths[v - 1] / 2)
            assert cube.size.x == pytest.approx(lengths[v - 1])
            acc = cube.color.r > 0.9 and cube.color.g < 0.6  # orange: out of CACC
            assert acc == (state["mode"] == "ACC"), (v, state["mode"], cube.color)
        checked += 1
    assert checked > 10
