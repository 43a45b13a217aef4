"""The configuration schema: every key settable, every default written once, every bad value
refused with a message that names its key; the TOML written by ``to_toml`` reads back."""

from __future__ import annotations

import dataclasses
import enum
import subprocess
import sys
import typing
from pathlib import Path
from typing import Any

import pytest

from onboard.core.config import CycleConfig, ValidityConfig
from onboard.core.payoffs import PayoffConfig
from onboard.core.schema import ConfigError, Table, field_paths, from_table, to_toml
from onboard.runtime import daemon_config
from onboard.runtime.daemon_config import DaemonConfig, load, parse

ROOT = Path(__file__).resolve().parents[2]
PATHS = field_paths(DaemonConfig)


def _raw(section: str, key: str, value: Any) -> dict[str, Any]:
    return {section: {key: value}} if section else {key: value}


def _where(section: str, key: str) -> str:
    return f"[{section}] {key}" if section else key


# ------------------------------------------------------------------ wrong values, by name

# What each item of the review found, and what the error must name.
BAD = [
    ("[realtime]\ncpu = \"one\"", "[realtime] cpu must be an integer"),
    ("[realtime]\nsched_fifo_priority = \"hi\"", "[realtime] sched_fifo_priority must be"),
    ("[realtime]\nwarm_us = \"x\"", "[realtime] warm_us must be a finite number"),
    ("platoon_id = \"x\"", "platoon_id must be an integer"),
    ("[recorder]\nmax_cycles = \"lots\"", "[recorder] max_cycles must be an integer"),
    ("status_every = \"x\"", "status_every must be an integer"),
    ("model = 5", "model must be a string, got 5"),
    ("[policy]\nseed = \"x\"", "[policy] seed must be an integer"),
    ("status_every = 0", "status_every must be an integer >= 1"),
    ("status_every = -1", "status_every must be an integer >= 1"),
    ("[can]\nbitrate = \"fast\"", "[can] bitrate must be an integer"),
    ("[can]\nmax_frames_per_cycle = 0", "[can] max_frames_per_cycle must be an integer >= 1"),
    ("period_s = 1e9", "period_s must be a finite number > 0 and <= 1, got 1000000000.0"),
    ("vehicle_id = 3.7", "vehicle_id must be an integer"),
    ("[game]\nalpha_m = true", "[game] alpha_m must be a finite number, got true"),
    ("[validity]\nbeacon_timeout_intervals = true",
     "[validity] beacon_timeout_intervals must be a finite"),
    ("[validity]\nbeacon_timeout_s = 0.3", "[validity] unknown key 'beacon_timeout_s'"),
    ("[game]\nalpha_m = 40.0", "[game] k_c must exceed alpha_d + alpha_m - beta_t = 30"),
    ("[validity]\nradar_timeout_s = 0.005", "radar_timeout_s = 0.005 s is shorter than the "
     "period"),
    ("period_s = 0.2", "beacon_timeout_intervals x beacon_interval_s = 3 x 0.01 s is shorter "
     "than the period"),
    ("[realtime]\nwarm_us = 20000", "[realtime] warm_us must be shorter than the period"),
    ("vehicle_id = 2", "vehicle_id 2 must differ from predecessor_id 2"),
    ("[policy]\ndefender = \"magic\"", "[policy] defender must be one of 'none', 'rule', "
     "'game', got 'magic'"),
    ("[zenoh]\nmode = \"hub\"", "[zenoh] mode must be one of 'peer', 'client', 'router'"),
    ("[zenoh]\nlisten = [\"tcp/0.0.0.0:7447\"]", "listens on every interface"),
    # every spelling of the unspecified address (tcp/0 and tcp/[::0] used to pass)
    ("[zenoh]\nlisten = [\"tcp/[::0]:7447\"]", "listens on every interface"),
    ("[zenoh]\nlisten = [\"tcp/0:7447\"]", "listens on every interface"),
    ("[zenoh]\nlisten = [\"tcp/[::ffff:0.0.0.0]:7447\"]", "listens on every interface"),
    ("[zenoh]\nlisten = [\"udp/:7447\"]", "listens on every interface"),
    ("[zenoh]\nconnect = \"tcp/127.0.0.1:7447\"", "[zenoh] connect must be a list of strings"),
    ("[zenoh]\nbeacon_key = \"platoon/v2v\"", "[zenoh] beacon_key"),
    ("[realtime]\nlock_memory = \"yes\"", "[realtime] lock_memory must be true or false"),
    ("[can]\noptions = 3", "[can] options must be a table"),
    ("warp = 1", "unknown key 'warp'"),
    ("[game]\nalpha_z = 1", "[game] unknown key 'alpha_z'; known: alpha_d"),
    ("[rates]\ntpr = 0.5", "unknown key 'rates'"),  # the card's, not the config's
    ("game = 3", "[game] must be a table"),
    ("model = ", "not valid TOML"),
    ("model = \"nonexistent\"", "model: no shipped detector 'nonexistent'"),
    ("[realtime]\ncpu = 999", "[realtime] cpu must be one of the CPUs this process may use"),
]


