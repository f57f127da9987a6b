"""Every identity of the paper as a test; the misprints found must stay found."""

import pytest
import sympy as sp

from derive import checks, emit, gate, sab
from derive.loop_checks import loop_rows

EXPECTED_MISPRINTS = {"(26)", "(35)", "(40)", "(58)", "(61)", "(62)", "(64)", "(67)", "(68)", "(73)", "(81)"}
MUST_HOLD = {
    "(9)",
    "(17)",
    "(21)",
    "(23)",
    "(25)",
    "(30)",
    "(31)",
    "(34)",
    "(42)",
    "(43)",
    "(48)",
    "(51)",
    "(53)",
    "(57)",
    "(59)",
    "(71)",
    "(72)",
}


@pytest.fixture(scope="module")
def rows():
    return checks.all_rows()


@pytest.fixture(scope="module")
def emitted():
    return emit.functions(emit._loops())


def test_every_outcome_is_the_recorded_one(rows, emitted):
    """The gate of `python -m derive`: the message names every row that differs."""
    failures = gate.unexpected(rows + loop_rows(emitted))
    assert not failures, "\n".join(failures)


def test_the_loop_checks_run_on_both_variants(emitted):
    loop = loop_rows(emitted)
    assert len(loop) == 8 and all(r.group == "loop" for r in loop)
    assert not [r.id for r in loop if r.status != checks.HOLDS]


def test_the_gate_names_a_row_whose_outcome_changed(rows):
    flipped = [r if r.eq != "(73)" else checks.Row(r.eq, r.checked, checks.HOLDS, group=r.group) for r in rows]
    (line,) = gate.unexpected(flipped)
    assert "(73) wheel Jacobian" in line and "expected MISPRINT" in line
    broken = [*rows, checks.Row("(99)", "a new check", "FAILS", group="law")]
    assert gate.unexpected(broken) == ["[law] (99) a new check: FAILS (expected to hold)"]


def test_every_row_has_an_outcome(rows):
    assert rows and all(r.eq.startswith("(") and r.status for r in rows)


def test_misprints_are_reported(rows):
    flagged = {r.eq for r in rows if r.status == checks.MISPRINT}
    assert flagged == EXPECTED_MISPRINTS
    for r in rows:
        if r.status == checks.MISPRINT:
            assert r.printed and r.derived and r.consequence, r.id
            assert len(r.printed) < 2000 and len(r.derived) < 2000, r.id  # compact, not expanded


def test_identities_hold(rows):
    for eq in MUST_HOLD:
        assert any(r.eq == eq and r.status == checks.HOLDS for r in rows), eq
    failing = [r.id for r in rows if r.status == "FAILS" and "[printed plant]" not in r.checked]
    assert not failing, failing


def test_stability_of_the_law_under_the_approximation_bound(rows):
    assert [r.status for r in rows if r.eq == "(66)"] == [checks.CONDITIONAL]


def test_printed_plant_violates_power_balance(rows):
    (row,) = [r for r in rows if r.eq == "(28)" and "[printed plant]" in r.checked]
    assert row.status == "FAILS"
    (row,) = [r for r in rows if r.eq == "(28)" and "[derived plant]" in r.checked]
    assert row.status == checks.HOLDS


def test_a_flipped_sign_in_the_law_is_caught():
    """A copy of (63) with -k3 s instead of +k3 s must break (66)."""

    def flipped(c):
        return sab.control_law(c) - 2 * c.k3 * sab.sliding_variable(c)

    rows = checks.controller_rows(law=flipped)
    (row,) = [r for r in rows if r.eq == "(66)"]
    assert row.status == "FAILS"


def test_is_zero_detects_a_nonzero_trig_identity():
    th = sp.Symbol("theta", real=True)
    assert checks.is_zero(sp.sin(th) ** 2 + sp.cos(th) ** 2 - 1)[0]
    assert not checks.is_zero(sp.sin(th) ** 2 - sp.cos(th) ** 2)[0]
