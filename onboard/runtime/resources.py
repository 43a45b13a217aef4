"""The data the package ships: the DBC, the detectors with their cards, the example configs.

They live in the repository's top-level ``dbc/``, ``models/`` and ``configs/`` folders,
which the build maps to the packages ``onboard.dbc``, ``onboard.models`` and
``onboard.configs`` (``pyproject.toml``, ``[tool.setuptools.package-dir]``): one copy of
each file, found through :mod:`importlib.resources` in a checkout, an editable install and
an installed wheel alike (docs/architecture.md).
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

DBC_NAME = "platoon_vehicle.dbc"
DEFAULT_MODEL_NAME = "residual_cusum"


class ResourceError(FileNotFoundError):
    """A shipped file is missing: the installation is incomplete."""


def shipped_file(package: str, name: str) -> Path:
    path = Path(str(resources.files(package).joinpath(name)))
    if not path.is_file():
        raise ResourceError(f"{name}: not found in the package data {package} ({path}); "
                            "the installation is incomplete")
    return path


def dbc_path() -> Path:
    """``dbc/platoon_vehicle.dbc``: the vehicle-side frames."""
    return shipped_file("onboard.dbc", DBC_NAME)


def model_names() -> tuple[str, ...]:
    """The detectors shipped in ``models/`` (each an .onnx with its .json card)."""
    root = resources.files("onboard.models")
    return tuple(sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".onnx")))


def model_path(name: str = DEFAULT_MODEL_NAME) -> Path:
    """A shipped detector by name (``residual_cusum``, ``paper_dnn``, ...: model_names())."""
    if name not in model_names():
        raise ResourceError(f"no shipped detector {name!r}; shipped: "
                            f"{', '.join(model_names())}")
    return shipped_file("onboard.models", f"{name}.onnx")


def resolve_model(text: str, base_dir: Path | None = None) -> Path:
    """A detector named by the user: a shipped model's name, or a path to an .onnx
    (relative paths: to ``base_dir``, the config file's folder, when given)."""
    if not text.endswith(".onnx") and "/" not in text:
        return model_path(text)
    path = Path(text)
    if not path.is_absolute() and base_dir is not None:
        path = base_dir / path
    return path


def config_path(name: str) -> Path:
    """An example config shipped in ``configs/`` (``vehicle3.toml``, ``zenoh/...``)."""
    return shipped_file("onboard.configs", name)
