"""The shipped detectors for the road: their cards, the window a run takes from them, the
world's rates the chance node takes, in the simulator and in the daemon's configuration."""

from __future__ import annotations

from pathlib import Path

import pytest

from onboard.core.checks import CHECK_FEATURES, ROAD_CHECKS
from onboard.core.config import CycleConfig
from onboard.runtime import daemon_config
from onboard.runtime.model_card import ModelCardError, checks_card, load_card, world_key
from onboard.runtime.resources import model_path
from onboard.runtime.scorers import open_scorer
from sim_harness.detectors.road import CHANNELS, ROAD_MODELS, SENSORS, RoadRun, simulate
from sim_harness.plan.params import PlanError, coerce, plan

ROAD_WORLDS = {world_key(SENSORS, c) for c in CHANNELS}


def _plan(scenario: str, params: dict[str, object], defender: str = "game_am30"):
    return plan(scenario, defender, {k: coerce(k, v) for k, v in params.items()}, 1)


@pytest.mark.parametrize("name", ROAD_MODELS)
def test_each_road_model_carries_its_rates_per_world(name: str) -> None:
    card = load_card(model_path(name))[0]
    assert card.raw["world"]["sensors"] == SENSORS
    worlds = card.raw["rates_by_world"]["worlds"]
    assert set(worlds) == ROAD_WORLDS
    for key, rates in worlds.items():
        assert 0.0 <= rates["fpr"] <= 1.0 and 0.0 <= rates["tpr"] <= 1.0, key
        assert rates["benign_cycles"] > 10_000 and rates["attacked_cycles"] > 1_000, key
        assert card.chance_rates("card", key) == (rates["tpr"], rates["fpr"])
    # held out: the test runs' seeds are none of the training's or the calibration's
    splits = card.raw["world"]["splits"]
    assert len({s["first_seed"] for s in splits.values()}) == 3


@pytest.mark.parametrize("rule", ROAD_CHECKS)
def test_each_road_rule_has_a_gate_per_check_and_its_rates(rule: str) -> None:
    entry = checks_card()["rules"][rule]
    assert set(entry["gates"]) == set(CHECK_FEATURES)
    assert all(g >= 1.0 for g in entry["gates"].values())
    assert set(entry["rates_by_world"]["worlds"]) == ROAD_WORLDS
    scorer, info = open_scorer(rule, world="production/bursty")
    assert scorer.gates == tuple(entry["gates"][n] for n in CHECK_FEATURES)  # type: ignore[attr-defined]
    bursty = entry["rates_by_world"]["worlds"]["production/bursty"]
    assert (info.tpr, info.fpr, info.world) == (bursty["tpr"], bursty["fpr"],
                                                "production/bursty")


def test_a_run_names_its_world_by_its_sensor_and_radio_profiles() -> None:
    assert _plan("road", {}).defence.detector_world == "production/plexe"
    assert _plan("S1", {}).defence.detector_world == "paper/ideal"
    assert _plan("S3", {"sensors.profile": "production", "channel.profile": "bursty"}
                 ).defence.detector_world == "production/bursty"
    # a radio that is no profile as shipped is no world a card has measured
    assert _plan("road", {"channel.p_loss": 0.3}).defence.detector_world == ""


def test_the_chance_node_takes_the_rates_of_the_world_the_run_is_in() -> None:
    card = load_card(model_path("residual_cusum_road"))[0]
    for channel in CHANNELS:
        p = _plan("road", {"channel.profile": channel, "detector.model": "residual_cusum_road"})
        _, cfg = p.defence.scorer_and_config(3, 1)
        assert (cfg.rates.tpr, cfg.rates.fpr) == card.chance_rates("card",
                                                                   f"production/{channel}")
    # the paper's model in the road keeps its card's own rates: it has none for the road
    p = _plan("road", {"detector.model": "residual_cusum"})
    paper = load_card(model_path("residual_cusum"))[0]
    _, cfg = p.defence.scorer_and_config(3, 1)
    assert (cfg.rates.tpr, cfg.rates.fpr) == (paper.tpr, paper.fpr)


def test_a_run_takes_the_feature_window_of_its_model() -> None:
    road = load_card(model_path("residual_cusum_road"))[0].window
    assert road is not None and road != CycleConfig().window
    p = _plan("S1", {"detector.model": "residual_cusum_road"})
    assert p.defence.cycle.window == road
    assert _plan("S1", {"detector.model": "residual_cusum"}).defence.cycle.window == \
        CycleConfig().window
    with pytest.raises(PlanError, match=r"window.cusum_drift_mps: detector.model "
                       r"residual_cusum_road was trained on the feature window"):
        _plan("S1", {"detector.model": "residual_cusum_road", "window.cusum_drift_mps": 0.1})


