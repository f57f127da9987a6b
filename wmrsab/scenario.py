"""Scenarios: frozen, validated, readable from TOML. The paper's values are the defaults.

A TOML file needs only the keys it changes; sections and keys are the paper's symbols:
[robot] b d I_w m_c r_w f_v f_c   [motor] U_max R_m L_m K_b K_m J_m B_m r_g
[gains] k1 k2 k3 gamma rho ka kb kc m1 m2 m3 e0 edot0   [reference] v_ref w_ref q0
[disturbance] a1 b1 a2 b2 w   [simulation] T h h_start t_start sample variant saturation
switching eps_s friction_sign eps_f refine_on_divergence   [initial] q
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from wmrsab.errors import ScenarioError

Pair = tuple[float, float]
Triple = tuple[float, float, float]


def _finite(section: str, name: str, value: Any) -> None:
    vals = value if isinstance(value, tuple) else (value,)
    for v in vals:
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise ScenarioError(f"{section}.{name}: expected a number, got {v!r}")
        if not math.isfinite(v):
            raise ScenarioError(f"{section}.{name}: must be finite, got {v}")


def _positive(section: str, obj: Any, names: str) -> None:
    for name in names.split():
        value = getattr(obj, name)
        for v in value if isinstance(value, tuple) else (value,):
            if v <= 0:
                raise ScenarioError(f"{section}.{name}: must be > 0, got {v}")


def _check_numbers(section: str, obj: Any, skip: tuple[str, ...] = ()) -> None:
    for f in fields(obj):
        if f.name not in skip:
            _finite(section, f.name, getattr(obj, f.name))


@dataclass(frozen=True)
class Robot:
    """Table 1, and the friction coefficients of (70). I_w: yaw inertia about the centre of mass."""

    b: float = 0.1
    d: float = 0.265
    I_w: float = 8.0
    m_c: float = 32.0
    r_w: float = 0.125
    f_v: float = 5.0
    f_c: float = 0.5

    def __post_init__(self) -> None:
        _check_numbers("robot", self)
        _positive("robot", self, "b I_w m_c r_w")
        if self.d < 0 or self.f_v < 0 or self.f_c < 0:
            raise ScenarioError("robot: d, f_v and f_c must be >= 0")


@dataclass(frozen=True)
class Motor:
    """Table 2 (both motors alike)."""

    U_max: float = 40.0
    R_m: float = 1.6
    L_m: float = 0.001
    K_b: float = 0.26
    K_m: float = 0.26
    J_m: float = 0.0002
    B_m: float = 0.001
    r_g: float = 0.05

    def __post_init__(self) -> None:
        _check_numbers("motor", self)
        _positive("motor", self, "U_max R_m L_m K_b K_m J_m r_g")
        if self.B_m < 0:
            raise ScenarioError(f"motor.B_m: must be >= 0, got {self.B_m}")


def _pair(v: Any) -> Pair:
    return (float(v), float(v)) if isinstance(v, (int, float)) and not isinstance(v, bool) else tuple(v)  # type: ignore[return-value]


@dataclass(frozen=True)
class Gains:
    """Table 3; per-channel gains accept one number (both channels) or two. Taylor orders m1-m3
    and expansion points e0, edot0 of (41) are this package's choice: m = (1, 1, 1), points 0."""

    k1: Pair = (0.4, 0.4)
    k2: Pair = (0.4, 0.4)
    k3: Pair = (70.0, 70.0)
    gamma: Pair = (500.0, 500.0)
    rho: Pair = (0.01, 0.01)
    ka: float = 0.1
    kb: float = 7.0
    kc: float = 7.0
    m1: int = 1
    m2: int = 1
    m3: int = 1
    e0: Pair = (0.0, 0.0)
    edot0: Pair = (0.0, 0.0)

    def __post_init__(self) -> None:
        for name in ("k1", "k2", "k3", "gamma", "rho", "e0", "edot0"):
            value = getattr(self, name)
            if not isinstance(value, tuple) or len(value) != 2:
                raise ScenarioError(f"gains.{name}: expected a number or a list of two")
        _check_numbers("gains", self)
        _positive("gains", self, "k1 k2 k3 gamma rho ka kb kc")
        for name in ("m1", "m2", "m3"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= 3:
                raise ScenarioError(f"gains.{name}: Taylor order must be an integer 0..3, got {value!r}")


@dataclass(frozen=True)
class Reference:
    v_ref: float = 0.2
    w_ref: float = 0.1
    q0: Triple = (2.0, 0.0, math.pi / 2)

    def __post_init__(self) -> None:
        _check_numbers("reference", self)
        if len(self.q0) != 3:
            raise ScenarioError("reference.q0: expected [x, y, theta]")


@dataclass(frozen=True)
class Disturbance:
    """(74)-(75): tau_d = a1 + b1 sin(w t) (3 components: x force, y force, yaw torque) and
    tau_v = a2 + b2 sin(w t) (two motor voltages). Defaults: see README, 'Disturbances'."""

    a1: Triple = (2.25, 2.25, 2.25)
    b1: Triple = (2.25, 2.25, 2.25)
    a2: Pair = (8.75, 8.75)
    b2: Pair = (8.75, 8.75)
    w: float = 1.0

    def __post_init__(self) -> None:
        _check_numbers("disturbance", self)
        if len(self.a1) != 3 or len(self.b1) != 3:
            raise ScenarioError("disturbance.a1/b1: expected three components [x, y, theta]")
        if len(self.a2) != 2 or len(self.b2) != 2:
            raise ScenarioError("disturbance.a2/b2: expected two components (left, right motor)")
        if self.w < 0:
            raise ScenarioError(f"disturbance.w: must be >= 0, got {self.w}")

    @staticmethod
    def none() -> Disturbance:
        return Disturbance((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0), (0.0, 0.0), 1.0)


@dataclass(frozen=True)
class Simulation:
    """T: horizon; h: ETDRK4 step after t_start; h_start: the finer step over [0, t_start], where
    the start-up transient (currents from rest, the far initial posture) lives; sample: output
    period. switching / friction_sign: 'sign' as printed, or 'smooth' = tanh(z / eps).
    refine_on_divergence: recheck a divergence at a quarter of both steps (see simulate())."""

    T: float = 100.0
    h: float = 0.01
    h_start: float = 0.005
    t_start: float = 1.0
    sample: float = 0.05
    variant: str = "derived"
    saturation: bool = False
    switching: str = "sign"
    eps_s: float = 0.01
    friction_sign: str = "sign"
    eps_f: float = 0.01
    refine_on_divergence: bool = True

    def __post_init__(self) -> None:
        _check_numbers(
            "simulation", self, skip=("variant", "saturation", "switching", "friction_sign", "refine_on_divergence")
        )
        _positive("simulation", self, "T h h_start sample eps_s eps_f")
        if self.t_start < 0:
            raise ScenarioError(f"simulation.t_start: must be >= 0, got {self.t_start}")
        if self.variant not in ("derived", "printed"):
            raise ScenarioError(f"simulation.variant: 'derived' or 'printed', got {self.variant!r}")
        for name in ("saturation", "refine_on_divergence"):
            if not isinstance(getattr(self, name), bool):
                raise ScenarioError(f"simulation.{name}: true or false, got {getattr(self, name)!r}")
        for name in ("switching", "friction_sign"):
            if getattr(self, name) not in ("sign", "smooth"):
                raise ScenarioError(f"simulation.{name}: 'sign' or 'smooth', got {getattr(self, name)!r}")
        for name in ("h", "h_start"):
            ratio = self.sample / getattr(self, name)
            if abs(ratio - round(ratio)) > 1e-9 * ratio:
                raise ScenarioError(f"simulation.sample: must be a whole multiple of simulation.{name}")
        if self.t_start > 0:
            ratio = self.t_start / self.sample
            if abs(ratio - round(ratio)) > 1e-9 * max(ratio, 1):
                raise ScenarioError("simulation.t_start: must be a whole multiple of simulation.sample")


@dataclass(frozen=True)
class Initial:
    q: Triple = (-2.0, 5.0, 7 * math.pi / 4)

    def __post_init__(self) -> None:
        _check_numbers("initial", self)
        if len(self.q) != 3:
            raise ScenarioError("initial.q: expected [x, y, theta]")


@dataclass(frozen=True)
class Scenario:
    robot: Robot = field(default_factory=Robot)
    motor: Motor = field(default_factory=Motor)
    gains: Gains = field(default_factory=Gains)
    reference: Reference = field(default_factory=Reference)
    disturbance: Disturbance = field(default_factory=Disturbance)
    simulation: Simulation = field(default_factory=Simulation)
    initial: Initial = field(default_factory=Initial)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


SECTIONS = {f.name: f.type for f in fields(Scenario)}
_SECTION_TYPES = {
    "robot": Robot,
    "motor": Motor,
    "gains": Gains,
    "reference": Reference,
    "disturbance": Disturbance,
    "simulation": Simulation,
    "initial": Initial,
}
_PAIR_KEYS = {"k1", "k2", "k3", "gamma", "rho", "e0", "edot0", "a2", "b2"}


def _coerce(section: str, key: str, value: Any) -> Any:
    if key in _PAIR_KEYS:
        if isinstance(value, list):
            return tuple(value)
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return _pair(value)
        raise ScenarioError(f"{section}.{key}: expected a number or a list of two, got {value!r}")
    if isinstance(value, list):
        return tuple(value)
    return value


def with_changes(base: Scenario, changes: dict[str, dict[str, Any]], origin: str = "") -> Scenario:
    """A copy of base with the given {section: {key: value}} applied; unknown names are refused."""
    where = f"{origin}: " if origin else ""
    sections = {}
    for section, values in changes.items():
        if section not in _SECTION_TYPES:
            raise ScenarioError(f"{where}unknown section [{section}] (known: {', '.join(_SECTION_TYPES)})")
        if not isinstance(values, dict):
            raise ScenarioError(f"{where}[{section}] must be a table")
        cls = _SECTION_TYPES[section]
        known = {f.name for f in fields(cls)}
        for key in values:
            if key not in known:
                raise ScenarioError(f"{where}unknown key {section}.{key} (known: {', '.join(sorted(known))})")
        try:
            sections[section] = replace(
                getattr(base, section), **{k: _coerce(section, k, v) for k, v in values.items()}
            )
        except ScenarioError as exc:
            raise ScenarioError(f"{where}{exc}") from None
        except (TypeError, ValueError) as exc:
            raise ScenarioError(f"{where}[{section}]: {exc}") from None
    return replace(base, **sections)


def read_toml(path: Path, what: str) -> dict[str, Any]:
    """A TOML file as a dict; a missing file or a syntax error is one ScenarioError line."""
    if not path.is_file():
        raise ScenarioError(f"{path}: no such {what}")
    try:
        return tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: TOML syntax error: {exc}") from None
    except UnicodeDecodeError:
        raise ScenarioError(f"{path}: not a UTF-8 text file") from None


def load(path: str | Path, base: Scenario | None = None) -> Scenario:
    """Read a scenario TOML file (only the keys it changes)."""
    path = Path(path)
    return with_changes(base or Scenario(), read_toml(path, "scenario file"), origin=str(path))


PAPER_STARTS_76: tuple[Triple, ...] = (
    (-3.0, -4.0, math.pi / 4),
    (4.0, -3.0, math.pi / 2),
    (5.0, 1.0, math.pi),
    (1.0, -1.0, math.pi / 2),
    (4.0, 4.0, 5 * math.pi / 4),
    (-5.0, -1.0, 0.0),
)


def paper_scenario(*, ic: Triple | None = None, **overrides: dict[str, Any]) -> Scenario:
    """The paper's main scenario (Section 4); `ic` replaces the initial posture, and keyword
    sections (e.g. gains={"k3": 35}) replace single keys."""
    sc = with_changes(Scenario(), overrides) if overrides else Scenario()
    if ic is not None:
        sc = with_changes(sc, {"initial": {"q": tuple(float(v) for v in ic)}})
    return sc
