"""The paper's phenomena in our simulator (closed loop, virtual time, seeded)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from sim_harness.attack.strategy import KMH, AttackConfig, AttackKind, boiling_frog_offset_mps
from sim_harness.experiments.pool import job, run_job, run_jobs
from sim_harness.model.controllers import Cooperative
from sim_harness.model.result import RunResult
from sim_harness.plan.params import PlanError
from sim_harness.plan.scenarios import (
    ScenarioError,
    defence_for,
    scenario,
    scenario_for_baseline,
)
from sim_harness.virtual.world import run
from tests.support.runs import S1_SEEDS, s1_runs


@pytest.fixture(scope="module")
def s1() -> dict[str, list[RunResult]]:
    """S1's baselines over seeds 0-2, made once a session (tests.support.runs)."""
    return {name: list(rs) for name, rs in s1_runs().items()}


def _mean_gap(results: list[RunResult]) -> float:
    return sum(r.min_gap_m for r in results) / len(results)


def test_s1_no_mitigation_collides_several_seconds_after_onset(s1) -> None:
    for r in s1["none"]:
        assert r.collided
        assert r.onset_time_s is not None and r.collision_time_s is not None
        assert 5.0 < r.collision_time_s - r.onset_time_s < 9.0  # paper: 7.6 s


def test_s1_rule_avoids_collision_with_a_small_gap(s1) -> None:
    for r in s1["rule"]:
        assert not r.collided
        assert 0.2 < r.min_gap_m < 1.4
        # the detector is late: the rule switches seconds after onset, not within 2 s
        assert r.first_fallback_after_onset_s is not None and r.first_fallback_after_onset_s > 3.0


def test_s1_game_beats_rule_and_am30_beats_am10(s1) -> None:
    for name in ("game_am10", "game_am30"):
        assert not any(r.collided for r in s1[name])
    rule, am10, am30 = (_mean_gap(s1[n]) for n in ("rule", "game_am10", "game_am30"))
    assert am30 > am10 > rule  # the paper's ordering (its figures are means as well)
    for r10, r30, rr in zip(s1["game_am10"], s1["game_am30"], s1["rule"], strict=True):
        # seed by seed am30 beats both; am10 and the rule, whose gap depends on when its
        # detector happens to report, change places in some seeds under the paper's ACC
        assert r30.min_gap_m > r10.min_gap_m and r30.min_gap_m > rr.min_gap_m
    # the game acts on the spacing error before the detector reports
    for r in s1["game_am30"]:
        assert r.first_fallback_after_onset_s < r.first_report_after_onset_s


def test_s1_under_rajamanis_acc_keeps_the_ordering_seed_by_seed() -> None:
    jobs = [job("S1", b, seed, {"world.acc_law": "rajamani"}, record=False)
            for b in ("rule", "game_am10", "game_am30") for seed in S1_SEEDS]
    results = run_jobs(jobs, progress=lambda _: None)
    gaps = {b: [r.min_gap_m for j, r in zip(jobs, results, strict=True) if j.plan.defender == b]
            for b in ("rule", "game_am10", "game_am30")}
    for rr, r10, r30 in zip(gaps["rule"], gaps["game_am10"], gaps["game_am30"], strict=True):
        assert r30 > r10 > rr
    # a 1.2 s time gap opens the gap after the switch: the game keeps more than under the
    # paper's constant 2 m law
    assert sum(gaps["game_am30"]) / len(S1_SEEDS) > 1.4


@pytest.fixture(scope="module")
def s1_ploeg() -> dict[str, RunResult]:
    """S1 with Ploeg's CACC (r + h v: 2 m + 0.5 s x v) for the cooperative law, seed 0."""
    sc = scenario("S1")
    sc = replace(sc, world=replace(sc.world, cooperative=Cooperative.PLOEG))
    out = {}
    for baseline in ("ideal", "rule", "game_am30"):
        chosen = scenario_for_baseline(sc, baseline)
        out[baseline] = run(chosen.world, chosen.attack, defence_for(baseline), 0)
    return out


def test_under_ploeg_the_core_measures_no_spacing_error_without_attack(s1_ploeg) -> None:
    """The core's desired gap is the active law's (r + h v), not PATH's constant 2 m: at
    S1's 25 m/s Ploeg keeps 14.5 m, which a constant policy would read as 12.5 m too far."""
    honest = s1_ploeg["ideal"]
    assert honest.trace is not None
    eps, t = honest.trace.eps_filt_m, honest.trace.t_s
    cruising = t > t[-1] / 2
    assert abs(float(np.nanmean(eps[cruising]))) < 0.05
    assert honest.mode_switches == 0 and honest.fallback_fraction_pre_onset == 0.0


def test_under_ploeg_the_game_acts_on_the_spacing_error_before_the_detector(s1_ploeg) -> None:
    """As under PATH: eq. 6's spacing term sends the game to ACC before the detector's first
    report, which is when the rule falls back."""
    game, rule = s1_ploeg["game_am30"], s1_ploeg["rule"]
    game_s, rule_s = game.first_fallback_after_onset_s, rule.first_fallback_after_onset_s
    assert game_s is not None and rule_s is not None
    assert game_s < rule_s - 1.0
    assert not game.collided and not rule.collided


