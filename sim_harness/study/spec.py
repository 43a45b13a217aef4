"""A study file: which runs a sweep is made of.

    [study]
    scenario = "S1"                  # S1, S2 or S3
    defenders = ["rule", "game"]     # baselines, or game with the payoffs the study sets
    seeds = 10                       # per cell and defender
    seed = 0                         # the first
    random = 40                      # optional: cells sampled from [ranges]
    random_seed = 1                  # optional: of that sampling (default: seed)

    [fixed]                          # every run
    "payoffs.k_c" = "auto"

    [grid]                           # the cartesian product of these axes
    "attack.vmax_kmh" = [4, 8, 12]
    detector = [                     # an axis of linked settings, each named
      {name = "late 1.8 m/s", "detector.centre_mps" = 1.8},
      {name = "paper_dnn", "detector.model" = "paper_dnn"},
    ]

    [ranges]                         # sampled per random cell, crossed with the grid
    "attack.gamma" = {min = 0.0005, max = 0.004, log = true}
    "world.traffic" = {choices = ["none", "heavy"]}

    [[report.heatmap]]               # optional: the pictures of summary.md
    x = "attack.vmax_kmh"
    y = "attack.gamma"
    metric = "min_gap_m"
    compare = ["game", "rule"]       # colour: the first minus the second (or defender = "..")

A study that cannot run is refused by :func:`load` before anything runs, naming the key.
"""

from __future__ import annotations

import itertools
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sim_harness.plan.params import DEFENDERS, PARAMETERS, PlanError, check_name, coerce, plan

_STUDY_KEYS = {"name", "scenario", "defenders", "seeds", "seed", "random", "random_seed",
               "description"}
_TOP_KEYS = {"study", "fixed", "grid", "ranges", "report"}
_HEATMAP_KEYS = {"x", "y", "metric", "compare", "defender", "rows", "cols", "name"}
MAX_RUNS = 2_000_000


@dataclass(frozen=True, slots=True)
class Axis:
    """One grid axis: a parameter and its values, or named cases of linked settings."""

    name: str
    labels: tuple[str, ...]
    settings: tuple[dict[str, Any], ...]  # per value: the parameters it sets

    @property
    def is_parameter(self) -> bool:
        return self.name in PARAMETERS


@dataclass(frozen=True, slots=True)
class Range:
    name: str
    low: float | None = None
    high: float | None = None
    log: bool = False
    integer: bool = False
    choices: tuple[Any, ...] = ()

    def sample(self, rng: np.random.Generator) -> Any:
        if self.choices:
            return self.choices[int(rng.integers(len(self.choices)))]
        assert self.low is not None and self.high is not None
        if self.integer:
            return int(rng.integers(int(self.low), int(self.high) + 1))
        if self.log:
            return float(math.exp(rng.uniform(math.log(self.low), math.log(self.high))))
        return float(rng.uniform(self.low, self.high))


@dataclass(frozen=True, slots=True)
class Heatmap:
    x: str
    y: str
    metric: str = "min_gap_m"
    compare: tuple[str, str] | None = None
    defender: str | None = None
    rows: str | None = None
    cols: str | None = None
    name: str = ""


@dataclass(frozen=True, slots=True)
class Cell:
    """One point of the study: its label per axis and the parameters it sets."""

    index: int
    labels: dict[str, Any]  # axis (or sampled parameter) -> the value's label
    params: dict[str, Any]  # every parameter the study sets here (fixed included)


@dataclass(frozen=True, slots=True)
class RunSpec:
    cell: int
    defender: str
    seed: int


@dataclass(frozen=True, slots=True)
class Study:
    name: str
    scenario: str
    defenders: tuple[str, ...]
    seeds: int
    seed: int
    fixed: dict[str, Any]
    axes: tuple[Axis, ...]
    ranges: tuple[Range, ...]
    random: int
    random_seed: int
    heatmaps: tuple[Heatmap, ...]
    description: str = ""
    cells: tuple[Cell, ...] = field(default=())

    @property
    def axis_names(self) -> list[str]:
        return [a.name for a in self.axes] + [r.name for r in self.ranges]

    def runs(self) -> list[RunSpec]:
        return [RunSpec(c.index, d, s) for c in self.cells for d in self.defenders
                for s in range(self.seed, self.seed + self.seeds)]


