"""A figure drawn from an MCAP recording alone (``platoon-sim view FILE --plot PNG``): the
gap of every pair and the speeds, one guard's mode, P(acc), P(a) and detector score, and
its beacons (how old each was when its guard took it, which were lost on the air, which the
attacker made). What a viewer's panels show, for a reader without one."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from onboard.viz.schemas import ATTACKER_TOPIC, FATES_TOPIC, vehicle_topic
from sim_harness.reporting.plots import _pyplot
from sim_harness.viz.look import describe, series
from sim_harness.viz.world_topics import COLOURS


def _shade(mode: str) -> tuple[float, float, float] | None:
    from onboard.core.messages import Mode

    return None if mode == "CACC" else COLOURS[Mode[mode]]


def _spans(times: list[float], values: list[str]) -> list[tuple[float, float, str]]:
    """(start, end, value) of each run of equal values."""
    out: list[tuple[float, float, str]] = []
    for t, value in zip(times, values, strict=True):
        if out and out[-1][2] == value:
            out[-1] = (out[-1][0], t, value)
        else:
            out.append((t, t, value))
    return out


def mcap_figure(path: Path, vehicle: int | None = None, title: str | None = None) -> Any:
    """The figure of the recording at ``path``; ``vehicle``: whose guard (default: the
    first that has one)."""
    plt = _pyplot()
    info = describe(path)
    topics = info["topics"]
    guards = sorted(int(t.split("/")[2]) for t in topics if t.endswith("/guard"))
    if vehicle is None and guards:
        vehicle = guards[0]
    states = sorted((t for t in topics if t.endswith("/state")),
                    key=lambda t: int(t.split("/")[2]))
    wanted = [*states, FATES_TOPIC, ATTACKER_TOPIC]
    if vehicle is not None:
        wanted += [vehicle_topic(vehicle, "guard"), vehicle_topic(vehicle, "beacons")]
    data = series(path, [t for t in wanted if t in topics])
    fig, axes = plt.subplots(4, 1, figsize=(11, 10), sharex=True,
                             height_ratios=(1.2, 1.0, 1.0, 0.9))
    gap_ax, speed_ax, guard_ax, beacon_ax = axes
    for topic in states:
        v = int(topic.split("/")[2])
        rows = data.get(topic, [])
        t = [r[0] for r in rows]
        colour = f"C{v - 1}"
        speed_ax.plot(t, [r[1]["speed_mps"] for r in rows], lw=1.0, color=colour,
                      label=str(v))
        if v > 1:
            gap_ax.plot(t, [r[1]["gap_m"] for r in rows], lw=1.0, color=colour,
                        label=f"{v}:{v - 1}")
    result = info["metadata"].get("result", {})
    if result.get("collided"):
        gap_ax.plot([result["collision_time_s"]], [0.0], "x", color="k", ms=9, mew=2,
                    label="collision")
    onset = result.get("onset_time_s")
    for ax in axes:
        if onset is not None:
            ax.axvline(onset, color="grey", ls="--", lw=0.8)
        ax.grid(alpha=0.3)
    gap_ax.set_ylabel("gap (m)")
    gap_ax.set_ylim(bottom=min(0.0, gap_ax.get_ylim()[0]))
    gap_ax.legend(loc="upper right", fontsize=8, ncol=4)
    speed_ax.set_ylabel("speed (m/s)")
    speed_ax.legend(loc="lower right", fontsize=8, ncol=5)
    if vehicle is not None:
        _guard(guard_ax, data.get(vehicle_topic(vehicle, "guard"), []), vehicle)
        _beacons(beacon_ax, data, vehicle)
    beacon_ax.set_xlabel("time (s)" + ("" if onset is None else "; dashed: attack onset"))
    run = info["metadata"].get("run", {})
    name = title or (f"{run.get('scenario', '?')} {run.get('defender', '')} seed "
                     f"{run.get('seed', '?')} ({run.get('world', '?')})")
    fig.suptitle(f"{name}: drawn from {path.name}", fontsize=11)
    fig.tight_layout()
    return fig


def _guard(ax: Any, rows: list[tuple[float, dict[str, Any]]], vehicle: int) -> None:
    times = [r[0] for r in rows]
    for start, end, mode in _spans(times, [r[1]["mode"] for r in rows]):
        shade = _shade(mode)
        if shade is not None:
            ax.axvspan(start, end + 0.01, color=shade, alpha=0.25, lw=0)
    nan = float("nan")
    ax.plot(times, [nan if r[1]["p_acc"] is None else r[1]["p_acc"] for r in rows],
            color="C3", lw=1.0, label="P(acc)")
    p_attack = [(t, r["p_attack"]) for t, r in rows if r["p_attack"] is not None]
    if p_attack:
        ax.plot(*zip(*p_attack, strict=True), color="C4", lw=1.0, ls="--", label="P(a)")
    scores = [(t, r["score"]) for t, r in rows if r["score"] is not None]
    if scores:
        ax.plot(*zip(*scores, strict=True), color="C7", lw=0.8, ls=":",
                label="detector score")
    ax.set_ylim(-0.05, 1.05)
    ax.set_ylabel(f"vehicle {vehicle}'s guard")
    ax.legend(loc="upper left", fontsize=8, ncol=3,
              title="shaded: out of CACC (orange ACC, red FAULT)", title_fontsize=7)


def _beacons(ax: Any, data: dict[str, list[tuple[float, dict[str, Any]]]],
             vehicle: int) -> None:
    received = data.get(vehicle_topic(vehicle, "beacons"), [])
    senders = sorted({r["sender"] for _, r in received})
    for sender in senders:
        rows = [(t, r) for t, r in received if r["sender"] == sender]
        ax.plot([t for t, _ in rows], [1e3 * r["age_s"] for _, r in rows], ".", ms=1.5,
                color=f"C{sender - 1}", label=f"from {sender}: age when taken")
        refused = [t for t, r in rows if r["verdict"] != "ACCEPTED"]
        if refused:
            ax.plot(refused, [0.0] * len(refused), "v", color=f"C{sender - 1}", ms=4,
                    label=f"from {sender}: refused")
    top = max([1e3 * r["age_s"] for _, r in received] + [10.0]) * 1.15
    lost = [r["sent_s"] for _, r in data.get(FATES_TOPIC, [])
            if r["receiver"] == vehicle and not r["delivered"]]
    if lost:
        ax.plot(lost, [top] * len(lost), "|", color="k", ms=8, label="lost on the air")
    falsified = [t for t, r in received if r["falsified"]]
    if not falsified:  # a live run knows them from the rig's radio, not per beacon
        falsified = [t for t, r in data.get(ATTACKER_TOPIC, [])
                     if r["event"] == "falsify" and r["receiver"] == vehicle]
    if falsified:
        ax.plot(falsified, [top * 0.92] * len(falsified), "|", color="C4", ms=6,
                label="made by the attacker")
    ax.set_ylabel(f"beacons at {vehicle} (ms)")
    ax.set_ylim(-0.05 * top, top * 1.08)
    ax.legend(loc="center left", fontsize=7, ncol=3)


def write_figure(path: Path, out: Path, vehicle: int | None = None) -> Path:
    fig = mcap_figure(path, vehicle)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    _pyplot().close(fig)
    return out