@pytest.mark.parametrize(("text", "message"), BAD, ids=[b[1][:40] for b in BAD])
def test_bad_values_are_refused_by_name(text: str, message: str) -> None:
    with pytest.raises(ConfigError) as err:
        parse(text + "\n")
    assert message in str(err.value)
    assert "\n" not in str(err.value)  # one line


@pytest.mark.parametrize(("text", "message"), BAD, ids=[b[1][:40] for b in BAD])
def test_onboard_run_stops_at_each_bad_value(text: str, message: str, tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    """The command's side of the same table: exit status 2 and one line, before any
    session, bus or model is opened."""
    from onboard.runtime.cli import main

    path = tmp_path / "bad.toml"
    path.write_text(text + "\n")
    assert main(["run", "--config", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0] and str(path) in err[0]


def test_the_second_follower_follows_the_leader_directly() -> None:
    """predecessor_id == leader_id is the platoon's second vehicle, not a mistake."""
    cfg = parse("vehicle_id = 2\npredecessor_id = 1\nleader_id = 1\n")
    assert cfg.cycle.predecessor_id == cfg.cycle.leader_id == 1


WRONG: list[Any] = ["x", 3.7, True, 5, [1], {"a": 1}]


def _wrong_for(tp: Any) -> list[Any]:
    """The values of the pool no field of this type can take."""
    inner = typing.get_args(tp)[0] if typing.get_origin(tp) is tuple else None
    if tp is bool:
        return [v for v in WRONG if not isinstance(v, bool)]
    if tp is int:
        return [v for v in WRONG if not (isinstance(v, int) and not isinstance(v, bool))]
    if tp is float:
        return [v for v in WRONG if isinstance(v, str | bool | list | dict)]
    if tp is str:
        return [v for v in WRONG if not isinstance(v, str)]
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        return list(WRONG)
    if tp == Table:
        return [v for v in WRONG if not isinstance(v, dict)]
    if inner is str:
        return [v for v in WRONG if not isinstance(v, list)] + [[1]]
    raise AssertionError(f"no wrong values for {tp}")


CASES = [(s, k, tp, v) for s, k, tp, _ in PATHS for v in _wrong_for(tp)]


@pytest.mark.parametrize(("section", "key", "tp", "value"), CASES,
                         ids=[f"{_where(s, k)}={v!r}" for s, k, _, v in CASES])
def test_every_key_refuses_every_wrong_type_by_name(section: str, key: str, tp: Any,
                                                    value: Any) -> None:
    with pytest.raises(ConfigError) as err:
        from_table(DaemonConfig, _raw(section, key, value))
    assert _where(section, key) in str(err.value)


# ---------------------------------------------------------------- every key, settable


def _other(tp: Any, default: Any, meta: dict[str, Any]) -> Any:
    """A valid TOML value for the key that is not its default."""
    if tp is bool:
        return not default
    if tp is int:
        return default + 7 if meta.get("le") is None or default + 7 <= meta["le"] else default - 7
    if tp is float:
        candidate = default * 1.5 if default else 0.5
        if meta.get("le") is not None and candidate > meta["le"]:
            candidate = (default + (meta.get("ge") or meta.get("gt") or 0.0)) / 2
        return candidate
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        return next(m.value for m in tp if m != default)
    if tp is str:
        if meta.get("choices"):
            return next(c for c in meta["choices"] if c != default)
        return "x/{sender}" if "{sender}" in default else "elsewhere"
    if tp == Table:
        return {"answer": 42}
    return ["tcp/127.0.0.1:7447"]


def _get(cfg: Any, section: str, key: str) -> Any:
    from onboard.core.schema import _key

    objs = [cfg]
    for part in filter(None, section.split(".")):
        objs = [_child(o, part) for o in objs]
    obj = objs[0]
    for f in dataclasses.fields(obj):
        if f.metadata.get("flatten"):
            try:
                return _get(getattr(obj, f.name), "", key)
            except KeyError:
                continue
        if _key(f) == key:
            return getattr(obj, f.name)
    raise KeyError(key)


def _child(obj: Any, part: str) -> Any:
    from onboard.core.schema import _key

    for f in dataclasses.fields(obj):
        if f.metadata.get("flatten"):
            try:
                return _child(getattr(obj, f.name), part)
            except KeyError:
                continue
        if _key(f) == part:
            return getattr(obj, f.name)
    raise KeyError(part)


@pytest.mark.parametrize(("section", "key", "tp", "meta"), PATHS,
                         ids=[_where(s, k) for s, k, _, _ in PATHS])
def test_every_key_is_settable(section: str, key: str, tp: Any, meta: dict[str, Any]) -> None:
    default = _get(DaemonConfig(), section, key)
    value = _other(tp, default, meta)
    raw = _raw(section, key, value)
    if key == "alpha_m":
        raw["game"]["k_c"] = 40.0  # the rule k_c > alpha_d + alpha_m - beta_t still holds
    tls = ("tls_root_ca", "tls_certificate", "tls_private_key")
    if key in tls:  # the three go together
        for other in tls:
            raw["zenoh"].setdefault(other, "elsewhere")
    if key == "beacon_keys":  # the hmac scheme's
        raw["auth"]["scheme"] = "hmac"
    cfg = from_table(DaemonConfig, raw)
    got = _get(cfg, section, key)
    if isinstance(got, enum.Enum):
        got = got.value
    if tp == Table:
        got = dict(got)
    if isinstance(got, tuple):
        got = list(got)
    assert got == value and got != default
    assert from_table(DaemonConfig, __import__("tomllib").loads(to_toml(cfg))) == cfg


def test_the_defaults_are_written_once_and_round_trip() -> None:
    text = to_toml(DaemonConfig(), docs=True)
    assert from_table(DaemonConfig, __import__("tomllib").loads(text)) == DaemonConfig()
    # the core's configs are the schema: the daemon's defaults are theirs
    cfg = DaemonConfig()
    assert cfg.cycle == CycleConfig() and cfg.cycle.payoffs == PayoffConfig()
    assert cfg.cycle.validity == ValidityConfig()
    for section in ("game", "policy", "validity", "spacing", "window"):
        assert f"[{section}]" in text


def _with_platoon(tmp: Path, shipped: Path) -> Path:
    """A copy of a shipped config in ``tmp/configs`` with the platoon its [auth] names made
    in ``tmp/pki`` as its comment says (onboard keys init and issue)."""
    from onboard.runtime.cli import main

    (tmp / "configs").mkdir()
    text = shipped.read_text().replace('"../models/', f'"{ROOT}/models/')
    copy = tmp / "configs" / shipped.name
    copy.write_text(text)
    assert main(["keys", "init", str(tmp / "pki"), "--platoon", "1"]) == 0
    assert main(["keys", "issue", str(tmp / "pki"), "--vehicle", "1", "2", "3", "4"]) == 0
    assert main(["keys", "can", str(tmp / "pki" / "can-keys.toml")]) == 0
    return copy


def test_onboard_config_prints_what_parses_back(capsys: pytest.CaptureFixture[str],
                                                daemon_toml: Any, tmp_path: Path) -> None:
    from onboard.runtime.cli import main

    assert main(["config"]) == 0
    printed = capsys.readouterr().out
    assert parse(printed).cycle == CycleConfig()
    shipped = ROOT / "configs" / "vehicle3.toml"  # as a user runs it: with its platoon
    assert main(["config", "--config", str(shipped)]) == 2  # made beside the configs
    assert 'onboard keys init' in capsys.readouterr().err
    assert main(["config", "--config", str(_with_platoon(tmp_path, shipped))]) == 0
    out = capsys.readouterr()
    assert 'defender = "game"' in out.out and "ECDSA P-256" in out.err
    assert "CAN: authenticated frames" in out.err
    path = daemon_toml(realtime={"warm_us": 500.0}, can={"max_frames_per_cycle": 9})
    assert main(["config", "--config", str(path)]) == 0
    shown = parse(capsys.readouterr().out)
    assert shown.realtime.warm_us == 500.0 and shown.can.max_frames_per_cycle == 9


def test_onboard_config_checks_the_key_file(capsys: pytest.CaptureFixture[str],
                                            tmp_path: Path) -> None:
    """``onboard config`` reads the key file as the daemon would: a readable one is said
    (on stderr, the TOML stays alone on stdout), and a file others can read, or one without
    a sender the vehicle hears, is refused in one line."""
    from onboard.runtime.beacon_wire import write_keys
    from onboard.runtime.cli import main

    keys = tmp_path / "keys.toml"
    write_keys(str(keys), {1: bytes(16), 2: bytes(16)})
    path = tmp_path / "d.toml"
    path.write_text('[auth]\nscheme = "hmac"\nbeacon_keys = "keys.toml"\n')
    assert main(["config", "--config", str(path)]) == 0
    out = capsys.readouterr()
    assert "2 senders" in out.err and parse(out.out).auth.beacon_keys
    keys.chmod(0o644)
    assert main(["config", "--config", str(path)]) == 2
    assert "permissions 0644" in capsys.readouterr().err
    write_keys(str(keys), {1: bytes(16)})
    assert main(["config", "--config", str(path)]) == 2
    assert "no key for senders [2]" in capsys.readouterr().err


def test_listening_everywhere_must_be_said() -> None:
    from onboard.runtime.zenoh_config import ZenohConfig, listens_everywhere

    assert ZenohConfig(listen=("tcp/[::]:7447",), listen_on_every_interface=True)
    for endpoint in ("tcp/127.0.0.1:7447", "tcp/localhost:7447", "tcp/[::1]:7447",
                     "tcp/10.1.2.3:7447", "unixsock-stream//tmp/z.sock"):
        assert not listens_everywhere(endpoint), endpoint
    assert ZenohConfig(connect=("tcp/0.0.0.0:7447",))  # connecting there is local


def test_the_zenoh_can_bus_refuses_what_cannot_work() -> None:
    """A daemon's [can] options are the bus's or refused by name (they were dropped
    silently: a typo'd ``conect`` left a bus that heard nothing); the bus itself takes
    python-can's tools' other arguments, and refuses values that cannot work."""
    import can

    from onboard.runtime.can_edge import CanConfig, CanEdgeError, open_bus

    with pytest.raises(CanEdgeError, match="conect not an option of the zenoh bus"):
        open_bus(CanConfig(options=(("conect", "tcp/127.0.0.1:7447"),)))
    for kwargs, message in (({"listen": "tcp/0:7447"}, "every interface"),
                            ({"config_file": "/nonexistent.json5", "connect": "tcp/x:1"},
                             "does not exist"),
                            ({"wait_for_connect": "perhaps"}, "not true or false")):
        with pytest.raises(can.CanInitializationError, match=message):
            can.Bus(interface="zenoh", channel="opts", **kwargs)


def test_shipped_configs_keep_their_keys_and_parse() -> None:
    zen = load(ROOT / "configs" / "vehicle3.toml")
    assert Path(zen.model).is_file()
    assert zen.can.interface == "zenoh" and zen.cycle.policy.acc_dwell_s == 1.0
    assert zen.cycle.payoffs.alpha_m == 30.0
    vcan = load(ROOT / "configs" / "vehicle3-vcan.toml")
    assert vcan.can.interface == "socketcan" and vcan.can.channel == "vcan0"


def test_defaults_are_loopback_safe() -> None:
    cfg = parse("")
    assert cfg.zenoh.listen == () and cfg.zenoh.multicast_scouting is False
    assert cfg.can.interface == "zenoh" and cfg.can.channel == "vehicle3"
    assert cfg.cycle.vehicle_id == 3 and cfg.cycle.period_s == 0.01
    assert Path(cfg.model).name == "residual_cusum.onnx"


def test_relative_paths_are_the_config_files(tmp_path: Path) -> None:
    (tmp_path / "keys.toml").write_text("")
    path = tmp_path / "d.toml"
    path.write_text('[auth]\nscheme = "hmac"\nbeacon_keys = "keys.toml"\n'
                    '[recorder]\npath = "rec.jsonl"\n[zenoh]\nconfig_file = "z.json5"\n')
    cfg = load(path)
    assert cfg.auth.beacon_keys == str(tmp_path / "keys.toml")
    assert cfg.recorder.path == str(tmp_path / "rec.jsonl")
    assert cfg.zenoh.config_file == str(tmp_path / "z.json5")


def test_onboard_run_refuses_a_bad_config_in_one_line(tmp_path: Path) -> None:
    """As a user meets it: exit status 2, one line naming the key, no traceback, and the
    daemon never starts (no session, no bus)."""
    for text, key in (('[realtime]\ncpu = "one"\n', "[realtime] cpu"),
                      ("status_every = 0\n", "status_every"),
                      ('[policy]\nseed = "x"\n', "[policy] seed")):
        path = tmp_path / "bad.toml"
        path.write_text(text)
        done = subprocess.run([sys.executable, "-m", "onboard", "run", "--config", str(path)],
                              capture_output=True, text=True, timeout=60)
        assert done.returncode == 2, done.stderr
        lines = done.stderr.strip().splitlines()
        assert len(lines) == 1 and key in lines[0] and str(path) in lines[0], done.stderr


def test_rig_configs_are_written_through_the_schema(tmp_path: Path) -> None:
    from sim_harness.live.daemons import DaemonSpec, Transport
    from sim_harness.live.daemons import daemon_config as rig_config

    cfg = rig_config(DaemonSpec(4, defender="rule", alpha_m=10.0, seed=7),
                     Transport("peer", ("tcp/127.0.0.1:7447",)), tmp_path)
    again = daemon_config.parse(to_toml(cfg))
    assert again.cycle == cfg.cycle and again.can == cfg.can and again.zenoh == cfg.zenoh