def _label(value: Any) -> Any:
    if isinstance(value, tuple):
        return ",".join(str(v) for v in value)
    if hasattr(value, "value"):  # an enum
        return value.value
    return value


def _table(doc: dict[str, Any], key: str) -> dict[str, Any]:
    value = doc.get(key, {})
    if not isinstance(value, dict):
        raise PlanError(f"[{key}] must be a table")
    return value


# the columns every row of the results has besides its parameters and metrics
_RESERVED = frozenset({"key", "code_version", "study", "scenario", "defender", "seed", "cell",
                       "wall_s", "host", "error", "name"})
_RESERVED_PREFIXES = ("min_gap", "acc_fraction", "mode_switches", "first_", "collision",
                      "collided", "onset_", "fallback_fraction", "max_spacing_error",
                      "rms_spacing_error", "speed_amplification", "string_stable")


def _axis(name: str, values: Any) -> Axis:
    if not isinstance(values, list) or not values:
        raise PlanError(f"grid {name!r}: needs a non-empty list of values, got {values!r}")
    if name in PARAMETERS:
        settings = tuple({name: coerce(name, v)} for v in values)
        labels = tuple(_label(s[name]) for s in settings)
    elif all(isinstance(v, dict) for v in values):
        if name in _RESERVED or name.startswith(_RESERVED_PREFIXES) or "." in name:
            raise PlanError(f"grid {name!r}: an axis of linked cases needs a name of its own "
                             f"(not a parameter's, a metric's or one of "
                             f"{', '.join(sorted(_RESERVED))})")
        rows, names = [], []
        for i, case in enumerate(values):
            case = dict(case)
            label = case.pop("name", None)
            if not case:
                raise PlanError(f"grid {name!r}, case {i + 1}: sets no parameter")
            rows.append({k: coerce(k, v) for k, v in case.items()})
            names.append(str(label) if label is not None else
                         ", ".join(f"{k}={_label(v)}" for k, v in rows[-1].items()))
        settings, labels = tuple(rows), tuple(names)
    else:
        check_name(name)  # refuses it naming the parameter it is closest to
        raise AssertionError  # pragma: no cover
    if len(set(labels)) != len(labels):
        raise PlanError(f"grid {name!r}: repeats a value ({', '.join(map(str, labels))})")
    return Axis(name, labels, settings)


def _range(name: str, value: Any) -> Range:
    check_name(name)
    if not isinstance(value, dict):
        raise PlanError(f"ranges {name!r}: a table {{min, max[, log]}} or {{choices}}, "
                         f"got {value!r}")
    unknown = set(value) - {"min", "max", "log", "choices"}
    if unknown:
        raise PlanError(f"ranges {name!r}: unknown key(s) {', '.join(sorted(unknown))}")
    if "choices" in value:
        choices = value["choices"]
        if not isinstance(choices, list) or not choices or len(value) != 1:
            raise PlanError(f"ranges {name!r}: choices must be a non-empty list, alone")
        return Range(name, choices=tuple(coerce(name, c) for c in choices))
    if "min" not in value or "max" not in value:
        raise PlanError(f"ranges {name!r}: needs min and max (or choices)")
    tp = PARAMETERS[name]
    if tp not in (int, float):
        raise PlanError(f"ranges {name!r}: min/max need a number parameter; use choices")
    low, high = coerce(name, value["min"]), coerce(name, value["max"])
    log = value.get("log", False)
    if not isinstance(log, bool):
        raise PlanError(f"ranges {name!r}: log must be true or false")
    if not low < high:
        raise PlanError(f"ranges {name!r}: min {low:g} must be below max {high:g}")
    if log and low <= 0:
        raise PlanError(f"ranges {name!r}: a log range needs min > 0, got {low:g}")
    return Range(name, float(low), float(high), log, tp is int)


def _count(doc: dict[str, Any], key: str, default: int | None, least: int) -> int:
    value = doc.get(key, default)
    if value is None:
        raise PlanError(f"[study] needs {key}")
    if isinstance(value, bool) or not isinstance(value, int) or value < least:
        raise PlanError(f"[study] {key} must be an integer >= {least}, got {value!r}")
    return value


