"""platoon-sim sweep: a study file planned and refused, run on an embedded Dask cluster,
resumed without repeating or losing a run, and reported."""

from __future__ import annotations

import json
import re
import signal
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("dask.distributed")
pytest.importorskip("pyarrow")

from sim_harness.cli.main import main
from sim_harness.plan.params import PlanError, plan
from sim_harness.study.engine import RESULTS, batches, read_rows, sweep, tasks
from sim_harness.study.run import run_batch, run_one
from sim_harness.study.spec import load, parse

SMALL = """
[study]
name = "small"
scenario = "S1"
defenders = ["rule", "game_am30"]
seeds = 2
seed = 3
[grid]
"attack.vmax_kmh" = [5, 15]
"""

# the same on a 600 m route, the attack from 300 m: runs of half the time, for the tests
# that need many
SHORT = SMALL.replace("[grid]", """[fixed]
"world.distance_m" = 600
"attack.onset_m" = 300
[grid]""")


def _write(tmp_path: Path, text: str, name: str = "study.toml") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def test_a_small_study_runs_every_run_once_and_matches_compare(tmp_path: Path,
                                                               capsys: pytest.CaptureFixture[str]
                                                               ) -> None:
    study = load(_write(tmp_path, SMALL))
    out = tmp_path / "out"
    outcome = sweep(study, out, workers=2)
    assert (outcome.runs_total, outcome.runs_new, outcome.runs_cached) == (8, 8, 0)
    assert outcome.workers == 2 and outcome.runs_failed == 0
    rows = read_rows(out / RESULTS)
    assert len(rows) == 8 and len({r["key"] for r in rows}) == 8
    assert {(r["defender"], r["seed"], r["attack.vmax_kmh"]) for r in rows} == {
        (d, s, v) for d in ("rule", "game_am30") for s in (3, 4) for v in (5.0, 15.0)}
    assert all(r["code_version"] and r["wall_s"] > 0 for r in rows)

    # the row of Vmax 15 km/h, seed 3 holds what platoon-sim compare says of that run
    assert main(["compare", "S1", "--vmax-kmh", "15", "--seed", "3", "--json"]) == 0
    compared = json.loads(capsys.readouterr().out)
    for defender in ("rule", "game_am30"):
        row = next(r for r in rows if r["defender"] == defender and r["seed"] == 3
                   and r["attack.vmax_kmh"] == 15.0)
        expected = compared[defender]
        for metric in ("min_gap_m", "collided", "fallback_fraction_pre_onset",
                       "first_fallback_after_onset_s", "mode_switches"):
            assert row[metric] == expected[metric], (defender, metric)

    again = sweep(study, out, workers=2)
    assert (again.runs_new, again.runs_cached) == (0, 8)


def test_more_seeds_run_only_the_new_ones(tmp_path: Path) -> None:
    out = tmp_path / "out"
    first = sweep(load(_write(tmp_path, SHORT.replace("seeds = 2", "seeds = 1"))), out,
                  workers=1)
    assert first.runs_new == 4
    before = {r["key"]: r for r in read_rows(out / RESULTS)}
    second = sweep(load(_write(tmp_path, SHORT)), out, workers=2)
    assert (second.runs_total, second.runs_cached, second.runs_new) == (8, 4, 4)
    after = {r["key"]: r for r in read_rows(out / RESULTS)}
    assert len(after) == 8 and all(after[k] == v for k, v in before.items())


@pytest.mark.slow
def test_an_interrupted_sweep_keeps_its_runs_and_the_next_runs_the_rest(tmp_path: Path
                                                                         ) -> None:
    # 40 short runs, ~1.5 s of work on 2 workers; stopped once its progress says a tenth done
    study = _write(tmp_path, SHORT.replace("seeds = 2", "seeds = 10"))
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "sim_harness.cli.main", "sweep", str(study), "--out", str(out),
           "--workers", "2", "--no-plots"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stderr is not None
    done = 0
    while done < 4:  # lines like "[##....] 4/40 runs (0 cached) 3.1 runs/s, 12 s left"
        line = proc.stderr.readline()
        assert line, proc.communicate()
        got = re.search(r"(\d+)/40 runs", line)
        done = int(got.group(1)) if got else done
    proc.send_signal(signal.SIGINT)
    said, err = proc.communicate(timeout=30)
    assert proc.returncode == 130, f"not interrupted: it ended first ({said}) {err}"
    assert "the same command runs the rest" in err
    kept = {r["key"] for r in read_rows(out / RESULTS)}
    assert done <= len(kept) < 40  # every run it had counted is in the file

    cmd.append("--json")
    rerun = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert rerun.returncode == 0, rerun.stderr
    outcome = json.loads(rerun.stdout)
    assert outcome["runs_cached"] == len(kept)
    assert outcome["runs_new"] == 40 - len(kept)
    rows = read_rows(out / RESULTS)
    assert len(rows) == 40 and len({r["key"] for r in rows}) == 40
    assert {r["key"] for r in rows} == {t["key"] for t in tasks(load(study))}


