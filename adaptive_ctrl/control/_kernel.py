r"""The compiled step of controllers (a) and (b): ``backstepping.py``'s equations, loop by loop.

This module is imported (and numba with it) only when a compiled controller is first built; see
:mod:`adaptive_ctrl.control.compiled` for how it is called, cached and checked. The numpy
implementation in :mod:`adaptive_ctrl.control.backstepping` is the statement of the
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
their layout is written by :class:`adaptive_ctrl.control.compiled.CompiledStep` and read back
by :func:`_unpack`. No fastmath: the kernel must agree with the numpy oracle to 1e-12.
"""

from __future__ import annotations

import numpy as np

from .._numba import jit, jit_inlined

# Header of the integer buffer I.
H_N, H_DIM, H_NR, H_P, H_NPAR = 0, 1, 2, 3, 4
H_SENSING, H_PAPER_OBSERVER, H_FRICTION, H_GYROSCOPIC, H_SEMI_IMPLICIT = 5, 6, 7, 8, 9
H_RHO_MEASURED, H_SATURATE, H_DISTURBANCE, H_LEN = 10, 11, 12, 13
FRICTION_NONE, FRICTION_NOMINAL, FRICTION_ADAPT = 0, 1, 2
# Entries of a symmetric 3 x 3 tensor (row-major) as indices into (Ixx, Ixy, Ixz, Iyy, Iyz, Izz).
_SYM = (0, 1, 2, 1, 3, 4, 2, 4, 5)


# -- small vector helpers ------------------------------------------------------------------------
@jit
def _cross_add(scale, a0, a1, a2, b0, b1, b2, out, o):
    """out[o:o+3] += scale * (a x b)."""
    out[o] += scale * (a1 * b2 - a2 * b1)
    out[o + 1] += scale * (a2 * b0 - a0 * b2)
    out[o + 2] += scale * (a0 * b1 - a1 * b0)


@jit
def _sym_gradient(a0, a1, a2, y0, y1, y2, out, o):
    """out[o:o+6] += the gradient of y^T I a over (Ixx, Ixy, Ixz, Iyy, Iyz, Izz)."""
    out[o] += a0 * y0
    out[o + 1] += a1 * y0 + a0 * y1
    out[o + 2] += a2 * y0 + a0 * y2
    out[o + 3] += a1 * y1
    out[o + 4] += a2 * y1 + a1 * y2
    out[o + 5] += a2 * y2


# -- dense linear algebra on small arrays (loops: numba's BLAS calls cost more than the flops) ---
@jit
def _gemv(out, A, x, alpha, beta):
    """Out = beta out + alpha A x (out must not be x)."""
    for i in range(A.shape[0]):
        acc = 0.0
        for j in range(A.shape[1]):
            acc += A[i, j] * x[j]
        out[i] = beta * out[i] + alpha * acc if beta != 0.0 else alpha * acc


@jit
def _gemtv(out, A, x, alpha, beta):
    """Out = beta out + alpha A^T x (out must not be x)."""
    m = A.shape[1]
    for j in range(m):
        out[j] = beta * out[j] if beta != 0.0 else 0.0
    for i in range(A.shape[0]):
        xi = alpha * x[i]
        if xi != 0.0:
            for j in range(m):
                out[j] += A[i, j] * xi


@jit
def _dot(x, y):
    acc = 0.0
    for i in range(x.shape[0]):
        acc += x[i] * y[i]
    return acc


@jit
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


@jit
def _cho_solve(L, b):
    """X with L L^T x = b."""
    y = np.empty(b.shape[0])
    _cho_solve_into(L, b, y)
    return y


@jit
def _cho_solve_into(L, b, y):
    """Y with L L^T y = b (y may be b)."""
    m = L.shape[0]
    for i in range(m):
        y[i] = b[i]
    for i in range(m):
        for k in range(i):
            y[i] -= L[i, k] * y[k]
        y[i] /= L[i, i]
    for i in range(m - 1, -1, -1):
        for k in range(i + 1, m):
            y[i] -= L[k, i] * y[k]
        y[i] /= L[i, i]


@jit
def _solve(A, b):
    """The x with A x = b, by Gaussian elimination with partial pivoting (as LAPACK's gesv).

    An estimate theta_hat can make M_hat indefinite, so no Cholesky here.
    """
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
@jit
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


@jit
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


@jit
def _cross(a0, a1, a2, b0, b1, b2):
    """A x b, as a tuple."""
    return a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0


@jit
def _jdot(J, W, supp, strict, x, n, out, omega):
    """J_dot(q, x) = sum_k dJ/dq_k x_k into out (dim, n), by suffix sums (module docstring).

    ``omega`` (n, 3) is scratch space.
    """
    out[:, :] = 0.0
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


