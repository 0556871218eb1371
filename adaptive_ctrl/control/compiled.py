"""The compiled step of controllers (a) and (b): when it applies, how it is built and cached.

A backstepping controller with ``kernel="numba"`` (or ``"auto"``, the default, where numba is
installed and the options are supported) packs its constants once into flat buffers and calls
:func:`adaptive_ctrl.control._kernel.backstepping` at every evaluation. The kernel is
compiled on first use (about a minute, with a one-line message on stderr) and cached on disk by
numba: next to the package when it is writable, else in the user's cache folder (set
``NUMBA_CACHE_DIR`` to choose), else, on a read-only system, in memory for the process.
``adaptive-ctrl warmup`` fills the cache ahead of time.

What the kernel covers: both observers, every friction mode, the gyroscopic term, both
discretizations and both rho velocities, with a constant D and an affine drift h = h_0 + H_v q_dot
(every built-in actuator) and gains K_s, K_o2 in M's block layout (the paper's and
:meth:`~adaptive_ctrl.control.BacksteppingGains.for_arm`'s). ``adapt_actuator=True``, a callable D
or h, and dense K_s / K_o2 stay on the numpy path (:func:`unsupported` says why).
"""

from __future__ import annotations

import os
import sys
import time
from types import ModuleType
from typing import TYPE_CHECKING, Any

import numpy as np
import pinocchio as pin

from ..exceptions import GainError, ShapeError
from ..model.nonminimal import BlockDiagonal

if TYPE_CHECKING:
    from .backstepping import _BacksteppingBase
    from .base import Measurement, Reference

__all__ = ["CompiledStep", "available", "load_kernel", "unsupported", "warmup"]


def available() -> bool:
    """Whether numba can be imported (the compiled step needs it)."""
    try:
        import numba  # noqa: F401
    except ImportError:
        return False
    return True


def load_kernel() -> ModuleType:
    """The kernel module (importing it imports numba; nothing compiles before a first call)."""
    from . import _kernel

    return _kernel


def _cache_index(dispatcher: Any) -> str | None:
    """The file of numba's on-disk cache index of a dispatcher, if it has one."""
    cache_file = getattr(getattr(dispatcher, "_cache", None), "_cache_file", None)
    path = getattr(cache_file, "_index_path", None)
    return path if isinstance(path, str) else None


def cache_folder() -> str:
    """Where numba keeps the kernel's compiled code ("memory" when it has no writable folder)."""
    index = _cache_index(load_kernel().backstepping)
    return os.path.dirname(index) if index else "memory (no writable cache folder)"


_ANNOUNCED = False


def _compile_notice(dispatcher: Any, call: Any, quiet: bool) -> Any:
    """Make the first call of ``dispatcher`` (through ``call``), announcing a compilation.

    Only the first call in a process can compile (every controller shares one signature).
    """
    global _ANNOUNCED
    if _ANNOUNCED:
        return call()
    _ANNOUNCED = True
    index = _cache_index(dispatcher)
    cached = index is not None and os.path.exists(index)
    if not cached and not quiet:
        print(
            "adaptive_ctrl: compiling the controller kernel for this machine (once; 30-90 s)...",
            file=sys.stderr,
            flush=True,
        )
    start = time.perf_counter()
    out = call()
    elapsed = time.perf_counter() - start
    misses = sum(dispatcher.stats.cache_misses.values()) if hasattr(dispatcher, "stats") else 0
    if not quiet and (not cached or misses):
        where = cache_folder()
        print(
            f"adaptive_ctrl: controller kernel compiled in {elapsed:.0f} s; cached in {where}.",
            file=sys.stderr,
            flush=True,
        )
    return out


def unsupported(controller: _BacksteppingBase) -> str | None:
    """Why the compiled step cannot run this controller, or ``None`` if it can."""
    act = controller.actuator
    if controller.adaptation == "natural":
        return "adaptation='natural' (the natural adaptation law)"
    if controller.adapt_actuator:
        return "adapt_actuator=True (the adaptation (21) of the actuator parameters)"
    if act.D is None:
        return "a callable actuator input matrix D(q, q_dot, t)"
    if act.has_callable_drift:
        return "a callable actuator drift h(q, q_dot, t)"
    n2 = 2 * controller.n
    for name in ("K_s", "K_o2"):
        if BlockDiagonal.from_dense(getattr(controller.g, name), n2) is None:
            return f"a dense {name} (the kernel takes M's 3 x 3 block layout)"
    return None


