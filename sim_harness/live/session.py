"""``platoon-sim live``: the platoon in real time with its daemons and no attacker of its own,
for a user to drop ``platoon-attack`` into by hand and watch (the terminal view, the bus),
with a summary and a figure at the end.

It prints first where the run is (its zenoh endpoint) and the exact ``platoon-attack`` line
to use; it runs until the scenario ends, ``duration_s`` passes, or SIGINT/SIGTERM (then the
step loop stops within a step, every daemon is stopped, and the summary is still written).
"""

from __future__ import annotations

import signal
import sys
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from onboard.core.messages import Mode, Reason
from onboard.runtime.resources import model_path
from sim_harness.experiments.pool import job
from sim_harness.live.daemons import (
    DaemonSpec,
    chance_world_of,
    daemon_validity,
    guard_settings,
    vehicle_clocks,
)
from sim_harness.live.demo import vcan_channels, watch_lines
from sim_harness.live.harness import LiveConfig, LiveError, LiveWorld, link_counts
from sim_harness.live.radio import link_name
from sim_harness.live.rig import LiveRig
from sim_harness.model.platoon import StepView
from sim_harness.model.result import RunResult
from sim_harness.plan.baselines import baseline

REFRESH_S = 0.5  # the view, twice a second
IN_FLIGHT_S = 0.05  # a falsified beacon this soon after the detach was sent before it


@dataclass(frozen=True, slots=True)
class SessionConfig:
    scenario: str = "S1"
    defended: tuple[int, ...] = (3,)
    defender: str = "game"  # none, rule, game (am = 30), game_am10
    seed: int = 0
    duration_s: float | None = None
    distance_m: float | None = None
    listen: str | None = None
    router: str | None = None
    auth: str = "ecdsa"  # the rig's beacons: ecdsa (a throwaway platoon), hmac or none
    can: str = "auto"
    rig_timeouts: bool = True
    heartbeat_timeout_s: float = 0.3
    # the radio (the medium's and the daemons' beacon interval), the controllers
    # the world's overrides by the plan's dotted names (sim_harness.plan.params)
    overrides: Mapping[str, Any] = field(default_factory=dict)
    fallback: str = "acc"  # what the daemons' followers drive out of CACC: acc or dcacc
    can_log: Path | None = None  # a directory: each daemon logs its bus there (candump .log)
    model: Path = field(default_factory=model_path)
    mcap: Path | None = None  # record every topic here (the viz extra)
    foxglove_port: int | None = None  # serve them over Foxglove's WebSocket protocol


def _fmt(value: float | None, spec: str, none: str = "-") -> str:
    return none if value is None else format(value, spec)