@jit
def _second_order(J, Jy, W, supp, strict, x, w, y, n, out, scratch):
    """[d/dq (J_dot(q, x) w)] y into out (dim,), with Jy = J_dot(q, y) (docs/theory.md, section 5).

    ``scratch`` (4, n, 3) is scratch space.
    """
    out[:] = 0.0
    omega_x, omega_y, W_y, d_omega = scratch[0], scratch[1], scratch[2], scratch[3]
    _parent_velocity(W, strict, x, n, omega_x)
    _parent_velocity(W, strict, y, n, omega_y)
    for j in range(n):  # dW_j(y) = Omega_j(y) x W_j
        W_y[j, 0], W_y[j, 1], W_y[j, 2] = _cross(
            omega_y[j, 0], omega_y[j, 1], omega_y[j, 2], W[j, 0], W[j, 1], W[j, 2]
        )
    # d Omega_j(x) along y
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
@jit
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


@jit
def _block_dot(blocks, tail, x, out, alpha=1.0, beta=0.0):
    """Out = beta out + alpha B x for the block-diagonal B = (blocks, tail)."""
    nb = blocks.shape[0]
    for b in range(nb):
        x0, x1, x2 = x[3 * b], x[3 * b + 1], x[3 * b + 2]
        for r in range(3):
            value = blocks[b, r, 0] * x0 + blocks[b, r, 1] * x1 + blocks[b, r, 2] * x2
            k = 3 * b + r
            out[k] = beta * out[k] + alpha * value if beta != 0.0 else alpha * value
    for j in range(tail.shape[0]):
        k = 3 * nb + j
        value = tail[j] * x[k]
        out[k] = beta * out[k] + alpha * value if beta != 0.0 else alpha * value


@jit
def _block_congruence(blocks, tail, J, out):
    """Out = J^T B J, (n, n), for the block-diagonal B."""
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


@jit
def _regressor_t(a, y, g0, n, nr, out):
    """Out = Y(a)^T y, (n_parameters,), with M(theta) a + g(theta) = Y(a) theta (eq. (12))."""
    out[:] = 0.0
    for i in range(n):
        l = 3 * i  # noqa: E741
        out[7 * i] = (
            (a[l] - g0[0]) * y[l] + (a[l + 1] - g0[1]) * y[l + 1] + (a[l + 2] - g0[2]) * y[l + 2]
        )
        o = 3 * n + 3 * i
        _sym_gradient(a[o], a[o + 1], a[o + 2], y[o], y[o + 1], y[o + 2], out, 7 * i + 1)
    for j in range(nr):
        out[7 * n + j] = a[6 * n + j] * y[6 * n + j]


@jit
def _gyroscopic(theta, v, v_r, n, out):
    """Out = C(v) v_r = col[0, w_r,i x (I_i w_i), 0] (docs/theory.md, section 7)."""
    out[:] = 0.0
    for i in range(n):
        o, t = 3 * n + 3 * i, 7 * i + 1
        w0, w1, w2 = v[o], v[o + 1], v[o + 2]
        Iw0 = theta[t] * w0 + theta[t + 1] * w1 + theta[t + 2] * w2
        Iw1 = theta[t + 1] * w0 + theta[t + 3] * w1 + theta[t + 4] * w2
        Iw2 = theta[t + 2] * w0 + theta[t + 4] * w1 + theta[t + 5] * w2
        _cross_add(1.0, v_r[o], v_r[o + 1], v_r[o + 2], Iw0, Iw1, Iw2, out, o)


@jit
def _gyroscopic_regressor_t(v, v_r, y, n, out):
    """Out += Y_c(v, v_r)^T y: the gradient over theta of y^T C(v) v_r."""
    for i in range(n):
        o = 3 * n + 3 * i
        # y . (w_r x I w) = (y x w_r) . (I w)
        z0 = y[o + 1] * v_r[o + 2] - y[o + 2] * v_r[o + 1]
        z1 = y[o + 2] * v_r[o] - y[o] * v_r[o + 2]
        z2 = y[o] * v_r[o + 1] - y[o + 1] * v_r[o]
        _sym_gradient(v[o], v[o + 1], v[o + 2], z0, z1, z2, out, 7 * i + 1)


@jit
def _friction(b, fc, vc, x, torque, slope):
    """F(x) = b x + f_c tanh(x / v_c) and its slope dF_i/dx_i (friction.py)."""
    for i in range(x.shape[0]):
        th = np.tanh(x[i] / vc)
        torque[i] = b[i] * x[i] + fc[i] * th
        slope[i] = b[i] + fc[i] * (1.0 - th * th) / vc


