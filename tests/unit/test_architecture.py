"""The layout's rules, checked on the source: the pure core imports nothing of the runtime
or of the I/O libraries, nothing of the daemon's package imports the simulator, the
simulator's model and attacker import nothing of what drives them, and no import circle
runs through the simulator's modules."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
IO_LIBRARIES = ("can", "cantools", "zenoh", "onnxruntime")


def _imports(path: Path) -> set[str]:
    """Every module a file imports, at any depth (lazy imports inside functions too)."""
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            names.add(node.module)
    return names


def _sources(package: str) -> list[Path]:
    return sorted((ROOT / package.replace(".", "/")).rglob("*.py"))


def _top(name: str) -> str:
    return name.split(".")[0]


@pytest.mark.parametrize("path", _sources("onboard.core"), ids=lambda p: p.name)
def test_the_core_imports_only_itself_and_the_standard_library(path: Path) -> None:
    bad = {name for name in _imports(path)
           if not (name == "onboard.core" or name.startswith("onboard.core.")
                   or _top(name) in sys.stdlib_module_names)}
    assert not bad, f"{path.relative_to(ROOT)} imports {sorted(bad)}"


@pytest.mark.parametrize("path", _sources("onboard"), ids=lambda p: str(p.relative_to(ROOT)))
def test_nothing_of_the_daemon_imports_the_simulator(path: Path) -> None:
    bad = {name for name in _imports(path) if _top(name) == "sim_harness"}
    assert not bad, f"{path.relative_to(ROOT)} imports {sorted(bad)}"


def test_importing_the_cycle_loads_no_io_library() -> None:
    """In a fresh interpreter: the modules the core's import leaves behind."""
    code = ("import sys, onboard.core.cycle; "
            f"print(sorted(m for m in {IO_LIBRARIES!r} if m in sys.modules))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          check=True)
    assert done.stdout.strip() == "[]", done.stdout


def test_every_package_is_in_the_build() -> None:
    """pyproject lists the packages by hand (dbc/, models/ and configs/ are mapped into
    onboard): a new folder of code must be added there, or the wheel would lack it."""
    import tomllib

    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text())
                 ["tool"]["setuptools"]["packages"])
    found = {str(p.parent.relative_to(ROOT)).replace("/", ".")
             for top in ("onboard", "sim_harness") for p in (ROOT / top).rglob("__init__.py")}
    mapped = {"onboard.dbc", "onboard.models", "onboard.configs"}
    assert listed == found | mapped


# the simulator's rooms (docs/architecture.md): the model and the attacker are what both
# worlds drive, so they know nothing of the worlds, the experiments, the reports or the CLI
SIM_ROOMS = ("model", "attack", "plan", "virtual", "live", "study", "experiments",
             "detectors", "game", "reporting", "viz", "cli")
DRIVEN_ROOMS = ("model", "attack")


def _sim_graph() -> dict[str, set[str]]:
    """Each simulator module and the simulator modules it imports, at any depth (the same
    reading of the source as a study's code version)."""
    from sim_harness.study.version import imports_of, modules_of

    modules = modules_of({"sim_harness": ROOT / "sim_harness"})
    return {name: imports_of(name, path, modules) for name, path in modules.items()}


def _room(name: str) -> str:
    """``model`` of sim_harness.model.platoon; the top package is in every room."""
    parts = name.split(".")
    return parts[1] if len(parts) > 1 else "*"


def test_the_simulator_is_rooms_only() -> None:
    """Every module of the simulator lives in a room; the top level holds none."""
    flat = [p.name for p in (ROOT / "sim_harness").glob("*.py") if p.name != "__init__.py"]
    assert not flat, f"modules outside the rooms: {flat}"
    rooms = {p.parent.name for p in (ROOT / "sim_harness").glob("*/__init__.py")}
    assert rooms == set(SIM_ROOMS), rooms ^ set(SIM_ROOMS)


@pytest.mark.parametrize("room", DRIVEN_ROOMS)
def test_the_model_and_the_attacker_import_nothing_that_drives_them(room: str) -> None:
    allowed = {"model", room, "*"}
    bad = {f"{name} -> {dep}" for name, deps in _sim_graph().items() if _room(name) == room
           for dep in deps if _room(dep) not in allowed}
    assert not bad, sorted(bad)


def test_no_import_circle_in_the_simulator() -> None:
    """Tarjan's strongly connected components of the import graph (lazy imports too): every
    component is one module."""
    graph = _sim_graph()
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    circles: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                circles.append(sorted(component))

    for v in graph:
        if v not in index:
            visit(v)
    assert not circles, circles


# a second name for a concept of docs/architecture.md's "One word per concept" table
RETIRED = {"acc_fraction_": "fallback_fraction_", "first_safe_s": "first_fallback_after_onset_s",
           "first_acc_s": "first_fallback_after_onset_s",
           "first_acc_after_onset_s": "first_fallback_after_onset_s",
           "LiveResult": "RunResult (with its live part)"}


def test_one_word_per_concept() -> None:
    """No source, benchmark, study file or document uses a retired name for a concept."""
    import re

    pattern = re.compile(r"\b(" + "|".join(map(re.escape, RETIRED)) + r")")
    paths = [*_sources("onboard"), *_sources("sim_harness"), *sorted((ROOT / "bench").glob("*.py")),
             *sorted((ROOT / "tests").rglob("*.py")), *sorted((ROOT / "studies").glob("*.toml")),
             ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
    found = [f"{p.relative_to(ROOT)}:{n}: {m.group(1)} (say {RETIRED[m.group(1)]})"
             for p in paths if p.name != "test_architecture.py"
             for n, line in enumerate(p.read_text().splitlines(), 1)
             for m in pattern.finditer(line)]
    assert not found, "\n".join(found[:20])


@pytest.mark.parametrize("where", ["onboard.core.cycle:step",
                                   "sim_harness.virtual.world:InProcessLink.transmit",
                                   "sim_harness.attack.attacker:Attacker.emit"])
def test_the_functions_a_reader_meets_first_say_what_they_take_and_return(where: str) -> None:
    import importlib

    module, _, attr = where.partition(":")
    obj: object = importlib.import_module(module)
    for part in attr.split("."):
        obj = getattr(obj, part)
    doc = (obj.__doc__ or "").lower()
    assert len(doc) > 300, f"{where}: {len(doc)} characters of docstring"
    assert any(w in doc for w in ("takes", "given", "handed")) or "``" in doc, where
    assert any(w in doc for w in ("return", "gives", "what the")), where
