"""Every topic a run is recorded or served on, with its JSON schema.

Messages are JSON (MCAP message encoding ``json``, schema encoding ``jsonschema``), which
Foxglove, Lichtblick and PlotJuggler (its MCAP loader's JSON parser) all read; the 3D view
is Foxglove's own ``foxglove.SceneUpdate`` (protobuf, as the SDK writes it). Log time is
the run's time: scenario time in both simulated worlds (so a virtual and a live run of a
seed line up), the daemon's cycle clock for ``onboard run`` and its recordings. Every
message carries that time as ``t_s`` too, for the tools that plot against a field.

A value that is not known, or not finite, is ``null``: JSON has no NaN.
"""

from __future__ import annotations

from typing import Any

from onboard.core.checks import CHECK_NAMES
from onboard.core.features import FEATURE_NAMES
from onboard.core.messages import Mode, Reason, Reject

PACKAGE = "platoon_guard"

NUMBER: dict[str, Any] = {"type": "number"}
NULLABLE_NUMBER: dict[str, Any] = {"type": ["number", "null"]}
INTEGER: dict[str, Any] = {"type": "integer"}
BOOLEAN: dict[str, Any] = {"type": "boolean"}
MODE_NAME: dict[str, Any] = {"type": "string", "enum": [m.name for m in Mode]}
REJECT_NAME: dict[str, Any] = {"type": "string", "enum": [r.name for r in Reject]}
REASON_NAMES: dict[str, Any] = {"type": "array", "items": {
    "type": "string", "enum": [r.name for r in Reason if r]}}


def _object(description: str, properties: dict[str, Any],
            optional: tuple[str, ...] = ()) -> dict[str, Any]:
    """A closed object: every property required (but ``optional``), no others."""
    return {"type": "object", "description": description, "properties": properties,
            "required": [name for name in properties if name not in optional],
            "additionalProperties": False}


def _nullable(schema: dict[str, Any]) -> dict[str, Any]:
    return {"oneOf": [schema, {"type": "null"}]}


VEHICLE_STATE = _object("A vehicle's true state (a simulated world's, not a measurement)", {
    "t_s": NUMBER, "vehicle": INTEGER, "position_m": NUMBER, "speed_mps": NUMBER,
    "accel_mps2": NUMBER,
    "gap_m": NULLABLE_NUMBER,  # to its predecessor's rear bumper; null for the leader
    "mode": MODE_NAME,  # what its controller drives
})

# an input as it came (null: not finite, which its guard refused)
RADAR = _object("The radar's newest track, as the guard took it in", {
    "gap_m": NULLABLE_NUMBER, "rel_speed_mps": NULLABLE_NUMBER, "sensor_ok": BOOLEAN,
    "t_s": NULLABLE_NUMBER})
EGO = _object("The vehicle's own speed, acceleration and position, as the guard took them in",
              {"speed_mps": NULLABLE_NUMBER, "accel_mps2": NULLABLE_NUMBER,
               "position_m": NULLABLE_NUMBER, "t_s": NULLABLE_NUMBER})
MEASURED = _object("What the vehicle's sensors gave its guard this cycle (null: no sample)", {
    "t_s": NUMBER, "vehicle": INTEGER, "radar": _nullable(RADAR), "ego": _nullable(EGO)})

BEACON = _object("One V2V beacon a vehicle received, and what its guard made of it", {
    "t_s": NUMBER, "receiver": INTEGER, "sender": INTEGER, "seq": INTEGER,
    # the fields as they came (null: not finite, which the guard refused)
    "sent_s": NULLABLE_NUMBER,
    "age_s": NULLABLE_NUMBER,  # the receiver's clock at the cycle minus the sender's stamp
    "position_m": NULLABLE_NUMBER, "speed_mps": NULLABLE_NUMBER,
    "accel_mps2": NULLABLE_NUMBER, "position_conf_m": NULLABLE_NUMBER,
    "speed_conf_mps": NULLABLE_NUMBER, "accel_conf_mps2": NULLABLE_NUMBER,
    "mode": MODE_NAME, "detached": BOOLEAN,
    "verdict": {"type": "string", "enum": ["ACCEPTED", *(r.name for r in Reject)]},
    # a simulated world's truth: whether the attacker made or changed it (null: unknown, as
    # on a vehicle)
    "falsified": {"type": ["boolean", "null"]},
})

CHECK = _object("One plausibility check: its statistic and whether it failed (z > 1)", {
    "name": {"type": "string", "enum": list(CHECK_NAMES)}, "z": NULLABLE_NUMBER,
    "failed": BOOLEAN})