# -- the buffers ---------------------------------------------------------------------------------
@jit_inlined
def _unpack(floats, matrices, blocks_in, ints, masks):
    """Views of the constant buffers, in the order ``compiled.py`` packs them.

    ``floats`` (1-D): g0, theta_nominal, the rotor tails of K_s and K_o2, h_0, u_min, u_max, the
    friction b, f_c and v_c, the diagonal of Z. ``matrices`` (zero-padded): the CoM levers
    (n, 3), K_L, K_o1, K_q, P^-1, c1, A, D, D^-1, H_v, Gamma1 (p, p), Gamma_f (2n, 2n), Gamma_d
    (n, n). ``blocks_in``:
    the 3 x 3 blocks of K_s, then of K_o2. ``ints``: the header, then the adapted indices.
    ``masks``: the support masks (all, strict). Indexing (not reshaping) keeps every view free.
    """
    n, nr, p, npar = ints[H_N], ints[H_NR], ints[H_P], ints[H_NPAR]
    g0 = floats[0:3]
    o = 3
    theta_nominal = floats[o : o + npar]
    o += npar
    K_s_tail = floats[o : o + nr]
    o += nr
    K_o2_tail = floats[o : o + nr]
    o += nr
    h0 = floats[o : o + n]
    u_min = floats[o + n : o + 2 * n]
    u_max = floats[o + 2 * n : o + 3 * n]
    friction_b = floats[o + 3 * n : o + 4 * n]
    friction_fc = floats[o + 4 * n : o + 5 * n]
    friction_vc = floats[o + 5 * n]
    o += 5 * n + 1
    z_weight = floats[o : o + n]
    o += n
    lever = matrices[0, :n, :3]
    K_L, K_o1, K_q = matrices[1, :n, :n], matrices[2, :n, :n], matrices[3, :n, :n]
    P_inv, c1, A = matrices[4, :n, :n], matrices[5, :n, :n], matrices[6, :n, :n]
    D, D_inv, H_v = matrices[7, :n, :n], matrices[8, :n, :n], matrices[9, :n, :n]
    Gamma1, Gamma_f = matrices[10, :p, :p], matrices[11, : 2 * n, : 2 * n]
    Gamma_d = matrices[12, :n, :n]
    K_s, K_o2 = blocks_in[: 2 * n], blocks_in[2 * n : 4 * n]
    adapted = ints[H_LEN : H_LEN + p]
    supp, strict = masks[0], masks[1]
    return (
        lever, g0, theta_nominal, K_L, K_o1, K_q, P_inv, c1, A, K_s, K_s_tail, K_o2, K_o2_tail,
        Gamma1, Gamma_f, D, D_inv, h0, H_v, u_min, u_max, friction_b, friction_fc, friction_vc,
        Gamma_d, z_weight, adapted, supp, strict, o,
    )  # fmt: skip


@jit
def parameter_size(floats, matrices, blocks_in, ints, masks):
    """The number of entries of F that :func:`_unpack` reads (a check of the packing)."""
    return _unpack(floats, matrices, blocks_in, ints, masks)[-1]


