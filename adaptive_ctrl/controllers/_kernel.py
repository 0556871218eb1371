r"""The compiled step of controllers (a) and (b): the equations of ``backstepping.py``, loop by loop.

This module is imported (and numba with it) only when a compiled controller is first built; see
:mod:`adaptive_ctrl.controllers.compiled` for how it is called, cached and checked. The numpy
implementation in :mod:`adaptive_ctrl.controllers.backstepping` is the statement of the
equations and the oracle of the tests; this one computes the same numbers (to rounding) from the
same two Pinocchio passes, looping over bodies instead of building (dim, n_parameters) regressors
and (dim, n, n) tensors:

* J from the joint placements [t_j, R_j] and the world joint Jacobian [V; W]:
  J_p^i[:, k] = V_k + W_k x p_i and J_o^i[:, k] = R_i^T W_k for every joint k supporting body i
  (eq. (6)), then one rotor row e_j^T per joint when the arm has armature;
* J_dot(q, x) in O(n^2) by suffix sums, with Omega_j(x) = sum of x_l W_l over the strict
  ancestors l of joint j (the angular velocity of joint j's parent body):
  J_dot_p^i[:, j] = Omega_j x J_p^i[:, j] + W_j x sum_{k >= j} x_k J_p^i[:, k] and
  J_dot_o^i[:, j] = J_o^i[:, j] x sum_{k > j} x_k J_o^i[:, k];
* the second-order piece [d/dq (J_dot(q, x) w)] y exactly, by differentiating the same sums
  along y (the derivative of J_p is J_dot(q, y), of W_j is Omega_j(y) x W_j);
* M_hat, K_s and K_o2 as 3 x 3 blocks and a diagonal tail, and Y(a)^T y, Y_c(v, v_r)^T y summed
  per body, never formed.

All arguments are flat float64 / int64 buffers so that one call costs a few argument checks;
their layout is written by :class:`adaptive_ctrl.controllers.compiled.CompiledStep` and read back
by :func:`_unpack`. No fastmath: the kernel must agree with the numpy oracle to 1e-12.
"""

from __future__ import annotations

import numpy as np
from numba import njit


def _compile(function, **options):
    """Compile with numba, cached on disk; without a writable cache folder, cached in memory only.

    numba caches next to this file when it can write there, else in the user's cache folder
    (``NUMBA_CACHE_DIR`` overrides both); a read-only install with neither compiles once per
    process.
    """
    try:
        return njit(cache=True, nogil=True, error_model="numpy", **options)(function)
    except RuntimeError:  # "cannot cache function ...: no locator available"
        return njit(cache=False, nogil=True, error_model="numpy", **options)(function)


def _jit(function):
    return _compile(function)



# Header of the integer buffer I.
H_N, H_DIM, H_NR, H_P, H_NPAR = 0, 1, 2, 3, 4
H_SENSING, H_PAPER_OBSERVER, H_FRICTION, H_GYROSCOPIC, H_SEMI_IMPLICIT = 5, 6, 7, 8, 9
H_RHO_MEASURED, H_SATURATE, H_LEN = 10, 11, 12
FRICTION_NONE, FRICTION_NOMINAL, FRICTION_ADAPT = 0, 1, 2
# Entries of a symmetric 3 x 3 tensor (row-major) as indices into (Ixx, Ixy, Ixz, Iyy, Iyz, Izz).
_SYM = (0, 1, 2, 1, 3, 4, 2, 4, 5)


# -- small vector helpers ------------------------------------------------------------------------
@_jit
def _cross_add(scale, a0, a1, a2, b0, b1, b2, out, o):
    """out[o:o+3] += scale * (a x b)."""
    out[o] += scale * (a1 * b2 - a2 * b1)
    out[o + 1] += scale * (a2 * b0 - a0 * b2)
    out[o + 2] += scale * (a0 * b1 - a1 * b0)


@_jit
def _sym_gradient(a0, a1, a2, y0, y1, y2, out, o):
    """out[o:o+6] += the gradient of y^T I a over (Ixx, Ixy, Ixz, Iyy, Iyz, Izz)."""
    out[o] += a0 * y0
    out[o + 1] += a1 * y0 + a0 * y1
    out[o + 2] += a2 * y0 + a0 * y2
    out[o + 3] += a1 * y1
    out[o + 4] += a2 * y1 + a1 * y2
    out[o + 5] += a2 * y2


# -- dense linear algebra on small arrays (loops: numba's BLAS calls cost more than the flops) ---
@_jit
def _mv(A, x):
    """A @ x."""
    out = np.zeros(A.shape[0])
    for i in range(A.shape[0]):
        acc = 0.0
        for j in range(A.shape[1]):
            acc += A[i, j] * x[j]
        out[i] = acc
    return out


@_jit
def _mtv(A, x):
    """A.T @ x."""
    out = np.zeros(A.shape[1])
    for i in range(A.shape[0]):
        xi = x[i]
        for j in range(A.shape[1]):
            out[j] += A[i, j] * xi
    return out


