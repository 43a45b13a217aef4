"""The daemons of a live run: one real ``onboard run`` process per defended follower."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from onboard.core.checks import CheckConfig
from onboard.core.config import (
    CycleConfig,
    DecisionRule,
    DefenderKind,
    Fallback,
    PolicyConfig,
    SpacingConfig,
    ValidityConfig,
)
from onboard.core.features import WindowConfig
from onboard.core.payoffs import PayoffConfig
from onboard.core.schema import to_toml
from onboard.runtime.can_edge import CanConfig
from onboard.runtime.daemon_config import (
    AuthConfig,
    AuthScheme,
    ClockConfig,
    DaemonConfig,
    RecorderConfig,
    V2VConfig,
)
from onboard.runtime.model_card import load_card
from onboard.runtime.resources import model_path
from onboard.runtime.zenoh_config import free_loopback_port
from sim_harness.live.radio import RX_TEMPLATE
from sim_harness.model.platoon import LEADER_ID, WorldConfig
from sim_harness.model.sensors import Sensing


@dataclass(frozen=True, slots=True)
class Transport:
    """How the daemons reach the run: zenoh mode and endpoints, and the CAN interface.

    ``can_interface`` "zenoh" carries each follower's bus over zenoh (channel
    ``vehicle<id>``, through the same endpoints); "socketcan" puts follower i on
    ``can_channels[i]`` (vcan0, ...)."""

    mode: str = "peer"
    connect: tuple[str, ...] = ()
    can_interface: str = "zenoh"
    can_channels: tuple[tuple[int, str], ...] = ()  # (vehicle id, channel) for socketcan

    def channel(self, vehicle_id: int) -> str:
        if self.can_interface == "zenoh":
            return f"vehicle{vehicle_id}"
        for vid, name in self.can_channels:
            if vid == vehicle_id:
                return name
        raise ValueError(f"no CAN channel given for vehicle {vehicle_id}")


# The daemon's input time-outs in a rig. A vehicle ECU keeps the defaults (3 beacon
# intervals, radar 0.05 s), but a rig on a shared VM does not run its vCPUs for 40-120 ms
# about once a second (bench/bench_daemon.py measures it; so does the live harness's
# late-step count): with the defaults every such stall trips the radar fault, and a run
# would measure the host rather than the defence. Every rig time-out stays well under the
# ~6 s an attack needs to close the gap. ``platoon-sim demo --timeouts vehicle`` uses the defaults.
RIG_TIMEOUT_S = 0.3
RIG_VALIDITY = (("beacon_timeout_intervals", 30.0), ("radar_timeout_s", RIG_TIMEOUT_S),
                ("fault_recovery_s", 0.2))


def daemon_validity(rig_timeouts: bool, beacon_interval_s: float,
                    radar_timeout_s: float = 0.0, beacon_timeout_intervals: float = 3.0
                    ) -> tuple[tuple[str, float], ...]:
    """A rig daemon's ``[validity]`` for senders that beacon every ``beacon_interval_s``
    and a radar that needs a time-out of at least ``radar_timeout_s``
    (:meth:`sim_harness.model.sensors.SensorConfig.radar_timeout_s`), its beacons stale
    after ``beacon_timeout_intervals`` (the planned guard's: the road's 10) or the rig's
    time-out if longer (``rig_timeouts``); otherwise the vehicle's at those rates."""
    if rig_timeouts:
        rig = rig_validity(beacon_interval_s)
        return tuple((k, max(v, radar_timeout_s)) if k == "radar_timeout_s"
                     else (k, max(v, beacon_timeout_intervals))
                     if k == "beacon_timeout_intervals" else (k, v) for k, v in rig)
    radar = (("radar_timeout_s", radar_timeout_s),) if radar_timeout_s > 0.05 else ()
    beacons = ((("beacon_timeout_intervals", beacon_timeout_intervals),)
               if beacon_timeout_intervals != 3.0 else ())
    return (("beacon_interval_s", beacon_interval_s), *beacons, *radar)


def rig_validity(beacon_interval_s: float) -> tuple[tuple[str, float], ...]:
    """The rig's time-outs for senders that beacon every ``beacon_interval_s``: beacons
    missing for 0.3 s, and never fewer than the vehicle's 3 intervals."""
    intervals = max(3.0, math.ceil(RIG_TIMEOUT_S / beacon_interval_s - 1e-9))
    return (("beacon_interval_s", beacon_interval_s), ("beacon_timeout_intervals", intervals),
            ("radar_timeout_s", RIG_TIMEOUT_S), ("fault_recovery_s", 0.2))