class View:
    """The run as it goes: a table refreshed twice a second in a terminal (``rich``), a
    plain line a second otherwise (or when rich is not installed)."""

    def __init__(self, world: LiveWorld, defended: tuple[int, ...], out: Any, rich: bool
                 ) -> None:
        self.world = world
        self.defended = defended
        self.out = out
        self._next = 0.0
        self._live: Any = None
        if rich:
            try:
                from rich.console import Console
                from rich.live import Live

                self._live = Live(console=Console(file=out), refresh_per_second=2,
                                  transient=False)
                self._live.start()
            except ImportError:
                self._live = None
        self._plain_every = REFRESH_S if self._live is not None else 1.0

    def rows(self, view: StepView) -> tuple[list[list[str]], list[list[str]]]:
        """(per vehicle, per link) rows of text."""
        world = self.world
        platoon = world.platoon
        vehicles = getattr(world.modes, "vehicles", {})
        out_v = []
        for i in range(1, platoon.n):
            vid = i + 1
            veh = vehicles.get(vid)
            mode = view.modes[i]
            reason = "" if veh is None else (Reason(veh.reason).name or "")
            out_v.append([str(vid), f"{platoon.gaps[i - 1]:.2f}", f"{platoon.v[i]:.1f}",
                          mode.name + (f" {reason}" if reason and reason != "NONE" else ""),
                          "-" if veh is None else f"{veh.p_acc:.2f}",
                          "-" if veh is None else f"{veh.cycle_max_us:.0f}",
                          "-" if veh is None else str(veh.deadline_misses),
                          "daemon" if vid in self.defended else "trusts V2V"])
        links = getattr(world.link, "links", {})
        diverted = world.medium.diverted() if hasattr(world.link, "medium") else set()
        out_l = []
        for (s, r), stats in links.items():
            c = link_counts(stats)
            out_l.append([f"{s}->{r}", str(c["genuine"]), str(c["falsified"]),
                          str(c["stale"] + c["unauthentic"]), str(c["not_delivered"]),
                          "attached" if (s, r) in diverted else ""])
        return out_v, out_l

    def __call__(self, view: StepView) -> None:
        now = time.monotonic()
        if now < self._next:
            return
        self._next = now + self._plain_every
        vehicles, links = self.rows(view)
        if self._live is not None:
            self._live.update(self._table(view, vehicles, links))
            return
        text = " | ".join(f"{v[0]}: {v[1]} m {v[2]} m/s {v[3]}" for v in vehicles)
        attached = [f"{lk[0]} injector" for lk in links if lk[5]]
        falsified = sum(int(lk[2]) for lk in links)
        print(f"t={view.t_s:6.1f} s | {text} | falsified {falsified}"
              + (f" | {', '.join(attached)}" if attached else ""), file=self.out, flush=True)

    def _table(self, view: StepView, vehicles: list[list[str]], links: list[list[str]]
               ) -> Any:
        from rich.console import Group
        from rich.table import Table

        top = Table(title=f"live platoon, t = {view.t_s:.1f} s", title_justify="left")
        for name in ("vehicle", "gap m", "speed m/s", "mode (reason)", "P(acc)",
                     "cycle max us", "misses", ""):
            top.add_column(name)
        for row in vehicles:
            top.add_row(*row)
        bottom = Table(title="links: beacons delivered", title_justify="left")
        for name in ("link", "genuine", "falsified", "stale/bad", "not delivered", "injector"):
            bottom.add_column(name)
        for row in links:
            bottom.add_row(*row)
        return Group(top, bottom)

    def close(self) -> None:
        if self._live is not None:
            self._live.stop()


def _attachments(result: RunResult, events: Any) -> dict[str, list[dict[str, Any]]]:
    """Per link, each injector's attach and detach (scenario s) and what was delivered
    falsified while it was there and after it left."""
    out: dict[str, list[dict[str, Any]]] = {}
    if events is None:
        return out
    end = result.end_time_s
    for link, stats in result.live.links.items():
        ons = [w - result.live.start_wall_s for w, lk in events.attached if lk == link]
        offs = [w - result.live.start_wall_s for w, lk in events.detached if lk == link]
        rows = []
        for i, on in enumerate(ons):
            off = offs[i] if i < len(offs) else None
            until = off if off is not None else end
            nxt = ons[i + 1] if i + 1 < len(ons) else end
            # a beacon the injector sent just before it left may land a step later
            during = sum(1 for t, genuine in stats.deliveries
                         if on <= t <= until + IN_FLIGHT_S and not genuine)
            after = sum(1 for t, genuine in stats.deliveries
                        if off is not None and off + IN_FLIGHT_S < t < nxt and not genuine)
            rows.append({"attached_s": round(on, 3),
                         "detached_s": None if off is None else round(off, 3),
                         "falsified_while_attached": during, "falsified_after": after})
        if rows:
            out[link_name(*link)] = rows
    return out


