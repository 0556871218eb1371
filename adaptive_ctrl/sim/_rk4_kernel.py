"""The arithmetic of the plant's RK4 stages, compiled (numba): four calls per period, no BLAS.

The plant's vector field under a held input is z = W x + c, with the rows of q_ddot filled by
``pin.aba`` (see :meth:`adaptive_ctrl.sim.Plant.rk4_applied`); these functions do everything
between the four ``aba`` calls of one RK4 step. Each call costs about one numba dispatch, where
the same arithmetic through SciPy's BLAS wrappers took seven calls per stage.
"""

from __future__ import annotations

import numpy as np

from .._numba import jit

__all__ = ["rk4_finish", "rk4_stage"]


@jit
def _linear(W, x, c, z):
    """Z = W x + c."""
    for i in range(W.shape[0]):
        acc = c[i]
        for j in range(W.shape[1]):
            acc += W[i, j] * x[j]
        z[i] = acc


@jit
def rk4_stage(k, W, c, X, S, Z, q_ddot, h, n):
    """Stage k of one RK4 step of length h: z_k = W s_k + c, with s_k from the stages before.

    Args:
        k: the stage, 0..3.
        W: the linear part of the field (4n, 3n).
        c: its constant part (4n,).
        X: the state at the start of the step (3n,).
        S: receives the stage state s_k (3n,); its q and q_dot are what ``aba`` reads next.
        Z: the stage products (4, 4n); row k receives z_k (its last n entries are the net
            joint torque that ``aba`` reads).
        q_ddot: ``aba``'s result for stage k - 1 (ignored at k = 0), stored into z_{k-1}.
        h: the RK4 step [s].
        n: the number of joints.
    """
    m3 = 3 * n
    if k == 0:
        for i in range(m3):
            S[i] = X[i]
    else:
        prev = Z[k - 1]
        for i in range(n):
            prev[n + i] = q_ddot[i]
        step = h if k == 3 else 0.5 * h
        for i in range(m3):
            S[i] = X[i] + step * prev[i]
    _linear(W, S, c, Z[k])


@jit
def rk4_finish(X, Z, q_ddot, h, n):
    """x(t + h) = x + h (z_0 + 2 z_1 + 2 z_2 + z_3) / 6 into X, with stage 3's q_ddot stored."""
    last = Z[3]
    for i in range(n):
        last[n + i] = q_ddot[i]
    sixth, third = h / 6.0, h / 3.0
    for i in range(3 * n):
        X[i] += sixth * Z[0, i] + third * Z[1, i] + third * Z[2, i] + sixth * Z[3, i]


def warm() -> None:
    """Compile (or load from the cache) both functions."""
    n = 1
    W, c = np.zeros((4, 3)), np.zeros(4)
    X, S, Z, q_ddot = np.zeros(3), np.zeros(3), np.zeros((4, 4)), np.zeros(1)
    rk4_stage(0, W, c, X, S, Z, q_ddot, 1e-3, n)
    rk4_finish(X, Z, q_ddot, 1e-3, n)