@dataclass(frozen=True, slots=True)
class DaemonSpec:
    vehicle_id: int
    defender: str = "game"  # game, rule or none (onboard.core.config.DefenderKind)
    alpha_m: float = 30.0
    rule: str = "sample"
    acc_dwell_s: float = 0.0
    seed: int = 0
    model: Path = field(default_factory=model_path)
    record: bool = False
    validity: tuple[tuple[str, float], ...] = RIG_VALIDITY  # () for the vehicle defaults
    beacon_keys: Path | None = None  # HMAC-tagged beacons only, keys from this file
    pki: Path | None = None  # signed beacons only, the platoon's folder (onboard keys)
    secoc_keys: Path | None = None  # authenticated CAN frames, keys from this file
    fault_stall_ms: float = 0.0  # > 0: SIGUSR1 makes one cycle this much slower
    fallback: str = "acc"  # acc or dcacc (onboard.core.config.Fallback)
    can_log: Path | None = None  # the daemon logs its bus here (can.Logger, by extension)
    # the cooperative law's spacing policy, (standstill m, time gap s): WorldConfig's
    spacing_policy: tuple[float, float] = (2.0, 0.0)
    predecessor_length_m: float = 4.0  # for the gap its checks claim from a beacon
    predecessor_lag_s: float = 0.5  # and the lag they follow its claimed commands through
    # the vehicle's clock error as the world draws it (sim_harness.model.sensors): offset s,
    # drift ppm; the daemon's cycle reads the host's clock so shifted ([clock])
    clock: tuple[float, float] = (0.0, 0.0)
    # the guard's settings of the run's plan and world (guard_settings): its holds and its
    # spacing estimate, as the virtual world's core has them
    guard: tuple[tuple[str, object], ...] = ()
    # the world whose rates the chance node takes (DaemonConfig.chance_world), "" the card's
    chance_world: str = ""


GUARD_FIELDS = (("policy", ("return_hold_s", "link_hold_s")),
                ("spacing", ("estimator", "radar_gap_sd_m", "radar_rel_sd_mps",
                             "accel_sd_mps2", "significance_z", "reference_gap_m",
                             "filter_tau_s")))


def guard_settings(cycle: CycleConfig, world: WorldConfig) -> tuple[tuple[str, object], ...]:
    """The settings of a planned defence's cycle that a rig daemon takes over its own
    (``section.field``, value), with the radar's stated noise as the world states it
    (:attr:`WorldConfig.stated_radar_noise`): what the virtual world's core runs with."""
    gap_sd, rel_sd = world.stated_radar_noise
    spacing = replace(cycle.spacing, radar_gap_sd_m=gap_sd, radar_rel_sd_mps=rel_sd)
    sections = {"policy": cycle.policy, "spacing": spacing}
    return tuple((f"{section}.{name}", getattr(sections[section], name))
                 for section, names in GUARD_FIELDS for name in names)


def vehicle_clocks(world: WorldConfig, seed: int) -> dict[int, tuple[float, float]]:
    """Each vehicle's clock error, (offset s, drift ppm), as the world's sensors draw it
    for the seed: what its daemon is told in a rig, so that a live run's cores read the
    clocks the virtual run's do."""
    sensing = Sensing(world.sensors, seed, world.n_vehicles, world.dt_s, ([], []),
                      world.radar_range)
    return {i + 1: (off, drift * 1e6) for i, (off, drift) in enumerate(
        zip(sensing.clock_offset_s, sensing.clock_drift, strict=True))}


def model_window(model: Path | str) -> WindowConfig:
    """The feature window a daemon runs its model with: the card's (a detector for the road
    names its own), else the default."""
    from onboard.runtime.scorers import is_checks

    if is_checks(str(model)):
        return WindowConfig()
    return load_card(Path(model))[0].window or WindowConfig()


def chance_world_of(model: Path | str, world: WorldConfig) -> str:
    """The world a rig's daemon takes its chance rates for: the run's, where the model's card
    has it (as the virtual world's core does)."""
    from onboard.runtime.scorers import worlds_of_detector
    from sim_harness.plan.params import world_of

    key = world_of(world)
    return key if key and key in worlds_of_detector(str(model)) else ""


