"""The ETDRK4 step's coefficient input: L and its phi-function matrices, once per run and step."""

from __future__ import annotations

import numpy as np
from scipy.linalg import expm


def phi_matrices(A: np.ndarray) -> list[np.ndarray]:
    """[exp(A), phi1(A), phi2(A), phi3(A)] from one exponential of an augmented matrix.

    The top block row of exp([[A, I, 0, 0], [0, 0, I, 0], [0, 0, 0, I], [0, 0, 0, 0]]) is
    [exp(A), phi1(A), phi2(A), phi3(A)] (Al-Mohy & Higham 2011); no division by A, so a
    singular or nearly singular A is fine."""
    n = A.shape[0]
    M = np.zeros((4 * n, 4 * n))
    M[:n, :n] = A
    for k in range(3):
        M[k * n : (k + 1) * n, (k + 1) * n : (k + 2) * n] = np.eye(n)
    top = expm(M)[:n]
    return [top[:, k * n : (k + 1) * n] for k in range(4)]


def coefficients(L: np.ndarray, h: float) -> np.ndarray:
    """The step's input c: L, E, E_half, P_half, F1, F2, F3, each column-major (see derive/integrator.py).

    Empty for a loop without a stiff block (its step is classical RK4)."""
    if L.size == 0:
        return np.zeros(0)
    E, p1, p2, p3 = phi_matrices(h * L)
    E_half, q1, _, _ = phi_matrices(h * L / 2)
    mats = [L, E, E_half, h / 2 * q1, h * (p1 - 3 * p2 + 4 * p3), h * (2 * p2 - 4 * p3), h * (4 * p3 - p2)]
    return np.concatenate([m.ravel(order="F") for m in mats])
