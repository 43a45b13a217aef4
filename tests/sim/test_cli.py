"""``platoon-sim`` as scripts use it: the stable JSON shapes and the error messages."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from sim_harness.cli.main import main

GAME_KEYS = {"p_attack", "p_acc_given_r", "p_acc_given_nr", "u_defender", "u_attacker"}
COMPARE_KEYS = {"min_gap_m", "collided", "collision_time_s", "fallback_fraction_pre_onset",
                "fallback_fraction_post_onset"}


def _json(capsys: pytest.CaptureFixture[str], argv: list[str]) -> object:
    assert main(argv) == 0
    return json.loads(capsys.readouterr().out)


def test_game_json_is_figure1(capsys: pytest.CaptureFixture[str]) -> None:
    out = _json(capsys, ["game", "--alpha-d", "5", "--alpha-f", "9", "--alpha-m", "12",
                         "--beta-t", "15", "--beta-s", "10", "--tpr", "0.65", "--fpr", "0.15",
                         "--json"])
    assert set(out) >= GAME_KEYS
    assert out["p_attack"] == pytest.approx(17 / 23)
    assert out["p_acc_given_nr"] == pytest.approx(19 / 169)
    assert out["exact"]["p_attack"] == "17/23"
    assert out["exact"]["u_attacker"] == "-9817/676"
    assert len(out["equilibria"]) == 1 and set(out["equilibria"][0]) >= GAME_KEYS


def test_game_lists_every_equilibrium_of_a_degenerate_game(
        capsys: pytest.CaptureFixture[str]) -> None:
    out = _json(capsys, ["game", "--tpr", "0", "--fpr", "0", "--json"])
    assert len(out["equilibria"]) >= 2
    assert out["equilibria"][0]["p_attack"] == out["p_attack"]


def test_game_refuses_a_bad_probability(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["game", "--tpr", "1.5"]) == 2
    assert "tpr must be a probability" in capsys.readouterr().err


def test_compare_json_shape(capsys: pytest.CaptureFixture[str]) -> None:
    out = _json(capsys, ["compare", "S1", "--seed", "2", "--json"])
    assert set(out) == {"ideal", "none", "rule", "game_am10", "game_am30"}
    for summary in out.values():
        assert set(summary) >= COMPARE_KEYS
    assert out["none"]["collided"] is True and out["none"]["collision_time_s"] > 0
    assert out["ideal"]["collision_time_s"] is None


def test_compare_takes_the_attack_overrides(capsys: pytest.CaptureFixture[str]) -> None:
    out = _json(capsys, ["compare", "S1", "--gamma", "0.002", "--vmax-kmh", "15",
                         "--onset-m", "400", "--traffic", "light", "--json"])
    assert out["none"]["collided"] is True
    out = _json(capsys, ["compare", "S1", "--no-attack", "--json"])
    assert not any(s["collided"] for s in out.values())
    assert all(s["fallback_fraction_post_onset"] == 0.0 for s in out.values())


def test_compare_plots(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("matplotlib")
    assert main(["compare", "S1", "--plot", str(tmp_path)]) == 0
    text = capsys.readouterr().out
    assert "game_am30" in text and "0.58 m" in text  # our table beside the paper's
    for name in ("gap.png", "p_acc.png"):
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_run_and_table1(capsys: pytest.CaptureFixture[str]) -> None:
    out = _json(capsys, ["run", "S2", "--defender", "rule", "--seeds", "2", "--json"])
    assert set(out["rule"]) >= COMPARE_KEYS and len(out["rule"]["runs"]) == 2
    rows = _json(capsys, ["table1", "--seeds", "1", "--json"])
    assert [(r["attacker"], r["defender"]) for r in rows] == [
        ("greedy", "rule"), ("greedy", "game"), ("intelligent", "rule"), ("intelligent", "game")]
    for r in rows:
        assert len(r["realized"]) == 2 and len(r["expected"]) == 2


@pytest.mark.parametrize(("argv", "message"), [
    (["compare", "S9"], "unknown scenario 'S9'"),
    (["compare", "S1", "--seeds", "0"], "argument --seeds: must be >= 1, got 0"),
    (["compare", "S1", "--gamma", "-0.1"], "argument --gamma: must be > 0"),
    (["compare", "S1", "--gamma", "nan"], "argument --gamma: must be a finite number"),
    (["compare", "S1", "--onset-m", "5000"], "--onset-m 5000: past the end of the route"),
    (["run", "S3", "--onset-m", "5000"], "--onset-m 5000: past the end of the route"),
    (["game", "--beta-s", "1e400"], "argument --beta-s: must be a finite number"),
    (["table1", "--seeds", "x"], "argument --seeds: not an integer"),
    (["compare", "S1", "--defend", "1,5"], "followers are vehicles 2, 3 and 4"),
    (["run", "S1", "--attack", "Teleport"], "unknown attack 'Teleport'; the catalog"),
    (["run", "S1", "--attack", "DoS", "--attack-param", "rate=9"],
     "DoS takes no parameter 'rate'; its parameters: factor"),
    (["run", "S1", "--attack", "DoS", "--attack-param", "factor=0"],
     "DoS: factor must be in [2.0, 50.0], not 0"),
    (["run", "S1", "--attack-param", "gamma"], "attack parameter 'gamma' is not KEY=VALUE"),
    (["run", "S1", "--link", "4->3"], "--link 4->3: not a V2V link of the 4-platoon"),
    (["run", "S1", "--link", "2-3"], "argument --link: not a link SENDER->RECEIVER: '2-3'"),
    (["attacks", "Teleport"], "unknown attack 'Teleport'"),
    (["matrix", "--attacks", "DoS,Teleport"], "unknown attack 'Teleport'"),
    (["matrix", "--defenders", "none,ideal"], "--defenders 'none,ideal': known defenders"),
    (["detector", "train", "--kind", "residual", "--train", "x.npz", "--out", "m.onnx"],
     "invalid choice: 'residual' (choose from 'paper_dnn', 'paper_dnn_cacc', "
     "'residual_cusum', 'residual_cusum_all')"),
])
def test_clear_errors(argv: list[str], message: str, capsys: pytest.CaptureFixture[str]
                      ) -> None:
    """One line that names the flag, exit status 2 (argparse's own errors included)."""
    try:
        rc = main(argv)
    except SystemExit as done:
        rc = done.code
    assert rc == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1, err


def test_module_entry_point_runs() -> None:
    done = subprocess.run([sys.executable, "-m", "sim_harness.cli.main", "game", "--json"],
                          capture_output=True, text=True, check=True)
    assert json.loads(done.stdout)["exact"]["p_acc_given_nr"] == "19/169"


def test_every_follower_can_run_a_defender(capsys: pytest.CaptureFixture[str]) -> None:
    out = _json(capsys, ["compare", "S1", "--defend", "2,3,4", "--json"])
    assert out["none"]["collided"] and not out["game_am30"]["collided"]
    assert out["ideal"]["fallback_fraction_post_onset"] == 0.0



def test_run_takes_a_channel_profile_and_splits_the_fallback_by_cause(
        capsys: pytest.CaptureFixture[str]) -> None:
    out = _json(capsys, ["run", "S1", "--defender", "rule", "--seed", "1", "--channel",
                         "bursty", "--guard", "paper", "--json"])["rule"]
    # bursts of lost beacons put the follower in ACC before any attack: all of it loss
    assert out["fallback_fraction_pre_onset"] > 0.01
    assert out["fallback_fraction_loss_pre_onset"] == out["fallback_fraction_pre_onset"]
    assert out["fallback_fraction_guard_pre_onset"] == 0.0
    # the road's guard (the default off the ideal radio) holds a fresh link for 0.3 s
    # before a return: the guard's, not the loss's
    road = _json(capsys, ["run", "S1", "--defender", "rule", "--seed", "1", "--channel",
                          "bursty", "--json"])["rule"]
    assert road["fallback_fraction_guard_pre_onset"] > 0.0
    assert road["fallback_fraction_loss_pre_onset"] + road[
        "fallback_fraction_guard_pre_onset"] == pytest.approx(
        road["fallback_fraction_pre_onset"], abs=1e-5)
    # after onset the rule's detector reports put it there as well
    assert out["fallback_fraction_guard_post_onset"] > 0.3
    total = out["fallback_fraction_loss_post_onset"] + out["fallback_fraction_guard_post_onset"]
    assert total == pytest.approx(out["fallback_fraction_post_onset"], abs=1e-5)  # rounded
    ideal = _json(capsys, ["run", "S1", "--defender", "rule", "--seed", "1", "--json"])["rule"]
    assert ideal["fallback_fraction_loss_pre_onset"] == ideal["fallback_fraction_pre_onset"] == 0.0


def test_channel_from_a_toml_file_and_overrides(capsys: pytest.CaptureFixture[str],
                                                 tmp_path: Path) -> None:
    path = tmp_path / "radio.toml"
    path.write_text('[channel]\nprofile = "plexe"\nloss = "bernoulli"\np_loss = 0.25\n')
    out = _json(capsys, ["channel", str(path), "--channel-set", "beacon_interval_s=0.2",
                         "--json"])
    params = out[str(path)]["parameters"]
    assert params["p_loss"] == 0.25 and params["beacon_interval_s"] == 0.2
    assert params["path_loss"] is True and params["loss"] == "bernoulli"
    listing = _json(capsys, ["channel", "--json"])
    assert set(listing) == {"ideal", "plexe", "lossy", "bursty", "jammed"}
    assert listing["ideal"]["parameters"] == {}  # what each sets over ideal
    assert listing["lossy"]["random_loss"] == pytest.approx(0.1)


@pytest.mark.parametrize(("argv", "message"), [
    (["--channel", "fast"], "unknown channel profile 'fast'; known: ideal, plexe"),
    (["--channel", "lossy", "--channel-set", "p_loss=1.5"],
     "channel.p_loss = 1.5: a probability, in [0, 1]"),
    (["--channel", "lossy", "--channel-set", "p_loss=nan"], "channel.p_loss = nan"),
    (["--channel", "plexe", "--channel-set", "beacon_interval_s=0.001"],
     "channel.beacon_interval_s = 0.001: shorter than the step of 0.01 s"),
    (["--channel-set", "p_los=0.1"], "unknown channel parameter 'p_los'"),
    (["--channel-set", "p_loss"], "KEY=VALUE"),
    (["--channel", "plexe", "--channel-set", "loss=sometimes"],
     "channel.loss = 'sometimes': one of none, bernoulli, gilbert_elliott"),
    (["--channel", "plexe", "--channel-set", "delay=1"], "channel.delay = 1: true or false"),
])
def test_bad_channel_parameters_are_refused_by_name(capsys: pytest.CaptureFixture[str],
                                                    argv: list[str], message: str) -> None:
    assert main(["run", "S1", *argv]) == 2
    assert message in capsys.readouterr().err


@pytest.mark.parametrize(("argv", "message"), [
    (["--sensors", "lab"], "--sensors lab: unknown sensor profile 'lab'; known: ideal, paper"),
    (["--sensors", "production", "--sensors-set", "gnss_sigma_m=-1"],
     "sensors.gnss_sigma_m = -1.0: must be >= 0"),
    (["--sensors-set", "radar_tau=0.1"], "unknown sensor parameter 'radar_tau'"),
    (["--sensors-set", "radar_period_s=0.001"],
     "sensors.radar_period_s = 0.001: shorter than the step of 0.01 s"),
    (["--sensors-set", "gnss_model=kalman"], "sensors.gnss_model = 'kalman': one of"),
    (["--sensors-set", "radar_dropout_p=1"], "sensors.radar_dropout_p = 1.0: a probability"),
    (["--vehicle", "bus"], "--vehicle bus: unknown vehicle type 'bus'"),
    (["--vehicle", "truck,car"], "vehicles: one for each of the 4 vehicles"),
])
def test_bad_sensor_and_vehicle_parameters_are_refused_by_name(
        capsys: pytest.CaptureFixture[str], argv: list[str], message: str) -> None:
    assert main(["run", "S1", *argv]) == 2
    assert message in capsys.readouterr().err


def test_the_sensors_listing_and_a_road_file(capsys: pytest.CaptureFixture[str]) -> None:
    listing = _json(capsys, ["sensors", "--json"])
    assert set(listing) == {"ideal", "paper", "veremi", "production"}
    assert listing["paper"] == {}  # what each sets over the paper's
    assert listing["production"]["radar_period_s"] == 0.072
    road = _json(capsys, ["sensors", "road.toml", "--sensors-set", "gnss_sigma_m=1", "--json"])
    assert road["road.toml"]["gnss_sigma_m"] == 1.0  # the shipped example, set over
    out = _json(capsys, ["run", "S1", "--no-attack", "--defender", "none", "--sensors",
                         "road.toml", "--vehicle", "road.toml", "--json"])["none"]
    assert set(out["min_gap_by_pair_m"]) == {"2:1", "3:2", "4:3"}


def test_a_manoeuvre_scenario_reports_string_stability(capsys: pytest.CaptureFixture[str]
                                                       ) -> None:
    out = _json(capsys, ["run", "sinusoidal", "--no-attack", "--defender", "none",
                         "--channel", "plexe", "--json"])["none"]
    stability = out["string_stability"]
    assert set(stability["followers"]) == {"2", "3", "4"}
    for follower in stability["followers"].values():
        assert set(follower) == {"max_spacing_error_m", "rms_spacing_error_m",
                                 "speed_amplification"}
        assert set(follower["speed_amplification"]) == {"linf", "l2"}
        assert 0.0 < follower["max_spacing_error_m"] < 1.0
    assert isinstance(stability["string_stable"], bool)
    assert not out["collided"]


def test_validate_sumo_without_the_extra_says_what_to_install(
        capsys: pytest.CaptureFixture[str]) -> None:
    import importlib.util

    if importlib.util.find_spec("libsumo") is not None:
        pytest.skip("libsumo is installed here: tests/sumo runs the cross-check itself")
    assert main(["validate", "sumo", "--scenario", "braking", "--controller", "path"]) == 2
    assert "pip install 'platoon-guard[sumo]'" in capsys.readouterr().err


def test_the_shipped_channel_example_loads_by_path_and_by_name(
        capsys: pytest.CaptureFixture[str]) -> None:
    root = Path(__file__).resolve().parents[2]
    by_path = _json(capsys, ["channel", str(root / "configs/channel-highway-lossy.toml"),
                             "--json"])
    by_name = _json(capsys, ["channel", "channel-highway-lossy.toml", "--json"])
    params = next(iter(by_path.values()))["parameters"]
    assert params == next(iter(by_name.values()))["parameters"]
    assert params["p_loss"] == 0.05 and params["path_loss_exponent"] == 2.5
    assert params["beacon_interval_s"] == 0.1  # plexe's, underneath


def test_attacks_lists_the_catalog_with_parameters(capsys: pytest.CaptureFixture[str]
                                                    ) -> None:
    out = _json(capsys, ["attacks", "--json"])
    assert len(out) == 23 and out["DoS"]["params"]["factor"]["default"] == 4.0
    assert out["GridSybil"]["needs_keys"] is True
    assert out["BoilingFrog"]["params"]["field"]["choices"] == ["speed", "position", "accel"]
    assert main(["attacks", "eventual-stop"]) == 0
    assert "stop_probability = 0.05" in capsys.readouterr().out


def test_run_takes_an_attack_of_the_catalog(capsys: pytest.CaptureFixture[str]) -> None:
    """Feigned braking on 2->3 with no defender: vehicle 3 brakes for a lie and 4 hits it."""
    out = _json(capsys, ["run", "S1", "--defender", "none", "--attack", "FeignedBraking",
                         "--json"])["none"]
    assert out["collided"] and out["min_gap_by_pair_m"]["4:3"] <= 0.0
    out = _json(capsys, ["run", "S1", "--defender", "none", "--attack", "FeignedBraking",
                         "--attack-param", "decel_mps2=0.5", "--json"])["none"]
    assert not out["collided"]


def test_matrix_json_and_files(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = _json(capsys, ["matrix", "--attacks", "ConstSpeedOffset,GridSybil", "--defenders",
                         "none,rule", "--seeds", "1", "--workers", "1", "--json",
                         "--out", str(tmp_path)])
    assert list(out) == ["none", "ConstSpeedOffset", "GridSybil"]
    assert set(out["none"]) == {"none", "rule"}
    speed = out["ConstSpeedOffset"]
    assert speed["none"]["collided"] == 1 and speed["rule"]["collided"] == 0
    assert speed["rule"]["recall"] > 0.9 and speed["rule"]["precision"] == 1.0
    counts = speed["rule"]["detection_counts"]
    assert counts["tp"] / (counts["tp"] + counts["fn"]) == pytest.approx(
        speed["rule"]["recall"], abs=1e-4)
    assert speed["rule"]["fpr"] == pytest.approx(counts["fp"] / (counts["fp"] + counts["tn"]),
                                                 abs=1e-6)
    # the ghosts are refused by the core as unknown senders, and nothing happens
    sybil = out["GridSybil"]["rule"]
    assert sybil["rejects"]["beacon_unknown_sender"] > 1000 and sybil["collided"] == 0
    assert out["none"]["rule"]["fallback_fraction_no_attack"] == 0.0
    for name in ("matrix.csv", "matrix.md", "matrix.png", "matrix.json"):
        assert (tmp_path / name).stat().st_size > 100


def test_one_baseline_table_for_every_command(capsys: pytest.CaptureFixture[str]) -> None:
    """platoon-sim baselines prints the one table; ``game`` is game_am30 in run as in the
    studies and the live commands, and the matrix's columns are the table's attacked rows."""
    from sim_harness.experiments.matrix import DEFENDERS as MATRIX
    from sim_harness.experiments.pool import job
    from sim_harness.live.demo import DEFENDERS as LIVE
    from sim_harness.plan.baselines import BASELINES

    assert main(["baselines", "--json"]) == 0
    table = json.loads(capsys.readouterr().out)
    assert list(table["baselines"]) == ["ideal", "none", "rule", "game_am10", "game_am30"]
    assert table["baselines"]["game_am10"]["alpha_m"] == 10.0
    assert table["baselines"]["ideal"]["attacked"] is False
    assert table["aliases"] == {"game": "game_am30"}
    assert job("S1", "game", 0).plan.defence == job("S1", "game_am30", 0).plan.defence
    assert tuple(n for n, b in BASELINES.items() if b.attacked) == MATRIX
    assert set(LIVE) == {"game", *MATRIX}
    assert main(["run", "S1", "--defender", "game", "--json"]) == 0
    assert "game" in json.loads(capsys.readouterr().out)
