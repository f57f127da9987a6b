"""The plant as emitted: its right-hand side with the friction law substituted, and the order of
its parameters (shared by emit.py, which writes plant_<variant>, and the loop checks that call it)."""

from __future__ import annotations

from functools import cache

import sympy as sp

from derive import plant as P
from derive.parameters import ordered


def plant_expression(red: P.Reduced) -> sp.Matrix:
    """The plant's right-hand side with the friction law substituted."""
    return P.plant_rhs(red).subs(P.friction_substitution())


@cache
def plant_params() -> tuple[sp.Symbol, ...]:
    """The parameters of the plant functions (and their inverse dynamics): those either variant uses."""
    used: set = set()
    for v in P.variants():
        red = P.reduce(v)
        used |= plant_expression(red).free_symbols
        used |= set().union(*(m.free_symbols for m in P.inverse_dynamics(red)))
    return ordered(used)
