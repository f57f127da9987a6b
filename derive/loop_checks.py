"""Checks on the assembled closed loop as emitted: the CasADi functions that become the C code.

The identity checks in checks.py prove the pieces (plant, law, Lyapunov functions) one by one;
these prove that the pieces were put together as the proofs assume, on the very expression graph
that runs. Each evaluates both sides at seeded random states and parameters (sign switching,
no saturation, every Taylor term on) and passes when they agree to 1e-9 relative.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from derive import closed_loop as CL
from derive import reference as R
from derive import sab
from derive.parameters import entry_of
from derive.verification import HOLDS, Row

N_POINTS = 12
RTOL = 1e-9


def _index(names, name: str) -> int:
    return list(names).index(name)


def _sample_params(rng: np.random.Generator, path: bool, symbols=None) -> np.ndarray:
    """Defaults scaled by a random factor in [0.7, 1.3]; signs as printed (0 widths, no clipping);
    the reference a circle, or (path) the figure-eight in closed form. symbols: the loop's
    parameters by default, or any list of declared inputs."""
    p = []
    for sym in CL.PARAMS if symbols is None else symbols:
        e = entry_of(sym)
        if e.rule == "taylor_mask":
            p.append(1.0)
        elif e.rule == "path_mode":
            p.append(1.0 if path else 0.0)
        elif e.rule in ("switching_width", "friction_width") or e.key in ("saturation", "current_limit"):
            p.append(0.0)
        else:
            k = list(e.symbol_names()).index(str(sym))
            base = e.default[k] if isinstance(e.default, tuple) else float(e.default)
            base = base if base != 0 else rng.uniform(-0.5, 0.5) if e.domain == "real" else rng.uniform(0.1, 0.5)
            p.append(float(base) * rng.uniform(0.7, 1.3))
    return np.array(p)


def _sample_state(rng: np.random.Generator) -> np.ndarray:
    x = rng.uniform(-1.5, 1.5, len(CL.STATE))
    x[_index(CL.STATE_NAMES, "v")] = rng.uniform(0.05, 0.5)
    return x


class _Loop:
    """Symbolic handles on one emitted loop: its state X, time t, parameters P, rhs f and outputs y."""

    def __init__(self, name: str, funcs: dict[str, ca.Function]):
        self.name = name
        self.f_rhs, self.f_out = funcs[f"closed_loop_{name}"], funcs[f"outputs_{name}"]
        self.f_plant = funcs[f"plant_{name}"]
        self.t, self.X, self.P = ca.SX.sym("t"), ca.SX.sym("x", len(CL.STATE)), ca.SX.sym("p", len(CL.PARAMS))
        self.D = ca.SX.zeros(len(R.D_DATA))  # no spline data: circle or the closed-form figure-eight
        self.f = self.f_rhs(self.t, self.X, self.P, self.D)
        self.y = self.f_out(self.t, self.X, self.P, self.D)

    def x(self, name: str) -> ca.SX:
        return self.X[_index(CL.STATE_NAMES, name)]

    def out(self, name: str) -> ca.SX:
        return self.y[_index(CL.OUTPUT_NAMES, name)]

    def p(self, name: str) -> ca.SX:
        return self.P[_index(CL.PARAM_NAMES, name)]

    def rate(self, expr: ca.SX) -> ca.SX:
        """d/dt expr(t, X) along the loop's own right-hand side."""
        return ca.jtimes(expr, self.X, self.f) + ca.jacobian(expr, self.t)