# -- the step ------------------------------------------------------------------------------------
@jit
def backstepping(floats, matrices, blocks_in, ints, masks, X, inp, place, jw, x_out, sig):
    """One evaluation of controller (a) or (b): u (eq. (23)) goes to the signal row.

    Args:
        floats: the constant buffers (gains, actuator, model, options; see :func:`_unpack`).
        matrices: ditto.
        blocks_in: ditto.
        ints: ditto.
        masks: ditto.
        X: the controller state [q_hat, w | v_hat, (tau_hat), theta_hat, (theta_f_hat),
            (d_hat)].
        inp: [t, dt, q, q_dot, tau_m, q_d, q_dot_d, q_ddot_d, q_dddot_d]; dt <= 0 asks for the
            continuous-time form.
        place: Pinocchio's joint placements [t_j, R_j] at q (3, 4n).
        jw: Pinocchio's world joint Jacobian at q (6, n).
        x_out: receives the next state (dt > 0) or the state derivative (dt <= 0).
        sig: receives the signal row (e_q, s, q_hat, v_hat, q_t, v_t, theta_hat, tau_d,
            tau_d_dot, v_hat_dot, d_rho, e_q^T s_q, [theta_f_hat], [d_hat], tau_hat | tau_m, z1,
            u).
    """
    (lever, g0, theta_nominal, K_L, K_o1, K_q, P_inv, c1, A, K_s, K_s_tail, K_o2, K_o2_tail,
     Gamma1, Gamma_f, D, D_inv, h0, H_v, u_min, u_max, friction_b, friction_fc, friction_vc,
     Gamma_d, z_weight, adapted, supp, strict, _
     ) = _unpack(floats, matrices, blocks_in, ints, masks)  # fmt: skip
    n, dim, nr, p, npar = ints[H_N], ints[H_DIM], ints[H_NR], ints[H_P], ints[H_NPAR]
    sensing = ints[H_SENSING] != 0
    paper_observer = ints[H_PAPER_OBSERVER] != 0
    friction_mode = ints[H_FRICTION]
    gyroscopic = ints[H_GYROSCOPIC] != 0
    rho_measured = ints[H_RHO_MEASURED] != 0
    disturbance = ints[H_DISTURBANCE] != 0
    dt = inp[1]
    semi_implicit = dt > 0.0 and ints[H_SEMI_IMPLICIT] != 0
    q = inp[2 : 2 + n]
    q_dot = inp[2 + n : 2 + 2 * n]
    tau_m = inp[2 + 2 * n : 2 + 3 * n]
    q_d = inp[2 + 3 * n : 2 + 4 * n]
    q_dot_d = inp[2 + 4 * n : 2 + 5 * n]
    q_ddot_d = inp[2 + 5 * n : 2 + 6 * n]
    q_dddot_d = inp[2 + 6 * n : 2 + 7 * n]

    # Workspace: every vector below is a row of one of these (no allocation per vector).
    Wn = np.empty((_N_ROWS, n))
    Wd = np.empty((_D_ROWS, dim))
    Wp = np.empty((4, npar))
    Wj = np.empty((5, dim, n))
    Wm = np.empty((4, n, n))
    scratch = np.empty((5, n, 3))
    J, Jd, Jd_rho, Jd_rho_dot, Jp_T = Wj[0], Wj[1], Wj[2], Wj[3], Wj[4]
    W, omega = scratch[0], scratch[1]
    omegas = scratch[1:5]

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
    theta = Wp[0]
    theta[:] = theta_nominal
    for a in range(p):
        theta[adapted[a]] = theta_hat[a]
    if friction_mode == FRICTION_ADAPT:
        friction_b = X[o : o + n]
        friction_fc = X[o + n : o + 2 * n]
        o += 2 * n
    o_disturbance = o
    d_hat = X[o : o + n] if disturbance else X[0:0]
    if disturbance:
        o += n
    n_state = o

    # The signals that are logged live in the signal row itself.
    k = 0
    e_q = sig[k : k + n]
    k += n
    s = sig[k : k + dim]
    k += dim
    sig_q_hat = sig[k : k + n]
    k += n
    v_hat = sig[k : k + dim]
    k += dim
    q_t = sig[k : k + n]
    k += n
    v_t = sig[k : k + dim]
    k += dim
    sig_theta_hat = sig[k : k + p]
    k += p
    tau_d = sig[k : k + n]
    k += n
    tau_d_dot = sig[k : k + n]
    k += n
    v_hat_dot = sig[k : k + dim]
    k += dim
    d_rho = sig[k : k + dim]
    k += dim
    k_cross = k
    k += 1
    if friction_mode == FRICTION_ADAPT:
        sig[k : k + 2 * n] = X[o_friction : o_friction + 2 * n]
        k += 2 * n
    if disturbance:
        sig[k : k + n] = d_hat
        k += n
    sig_tau = sig[k : k + n]
    z1 = sig[k + n : k + 2 * n]
    sig_u = sig[k + 2 * n : k + 3 * n]

    e_q_dot, q_dot_r, q_ddot_r, s_q = Wn[0], Wn[1], Wn[2], Wn[3]
    F_w, slope, tau_net, rhs_n = Wn[4], Wn[5], Wn[6], Wn[7]
    Jp_v_hat, Jp_v_hat_dot, w_next = Wn[8], Wn[9], Wn[10]
    q_hat_dot, q_hat_ddot, rho_tail = Wn[11], Wn[12], Wn[13]
    F_r, slope_r, x_rho_dot, h_hat = Wn[14], Wn[15], Wn[16], Wn[17]
    Jp_v_t, injection, rate, u_applied = Wn[18], Wn[19], Wn[20], Wn[21]
    tau_hat_dot, tmp_n, tmp_n2, d_hat_dot = Wn[22], Wn[23], Wn[24], Wn[25]
    v, v_r, v_r_dot, g_hat = Wd[0], Wd[1], Wd[2], Wd[3]
    force, Yc_obs_theta, Yc_fd_theta, tmp = Wd[4], Wd[5], Wd[6], Wd[7]
    tmp2, rho, f_d, second = Wd[8], Wd[9], Wd[10], Wd[11]
    rho_dot, f_d_dot = Wd[12], Wd[13]
    grad, grad_v, d_theta = Wp[1], Wp[2], Wp[3]

    # Reference signals (section 4), eq. (14).
    _jacobian(place, jw, lever, supp, n, nr, J, W)
    _jdot(J, W, supp, strict, q_dot, n, Jd, omega)  # J_dot(q, q_dot)
    for i in range(n):
        e_q[i] = q[i] - q_d[i]
        e_q_dot[i] = q_dot[i] - q_dot_d[i]
        q_t[i] = q[i] - q_hat[i]
        sig_q_hat[i] = q_hat[i]
    _gemv(q_dot_r, K_L, e_q, -1.0, 0.0)
    _gemv(q_ddot_r, K_L, e_q_dot, -1.0, 0.0)
    for i in range(n):
        q_dot_r[i] += q_dot_d[i]
        q_ddot_r[i] += q_ddot_d[i]
        s_q[i] = q_dot[i] - q_dot_r[i]  # J+ s
    _gemv(v, J, q_dot, 1.0, 0.0)
    _gemv(v_r, J, q_dot_r, 1.0, 0.0)
    _gemv(v_r_dot, Jd, q_dot_r, 1.0, 0.0)
    _gemv(v_r_dot, J, q_ddot_r, 1.0, 1.0)
    for r in range(dim):
        s[r] = v[r] - v_r[r]  # (14)

    M_blocks = np.empty((2 * n, 3, 3))
    M_tail = np.empty(nr)
    _inertia_blocks(theta, n, nr, M_blocks, M_tail)
    g_hat[:] = 0.0  # g(theta) = col[-m_i g0, 0] (eq. (4))
    for i in range(n):
        for r in range(3):
            g_hat[3 * i + r] = -theta[7 * i] * g0[r]
    gram = Wm[0]
    gram[:, :] = 0.0
    for r in range(dim):
        for i in range(n):
            a = J[r, i]
            if a != 0.0:
                for j in range(n):
                    gram[i, j] += a * J[r, j]
    gram_factor = _cholesky(gram)
    if paper_observer:
        v_hat[:] = observer
        _gemtv(tmp_n, J, v_hat, 1.0, 0.0)
        Jp_v_hat[:] = _cho_solve(gram_factor, tmp_n)  # J+ v_hat
    else:
        Jp_v_hat[:] = observer  # w
        _gemv(v_hat, J, Jp_v_hat, 1.0, 0.0)
    for r in range(dim):
        v_t[r] = v[r] - v_hat[r]
    _block_dot(K_s, K_s_tail, s, force)
    for r in range(dim):
        force[r] -= g_hat[r]
    if gyroscopic:
        _gyroscopic(theta, v, v_hat, n, Yc_obs_theta)  # C_hat(v) v_hat
        _gyroscopic(theta, v_hat, v_r, n, Yc_fd_theta)  # C_hat(v_hat) v_r
        for r in range(dim):
            force[r] -= Yc_obs_theta[r]
    _friction(friction_b, friction_fc, friction_vc, Jp_v_hat, F_w, slope)
    _gemv(tau_net, K_q, q_t, 1.0, 0.0)
    for i in range(n):
        tau_net[i] += tau_obs[i] - F_w[i]
    if disturbance:  # the observer's torque less the disturbance estimate
        for i in range(n):
            tau_net[i] -= d_hat[i]

    # The observer (17), semi-implicit in its stiff terms (section 5).
    if not paper_observer:
        w = Jp_v_hat
        M_q, K_q2, lhs = Wm[1], Wm[2], Wm[3]
        _block_congruence(M_blocks, M_tail, J, M_q)
        _block_congruence(K_o2, K_o2_tail, J, K_q2)
        _gemv(tmp, Jd, w, 1.0, 0.0)
        _block_dot(M_blocks, M_tail, tmp, tmp2)
        for r in range(dim):
            tmp2[r] = force[r] - tmp2[r]
        _gemtv(rhs_n, J, tmp2, 1.0, 0.0)
        for i in range(n):
            rhs_n[i] += tau_net[i]
        if semi_implicit:
            for i in range(n):
                for j in range(n):
                    lhs[i, j] = M_q[i, j] + dt * K_q2[i, j]
                lhs[i, i] += dt * slope[i]
            _gemv(tmp_n, K_q2, q_dot, 1.0, 0.0)
            for i in range(n):
                tmp_n[i] = rhs_n[i] + tmp_n[i] + slope[i] * w[i]
            _gemv(tmp_n2, M_q, w, 1.0, 0.0)
            for i in range(n):
                tmp_n2[i] += dt * tmp_n[i]
            w_next[:] = _solve(lhs, tmp_n2)
            for i in range(n):
                Jp_v_hat_dot[i] = (w_next[i] - w[i]) / dt
        else:
            for i in range(n):
                tmp_n2[i] = q_dot[i] - w[i]
            _gemv(tmp_n, K_q2, tmp_n2, 1.0, 0.0)
            for i in range(n):
                tmp_n[i] += rhs_n[i]
            Jp_v_hat_dot[:] = _solve(M_q, tmp_n)
        _gemv(v_hat_dot, Jd, w, 1.0, 0.0)
        _gemv(v_hat_dot, J, Jp_v_hat_dot, 1.0, 1.0)
        observer_dot = Jp_v_hat_dot
    else:
        for r in range(dim):  # J+^T, row by row
            for i in range(n):
                tmp_n[i] = J[r, i]
            _cho_solve_into(gram_factor, tmp_n, Jp_T[r])
        rhs = Wd[14]
        _gemv(rhs, Jp_T, tau_net, 1.0, 0.0)
        for r in range(dim):
            rhs[r] += force[r]
        if semi_implicit:
            lhs_d = np.zeros((dim, dim))
            for b in range(2 * n):
                for r in range(3):
                    for c in range(3):
                        lhs_d[3 * b + r, 3 * b + c] = M_blocks[b, r, c] + dt * K_o2[b, r, c]
            for j in range(nr):
                lhs_d[6 * n + j, 6 * n + j] = M_tail[j] + dt * K_o2_tail[j]
            D_v = np.zeros((dim, dim))  # J+^T diag(F') J+
            for i in range(n):
                if slope[i] != 0.0:
                    for r in range(dim):
                        a = slope[i] * Jp_T[r, i]
                        for c in range(dim):
                            D_v[r, c] += a * Jp_T[c, i]
            for r in range(dim):
                for c in range(dim):
                    lhs_d[r, c] += dt * D_v[r, c]
            _block_dot(K_o2, K_o2_tail, v, tmp)
            _gemv(tmp, D_v, v_hat, 1.0, 1.0)
            _block_dot(M_blocks, M_tail, v_hat, tmp2)
            for r in range(dim):
                tmp2[r] += dt * (rhs[r] + tmp[r])
            v_next = _solve(lhs_d, tmp2)
            for r in range(dim):
                v_hat_dot[r] = (v_next[r] - v_hat[r]) / dt
        else:
            _block_dot(K_o2, K_o2_tail, v_t, tmp)
            for r in range(dim):
                tmp[r] += rhs[r]
            for b in range(2 * n):
                v_hat_dot[3 * b : 3 * b + 3] = _solve(M_blocks[b], tmp[3 * b : 3 * b + 3])
            for j in range(nr):
                v_hat_dot[6 * n + j] = tmp[6 * n + j] / M_tail[j]
        # d/dt (J+ v_hat) = J+_dot v_hat + J+ v_hat_dot (section 5).
        _gemv(tmp, J, Jp_v_hat, -1.0, 0.0)
        for r in range(dim):
            tmp[r] += v_hat[r]
        _gemtv(tmp_n, Jd, tmp, 1.0, 0.0)
        _gemv(tmp2, Jd, Jp_v_hat, 1.0, 0.0)
        _gemtv(tmp_n, J, tmp2, -1.0, 1.0)
        Jp_v_hat_dot[:] = _cho_solve(gram_factor, tmp_n)
        _gemtv(Jp_v_hat_dot, Jp_T, v_hat_dot, 1.0, 1.0)
        observer_dot = v_hat_dot
    _gemv(q_hat_dot, K_o1, q_t, 1.0, 0.0)  # (19)
    for i in range(n):
        q_hat_dot[i] += Jp_v_hat[i]
        tmp_n[i] = q_dot[i] - q_hat_dot[i]
    _gemv(q_hat_ddot, K_o1, tmp_n, 1.0, 0.0)
    for i in range(n):
        q_hat_ddot[i] += Jp_v_hat_dot[i]

    # rho: v_r_dot with q_hat_dot where it multiplies d/dq (section 5).
    x_rho = q_dot if rho_measured else q_hat_dot
    _jdot(J, W, supp, strict, x_rho, n, Jd_rho, omega)
    for i in range(n):
        tmp_n[i] = x_rho[i] - q_dot_d[i]
    _gemv(rho_tail, K_L, tmp_n, -1.0, 0.0)
    for i in range(n):
        rho_tail[i] += q_ddot_d[i]
    _gemv(rho, Jd_rho, q_dot_r, 1.0, 0.0)
    _gemv(rho, J, rho_tail, 1.0, 1.0)

    # Adaptation (20): -Gamma1 (Y(v_r_dot)^T s + Y(v_hat_dot)^T v_t).
    _regressor_t(v_r_dot, s, g0, n, nr, grad)
    _regressor_t(v_hat_dot, v_t, g0, n, nr, grad_v)
    for a in range(npar):
        grad[a] += grad_v[a]
    if gyroscopic:  # Y_c(v_hat, v_r) pairs with s, Y_c(v, v_hat) with v_t (section 7)
        _gyroscopic_regressor_t(v_hat, v_r, s, n, grad)
        _gyroscopic_regressor_t(v, v_hat, v_t, n, grad)
    theta_hat_dot = grad_v[:p]  # grad_v is free again
    for a in range(p):
        acc = 0.0
        for b in range(p):
            acc += Gamma1[a, b] * grad[adapted[b]]
        theta_hat_dot[a] = -acc

    # Desired force and torque (16).
    _block_dot(M_blocks, M_tail, rho, f_d)
    for r in range(dim):
        tmp[r] = v_hat[r] - v_r[r]
    _block_dot(K_s, K_s_tail, tmp, f_d, -1.0, 1.0)
    for r in range(dim):
        f_d[r] += g_hat[r]
    if gyroscopic:
        for r in range(dim):
            f_d[r] += Yc_fd_theta[r]
    _friction(friction_b, friction_fc, friction_vc, q_dot_r, F_r, slope_r)
    _gemtv(tau_d, J, f_d, 1.0, 0.0)
    for i in range(n):
        tau_d[i] += F_r[i]
    if disturbance:
        for i in range(n):
            tau_d[i] += d_hat[i]

    # tau_d_dot, exactly (section 5).
    if rho_measured:
        _gemv(tmp, Jd, q_dot, -1.0, 0.0)
        for r in range(dim):
            tmp[r] += v_hat_dot[r]
        _gemtv(tmp_n, J, tmp, 1.0, 0.0)
        x_rho_dot[:] = _cho_solve(gram_factor, tmp_n)
    else:
        x_rho_dot[:] = q_hat_ddot
    _jdot(J, W, supp, strict, x_rho_dot, n, Jd_rho_dot, omega)
    _second_order(J, Jd, W, supp, strict, x_rho, q_dot_r, q_dot, n, second, omegas)
    for i in range(n):
        tmp_n[i] = x_rho_dot[i] - q_ddot_d[i]
    _gemv(tmp_n2, K_L, tmp_n, -1.0, 0.0)
    for i in range(n):
        tmp_n2[i] += q_dddot_d[i]
    rho_dot[:] = second
    _gemv(rho_dot, Jd_rho_dot, q_dot_r, 1.0, 1.0)
    _gemv(rho_dot, Jd_rho, q_ddot_r, 1.0, 1.0)
    _gemv(rho_dot, Jd, rho_tail, 1.0, 1.0)
    _gemv(rho_dot, J, tmp_n2, 1.0, 1.0)
    d_theta[:] = 0.0
    for a in range(p):
        d_theta[adapted[a]] = theta_hat_dot[a]
    # Y(rho) d_theta = M(d_theta) rho + g(d_theta)
    dM_blocks = np.empty((2 * n, 3, 3))
    dM_tail = np.empty(nr)
    _inertia_blocks(d_theta, n, nr, dM_blocks, dM_tail)
    _block_dot(dM_blocks, dM_tail, rho, f_d_dot)
    for i in range(n):
        for r in range(3):
            f_d_dot[3 * i + r] -= d_theta[7 * i] * g0[r]
    if gyroscopic:
        _gyroscopic(d_theta, v_hat, v_r, n, tmp)
        for r in range(dim):
            f_d_dot[r] += tmp[r]
    _block_dot(M_blocks, M_tail, rho_dot, f_d_dot, 1.0, 1.0)
    for r in range(dim):
        tmp[r] = v_hat_dot[r] - v_r_dot[r]
    _block_dot(K_s, K_s_tail, tmp, f_d_dot, -1.0, 1.0)
    if gyroscopic:  # d/dt [C_hat(v_hat) v_r] at fixed theta
        _gyroscopic(theta, v_hat_dot, v_r, n, tmp)
        for r in range(dim):
            f_d_dot[r] += tmp[r]
        _gyroscopic(theta, v_hat, v_r_dot, n, tmp)
        for r in range(dim):
            f_d_dot[r] += tmp[r]
    _gemtv(tau_d_dot, Jd, f_d, 1.0, 0.0)
    _gemtv(tau_d_dot, J, f_d_dot, 1.0, 1.0)
    for i in range(n):
        tau_d_dot[i] += slope_r[i] * q_ddot_r[i]

    if friction_mode == FRICTION_ADAPT:
        # -Gamma_f (Y_f(q_dot_r)^T s_q + Y_f(J+ v_hat)^T (q_dot - J+ v_hat)), projected at 0.
        basis = np.empty(2 * n)
        for i in range(n):
            y_v = q_dot[i] - Jp_v_hat[i]
            basis[i] = q_dot_r[i] * s_q[i] + Jp_v_hat[i] * y_v
            basis[n + i] = (
                np.tanh(q_dot_r[i] / friction_vc) * s_q[i]
                + np.tanh(Jp_v_hat[i] / friction_vc) * y_v
            )
        theta_f_hat_dot = np.empty(2 * n)
        _gemv(theta_f_hat_dot, Gamma_f, basis, -1.0, 0.0)
        for i in range(n):
            if X[o_friction + i] <= 0.0 and theta_f_hat_dot[i] < 0.0:
                theta_f_hat_dot[i] = 0.0
            if X[o_friction + n + i] <= 0.0 and theta_f_hat_dot[n + i] < 0.0:
                theta_f_hat_dot[n + i] = 0.0
        for i in range(n):
            tau_d_dot[i] += (
                q_dot_r[i] * theta_f_hat_dot[i]
                + np.tanh(q_dot_r[i] / friction_vc) * theta_f_hat_dot[n + i]
            )

    if disturbance:
        # -Gamma_d (s_q + q_dot - J+ v_hat): the friction law with the basis 1.
        for i in range(n):
            tmp_n[i] = s_q[i] + q_dot[i] - Jp_v_hat[i]
        _gemv(d_hat_dot, Gamma_d, tmp_n, -1.0, 0.0)
        for i in range(n):
            tau_d_dot[i] += d_hat_dot[i]

    # The input (23) and the torque observer (18).
    _gemv(h_hat, H_v, q_dot, 1.0, 0.0)
    for i in range(n):
        h_hat[i] += h0[i]
        z1[i] = tau_obs[i] - tau_d[i]  # (15)
        Jp_v_t[i] = q_dot[i] - Jp_v_hat[i]
        tmp_n[i] = s_q[i] + Jp_v_t[i]
    if sensing:
        injection[:] = 0.0
    else:
        _gemv(injection, P_inv, tmp_n, 1.0, 0.0)  # P^-1 J+ (s + v_t), (18)
    _gemv(rate, A, tau_obs, -1.0, 0.0)
    _gemv(rate, c1, z1, -1.0, 1.0)
    for i in range(n):
        rate[i] += -h_hat[i] - injection[i] - z_weight[i] * s_q[i] + tau_d_dot[i]
    u = np.empty(n)
    _gemv(u, D_inv, rate, 1.0, 0.0)
    if not sensing:
        u_applied[:] = u
        if ints[H_SATURATE] != 0:
            for i in range(n):
                u_applied[i] = min(max(u_applied[i], u_min[i]), u_max[i])
        _gemv(tau_hat_dot, A, tau_obs, 1.0, 0.0)
        _gemv(tau_hat_dot, D, u_applied, 1.0, 1.0)
        for i in range(n):
            tau_hat_dot[i] += h_hat[i] + injection[i]  # (18)

    # The state derivative, or the next state.
    x_dot = x_out if dt <= 0.0 else np.empty(n_state)
    x_dot[0:n] = q_hat_dot
    x_dot[n : n + n_obs] = observer_dot
    if not sensing:
        x_dot[o_tau : o_tau + n] = tau_hat_dot
    x_dot[o_theta : o_theta + p] = theta_hat_dot
    if friction_mode == FRICTION_ADAPT:
        x_dot[o_friction : o_friction + 2 * n] = theta_f_hat_dot
    if disturbance:
        x_dot[o_disturbance : o_disturbance + n] = d_hat_dot
    if dt > 0.0:
        for k in range(n_state):
            x_out[k] = X[k] + dt * x_dot[k]
        if friction_mode == FRICTION_ADAPT:
            for k in range(o_friction, o_friction + 2 * n):
                x_out[k] = max(x_out[k], 0.0)  # the projection of the friction estimates

    # The rest of the signal row.
    sig_theta_hat[:] = theta_hat
    for r in range(dim):
        d_rho[r] = v_r_dot[r] - rho[r]
    sig[k_cross] = _dot(e_q, s_q)
    sig_tau[:] = tau_obs
    sig_u[:] = u


# Rows of the n- and dim-sized workspaces of :func:`backstepping`.
_N_ROWS, _D_ROWS = 26, 15
