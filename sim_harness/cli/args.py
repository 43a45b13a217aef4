"""Argument helpers shared by the scenario subcommands."""

from __future__ import annotations

import argparse
import contextlib
from collections.abc import Mapping
from dataclasses import replace
from pathlib import Path
from typing import Any

from onboard.core.checks import CHECK_DETECTORS
from onboard.core.config import DecisionRule, Fallback
from onboard.runtime.cliutil import (
    UsageError,
    int_at_least,
    non_negative_float,
    positive_float,
    positive_int,
)
from sim_harness.attack.catalog import ThreatError, parse_params
from sim_harness.attack.strategy import AttackKind
from sim_harness.experiments.pool import Job
from sim_harness.model.channel import ChannelConfig
from sim_harness.model.controllers import AccLaw, Cooperative
from sim_harness.model.sensors import SensorConfig
from sim_harness.model.traffic import TrafficLevel
from sim_harness.plan.params import PlanError, coerce, plan
from sim_harness.plan.scenarios import CLI_NAMES, SCENARIOS


def vehicle_ids(text: str) -> tuple[int, ...]:
    try:
        ids = tuple(int(part) for part in text.split(",") if part.strip())
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"not a list of vehicle ids: {text!r}") from err
    if not ids or any(i < 2 or i > 4 for i in ids):
        raise argparse.ArgumentTypeError(f"followers are vehicles 2, 3 and 4, got {text!r}")
    return tuple(sorted(set(ids)))