def _agree(name: str, lhs: ca.SX, rhs: ca.SX, loop: _Loop, extra: list[ca.SX] = (), seed: int = 0) -> float:
    """The largest relative gap |lhs - rhs| / (1 + |lhs| + |rhs|) over the seeded points."""
    fn = ca.Function(name, [loop.t, loop.X, loop.P, *extra], [lhs, rhs])
    rng = np.random.default_rng(seed)
    worst = 0.0
    for k in range(N_POINTS):
        args = [rng.uniform(0, 10), _sample_state(rng), _sample_params(rng, path=k % 2 == 1)]
        args += [rng.uniform(-1, 1, e.numel()) for e in extra]
        a, b = (np.asarray(v, float).ravel() for v in fn(*args))
        worst = max(worst, float(np.max(np.abs(a - b) / (1 + np.abs(a) + np.abs(b)))))
    return worst


def _row(eq: str, what: str, gap: float, consequence: str, shapes: str = "circle and figure-eight") -> Row:
    ok = gap <= RTOL
    return Row(
        eq,
        f"{what} [emitted CasADi graph, {N_POINTS} seeded points ({shapes}), largest relative gap {gap:.1e}]",
        HOLDS if ok else "FAILS",
        "",
        "",
        "" if ok else consequence,
    )


def _channels(L: _Loop):
    """z1, z2, z3, s, the regressor Y and the law's inputs of each channel, from the loop itself."""
    out = []
    for i in (1, 2):
        k1, k2 = L.p(f"k1_{i}"), L.p(f"k2_{i}")
        z1, z2, z3 = L.x(f"z1_{i}"), L.out(f"e{i}"), L.out(f"edot{i}")
        sv = z3 + k1 * z2 + z1 + k2 * (z2 + k1 * z1)
        e0, de0 = L.p(f"e0_{i}"), L.p(f"edot0_{i}")
        m = sab.MAX_ORDERS
        entries = [ca.SX(1)]
        entries += [(z1 - e0 * L.t) ** q for q in range(1, m[0] + 1)]
        entries += [(z2 - e0) ** q for q in range(1, m[1] + 1)]
        entries += [(z3 - de0) ** q for q in range(1, m[2] + 1)]
        Y = ca.vertcat(*[L.p(f"mask_{j}") * e for j, e in enumerate(entries)])
        th_hat = ca.vertcat(*[L.x(f"thetahat{i}_{j}") for j in range(sab.n_theta())])
        out.append((i, z1, z2, z3, sv, Y, th_hat))
    return out


def v3_row(L: _Loop) -> Row:
    """V3' along the loop = (66) + sum_i s_i (eps_i - rho_i sign s_i), eps_i = H_i - Theta_i^T Y_i,
    H_i = U_i - h_i'' (34), for an arbitrary constant Theta."""
    thetas = [ca.SX.sym(f"Theta{i}", sab.n_theta()) for i in (1, 2)]
    V3, bound = ca.SX(0), ca.SX(0)
    hdd = {1: L.f[_index(CL.STATE_NAMES, "v")], 2: L.f[_index(CL.STATE_NAMES, "w")]}
    for (i, z1, z2, _z3, sv, Y, th_hat), Th in zip(_channels(L), thetas):
        k1, k2, k3 = L.p(f"k1_{i}"), L.p(f"k2_{i}"), L.p(f"k3_{i}")
        gam, rho = L.p(f"gamma_{i}"), L.p(f"rho_{i}")
        err = Th - th_hat
        V3 += z1**2 / 2 + (z2 + k1 * z1) ** 2 / 2 + sv**2 / 2 + ca.dot(err, err) / (2 * gam)
        eps = (L.out(f"U{i}") - hdd[i]) - ca.dot(Th, Y)
        bound += -k1 * z1**2 - k2 * (z2 + k1 * z1) ** 2 - k3 * sv**2 + sv * (eps - rho * ca.sign(sv))
    gap = _agree("v3_check", L.rate(V3), bound, L, thetas, seed=1)
    return _row(
        "(66)",
        f"[{L.name} loop] V3' (60) along the emitted closed loop = (66) + s (eps - rho sign s), eps = H - Theta^T Y, "
        "H = U - h'' of the loop, for arbitrary Theta",
        gap,
        "the loop as assembled and emitted is not the loop the stability proof is about: check how h_d'', "
        "the law (63), the adaptation (65) or the error states enter derive/closed_loop.py",
    )


