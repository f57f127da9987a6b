"""Scenarios: frozen, validated, readable from TOML, built from the parameter table.

Every section, key, default, unit and bound comes from `generated/model.json` (declared once in
`derive/parameters.py`; the list is `generated/PARAMETERS.md`). A TOML file needs only the keys it
changes. A value that is malformed, unknown, non-finite or out of its bounds is one ScenarioError
line naming `section.key`.
"""

from __future__ import annotations

import math
import sys
import tomllib
from collections.abc import Container
from dataclasses import asdict, field, fields, make_dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

from wmrsab._runtime.generated import model_json
from wmrsab.errors import ScenarioError

Triple = tuple[float, float, float]


def entries() -> list[dict[str, Any]]:
    """The parameter table: one dict per scenario key or computed input (see PARAMETERS.md)."""
    return model_json()["parameters"]


def entry(section: str, key: str) -> dict[str, Any]:
    for e in entries():
        if e["section"] == section and e["key"] == key:
            return e
    raise KeyError(f"{section}.{key}")


def _default(e: dict[str, Any]) -> Any:
    d = e["default"]
    if isinstance(d, list):
        return tuple(tuple(x) if isinstance(x, list) else x for x in d)
    return d


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _check_number(name: str, e: dict[str, Any], v: Any) -> float | int:
    if not _is_number(v):
        raise ScenarioError(f"{name}: expected a number, got {v!r}")
    try:
        x = float(v)
    except OverflowError:
        raise ScenarioError(f"{name}: must be finite, got a {len(str(v))}-digit integer") from None
    if not math.isfinite(x):
        raise ScenarioError(f"{name}: must be finite, got {v}")
    if x != 0 and abs(x) < sys.float_info.min:
        # a subnormal: the compiled code flushes it to 0 (FTZ/DAZ), so it would not be the value set
        raise ScenarioError(f"{name}: {v} is subnormal (below {sys.float_info.min:.3g}); use 0 or a normal number")
    domain = e.get("domain", "real")
    if domain == "positive" and x <= 0:
        raise ScenarioError(f"{name}: must be > 0, got {v}")
    if domain == "nonnegative" and x < 0:
        raise ScenarioError(f"{name}: must be >= 0, got {v}")
    if domain == "negative" and x >= 0:
        raise ScenarioError(f"{name}: must be < 0, got {v}")
    if e.get("maximum") is not None and x > e["maximum"]:
        raise ScenarioError(f"{name}: must be <= {e['maximum']:g}, got {v}")
    if e["type"] == "int":
        if not isinstance(v, int):
            raise ScenarioError(f"{name}: expected an integer, got {v!r}")
        return v
    return x


def check_value(section: str, e: dict[str, Any], v: Any) -> Any:
    """The validated value of one key (vectors as tuples), or a ScenarioError naming it."""
    name = f"{section}.{e['key']}"
    kind, shape = e["type"], e["shape"]
    if kind == "bool":
        if not isinstance(v, bool):
            raise ScenarioError(f"{name}: true or false, got {v!r}")
        return v
    if kind == "choice":
        if not isinstance(v, str) or v not in e["choices"]:
            raise ScenarioError(f"{name}: one of {', '.join(repr(c) for c in e['choices'])}, got {v!r}")
        return v
    if kind == "string":
        if not isinstance(v, str):
            raise ScenarioError(f"{name}: expected a string, got {v!r}")
        return v
    if kind == "points":
        if not isinstance(v, (list, tuple)) or not all(isinstance(p, (list, tuple)) and len(p) == 2 for p in v):
            raise ScenarioError(f"{name}: expected a list of [x, y] points, got {v!r}")
        return tuple(tuple(_check_number(f"{name}[{i}]", e, x) for x in p) for i, p in enumerate(v))
    if shape == 1:
        if isinstance(v, (list, tuple)):
            raise ScenarioError(f"{name}: expected one number, got a list")
        return _check_number(name, e, v)
    if _is_number(v) and e.get("broadcast", False):
        v = (v,) * shape
    if not isinstance(v, (list, tuple)) or len(v) != shape:
        what = f"a number or a list of {shape}" if e.get("broadcast", False) else f"a list of {shape} numbers"
        raise ScenarioError(f"{name}: expected {what}, got {v!r}")
    return tuple(_check_number(f"{name}[{i}]", e, x) for i, x in enumerate(v))


def _whole(ratio: float) -> bool:
    return math.isfinite(ratio) and abs(ratio - round(ratio)) <= 1e-9 * max(ratio, 1.0)


