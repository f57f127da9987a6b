"""Every identity of the paper as a test; the misprints found must stay found."""

import pytest
import sympy as sp
from conftest import computed_once

from derive import checks, emit, gate, sab, sampled
from derive import symbols as sym
from derive.linearised_checks import linearised_rows
from derive.long_run_checks import arc_row, heading_row, long_run_rows, time_row
from derive.loop_checks import loop_rows

# Which row is a misprint and which must hold is recorded once, in derive/expected.py; the gate
# (first test) compares every row with it. The tests below check properties the record cannot.


@pytest.fixture(scope="module")
def rows(tmp_path_factory):
    return computed_once(tmp_path_factory, "derive-rows", checks.all_rows)


@pytest.fixture(scope="module")
def loops():
    return emit._loops()


@pytest.fixture(scope="module")
def emitted(loops):
    return emit.functions(loops)


@pytest.mark.slow(reason="the whole derivation and its gate (derive --check's work)")
def test_every_outcome_is_the_recorded_one(rows, loops, emitted):
    """The gate of `python -m derive`: the message names every row that differs."""
    rows = rows + long_run_rows(loops["derived"]) + loop_rows(emitted) + linearised_rows(emitted)
    failures = gate.unexpected(rows)
    assert not failures, "\n".join(failures)


def test_the_long_run_rows_fail_on_a_step_that_reads_the_arc_a_heading_or_time_alone(loops):
    """The rows that license the export's bounded values (issue 32) hold on the step and fail on a
    step whose output reads h1_odo alone, whose next state reads theta alone, or reads t."""
    U, nxt = sampled.step(loops["derived"])
    assert arc_row(U, nxt).status == heading_row(U, nxt).status == time_row(U, nxt).status == checks.HOLDS
    arc_u = U.copy()
    arc_u[0] += sp.Rational(1, 1000) * sampled.ARC
    assert arc_row(arc_u, nxt).status == "FAILS"
    turn_x = nxt.copy()
    turn_x[2] += sp.Rational(1, 1000) * sym.theta
    assert heading_row(U, turn_x).status == "FAILS"
    timed = U.copy()
    timed[1] += sp.Rational(1, 1000) * sym.t
    assert time_row(timed, nxt).status == "FAILS"


@pytest.mark.smoke
def test_the_loop_checks_run_on_both_variants(emitted):
    loop = loop_rows(emitted)
    assert len(loop) == 26 and all(r.group == "loop" for r in loop)  # 12 per plant variant, 2 of the generator
    assert sum("derived loop]" in r.checked or "[derived" in r.checked for r in loop) == 12
    assert sum(r.checked.startswith("[reference generator]") for r in loop) == 2
    assert not [r.id for r in loop if r.status != checks.HOLDS]


def test_the_gate_names_a_row_whose_outcome_changed(rows):
    flipped = [r if r.eq != "(73)" else checks.Row(r.eq, r.checked, checks.HOLDS, group=r.group) for r in rows]
    (line,) = gate.unexpected(flipped)
    assert "(73) wheel Jacobian" in line and "expected MISPRINT" in line
    broken = [*rows, checks.Row("(99)", "a new check", "FAILS", group="law")]
    assert gate.unexpected(broken) == ["[law] (99) a new check: FAILS (expected to hold)"]


def test_every_row_has_an_outcome(rows):
    assert rows and all(r.eq.startswith("(") and r.status for r in rows)


def test_every_misprint_is_reported_with_its_printed_and_derived_forms_and_consequence(rows):
    misprints = [r for r in rows if r.status == checks.MISPRINT]
    assert misprints
    for r in misprints:
        assert r.printed and r.derived and r.consequence, r.id
        assert len(r.printed) < 2000 and len(r.derived) < 2000, r.id  # compact, not expanded


def test_only_the_printed_plant_fails(rows):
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


# --- the gate's new rows (issue 22), each shown able to fail on the bug it is there for


def _loop(emitted):
    from derive.loop_checks import _Loop

    return _Loop("derived", {f.name(): f for f in emitted})


