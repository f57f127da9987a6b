"""Emission: CasADi functions, their C code, serialized CasADi, a NumPy reference, the manifest."""

from __future__ import annotations

import hashlib
import json
import multiprocessing
import os
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import casadi as ca
import sympy as sp
from sympy.printing.pycode import PythonCodePrinter

from derive import checks, comparison, linearised, sab, sampled
from derive import closed_loop as CL
from derive import kinematics as K
from derive import plant as P
from derive import reference as R
from derive import symbols as sym
from derive.casadi_bridge import UnboundSymbol, matrix_to_casadi
from derive.gate import unexpected
from derive.integrator import BLOCK, COEFFICIENTS, etdrk4_step, linear_part
from derive.linearised_checks import linearised_rows
from derive.long_run_checks import long_run_rows
from derive.loop_checks import loop_rows
from derive.parameters import TABLE, declared, ordered
from derive.parameters import markdown as parameters_markdown
from derive.plant_inputs import plant_expression, plant_params
from derive.series import MUJOCO_EXTRA, documented

DERIVE_DIR = Path(__file__).resolve().parent
C_NAME = "wmrsab_model"
VARIANTS = ("derived", "printed")


def _series_names(comparison_loops) -> list[str]:
    """Every column a run can write: t, the states and outputs of every loop, the sampled loop's
    controller states, MuJoCo's extras."""
    names = ["t", *CL.STATE_NAMES, *CL.OUTPUT_NAMES, *sampled.STATE_NAMES, *sampled.OUTPUT_NAMES]
    for cl in comparison_loops:
        names += [str(v) for v in cl.state] + list(cl.output_names)
    return list(dict.fromkeys(names + list(MUJOCO_EXTRA)))


class DeriveError(Exception):
    """A problem in derive/ that `python -m derive` reports in one line."""


def _sx(name: str, syms) -> tuple[ca.SX, dict]:
    v = ca.SX.sym(name, len(syms))
    return v, {sym: v[i] for i, sym in enumerate(syms)}


def _loops() -> dict[str, CL.Loop]:
    return {"derived": CL.build(P.derived_variant()), "printed": CL.build(P.printed_variant())}


def _params_of(*exprs: sp.Matrix, exclude=()) -> tuple[sp.Symbol, ...]:
    """The declared parameters an expression uses, in table order (its parameter input)."""
    free = set().union(*(e.free_symbols for e in exprs)) - set(exclude)
    return ordered(free)


_PARAM_INPUTS: dict[str, dict[str, tuple[str, ...]]] = {}  # function -> parameter input -> names


def function(
    name: str,
    inputs: list[tuple[str, tuple]],
    outputs: list[tuple[str, sp.Matrix]],
    bindings: dict[sp.Symbol, sp.Expr] | None = None,
) -> ca.Function:
    """A CasADi function of named inputs (each a tuple of SymPy symbols) whose outputs are SymPy
    matrices; bindings are intermediate symbols with their expressions in the inputs (the reference
    speeds of every shape). A free symbol bound to no input is a one-line DeriveError."""
    sx_in, env = [], {}
    declared_names = {str(p) for p in declared()}
    for label, syms in inputs:
        if syms and all(str(x) in declared_names for x in syms):
            _PARAM_INPUTS.setdefault(name, {})[label] = tuple(str(x) for x in syms)
        v, e = _sx(label, syms)
        sx_in.append(v)
        env.update(e)
    try:
        for bound, expr in (bindings or {}).items():
            env[bound] = matrix_to_casadi(sp.Matrix([expr]), env)[0]
        out = [matrix_to_casadi(m, env) for _, m in outputs]
    except UnboundSymbol as exc:
        raise DeriveError(
            f"{name}: symbol {exc} is neither a state, an input nor a parameter declared in derive/parameters.py"
        ) from None
    return ca.Function(name, sx_in, out, [n for n, _ in inputs], [n for n, _ in outputs])


