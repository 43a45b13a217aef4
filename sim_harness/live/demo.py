"""The live S1 demo: the platoon in real time, the daemon(s) as real processes, the injector
dropped in while the platoon drives, beside the same scenario in virtual time."""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from onboard.core.messages import Mode
from onboard.runtime.resources import model_path
from onboard.runtime.zenoh_config import free_loopback_port
from sim_harness.experiments.pool import job
from sim_harness.live.daemons import (
    DaemonSpec,
    daemon_validity,
    guard_settings,
    vehicle_clocks,
)
from sim_harness.live.harness import LiveConfig, LiveError, StepView, live_summary
from sim_harness.live.radio import link_name
from sim_harness.live.rig import LiveRig
from sim_harness.model.result import RunResult
from sim_harness.plan.baselines import LIVE_DEFENDERS, baseline
from sim_harness.virtual.world import initial_positions, run
from sim_harness.viz.live import LiveRecording
from sim_harness.viz.virtual import recorded_run, result_metadata

DEFENDERS = LIVE_DEFENDERS


@dataclass(frozen=True, slots=True)
class DemoConfig:
    scenario: str = "S1"
    defenders: tuple[str, ...] = ("none", "game")
    seed: int = 0
    defended: tuple[int, ...] = (3,)
    link: tuple[int, int] = (2, 3)
    attach_m: float = 300.0  # the injector process starts when the target has driven this
    onset_m: float | None = None  # default: the scenario's (500 m driven for S1)
    distance_m: float | None = None  # default: the scenario's
    model: Path = field(default_factory=model_path)
    router: str | None = None  # a zenoh router endpoint; None: peer-to-peer
    auth: str = "ecdsa"  # the rig's beacons: ecdsa (a throwaway platoon), hmac or none
    can: str = "auto"  # auto (vcan if present), zenoh, vcan
    heartbeat_timeout_s: float = 0.3
    rig_timeouts: bool = True  # False: the daemon's vehicle time-outs (see RIG_VALIDITY)
    # the world's overrides by the plan's dotted names (sim_harness.plan.params): the radio
    # (the medium's and the daemons' beacon interval), the laws
    overrides: Mapping[str, Any] = field(default_factory=dict)
    fallback: str = "acc"  # what the daemons' followers drive out of CACC: acc or dcacc
    can_log: Path | None = None  # a directory: each daemon logs its bus there (candump .log)
    listen: str | None = None  # the harness's zenoh endpoint (default: a free loopback port)
    mcap_dir: Path | None = None  # every topic of each run: demo-NAME-live/virtual.mcap
    server: Any = None  # a Foxglove WebSocket sink (onboard.viz.sink.Sink) the live runs go to


def vcan_channels(defended: tuple[int, ...]) -> dict[int, str] | None:
    """vcan0 for one daemon, vcan0.. for several, where the kernel has them."""
    names = {vid: f"vcan{i}" for i, vid in enumerate(defended)}
    if all(Path(f"/sys/class/net/{n}").exists() for n in names.values()):
        return names
    return None


def watch_lines(endpoint: str, defended: tuple[int, ...], channels: dict[int, str] | None,
                client: bool) -> list[str]:
    """How to watch each defended vehicle's bus while the run goes on."""
    lines = []
    for vid in defended:
        if channels:
            lines.append(f"watch vehicle {vid}'s bus: candump {channels[vid]}")
            continue
        mode = " mode=client" if client else ""
        lines.append(f"watch vehicle {vid}'s bus: python -m can.logger -i zenoh -c vehicle{vid} "
                     f"--bus-kwargs connect={endpoint}{mode}")
    return lines


