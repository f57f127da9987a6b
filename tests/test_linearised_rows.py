"""The linearised loop's gate rows (derive/linearised_checks.py) hold on the emitted functions and
each fails on a mutation made for it."""

from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from derive import linearised_checks as LC
from derive.checks import HOLDS

ROOT = Path(__file__).resolve().parent.parent
NAMES = ("error_loop", "error_equilibrium", "sampled_error_loop", "closed_loop_derived")


@pytest.fixture(scope="module")
def emitted() -> dict[str, ca.Function]:
    return {n: ca.Function.load(str(ROOT / "generated" / "casadi" / f"{n}.casadi")) for n in NAMES}


def _symbolic(f: ca.Function) -> list[ca.SX]:
    return [ca.SX.sym(f.name_in(i), f.size1_in(i)) for i in range(f.n_in())]


def test_every_row_holds_on_the_emitted_functions(emitted):
    rows = LC.linearised_rows(list(emitted.values()))
    assert len(rows) == 5 and all(r.status == HOLDS for r in rows), [r.checked for r in rows if r.status != HOLDS]


def test_the_equilibrium_row_fails_on_an_equilibrium_without_the_steady_currents(emitted):
    eq = emitted["error_equilibrium"]
    p, free, head = _symbolic(eq)
    xi = eq(p, free, head)
    i1 = LC.LIN.STATE_NAMES.index("i1")
    bad = ca.Function(eq.name(), [p, free, head], [ca.vertcat(xi[:i1], 0, 0, xi[i1 + 2 :])])
    assert LC.equilibrium_row({**emitted, "error_equilibrium": bad}).status == "FAILS"


def test_the_invariance_row_fails_on_an_error_loop_that_reads_the_heading_twice(emitted):
    loop = emitted["error_loop"]
    t, xi, p, d, head = _symbolic(loop)
    _rates, A = loop(t, xi, p, d, head)
    bad = ca.Function(loop.name(), [t, xi, p, d, head], [loop(t, xi, p, d, 2 * head)[0], A])
    assert LC.invariance_row({**emitted, "error_loop": bad}).status == "FAILS"
    assert LC.invariance_row(emitted).status == HOLDS


def test_the_jacobian_row_fails_on_a_transposed_jacobian(emitted):
    loop = emitted["error_loop"]
    t, xi, p, d, head = _symbolic(loop)
    rates, A = loop(t, xi, p, d, head)
    bad = ca.Function(loop.name(), [t, xi, p, d, head], [rates, A.T])
    assert LC.jacobian_row({**emitted, "error_loop": bad}).status == "FAILS"


def test_the_reassembly_row_fails_on_a_held_plant_with_the_voltages_swapped(emitted):
    samp = emitted["sampled_error_loop"]
    t, xi, p, d, U, head = _symbolic(samp)
    out = list(samp(t, xi, p, d, ca.vertcat(U[1], U[0]), head))
    good = samp(t, xi, p, d, U, head)
    out[2] = good[2]  # the law's U as computed; the plant driven by the other motor's voltage
    bad = ca.Function(samp.name(), [t, xi, p, d, U, head], out)
    assert LC.reassembly_row({**emitted, "sampled_error_loop": bad}).status == "FAILS"


@pytest.mark.parametrize("mutation", ["no controller Euler", "no voltage feedback through the hold"])
def test_the_one_period_row_fails_on_a_map_that_is_not_the_sampled_loop(emitted, mutation):
    def wrong(A_h, B_h, G, C, T):
        if mutation == "no controller Euler":
            return LC.period_map(A_h, B_h, G, 0 * C, T)
        return LC.period_map(A_h, B_h, 0 * G, C, T)

    assert LC.one_period_row(emitted, compose=wrong).status == "FAILS"
    assert LC.one_period_row(emitted).status == HOLDS


def test_the_rows_are_in_the_verification_record():
    text = (ROOT / "generated" / "VERIFICATION.md").read_text()
    for what in (
        "the settled loop",
        "equals D phi(X) f(X)",
        "finite-difference Jacobian",
        "reassemble",
        "tends to I + T A",
    ):
        assert what in text, what
    assert np.isfinite(LC.PERIODS).all()