def functions(
    loops: dict[str, CL.Loop], comparisons: Callable[[], list[ca.Function]] | None = None
) -> list[ca.Function]:
    """Every emitted function. Parameters are inputs, never constants. comparisons: the comparison
    controllers' functions when computed elsewhere (write_all's second process)."""
    out: list[ca.Function] = []
    T = ("t", (sym.t,))
    n = len(CL.STATE)
    nd = len(R.D_DATA)
    for name, loop in loops.items():
        ins = [T, ("x", CL.STATE), ("p", CL.PARAMS), ("d", tuple(R.D_DATA))]
        rhs = function(f"closed_loop_{name}", ins, [("xdot", loop.rhs)], R.bindings())
        lam = linear_part(rhs, n, len(CL.PARAMS), nd, f"stiff_{name}")
        outputs = function(f"outputs_{name}", ins, [("y", loop.outputs)], R.bindings())
        out.append(function(f"monitor_{name}", ins, [("m", loop.monitor)], R.bindings()))
        held = (
            function(f"closed_loop_held_{name}", [*ins, ("sigma", CL.SIGMA)], [("xdot", loop.rhs_held)], R.bindings()),
            function(f"switching_{name}", ins, [("s", loop.switching)], R.bindings()),
        )
        step = etdrk4_step(rhs, n, len(CL.PARAMS), nd, held=held)
        step = ca.Function(f"step_{name}", step.sx_in(), step.call(step.sx_in()), step.name_in(), step.name_out())
        out += [rhs, lam, outputs, step]
        plant = plant_expression(loop.reduced)
        out.append(
            function(
                f"plant_{name}",
                [("x", sym.PLANT_STATE), ("U", tuple(P.voltage)), ("tau_d", tuple(P.tau_d)), ("tau_v", tuple(P.tau_v)),
                 ("p_plant", plant_params())],
                [("xdot", plant)],
            )
        )  # fmt: skip
    # the controller as a robot runs it: one forward-Euler step per control period, and each plant
    # with the voltages held between updates (sampled.py)
    out.append(controller_step(loops["derived"]))
    out.append(controller_increment(loops["derived"]))
    out.append(reference_generator())
    out.append(function("clock_frequency", [("p", CL.PARAMS)], [("nu", sp.Matrix([sampled.clock_frequency()]))]))
    for name, loop in loops.items():
        out += held_functions(f"zoh_{name}", sampled.held_loop(loop), sampled.held_monitor(loop))
    out += linearised_functions(loops["derived"])
    # kinematic law (22) with h_d' and h_d'', at the reference's r = [v_ref, w_ref, v_ref', w_ref']
    ep_expr = K.posture_error()
    sub = dict(zip(K.ep, ep_expr))
    kin = [ep_expr, K.kinematic_law().subs(sub), K.desired_acceleration().subs(sub)]
    out.append(
        function(
            "kinematic_law",
            [("q", tuple(P.q)), ("q_ref", tuple(K.q_ref)), ("hdot", tuple(P.hdot)), ("r", sym.REF_VALUES),
             ("p_kin", _params_of(*kin, exclude=sym.REF_VALUES))],
            list(zip(("e_p", "hd_dot", "hd_ddot"), kin)),
        )
    )  # fmt: skip
    # the reference speeds of every shape at time t (the MuJoCo controller, feasibility)
    ref = R.reference_values()
    qr_dot = sp.Matrix([ref[0] * sp.cos(sym.th_r), ref[0] * sp.sin(sym.th_r), ref[1]])  # (10)
    out.append(
        function(
            "reference",
            [T, ("theta_ref", (sym.th_r,)), ("p", CL.PARAMS), ("d", tuple(R.D_DATA))],
            [("r", ref), ("q_ref_dot", qr_dot)],
        )
    )
    # the plant's inverse dynamics: the voltages, currents and wheel speeds that a motion needs
    for name, loop in loops.items():
        U, current, phidot = P.inverse_dynamics(loop.reduced)
        out.append(
            function(
                f"inverse_dynamics_{name}",
                [("theta", (sym.theta,)), ("hdot", tuple(P.hdot)), ("hddot", (sym.vd, sym.wd)), ("p_plant", plant_params())],
                [("U", U), ("I", current), ("phidot", phidot)],
            )
        )  # fmt: skip
    # SAB control (63) and adaptation (65), both channels
    ch = CL.CH
    law = sp.Matrix([sab.control_law(c, sign_fn=lambda z: P.smooth_sign(z, sym.eps_s)) for c in ch])
    adapt = sp.Matrix([*sab.adaptation_law(ch[0]), *sab.adaptation_law(ch[1])])
    V3t = sp.Matrix([sab.V3_tracking(ch[0]) + sab.V3_tracking(ch[1])])
    out.append(
        function(
            "sab_law",
            [T, ("z1", tuple(c.z1 for c in ch)), ("e", tuple(c.z2 for c in ch)), ("edot", tuple(c.z3 for c in ch)),
             ("hd_ddot", tuple(c.hdd_d for c in ch)), ("theta_hat", (*ch[0].theta_hat, *ch[1].theta_hat)),
             ("p_sab", _params_of(law, adapt, V3t))],
            [("U", law), ("theta_hat_dot", adapt), ("V3_track", V3t)],
        )
    )  # fmt: skip
    if comparisons is None:
        out += [f for cl in comparison.loops() for f in comparison_functions(cl)]
    else:
        out += comparisons()
    out.append(
        function("lyapunov_k", [("e_p", tuple(K.ep)), ("kb", (sym.k_b,))], [("V_k", sp.Matrix([K.lyapunov_k()]))])
    )
    return out