# the step settings of each integrator
STEP_KEYS = {
    "adaptive": ("h_max", "levels", "rtol", "atol", "index_tol", "current_tol"),
    "fixed": ("h", "h_start", "t_start", "refine_on_divergence"),
}


def _check_simulation(sim: Any) -> None:
    """The integrator's own consistency: whole numbers of steps per output sample, of samples per
    horizon (the indices integrate over exactly [0, T]), and at least one sample after t = 0."""
    if sim.sample > sim.T or not _whole(sim.T / sim.sample):
        raise ScenarioError(
            f"simulation.T: must be a whole multiple of simulation.sample = {sim.sample:g} s, got T = {sim.T:g} s "
            "(the indices (77)-(80) integrate over exactly [0, T])"
        )
    own = STEP_KEYS[sim.integrator]
    other = {key: name for name, keys in STEP_KEYS.items() if name != sim.integrator for key in keys}
    for e in entries():  # the other integrator's keys, set: refused, not ignored
        key = e["key"]
        if e["section"] == "simulation" and key in other and getattr(sim, key) != _default(e):
            raise ScenarioError(
                f"simulation.{key}: applies to integrator = '{other[key]}' only, and integrator = "
                f"'{sim.integrator}' (set integrator = '{other[key]}', or use {', '.join(own)})"
            )
    for name in ("h_max",) if sim.integrator == "adaptive" else ("h", "h_start"):
        step = getattr(sim, name)
        if step > sim.sample:
            raise ScenarioError(f"simulation.{name}: must be <= simulation.sample = {sim.sample:g} s, got {step:g} s")
        ratio = sim.sample / step
        if not _whole(ratio):
            raise ScenarioError(f"simulation.sample: must be a whole multiple of simulation.{name}")
    smallest = sim.h_max / 2**sim.levels if sim.integrator == "adaptive" else min(sim.h, sim.h_start)
    if smallest <= TIME_RESOLUTION * sim.T:
        which = "h_max / 2^levels" if sim.integrator == "adaptive" else "h"
        raise ScenarioError(
            f"simulation.{'h_max' if sim.integrator == 'adaptive' else 'h'}: the smallest step {which} = {smallest:.3g} s "
            f"cannot advance t in double precision up to T = {sim.T:g} s (needs > {TIME_RESOLUTION * sim.T:.3g} s)"
        )
    if sim.integrator == "adaptive":
        _check_tolerances(sim)
    if sim.integrator == "fixed" and sim.t_start > 0:
        ratio = sim.t_start / sim.sample
        if abs(ratio - round(ratio)) > 1e-9 * max(ratio, 1):
            raise ScenarioError("simulation.t_start: must be a whole multiple of simulation.sample")


TIME_RESOLUTION = 1e-12  # a step below T times this adds nothing to t near T (double precision)
FINEST_RTOL = 1e-13  # no double-precision step meets a relative tolerance below this


def _check_tolerances(sim: Any) -> None:
    """Tolerances the error control can meet in double precision, and none that the scales
    index_tol and current_tol turn into a subnormal (which the compiled code flushes to 0)."""
    if sim.rtol < FINEST_RTOL:
        raise ScenarioError(
            f"simulation.rtol: must be >= {FINEST_RTOL:g} (double precision cannot meet a finer one), got {sim.rtol:g}"
        )
    for scale in ("index_tol", "current_tol"):
        for tol in ("rtol", "atol"):
            product = getattr(sim, tol) * getattr(sim, scale)
            if product < 1e-300:
                raise ScenarioError(
                    f"simulation.{scale}: {tol} x {scale} = {product:.3g} is below 1e-300 (flushed to 0 in the compiled code)"
                )


def _check_asgrc(g: Any) -> None:
    if min(g.theta_hat0) <= 0 or g.gamma0 <= g.beta:
        raise ScenarioError("asgrc.theta_hat0 / gamma0: (93) needs theta_hat_j(0) > 0 and gamma(0) > beta")


def _check_reference(ref: Any) -> None:
    """A key that the chosen shape does not read, set to a non-default value, is refused."""
    for e in entries():
        unused = e["section"] == "reference" and e.get("shapes") and ref.shape not in e["shapes"]
        if unused and getattr(ref, e["key"]) != _default(e):
            keys = [x["key"] for x in entries() if x["section"] == "reference" and ref.shape in x.get("shapes", ())]
            raise ScenarioError(f"reference.{e['key']}: not a key of shape {ref.shape!r} (its keys: {', '.join(keys)})")


CROSS_CHECKS = {"simulation": _check_simulation, "asgrc": _check_asgrc, "reference": _check_reference}


