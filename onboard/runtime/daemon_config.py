"""The daemon's configuration: one TOML file, validated once at start into frozen dataclasses.

    vehicle_id = 3            # this follower; its predecessor and the leader below
    predecessor_id = 2
    leader_id = 1
    platoon_id = 1
    model = "models/residual_cusum.onnx"    # relative paths: to the config file

    [zenoh]                   # V2V
    mode = "peer"
    connect = ["tcp/127.0.0.1:7447"]
    listen = []
    config_file = ""          # optional json5 (access control, credentials); flags win
    beacon_key = "platoon/{platoon}/v2v/{sender}"   # where beacons are heard; a rig's
                              # radio medium uses "platoon/{platoon}/rx/{receiver}/v2v/{sender}"

    [can]
    interface = "zenoh"       # or "socketcan" with channel "vcan0"
    channel = "vehicle3"
    bitrate = 500000
    options = { connect = ["tcp/127.0.0.1:7448"] }

    [game]                    # eq. 2-6 (UtilityConfig)
    alpha_m = 30.0

    [policy]                  # PolicyConfig: defender, rule, threshold, acc_dwell_s, seed
    defender = "game"

    [validity]                # ValidityConfig: time-outs and plausibility limits
    beacon_timeout_s = 0.1    # no fresh predecessor/leader beacon this long -> ACC
    radar_timeout_s = 0.05    # no fresh radar frame this long -> FAULT
    fault_recovery_s = 0.2

    [auth]
    beacon_keys = ""          # a TOML file of [keys] sender id = hex key: every beacon heard
                              # must carry a valid HMAC tag from its sender (0600, secrets)

    [realtime]
    sched_fifo_priority = 0   # 1-99 asks for SCHED_FIFO (root or CAP_SYS_NICE)
    cpu = -1                  # >= 0 pins the loop to that CPU and moves the process's
                              # other threads (the zenoh runtime's) to the rest it may use
    lock_memory = false       # mlockall: no page of the daemon is paged out (root or
                              # CAP_IPC_LOCK, or RLIMIT_MEMLOCK above the RSS)
    spin_us = 0               # > 0 busy-waits the last stretch before each deadline
    warm_us = 0               # > 0 wakes this early, reruns the last cycle's decode and
                              # core (pure, results dropped) to warm the caches, then
                              # busy-waits to the deadline: for guests and shared cores

    [recorder]
    path = ""                 # a file: record inputs and outputs of the first max_cycles
    max_cycles = 360000
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

from onboard.core.config import (
    ConfigError,
    CycleConfig,
    DecisionRule,
    DefenderKind,
    PolicyConfig,
    ValidityConfig,
)
from onboard.core.payoffs import UtilityConfig, UtilityConfigError
from onboard.runtime.can_edge import CanConfig
from onboard.runtime.resources import ResourceError, resolve_model
from onboard.runtime.v2v_edge import DEFAULT_BEACON_KEY, check_beacon_key
from onboard.runtime.zenoh_config import ZenohConfig, ZenohConfigError, config_from_dict

_TOP = {"vehicle_id", "predecessor_id", "leader_id", "platoon_id", "model", "period_s",
        "zenoh", "can", "game", "policy", "validity", "auth", "realtime", "recorder",
        "status_every"}


@dataclass(frozen=True, slots=True)
class DaemonConfig:
    cycle: CycleConfig
    platoon_id: int
    model: str
    zenoh: ZenohConfig
    can: CanConfig
    beacon_key: str = DEFAULT_BEACON_KEY
    beacon_keys_path: str | None = None  # authenticated beacons only, keys from this file
    sched_fifo_priority: int = 0
    cpu: int = -1
    lock_memory: bool = False
    spin_us: float = 0.0  # busy-wait this long before each deadline instead of sleeping
    warm_us: float = 0.0  # wake this early, rerun the last cycle (dropped), busy-wait
    record_path: str | None = None
    record_max_cycles: int = 360_000
    status_every: int = 10  # cycles between status frames (100 ms)
    source: str = ""  # the TOML text, kept for recordings


def _section(raw: dict[str, Any], name: str, allowed: set[str]) -> dict[str, Any]:
    section = raw.get(name, {})
    if not isinstance(section, dict):
        raise ConfigError(f"[{name}] must be a table")
    unknown = set(section) - allowed
    if unknown:
        raise ConfigError(f"[{name}]: unknown keys {sorted(unknown)}; known: {sorted(allowed)}")
    return section


def _flag(section: dict[str, Any], key: str) -> bool:
    value = section.get(key, False)
    if not isinstance(value, bool):
        raise ConfigError(f"{key} must be true or false, got {value!r}")
    return value


def parse(text: str, base_dir: Path = Path()) -> DaemonConfig:
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"not valid TOML: {err}") from err
    unknown = set(raw) - _TOP
    if unknown:
        raise ConfigError(f"unknown keys {sorted(unknown)}; known: {sorted(_TOP)}")
    try:
        game = _section(raw, "game", {f.name for f in fields(UtilityConfig)})
        utilities = UtilityConfig(**{k: float(v) for k, v in game.items()})
        pol = _section(raw, "policy", {f.name for f in fields(PolicyConfig)})
        if "defender" in pol:
            pol["defender"] = DefenderKind(pol["defender"])
        if "rule" in pol:
            pol["rule"] = DecisionRule(pol["rule"])
        policy = PolicyConfig(**pol)
        val = _section(raw, "validity", {f.name for f in fields(ValidityConfig)})
        validity = ValidityConfig(**{k: float(v) for k, v in val.items()})
        cycle = CycleConfig(vehicle_id=int(raw.get("vehicle_id", 3)),
                            predecessor_id=int(raw.get("predecessor_id", 2)),
                            leader_id=int(raw.get("leader_id", 1)),
                            period_s=float(raw.get("period_s", 0.01)),
                            utilities=utilities, policy=policy, validity=validity)
        zen_raw = dict(_section(raw, "zenoh", {"mode", "connect", "listen", "config_file",
                                               "multicast_scouting", "beacon_key"}))
        key_template = check_beacon_key(str(zen_raw.pop("beacon_key", DEFAULT_BEACON_KEY)))
        zen = config_from_dict(zen_raw)
        if zen.config_file:
            zen = replace(zen, config_file=str(base_dir / zen.config_file))
        can_raw = _section(raw, "can", {"interface", "channel", "bitrate", "dbc", "options",
                                        "max_frames_per_cycle"})
        options = can_raw.get("options", {})
        if not isinstance(options, dict):
            raise ConfigError("[can] options must be a table")
        can_cfg = CanConfig(interface=str(can_raw.get("interface", "zenoh")),
                            channel=str(can_raw.get("channel", f"vehicle{cycle.vehicle_id}")),
                            bitrate=can_raw.get("bitrate", 500_000),
                            dbc=can_raw.get("dbc"),
                            max_frames_per_cycle=int(can_raw.get("max_frames_per_cycle", 64)),
                            options=tuple(sorted((k, tuple(v) if isinstance(v, list) else v)
                                                 for k, v in options.items())))
        auth = _section(raw, "auth", {"beacon_keys"})
        rt = _section(raw, "realtime", {"sched_fifo_priority", "cpu", "spin_us",
                                          "lock_memory", "warm_us"})
        rec = _section(raw, "recorder", {"path", "max_cycles"})
    except (ValueError, TypeError, UtilityConfigError, ZenohConfigError) as err:
        raise ConfigError(str(err)) from err
    model = raw.get("model")
    if not model:
        raise ConfigError("model: the path of the ONNX detector is required")
    try:
        model_path = resolve_model(str(model), base_dir)
    except ResourceError as err:
        raise ConfigError(f"model: {err}") from err
    priority = int(rt.get("sched_fifo_priority", 0))
    if not 0 <= priority <= 99:
        raise ConfigError(f"[realtime] sched_fifo_priority must be 0-99, got {priority}")
    leads_us = {name: float(rt.get(name, 0.0)) for name in ("spin_us", "warm_us")}
    for name, lead_us in leads_us.items():
        if not 0 <= lead_us < cycle.period_s * 1e6:
            raise ConfigError(f"[realtime] {name} must be >= 0 and shorter than the period "
                              f"({cycle.period_s * 1e6:.0f} us), got {lead_us:g}")
    keys_path = auth.get("beacon_keys") or None
    if keys_path and not Path(keys_path).is_absolute():
        keys_path = str(base_dir / keys_path)
    record = rec.get("path") or None
    if record and not Path(record).is_absolute():
        record = str(base_dir / record)
    return DaemonConfig(cycle=cycle, platoon_id=int(raw.get("platoon_id", 1)),
                        model=str(model_path), zenoh=zen, can=can_cfg, beacon_key=key_template,
                        beacon_keys_path=keys_path,
                        sched_fifo_priority=priority, cpu=int(rt.get("cpu", -1)),
                        spin_us=leads_us["spin_us"], warm_us=leads_us["warm_us"],
                        lock_memory=_flag(rt, "lock_memory"),
                        record_path=record, record_max_cycles=int(rec.get("max_cycles", 360_000)),
                        status_every=int(raw.get("status_every", 10)), source=text)


def load(path: Path | str) -> DaemonConfig:
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as err:
        raise ConfigError(f"{path}: {err}") from err
    try:
        return parse(text, path.parent)
    except ConfigError as err:
        raise ConfigError(f"{path}: {err}") from err
