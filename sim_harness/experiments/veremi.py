"""Datasets in the field's format: VeReMi-style logs of what every follower received, with a
ground-truth file, from runs of the virtual world; and their import for evaluation.

The layout follows VeReMi (and its extension): per receiver one file
``traceJSON-<vehicle>-<vehicle>-A<attacker type>-0-<run>.json`` of one JSON object a line,
``type`` 2 for the receiver's own state each beacon interval and ``type`` 3 for each beacon
received (``rcvTime``, ``sendTime``, ``sender``, ``senderPseudo``, ``messageID``, ``pos``,
``pos_noise``, ``spd``, ``spd_noise``, ``acl``, ``acl_noise``, ``hed``, ``hed_noise``), and
``traceGroundTruthJSON-<run>.json`` with the genuine beacon (what its sender measured,
before any attack: under sensor errors that is not the physical truth) and ``attackType``
of every message sent (type 4). Vectors are ``[x, y, z]`` on the platoon's straight route
(x along it, heading ``[1, 0, 0]``); each ``*_noise`` is the sender's confidence as its
beacon carries it (``sim_harness.model.sensors``; 95 %, on both horizontal axes as F2MD
writes ``Coord(conf, conf, 0)``; zeros where no error is modelled, as the paper's
beacons). The
attacker-type codes are F2MD's (1 ConstPos ... 19 DoSDisruptiveSybil); the platoon's own
attacks, which F2MD has not, take 21-24. ``manifest.json`` names the runs, their seeds and
parameters and the code version, and every file is written in a fixed order with fixed
formatting: the same command writes the same bytes.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from onboard.core.checks import EMPTY_CHECKS, CheckConfig, check_beacon_track
from onboard.core.config import CycleConfig
from onboard.core.features import FEATURE_NAMES, Features, claimed_gap_m
from onboard.core.messages import Beacon, EgoSample
from sim_harness.attack.catalog import ATTACK_CODES

CODE_NAMES = {code: name for name, code in ATTACK_CODES.items()}

HEADING = [1.0, 0.0, 0.0]


class VeremiError(ValueError):
    """A log or ground-truth file that is not what the format says."""


class BeaconLog:
    """What the in-process link saw: every message sent (its true sender, the truth of its
    sender at sending, whether the attacker made it) and every reception."""

    def __init__(self) -> None:
        self.ids: dict[tuple[int, int, int, float], int] = {}
        self.truth: list[dict[str, Any]] = []
        self.received: list[tuple[float, int, int]] = []  # (rcvTime, receiver, messageID)
        self.own: list[tuple[float, Beacon]] = []  # each vehicle's state, each step

    def sent(self, sender: int, beacon: Beacon, genuine: Beacon, attack_code: int) -> int:
        key = (sender, beacon.sender_id, beacon.seq, beacon.sent_s)
        mid = self.ids.get(key)
        if mid is None:
            mid = self.ids[key] = len(self.truth)
            self.truth.append({"sender": sender, "beacon": beacon, "genuine": genuine,
                               "attackType": attack_code})
        return mid

    def receive(self, t_s: float, receiver: int, mid: int) -> None:
        self.received.append((t_s, receiver, mid))


def _vec(x: float) -> list[float]:
    return [round(x, 6) + 0.0, 0.0, 0.0]  # (+ 0.0: no "-0.0")


def _noise(c: float) -> list[float]:
    """A confidence as VeReMi's ``*_noise`` vector."""
    c = round(c, 6) + 0.0
    return [c, c, 0.0]


def _fields(b: Beacon) -> dict[str, Any]:
    """A beacon's values and confidences in VeReMi's fields."""
    return {"pos": _vec(b.position_m), "pos_noise": _noise(b.position_conf_m),
            "spd": _vec(b.speed_mps), "spd_noise": _noise(b.speed_conf_mps),
            "acl": _vec(b.accel_mps2), "acl_noise": _noise(b.accel_conf_mps2),
            "hed": HEADING, "hed_noise": _noise(b.heading_conf_deg)}


def _line(obj: dict[str, Any]) -> str:
    return json.dumps(obj, separators=(",", ":"))