def controller_step(loop: CL.Loop) -> ca.Function:
    """controller_step(t_k, xc_k, m_k, q_ref_k, p, d_k, T_c) -> (U_k, xc_{k+1}); the controller reads no
    plant state but the measured ones (a DeriveError otherwise)."""
    try:
        sampled.check_free_of_the_plant(loop)
    except ValueError as exc:
        raise DeriveError(f"controller_step: {exc}") from None
    U, nxt = sampled.step(loop)
    ins = [("t", (sym.t,)), ("xc", sampled.STATE), ("m", sampled.MEASURED), ("q_ref", sampled.REFERENCE),
           ("p", CL.PARAMS), ("d", tuple(R.D_DATA)), ("T_c", (sampled.T_c,))]  # fmt: skip
    return function("controller_step", ins, [("y", U), ("xc_next", nxt)], R.bindings())


def controller_increment(loop: CL.Loop) -> ca.Function:
    """controller_increment(...) -> (U_k, T_c f(t_k, xc_k, m_k)): controller_step's outputs and the
    increment its states take, not yet added: the export adds it by a compensated sum, so that in
    float a slow integrator (Theta_hat adapting by less than an ulp per period) keeps moving."""
    U, nxt = sampled.step(loop)
    ins = [("t", (sym.t,)), ("xc", sampled.STATE), ("m", sampled.MEASURED), ("q_ref", sampled.REFERENCE),
           ("p", CL.PARAMS), ("d", tuple(R.D_DATA)), ("T_c", (sampled.T_c,))]  # fmt: skip
    return function("controller_increment", ins, [("y", U), ("dxc", nxt - sp.Matrix(sampled.STATE))], R.bindings())


def _with_jacobians(f: ca.Function, name: str, jacobians: dict[str, tuple[str, str]]) -> ca.Function:
    """f's outputs and, by name, the Jacobians of an output with respect to an input (CasADi's AD)."""
    sx = [ca.SX.sym(f.name_in(i), f.size1_in(i)) for i in range(f.n_in())]
    outs = f(*sx)
    outs = list(outs) if isinstance(outs, (list, tuple)) else [outs]
    of = {f.name_out(i): outs[i] for i in range(f.n_out())}
    wrt = {f.name_in(i): sx[i] for i in range(f.n_in())}
    jac = [ca.jacobian(of[o], wrt[i]) for o, i in jacobians.values()]
    return ca.Function(name, sx, [*outs, *jac], f.name_in(), [*f.name_out(), *jacobians])


