"""The verification core the check modules share: a row of VERIFICATION.md, the zero test that
decides a check, and the LaTeX of a table cell."""

from __future__ import annotations

import random
from collections.abc import Iterable
from dataclasses import dataclass

import sympy as sp

HOLDS, MISPRINT, CONDITIONAL = "holds", "MISPRINT", "holds under a condition"


@dataclass(frozen=True)
class Row:
    eq: str
    checked: str
    status: str
    printed: str = ""
    derived: str = ""
    consequence: str = ""
    difference: str = ""  # printed - derived, simplified, where they differ
    group: str = ""  # plant | law | loop | comparison: set by all_rows()

    @property
    def id(self) -> str:
        """A stable name of the check: its equation and what it checks, without the method."""
        what = self.checked.rsplit(" [", 1)[0] if self.checked.endswith("]") else self.checked
        return f"{self.eq} {what}"


def _points(symbols: Iterable[sp.Symbol], n: int, seed: int) -> list[dict]:
    rng = random.Random(seed)
    syms = sorted(set(symbols), key=str)
    out = []
    for _ in range(n):
        pt = {}
        for x in syms:
            positive = x.is_positive or x.is_nonnegative
            pt[x] = rng.uniform(0.2, 2.0) if positive else rng.uniform(-2.0, 2.0)
        out.append(pt)
    return out


def is_zero(expr: sp.Expr | sp.Matrix, seed: int = 0) -> tuple[bool, str]:
    """(is identically zero, method).

    Seeded random points first (a non-zero result is then certain and cheap); an expression that
    vanishes at all of them is confirmed symbolically when it is small enough to simplify."""
    entries = list(expr) if isinstance(expr, sp.MatrixBase) else [expr]
    symbolic = True
    for e in entries:
        if e == 0:
            continue
        syms = sorted(e.free_symbols, key=str)
        f = sp.lambdify(syms, e, modules=["mpmath"])
        for pt in _points(e.free_symbols, 20, seed):
            val = complex(f(*[pt[x] for x in syms]))
            if abs(val) > 1e-9:
                return False, "numeric counter-example"
        if sp.count_ops(e) < 400 and _vanishes(e):
            continue
        symbolic = False
    return True, "symbolic" if symbolic else "numeric, 20 seeded points"


def _vanishes(e: sp.Expr) -> bool:
    """e is identically zero, shown symbolically. Expanding (trig and power rules included) to 0
    proves it and is cheap; only what that leaves goes to simplify, which decides as before."""
    x = sp.expand_trig(sp.expand(e))
    if sp.expand(x) == 0:
        return True
    return sp.simplify(x) == 0


def compare(eq: str, what: str, printed, derived, consequence: str) -> Row:
    """Row comparing a printed form with the derived one (consequence applies when they differ).

    Where they differ, the row shows only the differing entries: printed, derived and their
    simplified difference, as LaTeX."""
    matrix = isinstance(printed, sp.MatrixBase)
    P_, D_ = (sp.Matrix(printed), sp.Matrix(derived)) if matrix else (sp.Matrix([printed]), sp.Matrix([derived]))
    ok, method = is_zero(P_ - D_)
    if ok:
        return Row(eq, f"{what} [{method}]", HOLDS)
    bad = [(i, j) for i in range(P_.rows) for j in range(P_.cols) if not is_zero(P_[i, j] - D_[i, j])[0]]

    def show(m: sp.Matrix, k: tuple[int, int]) -> str:
        where = f"[{k[0]},{k[1]}]: " if P_.shape != (1, 1) else ""
        return where + tex(m[k], limit)

    limit = TEX_LIMIT
    printed_cell, derived_cell = "; ".join(show(P_, k) for k in bad), "; ".join(show(D_, k) for k in bad)
    limit = 3 * TEX_LIMIT
    diff = [show(sp.Matrix(P_.rows, P_.cols, lambda i, j: simplest(P_[i, j] - D_[i, j])), k) for k in bad]
    return Row(
        eq,
        f"{what} [{method}]",
        MISPRINT,
        printed_cell,
        derived_cell,
        consequence,
        "; ".join(diff),
    )


def simplest(e: sp.Expr) -> sp.Expr:
    """A short form of e: simplified when that is cheap, else factored."""
    e = sp.expand(e)
    if sp.count_ops(e) < 150:
        return sp.simplify(e)
    return sp.factor_terms(e)


TEX_LIMIT = 400


def tex(e, limit: int = TEX_LIMIT) -> str:
    """Inline LaTeX for a table cell on a code host ('|' would end the cell)."""
    text = sp.latex(e)
    if len(text) > limit:
        return f"(a {len(text)}-character expression; see the difference)"
    return "$" + text.replace("|", "\\vert ") + "$"


def _fmt(e) -> str:
    return tex(sp.Matrix(e) if isinstance(e, sp.MatrixBase) else e)
