"""Every parameter of a virtual-time run, by a dotted name: what a study's grid, ranges and
fixed values address.

    world.<field>     WorldConfig (distance_m, cruise_mps, traffic, radar noise, ...)
    vehicle.type      car or truck (sim_harness.model.dynamics), every vehicle, and
    vehicle.<field>   VehicleParams (length, engine lag, dead time, limits) over it
    vehicles          a mixed platoon: a type per vehicle, the leader first
    cacc.<field>      PATH CACC gains          acc.<field>  the radar ACC's gains
    ploeg.<field>, paper_acc.<field>, dcacc.<field>   Ploeg's CACC, the paper's ACC, dCACC
                      (world.cooperative, world.acc_law choose the laws)
    attack.<field>    AttackConfig (kind, gamma, vmax_mps or vmax_kmh, onset_m, ...)
    detector.model    stochastic, a shipped ONNX detector's name, a path, or legacy or
                      catch (the plausibility checks)
    detector.centre_mps, detector.width_mps   the stochastic stand-in's lateness
    detector.chance_rates   the rates of the model's card the game takes: card, min or an
                      attack's name (onboard.runtime.model_card.chance_rates)
    payoffs.<field>   the defender's eq. 2-6 (alpha_m, ..., k_c; k_c = "auto" is the smallest
                      clear of alpha_d + alpha_m - beta_t: max(25, that + 5))
    policy.<field>    the decision rule (rule, threshold, acc_dwell_s, rule_hold_s)
    spacing.<field>, validity.<field>, window.<field>, rates.<field>   the cycle core's
                      (validity.beacon_interval_s is the radio's: channel.beacon_interval_s)
    channel.profile   ideal, plexe, lossy, bursty or jammed (sim_harness.model.channel), and
    channel.<field>   any of its parameters over the profile
    sensors.profile   paper, ideal, veremi or production (sim_harness.model.sensors), and
    sensors.<field>   any of its parameters over the profile (radar_range_m among them)
    defended          the followers that run the defender, e.g. [2, 3, 4]

A run is a scenario, a defender (a baseline of ``sim_harness.plan.scenarios``, or ``game`` with
the payoffs as given), the parameters and a seed; :func:`plan` builds it, and a value of the
wrong type or out of range is refused naming the parameter, before anything runs.
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
import math
import typing
from collections.abc import Mapping
from dataclasses import dataclass, replace
from enum import Enum
from pathlib import Path
from typing import Any

from onboard.core.config import CycleConfig, DecisionRule, DefenderKind
from onboard.core.payoffs import PayoffConfig
from onboard.core.schema import describe
from sim_harness.attack.catalog import ThreatError
from sim_harness.attack.strategy import KMH, AttackConfig, AttackKind
from sim_harness.plan.baselines import NAMES
from sim_harness.plan.scenarios import (
    STUDY_NAMES,
    Scenario,
    ScenarioError,
    check_run,
    defence_for,
    scenario,
    scenario_for_baseline,
)
from sim_harness.virtual.world import DefenceConfig, WorldConfig

DEFENDERS = NAMES  # game: game_am30, its payoffs as the study sets them


# the world's sections a study sets field by field (``vehicle.*`` over every vehicle of a
# mixed platoon)
WORLD_SECTIONS = ("vehicle", "cacc", "acc", "ploeg", "paper_acc", "dcacc", "manoeuvre")


class PlanError(ValueError):
    """A run (or a study) that cannot be planned: the message names the parameter, value or
    section, as the caller names it."""


@dataclass(frozen=True, slots=True)
class RunPlan:
    """One run, planned: its scenario (world and attack), defence and seed; ``defender`` is
    the baseline it was planned for (``game`` stays ``game``)."""

    scenario: Scenario
    defence: DefenceConfig
    seed: int
    defender: str = ""


def _scalar_fields(cls: type) -> dict[str, Any]:
    hints = typing.get_type_hints(cls)
    return {f.name: hints[f.name] for f in dataclasses.fields(cls)
            if not dataclasses.is_dataclass(hints[f.name])}


def _types() -> dict[str, Any]:
    """Every parameter name and its type."""
    from onboard.core.config import (
        DetectorRates,
        PolicyConfig,
        SpacingConfig,
        ValidityConfig,
    )
    from onboard.core.features import WindowConfig
    from sim_harness.model.channel import ChannelConfig
    from sim_harness.model.controllers import (
        AccGains,
        CaccGains,
        DcaccGains,
        ManoeuvreGains,
        PaperAccGains,
        PloegGains,
    )
    from sim_harness.model.dynamics import VehicleParams
    from sim_harness.model.sensors import SensorConfig

    spaces: dict[str, type] = {"world": WorldConfig, "vehicle": VehicleParams,
                               "cacc": CaccGains, "acc": AccGains, "ploeg": PloegGains,
                               "paper_acc": PaperAccGains, "dcacc": DcaccGains,
                               "manoeuvre": ManoeuvreGains,
                               "attack": AttackConfig,
                               "payoffs": PayoffConfig, "policy": PolicyConfig,
                               "spacing": SpacingConfig, "validity": ValidityConfig,
                               "window": WindowConfig, "rates": DetectorRates,
                               "channel": ChannelConfig, "sensors": SensorConfig}
    out: dict[str, Any] = {}
    for space, cls in spaces.items():
        for name, tp in _scalar_fields(cls).items():
            if (space, name) in (("policy", "defender"), ("policy", "seed"),
                                 ("attack", "seed"), ("validity", "beacon_interval_s"),
                                 ("spacing", "desired_gap_m"), ("spacing", "time_gap_s"),
                                 ("attack", "params")):
                # the defender's name, the run's seed, the radio and the cooperative law's
                # spacing policy (cacc.desired_gap_m, ploeg.*) decide these; the attack's
                # parameters are threat.<name>
                continue
            out[f"{space}.{name}"] = tp
    from sim_harness.attack.catalog import CATALOG

    for spec in CATALOG.values():  # the catalog's parameters (BoilingFrog's gamma and vmax
        for param in spec.params:  # are attack.gamma and attack.vmax_*)
            if (spec.name, param.name) not in (("BoilingFrog", "gamma"), ("BoilingFrog", "vmax")):
                out[f"threat.{param.name}"] = str if param.choices else float
    out["channel.profile"] = str
    out["sensors.profile"] = str
    out["guard.profile"] = str
    out["vehicle.type"] = str
    out["vehicles"] = tuple[str | dict[str, float], ...]
    out["attack.vmax_kmh"] = float
    out["detector.model"] = str
    out["detector.chance_rates"] = str
    out["detector.centre_mps"] = float
    out["detector.width_mps"] = float
    out["defended"] = tuple[int, ...]
    return out


PARAMETERS: dict[str, Any] = _types()


def check_name(name: str) -> None:
    if name not in PARAMETERS:
        close = difflib.get_close_matches(name, list(PARAMETERS), n=3)
        raise PlanError(f"unknown parameter {name!r}"
                         + (f"; did you mean {', '.join(close)}?" if close else
                            "; see platoon-sim sweep --parameters"))


def coerce(name: str, value: Any) -> Any:
    """A study file's value as the parameter's type (TOML integers for floats, strings for
    enums, lists for tuples); a value that cannot be one is refused naming the parameter.
    ``threat.<name>`` is the attack's to judge: the attack the run plans knows its own
    parameters, and refuses others naming them."""
    if name.startswith("threat.") and name not in PARAMETERS:
        if isinstance(value, bool) or not isinstance(value, int | float | str):
            raise PlanError(f"{name} must be a number or a word, got {value!r}")
        return value
    check_name(name)
    tp = PARAMETERS[name]
    if name == "payoffs.k_c" and value == "auto":
        return value
    wrong = PlanError(f"{name} must be {describe(tp)}, got {value!r}")
    if isinstance(value, bool) and tp is not bool:
        raise wrong
    if tp == float | None:  # an optional number (its default, None, is not written)
        tp = float
    if tp is float:
        if not isinstance(value, int | float) or not math.isfinite(value):
            raise wrong
        return float(value)
    if isinstance(tp, type) and issubclass(tp, Enum):
        try:
            return tp(value)
        except ValueError:
            raise wrong from None
    if name == "vehicles":  # a type, or a table of a type and fields, per vehicle
        if not isinstance(value, list | tuple) or not all(isinstance(v, str | dict)
                                                           for v in value):
            raise wrong
        return tuple(value)
    if typing.get_origin(tp) is tuple:
        if not isinstance(value, list | tuple) or not all(
                isinstance(v, int) and not isinstance(v, bool) for v in value):
            raise wrong
        return tuple(value)
    if not isinstance(value, tp):
        raise wrong
    return value


def _set(obj: Any, field: str, value: Any, name: str) -> Any:
    try:
        return replace(obj, **{field: value})
    except (ValueError, TypeError) as err:  # ConfigError is a ValueError
        raise PlanError(f"{name} = {value!r}: {err}") from None


def auto_k_c(payoffs: dict[str, float]) -> float:
    """The k_c an alpha_m needs: clear of alpha_d + alpha_m - beta_t by 5, and at least
    the default 25 (docs/design.md, the k_c floor)."""
    return max(25.0, payoffs["alpha_d"] + payoffs["alpha_m"] - payoffs["beta_t"] + 5.0)


def _with_defaults(defaults: tuple[tuple[str, object], ...], params: dict[str, Any]
                   ) -> dict[str, Any]:
    """The run's settings over its guard profile's (``guard.profile``, the run's or the
    scenario's), over the scenario's own."""
    from sim_harness.plan.scenarios import GUARD_PROFILES

    own = {name: coerce(name, value) for name, value in defaults}
    profile = params.get("guard.profile", own.get("guard.profile"))
    merged = dict(own)
    if profile is not None:
        if profile not in GUARD_PROFILES:
            raise PlanError(f"guard.profile {profile!r}: not a guard profile; known: "
                            f"{', '.join(GUARD_PROFILES)}")
        merged.update({name: coerce(name, value) for name, value in GUARD_PROFILES[profile]})
    merged.update(params)
    merged.pop("guard.profile", None)
    return merged


def in_papers_world(world: WorldConfig) -> bool:
    """The paper's world: the ideal radio, the paper's sensors, the paper's car."""
    from sim_harness.model.channel import ChannelConfig
    from sim_harness.model.dynamics import VehicleParams
    from sim_harness.model.sensors import SensorConfig

    return (world.channel == ChannelConfig() and world.sensors == SensorConfig()
            and world.vehicle == VehicleParams()
            and all(v == VehicleParams() for v in world.vehicles))


def plan(scenario_name: str, defender: str, params: dict[str, Any], seed: int,
         names: Mapping[str, str] = STUDY_NAMES) -> RunPlan:
    """The run a scenario, a defender (a baseline's name), overrides by dotted name and a
    seed stand for (:func:`_plan`). ``guard.profile`` ``auto`` (or none given, where the
    scenario names none): the paper's guard in the paper's world (:func:`in_papers_world`),
    the road's anywhere else."""
    profile = params.get("guard.profile", "auto")
    if profile == "auto":
        try:
            named = dict(scenario(scenario_name).defaults).get("guard.profile")
        except ScenarioError:
            named = None
        if named is None:
            first = _plan(scenario_name, defender, {**params, "guard.profile": "paper"}, seed,
                          names)
            if in_papers_world(first.scenario.world):
                return first
            return _plan(scenario_name, defender, {**params, "guard.profile": "road"}, seed,
                         names)
        params = {k: v for k, v in params.items() if k != "guard.profile"}
    return _plan(scenario_name, defender, params, seed, names)


def _plan(scenario_name: str, defender: str, params: dict[str, Any], seed: int,
          names: Mapping[str, str] = STUDY_NAMES) -> RunPlan:
    """The run a scenario, a defender (a baseline's name), overrides by dotted name and a
    seed stand for: every command's one way from a scenario to a run (the CLI's flags are
    overrides too: ``sim_harness.cli.args.overrides_from_args``). ``params`` are coerced
    values (:func:`coerce`); every check is made here, once, and an error names the setting
    as ``names`` call it (the study's dotted names by default, the CLI's flags)."""
    try:
        sc = scenario(scenario_name)
    except ScenarioError as err:
        raise PlanError(str(err)) from None
    if defender not in DEFENDERS:
        raise PlanError(f"unknown defender {defender!r}; known: {', '.join(DEFENDERS)}")
    sc = scenario_for_baseline(sc, defender)
    params = _with_defaults(sc.defaults, params)
    defence = defence_for(defender, seed=seed)
    world, attack, cycle = sc.world, sc.attack, defence.cycle
    detector: dict[str, Any] = {"model": None, "centre_mps": defence.detector_centre_mps,
                                "width_mps": defence.detector_width_mps,
                                "chance_rates": "card"}
    defended = defence.defended
    if "channel.profile" in params:  # the profile first, its parameters over it
        from sim_harness.model.channel import ChannelError, channel_config

        try:
            world = replace(world, channel=channel_config(params["channel.profile"]))
        except ChannelError as err:
            raise PlanError(str(err)) from None
    if "vehicle.type" in params or "vehicles" in params:  # the types first, fields over
        from sim_harness.model.dynamics import VehicleError, vehicle_config

        try:
            if "vehicle.type" in params:
                world = replace(world, vehicle=vehicle_config(params["vehicle.type"]))
            if "vehicles" in params:
                world = replace(world, vehicles=tuple(vehicle_config(t)
                                                      for t in params["vehicles"]))
        except (VehicleError, ValueError) as err:  # a field, or not one per vehicle
            raise PlanError(str(err)) from None
    if "sensors.profile" in params:
        from sim_harness.model.sensors import SensorError, sensor_config

        try:
            world = replace(world, sensors=sensor_config(params["sensors.profile"]))
        except SensorError as err:
            raise PlanError(str(err)) from None
    # payoffs are checked together (alpha_m and the k_c it needs are one setting)
    payoffs = {f.name: getattr(cycle.payoffs, f.name)
               for f in dataclasses.fields(PayoffConfig)}
    for name in sorted(params):  # a fixed order: the same run whatever the file's order
        value = params[name]
        space, _, field = name.partition(".")
        if name == "defended":
            defended = value
        elif name in ("channel.profile", "sensors.profile", "vehicle.type", "vehicles"):
            continue
        elif name == "attack.vmax_kmh":
            attack = _set(attack, "vmax_mps", value * KMH, name)
        elif space == "detector":
            detector[field] = None if field == "model" and value == "stochastic" else value
        elif space == "world":
            world = _set(world, field, value, name)
        elif space == "channel":  # its errors name the parameter and the value
            try:
                world = replace(world, channel=replace(world.channel, **{field: value}))
            except ValueError as err:
                raise PlanError(str(err)) from None
        elif space == "sensors":
            from sim_harness.model.sensors import SensorError, with_fields

            try:
                world = replace(world, sensors=with_fields(world.sensors, {field: value}))
            except SensorError as err:
                raise PlanError(str(err)) from None
        elif space == "vehicle" and world.vehicles:  # over every vehicle of a mixed platoon
            world = replace(world, vehicles=tuple(_set(p, field, value, name)
                                                  for p in world.vehicles))
        elif space in WORLD_SECTIONS:
            world = replace(world, **{space: _set(getattr(world, space), field, value, name)})
        elif name == "attack.threat":  # another attack: its own parameters, not the last's
            attack = _set(replace(attack, params=()), "threat", value, name)
        elif space == "threat":
            try:
                attack = attack.with_params({field: value})
            except ThreatError as err:
                raise PlanError(str(err)) from None
        elif space == "attack":
            attack = _set(attack, field, value, name)
        elif space == "payoffs":
            payoffs[field] = value
        else:  # policy, spacing, validity, window, rates: sections of the cycle config
            cycle = _set(cycle, space, _set(getattr(cycle, space), field, value, name), name)
    if payoffs["k_c"] == "auto":
        payoffs["k_c"] = auto_k_c(payoffs)
    try:
        cycle = replace(cycle, payoffs=PayoffConfig(**payoffs))
    except ValueError as err:
        hint = "" if "payoffs.k_c" in params else ' (set payoffs.k_c, or payoffs.k_c = "auto")'
        raise PlanError(f"payoffs: {err}{hint}") from None
    if defender == "ideal":
        attack = replace(attack, kind=AttackKind.NONE)
    sender_length_m = world.vehicle_of(attack.sender_id - 1).length_m \
        if 1 <= attack.sender_id <= world.n_vehicles else attack.vehicle_length_m
    if "attack.vehicle_length_m" not in params and sender_length_m != attack.vehicle_length_m:
        attack = replace(attack, vehicle_length_m=sender_length_m)  # the gap it estimates
    try:
        check_run(world, attack, tuple(defended), names)
    except ScenarioError as err:
        raise PlanError(str(err)) from None
    model = _model(detector["model"])
    cycle = _with_model_window(cycle, model, params)
    defence = _set(defence, "cycle", cycle, "cycle")
    defence = replace(defence, defended=tuple(defended),
                      detector_model=model,
                      detector_centre_mps=detector["centre_mps"],
                      detector_width_mps=detector["width_mps"],
                      chance_rates=detector["chance_rates"],
                      detector_world=world_of(world))
    if defence.chance_rates != "card":
        _check_chance(defence.detector_model, defence.chance_rates)
    return RunPlan(replace(sc, world=world, attack=attack), defence, seed, defender)


def world_of(world: WorldConfig) -> str:
    """The world a detector's card names rates by (onboard.runtime.model_card.world_key):
    the sensor profile and the radio profile the world runs, or "" where either is not a
    profile as shipped (the card's own rates then)."""
    from onboard.runtime.model_card import world_key
    from sim_harness.model.channel import PROFILES as CHANNELS
    from sim_harness.model.sensors import PROFILES as SENSORS

    sensors = next((name for name, cfg in SENSORS.items() if cfg == world.sensors), None)
    channel = next((name for name, cfg in CHANNELS.items() if cfg == world.channel), None)
    return "" if sensors is None or channel is None else world_key(sensors, channel)


def _with_model_window(cycle: CycleConfig, model: str | None, params: dict[str, Any]
                       ) -> CycleConfig:
    """The cycle's feature window that of the model's card (a detector for the road names
    its own: its CUSUMs' drifts), unless the run sets ``window.*``, which must then agree."""
    if model is None or is_check(model):
        return cycle
    window = _card_window(model)
    if window is None or window == cycle.window:
        return cycle
    set_here = sorted(name for name in params if name.startswith("window."))
    if set_here:
        raise PlanError(f"{', '.join(set_here)}: detector.model {Path(model).stem} was "
                        f"trained on the feature window {window}, and the run's is "
                        f"{cycle.window}; leave window.* unset to take the model's")
    return replace(cycle, window=window)


def is_check(model: str) -> bool:
    from onboard.core.checks import CHECK_DETECTORS

    return model in CHECK_DETECTORS


@functools.lru_cache(maxsize=32)
def _card_window(model: str) -> Any:
    from onboard.runtime.model_card import load_card

    return load_card(Path(model))[0].window


def _model(name: str | None) -> str | None:
    from onboard.core.checks import CHECK_DETECTORS

    if name is None or name in CHECK_DETECTORS:  # the plausibility checks: no model file
        return name
    return _resolved_model(name)


@functools.lru_cache(maxsize=64)
def _check_chance(model: str | None, choice: str) -> None:
    from onboard.runtime.model_card import ModelCardError
    from onboard.runtime.scorers import chance_rates_of

    if model is None:
        raise PlanError(f"detector.chance_rates = {choice!r}: the stochastic detector has "
                         "only its own rates; set detector.model")
    try:
        chance_rates_of(model, choice)
    except ModelCardError as err:
        raise PlanError(f"detector.chance_rates = {choice!r}: {err}") from None


@functools.lru_cache(maxsize=32)
def _resolved_model(name: str) -> str:
    from onboard.runtime.model_card import ModelCardError, checked_model
    from onboard.runtime.resources import ResourceError

    try:
        return str(checked_model(name))
    except (ModelCardError, ResourceError) as err:
        raise PlanError(f"detector.model = {name!r}: {err}") from None


def describe_parameters() -> list[str]:
    """``name: type`` of every parameter, for --parameters."""
    return [f"{name}: {describe(tp)}" for name, tp in sorted(PARAMETERS.items())]


__all__ = [
    "DEFENDERS",
    "PARAMETERS",
    "DecisionRule",
    "DefenderKind",
    "PlanError",
    "RunPlan",
    "check_name",
    "coerce",
    "describe_parameters",
    "plan",
]