@_jit
def _mtm(A, B):
    """A.T @ B."""
    out = np.zeros((A.shape[1], B.shape[1]))
    for k in range(A.shape[0]):
        for i in range(A.shape[1]):
            a = A[k, i]
            if a != 0.0:
                for j in range(B.shape[1]):
                    out[i, j] += a * B[k, j]
    return out


@_jit
def _dot(x, y):
    acc = 0.0
    for i in range(x.shape[0]):
        acc += x[i] * y[i]
    return acc


@_jit
def _cholesky(A):
    """The lower Cholesky factor of a symmetric positive definite A (NaN where it is not)."""
    m = A.shape[0]
    L = np.zeros((m, m))
    for j in range(m):
        d = A[j, j]
        for k in range(j):
            d -= L[j, k] * L[j, k]
        d = np.sqrt(d) if d > 0.0 else np.nan
        L[j, j] = d
        for i in range(j + 1, m):
            acc = A[i, j]
            for k in range(j):
                acc -= L[i, k] * L[j, k]
            L[i, j] = acc / d
    return L


@_jit
def _cho_solve(L, b):
    """x with L L^T x = b."""
    m = L.shape[0]
    y = b.copy()
    for i in range(m):
        for k in range(i):
            y[i] -= L[i, k] * y[k]
        y[i] /= L[i, i]
    for i in range(m - 1, -1, -1):
        for k in range(i + 1, m):
            y[i] -= L[k, i] * y[k]
        y[i] /= L[i, i]
    return y


@_jit
def _solve(A, b):
    """x with A x = b: Gaussian elimination with partial pivoting, as LAPACK's gesv (which the
    numpy path calls); an estimate theta_hat can make M_hat indefinite, so no Cholesky here."""
    m = A.shape[0]
    LU = A.copy()
    x = b.copy()
    for k in range(m):
        pivot = k
        for i in range(k + 1, m):
            if abs(LU[i, k]) > abs(LU[pivot, k]):
                pivot = i
        if pivot != k:
            for j in range(m):
                LU[k, j], LU[pivot, j] = LU[pivot, j], LU[k, j]
            x[k], x[pivot] = x[pivot], x[k]
        for i in range(k + 1, m):
            f = LU[i, k] / LU[k, k]
            if f != 0.0:
                for j in range(k + 1, m):
                    LU[i, j] -= f * LU[k, j]
                x[i] -= f * x[k]
    for i in range(m - 1, -1, -1):
        acc = x[i]
        for j in range(i + 1, m):
            acc -= LU[i, j] * x[j]
        x[i] = acc / LU[i, i]
    return x


# -- kinematics ----------------------------------------------------------------------------------
@_jit
def _jacobian(place, jw, lever, supp, n, nr, J, W):
    """J(q) (eq. (6)) into J (dim, n), and the world joint axes W (n, 3)."""
    J[:, :] = 0.0
    for k in range(n):
        W[k, 0] = jw[3, k]
        W[k, 1] = jw[4, k]
        W[k, 2] = jw[5, k]
    for i in range(n):
        c = 4 * i
        p = np.empty(3)
        for r in range(3):  # p_i = t_i + R_i c_i
            p[r] = (
                place[r, c]
                + place[r, c + 1] * lever[i, 0]
                + place[r, c + 2] * lever[i, 1]
                + place[r, c + 3] * lever[i, 2]
            )
        for k in range(n):
            if not supp[i, k]:
                continue
            w0, w1, w2 = W[k, 0], W[k, 1], W[k, 2]
            J[3 * i, k] = jw[0, k] + w1 * p[2] - w2 * p[1]  # V_k + W_k x p_i
            J[3 * i + 1, k] = jw[1, k] + w2 * p[0] - w0 * p[2]
            J[3 * i + 2, k] = jw[2, k] + w0 * p[1] - w1 * p[0]
            for r in range(3):  # R_i^T W_k
                J[3 * n + 3 * i + r, k] = (
                    place[0, c + 1 + r] * w0 + place[1, c + 1 + r] * w1 + place[2, c + 1 + r] * w2
                )
    for j in range(nr):
        J[6 * n + j, j] = 1.0


@_jit
def _parent_velocity(W, strict, x, n, out):
    """out[j] = Omega_j(x) = sum of x_l W_l over the strict ancestors l of joint j, (n, 3)."""
    for j in range(n):
        out[j, 0] = 0.0
        out[j, 1] = 0.0
        out[j, 2] = 0.0
        for m in range(n):
            if strict[j, m]:
                out[j, 0] += x[m] * W[m, 0]
                out[j, 1] += x[m] * W[m, 1]
                out[j, 2] += x[m] * W[m, 2]


@_jit
def _cross(a0, a1, a2, b0, b1, b2):
    """a x b, as a tuple."""
    return a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0


