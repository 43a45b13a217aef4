"""The platoon model against SUMO's CC car-following model (Plexe's controllers), run through
libsumo: the same leader, the same manoeuvre, per follower the same largest spacing error
within the issue's 10% (measured here: within 1.5%). Needs the sumo extra; CI runs these in
a step of its own."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("libsumo")

from sim_harness.experiments.validate_sumo import run_ours, run_sumo, validate, world_for
from sim_harness.model.controllers import Cooperative


@pytest.mark.parametrize("scenario", ["sinusoidal", "braking"])
@pytest.mark.parametrize("law", [Cooperative.PATH, Cooperative.PLOEG])
def test_max_spacing_errors_agree_with_sumo(scenario: str, law: Cooperative) -> None:
    out = validate(scenario, law)
    assert out["agrees"], out
    for follower in out["followers"].values():
        assert follower["relative_difference"] < 0.02
        assert follower["max_spacing_error_m"]["sumo"] > 0.005  # a manoeuvre, not a cruise
    errors = [f["max_spacing_error_m"]["sumo"] for f in out["followers"].values()]
    assert errors == sorted(errors, reverse=True)  # attenuated down the platoon: both laws


def test_sumos_leader_follows_our_commands_and_its_followers_start_at_our_gaps() -> None:
    ours, leader_u = run_ours("sinusoidal", Cooperative.PLOEG)
    theirs = run_sumo("sinusoidal", Cooperative.PLOEG, leader_u)
    assert theirs.x_m.shape == ours.x_m.shape
    assert np.abs(theirs.x_m[:, 0] - ours.x_m[:, 0]).max() < 1e-3  # the same leader
    _, world = world_for("sinusoidal", Cooperative.PLOEG)
    gap0 = theirs.x_m[0, 0] - world.vehicle.length_m - theirs.x_m[0, 1]
    assert gap0 == pytest.approx(world.ploeg.desired_gap_m(world.cruise_mps), abs=1e-6)


def test_the_cli_prints_the_comparison_as_json() -> None:
    out = subprocess.run([sys.executable, "-m", "sim_harness.cli.main", "validate", "sumo",
                          "--scenario", "braking", "--controller", "path", "--json"],
                         capture_output=True, text=True, timeout=120, check=True)
    (row,) = json.loads(out.stdout)
    assert row["scenario"] == "braking" and row["controller"] == "path"
    assert set(row["followers"]) == {"2", "3", "4"}
    assert row["agrees"] is True