def vk_row(L: _Loop) -> Row:
    """V_k' along the loop = (26) + e_p1 e1' + sin(e_p3)/k_b e2': (26) exactly when h' = h_d'."""
    ep = [L.out(f"e_p{k}") for k in (1, 2, 3)]
    kb, ka, kc, vr = L.p("kb"), L.p("ka"), L.p("kc"), L.out("v_ref")
    Vk = ep[0] ** 2 / 2 + ep[1] ** 2 / 2 + (1 - ca.cos(ep[2])) / kb
    rhs = (
        -ka * ep[0] ** 2
        - vr * kc / kb * ca.sin(ep[2]) ** 2
        + ep[0] * L.out("edot1")
        + ca.sin(ep[2]) / kb * L.out("edot2")
    )
    gap = _agree("vk_check", L.rate(Vk), rhs, L, seed=2)
    return _row(
        "(26)",
        f"[{L.name} loop] V_k' (24) along the emitted closed loop = derived (26) + e_p1 e1' + sin(e_p3) e2'/k_b "
        "(the tracking errors of the dynamic loop), so (26) when h' = h_d', with time-varying v_ref(t)",
        gap,
        "the reference robot, the posture error or the kinematic law of the emitted loop differ from (10)-(26)",
    )


def hdd_row(L: _Loop) -> Row:
    """The loop's h_d'' equals the time derivative of its h_d' along its own right-hand side."""
    lhs = ca.vertcat(L.out("hd_ddot1"), L.out("hd_ddot2"))
    rhs = L.rate(ca.vertcat(L.out("hd_dot1"), L.out("hd_dot2")))
    gap = _agree("hdd_check", lhs, rhs, L, seed=3)
    return _row(
        "(22)",
        f"[{L.name} loop] the loop's h_d'' equals d/dt of its h_d' (22) along the loop's own plant and reference",
        gap,
        "the feedforward h_d'' is not the derivative of the kinematic law along the motion",
    )


def _plant_at(L: _Loop, U: ca.SX) -> ca.SX:
    """plant_<variant>(x, U, tau_d (74), tau_v (75), its parameters) at the loop's state and time."""
    from derive.plant_inputs import plant_params  # the plant function's parameter order

    w = L.p("w_dist")
    tau_d = ca.vertcat(*[L.p(f"a1_{k}") + L.p(f"b1_{k}") * ca.sin(w * L.t) for k in (1, 2, 3)])
    tau_v = ca.vertcat(*[L.p(f"a2_{k}") + L.p(f"b2_{k}") * ca.sin(w * L.t) for k in (1, 2)])
    pp = ca.vertcat(*[L.p(str(sym)) for sym in plant_params()])
    return L.f_plant(L.X[: L.f_plant.size1_in(0)], U, tau_d, tau_v, pp)


def plant_rows_match(L: _Loop) -> Row:
    """The loop's plant rows are the plant function at the loop's own U, tau_d, tau_v."""
    lhs = L.f[: L.f_plant.size1_in(0)]
    rhs = _plant_at(L, ca.vertcat(L.out("U1"), L.out("U2")))
    gap = _agree("plant_check", lhs, rhs, L, seed=4)
    return _row(
        "(34)",
        f"[{L.name} loop] the loop's plant rows equal plant_{L.name}(x, U, tau_d (74), tau_v (75))",
        gap,
        "the loop drives a different plant from the one emitted (and checked) as plant_" + L.name,
    )