@_jit
def _jdot(J, W, supp, strict, x, n, out):
    """J_dot(q, x) = sum_k dJ/dq_k x_k into out (dim, n), by suffix sums (module docstring)."""
    out[:, :] = 0.0
    omega = np.empty((n, 3))
    _parent_velocity(W, strict, x, n, omega)
    for i in range(n):
        lp, lo = 3 * i, 3 * n + 3 * i
        sp0 = sp1 = sp2 = 0.0  # sum_{k >= j} x_k J_p^i[:, k]
        so0 = so1 = so2 = 0.0  # sum_{k > j} x_k J_o^i[:, k]
        for j in range(n - 1, -1, -1):
            if not supp[i, j]:
                continue
            o0, o1, o2 = J[lo, j], J[lo + 1, j], J[lo + 2, j]
            p0, p1, p2 = J[lp, j], J[lp + 1, j], J[lp + 2, j]
            c0, c1, c2 = _cross(o0, o1, o2, so0, so1, so2)
            out[lo, j], out[lo + 1, j], out[lo + 2, j] = c0, c1, c2
            xj = x[j]
            so0, so1, so2 = so0 + xj * o0, so1 + xj * o1, so2 + xj * o2
            sp0, sp1, sp2 = sp0 + xj * p0, sp1 + xj * p1, sp2 + xj * p2
            a0, a1, a2 = _cross(omega[j, 0], omega[j, 1], omega[j, 2], p0, p1, p2)
            b0, b1, b2 = _cross(W[j, 0], W[j, 1], W[j, 2], sp0, sp1, sp2)
            out[lp, j], out[lp + 1, j], out[lp + 2, j] = a0 + b0, a1 + b1, a2 + b2


@_jit
def _second_order(J, Jy, W, supp, strict, x, w, y, n, out):
    """[d/dq (J_dot(q, x) w)] y into out (dim,), with Jy = J_dot(q, y) (design note, section 5)."""
    out[:] = 0.0
    omega_x = np.empty((n, 3))
    omega_y = np.empty((n, 3))
    _parent_velocity(W, strict, x, n, omega_x)
    _parent_velocity(W, strict, y, n, omega_y)
    W_y = np.empty((n, 3))  # dW_j(y) = Omega_j(y) x W_j
    for j in range(n):
        W_y[j, 0], W_y[j, 1], W_y[j, 2] = _cross(
            omega_y[j, 0], omega_y[j, 1], omega_y[j, 2], W[j, 0], W[j, 1], W[j, 2]
        )
    d_omega = np.empty((n, 3))  # d Omega_j(x) along y
    _parent_velocity(W_y, strict, x, n, d_omega)
    for i in range(n):
        lp, lo = 3 * i, 3 * n + 3 * i
        sp0 = sp1 = sp2 = dsp0 = dsp1 = dsp2 = 0.0  # sums over k >= j of x_k J_p, x_k Jy_p
        so0 = so1 = so2 = dso0 = dso1 = dso2 = 0.0  # sums over k > j of x_k J_o, x_k Jy_o
        lin0 = lin1 = lin2 = ang0 = ang1 = ang2 = 0.0
        for j in range(n - 1, -1, -1):
            if not supp[i, j]:
                continue
            wj, xj = w[j], x[j]
            o0, o1, o2 = J[lo, j], J[lo + 1, j], J[lo + 2, j]
            oy0, oy1, oy2 = Jy[lo, j], Jy[lo + 1, j], Jy[lo + 2, j]
            p0, p1, p2 = J[lp, j], J[lp + 1, j], J[lp + 2, j]
            py0, py1, py2 = Jy[lp, j], Jy[lp + 1, j], Jy[lp + 2, j]
            # angular: d/dy [J_o[:, j] x so] = Jy_o[:, j] x so + J_o[:, j] x dso
            a0, a1, a2 = _cross(oy0, oy1, oy2, so0, so1, so2)
            b0, b1, b2 = _cross(o0, o1, o2, dso0, dso1, dso2)
            ang0, ang1, ang2 = ang0 + wj * (a0 + b0), ang1 + wj * (a1 + b1), ang2 + wj * (a2 + b2)
            so0, so1, so2 = so0 + xj * o0, so1 + xj * o1, so2 + xj * o2
            dso0, dso1, dso2 = dso0 + xj * oy0, dso1 + xj * oy1, dso2 + xj * oy2
            sp0, sp1, sp2 = sp0 + xj * p0, sp1 + xj * p1, sp2 + xj * p2
            dsp0, dsp1, dsp2 = dsp0 + xj * py0, dsp1 + xj * py1, dsp2 + xj * py2
            # linear: d/dy [Omega_j x J_p[:, j] + W_j x sp]
            a0, a1, a2 = _cross(d_omega[j, 0], d_omega[j, 1], d_omega[j, 2], p0, p1, p2)
            b0, b1, b2 = _cross(omega_x[j, 0], omega_x[j, 1], omega_x[j, 2], py0, py1, py2)
            c0, c1, c2 = _cross(W_y[j, 0], W_y[j, 1], W_y[j, 2], sp0, sp1, sp2)
            d0, d1, d2 = _cross(W[j, 0], W[j, 1], W[j, 2], dsp0, dsp1, dsp2)
            lin0 += wj * (a0 + b0 + c0 + d0)
            lin1 += wj * (a1 + b1 + c1 + d1)
            lin2 += wj * (a2 + b2 + c2 + d2)
        out[lp], out[lp + 1], out[lp + 2] = lin0, lin1, lin2
        out[lo], out[lo + 1], out[lo + 2] = ang0, ang1, ang2