def _heatmap(i: int, table: Any, study: Study) -> Heatmap:
    where = f"[[report.heatmap]] {i + 1}"
    if not isinstance(table, dict):
        raise PlanError(f"{where}: must be a table")
    unknown = set(table) - _HEATMAP_KEYS
    if unknown:
        raise PlanError(f"{where}: unknown key(s) {', '.join(sorted(unknown))}; known: "
                         f"{', '.join(sorted(_HEATMAP_KEYS))}")
    axes = study.axis_names
    for key in ("x", "y", "rows", "cols"):
        if key in table and table[key] not in axes:
            raise PlanError(f"{where}: {key} = {table[key]!r} is not an axis of the study "
                             f"({', '.join(axes) or 'none'})")
    if "x" not in table or "y" not in table:
        raise PlanError(f"{where}: needs x and y")
    metric = table.get("metric", "min_gap_m")
    if metric not in METRICS:
        raise PlanError(f"{where}: unknown metric {metric!r}; known: {', '.join(METRICS)}")
    compare = table.get("compare")
    defender = table.get("defender")
    if compare is not None:
        if (not isinstance(compare, list) or len(compare) != 2
                or any(d not in study.defenders for d in compare)):
            raise PlanError(f"{where}: compare must name two of the study's defenders "
                             f"({', '.join(study.defenders)}), got {compare!r}")
        compare = (compare[0], compare[1])
    if defender is not None and defender not in study.defenders:
        raise PlanError(f"{where}: defender {defender!r} is not in the study")
    if compare is None and defender is None:
        defender = study.defenders[0]
    return Heatmap(table["x"], table["y"], metric, compare, defender, table.get("rows"),
                   table.get("cols"), str(table.get("name", "")))


# the numbers of the compare JSON (sim_harness.virtual.summary.run_summary) a heatmap can show
METRICS = ("min_gap_m", "min_gap_target_m", "collided", "collision_time_s",
           "fallback_fraction_pre_onset", "fallback_fraction_post_onset", "onset_time_s",
           "collision_after_onset_s", "first_fallback_after_onset_s", "first_report_after_onset_s",
           "mode_switches", "fallback_fraction_loss_pre_onset",
           "fallback_fraction_guard_pre_onset", "fallback_fraction_loss_post_onset",
           "fallback_fraction_guard_post_onset", "string_stable",
           *(f"{m}_v{v}{unit}" for v in (2, 3, 4)
             for m, unit in (("max_spacing_error", "_m"), ("rms_spacing_error", "_m"),
                             ("speed_amplification_l2", ""),
                             ("speed_amplification_linf", ""))))


