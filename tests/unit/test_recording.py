"""Recordings and replay that trust nothing they cannot check: a cut, a gap, a torn tail,
a bad line each get a message naming it; only a complete recording, or one whose tail a
killed daemon tore, replays with exit status 0 (and says which)."""

from __future__ import annotations

import hashlib
import json
import logging
from pathlib import Path

import pytest

from onboard.core.messages import Beacon, CycleInputs, EgoSample, RadarSample
from onboard.core.schema import ConfigError, to_toml
from onboard.runtime.cli import main
from onboard.runtime.daemon_config import DaemonConfig, parse
from onboard.runtime.onnx_scorer import OnnxScorer
from onboard.runtime.recorder import Recorder
from onboard.runtime.resources import model_path
from onboard.runtime.tick import Cycle, RecordedEdges

DT = 0.01


def _inputs(k: int) -> CycleInputs:
    t = 1000.0 + k * DT
    return CycleInputs(t, (Beacon(2, k + 1, t, 100.0, 25.0, 0.0),
                           Beacon(1, k + 1, t, 200.0, 25.0, 0.0)),
                       RadarSample(2.0, 0.0, True, t), EgoSample(25.0, 0.0, t))


def record(path: Path, cycles: int, max_cycles: int | None = None) -> Recorder:
    """A recording as the daemon makes it: its config, model, and each tick's row."""
    cfg = parse(to_toml(DaemonConfig()))
    model = model_path()
    scorer = OnnxScorer(model, cfg.cycle.window)
    header = {"config": to_toml(DaemonConfig()), "model_path": str(model),
              "model_sha256": hashlib.sha256(model.read_bytes()).hexdigest(), "t0": 1000.0}
    recorder = Recorder(path, header, max_cycles or cycles)
    from dataclasses import replace

    from onboard.core.config import DetectorRates

    cycle_cfg = replace(cfg.cycle, rates=DetectorRates(scorer.card.tpr, scorer.card.fpr))
    edges = RecordedEdges([_inputs(k) for k in range(cycles)])
    cycle = Cycle(cycle_cfg, scorer, edges, 1000.0, recorder=recorder)
    for _ in range(cycles):
        cycle.tick(edges.now_s())
    return recorder


@pytest.fixture(scope="module")
def full(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("rec") / "full.jsonl"
    record(path, 990).flush()
    return path


def _replay(path: Path, capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    rc = main(["replay", str(path)])
    out = capsys.readouterr()
    return rc, out.out, out.err


def _lines(path: Path) -> list[bytes]:
    return path.read_bytes().splitlines(keepends=True)


def test_a_complete_recording_replays(full: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rc, out, _ = _replay(full, capsys)
    assert rc == 0 and "990 cycles reproduced bit for bit" in out and "trailer" not in out


def test_a_cut_recording_with_its_trailer_is_refused(full: Path, tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    lines = _lines(full)
    cut = tmp_path / "cut.jsonl"
    cut.write_bytes(b"".join(lines[:600] + lines[-1:]))  # header + 599 rows + the trailer
    rc, _, err = _replay(cut, capsys)
    assert rc == 2 and "the trailer says 990 cycles were recorded, the file holds 599" in err


def test_a_missing_row_is_named(full: Path, tmp_path: Path,
                                capsys: pytest.CaptureFixture[str]) -> None:
    lines = _lines(full)
    gap = tmp_path / "gap.jsonl"
    gap.write_bytes(b"".join(lines[:401] + lines[402:-1]))  # row k=400 gone, no trailer
    rc, _, err = _replay(gap, capsys)
    assert rc == 2 and "cycles 400 are missing" in err


def test_a_torn_tail_replays_what_is_whole_and_says_so(
        full: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    lines = _lines(full)
    torn = tmp_path / "torn.jsonl"
    torn.write_bytes(b"".join(lines[:501]) + lines[501][:40])  # killed mid-write
    rc, out, _ = _replay(torn, capsys)
    assert rc == 0 and "500 cycles reproduced bit for bit" in out
    assert "last line was cut in the middle" in out
    killed = tmp_path / "killed.jsonl"
    killed.write_bytes(b"".join(lines[:501]))  # killed between two lines
    rc, out, _ = _replay(killed, capsys)
    assert rc == 0 and "500 cycles" in out and "no trailer" in out


@pytest.mark.parametrize(("bad", "message"), [
    (b"\xff\xfe not text\n", "not UTF-8 text"),
    (b"{}\n", "not a cycle row"),
    (b"[1, 2]\n", "not a cycle row"),
    (b'{"k": 1, "in": [0.0, [], null], "out": []}\n', "the cycle's inputs do not decode"),
    (b"{not json\n", "not JSON"),
])
def test_a_bad_line_is_named(full: Path, tmp_path: Path, bad: bytes, message: str,
                             capsys: pytest.CaptureFixture[str]) -> None:
    lines = _lines(full)
    path = tmp_path / "bad.jsonl"
    path.write_bytes(b"".join([*lines[:2], bad, *lines[3:]]))  # line 3 replaced
    rc, _, err = _replay(path, capsys)
    assert rc == 2 and f"{path}:3" in err and message in err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_a_full_recorder_says_so_once_and_counts_what_it_dropped(
        tmp_path: Path, caplog: pytest.LogCaptureFixture,
        capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "capped.jsonl"
    with caplog.at_level(logging.WARNING):
        recorder = record(path, 150, max_cycles=100)
    recorder.flush()
    assert recorder.written == 100 and recorder.dropped == 50
    assert sum("not recorded" in r.message for r in caplog.records) == 1
    rc, out, _ = _replay(path, capsys)
    assert rc == 0 and "100 cycles reproduced" in out and "50 later cycles" in out
    trailer = json.loads(_lines(path)[-1])
    assert trailer == {"end": True, "cycles": 100, "dropped": 50}


def test_a_recorder_that_records_nothing_cannot_be_configured() -> None:
    with pytest.raises(ConfigError, match=r"\[recorder\] max_cycles must be an integer >= 1"):
        parse("[recorder]\nmax_cycles = -5\n")