def _first_fallback_after_falsified(result: RunResult) -> float | None:
    """From the first falsified beacon any follower received to its first non-CACC step."""
    firsts = [(stats.first_falsified_s, r) for (_, r), stats in result.live.links.items()
              if stats.first_falsified_s is not None]
    if not firsts:
        return None
    onset, receiver = min(firsts)
    after = (result.trace.t_s >= onset) & (result.trace.modes[:, receiver - 2] != int(Mode.CACC))
    hits = np.flatnonzero(after)
    return None if hits.size == 0 else round(float(result.trace.t_s[hits[0]] - onset), 3)


def _gap(value: float) -> float | None:
    return round(value, 4) if np.isfinite(value) else None  # None: no step was run


def summary(result: RunResult, stats: dict[int, dict[str, Any] | None], events: Any,
            outcome: str) -> dict[str, Any]:
    live = result.live
    assert live is not None
    return {
        "outcome": outcome, "end_time_s": round(result.end_time_s, 3),
        "min_gap_m": _gap(result.min_gap_m), "min_gap_by_pair_m":
        {k: _gap(v) for k, v in result.min_gap_by_pair_m.items()},
        "collided": result.collided, "collision_time_s": result.collision_time_s,
        "falsified_beacons": sum(s.falsified for s in result.live.links.values()),
        "first_falsified_s": min((s.first_falsified_s for s in result.live.links.values()
                                  if s.first_falsified_s is not None), default=None),
        "first_fallback_after_falsified_s": _first_fallback_after_falsified(result),
        "mode_switches_by_vehicle": result.mode_switches_by_vehicle,
        # the target's time out of CACC, by cause (a live run has no onset of its own:
        # "post" is after the first falsified beacon)
        **{key: round(value, 6) for key, value in result.fallback_fractions.items()},
        "daemons": {str(v): None if s is None else {
            "stages": s.get("stages"), "total": s.get("total"), "cycles": s.get("cycles"),
            "deadline_misses": s.get("deadline_misses"),
            "rejects_by_reason": s.get("rejects_by_reason")} for v, s in stats.items()},
        "links": {link_name(*k): link_counts(ls) for k, ls in live.links.items()},
        "injectors": _attachments(result, events),
        "harness": {"late_steps": live.late_steps, "max_lag_s": round(live.max_lag_s, 4),
                    "startup_s": round(live.startup_s, 2),
                    "heartbeat_gaps": {str(v): g for v, g in live.heartbeat_gaps.items()}},
    }


def live_figure(result: RunResult, events: Any, defended: tuple[int, ...]) -> Any:
    """Every pair's gap and every follower's mode over time, each injector's attach and
    detach marked."""
    from sim_harness.reporting.plots import _pyplot

    plt = _pyplot()
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(9, 6.5), sharex=True,
                                      gridspec_kw={"height_ratios": [3, 1]})
    n = result.trace.gap_m.shape[1]
    for j in range(n):
        top.plot(result.trace.t_s, result.trace.gap_m[:, j], lw=1.3, label=f"{j + 2} to {j + 1}")
        in_acc = result.trace.modes[:, j] != int(Mode.CACC)
        bottom.fill_between(result.trace.t_s, j, j + 0.8 * in_acc, step="post", alpha=0.7,
                            color=f"C{j}")
    marked: set[str] = set()
    if events is not None:
        for kind, style in (("attached", ("tab:purple", "--")), ("detached", ("tab:brown",
                                                                               "-."))):
            for wall, link in getattr(events, kind):
                t_s = wall - result.live.start_wall_s
                if 0.0 <= t_s <= result.end_time_s:
                    label = f"injector {kind}"
                    for ax in (top, bottom):
                        ax.axvline(t_s, color=style[0], ls=style[1], lw=0.9,
                                   label=None if label in marked or ax is bottom else
                                   f"{label} ({link[0]}->{link[1]})")
                    marked.add(label)
    top.set_ylabel("gap (m)")
    top.set_ylim(bottom=0)
    top.grid(alpha=0.3)
    top.legend(fontsize=8, ncol=2)
    top.set_title(f"live platoon: daemons on vehicle{'s' if len(defended) > 1 else ''} "
                  f"{', '.join(map(str, defended))}")
    bottom.set_yticks([j + 0.4 for j in range(n)], [f"vehicle {j + 2}" for j in range(n)])
    bottom.set_ylabel("in ACC")
    bottom.set_xlabel("time (s)")
    fig.tight_layout()
    return fig


