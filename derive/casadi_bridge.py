"""SymPy expression trees -> CasADi SX, node by node (shared sub-trees converted once)."""

from __future__ import annotations

from collections.abc import Mapping

import casadi as ca
import sympy as sp


class UnboundSymbol(Exception):
    """A free symbol with no input of the function being emitted (its name is the message)."""


_UNARY = {
    sp.sin: ca.sin,
    sp.cos: ca.cos,
    sp.tan: ca.tan,
    sp.tanh: ca.tanh,
    sp.exp: ca.exp,
    sp.log: ca.log,
    sp.sign: ca.sign,
    sp.Abs: ca.fabs,
}


def _angle_difference(arg: sp.Expr) -> bool:
    """arg is a sum of two angles, each a symbol or minus one (theta - theta_ref)."""
    return arg.is_Add and len(arg.args) == 2 and all(a.is_Symbol or (-a).is_Symbol for a in arg.args)


def to_casadi(expr: sp.Expr, env: Mapping[sp.Symbol, ca.SX], memo: dict | None = None) -> ca.SX:
    """Convert one scalar SymPy expression; every free symbol must be in env."""
    memo = {} if memo is None else memo

    def conv(e: sp.Expr) -> ca.SX:
        if e in memo:
            return memo[e]
        if e.is_Symbol:
            if e not in env:
                raise UnboundSymbol(str(e))
            out = env[e]
        elif e.is_Integer or e.is_Rational or e.is_Float or e.is_NumberSymbol:
            out = ca.SX(float(e))
        elif e.is_Add:
            out = conv(e.args[0])
            for a in e.args[1:]:
                out = out + conv(a)
        elif e.is_Mul:
            out = conv(e.args[0])
            for a in e.args[1:]:
                out = out * conv(a)
        elif e.is_Pow:
            base, ex = e.args
            if ex.is_Integer and int(ex) == -1:
                out = 1 / conv(base)
            elif ex.is_Integer and 0 < int(ex) <= 4:
                cb = conv(base)
                out = cb
                for _ in range(int(ex) - 1):
                    out = out * cb
            elif ex.is_Integer and int(ex) < 0:
                out = 1 / ca.power(conv(base), float(-ex))
            elif ex == sp.Rational(1, 2):
                out = ca.sqrt(conv(base))
            elif ex == sp.Rational(
                -1, 2
            ):  # |p'|^-1 of a path: a float target's sqrt is one instruction, pow a library call
                out = 1 / ca.sqrt(conv(base))
            else:
                out = ca.power(conv(base), conv(ex))
        elif isinstance(e, (sp.sin, sp.cos)) and _angle_difference(e.args[0]):
            # sin/cos(a - b) from those of a and b, which the loop needs anyway (theta, theta_ref):
            # one libm sincos fewer per evaluation, a few per cent of a run (measured)
            a, b = e.args[0].args
            sa, ca_, sb, cb = conv(sp.sin(a)), conv(sp.cos(a)), conv(sp.sin(b)), conv(sp.cos(b))
            out = sa * cb + ca_ * sb if isinstance(e, sp.sin) else ca_ * cb - sa * sb
        elif type(e) in _UNARY:
            out = _UNARY[type(e)](conv(e.args[0]))
        elif isinstance(e, sp.atan2):
            out = ca.atan2(conv(e.args[0]), conv(e.args[1]))
        elif isinstance(e, sp.Max):
            out = conv(e.args[0])
            for a in e.args[1:]:
                out = ca.fmax(out, conv(a))
        elif isinstance(e, sp.Min):
            out = conv(e.args[0])
            for a in e.args[1:]:
                out = ca.fmin(out, conv(a))
        elif isinstance(e, sp.Piecewise):
            out = None
            for val, cond in reversed(e.args):
                v = conv(val)
                out = v if out is None or cond is sp.true else ca.if_else(conv_cond(cond), v, out)
        else:
            raise TypeError(f"no CasADi conversion for {type(e).__name__}: {e}")
        memo[e] = out
        return out

    def conv_cond(c) -> ca.SX:
        if isinstance(c, sp.Or):
            out = conv_cond(c.args[0])
            for a in c.args[1:]:
                out = ca.logic_or(out, conv_cond(a))
            return out
        if isinstance(c, sp.And):
            out = conv_cond(c.args[0])
            for a in c.args[1:]:
                out = ca.logic_and(out, conv_cond(a))
            return out
        if isinstance(c, sp.Eq):
            return conv(c.lhs) == conv(c.rhs)
        if isinstance(c, sp.StrictGreaterThan):
            return conv(c.lhs) > conv(c.rhs)
        if isinstance(c, sp.GreaterThan):
            return conv(c.lhs) >= conv(c.rhs)
        if isinstance(c, sp.StrictLessThan):
            return conv(c.lhs) < conv(c.rhs)
        if isinstance(c, sp.LessThan):
            return conv(c.lhs) <= conv(c.rhs)
        raise TypeError(f"no CasADi conversion for condition {c}")

    return conv(sp.sympify(expr))


def matrix_to_casadi(mat: sp.Matrix, env: Mapping[sp.Symbol, ca.SX]) -> ca.SX:
    """Convert a column (or any) SymPy matrix, sharing one memo across entries."""
    memo: dict = {}
    rows = [[to_casadi(mat[i, j], env, memo) for j in range(mat.shape[1])] for i in range(mat.shape[0])]
    return ca.vertcat(*[ca.horzcat(*r) for r in rows])
