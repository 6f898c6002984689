"""The three dense matrix functions the model needs, in numpy: block diagonal, ``expm``, Sylvester.

Every process of a run builds the scenario's exosystem matrices (``Φ``, (3)), solves the
Sylvester equation (21) for ``T`` and, in the robots and the exosystem, the matrix
exponentials of the sampled scheme (``e^{Φh}``, the controller's ZOH ``e^{Hh}``).  These
matrices are small (``m <= 2k + 1`` for ``k`` harmonics), and ``scipy.linalg`` is by far
the largest import of a node process, so the three functions are written here on numpy
alone.  ``scipy.linalg``'s versions agree with them to round-off (test/test_core.py).

* :func:`block_diag` — ``diag{A_1, ..., A_r}``, as ``scipy.linalg.block_diag``.
* :func:`expm` — the scaling and squaring method with Padé approximants of degree 3, 5,
  7, 9 or 13 (N. J. Higham, "The scaling and squaring method for the matrix exponential
  revisited", SIAM J. Matrix Anal. Appl. 26(4), 2005, Algorithm 2.3).
* :func:`solve_sylvester` — ``A X + X B = Q`` through its Kronecker form
  ``(A ⊗ I + I ⊗ Bᵀ) vec X = vec Q`` (row-major ``vec``), solved by LU; for the sizes of
  (21) (``m² <= 121`` unknowns) this costs less than the Schur decompositions of
  Bartels-Stewart.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["block_diag", "expm", "solve_sylvester"]


def block_diag(*blocks: np.ndarray) -> np.ndarray:
    """``diag{A_1, ..., A_r}`` of 2-D ``blocks`` (``(sum rows, sum cols)``; ``(0, 0)`` for none)."""
    blocks = [np.atleast_2d(np.asarray(b, dtype=float)) for b in blocks]
    rows = sum(b.shape[0] for b in blocks)
    cols = sum(b.shape[1] for b in blocks)
    out = np.zeros((rows, cols))
    r = c = 0
    for b in blocks:
        out[r : r + b.shape[0], c : c + b.shape[1]] = b
        r += b.shape[0]
        c += b.shape[1]
    return out


# Higham (2005), Table 2.3: the largest 1-norm for which the Padé approximant of each
# degree meets unit round-off in double precision (backward error).
_THETA = (
    (3, 1.495585217958292e-2),
    (5, 2.539398330063230e-1),
    (7, 9.504178996162932e-1),
    (9, 2.097847961257068e0),
)
_THETA_13 = 5.371920351148152
# the coefficients b_0..b_m of the diagonal Padé approximants
_PADE = {
    3: (120.0, 60.0, 12.0, 1.0),
    5: (30240.0, 15120.0, 3360.0, 420.0, 30.0, 1.0),
    7: (17297280.0, 8648640.0, 1995840.0, 277200.0, 25200.0, 1512.0, 56.0, 1.0),
    9: (
        17643225600.0,
        8821612800.0,
        2075673600.0,
        302702400.0,
        30270240.0,
        2162160.0,
        110880.0,
        3960.0,
        90.0,
        1.0,
    ),
    13: (
        64764752532480000.0,
        32382376266240000.0,
        7771770303897600.0,
        1187353796428800.0,
        129060195264000.0,
        10559470521600.0,
        670442572800.0,
        33522128640.0,
        1323241920.0,
        40840800.0,
        960960.0,
        16380.0,
        182.0,
        1.0,
    ),
}


def _pade_uv(A: np.ndarray, degree: int) -> tuple[np.ndarray, np.ndarray]:
    """``(U, V)`` with ``r_m(A) = (V - U)⁻¹ (V + U)`` (odd and even parts of the numerator)."""
    b = _PADE[degree]
    ident = np.eye(A.shape[0])
    A2 = A @ A
    if degree < 13:
        powers = [ident, A2]
        while len(powers) <= degree // 2:
            powers.append(powers[-1] @ A2)
        U = A @ sum(b[2 * j + 1] * powers[j] for j in range(degree // 2 + 1))
        V = sum(b[2 * j] * powers[j] for j in range(degree // 2 + 1))
        return U, V
    A4 = A2 @ A2
    A6 = A4 @ A2
    U = A @ (
        A6 @ (b[13] * A6 + b[11] * A4 + b[9] * A2)
        + b[7] * A6
        + b[5] * A4
        + b[3] * A2
        + b[1] * ident
    )
    V = (
        A6 @ (b[12] * A6 + b[10] * A4 + b[8] * A2)
        + b[6] * A6
        + b[4] * A4
        + b[2] * A2
        + b[0] * ident
    )
    return U, V


def expm(A: np.ndarray) -> np.ndarray:
    """Matrix exponential ``e^A`` of a square ``A`` (``(n, n)``), by scaling and squaring.

    The lowest Padé degree whose bound covers ``||A||₁`` (Higham 2005, Algorithm 2.3);
    beyond degree 9, ``A`` is scaled by ``2^-s`` so that ``||A 2^-s||₁ <= θ₁₃`` and the
    degree-13 approximant is squared ``s`` times.
    """
    A = np.asarray(A, dtype=float)
    if A.ndim != 2 or A.shape[0] != A.shape[1]:
        raise ValueError(f"expm needs a square matrix, not shape {A.shape}")
    if A.shape[0] == 0:
        return np.zeros((0, 0))
    norm = float(np.abs(A).sum(axis=0).max())
    if not math.isfinite(norm):
        raise ValueError("expm of a matrix with non-finite entries")
    for degree, theta in _THETA:
        if norm <= theta:
            U, V = _pade_uv(A, degree)
            return np.linalg.solve(V - U, V + U)
    s = max(0, math.ceil(math.log2(norm / _THETA_13)))
    U, V = _pade_uv(A / 2.0**s, 13)
    E = np.linalg.solve(V - U, V + U)
    for _ in range(s):
        E = E @ E
    return E


def solve_sylvester(A: np.ndarray, B: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """``X`` with ``A X + X B = Q`` (``A (m, m)``, ``B (n, n)``, ``Q (m, n)``).

    Unique when ``spec(A) ∩ spec(-B) = ∅``; a singular system raises
    ``numpy.linalg.LinAlgError``.
    """
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    Q = np.asarray(Q, dtype=float)
    m, n = Q.shape
    K = np.kron(A, np.eye(n)) + np.kron(np.eye(m), B.T)
    return np.linalg.solve(K, Q.reshape(m * n)).reshape(m, n)