def linearised_functions(loop: CL.Loop) -> list[ca.Function]:
    """The loop in error coordinates with its Jacobian, its equilibrium, and the sampled loop's
    parts with theirs (linearised.py): what wmrsab.analysis linearises, on the derived plant."""
    ins = [("t", (sym.t,)), ("xi", linearised.STATE), ("p", CL.PARAMS), ("d", tuple(R.D_DATA))]
    heading = ("heading", (linearised.HEADING,))
    rates = function("error_loop", [*ins, heading], [("xi_dot", linearised.error_rates(loop))], R.bindings())
    held, jump, U = linearised.sampled_parts(loop)
    parts = function(
        "sampled_error_loop", [*ins, ("U_hold", sampled.U_HOLD), heading], [("F_h", held), ("c", jump), ("U", U)],
        R.bindings(),
    )  # fmt: skip
    eq = function("error_equilibrium", [("p", CL.PARAMS), ("free", linearised.FREE), heading],
                  [("xi", linearised.equilibrium(loop))])  # fmt: skip
    return [
        _with_jacobians(rates, "error_loop", {"A": ("xi_dot", "xi")}),
        eq,
        _with_jacobians(
            parts, "sampled_error_loop",
            {"A_h": ("F_h", "xi"), "B_h": ("F_h", "U_hold"), "G": ("U", "xi"), "C": ("c", "xi")},
        ),
    ]  # fmt: skip


def layout_header() -> str:
    """The sizes driver.c shares with model.json, as its macros: a size changed in derive/ reaches
    the compiled driver through this file, never through a number typed into it."""
    sizes = {
        "WMRSAB_ND": (len(R.D_NAMES), "the data input d: a path's derivatives at time t"),
        "WMRSAB_N_POSITION": (len(R.P_NAMES), "a spline's position at t, less its start (the reference generator)"),
        "WMRSAB_N_MEASURED": (
            len(sampled.MEASURED),
            "what the controller measures: " + ", ".join(sampled.MEASURED_NAMES),
        ),
        "WMRSAB_N_REFERENCE": (len(sampled.REFERENCE), "q_ref: " + ", ".join(sampled.REFERENCE_NAMES)),
    }
    body = "".join(f"#define {k} {n} /* {why} */\n" for k, (n, why) in sizes.items())
    return "/* Generated by derive/emit.py: the sizes the driver shares with model.json. Do not edit. */\n" + body


def reference_generator() -> ca.Function:
    """reference_posture(t, q_ref(0), theta_ref_prev, p, d, p_pos) -> q_ref(t): the trajectory as a
    robot's controller computes it (reference.posture), for the export and the sampled loops."""
    ins = [("t", (sym.t,)), ("q_ref0", tuple(R.START)), ("theta_ref_prev", (R.HEADING_BEFORE,)), ("p", CL.PARAMS),
           ("d", tuple(R.D_DATA)), ("p_pos", tuple(R.P_DATA))]  # fmt: skip
    return function("reference_posture", ins, [("q_ref", R.posture())])


def held_functions(name: str, rhs: sp.Matrix, monitor: sp.Matrix) -> list[ca.Function]:
    """closed_loop_, stiff_, outputs_ (the state itself), monitor_ and step_ (ETDRK4) of a plant with
    U held: what the driver integrates between controller updates."""
    ins = [("t", (sym.t,)), ("x", sampled.ZOH_STATE), ("p", sampled.ZOH_PARAMS), ("d", tuple(R.D_DATA))]
    n, npar, nd = len(sampled.ZOH_STATE), len(sampled.ZOH_PARAMS), len(R.D_DATA)
    f = function(f"closed_loop_{name}", ins, [("xdot", rhs)], R.bindings())
    outputs = function(f"outputs_{name}", ins, [("y", sp.Matrix(sampled.ZOH_STATE))])
    watch = function(f"monitor_{name}", ins, [("m", monitor)], R.bindings())
    step = etdrk4_step(f, n, npar, nd)
    step = ca.Function(f"step_{name}", step.sx_in(), step.call(step.sx_in()), step.name_in(), step.name_out())
    return [f, linear_part(f, n, npar, nd, f"stiff_{name}"), outputs, watch, step]


