"""The layout's rules, checked on the source: the pure core imports nothing of the runtime
or of the I/O libraries, and nothing of the daemon's package imports the simulator."""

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