def test_the_daemon_takes_the_models_window_and_checks_its_world() -> None:
    road = load_card(model_path("residual_cusum_road"))[0].window
    cfg = daemon_config.parse('model = "residual_cusum_road"\nchance_world = '
                              '"production/lossy"\n')
    assert cfg.cycle.window == road and cfg.chance_world == "production/lossy"
    _, info = open_scorer(cfg.model, cfg.cycle.window, cfg.chance_rates, cfg.chance_world)
    lossy = load_card(model_path("residual_cusum_road"))[0].raw["rates_by_world"]["worlds"][
        "production/lossy"]
    assert (info.tpr, info.fpr) == (lossy["tpr"], lossy["fpr"])
    with pytest.raises(daemon_config.ConfigError, match=r"chance_world: the card of "
                       r"residual_cusum_road gives no rates for the world 'production/x'; "
                       r"it gives production/bursty, production/lossy, production/plexe"):
        daemon_config.parse('model = "residual_cusum_road"\nchance_world = "production/x"\n')
    with pytest.raises(daemon_config.ConfigError, match=r"chance_world: .* it gives none"):
        daemon_config.parse('model = "residual_cusum"\nchance_world = "production/plexe"\n')
    # a file that sets its own window keeps it, and the model refuses it when it opens
    cfg = daemon_config.parse('model = "residual_cusum_road"\n[window]\nsamples = 50\n')
    assert cfg.cycle.window == CycleConfig().window
    with pytest.raises(ModelCardError, match="trained on feature window"):
        open_scorer(cfg.model, cfg.cycle.window)


@pytest.mark.slow
def test_a_road_run_gives_the_rows_of_the_target() -> None:
    window = load_card(model_path("residual_cusum_road"))[0].window
    assert window is not None
    rows = simulate(RoadRun("S3", "lossy", 12_345, True, window))
    n = len(rows["t_s"])
    assert n > 10_000 and all(len(v) == n for v in rows.values())
    assert 0 < rows["label"].sum() < n  # attacked after 4 km of 5
    assert set(rows["channel"].tolist()) == {CHANNELS.index("lossy")}
    first_attacked = rows["t_s"][rows["label"] == 1].min()
    assert (rows["t_s"][rows["label"] == 0] < first_attacked).mean() > 0.95


class _Configs:
    """An observer that keeps each defended vehicle's cycle configuration and stops."""

    def __init__(self) -> None:
        self.configs: dict[int, CycleConfig] = {}

    def start(self, platoon: object, link: object, modes: object) -> None:
        self.configs = dict(modes.configs)  # type: ignore[attr-defined]
        raise _Stop

    def step(self, platoon: object, link: object, modes: object) -> None:
        pass


class _Stop(Exception):
    pass


def test_the_checks_follow_the_predecessors_own_response_to_a_command() -> None:
    """A truck answers a command through a 0.8 s lag after a 0.3 s dead time; the checks
    that follow a claimed command to the speed it makes take its 1.1 s, a car's 0.5 s."""
    from sim_harness.live.daemons import DaemonSpec, Transport, daemon_config
    from sim_harness.virtual.world import run

    for scenario, lag in (("road", 1.1), ("S1", 0.5)):
        p = _plan(scenario, {"defended": [2, 3, 4]})
        seen = _Configs()
        with pytest.raises(_Stop):
            run(p.scenario.world, p.scenario.attack, p.defence, 1, observer=seen)
        assert {v: c.checks.engine_lag_s for v, c in seen.configs.items()} == \
            pytest.approx({2: lag, 3: lag, 4: lag}), scenario
        assert p.scenario.world.lags_s[1] == pytest.approx(lag)
    cfg = daemon_config(DaemonSpec(3, predecessor_lag_s=1.1), Transport(), Path("/tmp"))
    assert cfg.cycle.checks.engine_lag_s == 1.1


def test_a_rig_daemon_runs_a_road_model_as_the_virtual_core_does() -> None:
    """Its window from the card, its chance rates those of the run's world."""
    from sim_harness.live.daemons import DaemonSpec, Transport, chance_world_of, daemon_config

    model = model_path("residual_cusum_road")
    world = _plan("road", {"channel.profile": "lossy"}).scenario.world
    spec = DaemonSpec(3, model=model, chance_world=chance_world_of(model, world))
    cfg = daemon_config(spec, Transport(), Path("/tmp"))
    card = load_card(model)[0]
    assert cfg.cycle.window == card.window and cfg.chance_world == "production/lossy"
    # the paper's model has no rates for the road: its card's own, and its own window
    assert chance_world_of(model_path("residual_cusum"), world) == ""
    assert chance_world_of("legacy_road", world) == "production/lossy"
    paper = daemon_config(DaemonSpec(3), Transport(), Path("/tmp"))
    assert paper.cycle.window == CycleConfig().window
