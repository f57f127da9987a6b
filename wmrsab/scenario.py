"""Scenarios: frozen, validated, readable from TOML, built from the parameter table.

Every section, key, default, unit and bound comes from `generated/model.json` (declared once in
`derive/parameters.py`; the list is `generated/PARAMETERS.md`). A TOML file needs only the keys it
changes. A value that is malformed, unknown, non-finite or out of its bounds is one ScenarioError
line naming `section.key`.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Container
from dataclasses import fields, replace
from pathlib import Path
from typing import Any

from wmrsab._sections import (
    Asgrc,
    Asmdac,
    Controller,
    Disturbance,
    Gains,
    Initial,
    Motor,
    Reference,
    Robot,
    Scenario,
    Simulation,
)
from wmrsab.errors import ScenarioError
from wmrsab.validation import (
    FINEST_RTOL,
    STEP_KEYS,
    TIME_RESOLUTION,
    check_value,
    default_of,
    entries,
    entry,
)

__all__ = [
    "FINEST_RTOL", "STEP_KEYS", "TIME_RESOLUTION", "Asgrc", "Asmdac", "Controller", "Disturbance", "Gains", "Initial", "Motor",
    "Reference", "Robot", "Scenario", "Simulation", "check_value", "entries", "entry",
]  # fmt: skip

Triple = tuple[float, float, float]


SECTION_NAMES: tuple[str, ...] = tuple(dict.fromkeys(e["section"] for e in entries() if e["section"]))
_SECTION_TYPES: dict[str, type] = {f.name: f.default_factory for f in fields(Scenario)}  # type: ignore[misc]
COMPARISON_SECTIONS = ("asmdac", "asgrc")  # read by `wmrsab compare` only


def with_changes(base: Any, changes: dict[str, dict[str, Any]], origin: str = "") -> Any:
    """A copy of base with the given {section: {key: value}} applied; unknown names are refused.

    Args:
        base: the scenario to change.
        changes: `{section: {key: value}}`, e.g. `{"gains": {"k3": [35, 35]}}`; a vector key also
            takes one number for every component where the table says "broadcast".
        origin: what the changes came from, named in an error (a file, a sweep run).

    Returns:
        The changed scenario (the base is left as it was).

    Raises:
        ScenarioError: an unknown section or key, or a value out of its range.

    Example:
        >>> sc = wmrsab.with_changes(wmrsab.paper_scenario(), {"simulation": {"T": 20.0}})
        >>> sc.simulation.T
        20.0"""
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
    period = sc.controller.period
    if period > 0 and sim.T / period > steps:  # the sampled loop steps at least once per update
        if not sim.T / period <= MAX_STEPS:
            raise ScenarioError(
                f"controller.period: {sim.T / period:.3g} controller updates over T = {sim.T:g} s exceed the limit "
                f"of {MAX_STEPS:.3g} (set WMRSAB_ALLOW_LARGE=1 or pass --allow-large to run it anyway)"
            )
        steps = sim.T / period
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
    """Read a scenario TOML file (only the keys it changes).

    Args:
        path: the TOML file; a reference CSV it names is read relative to it.
        base: the scenario its keys change (the paper's by default).

    Returns:
        The scenario, every value checked against the parameter table.

    Raises:
        ScenarioError: a syntax error, an unknown section or key, a wrong type, a non-finite or
            non-physical value: one line naming the file and the field.

    Example:
        >>> sc = wmrsab.scenario.load("examples/sampled-1khz.toml")
        >>> sc.controller.period
        0.001"""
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
            if value != default_of(e):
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
    paper_T = default_of(entry("simulation", "T"))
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
    """The paper's main scenario (Section 4): Tables 1-3, the circle from q_ref(0) = [2, 0, pi/2],
    the start q(0) = [-2, 5, 7 pi/4], the disturbances (74)-(75), T = 100 s.

    Args:
        ic: the initial posture [x, y, theta] (m, m, rad) instead of the main start.
        **overrides: sections to change, `{key: value}` each (e.g. `gains={"k3": 35}`).

    Returns:
        The scenario.

    Raises:
        ScenarioError: an unknown key or a value out of its range.

    Example:
        >>> sc = wmrsab.paper_scenario(ic=(1.0, -1.0, 1.5707963), gains={"k3": 35})
        >>> sc.gains.k3
        (35.0, 35.0)"""
    sc = with_changes(Scenario(), overrides) if overrides else Scenario()
    if ic is not None:
        sc = with_changes(sc, {"initial": {"q": tuple(float(v) for v in ic)}})
    return sc
