"""Tune specs: the fields to search, the cases every candidate runs on, the objective(s) and the
constraints, read from TOML and checked before anything runs.

    [base]                            # as in a sweep spec: a scenario file and/or fixed changes
    scenario = "my-robot.toml"
    [base.simulation]
    saturation = true
    [cases]                           # every candidate runs on every combination of these
    starts = "paper-76"               # or [[x, y, theta], ...]; default: the base's start
    references = [{ shape = "circle" }, { shape = "lemniscate", A = 2.0 }]   # default: the base's
    disturbance = [0.0, 1.0]          # scalings of (74)-(75); default: [1.0]
    [cases.uncertainty]               # optional Monte Carlo model error on the plant
    samples = 4
    seed = 1
    design = "lhs"                    # a Latin hypercube: every field's tails reached; default "random"
    nominal = true                    # also the base's plant (always judged in full); default false
    fields = { "robot.m_c" = { percent = 10 }, "motor.R_m" = { normal = [1.6, 0.1] } }
    [search."gains.k3"]               # any numeric field; an integer field is searched as integers
    low = 5.0
    high = 200.0
    log = true
    [objective]
    minimize = ["e1"]                 # one or two of e1..e4, settling_time, control_energy, peak_abs_U
    aggregate = "mean"                # over the cases: mean, max or cvar
    level = 0.8                       # cvar only: the mean of the worst (1 - level) share of cases
    [constraints]
    peak_abs_U = "U_max"              # peak demanded |U| (at every step) <= the case's U_max, or a number in V
    margin = 2.0                      # ... less this many volts (default 0)
    mu_required = "mu"                # the traction rolling needs <= the case's ground.mu, or a number
    time_above_mu = 0.25              # or: at most this long (s) above the case's ground.mu (a slip tolerated)
    diverged = false                  # no case may diverge (the default)
    settled_by = 60.0                 # every case settled (5 cm / 0.05 rad for good) by this time
    on_draws = 0.8                    # a chance form: the constraints hold on the base plant's cases and on
                                      # all cases of at least this share of the plant draws (default 1: all)
    saturation = true                 # judge every case with U clipped at U_max (default: the base's)
    [tune]
    trials = 300
    batch = 24                        # candidates asked and run together (on every core)
    seed = 0
    sampler = "cmaes"                 # the default for one objective (from the base's gains); "tpe" (two), "random"
    baseline = true                   # also run random search with the same budget (for the figures)
    mujoco = true                     # verify the reported candidates on every case on the MuJoCo plant
    polish = 200                      # then Nelder-Mead from the best verified one, this many evaluations
                                      # (default: trials // 4 with CMA-ES and one objective, else 0)
    period = 0.001                    # verify the reported candidates on every case with the controller sampled at
                                      # this period (s; default 0: not run; a base that runs sampled is its own)
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from wmrsab.errors import ScenarioError
from wmrsab.scenario import (
    PAPER_STARTS_76,
    Scenario,
    entry,
    load,
    read_toml,
    resolve_path_key,
    undisturbed,
    with_changes,
)
from wmrsab.sweep.spec import Field, apply, parse_field, seeded_draws

METRICS = ("e1", "e2", "e3", "e4", "settling_time", "control_energy", "peak_abs_U")
AGGREGATES = ("mean", "max", "cvar")
SAMPLERS = ("cmaes", "tpe", "random")
NAMED_STARTS = {"paper-76": PAPER_STARTS_76}
# fields whose values must also fit the rest of the scenario: a continuous search cannot hold them
UNSEARCHABLE = {
    "controller.period": "cannot be searched (it is the drive's, not a gain); sweep a list of periods, or set [tune] "
    "period to verify at one",
    "simulation.T": "cannot be searched (it must be a whole multiple of simulation.sample); sweep a list of horizons",
    "simulation.sample": "cannot be searched (T must be a whole multiple of it); sweep a list",
}
MAX_INTEGER = 2.0**53  # an integer field's bounds: exact in a double, and in the trials table's int64
MAX_CASE_RUNS = 10_000_000  # trials x cases beyond this is refused (WMRSAB_ALLOW_LARGE=1 lifts it)


@dataclass(frozen=True)
class Search:
    field: Field
    low: float
    high: float
    log: bool
    integer: bool

    @property
    def name(self) -> str:
        return self.field.name


@dataclass(frozen=True)
class Case:
    label: str
    scenario: Any
    draw: int | None = None  # the [cases.uncertainty] plant draw it runs on (None: the base's plant)


@dataclass(frozen=True)
class Constraints:
    peak_abs_U: float | str | None  # "U_max", a limit in V, or None (no limit)
    diverged: bool  # True: divergence allowed (not a constraint)
    settled_by: float | None
    margin: float = 0.0  # V below the peak_abs_U limit
    mu_required: float | str | None = None  # "mu" (each case's ground.mu), a number, or None
    time_above_mu: float | None = None  # s: the longest a case may need more than its ground.mu
    on_draws: float = 1.0  # the share of plant draws whose cases must meet every constraint (1: all)
    period_margin: float | None = None  # the local period bound >= this times the control period
    delay_margin: int | None = None  # whole periods of delay the linearised loop tolerates at that period

    def names(self) -> tuple[str, ...]:
        out = []
        if self.peak_abs_U is not None:
            out.append("peak_abs_U")
        if self.mu_required is not None:
            out.append("mu_required")
        if self.time_above_mu is not None:
            out.append("time_above_mu")
        if not self.diverged:
            out.append("diverged")
        if self.settled_by is not None:
            out += ["settled_by", "unsettled"]  # seconds late among the settled; cases never settled
        if self.period_margin is not None:
            out.append("period_margin")
        if self.delay_margin is not None:
            out.append("delay_margin")
        return tuple(out)


@dataclass(frozen=True)
class TuneSpec:
    source: str
    base: Any
    cases: tuple[Case, ...]
    search: tuple[Search, ...]
    minimize: tuple[str, ...]
    aggregate: str
    level: float
    constraints: Constraints
    trials: int
    batch: int
    seed: int
    sampler: str
    baseline: bool
    mujoco: bool
    digest: str
    startup: int = 20  # random trials before TPE models (from the spec file's trials; --trials keeps it)
    polish: int = 0  # Nelder-Mead evaluations after the search (0: none)
    period: float = 0.0  # the sampled controller's period of the verification (0: not run)

    def margin_period(self) -> float:
        """The control period period_margin and delay_margin relate to: [tune] period, else the
        cases' own (the first sampled case's; each case uses its own when it has one)."""
        return self.period or next(
            (c.scenario.controller.period for c in self.cases if c.scenario.controller.period), 0.0
        )

    def plant_draws(self) -> tuple[int, ...]:
        """The [cases.uncertainty] draws the cases run on (empty: the base's plant only)."""
        return tuple(sorted({c.draw for c in self.cases if c.draw is not None}))

    def draws_kept(self) -> int:
        """How many plant draws must meet every constraint: ceil(on_draws n) of the n."""
        return math.ceil(self.constraints.on_draws * len(self.plant_draws()) - 1e-9)

    def with_cases(self, change: Any) -> TuneSpec:
        """This spec with change(scenario) applied to every case's scenario (labels, draws kept)."""
        return replace(self, cases=tuple(replace(c, scenario=change(c.scenario)) for c in self.cases))

    def candidate(self, params: dict[str, Any], base: Any | None = None) -> Any:
        """base (the spec's base by default) with the searched fields set to params."""
        return apply(base or self.base, {s.field: params[s.name] for s in self.search}, f"{self.source} candidate")

    def base_params(self) -> dict[str, Any]:
        """The base scenario's values of the searched fields (Table 3's gains for the paper base)."""
        out = {}
        for s in self.search:
            v = s.field.base_value(self.base)
            out[s.name] = v[0] if isinstance(v, tuple) else v
        return out

    def base_in_bounds(self) -> bool:
        """The base's values can be a trial: every searched field is one number within its bounds
        (a pair field counts when both channels are equal)."""
        for s in self.search:
            v = s.field.base_value(self.base)
            if isinstance(v, tuple) and len(set(v)) != 1:
                return False
            x = v[0] if isinstance(v, tuple) else v
            if not s.low <= x <= s.high:
                return False
        return True


def _table(where: str, data: dict[str, Any], name: str, known: set[str]) -> dict[str, Any]:
    t = data.get(name, {})
    if not isinstance(t, dict):
        raise ScenarioError(f"{where}: [{name}] must be a table")
    unknown = set(t) - known
    if unknown:
        raise ScenarioError(
            f"{where} [{name}]: unknown key(s) {', '.join(sorted(unknown))} (known: {', '.join(sorted(known))})"
        )
    return t


def _int(where: str, v: Any, lo: int, hi: int | None = None) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or v < lo or (hi is not None and v > hi):
        rng = f">= {lo}" if hi is None else f"in {lo}..{hi}"
        raise ScenarioError(f"{where}: expected an integer {rng}, got {v!r}")
    return v


def _float(where: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ScenarioError(f"{where}: expected a finite number, got {v!r}")
    return float(v)


def _search(where: str, table: Any, base: Any) -> tuple[Search, ...]:
    if not isinstance(table, dict) or not table:
        raise ScenarioError(f'{where}: [search] must name at least one field, e.g. [search."gains.k3"]')
    out = []
    for name, spec in table.items():
        at = f'{where} [search] "{name}"'
        f = parse_field(f"{where} [search]", name, base)
        if f.name in UNSEARCHABLE:
            raise ScenarioError(f"{at}: {UNSEARCHABLE[f.name]}")
        if not isinstance(spec, dict):
            raise ScenarioError(f"{at}: expected a table {{ low = ..., high = ..., log = false }}")
        extra = set(spec) - {"low", "high", "log"}
        if extra or not {"low", "high"} <= set(spec):
            raise ScenarioError(f"{at}: expected the keys low, high and optionally log, got {', '.join(sorted(spec))}")
        low, high = _float(f"{at}.low", spec["low"]), _float(f"{at}.high", spec["high"])
        log = spec.get("log", False)
        if not isinstance(log, bool):
            raise ScenarioError(f"{at}.log: true or false, got {log!r}")
        if not low < high:
            raise ScenarioError(f"{at}: needs low < high, got [{low:g}, {high:g}]")
        if log and low <= 0:
            raise ScenarioError(f"{at}: log = true needs low > 0, got {low:g}")
        e = entry(f.section, f.key)
        integer = e["type"] == "int"
        if integer and not (low.is_integer() and high.is_integer()):
            raise ScenarioError(f"{at}: {name} is an integer field; low and high must be whole numbers")
        if integer and max(abs(low), abs(high)) > MAX_INTEGER:  # the trials table stores int64
            raise ScenarioError(f"{at}: {name} is an integer field; low and high must be within +-2^53, got "
                                f"[{low:g}, {high:g}]")  # fmt: skip
        for bound, v in (("low", low), ("high", high)):
            value = int(v) if integer else v
            try:  # the parameter table's allowed range: for gains, the signs derive/ assumes for V' <= 0
                apply(base, {f: value}, at)
            except ScenarioError as exc:
                why = " (derive/ assumes it for the Lyapunov decrease)" if f.section in ("gains",) else ""
                raise ScenarioError(f"{at}: {bound} = {v:g} is outside the allowed range{why}: {exc}") from None
        out.append(Search(f, low, high, log, integer))
    names = [s.field for s in out]
    for i, a in enumerate(names):
        for b in names[i + 1 :]:
            if (a.section, a.key) == (b.section, b.key) and (a.index is None or b.index is None or a.index == b.index):
                raise ScenarioError(f'{where} [search]: "{a.name}" and "{b.name}" set the same value; keep one')
    return tuple(out)


def _starts(where: str, v: Any, base: Any) -> list[tuple[str, tuple[float, ...]]]:
    if v is None:
        return [("", tuple(base.initial.q))]
    if isinstance(v, str):
        if v not in NAMED_STARTS:
            raise ScenarioError(f"{where}: unknown start set {v!r} (known: {', '.join(NAMED_STARTS)})")
        v = [list(q) for q in NAMED_STARTS[v]]
    if not isinstance(v, list) or not v:
        raise ScenarioError(f'{where}: expected a non-empty list of [x, y, theta] or "paper-76"')
    out = []
    for i, q in enumerate(v):
        if not isinstance(q, list) or len(q) != 3:
            raise ScenarioError(f"{where}[{i}]: expected [x, y, theta], got {q!r}")
        q = tuple(_float(f"{where}[{i}]", x) for x in q)
        out.append(("q0 [" + ", ".join(f"{x:.3g}" for x in q) + "]", q))
    return out


def _references(where: str, v: Any, root: Path) -> list[tuple[str, dict | None]]:
    if v is None:
        return [("", None)]
    if not isinstance(v, list) or not v:
        raise ScenarioError(f"{where}: expected a non-empty list of [reference] tables")
    out = []
    for i, ref in enumerate(v):
        if not isinstance(ref, dict) or "shape" not in ref:
            raise ScenarioError(f'{where}[{i}]: expected a table with a shape, e.g. {{ shape = "circle" }}')
        holder = {"reference": dict(ref)}
        resolve_path_key(holder, root, f"{where}[{i}]")  # relative to the spec file
        ref = holder["reference"]
        out.append((f"ref {ref['shape']}", ref))
    labels = [label for label, _ in out]
    return [(f"{label} #{i}" if labels.count(label) > 1 else label, ref) for i, (label, ref) in enumerate(out)]


def _scalings(where: str, v: Any) -> list[tuple[str, float | None]]:
    if v is None:
        return [("", None)]
    if not isinstance(v, list) or not v:
        raise ScenarioError(f"{where}: expected a non-empty list of scalings, e.g. [0.0, 1.0]")
    return [(f"dist x{_float(f'{where}[{i}]', s):g}", float(s)) for i, s in enumerate(v)]


def _uncertainty(where: str, u: Any, base: Any) -> list[tuple[str, int | None, dict[Field, float]]]:
    if u is None:
        return [("", None, {})]
    if not isinstance(u, dict):
        raise ScenarioError(f"{where}: must be a table (samples, seed, fields)")
    known = {"samples", "seed", "fields", "design", "nominal"}
    extra = set(u) - known
    if extra:
        raise ScenarioError(f"{where}: unknown key(s) {', '.join(sorted(extra))} (known: {', '.join(sorted(known))})")
    n = _int(f"{where}.samples", u.get("samples"), 1)
    seed = _int(f"{where}.seed", u.get("seed", 0), 0, 2**63 - 1)
    nominal = u.get("nominal", False)
    if not isinstance(nominal, bool):
        raise ScenarioError(f"{where}.nominal: true (also run the base's plant) or false, got {nominal!r}")
    draws = seeded_draws(
        where, u.get("fields"), n, seed, base, ("robot", "motor", "disturbance"), u.get("design", "random")
    )
    return [("nominal", None, {})] * nominal + [(f"draw {k}", k, draw) for k, draw in enumerate(draws)]


def _cases(where: str, data: dict[str, Any], base: Any, root: Path) -> tuple[Case, ...]:
    c = _table(where, data, "cases", {"starts", "references", "disturbance", "uncertainty"})
    if "cases" in data and not c:
        raise ScenarioError(f"{where}: [cases] is empty; name starts, references, disturbance or uncertainty")
    dims: list[list[tuple[Any, ...]]] = [
        _starts(f"{where} [cases] starts", c.get("starts"), base),
        _references(f"{where} [cases] references", c.get("references"), root),
        _scalings(f"{where} [cases] disturbance", c.get("disturbance")),
        _uncertainty(f"{where} [cases.uncertainty]", c.get("uncertainty"), base),
    ]
    out = []
    for (ls, q), (lr, ref), (ld, scale), (lu, k, draw) in itertools.product(*dims):
        label = ", ".join(x for x in (ls, lr, ld, lu) if x) or "base"
        at = f"{where} [cases] {label}"
        sc = with_changes(base, {"initial": {"q": q}}, origin=at)
        if ref is not None:
            sc = replace(sc, reference=type(base.reference)())  # a new shape starts from the defaults
            sc = with_changes(sc, {"reference": ref}, origin=at)
        if scale is not None:
            sc = undisturbed(sc, scale)
        if draw:
            sc = apply(sc, draw, at)
        out.append(Case(label, sc, k))
    return tuple(out)


def _objective(where: str, data: dict[str, Any]) -> tuple[tuple[str, ...], str, float]:
    if "objective" not in data:
        raise ScenarioError(f'{where}: needs an [objective] table, e.g. minimize = ["e1"]')
    o = _table(where, data, "objective", {"minimize", "aggregate", "level"})
    m = o.get("minimize")
    if isinstance(m, str):
        m = [m]
    if not isinstance(m, list) or not 1 <= len(m) <= 2 or len(set(map(str, m))) != len(m):
        raise ScenarioError(f"{where} [objective] minimize: one or two distinct names of {', '.join(METRICS)}")
    for name in m:
        if name not in METRICS:
            raise ScenarioError(f"{where} [objective] minimize: {name!r} names nothing (known: {', '.join(METRICS)})")
    agg = o.get("aggregate", "mean")
    if agg not in AGGREGATES:
        raise ScenarioError(f"{where} [objective] aggregate: one of {', '.join(AGGREGATES)}, got {agg!r}")
    level = o.get("level", 0.8)
    if "level" in o and agg != "cvar":
        raise ScenarioError(f"{where} [objective] level: applies to aggregate = 'cvar' only")
    level = _float(f"{where} [objective] level", level)
    if not 0 <= level < 1:
        raise ScenarioError(f"{where} [objective] level: must be in [0, 1), got {level:g}")
    return tuple(m), agg, level


def _constraints(where: str, data: dict[str, Any], base: Any) -> Constraints:
    c = _table(
        where,
        data,
        "constraints",
        {
            "peak_abs_U",
            "margin",
            "mu_required",
            "time_above_mu",
            "diverged",
            "settled_by",
            "saturation",
            "on_draws",
            "period_margin",
            "delay_margin",
        },
    )
    peak = c.get("peak_abs_U")
    if peak is not None and peak != "U_max":
        peak = _float(f"{where} [constraints] peak_abs_U", peak)
        if peak <= 0:
            raise ScenarioError(f'{where} [constraints] peak_abs_U: must be > 0 V or "U_max", got {peak:g}')
    elif isinstance(c.get("peak_abs_U"), str) and peak != "U_max":
        raise ScenarioError(f'{where} [constraints] peak_abs_U: a number in V or "U_max"')
    div = c.get("diverged", False)
    if not isinstance(div, bool):
        raise ScenarioError(f"{where} [constraints] diverged: true (allowed) or false (refused), got {div!r}")
    settled = _time_within(where, c, "settled_by", base.simulation.T)
    margin = _float(f"{where} [constraints] margin", c.get("margin", 0.0))
    if "margin" in c and peak is None:
        raise ScenarioError(f"{where} [constraints] margin: applies to a peak_abs_U limit; set peak_abs_U too")
    if margin < 0 or (isinstance(peak, float) and margin >= peak):
        raise ScenarioError(f"{where} [constraints] margin: must be >= 0 V and below the limit, got {margin:g}")
    mu = c.get("mu_required")
    if isinstance(mu, str):
        if mu != "mu":
            raise ScenarioError(f'{where} [constraints] mu_required: a number or "mu" (each case\'s ground.mu)')
    elif mu is not None:
        mu = _float(f"{where} [constraints] mu_required", mu)
        if mu <= 0:
            raise ScenarioError(f'{where} [constraints] mu_required: must be > 0 or "mu", got {mu:g}')
    slip = _time_within(where, c, "time_above_mu", base.simulation.T)
    share = _float(f"{where} [constraints] on_draws", c.get("on_draws", 1.0))
    if not 0 < share <= 1:
        raise ScenarioError(f"{where} [constraints] on_draws: a share in (0, 1], got {share:g}")
    pm = c.get("period_margin")
    if pm is not None:
        pm = _float(f"{where} [constraints] period_margin", pm)
        if pm < 1:
            raise ScenarioError(
                f"{where} [constraints] period_margin: the period bound's multiple of the control period, >= 1, got {pm:g}"
            )
    dm = c.get("delay_margin")
    if dm is not None and (isinstance(dm, bool) or not isinstance(dm, int) or dm < 0):
        raise ScenarioError(f"{where} [constraints] delay_margin: whole periods of delay, >= 0, got {dm!r}")
    return Constraints(peak, div, settled, margin, mu, slip, share, pm, dm)


def _check_margins(where: str, constraints: Constraints, cases: tuple[Case, ...], period: float) -> None:
    """period_margin, delay_margin: a control period to relate to, and cases the analysis describes."""
    from wmrsab.analysis import applicable

    for key in ("period_margin", "delay_margin"):
        if getattr(constraints, key) is None:
            continue
        for c in cases:
            if not (c.scenario.controller.period or period):
                raise ScenarioError(
                    f"{where} [constraints] {key}: needs a control period: set [tune] period (or the cases' "
                    "controller.period)"
                )
            try:
                applicable(c.scenario)
            except ScenarioError as exc:
                raise ScenarioError(f"{where} [constraints] {key} (case {c.label}): {exc}") from None


def _time_within(where: str, c: dict[str, Any], key: str, T: float) -> float | None:
    """[constraints] key as a time in [0, T] s, or None when it is not set."""
    v = c.get(key)
    if v is None:
        return None
    v = _float(f"{where} [constraints] {key}", v)
    if not 0 <= v <= T:
        raise ScenarioError(f"{where} [constraints] {key}: must be within [0, T = {T:g}] s, got {v:g}")
    return v


def from_dict(data: dict[str, Any], where: str, root: Path | None = None) -> TuneSpec:
    root = root or Path(".")
    unknown = set(data) - {"base", "cases", "search", "objective", "constraints", "tune"}
    if unknown:
        raise ScenarioError(
            f"{where}: unknown table(s) {', '.join(sorted(unknown))} "
            "(known: base, cases, search, objective, constraints, tune)"
        )
    if not isinstance(data.get("base", {}), dict):
        raise ScenarioError(f'{where}: [base] must be a table (a scenario = "file.toml" and/or sections)')
    base_tab = dict(data.get("base", {}))
    path = base_tab.pop("scenario", None)
    if path is not None and (not isinstance(path, str) or not path.strip()):
        raise ScenarioError(f"{where} [base]: scenario must be the path of a scenario file, got {path!r}")
    base_tab = {k: (dict(v) if isinstance(v, dict) else v) for k, v in base_tab.items()}
    resolve_path_key(base_tab, root, f"{where} [base]")  # relative to the spec file
    base = load(root / path) if path else Scenario()
    base = with_changes(base, base_tab, origin=f"{where} [base]")
    con = data.get("constraints", {})
    if isinstance(con, dict) and "saturation" in con:  # the cases are built from the base: set it there
        sat = con["saturation"]
        if not isinstance(sat, bool):
            raise ScenarioError(f"{where} [constraints] saturation: true or false, got {sat!r}")
        base = with_changes(base, {"simulation": {"saturation": sat}}, origin=f"{where} [constraints]")
    search = _search(where, data.get("search"), base)
    cases = _cases(where, data, base, root)
    _check_periods(where, cases)
    minimize, agg, level = _objective(where, data)
    constraints = _constraints(where, data, base)
    if constraints.on_draws < 1 and all(c.draw is None for c in cases):
        raise ScenarioError(f"{where} [constraints] on_draws: a share of the plant draws; add [cases.uncertainty]")
    t = _table(where, data, "tune", {"trials", "batch", "seed", "sampler", "baseline", "mujoco", "polish", "period"})
    period = _verify_period(where, t.get("period", 0.0), cases)
    _check_margins(where, constraints, cases, period)
    trials = _int(f"{where} [tune] trials", t.get("trials", 100), 1)
    sampler_named = t.get("sampler", "cmaes" if len(minimize) == 1 else "tpe")
    # CMA-ES then a quarter as many polish evaluations: what wins at equal budget (docs/benchmark.md)
    polish_default = trials // 4 if sampler_named == "cmaes" and len(minimize) == 1 else 0
    polish = _int(f"{where} [tune] polish", t.get("polish", polish_default), 0, 100_000)
    if polish and len(minimize) != 1:
        raise ScenarioError(f"{where} [tune] polish: polishes one objective; the spec minimises two")
    batch = _int(f"{where} [tune] batch", t.get("batch", 24), 1, 10_000)
    seed = _int(f"{where} [tune] seed", t.get("seed", 0), 0, 2**31 - 1)
    sampler = t.get("sampler", "cmaes" if len(minimize) == 1 else "tpe")
    if sampler not in SAMPLERS:
        raise ScenarioError(f"{where} [tune] sampler: one of {', '.join(SAMPLERS)}, got {sampler!r}")
    if sampler == "cmaes" and len(minimize) > 1:
        raise ScenarioError(f'{where} [tune] sampler: "cmaes" minimises one objective; use "tpe" for two')
    baseline = t.get("baseline", True)
    if not isinstance(baseline, bool):
        raise ScenarioError(f"{where} [tune] baseline: true or false, got {baseline!r}")
    mujoco = t.get("mujoco", True)
    if not isinstance(mujoco, bool):
        raise ScenarioError(f"{where} [tune] mujoco: true or false, got {mujoco!r}")
    check_budget(where, trials, len(cases))
    canon = json.dumps(
        {
            "cases": [[c.label, c.scenario.to_dict()] for c in cases],
            "search": [[s.name, s.low, s.high, s.log, s.integer] for s in search],
            "objective": [minimize, agg, level],
            "constraints": [constraints.peak_abs_U, constraints.diverged, constraints.settled_by]
            + (
                [constraints.margin, constraints.mu_required, constraints.time_above_mu]
                if constraints.margin or constraints.mu_required or constraints.time_above_mu is not None
                else []
            )
            + ([constraints.on_draws] if constraints.on_draws < 1 else [])  # older specs keep their digest
            + (
                [constraints.period_margin, constraints.delay_margin]
                if constraints.period_margin is not None or constraints.delay_margin is not None
                else []
            ),
            "tune": [batch, seed, sampler],
        },
        sort_keys=True,
        default=list,
    )
    digest = hashlib.sha256(canon.encode()).hexdigest()[:16]
    return TuneSpec(
        where,
        base,
        cases,
        search,
        minimize,
        agg,
        level,
        constraints,
        trials,
        batch,
        seed,
        sampler,
        baseline,
        mujoco,
        digest,
        min(20, max(5, trials // 10)),
        polish,
        period,
    )


def _check_periods(where: str, cases: tuple[Case, ...]) -> None:
    """A sampled case's period fits the rest of its scenario (it divides the output sample, ...),
    checked here and named by the spec and case: the first trial found it, naming no file."""
    from wmrsab.sampled import check_sampled

    for c in cases:
        if c.scenario.controller.period > 0:
            try:
                check_sampled(c.scenario)
            except ScenarioError as exc:
                raise ScenarioError(f"{where} (case {c.label}): {exc}") from None


def _verify_period(where: str, value: Any, cases: tuple[Case, ...]) -> float:
    """[tune] period: a control period every case accepts (within T, the adaptive integrator, ...)."""
    from wmrsab.sampled import check_sampled
    from wmrsab.scenario import with_changes

    name = f"{where} [tune] period"
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
        raise ScenarioError(f"{name}: a control period in s (>= 0; 0: no sampled verification), got {value!r}")
    if value == 0:
        return 0.0
    for c in cases:
        if c.scenario.controller.period > 0:
            raise ScenarioError(
                f"{name}: case {c.label} already runs the sampled controller (controller.period = "
                f"{c.scenario.controller.period:g} s): its trials are the sampled loop; leave [tune] period out"
            )
        try:
            check_sampled(with_changes(c.scenario, {"controller": {"period": float(value)}}))
        except ScenarioError as exc:
            raise ScenarioError(f"{name} = {value:g} (case {c.label}): {exc}") from None
    return float(value)


def check_budget(where: str, trials: int, cases: int) -> None:
    import os

    if trials * cases > MAX_CASE_RUNS and os.environ.get("WMRSAB_ALLOW_LARGE") != "1":
        raise ScenarioError(
            f"{where}: {trials} trials x {cases} cases = {trials * cases:.3g} runs exceed the limit of "
            f"{MAX_CASE_RUNS:.3g} (set WMRSAB_ALLOW_LARGE=1 to run it anyway)"
        )


def load_spec(path: str | Path) -> TuneSpec:
    """Read a tune spec (the module's docstring shows every table; docs/tuning.md explains them).

    Args:
        path: the spec's TOML file; a base scenario it names is read relative to it.

    Returns:
        The `TuneSpec`: its cases (starts x references x disturbances x plant draws), the searched
        fields, objective, constraints and budget, every value checked.

    Raises:
        ScenarioError: an unknown table or field, a bound outside the parameter table's range, an
            empty case set, an objective or constraint that names nothing: one line naming the field.

    Example:
        >>> spec = load_spec("examples/tune-actuator-limit.toml")
        >>> len(spec.cases), spec.sampler
        (30, 'cmaes')
    """
    path = Path(path)
    return from_dict(read_toml(path, "tune spec"), str(path), path.parent)