def add_scenario_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", help=f"one of {', '.join(SCENARIOS)}")
    p.add_argument("--seed", type=int_at_least(0), default=0, help="first seed (default 0)")
    p.add_argument("--seeds", type=positive_int, default=1, help="number of seeds (default 1)")
    p.add_argument("--gamma", type=positive_float, help="attack growth per step (default 0.001)")
    p.add_argument("--vmax-kmh", type=positive_float, help="attack cap, km/h (default 10)")
    p.add_argument("--onset-m", type=non_negative_float,
                   help="attack onset: metres the attacked vehicle has driven (default: the "
                   "scenario's, 500 m for S1 and S2, 4000 m for S3)")
    p.add_argument("--traffic", choices=[t.value for t in TrafficLevel],
                   help="merges in front of the leader (default: the scenario's: none for "
                   "S1 and S2, heavy for S3)")
    p.add_argument("--attacker", choices=[k.value for k in AttackKind if k is not AttackKind.NONE],
                   help="greedy or intelligent (default: the scenario's)")
    p.add_argument("--no-attack", action="store_true", help="run without the attacker")
    add_threat_arguments(p)
    p.add_argument("--policy", choices=[r.value for r in DecisionRule], default="sample",
                   help="how the game's mixed strategy becomes a mode (default sample)")
    p.add_argument("--dwell-s", type=non_negative_float, default=0.0,
                   help="minimum time in ACC once entered (default 0)")
    p.add_argument("--defend", type=vehicle_ids, default=(3,), metavar="IDS",
                   help="followers that run the defender, e.g. 2,3,4 (default 3, the paper)")
    add_detector_argument(p)
    add_channel_arguments(p)
    add_controller_arguments(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--plot", metavar="DIR", help="write PNG plots into DIR")
    p.add_argument("--mcap", metavar="PATH", help="record every topic of each run to MCAP "
                   "(Foxglove, PlotJuggler): a .mcap file for one run, else a directory with "
                   "one file a run (the viz extra)")


def overrides_from_args(args: argparse.Namespace) -> dict[str, Any]:
    """The scenario flags as the plan's dotted overrides (``platoon-sim sweep --parameters``
    lists every name): ``--gamma`` is ``attack.gamma``, ``--traffic`` ``world.traffic``,
    ``--attack-param K=V`` ``threat.K``, ``--channel`` ``channel.profile`` and its
    parameters, ``--detector`` ``detector.model``, and so on. What a flag names (a detector,
    a channel file, chance rates) is checked here, so its error names the flag."""
    out: dict[str, Any] = {}

    def put(name: str, value: object) -> None:
        if value is not None:
            out[name] = value

    put("attack.gamma", args.gamma)
    put("attack.vmax_kmh", args.vmax_kmh)
    put("attack.onset_m", args.onset_m)
    put("attack.onset_s", args.onset_s)
    put("world.traffic", args.traffic)
    put("attack.kind", "none" if args.no_attack else args.attacker)
    put("attack.threat", args.attack)
    try:
        for key, value in parse_params(args.attack_param).items():
            out[f"threat.{key}"] = _toml_value(value)
    except ThreatError as err:
        raise UsageError(str(err)) from None
    if args.all_links:
        out["attack.all_links"] = True
    if args.link is not None:
        out["attack.sender_id"], out["attack.receiver_id"] = args.link
    out["policy.rule"] = args.policy
    out["policy.acc_dwell_s"] = args.dwell_s
    out["policy.fallback"] = args.fallback
    out["defended"] = args.defend
    model = detector_model_from_args(args)
    out["detector.model"] = "stochastic" if model is None else model
    out["detector.chance_rates"] = chance_rates_from_args(args, model)
    out.update(world_overrides(args))
    return out


def world_overrides(args: argparse.Namespace) -> dict[str, Any]:
    """The world's flags as overrides: the radio (``--channel``, ``--channel-set``), the
    sensors (``--sensors``, ``--sensors-set``) and the laws (``--controller``, ``--acc``,
    ``--radar-range-m``)."""
    out = channel_overrides(args)
    out.update(sensor_overrides(args))
    out.update(vehicle_overrides(args))
    if getattr(args, "guard", None) is not None:
        out["guard.profile"] = args.guard
    for name, value in (("world.cooperative", args.controller), ("world.acc_law", args.acc),
                        ("sensors.radar_range_m", args.radar_range_m)):
        if value is not None:
            out[name] = value
    return out


def channel_overrides(args: argparse.Namespace) -> dict[str, Any]:
    """``--channel`` and ``--channel-set`` as ``channel.profile`` and ``channel.<key>``
    overrides (none for the default ideal radio); a bad one is refused naming --channel."""
    if args.channel is None and not args.channel_set:
        return {}  # the scenario's radio
    table = channel_table_from_args(args)
    checked_channel(args.channel or "ideal", table)  # its errors name --channel
    return _as_overrides("channel", table, "ideal", keep_profile=args.channel is not None)


def sensor_overrides(args: argparse.Namespace) -> dict[str, Any]:
    """``--sensors`` and ``--sensors-set`` as ``sensors.profile`` and ``sensors.<key>``
    overrides (none for the default, the paper's); a bad one is refused naming --sensors."""
    if args.sensors is None and not args.sensors_set:
        return {}  # the scenario's sensors
    table = sensor_table_from_args(args)
    checked_sensors(args.sensors or "paper", table)  # its errors name --sensors
    return _as_overrides("sensors", table, "paper", keep_profile=args.sensors is not None)


def _as_overrides(section: str, table: dict[str, object], default: str,
                  keep_profile: bool = True) -> dict[str, Any]:
    """A checked ``[section]`` table as the plan's ``section.profile`` and
    ``section.<key>`` overrides (``keep_profile`` False: only the keys, over the scenario's
    own profile)."""
    rest = dict(table)
    profile = rest.pop("profile", default)
    out: dict[str, Any] = {f"{section}.profile": profile} if keep_profile else {}
    out.update({f"{section}.{key}": value for key, value in rest.items()})
    return out


def vehicle_overrides(args: argparse.Namespace) -> dict[str, Any]:
    """``--vehicle``: a type for every vehicle (``vehicle.type``), a type per vehicle
    (``vehicles``, the leader first), or a TOML file with a ``[vehicle]`` table (``type`` and
    fields over it, every vehicle) and/or ``[[vehicles]]`` (one table a vehicle)."""
    from pathlib import Path

    from sim_harness.model.dynamics import VEHICLES, VehicleError, vehicle_config

    spec: str | None = getattr(args, "vehicle", None)
    if spec is None:
        return {}  # the scenario's vehicles
    out: dict[str, Any] = {}
    if spec.endswith(".toml") or Path(spec).exists():
        doc = _config_file("vehicle", spec)
        if "vehicle" not in doc and "vehicles" not in doc:  # other tables: other flags'
            raise UsageError(f"--vehicle {spec}: no [vehicle] table and no [[vehicles]] "
                             "tables")
        table = doc.get("vehicle", {})
        each = doc.get("vehicles", [])
        if not isinstance(table, dict) or not isinstance(each, list):
            raise UsageError(f"--vehicle {spec}: [vehicle] is a table, [[vehicles]] a list")
        try:
            vehicle_config(table)
            for one in each:
                vehicle_config(one)
        except (VehicleError, TypeError, ValueError) as err:
            raise UsageError(f"--vehicle {spec}: {err}") from None
        table = dict(table)
        out["vehicle.type"] = table.pop("type", "car")
        out.update({f"vehicle.{k}": v for k, v in table.items()})
        if each:
            out["vehicles"] = list(each)
        return out
    names = [part.strip() for part in spec.split(",")]
    for name in names:
        if name not in VEHICLES:
            raise UsageError(f"--vehicle {spec}: unknown vehicle type {name!r}; known: "
                             f"{', '.join(VEHICLES)}, or a TOML file")
    if len(names) == 1:
        return {"vehicle.type": names[0]}
    return {"vehicles": names}


def cli_job(scenario_name: str, defender: str, seed: int, overrides: dict[str, Any],
            record: bool = True) -> Job:
    """The run of one defender and seed, through the one plan; its errors as the CLI's."""
    try:
        coerced = {name: coerce(name, value) for name, value in overrides.items()}
        return Job(plan(scenario_name, defender, coerced, seed, CLI_NAMES), record)
    except PlanError as err:
        raise UsageError(str(err)) from None


def with_mcap(jobs: list[Job], path: str | None) -> list[Job]:
    """Each job with its MCAP file: ``path`` itself for one run (a name ending .mcap), else
    one file a run in the directory ``path``, named by scenario, defender and seed."""
    if path is None:
        return jobs
    from onboard.viz.sink import require_sdk

    require_sdk()  # before any run: the error, not a run's worth of work lost
    target = Path(path)
    if target.suffix == ".mcap":
        if len(jobs) > 1:
            raise UsageError(f"--mcap {path}: {len(jobs)} runs need a directory, one file a "
                             f"run")
        return [replace(jobs[0], mcap=str(target))]
    if target.exists() and not target.is_dir():
        raise UsageError(f"--mcap {path}: not a directory (one run's file ends in .mcap)")
    return [replace(job, mcap=str(target / f"{job.plan.scenario.name}_{job.plan.defender}"
                                            f"_seed{job.plan.seed}.mcap")) for job in jobs]


def attack_link(text: str) -> tuple[int, int]:
    sender, sep, receiver = text.partition("->")
    try:
        if not sep:
            raise ValueError
        return int(sender), int(receiver)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a link SENDER->RECEIVER: {text!r}") from None


def add_threat_arguments(p: argparse.ArgumentParser) -> None:
    """--attack NAME and its parameters: the catalog (platoon-sim attacks lists it)."""
    p.add_argument("--attack", metavar="NAME",
                   help="what the attacker does to the beacons: an attack of the catalog "
                   "(platoon-sim attacks lists them; default: the scenario's BoilingFrog)")
    p.add_argument("--attack-param", action="append", default=[], metavar="KEY=VALUE",
                   help="a parameter of the attack (repeatable; its defaults otherwise)")
    p.add_argument("--link", type=attack_link, metavar="S->R",
                   help="the attacked link (default 2->3, the paper's)")
    p.add_argument("--all-links", action="store_true",
                   help="attack every receiver of the sender's beacons, not only the link's")
    p.add_argument("--onset-s", type=non_negative_float,
                   help="attack onset in seconds of the run (with --onset-m: whichever "
                   "comes first)")


def add_controller_arguments(p: argparse.ArgumentParser, fallback: bool = True) -> None:
    p.add_argument("--controller", choices=[c.value for c in Cooperative],
                   help="the cooperative law: path (PATH CACC, 2 m, the paper's) or ploeg "
                   "(Ploeg's CACC, 0.5 s time gap); default: the scenario's (path)")
    p.add_argument("--acc", choices=[a.value for a in AccLaw],
                   help="the sensor-only law: paper (KP 1, KI -0.25, 2 m, on a 20 m radar) "
                   "or rajamani (1.2 s time gap, on a 200 m radar); default: the "
                   "scenario's")
    p.add_argument("--radar-range-m", type=positive_float,
                   help="beyond it the radar sees no target (default: the ACC law's radar)")
    if fallback:
        p.add_argument("--fallback", choices=[f.value for f in Fallback], default="acc",
                       help="what a follower drives when it leaves CACC: acc, or dcacc "
                       "(Ploeg's degraded CACC on the radar, 1 s time gap); default acc")


def add_detector_argument(p: argparse.ArgumentParser, live: bool = False,
                          matrix: bool = False) -> None:
    if live:  # a daemon runs an ONNX model; the stochastic stand-in cannot run live
        p.add_argument("--detector", default="residual_cusum", metavar="MODEL",
                       help="residual_cusum, residual_cusum_all, paper_dnn or paper_dnn_cacc "
                       "(the ONNX models in models/; each also as NAME_road, trained for "
                       "production sensors), or a path to an .onnx with its card")
        return
    p.add_argument("--detector", default="stochastic", metavar="MODEL",
                   help="stochastic (the calibrated model of the paper's detector, default), "
                   "residual_cusum, residual_cusum_all, paper_dnn or paper_dnn_cacc (the "
                   "ONNX models in models/), legacy or "
                   "catch (the plausibility checks: any fails, or confidence-weighted); "
                   "each also as NAME_road, trained or re-thresholded for production "
                   "sensors (the chance node takes the run's world's rates); or "
                   "a path to an .onnx with its card")
    p.add_argument("--chance-rates", default="card", metavar="card|min|ATTACK",
                   help="the rates the game's chance node takes from the detector's card: "
                   "card (on the attack it was trained on, or on the run's world where "
                   "the card has it: default), min (its least recall "
                   "over the characterised catalog) or an attack's name (platoon-sim detector "
                   "characterise makes them)" + ("; attack: each cell's own" if matrix else ""))


def detector_model_from_args(args: argparse.Namespace) -> str | None:
    """None for the stochastic model, else the path of an ONNX model whose card loads."""
    name = args.detector
    if name == "stochastic":
        return None
    if name in CHECK_DETECTORS:  # the plausibility checks
        return name
    from onboard.runtime.model_card import ModelCardError, checked_model
    from onboard.runtime.resources import ResourceError

    try:
        return str(checked_model(name))
    except (ModelCardError, ResourceError) as err:
        raise UsageError(f"--detector {name}: {err}") from err


def chance_rates_from_args(args: argparse.Namespace, model: str | None,
                           attacks: tuple[str, ...] = ()) -> str:
    """``--chance-rates``, checked against the card of ``model`` (``attack``: against each of
    ``attacks``); the stochastic model has only its own rates."""
    choice: str = args.chance_rates
    if choice == "card":
        return choice
    if model is None:
        raise UsageError(f"--chance-rates {choice}: the stochastic detector has only its own "
                         "rates (card); name an ONNX model or the checks with --detector")
    from onboard.runtime.model_card import ModelCardError
    from onboard.runtime.resources import ResourceError
    from onboard.runtime.scorers import chance_rates_of

    wanted = [a for a in attacks if a != "none"] if choice == "attack" else [choice]
    if choice == "attack" and not attacks:
        raise UsageError("--chance-rates attack: only the matrix has an attack per cell")
    try:
        for one in wanted:
            chance_rates_of(model, one)
    except (ModelCardError, ResourceError) as err:
        raise UsageError(f"--chance-rates {choice}: {err}") from None
    return choice


CHANNEL_HELP = ("the V2V radio: ideal (every beacon, at 100 Hz, at once: the paper's, "
                "S1-S3's), plexe (802.11p at 10 Hz as Plexe's example: 200 bytes, 6 Mbps, "
                "free space at 5.89 GHz, 100 mW, -95 dBm), lossy (plexe, Bernoulli 0.1), bursty "
                "(plexe, Gilbert-Elliott bursts, 0.1 on average), jammed (plexe, a jammer "
                "beside the route from 30 s to 60 s), or a TOML file with a [channel] table "
                "(profile = NAME and parameters over it); platoon-sim channel lists them. "
                "Default: the scenario's")


SENSORS_HELP = ("what the vehicles measure: paper (the paper's radar, white noise 0.3 m "
                "and 0.3 m/s, everything else exact: S1-S3's), ideal (no error at all), "
                "veremi (F2MD's veremiConf: GNSS a bounded walk in a 3-5 m confidence, speed "
                "error 0.16 %% of the speed), production (a 2.5 m CEP GNSS, 0.5 %% odometer "
                "scale error, a 77 GHz tracker at 72 ms with AR(1) errors, NTP clocks), or a "
                "TOML file with a [sensors] table (profile = NAME and parameters over it); "
                "platoon-sim sensors lists them. Default: the scenario's")


def add_channel_arguments(p: argparse.ArgumentParser) -> None:
    """The world's radio and sensors: --channel, --channel-set, --sensors, --sensors-set."""
    p.add_argument("--channel", metavar="PROFILE|FILE", help=CHANNEL_HELP)
    p.add_argument("--channel-set", action="append", default=[], metavar="KEY=VALUE",
                   help="one channel parameter over the profile, e.g. p_loss=0.2 "
                   "(repeatable)")
    p.add_argument("--sensors", metavar="PROFILE|FILE", help=SENSORS_HELP)
    p.add_argument("--vehicle", metavar="TYPE|T1,T2,..|FILE",
                   help="the vehicles: car (Plexe's and the paper's: 4 m, lag 0.5 s, "
                   "S1-S3's), truck (a 40 t articulated truck: 16.5 m, lag 0.8 s, a 0.3 s "
                   "dead time, 0.8 / 5.5 m/s^2), a type per vehicle (leader first: "
                   "truck,truck,car,truck), or a TOML file with a [vehicle] table (type and "
                   "fields over it) and/or [[vehicles]] tables")
    p.add_argument("--sensors-set", action="append", default=[], metavar="KEY=VALUE",
                   help="one sensor parameter over the profile, e.g. gnss_sigma_m=1.5 "
                   "(repeatable)")
    p.add_argument("--guard", choices=("auto", "paper", "road"),
                   help="how the guard and the vehicles handle a lossy radio and real sensors: "
                   "paper (a jump to the fallback law and straight back, eq. 6 on the "
                   "filtered error) or road (transitions as manoeuvres, holds before a "
                   "return, a Kalman estimate judged where significant, PATH's relative "
                   "speed from the radar); auto, the default: paper in the paper's world "
                   "(the ideal radio, the paper's sensors and car), road anywhere else and "
                   "in the road scenario")


def _toml_value(text: str) -> object:
    import tomllib

    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text  # a bare word: a string (an enum's value)


def channel_table_from_args(args: argparse.Namespace) -> dict[str, object]:
    """``--channel`` (a profile or a TOML file) with each ``--channel-set`` over it, as the
    ``[channel]`` table it amounts to (``profile`` and the parameters over it)."""
    from sim_harness.model.channel import PROFILES

    return _profile_table("channel", args.channel or "ideal", args.channel_set, PROFILES,
                          "p_loss=0.2")


def sensor_table_from_args(args: argparse.Namespace) -> dict[str, object]:
    """``--sensors`` (a profile or a TOML file) with each ``--sensors-set`` over it, as
    the ``[sensors]`` table it amounts to."""
    from sim_harness.model.sensors import PROFILES

    return _profile_table("sensors", args.sensors or "paper", args.sensors_set, PROFILES,
                          "gnss_sigma_m=1.5")


def _profile_table(section: str, name: str, sets: list[str], profiles: Mapping[str, object],
                   example: str) -> dict[str, object]:
    """``--SECTION NAME`` (a profile, or a TOML file with a ``[SECTION]`` table) with each
    ``--SECTION-set KEY=VALUE`` over it."""
    from pathlib import Path

    spec: str | dict[str, object] = name
    if name not in profiles and (name.endswith(".toml") or Path(name).exists()):
        doc = _config_file(section, name)
        table = doc.get(section, doc)
        if not isinstance(table, dict):
            raise UsageError(f"--{section} {name}: [{section}] must be a table")
        spec = dict(table)
    table = {"profile": spec} if isinstance(spec, str) else dict(spec)
    for item in sets:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise UsageError(f"--{section}-set {item!r}: KEY=VALUE, e.g. {example}")
        table[key.strip()] = _toml_value(value.strip())
    return table


def channel_label(args: argparse.Namespace) -> str:
    """What a command's title calls the radio: ``--channel``'s, or the scenario's."""
    return args.channel or "the scenario's"


def channel_from_args(args: argparse.Namespace) -> ChannelConfig:
    """``--channel`` (a profile or a TOML file) with each ``--channel-set`` over it."""
    return checked_channel(args.channel or "ideal", channel_table_from_args(args))


def _config_file(flag: str, name: str) -> dict[str, Any]:
    """The TOML file ``--FLAG NAME`` names (a path, or a shipped example by its name),
    parsed; a UsageError naming the flag where it cannot be read."""
    import tomllib
    from pathlib import Path

    path = Path(name)
    if not path.exists() and path.parent == Path("."):  # a shipped example, by name
        from onboard.runtime.resources import ResourceError, config_path

        with contextlib.suppress(ResourceError):
            path = config_path(name)
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as err:
        raise UsageError(f"--{flag} {name}: {err}") from None


def checked_sensors(name: str, table: dict[str, object]) -> SensorConfig:
    """The sensors a ``[sensors]`` table makes, or a UsageError naming ``--sensors NAME``."""
    from sim_harness.model.sensors import SensorError, sensor_config

    try:
        return sensor_config(table)
    except SensorError as err:
        raise UsageError(f"--sensors {name}: {err}") from None


def checked_channel(name: str, table: dict[str, object]) -> ChannelConfig:
    """The channel a ``[channel]`` table makes, or a UsageError naming ``--channel NAME``."""
    from sim_harness.model.channel import ChannelError, channel_config

    try:
        return channel_config(table)
    except ChannelError as err:
        raise UsageError(f"--channel {name}: {err}") from None
