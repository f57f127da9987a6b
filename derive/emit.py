"""Emission: CasADi functions, their C code, serialized CasADi, a NumPy reference, the manifest."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import casadi as ca
import sympy as sp
from sympy.printing.pycode import PythonCodePrinter

from derive import checks, comparison, sab
from derive import closed_loop as CL
from derive import kinematics as K
from derive import plant as P
from derive import symbols as s
from derive.casadi_bridge import matrix_to_casadi
from derive.integrator import BLOCK, COEFFICIENTS, etdrk4_step, linear_part

DERIVE_DIR = Path(__file__).resolve().parent
C_NAME = "wmrsab_model"
VARIANTS = ("derived", "printed")


def _sx(name: str, syms) -> tuple[ca.SX, dict]:
    v = ca.SX.sym(name, len(syms))
    return v, {sym: v[i] for i, sym in enumerate(syms)}


def _loops() -> dict[str, CL.Loop]:
    return {"derived": CL.build(P.derived_variant()), "printed": CL.build(P.printed_variant())}


def functions(loops: dict[str, CL.Loop]) -> list[ca.Function]:
    """Every emitted function. Parameters are inputs, never constants."""
    out: list[ca.Function] = []
    t = ca.SX.sym("t")
    env_t = {s.t: t}
    X, env_x = _sx("x", CL.STATE)
    Pv, env_p = _sx("p", CL.PARAMS)
    env = {**env_t, **env_x, **env_p}
    n = len(CL.STATE)
    for name, loop in loops.items():
        rhs = ca.Function(
            f"closed_loop_{name}", [t, X, Pv], [matrix_to_casadi(loop.rhs, env)], ["t", "x", "p"], ["xdot"]
        )
        lam = linear_part(rhs, n, len(CL.PARAMS), f"stiff_{name}")
        outputs = ca.Function(
            f"outputs_{name}", [t, X, Pv], [matrix_to_casadi(loop.outputs, env)], ["t", "x", "p"], ["y"]
        )
        step = etdrk4_step(rhs, n, len(CL.PARAMS))
        step = ca.Function(f"step_{name}", step.sx_in(), step.call(step.sx_in()), step.name_in(), step.name_out())
        out += [rhs, lam, outputs, step]
        # the plant alone
        xp, env_xp = _sx("x", s.PLANT_STATE)
        u, env_u = _sx("U", P.voltage)
        td, env_td = _sx("tau_d", P.tau_d)
        tv, env_tv = _sx("tau_v", P.tau_v)
        pp, env_pp = _sx("p_plant", s.PLANT_PARAMS)
        plant = P.plant_rhs(loop.reduced).subs(P.friction_substitution())
        env_plant = {**env_xp, **env_u, **env_td, **env_tv, **env_pp}
        out.append(
            ca.Function(
                f"plant_{name}",
                [xp, u, td, tv, pp],
                [matrix_to_casadi(plant, env_plant)],
                ["x", "U", "tau_d", "tau_v", "p_plant"],
                ["xdot"],
            )
        )
    # kinematic law (22) with h_d' and h_d''
    q, env_q = _sx("q", P.q)
    qr, env_qr = _sx("q_ref", K.q_ref)
    hd, env_hd = _sx("hdot", P.hdot)
    pk, env_pk = _sx("p_kin", CL.KIN_PARAMS)
    ep_expr = K.posture_error()
    sub = dict(zip(K.ep, ep_expr))
    env_k = {**env_q, **env_qr, **env_hd, **env_pk}
    out.append(
        ca.Function(
            "kinematic_law",
            [q, qr, hd, pk],
            [
                matrix_to_casadi(ep_expr, env_k),
                matrix_to_casadi(K.kinematic_law().subs(sub), env_k),
                matrix_to_casadi(K.desired_acceleration().subs(sub), env_k),
            ],
            ["q", "q_ref", "hdot", "p_kin"],
            ["e_p", "hd_dot", "hd_ddot"],
        )
    )
    # SAB control (63) and adaptation (65), both channels
    ch = CL.CH
    z1, env_z1 = _sx("z1", [c.z1 for c in ch])
    z2, env_z2 = _sx("e", [c.z2 for c in ch])
    z3, env_z3 = _sx("edot", [c.z3 for c in ch])
    hdd, env_hdd = _sx("hd_ddot", [c.hdd_d for c in ch])
    th, env_th = _sx("theta_hat", list(ch[0].theta_hat) + list(ch[1].theta_hat))
    ps, env_ps = _sx("p_sab", CL.SAB_PARAMS)
    env_s = {**env_t, **env_z1, **env_z2, **env_z3, **env_hdd, **env_th, **env_ps}
    law = sp.Matrix([sab.control_law(c, sign_fn=lambda z: P.smooth_sign(z, s.eps_s)) for c in ch])
    adapt = sp.Matrix([*sab.adaptation_law(ch[0]), *sab.adaptation_law(ch[1])])
    V3t = sp.Matrix([sab.V3_tracking(ch[0]) + sab.V3_tracking(ch[1])])
    out.append(
        ca.Function(
            "sab_law",
            [t, z1, z2, z3, hdd, th, ps],
            [matrix_to_casadi(law, env_s), matrix_to_casadi(adapt, env_s), matrix_to_casadi(V3t, env_s)],
            ["t", "z1", "e", "edot", "hd_ddot", "theta_hat", "p_sab"],
            ["U", "theta_hat_dot", "V3_track"],
        )
    )
    for cl in comparison.loops():
        out += comparison_functions(cl)
    ep_sym, env_ep = _sx("e_p", K.ep)
    pkb, env_kb = _sx("kb", [s.k_b])
    out.append(
        ca.Function(
            "lyapunov_k",
            [ep_sym, pkb],
            [matrix_to_casadi(sp.Matrix([K.lyapunov_k()]), {**env_ep, **env_kb})],
            ["e_p", "kb"],
            ["V_k"],
        )
    )
    return out


def comparison_functions(cl: comparison.ComparisonLoop) -> list[ca.Function]:
    """closed_loop_, stiff_ (empty: not stiff), outputs_ and step_ (RK4) of a torque-plant loop."""
    t = ca.SX.sym("t")
    X, env_x = _sx("x", cl.state)
    Pv, env_p = _sx("p", cl.params)
    env = {s.t: t, **env_x, **env_p}
    n, npar = len(cl.state), len(cl.params)
    rhs = ca.Function(f"closed_loop_{cl.name}", [t, X, Pv], [matrix_to_casadi(cl.rhs, env)], ["t", "x", "p"], ["xdot"])
    outputs = ca.Function(f"outputs_{cl.name}", [t, X, Pv], [matrix_to_casadi(cl.outputs, env)], ["t", "x", "p"], ["y"])
    step = etdrk4_step(rhs, n, npar, block=())
    step = ca.Function(f"step_{cl.name}", step.sx_in(), step.call(step.sx_in()), step.name_in(), step.name_out())
    return [rhs, linear_part(rhs, n, npar, f"stiff_{cl.name}", block=()), outputs, step]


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
        lines.append(f"def closed_loop_{name}(t, x_, p_):")
        lines += [f"    {sym} = x_[{i}]" for i, sym in enumerate(CL.STATE)]
        lines += [f"    {sym} = p_[{i}]" for i, sym in enumerate(CL.PARAMS)]
        for sym, e in repl:
            lines.append(f"    {sym} = {printer(e)}")
        lines.append("    return [" + ", ".join(printer(e) for e in red) + "]")
        lines.append("")
    return "\n".join(lines) + "\n"


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def input_hashes() -> dict[str, str]:
    return {p.name: _sha(p) for p in sorted(DERIVE_DIR.glob("*.py"))}


def write_all(out: Path) -> list[str]:
    """Regenerate everything into out/. Returns the list of files written."""
    out.mkdir(parents=True, exist_ok=True)
    loops = _loops()
    funcs = functions(loops)
    gen = ca.CodeGenerator(f"{C_NAME}.c", {"with_header": True, "casadi_real": "double", "casadi_int": "long long int"})
    for f in funcs:
        gen.add(f)
    gen.generate(str(out) + "/")
    (out / "casadi").mkdir(exist_ok=True)
    for f in funcs:
        f.save(str(out / "casadi" / f"{f.name()}.casadi"))
    (out / "numpy_model.py").write_text(numpy_module(loops))
    model = {
        "wheel_convention": "1 = left, 2 = right",
        "state": list(CL.STATE_NAMES),
        "params": list(CL.PARAM_NAMES),
        "plant_state": list(s.PLANT_STATE_NAMES),
        "plant_params": [str(p) for p in s.PLANT_PARAMS],
        "kin_params": [str(p) for p in CL.KIN_PARAMS],
        "sab_params": [str(p) for p in CL.SAB_PARAMS],
        "outputs": list(CL.OUTPUT_NAMES),
        "variants": list(VARIANTS),
        "stiff_block": list(BLOCK),
        "comparison_loops": {
            cl.name: {
                "state": [str(v) for v in cl.state],
                "params": [str(v) for v in cl.params],
                "outputs": list(cl.output_names),
            }
            for cl in comparison.loops()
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
    (out / "VERIFICATION.md").write_text(checks.markdown(checks.all_rows()))
    files = sorted(str(p.relative_to(out)) for p in out.rglob("*") if p.is_file() and p.name != "manifest.json")
    manifest = {
        "inputs": input_hashes(),
        "outputs": {f: _sha(out / f) for f in files},
        "sympy": sp.__version__,
        "casadi": ca.__version__,
    }
    (out / "manifest.json").write_text(json.dumps(manifest, indent=1, sort_keys=True) + "\n")
    return files