def write_run(log: BeaconLog, out: Path, run: int, attacker: int, code: int,
              receivers: Iterable[int]) -> list[str]:
    """The run's receiver logs and ground truth under ``out``; the file names written."""
    out.mkdir(parents=True, exist_ok=True)
    names = []
    by_receiver: dict[int, list[str]] = {r: [] for r in receivers}
    own = iter(log.own)
    pending = next(own, None)
    for t, receiver, mid in log.received:
        while pending is not None and pending[0] <= t:  # own states up to this reception
            tb, b = pending
            if b.sender_id in by_receiver:
                by_receiver[b.sender_id].append(_line({
                    "type": 2, "rcvTime": round(tb, 6), **_fields(b)}))
            pending = next(own, None)
        m = log.truth[mid]
        b = m["beacon"]
        by_receiver[receiver].append(_line({
            "type": 3, "rcvTime": round(t, 6), "sendTime": round(b.sent_s, 6),
            "sender": m["sender"], "senderPseudo": b.sender_id, "messageID": mid,
            **_fields(b)}))
    for receiver, lines in by_receiver.items():
        a = code if receiver == attacker else 0
        name = f"traceJSON-{receiver}-{receiver}-A{a}-0-{run}.json"
        (out / name).write_text("\n".join(lines) + "\n")
        names.append(name)
    truth_lines = []
    for mid, m in enumerate(log.truth):
        g, b = m["genuine"], m["beacon"]
        truth_lines.append(_line({
            "type": 4, "sendTime": round(b.sent_s, 6), "sender": m["sender"],
            "senderPseudo": b.sender_id, "messageID": mid, **_fields(g),
            "attackType": m["attackType"]}))
    name = f"traceGroundTruthJSON-{run}.json"
    (out / name).write_text("\n".join(truth_lines) + "\n")
    names.append(name)
    return names


@dataclass(frozen=True, slots=True)
class ExportSpec:
    scenario: str  # a scenario's name, its world as ``overrides`` make it
    attacks: tuple[str, ...]
    runs: int = 1
    seed: int = 0
    defender: str = "none"  # who drives the target: the attacked world as it unfolds
    overrides: Mapping[str, Any] = field(default_factory=dict)  # the plan's dotted names


def export(spec: ExportSpec, out: Path, progress: Callable[[str], None] | None = None
           ) -> dict[str, Any]:
    """Every (attack, run) of ``spec`` as VeReMi logs under ``out/<attack>/``; the
    manifest (also written as ``out/manifest.json``)."""
    from sim_harness.experiments.matrix import attack_overrides
    from sim_harness.experiments.pool import job
    from sim_harness.study.version import code_version
    from sim_harness.virtual.world import run as run_world

    entries = []
    # the world the logs are of, as the plan makes it (the manifest's scenario and radio)
    sc = job(spec.scenario, spec.defender, spec.seed,
             {**spec.overrides, **attack_overrides("none")}).plan.scenario
    for name in spec.attacks:
        for i in range(spec.runs):
            seed = spec.seed + i
            log = BeaconLog()
            planned = job(spec.scenario, spec.defender, seed,
                          {**spec.overrides, **attack_overrides(name)}).plan
            attack = planned.scenario.attack
            result = run_world(planned.scenario.world, attack, planned.defence, seed,
                               record=False, log=log)
            files = write_run(log, out / name, i, attack.sender_id, ATTACK_CODES[name],
                              range(2, sc.world.n_vehicles + 1))
            entries.append({"attack": name, "attackType": ATTACK_CODES[name], "run": i,
                            "seed": seed, "params": attack.resolved(),
                            "link": f"{attack.sender_id}->{attack.receiver_id}",
                            "all_links": attack.all_links, "onset_m": attack.onset_m,
                            "onset_s": attack.onset_s, "strategy": attack.kind.value,
                            "collided": result.collided,
                            "files": [f"{name}/{f}" for f in files]})
            if progress is not None:
                progress(f"{name} run {i}: {len(log.received)} receptions")
    manifest = {"format": "veremi", "scenario": sc.name, "defender": spec.defender,
                "channel": asdict(sc.world.channel), "code_version": code_version(),
                "attack_codes": ATTACK_CODES, "runs": entries}
    (out / "manifest.json").write_text(json.dumps(manifest, indent=1, sort_keys=True,
                                                       default=str) + "\n")
    return manifest


def manifest_digest(out: Path) -> str:
    """SHA-256 over every file the manifest names, in its order (reproducibility)."""
    manifest = json.loads((out / "manifest.json").read_text())
    digest = hashlib.sha256()
    for entry in manifest["runs"]:
        for name in entry["files"]:
            digest.update(name.encode())
            digest.update((out / name).read_bytes())
    return digest.hexdigest()


# ------------------------------------------------------------------------------- import


@dataclass(frozen=True, slots=True)
class Reception:
    receiver: int
    rcv_s: float
    beacon: Beacon  # as received (sender id: the pseudonym it claimed)
    sender: int  # the true sender
    attack_type: int  # of the message, from the ground truth (0: genuine)
    stream: str = ""  # the log it came from (one receiver's run)
    own: EgoSample | None = None  # the receiver's newest own state (type 2) before it


