"""A study run's code version is the code the run executes: found through its imports, so a
CLI, report or plot edit keeps every finished run and a model or core edit does not."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from sim_harness.study.version import package_roots, run_sources, source_digest


@pytest.fixture(scope="module")
def tree(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A copy of both packages' sources, to edit."""
    root = tmp_path_factory.mktemp("src")
    out = {}
    for name, path in package_roots().items():
        shutil.copytree(path, root / name, ignore=shutil.ignore_patterns("__pycache__"))
        out[name] = root / name
    return out


def _edited(tree: dict[str, Path], relative: str) -> str:
    """The digest with one line appended to ``relative``, the file put back after."""
    top, _, rest = relative.partition("/")
    path = tree[top] / rest
    assert path.exists(), relative
    before = path.read_bytes()
    try:
        path.write_bytes(before + b"\n# an edit\n")
        return source_digest(tree)
    finally:
        path.write_bytes(before)


def test_the_sources_are_those_a_run_imports() -> None:
    names = {name for name, _ in run_sources()}
    for needed in ("onboard.core.cycle", "onboard.core.game", "onboard.runtime.scorers",
                   "sim_harness.model.platoon", "sim_harness.attack.catalog",
                   "sim_harness.attack.strategy", "sim_harness.virtual.world",
                   "sim_harness.plan.scenarios", "sim_harness.plan.params",
                   "sim_harness.study.run"):
        assert needed in names, needed
    for not_run in ("sim_harness.cli.main", "sim_harness.reporting.plots",
                    "sim_harness.study.engine", "sim_harness.study.report",
                    "sim_harness.live.harness", "sim_harness.study.version",
                    "onboard.runtime.daemon"):
        assert not_run not in names, not_run


@pytest.mark.parametrize("relative", [
    "sim_harness/cli/scenario_cmd.py", "sim_harness/cli/args.py",
    "sim_harness/study/report.py", "sim_harness/study/engine.py",
    "sim_harness/reporting/plots.py", "sim_harness/experiments/matrix.py",
    "sim_harness/experiments/veremi.py", "sim_harness/detectors/characterise.py",
    "sim_harness/live/injector.py", "onboard/runtime/daemon.py"])
def test_editing_what_no_run_executes_keeps_the_version(tree: dict[str, Path],
                                                        relative: str) -> None:
    assert _edited(tree, relative) == source_digest(tree)


@pytest.mark.parametrize("relative", [
    "sim_harness/model/platoon.py", "sim_harness/model/channel.py",
    "sim_harness/attack/catalog.py", "sim_harness/virtual/world.py",
    "sim_harness/plan/scenarios.py", "onboard/core/game.py", "onboard/runtime/scorers.py"])
def test_editing_what_a_run_executes_changes_it(tree: dict[str, Path], relative: str) -> None:
    assert _edited(tree, relative) != source_digest(tree)