# -- block-diagonal operators (the layout of M: 2n blocks of 3 x 3, then nr rotor entries) -------
@_jit
def _inertia_blocks(theta, n, nr, blocks, tail):
    """M(theta) (eq. (3)): m_i I3 blocks, then the CoM inertia I_i of each body, then armature."""
    blocks[:, :, :] = 0.0
    for i in range(n):
        m = theta[7 * i]
        blocks[i, 0, 0] = m
        blocks[i, 1, 1] = m
        blocks[i, 2, 2] = m
        o = 7 * i + 1
        for r in range(3):
            for c in range(3):  # (Ixx, Ixy, Ixz, Iyy, Iyz, Izz) in a symmetric 3 x 3
                blocks[n + i, r, c] = theta[o + _SYM[3 * r + c]]
    for j in range(nr):
        tail[j] = theta[7 * n + j]


@_jit
def _block_dot(blocks, tail, x, out):
    """out = B x for the block-diagonal B = (blocks, tail)."""
    nb = blocks.shape[0]
    for b in range(nb):
        for r in range(3):
            out[3 * b + r] = (
                blocks[b, r, 0] * x[3 * b]
                + blocks[b, r, 1] * x[3 * b + 1]
                + blocks[b, r, 2] * x[3 * b + 2]
            )
    for j in range(tail.shape[0]):
        out[3 * nb + j] = tail[j] * x[3 * nb + j]


@_jit
def _block_congruence(blocks, tail, J, out):
    """out = J^T B J, (n, n), for the block-diagonal B."""
    nb, n = blocks.shape[0], J.shape[1]
    out[:, :] = 0.0
    for b in range(nb):
        for r in range(3):
            for c in range(3):
                k = blocks[b, r, c]
                if k != 0.0:
                    for i in range(n):
                        a = J[3 * b + r, i] * k
                        if a != 0.0:
                            for j in range(n):
                                out[i, j] += a * J[3 * b + c, j]
    for t in range(tail.shape[0]):
        for i in range(n):
            a = J[3 * nb + t, i] * tail[t]
            for j in range(n):
                out[i, j] += a * J[3 * nb + t, j]


@_jit
def _regressor_t(a, y, g0, n, nr, out):
    """out = Y(a)^T y, (n_parameters,), with M(theta) a + g(theta) = Y(a) theta (eq. (12))."""
    out[:] = 0.0
    for i in range(n):
        l = 3 * i  # noqa: E741
        out[7 * i] = (a[l] - g0[0]) * y[l] + (a[l + 1] - g0[1]) * y[l + 1] + (
            a[l + 2] - g0[2]
        ) * y[l + 2]
        o = 3 * n + 3 * i
        _sym_gradient(a[o], a[o + 1], a[o + 2], y[o], y[o + 1], y[o + 2], out, 7 * i + 1)
    for j in range(nr):
        out[7 * n + j] = a[6 * n + j] * y[6 * n + j]


@_jit
def _gyroscopic(theta, v, v_r, n, out):
    """out = C(v) v_r = col[0, w_r,i x (I_i w_i), 0] (design note, section 7)."""
    out[:] = 0.0
    for i in range(n):
        o, t = 3 * n + 3 * i, 7 * i + 1
        w0, w1, w2 = v[o], v[o + 1], v[o + 2]
        Iw0 = theta[t] * w0 + theta[t + 1] * w1 + theta[t + 2] * w2
        Iw1 = theta[t + 1] * w0 + theta[t + 3] * w1 + theta[t + 4] * w2
        Iw2 = theta[t + 2] * w0 + theta[t + 4] * w1 + theta[t + 5] * w2
        _cross_add(1.0, v_r[o], v_r[o + 1], v_r[o + 2], Iw0, Iw1, Iw2, out, o)


@_jit
def _gyroscopic_regressor_t(v, v_r, y, n, out):
    """out += Y_c(v, v_r)^T y: the gradient over theta of y^T C(v) v_r."""
    for i in range(n):
        o = 3 * n + 3 * i
        # y . (w_r x I w) = (y x w_r) . (I w)
        z0 = y[o + 1] * v_r[o + 2] - y[o + 2] * v_r[o + 1]
        z1 = y[o + 2] * v_r[o] - y[o] * v_r[o + 2]
        z2 = y[o] * v_r[o + 1] - y[o + 1] * v_r[o]
        _sym_gradient(v[o], v[o + 1], v[o + 2], z0, z1, z2, out, 7 * i + 1)


@_jit
def _friction(b, fc, vc, x, torque, slope):
    """F(x) = b x + f_c tanh(x / v_c) and its slope dF_i/dx_i (friction.py)."""
    for i in range(x.shape[0]):
        th = np.tanh(x[i] / vc)
        torque[i] = b[i] * x[i] + fc[i] * th
        slope[i] = b[i] + fc[i] * (1.0 - th * th) / vc