def parse(doc: dict[str, Any], name: str = "study") -> Study:
    """The study a parsed TOML document describes, every run of it planned once."""
    unknown = set(doc) - _TOP_KEYS
    if unknown:
        raise PlanError(f"unknown section(s) {', '.join(sorted(unknown))}; known: "
                         f"{', '.join(sorted(_TOP_KEYS))}")
    head = _table(doc, "study")
    bad = set(head) - _STUDY_KEYS
    if bad:
        raise PlanError(f"[study]: unknown key(s) {', '.join(sorted(bad))}; known: "
                         f"{', '.join(sorted(_STUDY_KEYS))}")
    scenario = head.get("scenario")
    if not isinstance(scenario, str):
        raise PlanError("[study] needs scenario (S1, S2 or S3)")
    defenders = head.get("defenders")
    if (not isinstance(defenders, list) or not defenders
            or not all(isinstance(d, str) for d in defenders)):
        raise PlanError(f"[study] defenders must be a non-empty list of {', '.join(DEFENDERS)}")
    for d in defenders:
        if d not in DEFENDERS:
            raise PlanError(f"[study] unknown defender {d!r}; known: {', '.join(DEFENDERS)}")
    if len(set(defenders)) != len(defenders):
        raise PlanError("[study] defenders: one is named twice")
    seeds = _count(head, "seeds", None, 1)
    seed = _count(head, "seed", 0, 0)
    random = _count(head, "random", 0, 0)
    random_seed = _count(head, "random_seed", seed, 0)
    fixed = {k: coerce(k, v) for k, v in _table(doc, "fixed").items()}
    if "grid" in doc and not _table(doc, "grid"):
        raise PlanError("[grid] is empty: give it an axis (\"attack.gamma\" = [0.001, 0.002])"
                         ", or leave it out for one cell")
    axes = tuple(_axis(k, v) for k, v in _table(doc, "grid").items())
    ranges = tuple(_range(k, v) for k, v in _table(doc, "ranges").items())
    if ranges and not random:
        raise PlanError("[ranges] are sampled by [study] random = N; N is missing or 0")
    if random and not ranges:
        raise PlanError("[study] random = N samples [ranges], and there are none")
    set_by: dict[str, str] = {k: "[fixed]" for k in fixed}
    for where, names in ([(f"grid {a.name!r}", {k for s in a.settings for k in s})
                          for a in axes] + [(f"ranges {r.name!r}", {r.name}) for r in ranges]):
        for k in names:
            if k in set_by:
                raise PlanError(f"{k} is set twice: by {set_by[k]} and by {where}")
            set_by[k] = where
    study = Study(str(head.get("name", name)), scenario, tuple(defenders), seeds, seed,
                  fixed, axes, ranges, random, random_seed, (),
                  str(head.get("description", "")))
    cells = _cells(study)
    if not cells:
        raise PlanError("the study has no cells")
    runs = len(cells) * len(defenders) * seeds
    if runs > MAX_RUNS:
        raise PlanError(f"the study has {runs} runs, more than {MAX_RUNS}")
    report = _table(doc, "report")
    if set(report) - {"heatmap"}:
        raise PlanError("[report] holds [[report.heatmap]] tables only")
    maps = report.get("heatmap", [])
    if not isinstance(maps, list):
        raise PlanError("[[report.heatmap]] must be an array of tables")
    study = _with(study, cells=tuple(cells))
    heatmaps = tuple(_heatmap(i, t, study) for i, t in enumerate(maps))
    if not heatmaps and len(study.axis_names) >= 2:
        first = study.axis_names
        heatmaps = (Heatmap(first[0], first[1], "min_gap_m",
                            tuple(defenders[:2]) if len(defenders) >= 2 else None,  # type: ignore[arg-type]
                            None if len(defenders) >= 2 else defenders[0]),)
    study = _with(study, heatmaps=heatmaps)
    _check_plans(study)
    return study


def _with(study: Study, **changes: Any) -> Study:
    from dataclasses import replace

    return replace(study, **changes)


def _cells(study: Study) -> list[Cell]:
    grid = list(itertools.product(*[range(len(a.labels)) for a in study.axes]))
    samples: list[dict[str, Any]] = [{}]
    if study.random:
        rng = np.random.default_rng(study.random_seed)
        samples = [{r.name: r.sample(rng) for r in study.ranges} for _ in range(study.random)]
    cells = []
    for point in grid:
        for sample in samples:
            labels: dict[str, Any] = {}
            params = dict(study.fixed)
            for axis, i in zip(study.axes, point, strict=True):
                labels[axis.name] = axis.labels[i]
                params.update(axis.settings[i])
            for k, v in sample.items():
                labels[k] = _label(v)
                params[k] = v
            cells.append(Cell(len(cells), labels, params))
    return cells


def _check_plans(study: Study) -> None:
    """Every cell planned once with every defender: a bad value is refused now, naming
    the cell, not on a worker an hour in."""
    for cell in study.cells:
        for defender in study.defenders:
            try:
                plan(study.scenario, defender, cell.params, study.seed)
            except PlanError as err:
                where = ", ".join(f"{k} = {v}" for k, v in cell.labels.items())
                raise PlanError(f"{err}" + (f" (in the cell {where})" if where else "")
                                 ) from None


def load(path: str | Path) -> Study:
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as err:
        raise PlanError(f"cannot read the study {path}: {err.strerror}") from None
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise PlanError(f"{path}: not TOML: {err}") from None
    try:
        return parse(doc, path.stem)
    except PlanError as err:
        raise PlanError(f"{path}: {err}") from None
