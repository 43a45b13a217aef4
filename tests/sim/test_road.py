"""The road scenario and the guard profiles: what they set, and what the CLI's flags do over
them."""

from __future__ import annotations

import pytest

from onboard.core.config import SpacingEstimator
from sim_harness.cli.args import cli_job, overrides_from_args
from sim_harness.cli.main import build_parser
from sim_harness.model.controllers import Cooperative, RelativeSpeed
from sim_harness.model.dynamics import TRUCK
from sim_harness.model.platoon import Platoon, WorldConfig
from sim_harness.model.sensors import sensor_config
from sim_harness.plan.params import PlanError, coerce, plan


def _planned(scenario: str, *flags: str):
    args = build_parser().parse_args(["run", scenario, *flags])
    return cli_job(scenario, "game", 1, overrides_from_args(args)).plan


def test_road_is_trucks_on_the_road_with_the_road_guard() -> None:
    p = _planned("road")
    world, cycle = p.scenario.world, p.defence.cycle
    assert world.vehicle == TRUCK and world.cooperative is Cooperative.PLOEG
    assert world.ploeg.headway_s == 1.5 and world.channel.beacon_interval_s == 0.1
    assert world.sensors == sensor_config("production")
    assert world.manoeuvre.enabled and world.manoeuvre.time_gap_s == 2.5
    assert world.cacc_timeout_intervals == 10.0
    assert cycle.validity.beacon_timeout_intervals == 10.0
    assert cycle.policy.return_hold_s == 0.5
    assert cycle.spacing.estimator is SpacingEstimator.KALMAN
    assert cycle.spacing.reference_gap_m == 1.0
    assert world.cacc.relative_speed is RelativeSpeed.RADAR


def test_the_flags_override_the_scenarios_parts() -> None:
    p = _planned("road", "--channel", "ideal", "--sensors", "paper", "--vehicle", "car",
                 "--guard", "paper")
    world, cycle = p.scenario.world, p.defence.cycle
    assert world.channel.beacon_interval_s == 0.01 and world.sensors == sensor_config("paper")
    assert world.vehicle.length_m == 4.0
    assert not world.manoeuvre.enabled and cycle.policy.return_hold_s == 0.0
    assert cycle.spacing.estimator is SpacingEstimator.EXPONENTIAL
    # the paper's scenarios take the road guard as any other part
    s3 = _planned("S3", "--guard", "road")
    assert s3.scenario.world.manoeuvre.enabled and s3.defence.cycle.policy.return_hold_s == 0.5
    assert not _planned("S3").scenario.world.manoeuvre.enabled
    # a setting of the run beats its guard profile's
    held = plan("S3", "game", {"guard.profile": "road", "policy.return_hold_s": 3.0}, 1)
    assert held.defence.cycle.policy.return_hold_s == 3.0


def test_an_unknown_guard_profile_is_refused_by_name() -> None:
    with pytest.raises(PlanError, match=r"guard\.profile"):
        plan("S3", "game", {"guard.profile": coerce("guard.profile", "lab")}, 1)


def test_the_radars_range_rate_takes_out_an_odometer_bias() -> None:
    """PATH CACC behind a predecessor whose odometer reads 1 % high: on the beaconed speed
    the follower settles a3/a5 x 0.25 m/s = 1.9 m too close; on the radar's range rate it
    keeps its gap."""
    def settled(relative_speed: str) -> float:
        from dataclasses import replace

        from onboard.core.messages import Mode
        from sim_harness.model.controllers import CaccGains
        from sim_harness.model.maneuvers import LeaderManeuver, Maneuver

        world = WorldConfig(leader=LeaderManeuver(Maneuver.BRAKING, start_s=1000.0),
                            duration_s=200.0, sensors=sensor_config("ideal"),
                            cacc=replace(CaccGains(), relative_speed=RelativeSpeed(
                                relative_speed)))
        platoon = Platoon(world, seed=1, target=3)
        while platoon.t_s < 150.0:
            sent = platoon.beacons(platoon.t_s)
            # vehicle 2's odometer reads 1 % high: its beacons claim it
            sent[1] = sent[1]._replace(speed_mps=sent[1].speed_mps * 1.01)
            u = platoon.control([Mode.CACC] * 4, lambda vid, s=sent: (s[vid - 2], s[0]))
            platoon.advance(u)
        return platoon.gaps[1]

    _, _, a3, _, a5 = WorldConfig().cacc.coefficients
    assert settled("beacon") == pytest.approx(2.0 - a3 / a5 * 0.25, abs=0.05)
    assert settled("radar") == pytest.approx(2.0, abs=0.02)


def test_auto_is_the_papers_guard_in_the_papers_world_only() -> None:
    def guard_of(scenario: str, *flags: str) -> bool:
        return _planned(scenario, *flags).scenario.world.manoeuvre.enabled

    assert not guard_of("S1")
    assert guard_of("S1", "--channel", "plexe")
    assert guard_of("S3", "--sensors", "production")
    assert guard_of("S3", "--vehicle", "truck")
    assert guard_of("S1", "--channel-set", "p_loss=0.1")  # the ideal radio made lossy
    assert not guard_of("S1", "--channel", "plexe", "--guard", "paper")
    assert guard_of("S1", "--guard", "road")
    assert guard_of("road") and not guard_of("road", "--guard", "paper")
    assert guard_of("road", "--guard", "auto")