def comparison_functions(cl: comparison.ComparisonLoop) -> list[ca.Function]:
    """closed_loop_, stiff_ (empty: not stiff), outputs_ and step_ (RK4) of a torque-plant loop."""
    ins = [("t", (sym.t,)), ("x", cl.state), ("p", cl.params), ("d", tuple(R.D_DATA))]
    n, npar, nd = len(cl.state), len(cl.params), len(R.D_DATA)
    rhs = function(f"closed_loop_{cl.name}", ins, [("xdot", cl.rhs)], R.bindings())
    outputs = function(f"outputs_{cl.name}", ins, [("y", cl.outputs)], R.bindings())
    watch = function(f"monitor_{cl.name}", ins, [("m", cl.outputs)], R.bindings())  # every output, densely
    step = etdrk4_step(rhs, n, npar, nd, block=())
    step = ca.Function(f"step_{cl.name}", step.sx_in(), step.call(step.sx_in()), step.name_in(), step.name_out())
    return [rhs, linear_part(rhs, n, npar, nd, f"stiff_{cl.name}", block=()), outputs, watch, step]


def unused_parameters(loops: dict[str, CL.Loop]) -> list[str]:
    """Declared parameters that no emitted expression uses (a declaration with no use in the model)."""
    used = set().union(
        *(lp.rhs.free_symbols | lp.outputs.free_symbols | lp.monitor.free_symbols for lp in loops.values())
    )
    used |= R.free_symbols()
    for cl in comparison.loops():
        used |= set(cl.params)
    return [str(p) for p in declared() if p not in used]


class _Printer(PythonCodePrinter):
    def _print_sign(self, expr: sp.Expr) -> str:
        return f"_sign({self._print(expr.args[0])})"


def numpy_module(loops: dict[str, CL.Loop]) -> str:
    """Plain-Python/NumPy right-hand sides (the SciPy baseline and an independent back end)."""
    lines = [
        '"""Generated by derive/emit.py: closed-loop right-hand sides as plain Python. Do not edit."""',
        "import math",
        "",
        "def _sign(x):",
        "    return 1.0 if x > 0 else (-1.0 if x < 0 else 0.0)",
        "",
    ]
    printer = _Printer({"fully_qualified_modules": True}).doprint
    for name, loop in loops.items():
        repl, (red,) = sp.cse(loop.rhs, symbols=sp.numbered_symbols("c"))
        repl = list(R.bindings().items()) + repl  # v_ref(t), w_ref(t), ... first
        lines.append(f"def closed_loop_{name}(t, x_, p_, d_):")
        lines += [f"    {x} = x_[{i}]" for i, x in enumerate(CL.STATE)]
        lines += [f"    {x} = p_[{i}]" for i, x in enumerate(CL.PARAMS)]
        lines += [f"    {x} = d_[{i}]" for i, x in enumerate(R.D_DATA)]
        for x, e in repl:
            lines.append(f"    {x} = {printer(e)}")
        lines.append("    return [" + ", ".join(printer(e) for e in red) + "]")
        lines.append("")
    return "\n".join(lines) + "\n"


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def input_hashes() -> dict[str, str]:
    return {p.name: _sha(p) for p in sorted(DERIVE_DIR.glob("*.py"))}


def _read_by(funcs: list[ca.Function], names: tuple[str, ...]) -> list[str]:
    """The loop parameters that any output of the named functions depends on (structurally: the
    others are not in their expression graphs, so no value of theirs can change an output)."""
    by_name = {f.name(): f for f in funcs}
    read = set()
    for n in names:
        f = by_name[n]
        outs = [f.name_out(i) for i in range(f.n_out())]
        read |= {i for i, dep in enumerate(f.which_depends("p", outs, 1, False)) if dep}
    return [name for i, name in enumerate(CL.PARAM_NAMES) if i in read]


