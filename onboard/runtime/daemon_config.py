"""The daemon's configuration: one TOML file, validated once at start into frozen dataclasses.

The dataclasses are the schema (:mod:`onboard.core.schema`): every key, its type, default,
bounds and meaning are written once, in the fields below and in the core's configs; the
TOML is parsed from them and rendered from them (``onboard config`` prints every key with
its default and meaning). The layout:

    vehicle_id = 3            # the core's CycleConfig: this follower, whom it follows, the
    predecessor_id = 2        # period; its [game] (eq. 2-6), [policy], [validity],
    leader_id = 1             # [spacing] and [window] sections
    platoon_id = 1
    model = "residual_cusum"  # a shipped detector, or a path (relative: to this file)
    [zenoh]                   # V2V: mode, connect, listen, config_file, beacon_key
    [can]                     # interface, channel, bitrate, dbc, options
    [auth]                    # scheme ecdsa (certificates), hmac (beacon_keys) or none
    [realtime]                # SCHED_FIFO, pinning, mlockall, warm pass
    [recorder]                # inputs and outputs of the first max_cycles, for replay (and MCAP)

A value of the wrong type or out of range, an unknown key or a rule across keys that does
not hold is a :class:`ConfigError` that names the key; the daemon does not start.
"""

from __future__ import annotations

import os
import tomllib
from dataclasses import dataclass, replace
from enum import StrEnum
from pathlib import Path

from onboard.core.checks import CHECK_DETECTORS
from onboard.core.config import CycleConfig
from onboard.core.schema import ConfigError, from_table, require, spec, to_toml, validate
from onboard.runtime.can_edge import CanConfig
from onboard.runtime.resources import DEFAULT_MODEL_NAME, ResourceError, resolve_model
from onboard.runtime.v2v_edge import DEFAULT_BEACON_KEY, BeaconKeyError, check_beacon_key
from onboard.runtime.zenoh_config import ZenohConfig

__all__ = ["AuthConfig", "AuthScheme", "ClockConfig", "ConfigError", "DaemonConfig",
           "RealtimeConfig", "RecorderConfig", "V2VConfig", "load", "parse",
           "to_toml"]  # to_toml renders a config back


@dataclass(frozen=True, slots=True)
class V2VConfig(ZenohConfig):
    """The V2V session (``[zenoh]``) and where beacons are heard. A daemon does not wait
    for its peers to start: its beacons and their fail-safe say when they come."""

    wait_for_connect: bool = spec(False, doc="opening waits (up to 0.5 s) for the connect "
                                  "endpoints; a daemon does not: its inputs' time-outs say "
                                  "when the peers are there")
    beacon_key: str = spec(DEFAULT_BEACON_KEY, doc="a template with {sender} (and {platoon}, "
                           "{receiver}); a rig's radio medium delivers on "
                           "platoon/{platoon}/rx/{receiver}/v2v/{sender}")

    def __post_init__(self) -> None:
        ZenohConfig.__post_init__(self)
        try:
            check_beacon_key(self.beacon_key)
        except BeaconKeyError as err:
            raise ConfigError(f"beacon_key: {err}") from None


class AuthScheme(StrEnum):
    ECDSA = "ecdsa"  # per-sender signatures under certificates (onboard.runtime.pki)
    HMAC = "hmac"  # one shared key file: the verifier could sign too (benches)
    NONE = "none"  # nothing verified: said explicitly, logged once a minute, on GUARD_STATUS


@dataclass(frozen=True, slots=True)
class AuthConfig:
    """How beacons (and this daemon's claim token) are authenticated: ``ecdsa`` by default,
    which needs the platoon's certificates (``onboard keys init`` and ``issue``)."""

    scheme: AuthScheme = spec(AuthScheme.ECDSA, doc="ecdsa (every beacon signed by its "
                              "sender under a certificate of the platoon's authority), hmac "
                              "(beacon_keys) or none (nothing verified: say so here)")
    authority: str = spec("", doc="ecdsa: the authority's certificate (authority.pem)")
    certificates: tuple[str, ...] = spec((), doc="ecdsa: the members' certificates, files or "
                                         "folders of *.pem (empty: the authority's folder)")
    revocation: str = spec("", doc="ecdsa: the authority's revocation list (empty: "
                           "revoked.pem beside the authority, if there is one)")
    certificate: str = spec("", doc="ecdsa: this vehicle's certificate (vehicle-<id>.pem)")
    private_key: str = spec("", doc="ecdsa: this vehicle's private key (0600), which signs "
                            "its claim token")
    beacon_keys: str = spec("", doc="hmac: a TOML file of [keys] sender id = hex key: every "
                            "beacon heard must carry a valid HMAC tag from its sender (0600)")

    def __post_init__(self) -> None:
        validate(self)
        require(not self.beacon_keys or self.scheme == AuthScheme.HMAC,
                f'[auth] beacon_keys is the hmac scheme\'s: say scheme = "hmac" (scheme is '
                f'"{self.scheme}")')

    def check_complete(self) -> None:
        """What a daemon needs of its scheme (a config file must say it; a dataclass built
        in code may leave it for later)."""
        if self.scheme == AuthScheme.HMAC:
            require(bool(self.beacon_keys), '[auth] scheme = "hmac" needs beacon_keys')
        elif self.scheme == AuthScheme.ECDSA:
            missing = [name for name in ("authority", "certificate", "private_key")
                       if not getattr(self, name)]
            require(not missing, f'[auth] scheme = "ecdsa" needs {", ".join(missing)}: make '
                    "them with onboard keys init DIR and onboard keys issue DIR --vehicle N, "
                    'or say scheme = "none" to run without authenticated beacons')


