"""Validation of scenario values against the parameter table (generated/model.json).

The typed sections (wmrsab/_sections.py, emitted by derive) call validate() at construction: each
value is checked (type, shape, domain, bounds) and normalised (vectors as tuples), then the
section's cross-checks run. Every failure is one ScenarioError line naming `section.key`.
"""

from __future__ import annotations

import math
import sys
from typing import Any

from wmrsab._runtime.generated import model_json
from wmrsab.errors import ScenarioError, StaleGeneratedCode


def entries() -> list[dict[str, Any]]:
    """The parameter table: one dict per scenario key or computed input (see PARAMETERS.md)."""
    return model_json()["parameters"]


def entry(section: str, key: str) -> dict[str, Any]:
    for e in entries():
        if e["section"] == section and e["key"] == key:
            return e
    raise KeyError(f"{section}.{key}")


def default_of(e: dict[str, Any]) -> Any:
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


def is_whole(ratio: float) -> bool:
    return math.isfinite(ratio) and abs(ratio - round(ratio)) <= 1e-9 * max(ratio, 1.0)


# the step settings of each integrator
STEP_KEYS = {
    "adaptive": ("h_max", "levels", "rtol", "atol", "index_tol", "current_tol"),
    "fixed": ("h", "h_start", "t_start", "refine_on_divergence"),
}


def _check_simulation(sim: Any) -> None:
    """The integrator's own consistency: whole numbers of steps per output sample, of samples per
    horizon (the indices integrate over exactly [0, T]), and at least one sample after t = 0."""
    if sim.sample > sim.T or not is_whole(sim.T / sim.sample):
        raise ScenarioError(
            f"simulation.T: must be a whole multiple of simulation.sample = {sim.sample:g} s, got T = {sim.T:g} s "
            "(the indices (77)-(80) integrate over exactly [0, T])"
        )
    own = STEP_KEYS[sim.integrator]
    other = {key: name for name, keys in STEP_KEYS.items() if name != sim.integrator for key in keys}
    for e in entries():  # the other integrator's keys, set: refused, not ignored
        key = e["key"]
        if e["section"] == "simulation" and key in other and getattr(sim, key) != default_of(e):
            raise ScenarioError(
                f"simulation.{key}: applies to integrator = '{other[key]}' only, and integrator = "
                f"'{sim.integrator}' (set integrator = '{other[key]}', or use {', '.join(own)})"
            )
    for name in ("h_max",) if sim.integrator == "adaptive" else ("h", "h_start"):
        step = getattr(sim, name)
        if step > sim.sample:
            raise ScenarioError(f"simulation.{name}: must be <= simulation.sample = {sim.sample:g} s, got {step:g} s")
        ratio = sim.sample / step
        if not is_whole(ratio):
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
        if unused and getattr(ref, e["key"]) != default_of(e):
            keys = [x["key"] for x in entries() if x["section"] == "reference" and ref.shape in x.get("shapes", ())]
            raise ScenarioError(f"reference.{e['key']}: not a key of shape {ref.shape!r} (its keys: {', '.join(keys)})")


SENSOR_KEYS = ("counts", "pose", "noise_pose", "noise_speed", "seed")


def _check_controller(c: Any) -> None:
    """Sensor settings act on the sampled controller only, and pose noise on the true pose only."""
    if c.period == 0:
        for key in SENSOR_KEYS + ("delay",):
            if getattr(c, key) != default_of(entry("controller", key)):
                raise ScenarioError(
                    f"controller.{key}: the continuous loop (period = 0) reads the exact states; set controller.period > 0"
                )
    if c.pose == "odometry" and any(c.noise_pose):
        raise ScenarioError("controller.noise_pose: applies to pose = 'true'; an odometry pose drifts on its own")


CROSS_CHECKS = {
    "controller": _check_controller,
    "simulation": _check_simulation,
    "asgrc": _check_asgrc,
    "reference": _check_reference,
}


_DECLARED: set[type] = set()  # section classes whose keys and defaults have been compared with the table


def _check_declared(section: str, cls: type) -> None:
    """A typed section class (emitted by derive) must declare exactly the table's keys and
    defaults: a hand edit, or a table changed without `python -m derive`, is refused."""
    from dataclasses import fields

    declared = {f.name: f.default for f in fields(cls)}
    table = {e["key"]: default_of(e) for e in entries() if e["section"] == section}
    if declared != table:
        differ = sorted(k for k in declared.keys() | table.keys() if declared.get(k) != table.get(k))
        raise StaleGeneratedCode(
            f"wmrsab/_sections.py: [{section}] {', '.join(differ)} differ from generated/model.json "
            "(run python -m derive)"
        )
    _DECLARED.add(cls)


def validate(section: str, obj: Any) -> None:
    """Check and normalise every value of one section object in place, then its cross-checks."""
    if type(obj) not in _DECLARED:
        _check_declared(section, type(obj))
    for e in entries():
        if e["section"] == section:
            object.__setattr__(obj, e["key"], check_value(section, e, getattr(obj, e["key"])))
    if section in CROSS_CHECKS:
        CROSS_CHECKS[section](obj)