HERE_PARTS = (
    "kinematic",
    "time_varying_reference",
    "controller",
)  # rows this process computes while the forked one computes the rest


def _beside() -> tuple[dict[str, list], list[ca.Function]]:
    """What needs none of the plant loops: most of the SymPy model's rows (by part) and the
    comparison controllers' functions."""
    parts = tuple(p for p in checks.ROW_PARTS if p not in HERE_PARTS)
    return checks.rows_of(parts), [f for cl in comparison.loops() for f in comparison_functions(cl)]


class _Now:
    """_beside() computed here, when no second process can be had."""

    def __init__(self) -> None:
        self.value = _beside()

    def get(self) -> tuple[list, list[ca.Function]]:
        return self.value


def _computed_beside():
    """_beside() in a forked process while this one builds, emits and checks the plant loops: they
    share nothing but their inputs, and a second core does one while the first does the other. Rows
    are strings and functions serialize: the same rows and functions, in the same order, as computed
    here. WMRSAB_DERIVE_SERIAL=1, or no fork, computes them here."""
    if os.environ.get("WMRSAB_DERIVE_SERIAL") == "1" or "fork" not in multiprocessing.get_all_start_methods():
        return None, _Now()
    pool = multiprocessing.get_context("fork").Pool(1)
    return pool, pool.apply_async(_beside)


def write_all(out: Path) -> tuple[list[str], list[str]]:
    """Regenerate everything into out/. Returns the files written and the gate's failures."""
    out.mkdir(parents=True, exist_ok=True)
    pool, beside = _computed_beside()
    try:
        return _write_all(out, beside)
    finally:
        if pool is not None:
            pool.terminate()
            pool.join()