def _section_class(section: str) -> type:
    own = [e for e in entries() if e["section"] == section]

    def post_init(self) -> None:
        for e in own:
            object.__setattr__(self, e["key"], check_value(section, e, getattr(self, e["key"])))
        if section in CROSS_CHECKS:
            CROSS_CHECKS[section](self)

    doc = f"[{section}]: " + "; ".join(f"{e['key']} ({e['unit']}): {e['meaning']}" for e in own)
    cls = make_dataclass(
        section.capitalize(),
        [(e["key"], Any, field(default=_default(e))) for e in own],
        frozen=True,
        namespace={"__post_init__": post_init, "__doc__": doc},
    )
    cls.__module__ = __name__
    return cls


SECTION_NAMES: tuple[str, ...] = tuple(dict.fromkeys(e["section"] for e in entries() if e["section"]))
_SECTION_TYPES: dict[str, type] = {name: _section_class(name) for name in SECTION_NAMES}
COMPARISON_SECTIONS = ("asmdac", "asgrc")  # read by `wmrsab compare` only


def _to_dict(self) -> dict[str, Any]:
    return asdict(self)


if TYPE_CHECKING:

    class Scenario:
        """What a type checker sees: the sections are built at import from the parameter table."""

        __dataclass_fields__: ClassVar[dict[str, Any]]

        def __init__(self, **sections: Any) -> None: ...
        def __getattr__(self, section: str) -> Any: ...
        def to_dict(self) -> dict[str, Any]: ...

else:
    Scenario = make_dataclass(
        "Scenario",
        [(name, cls, field(default_factory=cls)) for name, cls in _SECTION_TYPES.items()],
        frozen=True,
        namespace={"to_dict": _to_dict, "__doc__": "One run: every section of the parameter table."},
    )
    Scenario.__module__ = __name__
SECTIONS = {f.name: f.type for f in fields(Scenario)}  # type: ignore[arg-type]
globals().update({cls.__name__: cls for cls in _SECTION_TYPES.values()})  # Robot, Motor, Gains, ...


def with_changes(base: Any, changes: dict[str, dict[str, Any]], origin: str = "") -> Any:
    """A copy of base with the given {section: {key: value}} applied; unknown names are refused."""
    where = f"{origin}: " if origin else ""
    sections = {}
    if not isinstance(changes, dict):
        raise ScenarioError(f"{where}expected a table of sections")
    for section, values in changes.items():
        if section not in _SECTION_TYPES:
            raise ScenarioError(f"{where}unknown section [{section}] (known: {', '.join(_SECTION_TYPES)})")
        if not isinstance(values, dict):
            raise ScenarioError(f"{where}[{section}] must be a table")
        known = {f.name for f in fields(_SECTION_TYPES[section])}
        for key in values:
            if key not in known:
                raise ScenarioError(f"{where}unknown key {section}.{key} (known: {', '.join(sorted(known))})")
        try:
            sections[section] = replace(getattr(base, section), **values)
        except ScenarioError as exc:
            raise ScenarioError(f"{where}{exc}") from None
        except (TypeError, ValueError, OverflowError) as exc:
            raise ScenarioError(f"{where}[{section}]: {exc}") from None
    return replace(base, **sections)


def read_toml(path: Path, what: str) -> dict[str, Any]:
    """A TOML file as a dict; a missing file or a syntax error is one ScenarioError line."""
    try:
        found = path.is_file()
    except OSError as exc:  # a name over the system's limit, a symlink loop
        raise ScenarioError(f"{str(path)[:80]}...: {exc.strerror or exc}") from None
    if not found:
        raise ScenarioError(f"{path}: no such {what}")
    try:
        return tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: TOML syntax error: {exc}") from None
    except UnicodeDecodeError:
        raise ScenarioError(f"{path}: not a UTF-8 text file") from None
    except RecursionError:
        raise ScenarioError(f"{path}: nested too deeply to be a {what}") from None
    except OSError as exc:
        raise ScenarioError(f"{path}: unreadable ({exc.strerror})") from None


# Work a single run may ask for before it starts; WMRSAB_ALLOW_LARGE=1 (or --allow-large) lifts it.
MAX_STEPS = 50_000_000
MAX_SAMPLE_BYTES = 2 * 1024**3