GUARD = _object("The guard's cycle: the mode it commands and everything it came from", {
    "t_s": NUMBER, "vehicle": INTEGER, "cycle": INTEGER, "mode": MODE_NAME,
    "reason": INTEGER, "reasons": REASON_NAMES,
    "p_acc": NULLABLE_NUMBER,  # the probability of ACC the decision came from (null: not
    # finite, which the output guard replaced on the bus)
    # the game's equilibrium (null where no game was solved)
    "p_acc_given_r": NULLABLE_NUMBER, "p_acc_given_nr": NULLABLE_NUMBER,
    "p_attack": NULLABLE_NUMBER,
    "beta_s": NULLABLE_NUMBER, "spacing_error_m": NULLABLE_NUMBER,
    "score": NULLABLE_NUMBER, "report": BOOLEAN,
    "checks": {"type": "array", "items": CHECK},  # empty where nothing was scored
    "failed_checks": {"type": "array", "items": {"type": "string",
                                                  "enum": list(CHECK_NAMES)}},
    "chance_tpr": NUMBER, "chance_fpr": NUMBER,  # the rates the game's chance node takes
    "features": _nullable(_object("What the detector scored", {
        name: NULLABLE_NUMBER for name in FEATURE_NAMES})),
    "rejected": {"type": "array", "items": REJECT_NAME},  # what this cycle refused
})

MODE_FRAME = _object("The guard's GUARD_MODE frame on the vehicle's CAN bus, decoded "
                     "through the DBC", {
                         "t_s": NUMBER, "vehicle": INTEGER, "frame_id": INTEGER,
                         "data": {"type": "string", "pattern": "^[0-9a-f]{16}$"},
                         "mode": MODE_NAME,
                         "signals": {"type": "object",
                                     "additionalProperties": NUMBER}})

ATTACKER = _object("What the attacker did: attach (its onset), detach, a beacon it "
                   "falsified, or one it suppressed (delivered nothing for)", {
    "t_s": NUMBER, "event": {"type": "string",
                             "enum": ["attach", "detach", "falsify", "suppress"]},
    "sender": INTEGER,  # whose beacons
    "receiver": {"type": ["integer", "null"]},  # who got the falsified one
    "seq": {"type": ["integer", "null"]},
    "p_attack": NULLABLE_NUMBER,  # the attacker's P(a) this step, where known
    # field -> [genuine, sent] of a falsified beacon (empty for the other events; a ghost
    # of another sender shows in sender_id)
    "fields": {"type": "object", "additionalProperties": {
        "type": "array", "items": NULLABLE_NUMBER, "minItems": 2, "maxItems": 2}},
})

FATE = _object("One beacon on one link: delivered, or lost and why", {
    "t_s": NUMBER, "sender": INTEGER, "receiver": INTEGER,
    "number": INTEGER,  # the sender's beacon count, from 0
    "sent_s": NUMBER, "delivered": BOOLEAN,
    "arrive_s": NULLABLE_NUMBER,  # null where lost
    "cause": {"type": "string"},  # "ok", or why it was lost (the channel model's name)
})

SCENE = "foxglove.SceneUpdate"  # protobuf, Foxglove's schema (sim_harness.viz.scene)


def vehicle_topic(vehicle: int, leaf: str) -> str:
    return f"/vehicle/{vehicle}/{leaf}"


ATTACKER_TOPIC = "/attacker"
FATES_TOPIC = "/channel/fates"
SCENE_TOPIC = "/platoon/scene"

# the leaf of a vehicle topic, or the whole topic -> (schema name, JSON schema)
SCHEMAS: dict[str, tuple[str, dict[str, Any]]] = {
    "state": (f"{PACKAGE}.VehicleState", VEHICLE_STATE),
    "measured": (f"{PACKAGE}.Measured", MEASURED),
    "beacons": (f"{PACKAGE}.BeaconReceived", BEACON),
    "guard": (f"{PACKAGE}.Guard", GUARD),
    "can/GUARD_MODE": (f"{PACKAGE}.GuardModeFrame", MODE_FRAME),
    ATTACKER_TOPIC: (f"{PACKAGE}.AttackerEvent", ATTACKER),
    FATES_TOPIC: (f"{PACKAGE}.BeaconFate", FATE),
}


def schema_of(topic: str) -> tuple[str, dict[str, Any]]:
    """The schema name and JSON schema of a JSON topic; KeyError for any other."""
    if topic in SCHEMAS:
        return SCHEMAS[topic]
    parts = topic.split("/", 3)  # "", "vehicle", N, leaf
    if len(parts) == 4 and parts[1] == "vehicle" and parts[2].isdigit():
        return SCHEMAS[parts[3]]
    raise KeyError(f"no JSON schema for topic {topic!r}")
