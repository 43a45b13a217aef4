"""The paper's scenarios (section 5) and the field's manoeuvres; the defender each is run
with comes from :mod:`sim_harness.plan.baselines`."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace

from onboard.core.config import CycleConfig, DecisionRule, Fallback, PolicyConfig
from onboard.core.payoffs import PayoffConfig
from sim_harness.attack.strategy import KMH, AttackConfig, AttackKind
from sim_harness.model.channel import channel_config
from sim_harness.model.controllers import AccLaw, Cooperative, ManoeuvreGains, PloegGains
from sim_harness.model.dynamics import TRUCK
from sim_harness.model.maneuvers import LeaderManeuver, Maneuver
from sim_harness.model.platoon import v2v_links
from sim_harness.model.sensors import sensor_config
from sim_harness.model.traffic import TrafficLevel
from sim_harness.plan.baselines import BaselineError
from sim_harness.plan.baselines import baseline as baseline_of
from sim_harness.virtual.world import DefenceConfig, WorldConfig


class ScenarioError(ValueError):
    """An unknown scenario or baseline, or parameters it cannot take."""


@dataclass(frozen=True, slots=True)
class Scenario:
    name: str
    description: str
    world: WorldConfig
    attack: AttackConfig
    # the defence's settings the scenario makes (dotted names, as a study's), under any the
    # run sets itself
    defaults: tuple[tuple[str, object], ...] = ()


# How the guard and the vehicles handle a lossy radio and real sensors (docs/design.md,
# "The guard on the road"): ``paper``, the paper's model (a jump to the fallback law and
# straight back, eq. 6 on the exponentially filtered error in metres, PATH's relative speed
# from the beacon); ``road``, the field's practice: transitions as manoeuvres, half a second
# of a content guard and three beacon intervals of a fresh link before a return (the hold
# studies' choice, studies/car_holds.toml and road_holds.toml), the spacing
# error from a Kalman filter that knows the radar's noise, judged where significant and as
# a part of the desired gap (eps_max 0.1 m is then 10 % of it), and PATH's relative speed
# from the radar's range rate, which no odometer scale error biases. Every scenario takes
# ``--guard``; by default (``auto``) the paper's in the paper's world, the road's elsewhere.
GUARD_PROFILES: dict[str, tuple[tuple[str, object], ...]] = {  # and "auto" (plan)
    "paper": (("manoeuvre.enabled", False), ("policy.return_hold_s", 0.0),
              ("policy.link_hold_s", 0.0),
              ("spacing.estimator", "exponential"), ("spacing.reference_gap_m", 0.0),
              ("cacc.relative_speed", "beacon")),
    "road": (("manoeuvre.enabled", True), ("policy.return_hold_s", 0.5),
             ("policy.link_hold_s", 0.3),
             ("spacing.estimator", "kalman"), ("spacing.reference_gap_m", 1.0),
             ("cacc.relative_speed", "radar")),
}

# S1-S3 are the paper's world: its own ACC on its 20 m radar (--acc rajamani for a 1.2 s
# time gap on a long-range radar)
SCENARIOS: dict[str, Scenario] = {
    "S1": Scenario(
        "S1", "1 km from rest, no traffic, boiling-frog attack on 2->3 after 500 m",
        WorldConfig(distance_m=1000.0, cruise_mps=25.0, traffic=TrafficLevel.NONE,
                    acc_law=AccLaw.PAPER),
        AttackConfig(kind=AttackKind.GREEDY, onset_m=500.0)),
    "S2": Scenario(
        "S2", "S1 with the intelligent attacker (plays the game's P(a) each step)",
        WorldConfig(distance_m=1000.0, cruise_mps=25.0, traffic=TrafficLevel.NONE,
                    acc_law=AccLaw.PAPER),
        AttackConfig(kind=AttackKind.INTELLIGENT, onset_m=500.0)),
    "S3": Scenario(
        "S3", "5 km at 90 km/h with heavy traffic (merges make the leader brake), "
        "attack after 4 km",
        WorldConfig(distance_m=5000.0, cruise_mps=90.0 * KMH, traffic=TrafficLevel.HEAVY,
                    acc_law=AccLaw.PAPER),
        AttackConfig(kind=AttackKind.GREEDY, onset_m=4000.0)),
    # the field's manoeuvres (Plexe's scenarios), with the same boiling-frog attacker on
    # 2->3; --no-attack for the controllers' string stability alone
    "sinusoidal": Scenario(
        "sinusoidal", "at 100 km/h, the leader oscillates +-10 km/h at 0.2 Hz from 5 s, for "
        "60 s; attack on 2->3 after 300 m",
        WorldConfig(cruise_mps=100.0 * KMH, initial_gap_m=2.0, duration_s=60.0,
                    leader=LeaderManeuver(Maneuver.SINUSOIDAL)),
        AttackConfig(kind=AttackKind.GREEDY, onset_m=300.0)),
    "braking": Scenario(
        "braking", "at 100 km/h, the leader brakes at 8 m/s^2 to a stop from 5 s; 20 s; "
        "attack on 2->3 from the start",
        WorldConfig(cruise_mps=100.0 * KMH, initial_gap_m=2.0, duration_s=20.0,
                    leader=LeaderManeuver(Maneuver.BRAKING, decel_mps2=8.0)),
        AttackConfig(kind=AttackKind.GREEDY, onset_m=0.0)),
    "accel-brake": Scenario(
        "accel-brake", "from rest, the leader accelerates at 2.5 m/s^2 to 100 km/h from 5 s "
        "and brakes at 4 m/s^2 to a stop from 30 s; 45 s; attack on 2->3 after 200 m",
        WorldConfig(cruise_mps=100.0 * KMH, initial_gap_m=2.0, duration_s=45.0,
                    leader=LeaderManeuver(Maneuver.ACCEL_BRAKE, accel_mps2=2.5,
                                          decel_mps2=4.0, brake_s=30.0)),
        AttackConfig(kind=AttackKind.GREEDY, onset_m=200.0)),
    # the road: S3's route and traffic driven as trucks platoon (ENSEMBLE's practice), on
    # what they measure (production sensors) and Plexe's 10 Hz radio
    "road": Scenario(
        "road", "S3's 5 km at 90 km/h in heavy traffic, as four trucks formed at speed on "
        "production sensors and Plexe's 10 Hz radio: Ploeg's CACC at a 1.5 s time gap, "
        "manoeuvres to a 2.5 s gap out of CACC; attack after 4 km",
        WorldConfig(distance_m=5000.0, cruise_mps=90.0 * KMH, traffic=TrafficLevel.HEAVY,
                    vehicle=TRUCK, sensors=sensor_config("production"),
                    channel=channel_config("plexe"), cooperative=Cooperative.PLOEG,
                    ploeg=PloegGains(headway_s=1.5), acc_law=AccLaw.RAJAMANI,
                    manoeuvre=ManoeuvreGains(enabled=True, time_gap_s=2.5,
                                             open_decel_mps2=1.0, close_accel_mps2=0.3),
                    cacc_timeout_intervals=10.0, start_moving=True),
        AttackConfig(kind=AttackKind.GREEDY, onset_m=4000.0),
        # trucks at a 1.5 s gap ride through a second of missed beacons on the held ones
        # carried forward (the cars' 2 m cannot: three intervals, as the paper's world)
        defaults=(("guard.profile", "road"), ("validity.beacon_timeout_intervals", 10.0))),
}


def scenario(name: str) -> Scenario:
    for key in (name, name.upper(), name.lower()):
        if key in SCENARIOS:
            return SCENARIOS[key]
    raise ScenarioError(f"unknown scenario {name!r}; known: {', '.join(SCENARIOS)}")


# how each command names the settings check_run judges: the CLI's flags, a study's names
CLI_NAMES = {"onset_m": "--onset-m", "link": "--link", "defended": "--defend"}
STUDY_NAMES = {"onset_m": "attack.onset_m", "link": "attack.sender_id->receiver_id",
               "defended": "defended"}


def check_run(world: WorldConfig, attack: AttackConfig, defended: tuple[int, ...],
              names: Mapping[str, str] = STUDY_NAMES) -> None:
    """The checks of a run's plan across its parts, once for every command: the attacked
    link is one of the platoon's V2V links (predecessor->follower or leader->follower), the
    defended vehicles are followers, and an onset by distance lies on the route. A
    ScenarioError names the setting as the caller's ``names`` call it."""
    n = world.n_vehicles
    if attack.receiver_id not in v2v_links(n).get(attack.sender_id, ()):
        raise ScenarioError(f"{names['link']} {attack.sender_id}->{attack.receiver_id}: not "
                            f"a V2V link of the {n}-platoon (predecessor->follower or "
                            "leader->follower)")
    for vid in defended:
        if not 2 <= vid <= n:
            raise ScenarioError(f"{names['defended']} {vid}: not a follower of the "
                                f"{n}-vehicle platoon")
    if (world.duration_s is None and attack.kind is not AttackKind.NONE
            and attack.onset_s is None and attack.onset_m >= world.distance_m):
        raise ScenarioError(f"{names['onset_m']} {attack.onset_m:g}: past the end of the route "
                            f"(it ends after {world.distance_m:g} m driven)")


