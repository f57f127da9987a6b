"""The ETDRK4 step's coefficient input: L and its phi-function matrices, once per run, for the
step h_max and its halvings h_max / 2^k (the step sizes the error-controlled driver may take)."""

from __future__ import annotations

import math

import numpy as np


def _augmented(A: np.ndarray, t: float) -> tuple[np.ndarray, int]:
    """exp(t M / 2^s) by its Taylor series and the s it was scaled by, where M = [[A, I, 0, 0],
    [0, 0, I, 0], [0, 0, 0, I], [0, 0, 0, 0]]: squaring it s times gives exp(t M), whose top block
    row is [exp(tA), t phi1(tA), t^2 phi2(tA), t^3 phi3(tA)] (Al-Mohy & Higham 2011).

    The scaling brings the 1-norm below 1/32, where 12 terms leave a remainder under 1e-25: the
    same scaling and squaring as scipy.linalg.expm, without its per-call overhead (this runs once per
    simulate, and a sweep runs thousands)."""
    n = A.shape[0]
    M = np.zeros((4 * n, 4 * n))
    M[:n, :n] = A
    for k in range(3):
        M[k * n : (k + 1) * n, (k + 1) * n : (k + 2) * n] = np.eye(n)
    X = t * M
    norm = float(np.abs(X).sum(axis=0).max())
    s = max(0, math.ceil(math.log2(norm * 32))) if norm > 0 else 0
    X = X / 2**s
    out, term = np.eye(4 * n), np.eye(4 * n)
    for k in range(1, 13):
        term = term @ X / k
        out = out + term
    return out, s


def ladder(L: np.ndarray, h_max: float, levels: int) -> np.ndarray:
    """Row k: the step input c for h = h_max / 2^k, k = 0..levels: L, E, E_half, P_half, F1, F2,
    F3, G1, G2, each column-major (see derive/integrator.py). Empty rows for a loop without a stiff
    block (its step is classical RK4).

    One exponential at the smallest half step, then squarings: exp(2tM) = exp(tM)^2 doubles the
    step of every phi function at once (no division by L, so a singular L is fine). Checked against
    scipy.linalg.expm of the augmented matrix at every level by the tests."""
    n = L.shape[0]
    if L.size == 0:
        return np.zeros((levels + 1, 0))
    big, s = _augmented(L, h_max / 2 ** (levels + 1))
    for _ in range(s):
        big = big @ big
    tops = [big[:n]]
    for _ in range(levels + 1):
        big = big @ big
        tops.append(big[:n])
    top = np.array(tops[::-1])  # top[k] at h_max / 2^k, k = 0..levels + 1
    h = (h_max / 2.0 ** np.arange(levels + 1))[:, None, None]
    E, hp1 = top[:-1, :, :n], top[:-1, :, n : 2 * n]
    p2, p3 = top[:-1, :, 2 * n : 3 * n] / h, top[:-1, :, 3 * n :] / h**2  # h phi2, h phi3
    E_half, P_half = top[1:, :, :n], top[1:, :, n : 2 * n]
    mats = [
        np.broadcast_to(L, E.shape),
        E,
        E_half,
        P_half,
        hp1 - 3 * p2 + 4 * p3,
        2 * p2 - 4 * p3,
        4 * p3 - p2,
        hp1,
        p2,
    ]
    # column-major blocks, in COEFFICIENTS order, one row per level
    return np.stack(mats, axis=1).transpose(0, 1, 3, 2).reshape(levels + 1, -1)


def coefficients(L: np.ndarray, h: float) -> np.ndarray:
    """The step input c for one step size h."""
    return ladder(L, h, 0)[0]