def _set_output(L, name: str, expr) -> None:
    from derive import closed_loop as CL

    L.y[list(CL.OUTPUT_NAMES).index(name)] = expr


def test_the_saturation_row_fails_on_a_clip_to_zero_and_U_max(emitted):
    import casadi as ca

    from derive import closed_loop as CL
    from derive.loop_checks import saturation_row

    L = _loop(emitted)
    assert saturation_row(L).status == checks.HOLDS
    sat, umax = (L.P[list(CL.PARAM_NAMES).index(n)] for n in ("sat_on", "U_max"))
    for i in (1, 2):  # the mutation: [0, U_max] instead of [-U_max, U_max]
        raw = L.out(f"U{i}_raw")
        _set_output(L, f"U{i}", sat * ca.fmin(ca.fmax(raw, 0), umax) + (1 - sat) * raw)
    row = saturation_row(L)
    assert row.status == "FAILS" and "symmetric clip" in row.consequence


@pytest.mark.parametrize("mutation", ["no back-EMF", "twice I_max"])
def test_the_current_limit_row_fails_on_a_drive_that_does_not_hold_I_max(emitted, mutation):
    import casadi as ca

    from derive import closed_loop as CL
    from derive.loop_checks import current_limit_row

    L = _loop(emitted)
    assert current_limit_row(L).status == checks.HOLDS
    on, i_max, R = (L.P[list(CL.PARAM_NAMES).index(n)] for n in ("cl_on", "I_max", "R_m"))
    for i in (1, 2):
        raw, applied = L.out(f"U{i}_raw"), L.out(f"U{i}")
        if mutation == "no back-EMF":  # the clip about 0 V, as if the wheel stood still
            mutated = on * ca.fmin(ca.fmax(raw, -R * i_max), R * i_max) + (1 - on) * raw
        else:  # a drive that limits at 2 I_max
            mutated = ca.substitute(applied, i_max, 2 * i_max)
        _set_output(L, f"U{i}", mutated)
    row = current_limit_row(L)
    assert row.status == "FAILS" and "I_max" in row.consequence


def test_the_named_outputs_row_fails_on_swapped_currents(emitted):
    from derive.loop_checks import named_outputs_row

    L = _loop(emitted)
    assert named_outputs_row(L).status == checks.HOLDS
    i1, i2 = L.out("i1"), L.out("i2")
    _set_output(L, "i1", i2)
    _set_output(L, "i2", i1)
    assert named_outputs_row(L).status == "FAILS"


def test_the_inverse_dynamics_row_fails_on_a_wrong_back_emf_sign(emitted):
    import casadi as ca

    from derive.loop_checks import inverse_dynamics_row
    from derive.plant_inputs import plant_params

    by_name = {f.name(): f for f in emitted}
    assert inverse_dynamics_row("derived", by_name).status == checks.HOLDS
    inv = by_name["inverse_dynamics_derived"]
    args = [ca.SX.sym(inv.name_in(k), inv.size1_in(k)) for k in range(inv.n_in())]
    U, current, phidot = inv(*args)
    names = [str(p) for p in plant_params()]
    kb, rg = (args[3][names.index(n)] for n in ("K_b", "r_g"))
    wrong = U - 2 * kb / rg * phidot  # the back-EMF term with its sign flipped
    by_name["inverse_dynamics_derived"] = ca.Function("mutant", args, [wrong, current, phidot])
    row = inverse_dynamics_row("derived", by_name)
    assert row.status == "FAILS" and "back-EMF" in row.consequence


# --- the discrete controller (issue 24): both rows shown able to fail