def test_random_samples_stay_in_their_ranges_and_are_seeded() -> None:
    doc = {"study": {"scenario": "S1", "defenders": ["rule"], "seeds": 1, "random": 30,
                     "random_seed": 7},
           "grid": {"attack.vmax_kmh": [5, 10]},
           "ranges": {"attack.gamma": {"min": 0.0005, "max": 0.004, "log": True},
                      "world.traffic": {"choices": ["none", "heavy"]}}}
    study = parse(doc)
    assert len(study.cells) == 60  # 30 samples x 2 grid values
    gammas = [c.params["attack.gamma"] for c in study.cells]
    assert all(0.0005 <= g <= 0.004 for g in gammas)
    assert sum(g < 0.0014 for g in gammas) > 20  # log-uniform: half below the geometric mean
    assert {c.params["world.traffic"] for c in study.cells} == {"none", "heavy"}
    assert [c.params for c in parse(doc).cells] == [c.params for c in study.cells]
    other = parse({**doc, "study": {**doc["study"], "random_seed": 8}})
    assert [c.params for c in other.cells] != [c.params for c in study.cells]


def test_the_study_sets_what_it_names() -> None:
    p = plan("S1", "game", {"attack.vmax_kmh": 7.0, "payoffs.alpha_m": 12.0,
                            "payoffs.k_c": "auto", "spacing.filter_tau_s": 0.4,
                            "detector.centre_mps": 1.1}, 5)
    assert p.scenario.attack.vmax_mps == pytest.approx(7.0 / 3.6)
    assert p.seed == 5
    row = run_one({"key": "k", "scenario": "S1", "defender": "game",
                   "params": {"attack.vmax_kmh": 7.0}, "seed": 5})
    assert row["key"] == "k" and "min_gap_m" in row


def test_a_study_sets_the_radio_and_the_controllers_and_its_rows_carry_string_stability(
        ) -> None:
    params = {"channel.profile": "lossy", "channel.p_loss": 0.2,
              "world.cooperative": "ploeg", "policy.fallback": "dcacc"}
    from sim_harness.plan.params import coerce

    p = plan("sinusoidal", "game", {k: coerce(k, v) for k, v in params.items()}, 1)
    world = p.scenario.world
    assert world.channel.p_loss == 0.2 and world.channel.beacon_interval_s == 0.1
    assert world.cooperative.value == "ploeg"
    assert p.defence.cycle.policy.fallback.value == "dcacc"
    row = run_one({"key": "k", "scenario": "sinusoidal", "defender": "none",
                   "params": {"channel.profile": "plexe",
                              "attack.kind": coerce("attack.kind", "none")}, "seed": 0})
    assert isinstance(row["string_stable"], bool)
    for v in (2, 3, 4):
        assert 0.0 < row[f"max_spacing_error_v{v}_m"] < 2.0
        assert row[f"speed_amplification_l2_v{v}"] > 0.0
    assert "fallback_fraction_loss_pre_onset" in row
    doc = ("[study]\nscenario='sinusoidal'\ndefenders=['none']\nseeds=1\n[grid]\n"
           "'channel.profile'=['ideal','plexe']\n[[report.heatmap]]\nx='channel.profile'\n"
           "y='channel.profile'\nmetric='max_spacing_error_v3_m'\ndefender='none'")
    import tomllib

    assert parse(tomllib.loads(doc)).heatmaps[0].metric == "max_spacing_error_v3_m"


