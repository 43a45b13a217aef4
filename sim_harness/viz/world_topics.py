"""The world's topics of a simulated run, one builder for the virtual world and the live rig
(both drive the same platoon model): each vehicle's true state, the platoon as a 3D scene,
the channel's fate of each beacon on each link, the attacker's events."""

from __future__ import annotations

from typing import Any

from onboard.core.messages import Beacon, Mode
from onboard.viz.guard_topics import num
from onboard.viz.schemas import ATTACKER_TOPIC, FATES_TOPIC, SCENE_TOPIC, vehicle_topic
from sim_harness.model.channel import Air, Fate
from sim_harness.model.platoon import Platoon

SCENE_EVERY = 4  # steps: the 3D view at 25 Hz (a viewer's frame rate; the plots take 100 Hz)
LANE_WIDTH_M = 3.5
VEHICLE_WIDTH_M = 1.8  # a car's; the scene is a sketch, the gaps are the data
TRUCK_WIDTH_M = 2.55  # EU's limit for trucks
DASH_M = 3.0  # a lane dash's length, and every DASH_EVERY_M one (EU motorway markings 3/9)
DASH_EVERY_M = 12.0
COLOURS = {Mode.CACC: (0.18, 0.64, 0.29), Mode.ACC: (0.95, 0.55, 0.10),
           Mode.FAULT: (0.84, 0.15, 0.16), Mode.DCACC: (0.93, 0.80, 0.15)}
BEACON_FIELDS = ("sender_id", "seq", "sent_s", "position_m", "speed_mps", "accel_mps2",
                 "mode", "detached")

Messages = list[tuple[float, str, dict[str, Any]]]


class WorldTopics:
    """Messages of the platoon's truth, step by step."""

    def __init__(self, n_vehicles: int) -> None:
        self.n = n_vehicles
        self.state_topics = [vehicle_topic(v, "state") for v in range(1, n_vehicles + 1)]

    def states(self, platoon: Platoon) -> Messages:
        t = platoon.t_s
        x, v, a, gaps, modes = platoon.x, platoon.v, platoon.a, platoon.gaps, platoon.modes
        return [(t, topic, {"t_s": t, "vehicle": i + 1, "position_m": x[i],
                            "speed_mps": v[i], "accel_mps2": a[i],
                            "gap_m": None if i == 0 else gaps[i - 1],
                            "mode": Mode(modes[i]).name if i else "CACC"})
                for i, topic in enumerate(self.state_topics)]

    def log_step(self, sink: Any, platoon: Platoon, air: Air, fates: list[Fate]) -> None:
        """The step's world topics to ``sink``: every vehicle's state, the scene (every
        SCENE_EVERY steps) and the channel's fates (``fates`` emptied)."""
        t, k = platoon.t_s, platoon.k
        sink.log_all(self.states(platoon))
        if k % SCENE_EVERY == 0:
            sink.log_scene(t, SCENE_TOPIC, self.scene(platoon))
        sink.log_all(channel_messages(air, fates, t, k))

    def scene(self, platoon: Platoon) -> Any:
        """The platoon on its lane, seen from the leader (frame ``platoon``: x forward from
        the leader's front bumper), each vehicle coloured by the mode it drives; lane
        dashes pass by at the leader's speed."""
        from foxglove.messages import (
            Color,
            CubePrimitive,
            Pose,
            Quaternion,
            SceneEntity,
            SceneUpdate,
            TextPrimitive,
            Timestamp,
            Vector3,
        )

        t = platoon.t_s
        stamp = Timestamp(sec=int(t), nsec=round((t - int(t)) * 1e9) % 1_000_000_000)
        upright = Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)
        lead_x = platoon.x[0]
        entities = []
        for i in range(self.n):
            length = platoon.lengths[i]
            width = TRUCK_WIDTH_M if length > 8.0 else VEHICLE_WIDTH_M
            centre = platoon.x[i] - lead_x - length / 2
            mode = Mode.CACC if i == 0 else Mode(platoon.modes[i])
            r, g, b = COLOURS[mode]
            label = f"{i + 1} {mode.name} {platoon.v[i]:.1f} m/s"
            if i:
                label += f" gap {platoon.gaps[i - 1]:.2f} m"
            entities.append(SceneEntity(
                timestamp=stamp, frame_id="platoon", id=f"vehicle-{i + 1}",
                cubes=[CubePrimitive(pose=Pose(position=Vector3(x=centre, y=0.0, z=0.8),
                                               orientation=upright),
                                     size=Vector3(x=length, y=width, z=1.6),
                                     color=Color(r=r, g=g, b=b, a=1.0))],
                texts=[TextPrimitive(pose=Pose(position=Vector3(x=centre, y=0.0, z=2.4),
                                               orientation=upright),
                                     billboard=True, font_size=14.0, scale_invariant=True,
                                     color=Color(r=1.0, g=1.0, b=1.0, a=1.0), text=label)]))
        first = -(lead_x % DASH_EVERY_M)
        rear = platoon.x[-1] - lead_x - platoon.lengths[-1] - 20.0
        dashes = []
        x = first + 40.0
        while x > rear:
            for side in (-LANE_WIDTH_M / 2, LANE_WIDTH_M / 2):
                dashes.append(CubePrimitive(
                    pose=Pose(position=Vector3(x=x - DASH_M / 2, y=side, z=0.0),
                              orientation=upright),
                    size=Vector3(x=DASH_M, y=0.15, z=0.02),
                    color=Color(r=0.9, g=0.9, b=0.9, a=1.0)))
            x -= DASH_EVERY_M
        entities.append(SceneEntity(timestamp=stamp, frame_id="platoon", id="lane",
                                    cubes=dashes))
        return SceneUpdate(entities=entities)