def saturation_row(L: _Loop) -> Row:
    """With saturation on, the applied U is the demanded U clipped to [-U_max, U_max] (both signs):
    U_max set well inside the demands, so that both bounds are hit at the seeded points."""
    u_lim = ca.SX.sym("u_lim")
    sat, umax = L.P[_index(CL.PARAM_NAMES, "sat_on")], L.P[_index(CL.PARAM_NAMES, "U_max")]
    limit = 0.01 + 0.2 * ca.fabs(u_lim)
    gaps = []
    for i in (1, 2):
        applied = ca.substitute(ca.substitute(L.out(f"U{i}"), sat, ca.SX(1)), umax, limit)
        demand = ca.substitute(L.out(f"U{i}_raw"), umax, limit)
        gaps.append(_agree(f"sat_check{i}", applied, ca.fmin(ca.fmax(demand, -limit), limit), L, [u_lim], seed=5))
    return _row(
        "(63)",
        f"[{L.name} loop] with simulation.saturation on, the applied U_i is the demanded U_i of (63) clipped to "
        "[-U_max, U_max]",
        max(gaps),
        "the saturation of the emitted loop is not the symmetric clip at +-U_max the scenario documents",
    )


def current_limit_row(L: _Loop) -> Row:
    """With the current limit on, the applied U is the demand clipped to E +- R I_max, E the voltage
    the motor row of plant_<variant> opposes at U = 0 (E = -(L i' + R i)): independent of the loop's
    own E. I_max set small enough that both bounds are hit at the seeded points."""
    scale = ca.SX.sym("i_scale")
    on, i_max = L.P[_index(CL.PARAM_NAMES, "cl_on")], L.P[_index(CL.PARAM_NAMES, "I_max")]
    limit = 0.01 + 0.5 * ca.fabs(scale)
    at_rest_voltage = _plant_at(L, ca.SX.zeros(2))
    R, Lm = L.p("R_m"), L.p("L_m")
    gaps = []
    for i in (1, 2):
        E = -(Lm * at_rest_voltage[_index(CL.STATE_NAMES, f"i{i}")] + R * L.x(f"i{i}"))
        applied = ca.substitute(ca.substitute(L.out(f"U{i}"), on, ca.SX(1)), i_max, limit)
        demand = L.out(f"U{i}_raw")
        expected = ca.fmin(ca.fmax(demand, E - R * limit), E + R * limit)
        gaps.append(_agree(f"current_limit_check{i}", applied, expected, L, [scale], seed=7))
    return _row(
        "(33)",
        f"[{L.name} loop] with simulation.current_limit on, the applied U_i is the demand of (63) clipped to "
        "E_i +- R I_max, E_i = -(L i_i' + R i_i) of the plant at U = 0 (so |i_i| <= I_max is invariant)",
        max(gaps),
        "the drive's current limit of the emitted loop does not keep |i| <= I_max: check derive/closed_loop.drive",
    )


def named_outputs_row(L: _Loop) -> Row:
    """Every output that bears a state's name is that state (e.g. i1, i2): not a swapped or other one."""
    both = [n for n in CL.OUTPUT_NAMES if n in CL.STATE_NAMES]
    lhs = ca.vertcat(*[L.out(n) for n in both])
    rhs = ca.vertcat(*[L.x(n) for n in both])
    return _row(
        "(29)",
        f"[{L.name} loop] the outputs named like states ({', '.join(both)}) equal those states",
        _agree("named_outputs", lhs, rhs, L, seed=6),
        "an output column carries another quantity than its name says (e.g. the wheels' currents swapped)",
    )