@pytest.mark.parametrize(("text", "says"), [
    ("[study]\nscenario='S1'\ndefenders=['rule']\n[grid]\n'attack.vmax_kmhh'=[1]",
     "attack.vmax_kmh"),
    ("[study]\nscenario='S1'\ndefenders=['rule']\n[grid]\n'attack.gamma'=['fast']",
     "attack.gamma"),
    ("[study]\nscenario='S1'\ndefenders=['rule']\n[grid]\n'attack.gamma'=[]", "non-empty"),
    ("[study]\nscenario='S1'\ndefenders=['rule']\n[grid]", "empty"),
    ("[study]\nscenario='S9'\ndefenders=['rule']\n[grid]\n'attack.gamma'=[0.001]", "S9"),
    ("[study]\nscenario='S1'\ndefenders=['rules']\n[grid]\n'attack.gamma'=[0.001]", "rules"),
    ("[study]\nscenario='S1'\ndefenders=['rule']\nseeds=0\n[grid]\n'attack.gamma'=[0.001]",
     "seeds"),
    ("[study]\nscenario='S1'\ndefenders=['rule']\n[ranges]\n'attack.gamma'={min=1,max=2}",
     "random"),
    ("[study]\nscenario='S1'\ndefenders=['rule']\n[fixed]\n'attack.gamma'=0.001\n"
     "[grid]\n'attack.gamma'=[0.002]", "attack.gamma"),
    ("[study]\nscenario='S1'\ndefenders=['rule']\n[grid]\n'attack.onset_m'=[2000]",
     "onset"),
    ("[study]\nscenario='S1'\ndefenders=['rule']\n[grid]\nseed=[{'attack.gamma'=0.001}]",
     "seed"),
    ("[study]\nscenario='S1'\ndefenders=['rule']\n[grid]\n'attack.gamma'=[0.001]\n"
     "[[report.heatmap]]\nx='attack.gamma'\ny='attack.vmax_kmh'\nmetric='min_gap_m'",
     "attack.vmax_kmh"),
    ("[study]\nscenario='S1'\ndefenders=['rule']\n[grid]\n'attack.gamma'=[0.001]\n"
     "[[report.heatmap]]\nx='attack.gamma'\ny='attack.gamma'\nmetric='min_gapp'", "min_gapp"),
    ("[study]\nscenario='S1'\n[study2]\n", "study2"),
    ("[study]\nscenario='S1'\ndefenders=['rule']\n[grid\n", "TOML"),
])
def test_a_bad_study_is_refused_naming_what_is_wrong(tmp_path: Path, text: str, says: str
                                                     ) -> None:
    if "seeds=" not in text:  # each case wrong in one thing only
        text = text.replace("defenders=['rule']\n", "defenders=['rule']\nseeds=1\n")
    path = _write(tmp_path, text)
    with pytest.raises(PlanError) as err:
        load(path)
    assert says in str(err.value) and str(path) in str(err.value)
    assert main(["sweep", str(path), "--out", str(tmp_path / "out")]) == 2
    assert not (tmp_path / "out").exists()  # refused before anything ran


