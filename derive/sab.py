"""The state augmented adaptive backstepping controller, (37)-(66), one channel i at a time.

Symbols z1 = int e, z2 = e, z3 = e' of (37)-(39); h_d'' and the approximation error eps are free
symbols here and are substituted by the closed-loop assembly.
"""

from __future__ import annotations

from dataclasses import dataclass

import sympy as sp

from derive import symbols as sym
from derive.parameters import MAX_TAYLOR_ORDER, symbols

# Largest Taylor orders emitted. The orders m1, m2, m3 actually used are runtime inputs: a mask
# zeroes the regressor entries above them, so changing an order never recompiles.
MAX_ORDERS = (MAX_TAYLOR_ORDER,) * 3
DEFAULT_ORDERS = (1, 1, 1)


def n_theta(orders: tuple[int, int, int] = MAX_ORDERS) -> int:
    """Length of Theta_i: m1 + m2 + m3 + 1 (42)."""
    return sum(orders) + 1


@dataclass(frozen=True)
class Channel:
    """Symbols of channel i."""

    i: int
    z1: sp.Symbol
    z2: sp.Symbol
    z3: sp.Symbol
    hdd_d: sp.Symbol  # h_di''
    H: sp.Symbol  # the lumped H_i of (34)
    eps: sp.Symbol  # approximation error of (44)
    theta_hat: sp.Matrix
    theta: sp.Matrix  # the unknown "true" Taylor parameters of (44)
    mask: sp.Matrix
    k1: sp.Symbol
    k2: sp.Symbol
    k3: sp.Symbol
    gamma: sp.Symbol
    rho: sp.Symbol
    e0: sp.Symbol
    de0: sp.Symbol


MASK = sp.Matrix(symbols("", "mask"))


def channel(i: int) -> Channel:
    n = n_theta()
    return Channel(
        i=i,
        z1=sp.Symbol(f"z1_{i}", real=True),
        z2=sp.Symbol(f"z2_{i}", real=True),
        z3=sp.Symbol(f"z3_{i}", real=True),
        hdd_d=sp.Symbol(f"hddot_d{i}", real=True),
        H=sp.Symbol(f"H_{i}", real=True),
        eps=sp.Symbol(f"epsilon_{i}", real=True),
        theta_hat=sp.Matrix(sp.symbols(f"thetahat{i}_0:{n}", real=True)),
        theta=sp.Matrix(sp.symbols(f"Theta{i}_0:{n}", real=True)),
        mask=MASK,
        k1=sym.k1[i - 1],
        k2=sym.k2[i - 1],
        k3=sym.k3[i - 1],
        gamma=sym.gam[i - 1],
        rho=sym.rho[i - 1],
        e0=sym.e0[i - 1],
        de0=sym.de0[i - 1],
    )


def regressor(c: Channel) -> sp.Matrix:
    """Y_i of (43), masked to the orders in use. The integral of (e - e0) is z1 - e0 t."""
    m1, m2, m3 = MAX_ORDERS
    integ, err, rate = c.z1 - c.e0 * sym.t, c.z2 - c.e0, c.z3 - c.de0
    entries = [sp.Integer(1)]
    entries += [integ**p for p in range(1, m1 + 1)]
    entries += [err**p for p in range(1, m2 + 1)]
    entries += [rate**p for p in range(1, m3 + 1)]
    return sp.Matrix([mk * e for mk, e in zip(c.mask, entries)])