def _blocks(matrix: np.ndarray, n_blocks: int) -> tuple[np.ndarray, np.ndarray]:
    blocks = BlockDiagonal.from_dense(matrix, n_blocks)
    assert blocks is not None  # checked by unsupported()
    return blocks.blocks, blocks.tail


class CompiledStep:
    """The kernel's buffers for one controller, and the call that fills them.

    Args:
        controller: controller (a) or (b), built; its constants are read once here.

    Raises:
        GainError: the controller has an option the kernel does not cover (see
            :func:`unsupported`).
    """

    def __init__(self, controller: _BacksteppingBase, *, quiet: bool = False) -> None:
        reason = unsupported(controller)
        if reason is not None:
            raise GainError(f"kernel='numba' does not cover {reason}; use kernel='numpy'.")
        self.kernel = load_kernel()
        self._quiet = quiet
        self._first = True
        c, g, act, model = controller, controller.g, controller.actuator, controller.model
        n, dim, nr = c.n, c.dim, model.n_rotors
        p = len(c.adapted_index)
        self.n = n
        arm = model.arm
        self._arm = arm
        self._kin = model._kin
        self._kin_data = model._kin.createData()
        k = self.kernel
        header = np.zeros(k.H_LEN, dtype=np.int64)
        header[k.H_N], header[k.H_DIM], header[k.H_NR] = n, dim, nr
        header[k.H_P], header[k.H_NPAR] = p, model.n_parameters
        header[k.H_SENSING] = int(not c._has_torque_observer)
        header[k.H_PAPER_OBSERVER] = int(c.observer == "paper")
        header[k.H_FRICTION] = {
            "none": k.FRICTION_NONE,
            "nominal": k.FRICTION_NOMINAL,
            "adapt": k.FRICTION_ADAPT,
        }[c.friction_mode]
        header[k.H_GYROSCOPIC] = int(c.gyroscopic)
        header[k.H_SEMI_IMPLICIT] = int(c.discretization == "semi-implicit")
        header[k.H_RHO_MEASURED] = int(c.rho_velocity == "measured")
        header[k.H_SATURATE] = int(act.u_max is not None)
        header[k.H_DISTURBANCE] = int(g.Gamma_d is not None)
        supports = model._support_mask
        strict = supports & ~np.eye(n, dtype=bool)
        self.I = np.concatenate((header, np.asarray(c.adapted_index, dtype=np.int64)))
        self.S = np.stack((supports, strict)).astype(np.int64)
        levers = model._levers
        K_s, K_s_tail = _blocks(g.K_s, 2 * n)
        K_o2, K_o2_tail = _blocks(g.K_o2, 2 * n)
        self.B = np.ascontiguousarray(np.concatenate((K_s, K_o2)), dtype=float)
        Gamma_f = g.Gamma_f if g.Gamma_f is not None else np.zeros((2 * n, 2 * n))
        D = np.asarray(act.D, dtype=float)
        u_max = act.u_max if act.u_max is not None else np.full(n, np.inf)
        fric = c.friction_nominal
        matrices = [
            levers, g.K_L, g.K_o1, g.K_q, g.P_inv, g.c1, act.A, D, np.linalg.inv(D),
            act.h_velocity if act.h_velocity is not None else np.zeros((n, n)),
            g.Gamma1, Gamma_f, g.Gamma_d if g.Gamma_d is not None else np.zeros((n, n)),
        ]  # fmt: skip
        size = max(3, 2 * n, p)
        self.M = np.zeros((len(matrices), size, size))
        for index, matrix in enumerate(matrices):
            matrix = np.asarray(matrix, dtype=float)
            self.M[index, : matrix.shape[0], : matrix.shape[1]] = matrix
        vectors = [
            model._g0, c.theta_nominal, K_s_tail, K_o2_tail,
            act.h0 if act.h0 is not None else np.zeros(n),
            -u_max, u_max, fric.damping, fric.coulomb, [fric.velocity_scale],
            g.Z if g.Z is not None else np.ones(n),
        ]  # fmt: skip
        self.F = np.concatenate([np.asarray(part, dtype=float).ravel() for part in vectors])
        self.inp = np.zeros(2 + 7 * n)
        self._inputs = self.inp[2:]
        self._q = self.inp[2 : 2 + n]
        self._no_torque = np.zeros(n)
        size = c._layout[list(c._layout)[-1]].stop
        self._size = size
        self._state_names = tuple(c._layout)
        names: list[tuple[str, int]] = [
            ("e_q", n), ("s", dim), ("q_hat", n), ("v_hat", dim), ("q_t", n), ("v_t", dim),
            ("theta_hat", p), ("tau_d", n), ("tau_d_dot", n), ("v_hat_dot", dim),
            ("d_rho", dim), ("cross_eq_s", 1),
        ]  # fmt: skip
        if c.friction_mode == "adapt":
            names.append(("theta_f_hat", 2 * n))
        if g.Gamma_d is not None:
            names.append(("d_hat", n))
        names += [("tau_m" if header[k.H_SENSING] else "tau_hat", n), ("z1", n), ("u", n)]
        self.row = np.zeros(sum(size for _, size in names))
        self.layout: dict[str, slice] = {}
        start = 0
        for name, width in names:
            self.layout[name] = slice(start, start + width)
            start += width
        self._u = self.layout["u"]
        self._identity = arm._identity_map

    def _call(self, x: np.ndarray, out: np.ndarray) -> np.ndarray:
        """Run the kernel on state x into out; returns u, a new array.

        The kernel itself returns nothing, which spares numba boxing an array.
        """
        q = self._q
        q_pin = q if self._identity else self._arm.to_pinocchio(q)
        place = pin.computeStaticRegressor(self._kin, self._kin_data, q_pin)
        jw = pin.computeJointJacobians(self._kin, self._kin_data)
        args = (self.F, self.M, self.B, self.I, self.S, x, self.inp, place, jw, out, self.row)
        if self._first:
            self._first = False
            dispatcher = self.kernel.backstepping
            _compile_notice(dispatcher, lambda: dispatcher(*args), self._quiet)
        else:
            self.kernel.backstepping(*args)
        return self.row[self._u].copy()

    def fill(self, t: float, dt: float, meas: Measurement, ref: Reference) -> None:
        """Copy one sample's inputs into the input buffer (any array-likes of the right size)."""
        inp = self.inp
        inp[0] = t
        inp[1] = dt
        tau = self._no_torque if meas.tau is None else meas.tau
        parts: tuple[Any, ...] = (
            meas.q,
            meas.q_dot,
            tau,
            ref.q,
            ref.q_dot,
            ref.q_ddot,
            ref.q_dddot,
        )
        try:
            np.concatenate(parts, out=self._inputs)  # one call for the seven vectors
        except ValueError:
            sizes = [np.shape(part) for part in parts]
            raise ShapeError(
                f"the measurement and reference must be seven vectors of {self.n} entries "
                f"(q, q_dot, tau, q_d, q_d_dot, q_d_ddot, q_d_dddot); got shapes {sizes}."
            ) from None

    def _state(self, x: np.ndarray) -> np.ndarray:
        """X as the kernel reads it, refused unless it has the state's size.

        The kernel does not check bounds, so a wrong size must never reach it.
        """
        x = np.ascontiguousarray(x, dtype=float)
        if x.shape != (self._size,):
            hint = " (call reset() before the first step)" if x.size == 0 else ""
            raise ShapeError(
                f"the controller state has shape {x.shape}; this controller's state "
                f"({', '.join(self._state_names)}) has shape ({self._size},){hint}."
            )
        return x

    def step(
        self, x: np.ndarray, t: float, meas: Measurement, ref: Reference, dt: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """The input u and the next state (a new array: a state kept by the caller stays)."""
        x = self._state(x)
        self.fill(t, dt, meas, ref)
        out = np.empty(self._size)
        return self._call(x, out), out

    def evaluate(
        self, x: np.ndarray, t: float, meas: Measurement, ref: Reference
    ) -> tuple[np.ndarray, np.ndarray]:
        """The input u and the state derivative (a new array)."""
        x = self._state(x)
        self.fill(t, 0.0, meas, ref)
        x_dot = np.empty(self._size)
        return self._call(x, x_dot), x_dot


def warmup(*, quiet: bool = False) -> float:
    """Compile (or load from the cache) the controller kernel; returns the seconds it took."""
    from ..model import arm as arm_module
    from ..model.actuators import Actuator
    from ..model.nonminimal import NonMinimalModel
    from .backstepping import ObserverBacksteppingController
    from .base import Measurement, Reference

    start = time.perf_counter()
    arm = arm_module.load_arm("paper_2dof")
    controller = ObserverBacksteppingController(
        NonMinimalModel(arm), Actuator.paper(arm.n), kernel="numba"
    )
    controller.compiled_step(quiet=quiet)
    meas = Measurement(np.array([0.1, 0.2]), np.zeros(2))
    zero = np.zeros(2)
    ref = Reference(zero, zero, zero, zero)
    controller.reset(0.0, meas, ref)
    controller.step(0.0, meas, ref, 1e-3)
    return time.perf_counter() - start