def test_show_reprints_the_summary_and_redraws_the_heatmaps(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("matplotlib")
    study = _write(tmp_path, SHORT.replace('name = "small"\n', "") + """
"payoffs.alpha_m" = [10, 30]
[[report.heatmap]]
x = "attack.vmax_kmh"
y = "payoffs.alpha_m"
metric = "min_gap_m"
compare = ["game_am30", "rule"]
""", "mine.toml")
    out = tmp_path / "out"
    assert main(["sweep", str(study), "--out", str(out), "--workers", "2"]) == 0
    said = capsys.readouterr().out
    assert said.startswith("mine: 16 runs, 16 new, 0 already done")
    summary = (out / "summary.md").read_text(encoding="utf-8")
    assert "# Study mine" in summary and "game_am30" in summary
    pngs = sorted(p.name for p in out.glob("*.png"))
    assert len(pngs) == 1
    (out / "summary.md").unlink()
    (out / pngs[0]).unlink()
    assert main(["study", "show", str(out)]) == 0
    assert capsys.readouterr().out == summary
    assert sorted(p.name for p in out.glob("*.png")) == pngs
    assert main(["study", "show", str(out), "--json"]) == 0
    cells = json.loads(capsys.readouterr().out)["cells"]
    assert len(cells) == 8 and all(c["runs"] == 2 for c in cells)
    assert main(["study", "show", str(tmp_path)]) == 2  # not a study directory


def test_a_run_that_fails_is_reported_not_the_batch() -> None:
    good = {"key": "a", "scenario": "S1", "defender": "rule", "params": {}, "seed": 0}
    bad = {"key": "b", "scenario": "S1", "defender": "rule",
           "params": {"world.n_vehicles": 1}, "seed": 0}
    rows = run_batch([bad, good])
    assert rows[0]["key"] == "b" and "world.n_vehicles" in rows[0]["error"]
    assert rows[1]["key"] == "a" and "error" not in rows[1] and "min_gap_m" in rows[1]


def test_the_heatmap_shows_the_difference_and_marks_collisions() -> None:
    pytest.importorskip("matplotlib")
    from sim_harness.study.report import heatmap_figure

    study = parse({"study": {"scenario": "S1", "defenders": ["rule", "game"], "seeds": 2},
                   "grid": {"attack.vmax_kmh": [5, 15], "attack.gamma": [0.001, 0.002]},
                   "report": {"heatmap": [{"x": "attack.vmax_kmh", "y": "attack.gamma",
                                           "metric": "min_gap_m",
                                           "compare": ["game", "rule"]}]}})
    rows = []
    for t in tasks(study):
        cell = study.cells[t["cell"]]
        vmax = cell.params["attack.vmax_kmh"]
        crashed = t["defender"] == "rule" and vmax == 5.0 and t["seed"] == 0
        gap = 0.0 if crashed else (1.5 if t["defender"] == "game" else 1.0)
        rows.append({"key": t["key"], "cell": t["cell"], "defender": t["defender"],
                     "seed": t["seed"], "min_gap_m": gap, "collided": crashed})
    fig = heatmap_figure(study, rows, study.heatmaps[0])
    ax = fig.axes[0]
    texts = sorted(t.get_text() for t in ax.texts)
    # game 1.5 against rule 1.0; at 5 km/h one rule run of two collided (gap 0): 1.0
    assert texts == sorted(["1.00\n\u00d70|1", "1.00\n\u00d70|1", "0.50", "0.50"])
    assert [t.get_text() for t in ax.get_xticklabels()] == ["5", "15"]
    assert ax.get_xlabel() == "attack.vmax_kmh" and ax.get_ylabel() == "attack.gamma"
    assert "game - rule" in fig.axes[-1].get_ylabel()  # the colour bar says what it shows
    assert "runs of game | rule that collided" in fig.texts[0].get_text()
    import matplotlib.pyplot as plt

    plt.close(fig)


def test_parameters_lists_each_with_its_type_and_value(capsys: pytest.CaptureFixture[str]
                                                       ) -> None:
    from sim_harness.plan.params import PARAMETERS

    assert main(["sweep", "S3", "--parameters"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == len(PARAMETERS) + 1
    table = {line.split()[0]: line.split()[-1] for line in lines[1:]}
    assert table["world.distance_m"] == "5000.0" and table["payoffs.alpha_m"] == "30.0"
    assert table["world.traffic"] == "heavy" and table["detector.model"] == "stochastic"


@pytest.mark.parametrize(("n", "run_s", "workers"), [(0, 0.2, 2), (1, 0.2, 2), (7, 0.2, 2),
                                                     (200, 0.137, 2), (203, 0.2, 3),
                                                     (3360, 0.12, 2), (50, 5.0, 2),
                                                     (1000, 0.01, 16)])
def test_batches_hold_every_run_once_in_order(n: int, run_s: float, workers: int) -> None:
    todo = [{"key": str(i)} for i in range(n)]
    parts = batches(todo, run_s, workers)
    assert [t for p in parts for t in p] == todo
    if n:
        size = len(parts[0])
        assert size * run_s <= 1.5 + run_s  # about 1.5 s of work a task
        assert len(parts) >= min(n, 2 * workers)  # no worker waits while runs are left
        assert all(len(p) <= size for p in parts)
        if size >= 4:  # the last round in smaller tasks, so that the workers end together
            assert len(parts[-1]) <= max(1, size // 4)


def test_show_draws_results_of_older_code_and_says_so(tmp_path: Path,
                                                      capsys: pytest.CaptureFixture[str]
                                                      ) -> None:
    from sim_harness.study.engine import write_rows

    path = _write(tmp_path, SHORT.replace("seeds = 2", "seeds = 1"))
    out = tmp_path / "out"
    assert main(["sweep", str(path), "--out", str(out), "--workers", "1", "--no-plots"]) == 0
    capsys.readouterr()
    assert main(["study", "show", str(out), "--json"]) == 0
    now = json.loads(capsys.readouterr().out)["cells"]
    # the same rows as if an older code version had written them
    study = load(path)
    old = {t["key"]: o["key"] for t, o in zip(tasks(study), tasks(study, "0.0.1+old"),
                                              strict=True)}
    rows = [{**r, "key": old[r["key"]], "code_version": "0.0.1+old"}
            for r in read_rows(out / RESULTS)]
    write_rows(out / RESULTS, rows)
    assert main(["study", "show", str(out), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["cells"] == now
    assert main(["study", "show", str(out), "--no-plots"]) == 0
    said = capsys.readouterr().out
    assert "Results of code version `0.0.1+old`" in said and "would run them again" in said
    assert main(["sweep", str(path), "--out", str(out), "--dry-run", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["runs_to_run"] == 4


@pytest.mark.slow
def test_the_matrix_on_the_sweep_engine_is_the_pools_and_resumes(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The same cells from the engine's Parquet as from the process pool's results, with
    the checks as the detector, a radio and a law over the scenario's; run once."""
    argv = ["matrix", "--attacks", "AccelOffset,GridSybil", "--defenders", "none,game_am30",
            "--seeds", "1", "--seed", "2", "--detector", "legacy", "--channel", "lossy",
            "--channel-set", "p_loss=0.2", "--acc", "rajamani", "--json"]
    assert main([*argv, "--workers", "1"]) == 0
    pooled = json.loads(capsys.readouterr().out)
    out = tmp_path / "m"
    assert main([*argv, "--sweep", str(out), "--workers", "2"]) == 0
    swept = json.loads(capsys.readouterr().out)
    assert swept == pooled
    assert pooled["AccelOffset"]["none"]["collided"] == 1
    assert pooled["GridSybil"]["game_am30"]["rejects"]["beacon_unknown_sender"] > 0
    rows = read_rows(out / RESULTS)
    assert len(rows) == 6 and {r["attack"] for r in rows} == {"none", "AccelOffset",
                                                              "GridSybil"}
    assert {r["detector.model"] for r in rows} == {"legacy"}
    assert all(r["channel.profile"] == "lossy" and r["channel.p_loss"] == 0.2 for r in rows)
    assert main([*argv, "--sweep", str(out)]) == 0  # nothing left to run: no cluster
    assert json.loads(capsys.readouterr().out) == pooled
    assert main(["matrix", "--scheduler", "tcp://127.0.0.1:1"]) == 2
    assert "give --sweep DIR" in capsys.readouterr().err


def test_a_study_and_the_cli_judge_a_run_by_the_same_checks(capsys) -> None:
    """One set of checks (plan.scenarios.check_run): a leader->follower link, which the world
    drives, is a study's run as it is the CLI's; a link that is none is refused by both,
    each naming the setting its own way, and so is an onset past the route's end."""
    p = plan("S1", "game_am30", {"attack.sender_id": 1, "attack.receiver_id": 3}, 0)
    assert (p.scenario.attack.sender_id, p.scenario.attack.receiver_id) == (1, 3)
    assert main(["run", "S1", "--defender", "game_am30", "--link", "1->3", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["game_am30"]["collided"] is False
    with pytest.raises(PlanError, match=r"attack.sender_id->receiver_id 4->3: not a V2V link"):
        plan("S1", "game_am30", {"attack.sender_id": 4, "attack.receiver_id": 3}, 0)
    assert main(["run", "S1", "--link", "4->3"]) == 2
    assert "--link 4->3: not a V2V link" in capsys.readouterr().err
    with pytest.raises(PlanError, match=r"attack.onset_m 1000: past the end of the route"):
        plan("S1", "rule", {"attack.onset_m": 1000.0}, 0)
