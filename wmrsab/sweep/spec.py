"""Sweep specs: a base scenario, a grid and/or a seeded Monte Carlo part, expanded into runs.

    [base]                          # optional: the paper's main scenario by default
    scenario = "my-scenario.toml"   # relative to the spec file
    [base.simulation]
    T = 50.0                        # fixed changes, like a scenario file
    [grid]                          # every combination of the listed values
    "gains.k3" = [35, 70, 140]      # a pair field takes one number (both channels) or a pair
    "initial.q" = [[-3, -4, 0.785], [4, -3, 1.571]]
    "initial.q[0]" = [-2, 0, 2]     # one component of a vector field
    [monte_carlo]                   # each grid point times `runs` seeded draws
    runs = 20
    seed = 1
    design = "lhs"                  # a Latin hypercube (every field's tails reached); default "random"
    [monte_carlo.fields]
    "robot.m_c" = { uniform = [28, 36] }
    "robot.I_w" = { normal = [8.0, 0.5] }   # mean, standard deviation
    "motor.R_m" = { percent = 10 }          # uniform within +-10 % of the base value

Any numeric scenario field can be swept. The robot and motor fields change the *plant* only:
the proposed controller uses no model parameters, so it keeps its own design unchanged.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import re
from collections.abc import Callable
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from wmrsab.errors import ScenarioError
from wmrsab.result import INDEX_NAMES
from wmrsab.scenario import (
    _SECTION_TYPES,
    COMPARISON_SECTIONS,
    Scenario,
    load,
    read_toml,
    resolve_path_key,
    with_changes,
)

_FIELD = re.compile(r"^(\w+)\.(\w+)(?:\[(\d+)\])?$")
DISTRIBUTIONS = ("uniform", "normal", "percent")


@dataclass(frozen=True)
class Field:
    section: str
    key: str
    index: int | None

    @property
    def name(self) -> str:
        return f"{self.section}.{self.key}" + ("" if self.index is None else f"[{self.index}]")

    def base_value(self, sc: Scenario) -> Any:
        v = getattr(getattr(sc, self.section), self.key)
        return v if self.index is None else v[self.index]


def parse_field(where: str, text: str, base: Scenario) -> Field:
    m = _FIELD.match(text)
    if not m:
        raise ScenarioError(f'{where}: field "{text}" is not of the form section.key or section.key[i]')
    section, key, idx = m.group(1), m.group(2), m.group(3)
    if section not in _SECTION_TYPES:
        raise ScenarioError(f'{where}: unknown field "{text}" (no section [{section}])')
    if key not in {f.name for f in fields(_SECTION_TYPES[section])}:
        raise ScenarioError(f'{where}: unknown field "{text}" (no key {section}.{key})')
    if section in COMPARISON_SECTIONS:
        raise ScenarioError(
            f'{where}: field "{text}": a sweep runs the proposed controller, which does not read [{section}]'
        )
    value = getattr(getattr(base, section), key)
    numeric = isinstance(value, (int, float)) and not isinstance(value, bool)
    vector = isinstance(value, tuple) and all(isinstance(v, (int, float)) for v in value)
    if not (numeric or vector):
        raise ScenarioError(f'{where}: field "{text}" is not numeric and cannot be swept')
    index = None if idx is None else int(idx)
    if index is not None and (not vector or index >= len(value)):
        raise ScenarioError(f'{where}: field "{text}": index out of range')
    return Field(section, key, index)


def apply(base: Scenario, values: dict[Field, Any], where: str) -> Scenario:
    """base with the swept values set; the scenario types validate every value."""
    changes: dict[str, dict[str, Any]] = {}
    for f, v in values.items():
        sec = changes.setdefault(f.section, {})
        if f.index is None:
            sec[f.key] = list(v) if isinstance(v, (list, tuple)) else v
        else:
            cur = list(sec.get(f.key, getattr(getattr(base, f.section), f.key)))
            cur[f.index] = v
            sec[f.key] = cur
    return with_changes(base, changes, origin=where)


def _number(where: str, v: Any) -> float:
    try:
        ok = not isinstance(v, bool) and isinstance(v, (int, float)) and math.isfinite(v)
    except OverflowError:  # an integer too large for a float
        raise ScenarioError(f"{where}: expected a finite number, got a {len(str(v))}-digit integer") from None
    if not ok:
        raise ScenarioError(f"{where}: expected a finite number, got {v!r}")
    return float(v)


class _Distribution(NamedTuple):
    draw: Callable[[np.random.Generator], float]  # one pseudo-random draw (the "random" design)
    quantile: Callable[[float], float]  # the inverse CDF (the "lhs" design maps strata through it)


def _distribution(where: str, f: Field, spec: Any, base: Scenario) -> _Distribution:
    if not isinstance(spec, dict) or len(spec) != 1 or next(iter(spec)) not in DISTRIBUTIONS:
        raise ScenarioError(
            f"{where}: expected one of {{uniform = [low, high]}}, {{normal = [mean, std]}}, {{percent = p}}"
        )
    kind, arg = next(iter(spec.items()))
    if kind == "percent":
        p = _number(where, arg)
        if p < 0:
            raise ScenarioError(f"{where}: percent must be >= 0, got {p}")
        centre = f.base_value(base)
        if isinstance(centre, tuple):
            raise ScenarioError(f"{where}: percent needs a scalar field; name one component, e.g. {f.name}[0]")
        lo, hi = sorted((centre * (1 - p / 100), centre * (1 + p / 100)))
        return _Distribution(lambda rng: rng.uniform(lo, hi), lambda u: lo + (hi - lo) * u)
    if not isinstance(arg, list) or len(arg) != 2:
        raise ScenarioError(f"{where}: {kind} expects a list of two numbers")
    a, b = (_number(where, x) for x in arg)
    if kind == "uniform":
        if a > b or not math.isfinite(b - a):
            raise ScenarioError(f"{where}: uniform needs finite low <= high, got [{a}, {b}]")
        return _Distribution(lambda rng: rng.uniform(a, b), lambda u: a + (b - a) * u)
    if b < 0:
        raise ScenarioError(f"{where}: normal needs std >= 0, got {b}")
    return _Distribution(lambda rng: rng.normal(a, b), lambda u: a + b * _normal_quantile(u))


def _normal_quantile(u: float) -> float:
    from scipy.special import ndtri

    return float(ndtri(u))


# "random": independent pseudo-random draws; "lhs": a Latin hypercube (scipy.stats.qmc), each field's
# range cut into n equal-probability strata with one draw in each, so that a few draws still reach
# both tails of every field (n random draws of nine fields often leave one tail of some field unseen)
DESIGNS = ("random", "lhs")


def seeded_draws(
    where: str,
    dists: Any,
    n: int,
    seed: int,
    base: Scenario,
    sections: tuple[str, ...] | None = None,
    design: str = "random",
) -> list[dict[Field, float]]:
    """n seeded draws of the fields of a `fields = {"section.key" = {distribution}}` table;
    sections: the sections a field may belong to (None: any); design: one of DESIGNS."""
    if not isinstance(dists, dict) or not dists:
        raise ScenarioError(f"{where}: fields must list at least one distribution")
    if design not in DESIGNS:
        raise ScenarioError(f"{where}: design must be one of {', '.join(map(repr, DESIGNS))}, got {design!r}")
    samplers = []
    for name, spec in dists.items():
        f = parse_field(f"{where} fields", name, base)
        if sections is not None and f.section not in sections:
            raise ScenarioError(f'{where} fields "{name}": only fields of [{"], [".join(sections)}] may be drawn here')
        samplers.append((f, _distribution(f'{where} fields "{name}"', f, spec, base)))
    if design == "lhs":
        from scipy.stats import qmc

        unit = qmc.LatinHypercube(d=len(samplers), seed=np.random.default_rng(seed)).random(n)
        return [{f: float(d.quantile(u)) for (f, d), u in zip(samplers, row)} for row in unit]
    rng = np.random.default_rng(seed)
    return [{f: float(d.draw(rng)) for f, d in samplers} for _ in range(n)]


@dataclass(frozen=True)
class Sweep:
    """The expanded sweep: one scenario per run, in a fixed order, and the swept values."""

    source: str
    base: Scenario
    fields: tuple[Field, ...]
    values: tuple[dict[str, Any], ...]  # per run: field name -> value
    scenarios: tuple[Scenario, ...]
    digest: str  # identifies the spec: a rerun into the same folder must match it
    kinds: tuple[str, ...]  # "grid" and/or "monte_carlo"
    grid: tuple[tuple[str, tuple], ...] = ()  # grid field name -> its listed values
    heatmap_index: str | None = None  # [plots] index: the heat map's index (default: the most varying)
    files: tuple[tuple[str, str], ...] = ()  # (path, sha256) of every file the runs read (reference CSVs)

    def case(self, name: str, value: Any) -> int:
        """Position of a vector value in its grid list (a categorical axis for plots)."""
        vals = dict(self.grid)[name]
        return [tuple(v) if isinstance(v, list) else v for v in vals].index(tuple(value))

    def __len__(self) -> int:
        return len(self.scenarios)


def _grid(where: str, table: Any, base: Scenario) -> list[tuple[Field, list[Any]]]:
    if not isinstance(table, dict) or not table:
        raise ScenarioError(f"{where}: [grid] must list at least one field")
    out = []
    for name, vals in table.items():
        f = parse_field(f"{where} [grid]", name, base)
        if not isinstance(vals, list) or not vals:
            raise ScenarioError(f'{where} [grid]: "{name}" must be a non-empty list of values')
        out.append((f, vals))
    return out


MAX_RUNS = 1_000_000  # a sweep larger than this is refused before it is expanded (WMRSAB_ALLOW_LARGE=1 lifts it)


def _grid_size(grid: list[tuple[Field, list[Any]]]) -> int:
    return math.prod(len(v) for _, v in grid)


def _check_count(where: str, what: str, n: int) -> None:
    import os

    if n > MAX_RUNS and os.environ.get("WMRSAB_ALLOW_LARGE") != "1":
        raise ScenarioError(
            f"{where} {what}: {n:.3g} runs exceed the limit of {MAX_RUNS:.3g} (set WMRSAB_ALLOW_LARGE=1 to run it anyway)"
        )


def _check_overlaps(where: str, fields_: list[Field]) -> None:
    """Two fields that set the same value (a field twice, or a vector and one of its components)."""
    for i, a in enumerate(fields_):
        for b in fields_[i + 1 :]:
            same = (a.section, a.key) == (b.section, b.key)
            if same and (a.index is None or b.index is None or a.index == b.index):
                raise ScenarioError(f'{where}: fields "{a.name}" and "{b.name}" set the same value; keep one')


def from_dict(data: dict[str, Any], where: str, root: Path | None = None) -> Sweep:
    unknown = set(data) - {"base", "grid", "monte_carlo", "plots"}
    if unknown:
        raise ScenarioError(
            f"{where}: unknown table(s) {', '.join(sorted(unknown))} (known: base, grid, monte_carlo, plots)"
        )
    heatmap_index = _plots(where, data.get("plots", {}))
    if "grid" not in data and "monte_carlo" not in data:
        raise ScenarioError(f"{where}: a sweep needs a [grid] and/or a [monte_carlo] table")
    base_raw = data.get("base", {})
    if not isinstance(base_raw, dict):
        raise ScenarioError(f'{where}: [base] must be a table (a scenario = "file.toml" and/or sections)')
    base_tab = {k: (dict(v) if isinstance(v, dict) else v) for k, v in base_raw.items()}
    resolve_path_key(base_tab, root or Path("."), f"{where} [base]")  # a CSV relative to the spec's folder
    path = base_tab.pop("scenario", None)
    if path is not None and (not isinstance(path, str) or not path.strip()):
        raise ScenarioError(f"{where} [base]: scenario must be the path of a scenario file, got {path!r}")
    base = load((root or Path(".")) / path) if path else Scenario()
    base = with_changes(base, base_tab, origin=f"{where} [base]")
    grid = _grid(where, data["grid"], base) if "grid" in data else []
    _check_count(where, "[grid]", _grid_size(grid))
    draws: list[dict[Field, Any]] = [{}]
    if "monte_carlo" in data:
        mc = data["monte_carlo"]
        extra = set(mc) - {"runs", "seed", "fields", "design"} if isinstance(mc, dict) else {"?"}
        if extra:
            raise ScenarioError(
                f"{where} [monte_carlo]: unknown key(s) {', '.join(sorted(extra))} (known: design, runs, seed, fields)"
            )
        runs, seed = mc.get("runs"), mc.get("seed", 0)
        if isinstance(runs, bool) or not isinstance(runs, int) or runs < 1:
            raise ScenarioError(f"{where} [monte_carlo]: runs must be a positive integer, got {runs!r}")
        if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**63:
            raise ScenarioError(f"{where} [monte_carlo]: seed must be an integer in 0..2^63-1, got {seed!r}")
        _check_count(where, "[monte_carlo] runs", runs * _grid_size(grid))
        draws = seeded_draws(
            f"{where} [monte_carlo]", mc.get("fields"), runs, seed, base, design=mc.get("design", "random")
        )
    names = [f for f, _ in grid] + list(draws[0])
    _check_overlaps(where, names)
    values, scenarios = [], []
    for k, point in enumerate(itertools.product(*[vals for _, vals in grid])):
        for j, draw in enumerate(draws):
            chosen = {**{f: v for (f, _), v in zip(grid, point)}, **draw}
            run = k * len(draws) + j
            scenarios.append(apply(base, chosen, f"{where} (run {run})"))
            values.append({f.name: v for f, v in chosen.items()})
    _check_periods(where, scenarios)
    _check_references(where, scenarios)
    canon = json.dumps({"base": base.to_dict(), "values": values}, sort_keys=True, default=list)
    digest = hashlib.sha256(canon.encode()).hexdigest()[:16]
    kinds = tuple(k for k in ("grid", "monte_carlo") if k in data)
    grid_lists = tuple((f.name, tuple(tuple(v) if isinstance(v, list) else v for v in vals)) for f, vals in grid)
    files = _file_hashes(scenarios)
    return Sweep(
        where, base, tuple(names), tuple(values), tuple(scenarios), digest, kinds, grid_lists, heatmap_index, files
    )


def _check_periods(where: str, scenarios: list[Scenario]) -> None:
    """A sampled run's period against the rest of its scenario, before any run starts: the
    message names the spec and the run (found when run 0 was refused mid-sweep naming neither)."""
    from wmrsab.sampled import check_sampled, is_sampled

    for run, sc in enumerate(scenarios):
        if is_sampled(sc):
            try:
                check_sampled(sc)
            except ScenarioError as exc:
                raise ScenarioError(f"{where} (run {run}): {exc}") from None


def _file_hashes(scenarios: list[Scenario]) -> tuple[tuple[str, str], ...]:
    """The sha256 of each distinct reference file: a resume after one changed is refused (Store)."""
    paths = sorted({sc.reference.path for sc in scenarios if sc.reference.shape == "file" and sc.reference.path})
    out = []
    for path in paths:
        try:
            out.append((path, hashlib.sha256(Path(path).read_bytes()).hexdigest()))
        except OSError as exc:
            raise ScenarioError(f"reference.path: {path}: unreadable ({exc.strerror or exc})") from None
    return tuple(out)


def _plots(where: str, table: Any) -> str | None:
    """[plots] index = "e1".."e4": the heat map's index (figures only: not part of the digest)."""
    if not isinstance(table, dict):
        raise ScenarioError(f"{where}: [plots] must be a table")
    extra = set(table) - {"index"}
    if extra:
        raise ScenarioError(f"{where} [plots]: unknown key(s) {', '.join(sorted(extra))} (known: index)")
    index = table.get("index")
    if index is not None and index not in INDEX_NAMES:
        raise ScenarioError(f"{where} [plots]: index must be one of {', '.join(INDEX_NAMES)}, got {index!r}")
    return index


