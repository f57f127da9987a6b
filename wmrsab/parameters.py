"""The inputs of the generated functions, by name, from a scenario: every parameter of the table,
and the computed inputs (switching widths, the Taylor mask, ...) by the rules derive/ names."""

from __future__ import annotations

from typing import Any

import numpy as np

from wmrsab._runtime.generated import Model, load_model
from wmrsab._runtime.inputs import PATH_SHAPES
from wmrsab.errors import StaleGeneratedCode
from wmrsab.scenario import entries


def _switching_width(sc: Any, e: dict) -> list[float]:
    sim = sc.simulation
    return [sim.eps_s if sim.switching == "smooth" else 0.0]


def _friction_width(sc: Any, e: dict) -> list[float]:
    sim = sc.simulation
    return [sim.eps_f if sim.friction_sign == "smooth" else 0.0]


def _taylor_mask(sc: Any, e: dict) -> list[float]:
    """1 for the regressor entries (43) kept by the orders m1, m2, m3, 0 above them."""
    g = sc.gains
    top = (len(e["symbols"]) - 1) // 3
    mask = [1.0]
    for order in (g.m1, g.m2, g.m3):
        mask += [1.0 if p <= order else 0.0 for p in range(1, top + 1)]
    return mask


def _nominal_copy(sc: Any, e: dict) -> list[float]:
    """The comparison controllers' model b0, d0, ...: the robot's own values (no model error)."""
    return [float(getattr(sc.robot, name[:-1])) for name in e["symbols"]]


def _path_mode(sc: Any, e: dict) -> list[float]:
    return [1.0 if sc.reference.shape in PATH_SHAPES else 0.0]


# how each computed input of the table is derived (the rule names are declared in derive/)
RULES = {
    "path_mode": _path_mode,
    "switching_width": _switching_width,
    "friction_width": _friction_width,
    "taylor_mask": _taylor_mask,
    "nominal_copy": _nominal_copy,
}


def parameter_values(sc: Any, model: Model | None = None) -> dict[str, float]:
    """Every input a generated function may take, by its symbol name, from the parameter table."""
    values: dict[str, float] = {}
    for e in entries():
        if e["kind"] == "param":
            v = getattr(getattr(sc, e["section"]), e["key"])
            if e.get("shapes") and sc.reference.shape not in e["shapes"]:
                v = 0.0  # a reference key of another shape: that part of the reference is off
            comps = v if isinstance(v, tuple) else (v,)
            values.update({name: float(x) for name, x in zip(e["symbols"], comps)})
        elif e["kind"] == "computed":
            if e["rule"] not in RULES:
                raise StaleGeneratedCode(
                    f"generated/model.json asks for input rule {e['rule']!r}, unknown to this wmrsab"
                )
            values.update(dict(zip(e["symbols"], RULES[e["rule"]](sc, e))))
    return values


def parameter_vector(sc: Any, model: Model | None = None, names: tuple[str, ...] | None = None) -> np.ndarray:
    """A parameter input by name: the closed loop's `p` by default, or any list of input names."""
    model = model or load_model()
    values = parameter_values(sc, model)
    names = model.params if names is None else names
    missing = [n for n in names if n not in values]
    if missing:
        raise StaleGeneratedCode(f"generated code takes input(s) {', '.join(missing)} that no table entry declares")
    return np.array([values[name] for name in names], dtype=float)
