"""A detector's rates on each attack (its card's ``rates_by_attack``) and the chance node's
choice among them: in the simulator's CLIs, the daemon's config and the committed cards."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from onboard.core.checks import CHECK_DETECTORS, CHECK_RATES, ROAD_CHECKS
from onboard.core.config import DetectorRates
from onboard.runtime import daemon_config
from onboard.runtime.model_card import ModelCardError, checks_card, load_card
from onboard.runtime.resources import model_names, model_path
from onboard.runtime.scorers import chance_rates_of, checks_chance_rates, open_scorer
from sim_harness.attack.catalog import CATALOG, SYBIL_ATTACKS
from sim_harness.cli.main import main
from sim_harness.detectors.characterise import characterise, write_rates
from sim_harness.experiments.matrix import MatrixSpec, jobs
from sim_harness.plan.scenarios import defence_for


@pytest.fixture(scope="module")
def section() -> dict:
    spec = MatrixSpec("S1", ("BoilingFrog", "GridSybil"), seeds=1, seed=3,
                      detector_model=str(model_path("residual_cusum")))
    return characterise(spec, workers=1)


def test_characterise_measures_each_attack_and_the_benign_runs(section: dict) -> None:
    frog = section["attacks"]["BoilingFrog"]
    assert frog["runs"] == 1 and frog["attacked_cycles"] > 100
    assert frog["tpr"] > 0.5 and frog["detected_runs"] == 1 and frog["precision"] == 1.0
    sybil = section["attacks"]["GridSybil"]  # the ghosts are refused before the detector
    assert sybil["detected_runs"] == 0 and not sybil["tpr"]
    assert section["benign"]["fpr"] == 0.0 and section["benign"]["cycles"] > 1000
    # the least recall is over the attacks a detector is shown: not the refused ghosts
    assert section["minimum"] == {"attack": "BoilingFrog", "tpr": frog["tpr"]}
    assert section["not_scored"] == ["GridSybil"]
    assert (section["scenario"], section["defender"], section["seeds"]) == ("S1", "none", 1)


def test_written_rates_give_the_chance_node_its_choices(tmp_path: Path, section: dict) -> None:
    model = tmp_path / "m.onnx"
    shutil.copy(model_path("residual_cusum"), model)
    card = json.loads(model_path("residual_cusum").with_suffix(".json").read_text())
    card.pop("rates_by_attack", None)
    model.with_suffix(".json").write_text(json.dumps(card))
    with pytest.raises(ModelCardError, match="characterise --model"):
        load_card(model)[0].chance_rates("min")
    write_rates(str(model), section)
    loaded = load_card(model)[0]  # the model still belongs to its card
    assert loaded.chance_rates() == (loaded.tpr, loaded.fpr)
    frog = section["attacks"]["BoilingFrog"]["tpr"]
    assert loaded.chance_rates("BoilingFrog") == (frog, 0.0)
    assert loaded.chance_rates("min") == (section["minimum"]["tpr"], 0.0)
    with pytest.raises(ModelCardError, match=r"'Teleport'.*card, min or one of BoilingFrog"):
        loaded.chance_rates("Teleport")
    _, info = open_scorer(model, chance="BoilingFrog")
    assert (info.tpr, info.fpr, info.chance) == (frog, 0.0, "BoilingFrog")


def test_every_committed_card_characterises_the_whole_catalog() -> None:
    # the paper's detectors, characterised in the paper's world (those for the road carry
    # their rates by world instead: tests/sim/test_road_detectors.py)
    cards = {name: load_card(model_path(name))[0].raw["rates_by_attack"]
             for name in model_names() if not name.endswith("_road")}
    cards.update({f"checks-{rule}": checks_card()["rules"][rule]["rates_by_attack"]
                  for rule in CHECK_DETECTORS if rule not in ROAD_CHECKS})
    for name, by in cards.items():
        assert set(by["attacks"]) == set(CATALOG), name
        assert by["seeds"] == 20 and by["scenario"] == "S1", name
        scored = {a: r["tpr"] for a, r in by["attacks"].items() if a not in by["not_scored"]}
        assert set(by["not_scored"]) == set(SYBIL_ATTACKS), name
        assert by["minimum"]["tpr"] == min(scored.values()), name


def test_the_checks_chance_node_is_their_rate_on_the_papers_attack() -> None:
    for rule in CHECK_RATES:
        assert checks_chance_rates(rule) == CHECK_RATES[rule]
        frog = checks_card()["rules"][rule]["rates_by_attack"]["attacks"]["BoilingFrog"]
        assert CHECK_RATES[rule][0] == pytest.approx(frog["tpr"], abs=0.01)
        assert chance_rates_of(rule, "BoilingFrog")[0] == frog["tpr"]


def test_the_daemon_config_checks_its_chance_rates() -> None:
    cfg = daemon_config.parse('chance_rates = "AccelOffset"\n')
    assert cfg.chance_rates == "AccelOffset"
    with pytest.raises(daemon_config.ConfigError, match=r"chance_rates: .*'Teleport'"):
        daemon_config.parse('chance_rates = "Teleport"\n')
    with pytest.raises(daemon_config.ConfigError, match=r"chance_rates: .*'Teleport'"):
        daemon_config.parse('model = "legacy"\nchance_rates = "Teleport"\n')


def test_the_matrix_can_give_each_cell_its_attacks_rates() -> None:
    spec = MatrixSpec("S1", ("AccelOffset", "DoS"), ("game_am30",), seeds=1,
                      detector_model="legacy", chance_rates="attack")
    assert [(name, job.plan.defence.chance_rates) for name, _, job in jobs(spec)] == [
        ("none", "card"), ("AccelOffset", "AccelOffset"), ("DoS", "DoS")]


@pytest.mark.parametrize(("argv", "message"), [
    (["run", "S1", "--chance-rates", "min"], "stochastic detector has only its own rates"),
    (["run", "S1", "--detector", "legacy", "--chance-rates", "Teleport"], "'Teleport'"),
    (["run", "S1", "--detector", "legacy", "--chance-rates", "attack"], "only the matrix"),
    (["detector", "characterise", "--model", "stochastic"], "by construction"),
    (["detector", "characterise", "--model", "legacy", "--attacks", "Teleport"], "Teleport"),
])
def test_bad_chance_rates_are_refused(argv: list[str], message: str,
                                      capsys: pytest.CaptureFixture[str]) -> None:
    assert main(argv) == 2
    assert message in capsys.readouterr().err


def test_the_defence_takes_the_chosen_rates_into_its_game() -> None:
    """min: the checks' least recall over the catalog is 0 (AccelMultiply falsifies nothing
    while the predecessor cruises); an attack's name: the recall on it; f: the benign runs'."""
    legacy = checks_card()["rules"]["legacy"]["rates_by_attack"]["attacks"]
    for choice, tpr in (("card", CHECK_RATES["legacy"][0]), ("min", 0.0),
                        ("AccelOffset", legacy["AccelOffset"]["tpr"])):
        defence = defence_for("game_am30", detector_model="legacy", chance_rates=choice)
        assert defence.scorer_and_config(3, 0)[1].rates == DetectorRates(tpr, 0.0), choice
    assert main(["run", "S1", "--detector", "legacy", "--chance-rates", "min", "--json",
                 "--seeds", "1"]) == 0


def test_table1_with_the_checks_takes_their_chosen_rates(
        capsys: pytest.CaptureFixture[str]) -> None:
    """The checks have no model file: table1 takes their rates from the core and
    models/checks.json, and the game's expected utilities follow the rates chosen."""
    expected = {}
    for choice in ("card", "AccelOffset"):
        assert main(["table1", "--detector", "legacy", "--seeds", "1", "--chance-rates",
                     choice, "--json"]) == 0
        rows = json.loads(capsys.readouterr().out)
        expected[choice] = [r["expected"] for r in rows if r["defender"] == "game"]
    assert expected["card"] != expected["AccelOffset"]