@pytest.mark.parametrize(
    ("mutation", "failing"),
    [
        ("v and w swapped in the measurement", "outputs (U1"),
        ("the arc h1 not advanced by v", "forward Euler"),
    ],
)
def test_the_sampled_rows_catch_a_miswired_controller_step(emitted, mutation, failing):
    import casadi as ca

    from derive.loop_checks import sampled_rows

    good = {f.name(): f for f in emitted}["controller_step"]
    t, xc, m, q_ref, p, d, T_c = (ca.SX.sym(good.name_in(i), good.size1_in(i)) for i in range(good.n_in()))
    U, nxt = good(t, xc, m, q_ref, p, d, T_c)
    if mutation.startswith("v and w"):
        U, nxt = good(t, xc, ca.vertcat(m[0], m[1], m[2], m[4], m[3]), q_ref, p, d, T_c)
    else:
        nxt = ca.vertcat(nxt[:-1], xc[-1])
    bad = ca.Function("controller_step", [t, xc, m, q_ref, p, d, T_c], [U, nxt])
    rows = sampled_rows(_loop(emitted), bad)
    assert [r.status for r in rows if failing in r.checked] == ["FAILS"]
    assert all(r.status == checks.HOLDS for r in sampled_rows(_loop(emitted), good))


def test_the_held_plant_row_catches_swapped_voltages(emitted):
    import casadi as ca

    from derive.loop_checks import held_row

    good = {f.name(): f for f in emitted}["closed_loop_zoh_derived"]
    t, x, p, d = (ca.SX.sym(good.name_in(i), good.size1_in(i)) for i in range(good.n_in()))
    n = p.numel()
    swapped = ca.vertcat(p[: n - 2], p[n - 1], p[n - 2])
    bad = ca.Function("closed_loop_zoh_derived", [t, x, p, d], [good(t, x, swapped, d)])
    assert held_row(_loop(emitted), good).status == checks.HOLDS
    assert held_row(_loop(emitted), bad).status == "FAILS"


# --- the reference generator (issue 25): its rows shown able to fail


@pytest.mark.parametrize(
    ("mutation", "failing"),
    [("the chord's half angle doubled", "d/dt q_ref(t)"), ("the start moved by 1 cm", "q_ref(0) is")],
)
def test_the_generator_rows_catch_a_wrong_reference_posture(emitted, mutation, failing):
    import casadi as ca

    from derive.loop_checks import generator_rows

    funcs = {f.name(): f for f in emitted}
    good, reference = funcs["reference_posture"], funcs["reference"]
    args = [ca.SX.sym(good.name_in(i), good.size1_in(i)) for i in range(good.n_in())]
    t, start, before, p, d, pos = args
    if mutation.startswith("the chord"):
        q = good(2 * t, start, before, p, d, pos)  # every angle and arc at twice the time
    else:
        q = good(t, start, before, p, d, pos) + ca.vertcat(0.01, 0, 0)
    bad = ca.Function("reference_posture", args, [q])
    rows = generator_rows(_loop(emitted), bad, reference)
    assert [r.status for r in rows if failing in r.checked] == ["FAILS"]
    assert all(r.status == checks.HOLDS for r in generator_rows(_loop(emitted), good, reference))


@pytest.mark.parametrize("mutation", ["no half angle", "no unwrap"])
@pytest.mark.slow(reason="rebuilds the generator's rows per mutant")
def test_the_symbolic_generator_rows_catch_a_wrong_closed_form(monkeypatch, mutation):
    import sympy as sp

    from derive import generator_checks
    from derive import reference as R
    from derive import symbols as sym

    assert all(r.status == checks.HOLDS for r in generator_checks.generator_rows())
    if mutation == "no half angle":
        good = R.constant_speed_posture

        def wrong(sinc_of=R.sinc):
            q = good(sinc_of)
            return q.subs(R.START[2] + sym.w_const * sym.t / 2, R.START[2])

        monkeypatch.setattr(R, "constant_speed_posture", wrong)
        failing = "circle and line"
    else:
        good_path = R.path_posture

        def wrong_path():
            q = good_path()
            return sp.Matrix([q[0], q[1], R.HEADING_BEFORE + 0 * q[2]])  # the heading frozen

        monkeypatch.setattr(R, "path_posture", wrong_path)
        failing = "paths"
    rows = generator_checks.generator_rows()
    assert [r.status for r in rows if failing in r.checked] == ["FAILS"]