# -- the buffers ---------------------------------------------------------------------------------
@_jit
def _unpack(F, M, B, I, S):
    """Views of the constant buffers, in the order ``compiled.py`` packs them.

    F (1-D): g0, theta_nominal, the rotor tails of K_s and K_o2, h_0, u_min, u_max, the friction
    b, f_c and v_c. M (matrices, zero-padded): the CoM levers (n, 3), K_L, K_o1, K_q, P^-1, c1, A,
    D, D^-1, H_v, Gamma1 (p, p), Gamma_f (2n, 2n). B: the 3 x 3 blocks of K_s, then of K_o2.
    I: the header, then the adapted indices. S: the support masks (all, strict).
    Indexing (not reshaping) keeps every view free.
    """
    n, nr, p, npar = I[H_N], I[H_NR], I[H_P], I[H_NPAR]
    g0 = F[0:3]
    o = 3
    theta_nominal = F[o : o + npar]
    o += npar
    K_s_tail = F[o : o + nr]
    o += nr
    K_o2_tail = F[o : o + nr]
    o += nr
    h0 = F[o : o + n]
    u_min = F[o + n : o + 2 * n]
    u_max = F[o + 2 * n : o + 3 * n]
    friction_b = F[o + 3 * n : o + 4 * n]
    friction_fc = F[o + 4 * n : o + 5 * n]
    friction_vc = F[o + 5 * n]
    o += 5 * n + 1
    lever = M[0, :n, :3]
    K_L, K_o1, K_q = M[1, :n, :n], M[2, :n, :n], M[3, :n, :n]
    P_inv, c1, A = M[4, :n, :n], M[5, :n, :n], M[6, :n, :n]
    D, D_inv, H_v = M[7, :n, :n], M[8, :n, :n], M[9, :n, :n]
    Gamma1, Gamma_f = M[10, :p, :p], M[11, : 2 * n, : 2 * n]
    K_s, K_o2 = B[: 2 * n], B[2 * n : 4 * n]
    adapted = I[H_LEN : H_LEN + p]
    supp, strict = S[0], S[1]
    return (
        lever, g0, theta_nominal, K_L, K_o1, K_q, P_inv, c1, A, K_s, K_s_tail, K_o2, K_o2_tail,
        Gamma1, Gamma_f, D, D_inv, h0, H_v, u_min, u_max, friction_b, friction_fc, friction_vc,
        adapted, supp, strict, o,
    )  # fmt: skip


@_jit
def parameter_size(F, M, B, I, S):
    """The number of entries of F that :func:`_unpack` reads (a check of the packing)."""
    return _unpack(F, M, B, I, S)[-1]