def test_s3_heavy_traffic_braking_defeats_the_papers_acc_after_a_fallback() -> None:
    """The paper's ACC holds 2 m on the radar alone and is not string stable: a follower
    that has fallen back to it collides when a merge makes its predecessor brake hard; a
    1.2 s time gap (Rajamani's) does not (the README's S3 table shows both)."""
    from sim_harness.model.controllers import AccLaw

    sc = scenario("S3")
    paper = run(sc.world, sc.attack, defence_for("rule"), 0, record=False)
    assert paper.collided and paper.min_gap_by_pair_m["3:2"] == 0.0
    assert paper.first_fallback_after_onset_s is not None  # it had fallen back: ACC, not CACC
    rajamani = run(replace(sc.world, acc_law=AccLaw.RAJAMANI), sc.attack, defence_for("rule"),
                   0, record=False)
    assert not rajamani.collided


def test_s1_ideal_never_leaves_cacc(s1) -> None:
    for r in s1["ideal"]:
        assert not r.collided
        assert r.fallback_fraction_pre_onset == 0.0 and r.fallback_fraction_post_onset == 0.0
        assert r.min_gap_m > 1.9


@pytest.mark.parametrize("seed", [0, 1])
def test_s3_heavy_traffic_without_attack_rarely_leaves_cacc(seed: int) -> None:
    result = run_job(job("S3", "game_am30", seed,
                         {"attack.kind": "none", "world.traffic": "heavy"}, record=False))
    assert not result.collided
    assert result.fallback_fraction_pre_onset <= 0.001
    assert result.fallback_fraction_post_onset <= 0.001


def test_s3_without_the_spacing_filter_braking_causes_false_switches() -> None:
    """The control experiment for the test above: the raw radar reading is not enough."""
    result = run_job(job("S3", "game_am30", 0, {"attack.kind": "none", "world.traffic": "heavy",
                                                "spacing.filter_tau_s": 0.0}, record=False))
    assert result.fallback_fraction_pre_onset > 0.001


def test_s2_intelligent_attacker_eases_off_once_the_gap_error_grows() -> None:
    sc = scenario("S2")
    result = run(sc.world, sc.attack, defence_for("game_am30", seed=0), 0)
    trace = result.trace
    assert trace is not None and result.onset_time_s is not None
    post = trace.t_s >= result.onset_time_s
    p = trace.attacker_p_attack[post]
    assert p.max() == 1.0  # full attack while the gap error is small
    assert p.min() < 0.9  # eases off once it passes eps_max
    attacked = (trace.offset_mps[post] != 0).mean()
    assert 0.5 < attacked < 1.0
    assert not result.collided


def test_eq1_boiling_frog_uses_min() -> None:
    vmax = 10 * KMH
    assert boiling_frog_offset_mps(0, 0.001, vmax) == 0.0
    assert boiling_frog_offset_mps(500, 0.001, vmax) == pytest.approx(vmax / 2)
    assert boiling_frog_offset_mps(5000, 0.001, vmax) == vmax


def test_attack_falsifies_only_the_target_link_velocity() -> None:
    sc = scenario("S1")
    result = run(sc.world, sc.attack, defence_for("none"), 0)
    trace = result.trace
    assert trace is not None
    post = trace.t_s >= result.onset_time_s
    offsets = trace.offset_mps[post]
    assert offsets[0] == pytest.approx(0.001 * 10 * KMH)
    assert (trace.offset_mps[~post] == 0).all()
    assert offsets.max() <= 10 * KMH + 1e-12


def test_runs_are_reproducible_from_the_seed() -> None:
    sc = scenario("S1")
    a = run(sc.world, sc.attack, defence_for("game_am30", seed=4), 4, record=False)
    b = run(sc.world, sc.attack, defence_for("game_am30", seed=4), 4, record=False)
    c = run(sc.world, sc.attack, defence_for("game_am30", seed=5), 5, record=False)
    assert a == b
    assert a.min_gap_m != c.min_gap_m


def test_bad_scenario_parameters_are_refused_by_name() -> None:
    with pytest.raises(ScenarioError, match="unknown scenario"):
        scenario("S7")
    with pytest.raises(PlanError, match=r"attack.gamma = -1.0: gamma must be in"):
        job("S1", "rule", 0, {"attack.gamma": -1.0})
    with pytest.raises(ScenarioError, match="unknown baseline"):
        defence_for("magic")
    with pytest.raises(ValueError, match="attack link"):
        sc = scenario("S1")
        run(sc.world, replace(sc.attack, sender_id=4), defence_for("none"), 0)
    with pytest.raises(ValueError, match="unknown attack kind"):
        AttackConfig(kind="loud")  # type: ignore[arg-type]
    assert AttackKind("greedy") is AttackKind.GREEDY