def daemon_config(spec: DaemonSpec, transport: Transport, workdir: Path) -> DaemonConfig:
    """The daemon of one defended follower in a rig."""
    vid = spec.vehicle_id
    # a peer listens (on loopback) so that peers joining later, as an injector does, can
    # reach it directly: zenoh peers do not route for each other
    listen = (f"tcp/127.0.0.1:{free_loopback_port()}",) if transport.mode == "peer" else ()
    options: tuple[tuple[str, object], ...] = ()
    if transport.can_interface == "zenoh":
        # the CAN session listens too (peers): a bus viewer that joins the run through the
        # harness's endpoint then reaches it directly, as later peers reach the V2V session
        can_listen = (f"tcp/127.0.0.1:{free_loopback_port()}",) if transport.mode == "peer" \
            else ()
        options = (("connect", tuple(transport.connect)), ("listen", can_listen),
                   ("mode", transport.mode))
    guard: dict[str, dict[str, object]] = {"policy": {}, "spacing": {}}
    for name, value in spec.guard:
        section, _, key = name.partition(".")
        guard[section][key] = value
    cycle = CycleConfig(
        vehicle_id=vid, predecessor_id=vid - 1, leader_id=LEADER_ID,
        payoffs=PayoffConfig(alpha_m=spec.alpha_m),
        policy=PolicyConfig(defender=DefenderKind(spec.defender), rule=DecisionRule(spec.rule),
                            acc_dwell_s=spec.acc_dwell_s, seed=spec.seed,
                            fallback=Fallback(spec.fallback), **guard["policy"]),
        validity=ValidityConfig(**dict(spec.validity)),
        spacing=SpacingConfig(desired_gap_m=spec.spacing_policy[0],
                              time_gap_s=spec.spacing_policy[1], **guard["spacing"]),
        checks=CheckConfig(vehicle_length_m=spec.predecessor_length_m,
                           engine_lag_s=spec.predecessor_lag_s),
        window=model_window(spec.model))
    return DaemonConfig(
        cycle=cycle, platoon_id=1, model=str(spec.model), chance_world=spec.chance_world,
        zenoh=V2VConfig(mode=transport.mode, connect=tuple(transport.connect), listen=listen,
                        beacon_key=RX_TEMPLATE),
        can=CanConfig(interface=transport.can_interface, channel=transport.channel(vid),
                      options=options,
                      secoc_keys="" if spec.secoc_keys is None else str(spec.secoc_keys),
                      # as old as the rig's sensor time-out lets a frame be
                      secoc_max_age_s=max(0.1, dict(spec.validity).get("radar_timeout_s",
                                                                       0.1))),
        auth=_auth(spec),
        clock=ClockConfig(offset_s=spec.clock[0], drift_ppm=spec.clock[1]),
        recorder=RecorderConfig(path=str(workdir / f"vehicle{vid}.jsonl") if spec.record
                                else "",
                                can_log="" if spec.can_log is None else str(spec.can_log)))


def _auth(spec: DaemonSpec) -> AuthConfig:
    if spec.pki is not None:
        from onboard.runtime.pki import auth_files

        return AuthConfig(scheme=AuthScheme.ECDSA, **auth_files(spec.pki, spec.vehicle_id))
    if spec.beacon_keys is not None:
        return AuthConfig(scheme=AuthScheme.HMAC, beacon_keys=str(spec.beacon_keys))
    return AuthConfig(scheme=AuthScheme.NONE)


def config_text(spec: DaemonSpec, transport: Transport, workdir: Path) -> str:
    return to_toml(daemon_config(spec, transport, workdir))


class DaemonProcess:
    def __init__(self, spec: DaemonSpec, transport: Transport, workdir: Path) -> None:
        self.spec = spec
        self.transport = transport
        self.workdir = workdir
        self.killed = False
        workdir.mkdir(parents=True, exist_ok=True)
        self.config = workdir / f"vehicle{spec.vehicle_id}.toml"
        self.config.write_text(config_text(spec, transport, workdir))
        self.stats_path = workdir / f"vehicle{spec.vehicle_id}.stats.json"
        self.log_path = workdir / f"vehicle{spec.vehicle_id}.log"
        self.recording = (workdir / f"vehicle{spec.vehicle_id}.jsonl") if spec.record else None
        self.stats_path.unlink(missing_ok=True)
        self._log = self.log_path.open("a")
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "onboard", "run", "--config", str(self.config),
             "--stats-json", str(self.stats_path),
             *(["--fault-stall-ms", str(spec.fault_stall_ms)] if spec.fault_stall_ms else [])],
            stdout=self._log, stderr=subprocess.STDOUT, env=env)

    @property
    def alive(self) -> bool:
        return self.proc.poll() is None

    def kill(self) -> None:
        """SIGKILL: no goodbye on the bus, no stats; the vehicle must notice by itself."""
        self.killed = True
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(timeout=10)

    def stop(self, timeout_s: float = 10.0) -> dict[str, Any] | None:
        """SIGTERM and wait; the loop's figures if it wrote them."""
        if self.alive:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=10)
        self._log.close()
        try:
            return json.loads(self.stats_path.read_text())
        except (OSError, ValueError):
            return None

    def stall(self) -> None:
        """One slow cycle (needs ``fault_stall_ms``)."""
        self.proc.send_signal(signal.SIGUSR1)

    def log_tail(self, lines: int = 20) -> str:
        try:
            return "\n".join(self.log_path.read_text().splitlines()[-lines:])
        except OSError:
            return ""