def inverse_dynamics_row(name: str, by_name: dict[str, ca.Function]) -> Row:
    """The plant driven by inverse_dynamics' U, at its current I and the motion's (theta, h'),
    undisturbed, has the motion's h'' and I' = 0 (L I' is what the inverse leaves out)."""
    from derive.plant_inputs import plant_params

    inv, plant = by_name[f"inverse_dynamics_{name}"], by_name[f"plant_{name}"]
    rng = np.random.default_rng(7)
    worst = 0.0
    for _ in range(N_POINTS):
        pp = _sample_params(rng, path=False, symbols=plant_params())
        theta, hdot, hddot = rng.uniform(-3, 3), rng.uniform([-0.5, -1.0], [0.5, 1.0]), rng.uniform(-1, 1, 2)
        U, current, _ = (np.asarray(v, float).ravel() for v in inv(theta, hdot, hddot, pp))
        x = np.array([0.0, 0.0, theta, 0.0, *hdot, *current])
        rates = np.asarray(plant(x, U, np.zeros(3), np.zeros(2), pp), float).ravel()
        want = np.array([*hddot, 0.0, 0.0])
        got = rates[4:8]
        worst = max(worst, float(np.max(np.abs(got - want) / (1 + np.abs(got) + np.abs(want)))))
    return _row(
        "(33)",
        f"[{name} plant] the plant driven by inverse_dynamics_{name}'s U at its I reproduces the motion's h'' "
        "with I' = 0 (the reference's feasibility figures rest on it)",
        worst,
        "the inverse dynamics is not the inverse of the plant (a sign or a factor of the back-EMF, the friction, "
        "the gear ratio): the reference's voltage demands are wrong",
    )


def _sampled_call(L: _Loop, step: ca.Function, T_c: ca.SX | None = None) -> tuple[ca.SX, ca.SX, ca.SX, ca.SX]:
    """The emitted controller step at the loop's state: its measurement and state read from X
    (the controller's arc is the plant's h1), a symbolic period T_c; returns (U, xc, xc_next, T_c)."""
    from derive import sampled

    T_c = ca.SX.sym("T_c") if T_c is None else T_c
    arc = {str(sampled.ARC): "h1"}
    xc = ca.vertcat(*[L.x(arc.get(n, n)) for n in sampled.STATE_NAMES])
    m = ca.vertcat(*[L.x(n) for n in sampled.MEASURED_NAMES])
    q_ref = ca.vertcat(*[L.x(n) for n in sampled.REFERENCE_NAMES])
    U, nxt = step(L.t, xc, m, q_ref, L.P, L.D, T_c)
    return U, xc, nxt, T_c


def held_row(L: _Loop, held: ca.Function) -> Row:
    """The plant with U held (what the driver integrates between updates), given the loop's own U,
    moves as the loop's plant and reference robot do."""
    from derive import sampled

    X = ca.vertcat(*[L.x(n) for n in sampled.ZOH_STATE_NAMES])
    p = ca.vertcat(L.P, L.out("U1"), L.out("U2"))
    lhs = held(L.t, X, p, L.D)
    rhs = ca.vertcat(*[L.f[_index(CL.STATE_NAMES, n)] for n in sampled.ZOH_STATE_NAMES])
    return _row(
        "(29)",
        f"[sampled, {L.name} loop] the plant with U held (closed_loop_zoh_{L.name}), given the loop's U, has the "
        "loop's plant and reference-robot rates",
        _agree("held_plant", lhs, rhs, L, seed=10),
        "the sampled loop integrates another plant than the continuous one (a voltage, disturbance or friction "
        "term lost or swapped when U is held)",
    )


