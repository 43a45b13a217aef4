"""The code version a study's runs are filed under: the package version and a hash of the
sources a run executes.

Those sources are found, not listed: every module of ``onboard`` and ``sim_harness`` that
:mod:`sim_harness.study.run` imports, directly or through others, at any depth (imports
inside functions too). A run therefore keys on the model, the attacker, the virtual world,
the scenarios, the cycle core and the detector scorers it opens; the CLI, the live rig,
plots, reports and the study's own engine are not imported by a run and leave every
finished run in place when they change. A model file and its card key the runs that open
it (:func:`sim_harness.study.run.model_sha256`), not every run.
"""

from __future__ import annotations

import ast
import functools
import hashlib
from collections.abc import Iterable
from pathlib import Path

import onboard
import sim_harness

RUN_ENTRY = "sim_harness.study.run"  # what a worker executes for one run
PACKAGES = {"onboard": onboard, "sim_harness": sim_harness}


def package_roots() -> dict[str, Path]:
    """Each top-level package's folder, where it is installed or checked out."""
    return {name: Path(package.__file__).parent for name, package in PACKAGES.items()}


def modules_of(roots: dict[str, Path]) -> dict[str, Path]:
    """Every module of the packages by its dotted name (a package as its ``__init__``)."""
    out: dict[str, Path] = {}
    for top, root in roots.items():
        for path in sorted(root.rglob("*.py")):
            name = ".".join((top, *path.relative_to(root).with_suffix("").parts))
            out[name.removesuffix(".__init__")] = path
    return out


def imports_of(name: str, path: Path, modules: dict[str, Path]) -> set[str]:
    """The modules of ``modules`` that ``name`` imports anywhere in its source; ``from P
    import M`` counts as P.M where that is a module, and as P in any case."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                parts = package.split(".")
                base = parts[:len(parts) - (node.level - 1)]
                module = ".".join([*base, node.module] if node.module else base)
            else:
                module = node.module or ""
            found.add(module)
            found.update(f"{module}.{alias.name}" for alias in node.names)
    # a submodule's import runs its packages' __init__ too
    with_parents = set(found)
    for module in found:
        parts = module.split(".")
        with_parents.update(".".join(parts[:i]) for i in range(1, len(parts)))
    return {m for m in with_parents if m in modules and m != name}


def closure(entries: Iterable[str], modules: dict[str, Path]) -> list[str]:
    """The entries and every module they import, transitively, sorted by name."""
    seen: set[str] = set()
    todo = [e for e in entries if e in modules]
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        seen.add(name)
        todo.extend(imports_of(name, modules[name], modules) - seen)
    return sorted(seen)


def run_sources(roots: dict[str, Path] | None = None) -> list[tuple[str, Path]]:
    """``(dotted name, file)`` of every module a run executes."""
    modules = modules_of(roots or package_roots())
    return [(name, modules[name]) for name in closure([RUN_ENTRY], modules)]


def source_digest(roots: dict[str, Path] | None = None) -> str:
    """The SHA-256 of the run's sources, each by its dotted name and its bytes."""
    digest = hashlib.sha256()
    for name, path in run_sources(roots):
        digest.update(name.encode() + b"\0")
        digest.update(path.read_bytes())
    return digest.hexdigest()


@functools.cache
def code_version() -> str:
    """``VERSION+SHA12``: the package version and the hash of the sources of a run."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        package = version("platoon-guard")
    except PackageNotFoundError:
        package = "0+unknown"
    return f"{package}+{source_digest()[:12]}"