def check_size(sc: Any, n_values: int) -> None:
    """Refuse, before anything runs, a run whose steps or stored samples exceed the stated limits."""
    import os

    if os.environ.get("WMRSAB_ALLOW_LARGE") == "1":
        return
    sim = sc.simulation
    t_start = min(sim.t_start, sim.T)
    # adaptive: the fewest steps it may take (error control decides the rest)
    steps = sim.T / sim.h_max if sim.integrator == "adaptive" else t_start / sim.h_start + (sim.T - t_start) / sim.h
    samples = sim.T / sim.sample + 1
    if not steps <= MAX_STEPS:
        raise ScenarioError(
            f"simulation.h: {steps:.3g} integration steps over T = {sim.T:g} s exceed the limit of {MAX_STEPS:.3g} "
            "(set WMRSAB_ALLOW_LARGE=1 or pass --allow-large to run it anyway)"
        )
    size = samples * n_values * 8
    if not size <= MAX_SAMPLE_BYTES:
        raise ScenarioError(
            f"simulation.sample: {samples:.3g} samples of the series need {size / 1024**3:.3g} GiB, over the limit of "
            f"{MAX_SAMPLE_BYTES / 1024**3:g} GiB (raise simulation.sample, or set WMRSAB_ALLOW_LARGE=1)"
        )


def load(path: str | Path, base: Any = None) -> Any:
    """Read a scenario TOML file (only the keys it changes)."""
    path = Path(path)
    data = read_toml(path, "scenario file")
    resolve_path_key(data, path.parent, str(path))  # relative to the scenario file
    return with_changes(base or Scenario(), data, origin=str(path))


def resolve_path_key(data: Any, root: Path, origin: str) -> None:
    """A relative [reference] path of a TOML table, made absolute against root (the folder of the
    file that names it), in place; an unresolvable one (a symlink loop) is one ScenarioError line."""
    ref = data.get("reference") if isinstance(data, dict) else None
    if isinstance(ref, dict) and isinstance(ref.get("path"), str) and ref["path"]:
        try:
            ref["path"] = str((root / ref["path"]).resolve())
        except (OSError, RuntimeError) as exc:  # RuntimeError: a symlink loop (Python 3.11)
            raise ScenarioError(f"{origin}: reference.path: {ref['path']}: {exc}") from None


def non_default(sc: Any, sections: tuple[str, ...]) -> list[tuple[str, Any]]:
    """(section.key, value) of every key of these sections that differs from its default."""
    out = []
    for e in entries():
        if e["section"] in sections:
            value = getattr(getattr(sc, e["section"]), e["key"])
            if value != _default(e):
                out.append((f"{e['section']}.{e['key']}", value))
    return out


def refuse_unmodelled_keys(sc: Any, sections: tuple[str, ...], modelled: Container[str], backend: str) -> None:
    """A back end's refusal of what it does not model: a key of these sections outside `modelled`,
    set to a non-default value, is one ScenarioError line naming it and the back end (never ignored)."""
    for name, value in non_default(sc, sections):
        if name not in modelled:
            raise ScenarioError(f"{name} = {value}: not modelled by {backend}")


def follows_paper_reference(sc: Any) -> bool:
    """The paper's circle over the paper's horizon: what a "(Fig N)" or a printed value refers to."""
    paper_T = _default(entry("simulation", "T"))
    return not non_default(sc, ("reference",)) and paper_T == sc.simulation.T


def is_paper_setup(sc: Any) -> bool:
    """The paper's robot, motors, gains, reference, disturbance, start and horizon: the setting in
    which a value printed in Tables 5 and 7 can be set beside a reproduced one."""
    sections = ("robot", "motor", "gains", "reference", "disturbance", "initial", "asmdac", "asgrc")
    return follows_paper_reference(sc) and not non_default(sc, sections)


def undisturbed(sc: Any, scale: float = 0.0) -> Any:
    """sc with the disturbance amplitudes a1, b1, a2, b2 of (74)-(75) scaled (by 0: none at all)."""
    d = sc.disturbance
    scaled = {k: tuple(scale * x for x in getattr(d, k)) for k in ("a1", "b1", "a2", "b2")}
    return replace(sc, disturbance=replace(d, **scaled))


PAPER_STARTS_76: tuple[Triple, ...] = (
    (-3.0, -4.0, math.pi / 4),
    (4.0, -3.0, math.pi / 2),
    (5.0, 1.0, math.pi),
    (1.0, -1.0, math.pi / 2),
    (4.0, 4.0, 5 * math.pi / 4),
    (-5.0, -1.0, 0.0),
)


def paper_scenario(*, ic: Triple | None = None, **overrides: dict[str, Any]) -> Any:
    """The paper's main scenario (Section 4); `ic` replaces the initial posture, and keyword
    sections (e.g. gains={"k3": 35}) replace single keys."""
    sc = with_changes(Scenario(), overrides) if overrides else Scenario()
    if ic is not None:
        sc = with_changes(sc, {"initial": {"q": tuple(float(v) for v in ic)}})
    return sc