@dataclass(frozen=True, slots=True)
class RealtimeConfig:
    sched_fifo_priority: int = spec(0, ge=0, le=99, doc="1-99 asks for SCHED_FIFO (root or "
                                    "CAP_SYS_NICE); 0: the normal scheduler")
    cpu: int = spec(-1, ge=-1, le=4095, doc=">= 0 pins the loop there and the process's other "
                    "threads (zenoh's) to the rest")
    lock_memory: bool = spec(False, doc="mlockall: nothing of the daemon is paged out (root, "
                             "CAP_IPC_LOCK or ulimit -l)")
    spin_us: float = spec(0.0, ge=0, doc="busy-wait this long before each deadline")
    warm_us: float = spec(0.0, ge=0, doc="wake this early, rerun the last cycle (results "
                          "dropped) to warm the caches, busy-wait to the deadline")

    def __post_init__(self) -> None:
        validate(self)


@dataclass(frozen=True, slots=True)
class RecorderConfig:
    path: str = spec("", doc="record inputs and outputs here for onboard replay; empty: off")
    max_cycles: int = spec(360_000, ge=1, le=10**9, doc="cycles recorded at most (1 h)")
    can_log: str = spec("", doc="every CAN frame the daemon reads and writes, through "
                        "python-can's can.Logger; the format by extension: .log (candump), "
                        ".asc, .blf, .csv, .trc; empty: off")
    mcap: str = spec("", doc="the same cycles as MCAP for Foxglove and PlotJuggler (what "
                     "it measured, each beacon and its verdict, the guard's outputs, the "
                     "mode frame through the DBC); needs the viz extra; empty: off")

    def __post_init__(self) -> None:
        validate(self)


@dataclass(frozen=True, slots=True)
class ClockConfig:
    """A rig's simulated clock error: what this ECU's clock reads against the host's (the
    simulator draws one per vehicle, sim_harness.model.sensors). A vehicle keeps 0: its
    clock is its own."""

    offset_s: float = spec(0.0, ge=-10, le=10, doc="added to the host's clock (a rig "
                           "simulating an unsynchronised ECU); 0 in a vehicle")
    drift_ppm: float = spec(0.0, ge=-1000, le=1000, doc="and this many microseconds a "
                            "second since the daemon started")

    def __post_init__(self) -> None:
        validate(self)


@dataclass(frozen=True, slots=True)
class DaemonConfig:
    cycle: CycleConfig = spec(factory=CycleConfig, flatten=True)
    platoon_id: int = spec(1, ge=0, le=0xFFFF)
    model: str = spec(DEFAULT_MODEL_NAME, doc="legacy or catch (the core's plausibility "
                      "checks; legacy_road, catch_road: re-thresholded for the road), a "
                      "shipped detector (residual_cusum, residual_cusum_all, paper_dnn, "
                      "paper_dnn_cacc; each also as NAME_road, for production sensors) "
                      "or a path to an .onnx with its card")
    chance_rates: str = spec("card", doc="the game's chance node: card (the model's rates on "
                             "the attack it was trained on), min (its least recall over the "
                             "characterised catalog) or an attack's name (its rates on that "
                             "attack); platoon-sim detector characterise makes them")
    chance_world: str = spec("", doc="the world whose rates the chance node takes, as the "
                             "card names them (sensor profile/radio, e.g. production/plexe; "
                             "a detector for the road has them); empty: the card's own")
    status_every: int = spec(10, ge=1, le=1000, doc="cycles between GUARD_STATUS frames")
    zenoh: V2VConfig = spec(factory=V2VConfig)
    can: CanConfig = spec(factory=CanConfig)
    auth: AuthConfig = spec(factory=AuthConfig)
    realtime: RealtimeConfig = spec(factory=RealtimeConfig)
    recorder: RecorderConfig = spec(factory=RecorderConfig)
    clock: ClockConfig = spec(factory=ClockConfig)
    source: str = spec("", in_toml=False)  # the TOML text, kept for recordings

    def __post_init__(self) -> None:
        validate(self)
        period_us = self.cycle.period_s * 1e6
        for name in ("spin_us", "warm_us"):
            lead = getattr(self.realtime, name)
            require(lead < period_us, f"[realtime] {name} must be shorter than the period "
                    f"({period_us:.0f} us), got {lead:g}")

    @property
    def can_channel(self) -> str:
        return self.can.channel or f"vehicle{self.cycle.vehicle_id}"


