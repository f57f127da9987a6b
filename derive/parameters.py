"""The one table of every scenario key and every parameter of the emitted functions.

Each entry is declared once here; `python -m derive` writes the table into generated/model.json
(and generated/PARAMETERS.md), and the runtime builds from it the scenario sections and keys,
their defaults, their validation and the parameter vectors of the compiled functions.

Three kinds of entry:
- `param`: a scenario key whose value is an input of the emitted functions (a symbol here);
- `setting`: a scenario key the runtime uses itself (horizon, step, initial posture, orders);
- `computed`: an input of the emitted functions with no key of its own; the runtime derives it
  from settings by the named `rule` (e.g. the sign width is 0 when switching = "sign").

Adding a model parameter: one `param(...)` line below, then use `symbol("name")` in the model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cache

import sympy as sp

# domains: the bounds a value must satisfy, and the SymPy assumption of its symbol
DOMAINS = {"positive": (0.0, True), "nonnegative": (0.0, False), "negative": None, "real": None}


@dataclass(frozen=True)
class Entry:
    key: str
    section: str  # scenario section ("" for computed inputs)
    kind: str  # "param" | "setting" | "computed"
    default: object
    unit: str
    meaning: str
    domain: str = "real"  # positive | nonnegative | negative | real
    shape: int = 1  # 1: a scalar; n: n components (per channel, or x/y/theta)
    type: str = "float"  # float | int | bool | choice
    choices: tuple[str, ...] = ()
    maximum: float | None = None
    symbols: tuple[str, ...] = field(default=())  # the symbol names (default: key, or key_1..key_n)
    rule: str = ""  # computed: how the runtime derives the value
    broadcast: bool = True  # a vector param given one number sets every component
    shapes: tuple[str, ...] = ()  # [reference] only: the reference shapes that read this key

    def symbol_names(self) -> tuple[str, ...]:
        if self.symbols:
            return self.symbols
        return (self.key,) if self.shape == 1 else tuple(f"{self.key}_{i}" for i in range(1, self.shape + 1))

    def as_json(self) -> dict:
        out = {
            "key": self.key,
            "section": self.section,
            "kind": self.kind,
            "default": list(self.default) if isinstance(self.default, tuple) else self.default,
            "unit": self.unit,
            "meaning": self.meaning,
            "domain": self.domain,
            "shape": self.shape,
            "type": self.type,
        }
        if self.choices:
            out["choices"] = list(self.choices)
        if self.maximum is not None:
            out["maximum"] = self.maximum
        if self.kind != "setting":
            out["symbols"] = list(self.symbol_names())
        if self.rule:
            out["rule"] = self.rule
        if self.shape > 1:
            out["broadcast"] = self.broadcast
        if self.shapes:
            out["shapes"] = list(self.shapes)
        return out


def param(key, section, default, unit, meaning, domain="real", **kw) -> Entry:
    return Entry(key, section, "param", default, unit, meaning, domain, **kw)


def setting(key, section, default, unit, meaning, domain="real", **kw) -> Entry:
    return Entry(key, section, "setting", default, unit, meaning, domain, **kw)


def computed(key, rule, meaning, domain="real", **kw) -> Entry:
    return Entry(key, "", "computed", None, kw.pop("unit", "-"), meaning, domain, rule=rule, **kw)


SHAPES = ("circle", "line", "lemniscate", "waypoints", "file")
MAX_TAYLOR_ORDER = 3  # per term of (41); orders above it need new code, orders up to it do not
N_THETA = 3 * MAX_TAYLOR_ORDER + 1
PI = math.pi

TABLE: tuple[Entry, ...] = (
    # [robot]: Table 1 and the friction of (70)
    param("b", "robot", 0.1, "m", "half the distance between the wheels", "positive"),
    param("d", "robot", 0.265, "m", "distance from the axle midpoint O_p ahead to the centre of mass C", "nonnegative"),
    param("I_w", "robot", 8.0, "kg m^2", "chassis yaw inertia about the centre of mass C", "positive"),
    param("m_c", "robot", 32.0, "kg", "chassis mass", "positive"),
    param("r_w", "robot", 0.125, "m", "wheel radius", "positive"),
    param("f_v", "robot", 5.0, "N s/m", "viscous friction coefficient of (70), on q' in the world frame", "nonnegative"),
    param("f_c", "robot", 0.5, "N", "Coulomb friction coefficient of (70), on q' in the world frame", "nonnegative"),
    # where the weight rests (derive/traction.py): not in the paper, which assumes rolling without slip
    param("x_castor", "robot", 0.515, "m", "distance from O_p ahead to the load-carrying (front) castor's contact",
          "positive"),
    param("h_c", "robot", 0.175, "m", "height of the centre of mass C above the ground", "positive"),
    # [ground]: the no-slip constraint (27) holds only while the ground can transmit what it needs
    param("mu", "ground", 1.0, "-", "Coulomb friction coefficient between the driven wheels and the ground",
          "positive"),
    param("g", "ground", 9.81, "m/s^2", "gravitational acceleration", "positive"),
    # [motor]: Table 2, both motors alike
    param("U_max", "motor", 40.0, "V", "voltage limit (applied only with simulation.saturation)", "positive"),
    # not in Table 2: the drive's current limit, what keeps a voltage-driven wheel within traction
    param("I_max", "motor", 1.5, "A", "armature current limit of the drive (applied only with simulation.current_limit)",
          "positive"),
    param("R_m", "motor", 1.6, "ohm", "armature resistance", "positive"),
    param("L_m", "motor", 0.001, "H", "armature inductance", "positive"),
    param("K_b", "motor", 0.26, "V s/rad", "back-EMF constant", "positive"),
    param("K_m", "motor", 0.26, "N m/A", "torque constant", "positive"),
    param("J_m", "motor", 0.0002, "kg m^2", "rotor inertia", "positive"),
    param("B_m", "motor", 0.001, "N m s/rad", "rotor viscous damping", "nonnegative"),
    param("r_g", "motor", 0.05, "-", "gear ratio (rotor speed = wheel speed / r_g)", "positive"),
    # [gains]: Table 3; per-channel gains take one number (both channels) or two
    param("k1", "gains", (0.4, 0.4), "-", "backstepping gain k1 of (52), per channel", "positive", shape=2),
    param("k2", "gains", (0.4, 0.4), "-", "backstepping gain k2 of (58), per channel", "positive", shape=2),
    param("k3", "gains", (70.0, 70.0), "-", "sliding gain k3 of (63), per channel", "positive", shape=2),
    param("gamma", "gains", (500.0, 500.0), "-", "adaptation gain of (65), per channel", "positive", shape=2),
    param("rho", "gains", (0.01, 0.01), "-", "bound rho of the approximation error (45), per channel", "positive", shape=2),
    param("ka", "gains", 0.1, "1/s", "kinematic gain k_a of (22)", "positive"),
    param("kb", "gains", 7.0, "1/m^2", "kinematic gain k_b of (22)", "positive"),
    param("kc", "gains", 7.0, "1/m", "kinematic gain k_c of (22)", "positive"),
    setting("m1", "gains", 1, "-", "Taylor order of the integral term of (41)", "nonnegative", type="int", maximum=MAX_TAYLOR_ORDER),
    setting("m2", "gains", 1, "-", "Taylor order of the error term of (41)", "nonnegative", type="int", maximum=MAX_TAYLOR_ORDER),
    setting("m3", "gains", 1, "-", "Taylor order of the error-rate term of (41)", "nonnegative", type="int", maximum=MAX_TAYLOR_ORDER),
    param("e0", "gains", (0.0, 0.0), "rad or m", "Taylor expansion point of e in (41), per channel", shape=2),
    param("edot0", "gains", (0.0, 0.0), "rad/s or m/s", "Taylor expansion point of e' in (41), per channel", shape=2),
    # [reference]: the reference robot (10)-(12), moving with v_ref(t), w_ref(t) along one of the shapes
    setting("shape", "reference", "circle", "-", "the reference trajectory (see docs/trajectories.md)", type="choice",
            choices=SHAPES),
    param("v_ref", "reference", 0.2, "m/s", "reference linear speed (circle, line)", symbols=("v_const",),
          shapes=("circle", "line")),
    param("w_ref", "reference", 0.1, "rad/s", "reference angular speed (circle)", symbols=("w_const",),
          shapes=("circle",)),
    setting("q0", "reference", (2.0, 0.0, PI / 2), "m, m, rad", "reference posture [x, y, theta] at t = 0 (circle, line)",
            shape=3, broadcast=False, shapes=("circle", "line")),
    setting("center", "reference", (0.0, 0.0), "m", "centre [cx, cy] of the figure-eight", shape=2, broadcast=False,
            shapes=("lemniscate",)),
    param("A", "reference", 2.0, "m", "x amplitude of the figure-eight: x = cx + A sin(Omega t)", "positive",
          shapes=("lemniscate",)),
    param("B", "reference", 2.0, "m", "y amplitude of the figure-eight: y = cy + B sin(Omega t) cos(Omega t)",
          "positive", shapes=("lemniscate",)),
    param("Omega", "reference", 0.125, "rad/s", "angular frequency of the figure-eight", "positive",
          shapes=("lemniscate",)),
    setting("points", "reference", ((0.0, 0.0), (4.0, 0.0), (4.0, 3.0), (0.0, 3.0)), "m",
            "waypoints [[x, y], ...] of a smooth path through them", type="points", shapes=("waypoints",)),
    setting("speed", "reference", 0.2, "m/s", "cruise speed along the waypoint path", "positive",
            shapes=("waypoints",)),
    setting("closed", "reference", True, "-", "the waypoint path returns to its first point (and repeats)",
            type="bool", shapes=("waypoints",)),
    setting("corner_deviation", "reference", 0.1, "m",
            "largest distance by which the path cuts a corner of the waypoint polygon (a smooth blend, C^4)",
            "positive", shapes=("waypoints",)),
    setting("path", "reference", "", "-", "CSV file with the header t,x,y (relative to the scenario file)",
            type="string", shapes=("file",)),
    # [disturbance]: (74)-(75), "about a quarter of the maximum amplitude" (README)
    param("a1", "disturbance", (2.25, 2.25, 2.25), "N, N, N m", "offset of tau_d (74): x force, y force, yaw torque", shape=3),
    param("b1", "disturbance", (2.25, 2.25, 2.25), "N, N, N m", "amplitude of the sine of tau_d (74)", shape=3),
    param("a2", "disturbance", (8.75, 8.75), "V", "offset of tau_v (75), per motor", shape=2),
    param("b2", "disturbance", (8.75, 8.75), "V", "amplitude of the sine of tau_v (75), per motor", shape=2),
    param("w", "disturbance", 1.0, "rad/s", "angular frequency of both sines", "nonnegative", symbols=("w_dist",)),
    # [simulation]
    setting("T", "simulation", 100.0, "s", "horizon, and the T of the indices (77)-(80)", "positive"),
    setting("integrator", "simulation", "adaptive", "-", "'adaptive': error-controlled ETDRK4 steps h_max / 2^k; 'fixed': h_start, then h", type="choice", choices=("adaptive", "fixed")),
    setting("h_max", "simulation", 0.025, "s", "largest adaptive step (sample must be a whole multiple of it)", "positive"),
    setting("levels", "simulation", 11, "-", "halvings of h_max the adaptive step may take (smallest step h_max / 2^levels)", "nonnegative", type="int", maximum=40),
    setting("rtol", "simulation", 1e-3, "-", "relative tolerance of the adaptive step's local error estimate (second order, filtered)", "positive"),
    setting("atol", "simulation", 1e-4, "-", "absolute tolerance of the adaptive step's local error estimate", "positive"),
    setting("index_tol", "simulation", 1e-3, "-", "rtol and atol of the index integrals (77)-(80) as a fraction of rtol and atol (they feed nothing back: a tight tolerance costs steps only where they set the step)", "positive"),
    setting("current_tol", "simulation", 10.0, "-", "rtol and atol of the armature currents i1, i2 as a multiple of rtol and atol (their local errors mostly decay within L/R: a loose tolerance saves steps where they set the step)", "positive"),
    setting("h", "simulation", 0.01, "s", "fixed ETDRK4 step after t_start (integrator = 'fixed')", "positive"),
    setting("h_start", "simulation", 0.005, "s", "fixed ETDRK4 step over [0, t_start] (integrator = 'fixed')", "positive"),
    setting("t_start", "simulation", 1.0, "s", "end of the fixed step's start-up phase (integrator = 'fixed')", "nonnegative"),
    setting("sample", "simulation", 0.05, "s", "output period (a whole multiple of h and h_start)", "positive"),
    setting("variant", "simulation", "derived", "-", "plant matrices: derived, or (67)-(73) as printed", type="choice", choices=("derived", "printed")),
    param("saturation", "simulation", False, "-", "clip U at +-U_max (the paper applies U directly)", type="bool", symbols=("sat_on",)),
    param("current_limit", "simulation", False, "-", "the drive holds |i| <= I_max: it lowers the applied U (the paper has no current limit)", type="bool", symbols=("cl_on",)),
    setting("switching", "simulation", "sign", "-", "the sign of (63): 'sign' as printed, or 'smooth' = tanh(s/eps_s)", type="choice", choices=("sign", "smooth")),
    setting("eps_s", "simulation", 0.01, "-", "width of the smoothed sign of (63) (switching = 'smooth')", "positive"),
    setting("friction_sign", "simulation", "sign", "-", "the sign of (70): 'sign', or 'smooth' = tanh(q'/eps_f)", type="choice", choices=("sign", "smooth")),
    setting("eps_f", "simulation", 0.01, "m/s", "width of the smoothed Coulomb sign (friction_sign = 'smooth')", "positive"),
    setting("refine_on_divergence", "simulation", True, "-", "recheck a fixed-step divergence at a quarter of both steps", type="bool"),
    # [initial]
    setting("q", "initial", (-2.0, 5.0, 7 * PI / 4), "m, m, rad", "robot posture [x, y, theta] at t = 0 (at rest)", shape=3, broadcast=False),
    # [controller]: the controller as a robot runs it (derive/sampled.py)
    setting("period", "controller", 0.0, "s",
            "control period T_c: 0 runs the continuous law; > 0 the discrete step of derive/sampled.py every T_c s, "
            "U held in between (a divisor of simulation.sample)", "nonnegative"),
    setting("delay", "controller", 0, "-",
            "control delay in periods: 0, or 1 (U_k computed at t_k is applied over [t_k+1, t_k+2))", "nonnegative",
            type="int", maximum=1),
    setting("counts", "controller", 0, "-",
            "encoder counts per wheel revolution: 0 reads the exact wheel speeds; > 0 the count differences over "
            "each period", "nonnegative", type="int"),
    setting("pose", "controller", "true", "-",
            "the pose the controller reads: 'true' (an external sensor, with noise_pose) or 'odometry' (dead "
            "reckoning from the measured wheel speeds, from q(0))", type="choice", choices=("true", "odometry")),
    setting("noise_pose", "controller", (0.0, 0.0, 0.0), "m, m, rad",
            "sigma of the Gaussian noise on the measured pose x, y, theta (pose = 'true')", "nonnegative",
            shape=3, broadcast=False),
    setting("noise_speed", "controller", (0.0, 0.0), "rad/s",
            "sigma of the Gaussian noise on the measured wheel speeds, left and right", "nonnegative", shape=2),
    setting("seed", "controller", 0, "-", "seed of the sensor noise (numpy's default generator)", "nonnegative",
            type="int"),
    # [asmdac]: Table 4 (wmrsab compare only)
    param("Q", "asmdac", 0.5, "-", "Q of (83)", "positive"),
    param("P", "asmdac", 1.0, "-", "P of (83)", "positive"),
    param("N", "asmdac", 1.0, "-", "N of (83)", "positive"),
    param("beta", "asmdac", 9.5, "1/s", "beta of (86)", "positive"),
    param("zeta", "asmdac", 0.0001, "-", "boundary layer zeta of (87)", "positive"),
    param("l1", "asmdac", -20.0, "1/s", "observer gain l1 of (85)", "negative"),
    param("l2", "asmdac", -25.0, "1/s", "observer gain l2 of (85)", "negative"),
    param("gamma1", "asmdac", 5.0, "-", "gamma1 of (88)", "positive"),
    param("gamma2", "asmdac", 10.0, "-", "gamma2 of (88)", "positive"),
    param("k_d", "asmdac", 0.365, "-", "k_d of (82)", "positive"),
    param("k_e", "asmdac", 2.5, "-", "k_e of (82)", "positive"),
    param("k_f", "asmdac", 1.5, "-", "k_f of (82)", "positive"),
    param("printed_81", "asmdac", False, "-", "run the feedforward of (81) exactly as printed (a misprint)", type="bool"),
    setting("k_hat0", "asmdac", 0.0, "-", "k_hat(0) of (88)"),
    # [asgrc]: Table 6 (wmrsab compare only)
    param("alpha", "asgrc", (10.0, 10.0, 10.0), "-", "alpha_0..alpha_2 of (92)", "positive", shape=3, symbols=("alpha0", "alpha1", "alpha2")),
    param("alpha3", "asgrc", 10.0, "-", "alpha_3 of (92)", "positive"),
    param("zeta", "asgrc", 0.1, "-", "zeta of the gamma law (92)", "positive", symbols=("zeta_g",)),
    param("w", "asgrc", 0.9, "-", "boundary layer w of (90)", "positive", symbols=("w_g",)),
    param("beta", "asgrc", 10.0, "-", "beta of (92)-(93)", "positive", symbols=("beta_g",)),
    param("G", "asgrc", (100.0, 100.0), "-", "G of (89)", "positive", shape=2),
    param("Omega", "asgrc", (0.8, 0.8), "1/s", "Omega of (89)", "positive", shape=2),
    setting("theta_hat0", "asgrc", (0.1, 0.1, 0.1), "-", "theta_hat_j(0), > 0 by (93)", shape=3, broadcast=False),
    setting("gamma0", "asgrc", 10.5, "-", "gamma(0), > beta by (93)"),
    # computed inputs
    computed("eps_s", "switching_width", "width of tanh in (63); 0 selects sign", "nonnegative", symbols=("eps_s",)),
    computed("eps_f", "friction_width", "width of tanh in (70); 0 selects sign", "nonnegative", symbols=("eps_f",)),
    computed("path_on", "path_mode", "1 when the reference follows a path x(t), y(t) (lemniscate, waypoints, file)",
             "nonnegative", symbols=("path_on",)),
    computed("mask", "taylor_mask", "1/0 mask of the regressor entries of (43) kept by m1, m2, m3", "nonnegative",
             shape=N_THETA, symbols=tuple(f"mask_{i}" for i in range(N_THETA))),
    computed("nominal", "nominal_copy", "the comparison controllers' own copy of Table 1 (= robot.*)", "positive",
             shape=5, symbols=("b0", "d0", "I_w0", "m_c0", "r_w0")),
)  # fmt: skip

SECTIONS = tuple(dict.fromkeys(e.section for e in TABLE if e.section))


class UndeclaredSymbol(Exception):
    """A model symbol that no entry of TABLE declares."""


@cache
def _by_symbol() -> dict[str, tuple[Entry, int]]:
    out: dict[str, tuple[Entry, int]] = {}
    for e in TABLE:
        for i, name in enumerate(e.symbol_names() if e.kind != "setting" else ()):
            if name in out:
                raise ValueError(f"derive/parameters.py: symbol {name} declared twice")
            out[name] = (e, i)
    return out


def _assumptions(domain: str) -> dict[str, bool]:
    return {"positive": {"positive": True}, "nonnegative": {"nonnegative": True}, "negative": {"negative": True}}.get(
        domain, {"real": True}
    )


@cache
def symbol(name: str) -> sp.Symbol:
    """The SymPy symbol of a declared parameter component, e.g. symbol("k1_1"), symbol("b")."""
    if name not in _by_symbol():
        raise UndeclaredSymbol(f"{name} is not declared in derive/parameters.py")
    entry, _ = _by_symbol()[name]
    return sp.Symbol(name, **_assumptions(entry.domain))


def symbols(section: str, key: str) -> tuple[sp.Symbol, ...]:
    """Every component symbol of one entry (section '' for computed inputs)."""
    for e in TABLE:
        if e.section == section and e.key == key and e.kind != "setting":
            return tuple(symbol(n) for n in e.symbol_names())
    raise UndeclaredSymbol(f"{section}.{key} is not declared in derive/parameters.py")


def declared() -> tuple[sp.Symbol, ...]:
    """Every input symbol in table order: the order of every emitted parameter vector."""
    return tuple(symbol(n) for n in _by_symbol())


def ordered(syms) -> tuple[sp.Symbol, ...]:
    """The declared symbols among syms, in table order."""
    wanted = {str(x) for x in syms}
    return tuple(x for x in declared() if str(x) in wanted)


def entry_of(sym: sp.Symbol) -> Entry:
    return _by_symbol()[str(sym)][0]


def markdown() -> str:
    """generated/PARAMETERS.md: every scenario key, with its default, unit, bounds and meaning."""

    def bounds(e: Entry) -> str:
        if e.type == "choice":
            return " / ".join(f"`{c}`" for c in e.choices)
        if e.type == "bool":
            return "true / false"
        if e.type == "points":
            return "at least 3 finite [x, y]"
        if e.type == "string":
            return "a file path"
        lo = {"positive": "> 0", "nonnegative": ">= 0", "negative": "< 0"}.get(e.domain, "finite")
        return lo + (f", <= {e.maximum:g}" if e.maximum is not None else "") + (", integer" if e.type == "int" else "")

    def value(v) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, tuple):
            return "[" + ", ".join(value(x) for x in v) + "]"
        return f'"{v}"' if isinstance(v, str) else f"{v:.6g}"

    lines = [
        "# Scenario keys and parameters",
        "",
        "Written by `python -m derive` from `derive/parameters.py`; do not edit by hand. A scenario TOML",
        "sets any of these keys in its `[section]`; a sweep spec names them `section.key` or `section.key[i]`.",
        "Vector keys marked 'broadcast' also take one number for every component.",
        "",
    ]
    for sec in SECTIONS:
        lines += [f"## [{sec}]", "", "| key | default | unit | allowed | meaning |", "|---|---|---|---|---|"]
        for e in TABLE:
            if e.section == sec:
                shape = (
                    f" ({e.shape} components{', broadcast' if e.shape > 1 and e.broadcast else ''})"
                    if e.shape > 1
                    else ""
                )
                used = f" Shapes: {', '.join(e.shapes)}." if e.shapes else ""
                lines.append(f"| `{e.key}` | {value(e.default)} | {e.unit} | {bounds(e)} | {e.meaning}{shape}{used} |")
        lines.append("")
    lines += ["## Computed inputs (no key: derived by the runtime)", "", "| input | rule | meaning |", "|---|---|---|"]
    lines += [f"| `{e.key}` | `{e.rule}` | {e.meaning} |" for e in TABLE if e.kind == "computed"]
    return "\n".join(lines) + "\n"