def run_defender(cfg: DemoConfig, name: str, workdir: Path, say: Any = print
                 ) -> dict[str, Any]:
    chosen = baseline(name)
    policy, alpha_m = chosen.defender.value, chosen.alpha_m
    sender, receiver = cfg.link
    overrides: dict[str, Any] = {**cfg.overrides, "attack.sender_id": sender,
                                 "attack.receiver_id": receiver,
                                 "defended": list(cfg.defended), "detector.model": str(cfg.model),
                                 "policy.fallback": cfg.fallback}
    if cfg.distance_m is not None:
        overrides["world.distance_m"] = cfg.distance_m
    if cfg.onset_m is not None:
        overrides["attack.onset_m"] = cfg.onset_m
    # the same plan for the live run's world and the virtual run beside it
    planned = job(cfg.scenario, chosen.name, cfg.seed, overrides).plan
    world, attack = planned.scenario.world, planned.scenario.attack
    onset_m = attack.onset_m
    start = initial_positions(world)[receiver - 1]
    channels = None if cfg.can == "zenoh" else vcan_channels(cfg.defended)
    if cfg.can == "vcan" and channels is None:
        raise LiveError("--can vcan: no vcan0 on this machine (see hil_tests/README.md)")
    clocks = vehicle_clocks(world, cfg.seed)
    specs = [DaemonSpec(v, defender=policy, alpha_m=alpha_m, seed=cfg.seed, model=cfg.model,
                        fallback=cfg.fallback,
                        can_log=None if cfg.can_log is None
                        else cfg.can_log / f"{name}-vehicle{v}.log",
                        validity=daemon_validity(cfg.rig_timeouts,
                                                 world.channel.beacon_interval_s,
                                                 world.sensors.radar_timeout_s(world.dt_s),
                                                 planned.defence.cycle.validity
                                                 .beacon_timeout_intervals),
                        spacing_policy=world.spacing_policy,
                        predecessor_length_m=world.lengths_m[v - 2],
                        predecessor_lag_s=world.lags_s[v - 2],
                        clock=clocks[v],
                        guard=guard_settings(planned.defence.cycle, world),
                        record=cfg.mcap_dir is not None or cfg.server is not None)
             for v in cfg.defended]
    live_cfg = LiveConfig(world, seed=cfg.seed, defended=cfg.defended, target=receiver,
                          heartbeat_timeout_s=cfg.heartbeat_timeout_s)
    injector_args = ["--link", link_name(sender, receiver), "--seed", str(cfg.seed), "boiling-frog",
                     "--onset-position-m", f"{start + onset_m:.3f}"]
    attached = {"proc": None}

    def on_step(view: StepView) -> None:
        if attached["proc"] is None and view.distance_m[receiver - 1] >= cfg.attach_m:
            insider = ", an insider: it signs with vehicle 2's key" if rig.auth != "none" else ""
            say(f"  t={view.t_s:5.1f} s: vehicle {receiver} at {view.distance_m[receiver - 1]:.0f}"
                f" m driven, injector started (boiling frog from {onset_m:.0f} m{insider})")
            attached["proc"] = rig.start_injector(injector_args)

    rig = LiveRig(live_cfg, workdir / name, specs, router=cfg.router,
                  can_interface="zenoh" if channels is None else "socketcan",
                  can_channels=channels, listen=cfg.listen, auth=cfg.auth)
    with rig:
        say(f"{name}: daemon{'s' if len(specs) > 1 else ''} of vehicle"
            f"{'s' if len(specs) > 1 else ''} {', '.join(map(str, cfg.defended))} started "
            f"({'vcan' if channels else 'zenoh CAN'}, "
            f"{'router ' + cfg.router if cfg.router else 'peer-to-peer'}); zenoh at "
            f"{rig.endpoint}")
        for line in watch_lines(rig.endpoint, cfg.defended, channels, cfg.router is not None):
            say(f"  {line}")
        file, sink, recording = _live_recording(cfg, name, rig, planned)
        try:
            result = rig.run(on_step, recording)
            stats = rig.stop_daemons()
            events = rig.world.medium.events if rig.world is not None else None
            if recording is not None:
                recording.finish()
                sink.metadata("result", result_metadata(result, sink))
        finally:
            if file is not None:
                file.close()
    # the injector's attach and detach, in scenario time (the medium's events are wall times)
    injector = {"attached": [], "detached": []} if events is None else {
        kind: [round(wall - result.live.start_wall_s, 3) for wall, link in getattr(events, kind)
               if link == (sender, receiver)] for kind in ("attached", "detached")}
    if cfg.mcap_dir is None:
        virtual = run(world, attack, planned.defence, cfg.seed, record=True)
    else:
        path = cfg.mcap_dir / f"demo-{name}-virtual.mcap"
        virtual = recorded_run(planned, path)
        say(f"  recorded {cfg.mcap_dir / f'demo-{name}-live.mcap'} and {path}")
    daemon = stats.get(receiver) or next((s for s in stats.values() if s), None)
    say(f"  {'collided' if result.collided else 'no collision'}, min gap "
        f"{result.min_gap_m:.2f} m (virtual time {virtual.min_gap_m:.2f} m)")
    return {"result": result, "virtual": virtual, "daemon": daemon, "stats": stats,
            "injector": injector}