def _relative(value: str, base_dir: Path) -> str:
    if not value or Path(value).is_absolute():
        return value
    return str(base_dir / value)


def resolve(cfg: DaemonConfig, base_dir: Path) -> DaemonConfig:
    """Paths relative to the config file's folder, the model found, the channel named."""
    try:
        model = cfg.model if cfg.model in CHECK_DETECTORS else str(
            resolve_model(cfg.model, base_dir).resolve())
    except ResourceError as err:
        raise ConfigError(f"model: {err}") from None
    if cfg.chance_rates != "card" or cfg.chance_world:  # the card must say what is asked
        _check_chance_rates(model, cfg.chance_rates, cfg.chance_world)
    return replace(
        cfg, model=model,
        zenoh=replace(cfg.zenoh, config_file=_relative(cfg.zenoh.config_file, base_dir),
                      tls_root_ca=_relative(cfg.zenoh.tls_root_ca, base_dir),
                      tls_certificate=_relative(cfg.zenoh.tls_certificate, base_dir),
                      tls_private_key=_relative(cfg.zenoh.tls_private_key, base_dir)),
        can=replace(cfg.can, channel=cfg.can_channel, dbc=_relative(cfg.can.dbc, base_dir),
                    secoc_keys=_relative(cfg.can.secoc_keys, base_dir)),
        auth=replace(cfg.auth, beacon_keys=_relative(cfg.auth.beacon_keys, base_dir),
                     authority=_relative(cfg.auth.authority, base_dir),
                     certificates=tuple(_relative(c, base_dir) for c in cfg.auth.certificates),
                     revocation=_relative(cfg.auth.revocation, base_dir),
                     certificate=_relative(cfg.auth.certificate, base_dir),
                     private_key=_relative(cfg.auth.private_key, base_dir)),
        recorder=replace(cfg.recorder, path=_relative(cfg.recorder.path, base_dir),
                         can_log=_relative(cfg.recorder.can_log, base_dir),
                         mcap=_relative(cfg.recorder.mcap, base_dir)))


def _check_chance_rates(model: str, choice: str, world: str) -> None:
    from onboard.runtime.model_card import ModelCardError
    from onboard.runtime.scorers import chance_rates_of, worlds_of_detector

    key = "chance_world" if world and choice == "card" else "chance_rates"
    try:
        if world:
            known = worlds_of_detector(model)
            if world not in known:
                raise ModelCardError(f"the card of {Path(model).stem} gives no rates for the "
                                     f"world {world!r}; it gives "
                                     f"{', '.join(known) if known else 'none'}")
        chance_rates_of(model, choice, world)
    except (ModelCardError, ResourceError) as err:
        raise ConfigError(f"{key}: {err}") from None


def _with_model_window(cfg: DaemonConfig, raw: dict[str, object]) -> DaemonConfig:
    """A file that sets no [window] runs the model's own (a detector for the road names
    its CUSUMs' drifts); one that sets it must agree with the card (checked at start)."""
    if "window" in raw or cfg.model in CHECK_DETECTORS:
        return cfg
    from onboard.runtime.model_card import ModelCardError, load_card

    try:
        window = load_card(Path(cfg.model))[0].window
    except ModelCardError as err:
        raise ConfigError(f"model: {err}") from None
    if window is None or window == cfg.cycle.window:
        return cfg
    return replace(cfg, cycle=replace(cfg.cycle, window=window))


def check_host(cfg: DaemonConfig) -> None:
    """What only this machine can tell: the CPU to pin to must be one the process may use."""
    cpu = cfg.realtime.cpu
    if cpu >= 0 and hasattr(os, "sched_getaffinity"):
        allowed = sorted(os.sched_getaffinity(0))
        require(cpu in allowed, f"[realtime] cpu must be one of the CPUs this process may use "
                f"({', '.join(map(str, allowed))}), got {cpu}")


def parse(text: str, base_dir: Path = Path()) -> DaemonConfig:
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"not valid TOML: {err}") from None
    cfg = _with_model_window(resolve(from_table(DaemonConfig, raw), base_dir), raw)
    check_host(cfg)
    return replace(cfg, source=text)


def load(path: Path | str) -> DaemonConfig:
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as err:
        raise ConfigError(f"{path}: {err}") from err
    try:
        cfg = parse(text, path.parent)
        cfg.auth.check_complete()  # a file must say how its beacons are authenticated
        return cfg
    except ConfigError as err:
        raise ConfigError(f"{path}: {err}") from None
