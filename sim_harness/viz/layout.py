"""The Foxglove layout of a platoon's recording (``docs/foxglove/platoon.json`` is the
default's, ``platoon-sim layout`` makes one for other platoons), built with foxglove-sdk's
layout types so that Foxglove's own format is what is written: the platoon in 3D, the gaps
and speeds of every pair, each follower's mode as state transitions, each guard's P(acc),
P(a), score and spacing error, its checks as a table, its beacons, mode frame and the
attacker's events as raw messages."""

from __future__ import annotations

import json
from typing import Any

from onboard.viz.schemas import ATTACKER_TOPIC, SCENE_TOPIC, vehicle_topic

# one colour per vehicle, as docs/figures use them (matplotlib's tab10)
COLOURS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2",
           "#7f7f7f", "#bcbd22", "#17becf")


def _colour(vehicle: int) -> str:
    return COLOURS[(vehicle - 1) % len(COLOURS)]


def platoon_layout(n_vehicles: int = 4, defended: tuple[int, ...] = (3,)) -> dict[str, Any]:
    """The layout as JSON-ready data (Foxglove's layout format, version 1)."""
    import foxglove.layouts as fl

    followers = range(2, n_vehicles + 1)

    def series(topic: str, field: str, label: str, vehicle: int) -> Any:
        return fl.PlotSeries(value=f"{topic}.{field}", label=label, color=_colour(vehicle),
                             timestamp_method="receiveTime")

    # top down (phi: the camera's angle from straight down, degrees), forward to the right
    scene = fl.ThreeDeePanel(title="platoon from above (frame: the leader; colour: mode)",
                             config=fl.ThreeDeeConfig(
                                 follow_tf="platoon", fixed_frame="platoon",
                                 topics={SCENE_TOPIC: fl.BaseRendererSceneUpdateTopicSettings(
                                     visible=True)},
                                 camera_state=fl.ThreeDeeCameraState(
                                     distance=70.0, perspective=False, phi=0.01,
                                     target_offset=[-15.0, 0.0, 0.0], theta_offset=0.0)))
    gaps = fl.PlotPanel(title="gap to the predecessor (m)", config=fl.PlotConfig(
        paths=[series(vehicle_topic(v, "state"), "gap_m", f"{v}:{v - 1}", v)
               for v in followers], show_legend=True, y_axis_label="m"))
    speeds = fl.PlotPanel(title="speed (m/s)", config=fl.PlotConfig(
        paths=[series(vehicle_topic(v, "state"), "speed_mps", str(v), v)
               for v in range(1, n_vehicles + 1)], show_legend=True, y_axis_label="m/s"))
    modes = fl.StateTransitionsPanel(title="mode each follower drives", config=fl.
                                     StateTransitionsConfig(paths=[
                                         fl.StateTransitionsSeries(
                                             value=f"{vehicle_topic(v, 'state')}.mode",
                                             label=f"vehicle {v}",
                                             timestamp_method="receiveTime")
                                         for v in followers]))
    world = fl.SplitContainer(direction="column", items=[
        fl.SplitItem(proportion=1.2, content=scene), fl.SplitItem(content=gaps),
        fl.SplitItem(content=speeds), fl.SplitItem(proportion=0.6, content=modes)])
    guards = [fl.TabItem(title=f"guard {v}", content=_guard(fl, v)) for v in defended]
    guards.append(fl.TabItem(title="attacker", content=fl.RawMessagesPanel(
        title="the attacker's events", config=fl.RawMessagesConfig(
            topic_path=ATTACKER_TOPIC))))
    layout = fl.Layout(content=fl.SplitContainer(direction="row", items=[
        fl.SplitItem(proportion=1.4, content=world),
        fl.SplitItem(content=fl.TabContainer(tabs=guards))]))
    return json.loads(layout.to_json())  # type: ignore[no-any-return]


def _guard(fl: Any, v: int) -> Any:
    guard = vehicle_topic(v, "guard")

    def line(field: str, label: str, colour: str) -> Any:
        return fl.PlotSeries(value=f"{guard}.{field}", label=label, color=colour,
                             timestamp_method="receiveTime")

    game = fl.PlotPanel(title=f"vehicle {v}: the game and the detector", config=fl.PlotConfig(
        paths=[line("p_acc", "P(acc)", "#d62728"), line("p_attack", "P(a)", "#9467bd"),
               line("score", "detector score", "#7f7f7f")], show_legend=True,
        min_y_value=0.0, max_y_value=1.0))
    spacing = fl.PlotPanel(title=f"vehicle {v}: spacing error (m)", config=fl.PlotConfig(
        paths=[line("spacing_error_m", "eps (filtered)", "#1f77b4")], show_legend=True))
    mode = fl.StateTransitionsPanel(title=f"vehicle {v}: mode commanded", config=fl.
                                    StateTransitionsConfig(paths=[
                                        fl.StateTransitionsSeries(
                                            value=f"{guard}.mode", label="guard",
                                            timestamp_method="receiveTime"),
                                        fl.StateTransitionsSeries(
                                            value=f"{vehicle_topic(v, 'can/GUARD_MODE')}"
                                            ".mode", label="GUARD_MODE on CAN",
                                            timestamp_method="receiveTime")]))
    checks = fl.TablePanel(title=f"vehicle {v}: plausibility checks",
                           config=fl.TableConfig(topic_path=f"{guard}.checks"))
    beacons = fl.RawMessagesPanel(title=f"vehicle {v}: beacons received", config=fl.
                                  RawMessagesConfig(topic_path=vehicle_topic(v, "beacons")))
    frame = fl.RawMessagesPanel(title=f"vehicle {v}: guard (whole message)", config=fl.
                                RawMessagesConfig(topic_path=guard))
    return fl.SplitContainer(direction="column", items=[
        fl.SplitItem(content=game), fl.SplitItem(proportion=0.7, content=spacing),
        fl.SplitItem(proportion=0.5, content=mode), fl.SplitItem(content=checks),
        fl.SplitItem(content=fl.TabContainer(tabs=[
            fl.TabItem(title="beacons", content=beacons),
            fl.TabItem(title="guard", content=frame)]))])


def message_paths(layout: Any) -> list[str]:
    """Every message path a layout's panels read (``value`` and ``topicPath`` strings)."""
    found: list[str] = []
    if isinstance(layout, dict):
        for key, value in layout.items():
            if key in ("value", "topicPath") and isinstance(value, str):
                found.append(value)
            else:
                found.extend(message_paths(value))
    elif isinstance(layout, list):
        for item in layout:
            found.extend(message_paths(item))
    return found