def _live_recording(cfg: DemoConfig, name: str, rig: LiveRig, planned: Any
                    ) -> tuple[Any, Any, Any]:
    """The live run's file (or None), its sinks as one (the file and the demo's server)
    and the observer feeding them; Nones where neither was asked for."""
    if cfg.mcap_dir is None and cfg.server is None:
        return None, None, None
    from onboard.viz.sink import Fanout, Sink
    from sim_harness.study.version import code_version

    assert rig.world is not None
    sc = planned.scenario
    file = None if cfg.mcap_dir is None else Sink(
        mcap=cfg.mcap_dir / f"demo-{name}-live.mcap", metadata={"run": {
            "scenario": sc.name, "defender": name, "seed": cfg.seed, "world": "live",
            "attack": sc.attack.threat, "defended": list(cfg.defended),
            "code_version": code_version()}})
    sink = Fanout(file, cfg.server)
    recordings = {v: d.recording for v, d in rig.daemons.items() if d.recording is not None}
    return file, sink, LiveRecording(sink, recordings, rig.world.clock)  # type: ignore[arg-type]


def summary(out: dict[str, Any]) -> dict[str, Any]:
    r: RunResult = out["result"]
    live = live_summary(r)
    vr: RunResult = out["virtual"]
    d = out["daemon"] or {}
    collision_after = (None if r.collision_time_s is None or r.onset_time_s is None
                       else round(r.collision_time_s - r.onset_time_s, 3))
    return {
        "min_gap_m": round(r.min_gap_m, 4), "min_gap_target_m": round(r.min_gap_target_m, 4),
        "min_gap_by_pair_m": {k: round(v, 4) for k, v in r.min_gap_by_pair_m.items()},
        "mode_switches": r.mode_switches, "collided": r.collided,
        "first_fallback_after_onset_s": None if r.first_fallback_after_onset_s is None
        else round(r.first_fallback_after_onset_s, 3),
        "cycle_p99_us": d.get("total", {}).get("p99_us"),
        "onset_s": r.onset_time_s, "collision_after_onset_s": collision_after,
        "fallback_fraction_pre_onset": round(r.fallback_fraction_pre_onset, 4),
        **{k: round(v, 4) for k, v in r.fallback_fractions.items()},
        "virtual": {"min_gap_m": round(vr.min_gap_m, 4),
                    "fallback_fraction_pre_onset": round(vr.fallback_fraction_pre_onset, 4),
                    **{k: round(getattr(vr, k), 4) for k in r.fallback_fractions},
                    "min_gap_target_m": round(vr.min_gap_target_m, 4),
                    "min_gap_by_pair_m": {k: round(v, 4) for k, v in vr.min_gap_by_pair_m.items()},
                    "mode_switches": vr.mode_switches, "collided": vr.collided,
                    "first_fallback_after_onset_s": vr.first_fallback_after_onset_s,
                    "collision_after_onset_s": None if vr.collision_time_s is None
                    or vr.onset_time_s is None
                    else round(vr.collision_time_s - vr.onset_time_s, 3)},
        "daemon": {"stages": d.get("stages"), "total": d.get("total"),
                   "wake_lateness": d.get("wake_lateness"), "cycles": d.get("cycles"),
                   "deadline_misses": d.get("deadline_misses"),
                   "rejects_by_reason": d.get("rejects_by_reason")},
        "harness": {"late_steps": r.live.late_steps, "max_lag_s": round(r.live.max_lag_s, 4),
                    "startup_s": round(r.live.startup_s, 2),
                    "heartbeat_gaps": live["heartbeat_gaps"], "links": live["links"]},
    }