def channel_messages(air: Air, fates: list[Fate], t_s: float, k: int) -> Messages:
    """This step's fates, ``fates`` emptied: the channel model's, or on the ideal radio
    (which draws none: every beacon reaches every receiver at once) one a link."""
    if air.every_step:
        return [(t_s, FATES_TOPIC, {"t_s": t_s, "sender": sender, "receiver": receiver,
                                    "number": k, "sent_s": t_s, "delivered": True,
                                    "arrive_s": t_s, "cause": "ok"})
                for sender, receivers in air.links.items() for receiver in receivers]
    out = [fate_message(fate) for fate in fates]
    fates.clear()
    return out


def fate_message(fate: Fate) -> tuple[float, str, dict[str, Any]]:
    return (fate.sent_s, FATES_TOPIC, {
        "t_s": fate.sent_s, "sender": fate.sender, "receiver": fate.receiver,
        "number": fate.number, "sent_s": fate.sent_s, "delivered": fate.delivered,
        "arrive_s": fate.arrive_s if fate.delivered else None, "cause": fate.cause})


def attacker_event(t_s: float, event: str, sender: int, receiver: int | None = None,
                   seq: int | None = None, p_attack: float | None = None,
                   fields: dict[str, list[float | None]] | None = None
                   ) -> tuple[float, str, dict[str, Any]]:
    return (t_s, ATTACKER_TOPIC, {"t_s": t_s, "event": event, "sender": sender,
                                  "receiver": receiver, "seq": seq, "p_attack": num(p_attack),
                                  "fields": fields or {}})


def falsified_fields(genuine: Beacon | None, sent: Beacon) -> dict[str, list[float | None]]:
    """Field -> [genuine, sent] where the attacker's beacon differs from the sender's (every
    field where the genuine one is not known)."""
    out: dict[str, list[float | None]] = {}
    for name in BEACON_FIELDS:
        theirs = float(getattr(sent, name))
        if genuine is None:
            out[name] = [None, num(theirs)]
            continue
        ours = float(getattr(genuine, name))
        if ours != theirs:
            out[name] = [num(ours), num(theirs)]
    return out