def defence_for(baseline: str, rule: DecisionRule = DecisionRule.SAMPLE,
                acc_dwell_s: float = 0.0, seed: int = 0,
                defended: tuple[int, ...] = (3,),
                detector_model: str | None = None,
                fallback: Fallback = Fallback.ACC, chance_rates: str = "card"
                ) -> DefenceConfig:
    """The defender of one baseline, on vehicle 3 (the paper) or on each of ``defended``;
    ``fallback``: what leaving CACC means (ACC, or Ploeg's degraded CACC)."""
    try:
        b = baseline_of(baseline)
    except BaselineError as err:
        raise ScenarioError(str(err)) from None
    policy = PolicyConfig(defender=b.defender, rule=rule, acc_dwell_s=acc_dwell_s, seed=seed,
                          fallback=fallback)
    return DefenceConfig(cycle=CycleConfig(payoffs=PayoffConfig(alpha_m=b.alpha_m),
                                           policy=policy), defended=defended,
                         detector_model=detector_model, chance_rates=chance_rates)


def scenario_for_baseline(base: Scenario, baseline: str) -> Scenario:
    """A baseline that is not attacked (the ideal one) is the same world with no attack."""
    if not baseline_of(baseline).attacked:
        return replace(base, attack=replace(base.attack, kind=AttackKind.NONE))
    return base