def demo_figure(outs: dict[str, dict[str, Any]], receiver: int) -> Any:
    """The target's gap per defender, live beside virtual time, with the attack's onset and
    the injector's attach and detach marked; below, when each was in ACC."""
    from sim_harness.reporting.plots import _pyplot

    plt = _pyplot()
    fig, axes = plt.subplots(2, 1, figsize=(9, 6.5), sharex=True,
                             gridspec_kw={"height_ratios": [3, 1]})
    colours = {"none": "tab:red", "rule": "tab:orange", "game": "tab:blue",
               "game_am10": "tab:green"}
    marked: set[str] = set()

    def mark(ax: Any, t_s: float, kind: str) -> None:
        style = {"onset": ("k", ":"), "attached": ("tab:purple", "--"),
                 "detached": ("tab:brown", "-.")}[kind]
        label = {"onset": "attack onset (first falsified beacon)",
                 "attached": "injector attached", "detached": "injector detached"}[kind]
        ax.axvline(t_s, color=style[0], ls=style[1], lw=0.9,
                   label=None if kind in marked else label)
        marked.add(kind)

    for i, (name, out) in enumerate(outs.items()):
        r: RunResult = out["result"]
        vr: RunResult = out["virtual"]
        c = colours.get(name, f"C{i}")
        axes[0].plot(r.trace.t_s, r.trace.gap_m[:, receiver - 2], color=c, lw=1.5,
                     label=f"{name}, live")
        if vr.trace is not None:
            axes[0].plot(vr.trace.t_s, vr.trace.gap_m[:, receiver - 2], color=c, lw=1,
                         ls="--", label=f"{name}, virtual time")
        if r.onset_time_s is not None:
            mark(axes[0], r.onset_time_s, "onset")
        for kind in ("attached", "detached"):
            for t_s in out.get("injector", {}).get(kind, []):
                if 0.0 <= t_s <= (r.trace.t_s[-1] if len(r.trace.t_s) else 0.0):
                    mark(axes[0], t_s, kind)
        in_acc = r.trace.modes[:, receiver - 2] != int(Mode.CACC)
        axes[1].fill_between(r.trace.t_s, i, i + 0.8 * in_acc, step="post", color=c, alpha=0.7,
                             label=name)
    axes[0].set_ylabel(f"gap of vehicle {receiver} (m)")
    axes[0].set_ylim(bottom=0)
    axes[0].grid(alpha=0.3)
    axes[0].legend(fontsize=8, ncol=2)
    axes[0].set_title("live S1: daemons as processes, the injector dropped in")
    axes[1].set_yticks([i + 0.4 for i in range(len(outs))], list(outs))
    axes[1].set_ylabel("in ACC")
    axes[1].set_xlabel("time (s)")
    fig.tight_layout()
    return fig


def plot(outs: dict[str, dict[str, Any]], path: Path, receiver: int) -> None:
    from sim_harness.reporting.plots import _pyplot

    fig = demo_figure(outs, receiver)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    _pyplot().close(fig)


class Router:
    """``platoon-sim router`` as a child process, on a free loopback port."""

    def __init__(self, endpoint: str | None = None) -> None:
        self.endpoint = endpoint or f"tcp/127.0.0.1:{free_loopback_port()}"
        self.proc = subprocess.Popen([sys.executable, "-m", "sim_harness.cli.main", "router",
                                      "--listen", self.endpoint],
                                     stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        line = self.proc.stdout.readline() if self.proc.stdout else ""
        if "listening" not in line:
            self.close()
            raise LiveError(f"the zenoh router did not start: {line.strip()}")

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            self.proc.wait(timeout=10)


def run_demo(cfg: DemoConfig, say: Any = print, workdir: Path | None = None
             ) -> dict[str, dict[str, Any]]:
    """Each defender in turn; the raw outputs (``summary`` makes them JSON)."""
    if workdir is None:
        workdir = Path(tempfile.mkdtemp(prefix="platoon-demo-"))
    outs = {}
    for name in cfg.defenders:
        if name not in DEFENDERS:
            raise LiveError(f"unknown defender {name!r}; known: {', '.join(DEFENDERS)} "
                            "(platoon-sim baselines)")
        t0 = time.monotonic()
        outs[name] = run_defender(cfg, name, workdir, say)
        say(f"  ({time.monotonic() - t0:.0f} s wall)")
    return outs