def _read_lines(path: Path) -> Iterator[dict[str, Any]]:
    for n, text in enumerate(path.read_text().splitlines(), 1):
        if not text.strip():
            continue
        try:
            obj = json.loads(text)
        except json.JSONDecodeError as err:
            raise VeremiError(f"{path}:{n}: not JSON: {err.msg}") from None
        if not isinstance(obj, dict) or "type" not in obj:
            raise VeremiError(f"{path}:{n}: not a VeReMi record (no 'type')")
        yield obj


def _x(obj: dict[str, Any], key: str, where: str) -> float:
    try:
        return float(obj[key][0])
    except (KeyError, TypeError, IndexError, ValueError):
        raise VeremiError(f"{where}: no {key} vector") from None


def _conf(obj: dict[str, Any], key: str, where: str) -> float:
    """A ``*_noise`` field's confidence (0 where a log has none); never negative."""
    if key not in obj:
        return 0.0
    c = _x(obj, key, where)
    if not c >= 0.0:
        raise VeremiError(f"{where}: {key} {c!r}: a confidence is >= 0")
    return c


def _time(obj: dict[str, Any], where: str) -> float:
    try:
        return float(obj["rcvTime"])
    except (KeyError, TypeError, ValueError):
        raise VeremiError(f"{where}: no rcvTime") from None


def read_receptions(directory: Path) -> list[Reception]:
    """Every type-3 record of the logs in ``directory`` (and its subdirectories), labelled
    from the ground-truth file of its run."""
    out: list[Reception] = []
    folders = sorted({p.parent for p in directory.rglob("traceJSON-*.json")})
    if not folders:
        raise VeremiError(f"{directory}: no traceJSON-*.json logs")
    for folder in folders:
        for log_path in sorted(folder.glob("traceJSON-*.json")):
            parts = log_path.stem.split("-")
            if len(parts) != 6:
                raise VeremiError(f"{log_path.name}: not traceJSON-<id>-<id>-A<n>-<t>-<run>")
            receiver, run = int(parts[1]), parts[5]
            truth_path = folder / f"traceGroundTruthJSON-{run}.json"
            if not truth_path.exists():
                raise VeremiError(f"{log_path}: no ground truth {truth_path.name} beside it")
            truth = {int(t["messageID"]): int(t.get("attackType", 0))
                     for t in _read_lines(truth_path) if t["type"] == 4}
            own: EgoSample | None = None
            for n, rec in enumerate(_read_lines(log_path), 1):
                where = f"{log_path}:{n}"
                if rec["type"] == 2:
                    own = EgoSample(_x(rec, "spd", where), _x(rec, "acl", where),
                                    _time(rec, where), _x(rec, "pos", where))
                if rec["type"] != 3:
                    continue
                try:
                    mid = int(rec["messageID"])
                    beacon = Beacon(int(rec["senderPseudo"]), mid, float(rec["sendTime"]),
                                    _x(rec, "pos", where), _x(rec, "spd", where),
                                    _x(rec, "acl", where), _conf(rec, "pos_noise", where),
                                    _conf(rec, "spd_noise", where),
                                    _conf(rec, "acl_noise", where),
                                    _conf(rec, "hed_noise", where))
                    sender, rcv = int(rec["sender"]), float(rec["rcvTime"])
                except VeremiError:
                    raise
                except (KeyError, TypeError, ValueError):
                    raise VeremiError(f"{where}: a type-3 record lacks a field of the "
                                      "format") from None
                if mid not in truth:
                    raise VeremiError(f"{where}: message {mid} is not in {truth_path.name}")
                out.append(Reception(receiver, rcv, beacon, sender, truth[mid],
                                     str(log_path), own))
    return out