def _viz(cfg: SessionConfig, rig: LiveRig, planned: Any, say: Any) -> tuple[Any, Any]:
    """The session's MCAP file and/or Foxglove server, and the observer that feeds them;
    (None, None) where neither was asked for."""
    if cfg.mcap is None and cfg.foxglove_port is None:
        return None, None
    from onboard.viz.sink import Sink
    from sim_harness.study.version import code_version
    from sim_harness.viz.live import LiveRecording

    assert rig.world is not None
    sc = planned.scenario
    sink = Sink(mcap=cfg.mcap, port=cfg.foxglove_port, metadata={"run": {
        "scenario": sc.name, "defender": cfg.defender, "seed": cfg.seed,
        "defended": list(cfg.defended), "world": "live", "code_version": code_version()}})
    if sink.port is not None:
        say(f"foxglove: open ws://127.0.0.1:{sink.port} in Foxglove or Lichtblick (Open "
            f"connection, Foxglove WebSocket); layout docs/foxglove/platoon.json")
    if cfg.mcap is not None:
        say(f"recording: {cfg.mcap} (MCAP)")
    recordings = {v: d.recording for v, d in rig.daemons.items() if d.recording is not None}
    return sink, LiveRecording(sink, recordings, rig.world.clock)


def run_session(cfg: SessionConfig, workdir: Path, say: Any = print, view_out: Any = None,
                rich: bool = False, plot_dir: Path | None = None) -> dict[str, Any]:
    """The session; its summary (the --json object)."""
    chosen = baseline(cfg.defender)
    policy, alpha_m = chosen.defender.value, chosen.alpha_m
    # the world of the one plan; the attack is whatever injector is dropped in by hand
    overrides: dict[str, Any] = {**cfg.overrides, "attack.kind": "none",
                                 "defended": list(cfg.defended)}
    if cfg.distance_m is not None:
        overrides["world.distance_m"] = cfg.distance_m
    planned = job(cfg.scenario, cfg.defender, cfg.seed, overrides).plan
    world = planned.scenario.world
    guard = guard_settings(planned.defence.cycle, world)
    channels = None if cfg.can == "zenoh" else vcan_channels(cfg.defended)
    if cfg.can == "vcan" and channels is None:
        raise LiveError("--can vcan: no vcan0 on this machine (see hil_tests/README.md)")
    target = 3 if 3 in cfg.defended else cfg.defended[0]
    clocks = vehicle_clocks(world, cfg.seed)
    specs = [DaemonSpec(v, defender=policy, alpha_m=alpha_m, seed=cfg.seed, model=cfg.model,
                        fallback=cfg.fallback,
                        can_log=None if cfg.can_log is None
                        else cfg.can_log / f"vehicle{v}.log",
                        validity=daemon_validity(cfg.rig_timeouts,
                                                 world.channel.beacon_interval_s,
                                                 world.sensors.radar_timeout_s(world.dt_s),
                                                 planned.defence.cycle.validity
                                                 .beacon_timeout_intervals),
                        spacing_policy=world.spacing_policy,
                        predecessor_length_m=world.lengths_m[v - 2],
                        predecessor_lag_s=world.lags_s[v - 2],
                        clock=clocks[v], guard=guard,
                        chance_world=chance_world_of(cfg.model, world),
                        record=cfg.mcap is not None or cfg.foxglove_port is not None)
             for v in cfg.defended]
    live_cfg = LiveConfig(world, seed=cfg.seed, defended=cfg.defended, target=target,
                          heartbeat_timeout_s=cfg.heartbeat_timeout_s)
    rig = LiveRig(live_cfg, workdir, specs, router=cfg.router,
                  can_interface="zenoh" if channels is None else "socketcan",
                  can_channels=channels, listen=cfg.listen, auth=cfg.auth)
    with rig:
        assert rig.world is not None
        world_ = rig.world
        client = cfg.router is not None
        say(f"platoon: {cfg.scenario}, zenoh at {rig.endpoint}"
            f"{' (a router: every session its client)' if client else ''}; daemons on "
            f"{', '.join(f'vehicle {v}' for v in cfg.defended)}")
        beacons = (f"signed (ECDSA; the throwaway platoon's certificates in {rig.pki_dir})"
                   if rig.auth == "ecdsa" else "HMAC-tagged" if rig.auth == "hmac"
                   else "NOT authenticated")
        frames = "authenticated (SecOC-style)" if rig.secoc_path else "counter-only"
        say(f"auth: beacons {beacons}, CAN frames {frames}")
        insider = " ".join(rig.insider_args())  # vehicle 2's key: beacons are signed
        say(f"attack: platoon-attack --connect {rig.endpoint}"
            f"{' --mode client' if client else ''}{' ' + insider if insider else ''} "
            "--link 2->3 boiling-frog")
        for line in watch_lines(rig.endpoint, cfg.defended, channels, client):
            say(line)

        why = {"stop": "ended"}  # ended (the route), duration, interrupted

        def stop(_signum: int, _frame: object) -> None:
            why["stop"] = "interrupted"
            world_.stop = True

        previous = {s: signal.signal(s, stop) for s in (signal.SIGINT, signal.SIGTERM)}
        view = View(world_, cfg.defended, view_out or sys.stdout, rich)

        shown = {"reports": 0}

        def on_step(v: StepView) -> None:
            for vid, d in rig.daemons.items():
                if not d.alive and not d.killed:
                    raise LiveError(f"the daemon of vehicle {vid} exited "
                                    f"(rc {d.proc.returncode}):\n{d.log_tail()}")
            view(v)
            for r in rig.reports[shown["reports"]:]:  # each as it comes, once
                shown["reports"] += 1
                say(f"misbehaviour report at t={v.t_s:.1f} s: vehicle {r.get('reporter')} "
                    f"suspects {r.get('suspect')} (checks failed: "
                    f"{', '.join(r.get('checks_failed') or []) or 'none'}, detector score "
                    f"{r.get('score') if r.get('score') is not None else '?'}), signature "
                    f"{'verified' if r.get('verified') else r.get('error', 'not checked')}")
            if cfg.duration_s is not None and v.t_s >= cfg.duration_s:
                why["stop"] = "duration"
                world_.stop = True

        sink, recording = _viz(cfg, rig, planned, say)
        try:
            try:
                result = world_.run(on_step, observer=recording)
            finally:
                view.close()
                for s, handler in previous.items():
                    signal.signal(s, handler)
            outcome = "collided" if result.collided else why["stop"]
            events = world_.medium.events
            stats = rig.stop_daemons()
            if sink is not None and recording is not None:
                from sim_harness.viz.virtual import result_metadata

                recording.finish()
                sink.metadata("result", result_metadata(result, sink))
        finally:
            if sink is not None:
                sink.close()  # a run cut short still leaves a file every reader opens
        reports = list(rig.reports)
        rig.write_reports(workdir / "misbehaviour.jsonl")
    report = summary(result, stats, events, outcome)
    report["misbehaviour_reports"] = reports  # also in the workdir's misbehaviour.jsonl
    if plot_dir is not None:
        from sim_harness.reporting.plots import _pyplot

        fig = live_figure(result, events, cfg.defended)
        plot_dir.mkdir(parents=True, exist_ok=True)
        fig.savefig(plot_dir / "live.png", dpi=110)
        _pyplot().close(fig)
        report["plot"] = str(plot_dir / "live.png")
    return report