def _write_all(out: Path, beside) -> tuple[list[str], list[str]]:
    loops = _loops()
    # before the functions, which wait for the forked process's comparison functions: this process
    # works while that one still does
    long_run = [replace(r, group="law") for r in long_run_rows(loops["derived"])]
    here = checks.rows_of(HERE_PARTS)
    funcs = functions(loops, lambda: beside.get()[1])
    gen = ca.CodeGenerator(f"{C_NAME}.c", {"with_header": True, "casadi_real": "double", "casadi_int": "long long int"})
    for f in funcs:
        gen.add(f)
    gen.generate(str(out) + "/")
    loops_emitted = [*VARIANTS, *(cl.name for cl in comparison.loops()), *(f"zoh_{v}" for v in VARIANTS)]
    (out / "wmrsab_variants.h").write_text(
        "/* Generated by derive/emit.py: the closed loops the driver runs. Do not edit. */\n"
        + "".join(f"VARIANT({name})\n" for name in loops_emitted)
    )
    (out / "wmrsab_layout.h").write_text(layout_header())
    (out / "casadi").mkdir(exist_ok=True)
    for f in funcs:
        f.save(str(out / "casadi" / f"{f.name()}.casadi"))
    (out / "numpy_model.py").write_text(numpy_module(loops))
    model = {
        "wheel_convention": "1 = left, 2 = right",
        "state": list(CL.STATE_NAMES),
        "params": list(CL.PARAM_NAMES),
        "plant_state": list(sym.PLANT_STATE_NAMES),
        "armature_currents": list(sym.CURRENT_NAMES),
        "plant_params": [str(p) for p in plant_params()],
        "kin_params": list(_PARAM_INPUTS["kinematic_law"]["p_kin"]),
        "sab_params": list(_PARAM_INPUTS["sab_law"]["p_sab"]),
        "parameters": [e.as_json() for e in TABLE],
        "outputs": list(CL.OUTPUT_NAMES),
        "variants": list(VARIANTS),
        # what the driver watches at every accepted step of each loop (monitor_<loop>): peaks, time above 0
        "monitors": {
            **{v: list(CL.MONITOR_NAMES) for v in VARIANTS},
            **{f"zoh_{v}": list(CL.HELD_MONITOR_NAMES) for v in VARIANTS},
            **{cl.name: list(cl.output_names) for cl in comparison.loops()},
        },
        "stiff_block": list(BLOCK),
        "reference_data": list(R.D_NAMES),  # the data input d: a path's derivatives at time t
        "comparison_loops": {
            cl.name: {
                "state": [str(v) for v in cl.state],
                "params": [str(v) for v in cl.params],
                "outputs": list(cl.output_names),
                "not_modelled": list(cl.not_modelled),
            }
            for cl in comparison.loops()
        },
        "series": documented(_series_names(comparison.loops())),
        "controller": {  # the discrete controller step (sampled.py): its state, measurement and outputs
            "function": "controller_step",
            # the export's form: the same outputs, and the states' increments for a compensated sum
            "increment": "controller_increment",
            # the parameters it and the generator read (the export's parameter struct): the others
            # (robot, motors, disturbances) are the simulation's, absent from their expression graphs
            "params": _read_by(funcs, ("controller_increment", "reference_posture", "clock_frequency")),
            "state": list(sampled.STATE_NAMES),
            "measured": list(sampled.MEASURED_NAMES),
            "reference": list(sampled.REFERENCE_NAMES),
            "outputs": list(sampled.OUTPUT_NAMES),
            # q_ref(t_k) as the controller computes it (reference.posture): the caller carries the
            # generator's last heading, and hands it a spline's position beside its derivatives d
            "generator": {
                "function": "reference_posture",
                "start": [str(v) for v in R.START],
                "carried": str(R.HEADING_BEFORE),
                "position_data": list(R.P_NAMES),
                # nu: step and generator repeat after 2 pi / nu (0: never); the export's clock stays within it
                "clock_frequency": "clock_frequency",
            },
            # the plant between updates, U held: one loop per plant variant, U_hold its last parameters
            "held_loops": {
                f"zoh_{v}": {"state": list(sampled.ZOH_STATE_NAMES), "params": list(sampled.ZOH_PARAM_NAMES)}
                for v in VARIANTS
            },
        },
        # the loop in error coordinates at its equilibrium (linearised.py): the analysis's functions, its
        # states, and the continuum of equilibria (the higher Taylor coefficients), which it leaves out
        "linearised": {
            "loop": "error_loop",
            "equilibrium": "error_equilibrium",
            "sampled": "sampled_error_loop",
            "state": list(linearised.STATE_NAMES),
            "free": list(linearised.FREE_NAMES),
        },
        "step_coefficients": list(COEFFICIENTS),
        "max_taylor_orders": list(sab.MAX_ORDERS),
        "default_taylor_orders": list(sab.DEFAULT_ORDERS),
        "functions": {
            f.name(): {
                "in": [[f.name_in(i), f.size1_in(i)] for i in range(f.n_in())],
                "out": [[f.name_out(i), f.size1_out(i)] for i in range(f.n_out())],
            }
            for f in funcs
        },
    }
    (out / "model.json").write_text(json.dumps(model, indent=1) + "\n")
    (out / "PARAMETERS.md").write_text(parameters_markdown())
    rows = long_run + loop_rows(funcs) + linearised_rows(funcs)
    model_rows = {**beside.get()[0], **here}
    rows = [r for part in checks.ROW_PARTS for r in model_rows[part]] + rows
    (out / "VERIFICATION.md").write_text(checks.markdown(rows))
    failures = unexpected(rows) + [
        f"parameter {name} is declared in derive/parameters.py but used by no emitted function"
        for name in unused_parameters(loops)
    ]
    files = sorted(str(p.relative_to(out)) for p in out.rglob("*") if p.is_file() and p.name != "manifest.json")
    manifest = {
        "inputs": input_hashes(),
        "outputs": {f: _sha(out / f) for f in files},
        "sympy": sp.__version__,
        "casadi": ca.__version__,
        "gate_failures": failures,  # checks whose outcome differs from derive/expected.py
    }
    (out / "manifest.json").write_text(json.dumps(manifest, indent=1, sort_keys=True) + "\n")
    return files, failures