def taylor_sum(c: Channel) -> tuple[sp.Expr, sp.Matrix]:
    """(41) written as a sum with Taylor coefficients a_p / p!, and the coefficients that make it
    equal Theta^T Y (42): returns (sum, the Theta that (42) implies)."""
    m1, m2, m3 = MAX_ORDERS
    integ, err, rate = c.z1 - c.e0 * sym.t, c.z2 - c.e0, c.z3 - c.de0
    a = sp.symbols(f"a{c.i}_0:{m1 + 1}")
    bb = sp.symbols(f"b{c.i}_1:{m2 + 1}")
    cc = sp.symbols(f"c{c.i}_1:{m3 + 1}")
    mk = list(c.mask)
    total = sum(mk[p] * a[p] / sp.factorial(p) * integ**p for p in range(m1 + 1))
    total += sum(mk[m1 + p] * bb[p - 1] / sp.factorial(p) * err**p for p in range(1, m2 + 1))
    total += sum(mk[m1 + m2 + p] * cc[p - 1] / sp.factorial(p) * rate**p for p in range(1, m3 + 1))
    theta = [a[p] / sp.factorial(p) for p in range(m1 + 1)]
    theta += [bb[p - 1] / sp.factorial(p) for p in range(1, m2 + 1)]
    theta += [cc[p - 1] / sp.factorial(p) for p in range(1, m3 + 1)]
    return total, sp.Matrix(theta)


def sliding_variable(c: Channel) -> sp.Expr:
    """s_i = z3 + k1 z2 + z1 + k2 (z2 + k1 z1): the third backstepping error of (60)-(65)."""
    return c.z3 + c.k1 * c.z2 + c.z1 + c.k2 * (c.z2 + c.k1 * c.z1)


def virtual_z2(c: Channel) -> sp.Expr:
    """(52)."""
    return -c.k1 * c.z1


def virtual_z3(c: Channel) -> sp.Expr:
    """(58), derived: the z3 that makes (57) equal (59)."""
    return -(c.k1 + c.k2) * c.z2 - (1 + c.k1 * c.k2) * c.z1


def printed_virtual_z3(c: Channel) -> sp.Expr:
    """(58) as printed."""
    return -(c.k1 + c.k2) * c.z2 - (1 + c.k1 * c.k2) * c.z1 + c.k1 * c.z2


def V1(c: Channel) -> sp.Expr:
    return c.z1**2 / 2  # (50), one channel


def V2(c: Channel) -> sp.Expr:
    return V1(c) + (c.z2 + c.k1 * c.z1) ** 2 / 2  # (56)


def V3_tracking(c: Channel) -> sp.Expr:
    """V3 of (60) without the parameter-error term (the part that can be evaluated along a run)."""
    return V2(c) + sliding_variable(c) ** 2 / 2


def V3(c: Channel) -> sp.Expr:
    """(60), one channel."""
    err = c.theta - c.theta_hat
    return V3_tracking(c) + err.dot(err) / (2 * c.gamma)


def control_law(c: Channel, sign_fn=sp.sign) -> sp.Expr:
    """U_i of (63)."""
    S = sliding_variable(c)
    H_hat = c.theta_hat.dot(regressor(c))  # (42)
    return (
        c.hdd_d
        + (1 + c.k1 * c.k2) * c.z2
        + (c.k1 + c.k2) * c.z3
        + (c.z2 + c.k1 * c.z1)
        + c.k3 * S
        + H_hat
        + c.rho * sign_fn(S)
    )


def adaptation_law(c: Channel) -> sp.Matrix:
    """Theta_hat_i' of (65)."""
    return c.gamma * sliding_variable(c) * regressor(c)


def error_dynamics(c: Channel, U: sp.Expr) -> dict[sp.Symbol, sp.Expr]:
    """(46)-(48): z1' = z2, z2' = z3, z3' = h_d'' + Theta^T Y + eps - U."""
    return {c.z1: c.z2, c.z2: c.z3, c.z3: c.hdd_d + c.theta.dot(regressor(c)) + c.eps - U}


def rate_along(expr: sp.Expr, c: Channel, zdot: dict[sp.Symbol, sp.Expr], theta_hat_dot: sp.Matrix) -> sp.Expr:
    """Time derivative of expr(z, Theta_hat) along the given z' and Theta_hat'.

    The explicit time in the integral regressor term is held fixed: V1-V3 do not contain it."""
    total = sum(sp.diff(expr, z) * zd for z, zd in zdot.items())
    total += sum(sp.diff(expr, th) * thd for th, thd in zip(c.theta_hat, theta_hat_dot))
    return sp.expand(total)