def _check_references(where: str, scenarios: list[Scenario]) -> None:
    """Every run's reference valid before the first run starts (each distinct one built once):
    a bad one is one line naming the spec and the first run that has it."""
    from wmrsab.reference import build

    seen: set[str] = set()
    for run, sc in enumerate(scenarios):
        key = json.dumps([sc.reference.__dict__, sc.simulation.T], sort_keys=True, default=list)
        if key in seen:
            continue
        seen.add(key)
        try:
            build(sc)
        except ScenarioError as exc:
            raise ScenarioError(f"{where} (run {run}): {exc}") from None


def load_spec(path: str | Path) -> Sweep:
    """Read a sweep spec (the module's docstring shows every table) and expand it into its runs.

    Args:
        path: the spec's TOML file; a base scenario or a CSV it names is read relative to it.

    Returns:
        The `Sweep`: one scenario per run (`scenarios`) and its swept values (`values`), every run
        checked before any of them runs.

    Raises:
        ScenarioError: a syntax error, an unknown table or field, overlapping fields, a field other
            fields constrain (`simulation.T`, `simulation.sample`, `controller.period`), a bad reference:
            one line naming the spec, the field and (for a run) its number.

    Example:
        >>> sweep = load_spec("examples/sweep-ics.toml")
        >>> len(sweep.scenarios)  # the six starts of (76) x k3 in {35, 70, 140}
        18
    """
    path = Path(path)
    return from_dict(read_toml(path, "sweep spec"), str(path), path.parent)