def features_of(receptions: list[Reception], interval_s: float,
                cfg: CheckConfig | None = None, desired_gap_m: float | None = None
                ) -> tuple[list[Features], list[int]]:
    """Per reception of a follower's predecessor (by claimed id, receiver - 1, in arrival
    order): the paper's features, the CACC law's terms against the receiver's own state
    (its type-2 records), the track checks, and the attack type of the message. The logs
    carry no radar, so the radar features are 0 (and a model that needs them is refused by
    the caller)."""
    cfg = cfg or CheckConfig()
    if desired_gap_m is None:
        desired_gap_m = CycleConfig().spacing.desired_gap_m
    rows: list[Features] = []
    labels: list[int] = []
    by_receiver: dict[tuple[int, str], list[Reception]] = {}
    for r in receptions:
        by_receiver.setdefault((r.receiver, r.stream), []).append(r)
    for (receiver, _), recs in sorted(by_receiver.items()):
        state, leader = EMPTY_CHECKS, None
        last_seq = None
        for r in sorted(recs, key=lambda r: (r.rcv_s, r.beacon.seq)):
            b = r.beacon
            if b.sender_id == 1:
                leader = b
            if b.sender_id != receiver - 1 or leader is None:
                continue
            # the receiver's order: the claimed send time decides which is newer
            seq = round(b.sent_s * 1e6)
            if last_seq is not None and seq <= last_seq:
                continue
            last_seq = seq
            state = check_beacon_track(state, b._replace(seq=seq), interval_s, cfg)
            z = state.z
            speed_errors, gap_error = (0.0, 0.0), 0.0
            if r.own is not None:  # the receiver's own state: the CACC law's terms
                v = r.own.speed_mps
                gap = claimed_gap_m(b, r.own, cfg.vehicle_length_m, r.own.t_s - b.sent_s)
                assert gap is not None
                speed_errors = b.speed_mps - v, leader.speed_mps - v
                gap_error = gap - desired_gap_m
            rows.append(Features(  # what the logs lack (the radar) stays 0
                b.position_m, b.speed_mps, b.accel_mps2, leader.position_m, leader.speed_mps,
                leader.accel_mps2, 0.0, 0.0, 0.0, 0.0, *speed_errors, gap_error,
                check_position_z=z[0], check_speed_z=z[1], check_position_speed_z=z[2],
                check_accel_speed_z=z[3], check_frequency_z=z[4], check_kalman_z=state.kalman_z))
            labels.append(r.attack_type)
    assert all(len(f) == len(FEATURE_NAMES) for f in rows[:1])
    return rows, labels


# what a VeReMi log lets us compute: the paper's beacon features, the CACC law's terms
# (from the receiver's own state) and the track checks
AVAILABLE = frozenset(FEATURE_NAMES[:6]) | frozenset(
    ("check_position_z", "check_speed_z", "check_position_speed_z", "check_accel_speed_z",
     "check_frequency_z", "check_kalman_z", "pred_speed_error_mps", "leader_speed_error_mps",
     "gap_error_m"))


def _scores(model: str, rows: list[Features]) -> list[bool]:
    from onboard.core.checks import CHECK_DETECTORS, ChecksScorer

    if model in CHECK_DETECTORS:
        from onboard.runtime.scorers import check_gates

        scorer = ChecksScorer(model, gates=check_gates(model))
        return [scorer.score(f, i).report for i, f in enumerate(rows)]
    from onboard.runtime.model_card import checked_model
    from onboard.runtime.onnx_scorer import OnnxScorer

    path = checked_model(model)
    scorer_onnx = OnnxScorer(path)
    missing = [f for f in scorer_onnx.card.features if f not in AVAILABLE]
    if missing:
        raise VeremiError(f"{model}: needs {', '.join(missing)}, which VeReMi logs do not "
                          "carry (no radar); the checks (legacy, catch) and models on the "
                          "beacon fields can be evaluated")
    return [scorer_onnx.score(f, i).report for i, f in enumerate(rows)]


def confusion(pairs: Iterable[tuple[bool, bool]]) -> dict[str, Any]:
    from sim_harness.experiments.matrix import detection_metrics

    tp = fp = fn = tn = 0
    for report, attacked in pairs:
        if report and attacked:
            tp += 1
        elif report:
            fp += 1
        elif attacked:
            fn += 1
        else:
            tn += 1
    out: dict[str, Any] = {"messages": tp + fp + fn + tn, "attacked": tp + fn}
    out.update({k: v for k, v in detection_metrics([{"tp": tp, "fp": fp, "fn": fn,
                                                     "tn": tn}]).items()
                if k in ("precision", "recall", "f1", "mcc")})
    return out


def evaluate(directory: Path, model: str, interval_s: float = 0.01) -> dict[str, Any]:
    """A detector on the logs: per received predecessor beacon, F2MD's metrics overall
    and per attack type (that type's messages against every genuine one)."""
    receptions = read_receptions(directory)
    rows, labels = features_of(receptions, interval_s)
    if not rows:
        raise VeremiError(f"{directory}: no predecessor beacon with a leader's to score")
    reports = _scores(model, rows)
    members = {r.receiver for r in receptions} | {1}
    strangers = [r for r in receptions if r.beacon.sender_id not in members]
    overall = confusion((r, lab != 0) for r, lab in zip(reports, labels, strict=True))
    by_type: dict[str, Any] = {}
    for code in sorted(set(labels) - {0}):
        name = CODE_NAMES.get(code, str(code))
        by_type[name] = confusion((r, lab != 0) for r, lab in
                                  zip(reports, labels, strict=True) if lab in (0, code))
    # beacons under pseudonyms no platoon member has: the cycle core refuses them before any
    # detector (BEACON_UNKNOWN_SENDER), so they are counted, not scored
    refused = {"messages": len(strangers),
               "attacked": sum(1 for r in strangers if r.attack_type != 0)}
    return {"model": model, "directory": str(directory), **overall, "by_attack": by_type,
            "refused_unknown_sender": refused}