def sampled_rows(L: _Loop, step: ca.Function, increment: ca.Function | None = None) -> list[Row]:
    """The discrete controller against the continuous loop it discretises: the same voltages at
    the same state, and forward Euler of the loop's own rates (consistent: order 1 as T_c -> 0);
    and the export's form of it (increment): the same outputs, its increment xc_{k+1} - xc_k."""
    from derive import sampled

    U, xc, nxt, T_c = _sampled_call(L, step)
    rows = []
    if increment is not None:
        U_i, dxc = _sampled_call(L, increment, T_c)[0::2]
        rows.append(
            _row(
                "(65)",
                f"[sampled, {L.name} loop] controller_increment (the export's) gives controller_step's outputs and "
                "its increment xc_{k+1} - xc_k, which the export adds by a compensated sum",
                _agree("sampled_increment", ca.vertcat(U_i, dxc), ca.vertcat(U, nxt - xc), L, extra=[T_c], seed=10),
                "the exported controller applies another law, or integrates otherwise, than the one simulated",
            )
        )
    loop_U = ca.vertcat(*[L.out(n) for n in sampled.OUTPUT_NAMES])
    law_rates = ca.vertcat(*[L.f[_index(CL.STATE_NAMES, n)] for n in sampled.STATE_NAMES[:-1]], L.x("v"))
    return [
        _row(
            "(63)",
            f"[sampled, {L.name} loop] controller_step's outputs ({', '.join(sampled.OUTPUT_NAMES)}) equal the loop's "
            "at the same state (measured pose and speeds, the controller's arc as h1)",
            _agree("sampled_U", U, loop_U, L, seed=8),
            "the emitted controller step reads another quantity than it measures (a swapped speed, the wrong arc), "
            "or applies another law than the loop",
        ),
        _row(
            "(65)",
            f"[sampled, {L.name} loop] controller_step is forward Euler of the loop: (xc_{{k+1}} - xc_k) / T_c equals the "
            "loop's rates of h_d, z1, Theta_hat and h1' = v (consistent: order 1 as T_c -> 0)",
            _agree("sampled_euler", (nxt - xc) / T_c, law_rates, L, extra=[T_c], seed=9),
            "the discrete controller does not converge to the continuous one as the period shrinks",
        ),
        *rows,
    ]


def generator_rows(L: _Loop, gen: ca.Function, reference: ca.Function) -> list[Row]:
    """The emitted reference generator against the emitted reference robot (10): its time
    derivative is (10) at its own heading, and at t = 0 it is the trajectory's start."""
    start, before = ca.SX.sym("q_ref0", 3), ca.SX.sym("theta_ref_prev")
    no_pos = ca.SX.zeros(2)
    q = gen(L.t, start, before, L.P, L.D, no_pos)
    _, q_dot = reference(L.t, q[2], L.P, L.D)
    # the figure-eight starts heading atan2(B, A) (reference.build), a circle or a line as given
    heading0 = ca.if_else(L.p("path_on") > 0.5, ca.atan2(L.p("B"), L.p("A")), start[2])
    s0 = ca.vertcat(start[0], start[1], heading0)
    q0 = gen(0, s0, heading0, L.P, L.D, no_pos)
    what = "[reference generator] reference_posture"
    return [
        _row(
            "(10)",
            f"{what}: d/dt q_ref(t) equals the reference robot (10) (reference's q_ref_dot) at its own heading, "
            "from any start and any last heading",
            _agree("generator_rate", ca.jacobian(q, L.t), q_dot, L, extra=[start, before], seed=11),
            "the controller tracks another trajectory than the continuous loop's reference robot",
        ),
        _row(
            "(10)",
            f"{what}: q_ref(0) is the trajectory's start",
            _agree("generator_start", q0, s0, L, extra=[start], seed=12),
            "the exported controller starts its reference elsewhere than the simulation",
        ),
    ]


def loop_rows(funcs: list[ca.Function]) -> list[Row]:
    by_name = {f.name(): f for f in funcs}
    rows = []
    for name in ("derived", "printed"):
        L = _Loop(name, by_name)
        rows += [
            v3_row(L),
            vk_row(L),
            hdd_row(L),
            plant_rows_match(L),
            saturation_row(L),
            current_limit_row(L),
            named_outputs_row(L),
        ]
        rows.append(inverse_dynamics_row(name, by_name))
        rows += sampled_rows(L, by_name["controller_step"], by_name["controller_increment"])  # one for both variants
        rows.append(held_row(L, by_name[f"closed_loop_zoh_{name}"]))
    rows += generator_rows(L, by_name["reference_posture"], by_name["reference"])  # one generator for both
    return [Row(**{**r.__dict__, "group": "loop"}) for r in rows]