# -- the step ------------------------------------------------------------------------------------
@_jit
def backstepping(F, M, B, I, S, X, inp, place, jw, x_out, sig):  # noqa: C901
    """One evaluation of controller (a) or (b); returns u (eq. (23)).

    Args:
        F, M, B, I, S: the constant buffers (gains, actuator, model, options; :func:`_unpack`).
        X: the controller state [q_hat, w | v_hat, (tau_hat), theta_hat, (theta_f_hat)].
        inp: [t, dt, q, q_dot, tau_m, q_d, q_dot_d, q_ddot_d, q_dddot_d]; dt <= 0 asks for the
            continuous-time form.
        place, jw: Pinocchio's joint placements (3, 4n) and world joint Jacobian (6, n) at q.
        x_out: receives the next state (dt > 0) or the state derivative (dt <= 0).
        sig: receives the signal row (e_q, s, q_hat, v_hat, q_t, v_t, theta_hat, tau_d,
            tau_d_dot, v_hat_dot, d_rho, e_q^T s_q, [theta_f_hat], tau_hat | tau_m, z1, u).
    """
    (lever, g0, theta_nominal, K_L, K_o1, K_q, P_inv, c1, A, K_s, K_s_tail, K_o2, K_o2_tail,
     Gamma1, Gamma_f, D, D_inv, h0, H_v, u_min, u_max, friction_b, friction_fc, friction_vc,
     adapted, supp, strict, _) = _unpack(F, M, B, I, S)  # fmt: skip
    n, dim, nr, p, npar = I[H_N], I[H_DIM], I[H_NR], I[H_P], I[H_NPAR]
    sensing = I[H_SENSING] != 0
    paper_observer = I[H_PAPER_OBSERVER] != 0
    friction_mode = I[H_FRICTION]
    gyroscopic = I[H_GYROSCOPIC] != 0
    rho_measured = I[H_RHO_MEASURED] != 0
    dt = inp[1]
    semi_implicit = dt > 0.0 and I[H_SEMI_IMPLICIT] != 0
    q = inp[2 : 2 + n]
    q_dot = inp[2 + n : 2 + 2 * n]
    tau_m = inp[2 + 2 * n : 2 + 3 * n]
    q_d = inp[2 + 3 * n : 2 + 4 * n]
    q_dot_d = inp[2 + 4 * n : 2 + 5 * n]
    q_ddot_d = inp[2 + 5 * n : 2 + 6 * n]
    q_dddot_d = inp[2 + 6 * n : 2 + 7 * n]

    # The state.
    n_obs = dim if paper_observer else n
    o = 0
    q_hat = X[o : o + n]
    o += n
    observer = X[o : o + n_obs]
    o += n_obs
    o_tau = o
    if not sensing:
        o += n
    tau_obs = tau_m if sensing else X[o_tau : o_tau + n]
    o_theta = o
    theta_hat = X[o : o + p]
    o += p
    o_friction = o
    theta = theta_nominal.copy()
    for a in range(p):
        theta[adapted[a]] = theta_hat[a]
    if friction_mode == FRICTION_ADAPT:
        friction_b = X[o : o + n]
        friction_fc = X[o + n : o + 2 * n]
        o += 2 * n
    n_state = o

    # Reference signals (section 4), eq. (14).
    J = np.empty((dim, n))
    W = np.empty((n, 3))
    _jacobian(place, jw, lever, supp, n, nr, J, W)
    Jd = np.empty((dim, n))
    _jdot(J, W, supp, strict, q_dot, n, Jd)  # J_dot(q, q_dot)
    JT = J.T
    e_q = q - q_d
    e_q_dot = q_dot - q_dot_d
    q_dot_r = q_dot_d - _mv(K_L, e_q)
    q_ddot_r = q_ddot_d - _mv(K_L, e_q_dot)
    v = _mv(J, q_dot)
    v_r = _mv(J, q_dot_r)
    s = v - v_r  # (14)
    s_q = q_dot - q_dot_r  # J+ s
    v_r_dot = _mv(Jd, q_dot_r) + _mv(J, q_ddot_r)
    q_t = q - q_hat

    M_blocks = np.empty((2 * n, 3, 3))
    M_tail = np.empty(nr)
    _inertia_blocks(theta, n, nr, M_blocks, M_tail)
    g_hat = np.zeros(dim)  # g(theta) = col[-m_i g0, 0] (eq. (4))
    for i in range(n):
        for r in range(3):
            g_hat[3 * i + r] = -theta[7 * i] * g0[r]
    gram = _mtm(J, J)
    gram_factor = _cholesky(gram)
    if paper_observer:
        v_hat = observer.copy()
        Jp_v_hat = _cho_solve(gram_factor, _mtv(J, v_hat))  # J+ v_hat
    else:
        Jp_v_hat = observer.copy()  # w
        v_hat = _mv(J, Jp_v_hat)
    v_t = v - v_hat
    force = np.empty(dim)
    _block_dot(K_s, K_s_tail, s, force)
    force -= g_hat
    Yc_obs_theta = np.zeros(dim)
    Yc_fd_theta = np.zeros(dim)
    if gyroscopic:
        _gyroscopic(theta, v, v_hat, n, Yc_obs_theta)  # C_hat(v) v_hat
        _gyroscopic(theta, v_hat, v_r, n, Yc_fd_theta)  # C_hat(v_hat) v_r
        force -= Yc_obs_theta
    F_w = np.empty(n)
    slope = np.empty(n)
    _friction(friction_b, friction_fc, friction_vc, Jp_v_hat, F_w, slope)
    tau_net = tau_obs + _mv(K_q, q_t) - F_w

    # The observer (17), semi-implicit in its stiff terms (section 5).
    tmp = np.empty(dim)
    if not paper_observer:
        w = Jp_v_hat
        M_q = np.empty((n, n))
        K_q2 = np.empty((n, n))
        _block_congruence(M_blocks, M_tail, J, M_q)
        _block_congruence(K_o2, K_o2_tail, J, K_q2)
        _block_dot(M_blocks, M_tail, _mv(Jd, w), tmp)
        rhs = _mtv(J, force - tmp) + tau_net
        if semi_implicit:
            lhs = M_q + dt * K_q2
            for i in range(n):
                lhs[i, i] += dt * slope[i]
            w_next = _solve(lhs, _mv(M_q, w) + dt * (rhs + _mv(K_q2, q_dot) + slope * w))
            w_dot = (w_next - w) / dt
        else:
            w_dot = _solve(M_q, rhs + _mv(K_q2, q_dot - w))
        v_hat_dot = _mv(Jd, w) + _mv(J, w_dot)
        Jp_v_hat_dot = w_dot
        observer_dot = w_dot
    else:
        Jp_T = np.empty((dim, n))  # J+^T
        for r in range(dim):
            Jp_T[r] = _cho_solve(gram_factor, JT[:, r].copy())
        rhs = force + _mv(Jp_T, tau_net)
        if semi_implicit:
            lhs = np.zeros((dim, dim))
            for b in range(2 * n):
                for r in range(3):
                    for c in range(3):
                        lhs[3 * b + r, 3 * b + c] = M_blocks[b, r, c] + dt * K_o2[b, r, c]
            for j in range(nr):
                lhs[6 * n + j, 6 * n + j] = M_tail[j] + dt * K_o2_tail[j]
            D_v = _mtm(slope.reshape(n, 1) * Jp_T.T, Jp_T.T)  # J+^T diag(F') J+
            lhs += dt * D_v
            _block_dot(K_o2, K_o2_tail, v, tmp)
            Mv = np.empty(dim)
            _block_dot(M_blocks, M_tail, v_hat, Mv)
            v_next = _solve(lhs, Mv + dt * (rhs + tmp + _mv(D_v, v_hat)))
            v_hat_dot = (v_next - v_hat) / dt
        else:
            _block_dot(K_o2, K_o2_tail, v_t, tmp)
            b_rhs = rhs + tmp
            v_hat_dot = np.empty(dim)
            for b in range(2 * n):
                v_hat_dot[3 * b : 3 * b + 3] = _solve(M_blocks[b], b_rhs[3 * b : 3 * b + 3])
            for j in range(nr):
                v_hat_dot[6 * n + j] = b_rhs[6 * n + j] / M_tail[j]
        # d/dt (J+ v_hat) = J+_dot v_hat + J+ v_hat_dot (section 5).
        Jp_dot_v_hat = _cho_solve(
            gram_factor, _mtv(Jd, v_hat - _mv(J, Jp_v_hat)) - _mtv(J, _mv(Jd, Jp_v_hat))
        )
        Jp_v_hat_dot = Jp_dot_v_hat + _mtv(Jp_T, v_hat_dot)
        observer_dot = v_hat_dot
    q_hat_dot = Jp_v_hat + _mv(K_o1, q_t)  # (19)
    q_hat_ddot = Jp_v_hat_dot + _mv(K_o1, q_dot - q_hat_dot)

    # rho: v_r_dot with q_hat_dot where it multiplies d/dq (section 5).
    x_rho = q_dot if rho_measured else q_hat_dot
    Jd_rho = np.empty((dim, n))
    _jdot(J, W, supp, strict, x_rho, n, Jd_rho)
    rho_tail = q_ddot_d - _mv(K_L, x_rho - q_dot_d)
    rho = _mv(Jd_rho, q_dot_r) + _mv(J, rho_tail)

    # Adaptation (20): -Gamma1 (Y(v_r_dot)^T s + Y(v_hat_dot)^T v_t).
    grad = np.empty(npar)
    grad_v = np.empty(npar)
    _regressor_t(v_r_dot, s, g0, n, nr, grad)
    _regressor_t(v_hat_dot, v_t, g0, n, nr, grad_v)
    grad += grad_v
    if gyroscopic:  # Y_c(v_hat, v_r) pairs with s, Y_c(v, v_hat) with v_t (section 7)
        _gyroscopic_regressor_t(v_hat, v_r, s, n, grad)
        _gyroscopic_regressor_t(v, v_hat, v_t, n, grad)
    grad_adapted = np.empty(p)
    for a in range(p):
        grad_adapted[a] = grad[adapted[a]]
    theta_hat_dot = -_mv(Gamma1, grad_adapted)

    # Desired force and torque (16).
    f_d = np.empty(dim)
    _block_dot(M_blocks, M_tail, rho, f_d)
    _block_dot(K_s, K_s_tail, v_hat - v_r, tmp)
    f_d += g_hat - tmp
    if gyroscopic:
        f_d += Yc_fd_theta
    F_r = np.empty(n)
    slope_r = np.empty(n)
    _friction(friction_b, friction_fc, friction_vc, q_dot_r, F_r, slope_r)
    tau_d = _mtv(J, f_d) + F_r

    # tau_d_dot, exactly (section 5).
    if rho_measured:
        x_rho_dot = _cho_solve(gram_factor, _mtv(J, v_hat_dot - _mv(Jd, q_dot)))
    else:
        x_rho_dot = q_hat_ddot
    Jd_rho_dot = np.empty((dim, n))
    _jdot(J, W, supp, strict, x_rho_dot, n, Jd_rho_dot)
    second = np.empty(dim)
    _second_order(J, Jd, W, supp, strict, x_rho, q_dot_r, q_dot, n, second)
    rho_dot = (
        _mv(Jd_rho_dot, q_dot_r)
        + second
        + _mv(Jd_rho, q_ddot_r)
        + _mv(Jd, rho_tail)
        + _mv(J, q_dddot_d - _mv(K_L, x_rho_dot - q_ddot_d))
    )
    d_theta = np.zeros(npar)
    for a in range(p):
        d_theta[adapted[a]] = theta_hat_dot[a]
    # Y(rho) d_theta = M(d_theta) rho + g(d_theta)
    dM_blocks = np.empty((2 * n, 3, 3))
    dM_tail = np.empty(nr)
    _inertia_blocks(d_theta, n, nr, dM_blocks, dM_tail)
    f_d_dot = np.empty(dim)
    _block_dot(dM_blocks, dM_tail, rho, f_d_dot)
    for i in range(n):
        for r in range(3):
            f_d_dot[3 * i + r] -= d_theta[7 * i] * g0[r]
    if gyroscopic:
        _gyroscopic(d_theta, v_hat, v_r, n, tmp)
        f_d_dot += tmp
    _block_dot(M_blocks, M_tail, rho_dot, tmp)
    f_d_dot += tmp
    _block_dot(K_s, K_s_tail, v_hat_dot - v_r_dot, tmp)
    f_d_dot -= tmp
    if gyroscopic:  # d/dt [C_hat(v_hat) v_r] at fixed theta
        _gyroscopic(theta, v_hat_dot, v_r, n, tmp)
        f_d_dot += tmp
        _gyroscopic(theta, v_hat, v_r_dot, n, tmp)
        f_d_dot += tmp
    tau_d_dot = _mtv(Jd, f_d) + _mtv(J, f_d_dot) + slope_r * q_ddot_r

    theta_f_hat_dot = np.zeros(2 * n)
    if friction_mode == FRICTION_ADAPT:
        # -Gamma_f (Y_f(q_dot_r)^T s_q + Y_f(J+ v_hat)^T (q_dot - J+ v_hat)), projected at 0.
        basis = np.empty(2 * n)
        for i in range(n):
            y_v = q_dot[i] - Jp_v_hat[i]
            basis[i] = q_dot_r[i] * s_q[i] + Jp_v_hat[i] * y_v
            basis[n + i] = np.tanh(q_dot_r[i] / friction_vc) * s_q[i] + np.tanh(
                Jp_v_hat[i] / friction_vc
            ) * y_v
        theta_f_hat_dot = -_mv(Gamma_f, basis)
        for i in range(n):
            if X[o_friction + i] <= 0.0 and theta_f_hat_dot[i] < 0.0:
                theta_f_hat_dot[i] = 0.0
            if X[o_friction + n + i] <= 0.0 and theta_f_hat_dot[n + i] < 0.0:
                theta_f_hat_dot[n + i] = 0.0
        for i in range(n):
            tau_d_dot[i] += q_dot_r[i] * theta_f_hat_dot[i] + np.tanh(
                q_dot_r[i] / friction_vc
            ) * theta_f_hat_dot[n + i]

    # The input (23) and the torque observer (18).
    h_hat = h0 + _mv(H_v, q_dot)
    z1 = tau_obs - tau_d  # (15)
    Jp_v_t = q_dot - Jp_v_hat
    if sensing:
        rate = -_mv(A, tau_obs) - h_hat - s_q + tau_d_dot - _mv(c1, z1)
        u = _mv(D_inv, rate)
        tau_hat_dot = np.zeros(n)
    else:
        injection = _mv(P_inv, s_q + Jp_v_t)  # P^-1 J+ (s + v_t), (18)
        rate = -_mv(A, tau_obs) - h_hat - injection - s_q + tau_d_dot - _mv(c1, z1)
        u = _mv(D_inv, rate)
        u_applied = u.copy()
        if I[H_SATURATE] != 0:
            for i in range(n):
                u_applied[i] = min(max(u_applied[i], u_min[i]), u_max[i])
        tau_hat_dot = _mv(A, tau_obs) + _mv(D, u_applied) + h_hat + injection  # (18)

    # The state derivative, or the next state.
    x_dot = np.empty(n_state)
    x_dot[0:n] = q_hat_dot
    x_dot[n : n + n_obs] = observer_dot
    if not sensing:
        x_dot[o_tau : o_tau + n] = tau_hat_dot
    x_dot[o_theta : o_theta + p] = theta_hat_dot
    if friction_mode == FRICTION_ADAPT:
        x_dot[o_friction : o_friction + 2 * n] = theta_f_hat_dot
    if dt > 0.0:
        for k in range(n_state):
            x_out[k] = X[k] + dt * x_dot[k]
        if friction_mode == FRICTION_ADAPT:
            for k in range(o_friction, o_friction + 2 * n):
                x_out[k] = max(x_out[k], 0.0)  # the projection of the friction estimates
    else:
        x_out[:n_state] = x_dot

    # The signal row.
    k = _put(sig, 0, e_q)
    k = _put(sig, k, s)
    k = _put(sig, k, q_hat)
    k = _put(sig, k, v_hat)
    k = _put(sig, k, q_t)
    k = _put(sig, k, v_t)
    k = _put(sig, k, theta_hat)
    k = _put(sig, k, tau_d)
    k = _put(sig, k, tau_d_dot)
    k = _put(sig, k, v_hat_dot)
    k = _put(sig, k, v_r_dot - rho)  # d_rho
    sig[k] = _dot(e_q, s_q)
    k += 1
    if friction_mode == FRICTION_ADAPT:
        k = _put(sig, k, X[o_friction : o_friction + 2 * n])
    k = _put(sig, k, tau_obs)
    k = _put(sig, k, z1)
    _put(sig, k, u)
    return u


@_jit
def _put(row, k, values):
    """row[k : k + len(values)] = values; returns the next offset."""
    m = values.shape[0]
    row[k : k + m] = values
    return k + m
