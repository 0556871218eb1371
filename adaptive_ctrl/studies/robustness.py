"""How robust is a controller: its margins along each axis of an uncertainty set, and its corners.

:func:`margins` takes a study and an :class:`~adaptive_ctrl.sim.Uncertainty` (the study's
``[uncertainty]`` table, or the typical real arm) and reports:

* the **nominal run**: the study as given, its RMS tracking error ||e_q|| over the study's last
  metric window, and the **bound** a run must meet (``bound``, default twice the nominal RMS
  and at least 5e-3 rad). A case *passes* if it does not diverge and its RMS is at most the
  bound;
* the **margin of each axis** (:data:`AXES`: friction down and up, bandwidth down and up, gain
  down and up, delay, q resolution, q_dot noise, payload): the largest departure from the model
  the controller takes, found by bisection between the nominal value and a cap
  (:func:`bisect_margin`). The cap is tried first (if it passes the margin is ">= cap"); the
  reported margin is always the last value that *passed*, and the first value that failed is
  reported next to it, so a case shown to diverge is never inside a reported margin;
* every **corner** of the uncertainty set (:meth:`~adaptive_ctrl.sim.Uncertainty.corners`),
  passed or failed, with its RMS;
* a **linear estimate** (:func:`linear_estimate`), labelled as one: the largest spectral
  radius of the closed loop's one-period map, linearised by central differences at a few
  sample times of the nominal run, at nominal and at each corner's deterministic part
  (friction, bandwidth, gain, payload; the delay, noise and quantisation are left out).

Each perturbed run is ``study.run(perturbation=...)``: the study's controller, actuator model and
reference, on a true plant and sensors built by :meth:`Perturbation.apply
<adaptive_ctrl.sim.Perturbation.apply>` from the study's own (their noise, delay, damping and
friction scaled or added to). The axes and the corners are independent tasks on the sweeps'
executors (a process pool, Dask, or serially); each axis bisects serially in its task.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from .._progress import progress_bar
from ..exceptions import SimulationDiverged, StudyError
from ..sim.uncertainty import Perturbation, Uncertainty
from .study import Study, write_atomic

if TYPE_CHECKING:  # pragma: no cover
    from matplotlib.figure import Figure

__all__ = ["AXES", "Axis", "MarginsReport", "bisect_margin", "linear_estimate", "margins"]

Scale = Literal["linear", "log", "int"]
#: The growth rate [1/s] above which the linear estimate calls a loop unstable: a radius rho
#: of the one-period map above exp(T * GROWTH_RATE).
GROWTH_RATE = 1.0
_FORMAT = "adaptive_ctrl.Margins/1"


@dataclass(frozen=True)
class Axis:
    """One direction of departure from the model, explored from ``start`` toward ``cap``.

    Attributes:
        name: its label (``"bandwidth down"``).
        field: the :class:`~adaptive_ctrl.sim.Perturbation` field it moves.
        start: the nominal value (passes by assumption: the nominal run).
        cap: the furthest value tried.
        scale: how bisection splits an interval: ``"log"`` (geometric; from 0 by decades),
            ``"linear"`` or ``"int"`` (whole numbers).
        unit: the unit of the value, for reports.
    """

    name: str
    field: str
    start: float
    cap: float
    scale: Scale
    unit: str = "x"


#: The axes :func:`margins` bisects, with their caps.
AXES: tuple[Axis, ...] = (
    Axis("friction down", "friction", 1.0, 0.0, "linear"),
    Axis("friction up", "friction", 1.0, 10.0, "log"),
    Axis("bandwidth down", "bandwidth", 1.0, 0.1, "log"),
    Axis("bandwidth up", "bandwidth", 1.0, 10.0, "log"),
    Axis("gain down", "gain", 1.0, 0.1, "log"),
    Axis("gain up", "gain", 1.0, 10.0, "log"),
    Axis("delay", "delay", 0, 20, "int", "samples"),
    Axis("q resolution", "resolution", 0.0, 2.0 * math.pi / 2**8, "log", "rad"),
    Axis("q_dot noise", "velocity_noise", 0.0, 1.0, "log", "rad/s"),
    Axis("payload", "payload", 0.0, 1.0, "linear", "of the arm's mass"),
)


# ---------------------------------------------------------------------------------------------
# Bisection
# ---------------------------------------------------------------------------------------------


def _midpoint(good: float, bad: float, scale: Scale) -> float | None:
    if scale == "int":
        if abs(bad - good) <= 1:
            return None
        return int((good + bad) // 2)
    if scale == "log":
        if good == 0.0:
            return bad / 10.0  # from no perturbation: a decade at a time
        if bad == 0.0:
            return good / 10.0
        return math.sqrt(good * bad)
    return 0.5 * (good + bad)


def bisect_margin(
    passes: Callable[[float], bool],
    start: float,
    cap: float,
    *,
    steps: int = 5,
    scale: Scale = "log",
) -> dict[str, Any]:
    """The furthest value from ``start`` toward ``cap`` at which ``passes`` holds, by bisection.

    ``start`` is taken to pass (it is not evaluated). The cap is evaluated first: if it passes,
    the margin is the cap. Otherwise the interval [start, cap] is split ``steps`` times (fewer
    for whole numbers once it is one wide), keeping a passing and a failing end.

    Args:
        passes: the test of a value.
        start: the value known to pass.
        cap: the furthest value to try.
        steps: evaluations after the cap.
        scale: ``"log"`` (geometric midpoints; a decade at a time from 0), ``"linear"`` or
            ``"int"``.

    Returns:
        A dict: ``margin`` (the last passing value: ``start`` if nothing else passed),
        ``failing`` (the failing value closest to it, ``None`` if the cap passed), ``at_cap``,
        and ``evaluations``, the ``[value, passed]`` pairs in the order tried.

    Raises:
        StudyError: ``steps`` is negative or ``scale`` unknown.
    """
    if steps < 0:
        raise StudyError(f"steps: must be non-negative (bisection steps), got {steps}.")
    if scale not in ("linear", "log", "int"):
        raise StudyError(f"scale: unknown value {scale!r}; allowed values: linear, log, int.")
    evaluations: list[list[Any]] = []

    def test(value: float) -> bool:
        ok = bool(passes(value))
        evaluations.append([value, ok])
        return ok

    if test(cap):
        return {"margin": cap, "failing": None, "at_cap": True, "evaluations": evaluations}
    good, bad = start, cap
    for _ in range(steps):
        mid = _midpoint(good, bad, scale)
        if mid is None:
            break
        if test(mid):
            good = mid
        else:
            bad = mid
    return {"margin": good, "failing": bad, "at_cap": False, "evaluations": evaluations}


# ---------------------------------------------------------------------------------------------
# One case, and the tasks (executed in workers)
# ---------------------------------------------------------------------------------------------


def _case(
    study: Study, perturbation: Perturbation, window: tuple[float, float], bound: float
) -> dict[str, Any]:
    """Run one perturbed case: its RMS ||e_q|| over the window and whether it passes."""
    try:
        result = study.run(perturbation=perturbation)
    except SimulationDiverged as err:
        return {"rms": math.nan, "passed": False, "diverged": True, "diverged_at": err.time}
    rms = float(result.metrics(window=window)["rms_e_q_norm"])
    passed = bool(math.isfinite(rms) and rms <= bound)
    return {"rms": rms, "passed": passed, "diverged": False, "diverged_at": None}


def _task(
    study_dict: dict[str, Any],
    kind: str,
    what: dict[str, Any],
    window: tuple[float, float],
    bound: float,
    steps: int,
) -> dict[str, Any]:
    """One axis (bisected serially) or one corner; module level, so that workers import it."""
    study = Study.from_dict(study_dict)
    start = time.perf_counter()
    if kind == "corner":
        case = _case(study, Perturbation.from_dict(what["perturbation"]), window, bound)
        return {**what, **case, "simulations": 1, "elapsed_s": time.perf_counter() - start}
    axis = Axis(**what)
    cases: dict[float, dict[str, Any]] = {}

    def passes(value: float) -> bool:
        values: dict[str, Any] = {axis.field: value}
        case = _case(study, Perturbation(**values), window, bound)
        cases[value] = case
        return bool(case["passed"])

    found = bisect_margin(passes, axis.start, axis.cap, steps=steps, scale=axis.scale)
    found["evaluations"] = [
        {"value": v, "passed": ok, "rms": cases[v]["rms"], "diverged": cases[v]["diverged"]}
        for v, ok in found["evaluations"]
    ]
    return {
        **dataclasses.asdict(axis),
        **found,
        "simulations": len(found["evaluations"]),
        "elapsed_s": time.perf_counter() - start,
    }


# ---------------------------------------------------------------------------------------------
# The linear estimate
# ---------------------------------------------------------------------------------------------


def linear_estimate(
    study: Study,
    perturbations: Sequence[Perturbation] = (Perturbation(),),
    *,
    points: int = 5,
    eps: float = 1e-6,
) -> list[float]:
    """An estimate of stability: the largest spectral radius of the one-period closed-loop map.

    The study's nominal run is computed with exact measurements up to ``points`` sample times
    spread over the run; at each, the map z_k -> z_(k+1) of one control period (z the plant
    state [q, q_dot, tau] and the controller's state, the reference held at its samples) is
    linearised by central differences, on the true plant of each perturbation's deterministic
    part (friction, bandwidth, gain, payload: its delay, noise and quantisation are ignored).
    A radius above 1 says the loop, frozen at that time, grows. It is an estimate: a
    time-varying nonlinear loop can diverge with every frozen radius below 1, or converge
    with one above.

    Args:
        study: the study (digital mode, built-in plant).
        perturbations: the true systems to evaluate.
        points: sample times per run.
        eps: relative step of the differences.

    Returns:
        The largest radius over the sample times, one per perturbation (``inf`` if the
        nominal run diverged before a sample time or a map went non-finite).

    Raises:
        StudyError: the study's plant is not the built-in one, or its mode is not digital.
    """
    from ..control.base import Measurement, Reference
    from ..sim.simulator import _initial_state, _reference_order, _stable_substeps

    built = study.build(perturbation=Perturbation())
    arm, _, controller, trajectory, _, kwargs = built
    if getattr(controller, "discretization", None) == "trapezoidal":
        warnings.warn(
            "linear_estimate: the trapezoidal step also carries the last sample's state and "
            "derivative, which the one-period map does not perturb: the step restarts at each "
            "perturbed state, so the estimate is that of its predictor (exponential Euler) "
            "step, not of the trapezoidal step the simulations run.",
            UserWarning,
            stacklevel=2,
        )
    plant = kwargs["plant"]
    T = study.control_period
    substeps = kwargs["substeps"] or _stable_substeps(plant.actuator, T)
    n = arm.n
    order = _reference_order(controller, trajectory)
    torque = bool(controller.needs_torque)
    K = int(round(study.duration * study.rate))
    marks = sorted({max(1, round(K * (i + 1) / (points + 1))) for i in range(points)})

    def reference(t: float) -> Reference:
        v = trajectory.sample(np.array([t]), order)
        return Reference(v[0][0], v[1][0], v[2][0], v[3][0] if order >= 3 else None)

    def measurement(x: np.ndarray) -> Measurement:
        x = x.copy()
        return Measurement(x[:n], x[n : 2 * n], x[2 * n :] if torque else None)

    x = _initial_state(kwargs["initial_state"], trajectory, n)
    samples: list[tuple[float, np.ndarray, np.ndarray, Reference]] = []
    with np.errstate(all="ignore"):
        for k in range(marks[-1] + 1):
            t = k * T
            ref = reference(t)
            meas = measurement(x)
            if k == 0:
                controller.reset(t, meas, ref)
            if k in marks:
                samples.append((t, x.copy(), controller.state.copy(), ref))
            u = plant.actuator.saturate(controller.step(t, meas, ref, T))
            x = plant.advance(t, x, u, T, substeps)
            if not np.all(np.isfinite(x)):
                break
    if len(samples) < len(marks):
        return [math.inf] * len(perturbations)
    out = []
    for perturbation in perturbations:
        true = perturbation.deterministic
        p_plant = plant if true.is_nominal else study.build(perturbation=true).kwargs["plant"]
        p_steps = kwargs["substeps"] or _stable_substeps(p_plant.actuator, T)
        radius = 0.0
        for t, x0, xc0, ref in samples:

            def step(
                z: np.ndarray,
                t: float = t,
                ref: Reference = ref,
                p: Any = p_plant,
                m: int = p_steps,
            ) -> np.ndarray:
                xs = z[: 3 * n]
                controller.state = z[3 * n :].copy()
                u = p.actuator.saturate(controller.step(t, measurement(xs), ref, T))
                return np.concatenate((p.advance(t, xs, u, T, m), controller.state))

            z0 = np.concatenate((x0, xc0))
            J = np.empty((z0.size, z0.size))
            with np.errstate(all="ignore"):
                for j in range(z0.size):
                    h = eps * max(1.0, abs(z0[j]))
                    zp, zm = z0.copy(), z0.copy()
                    zp[j] += h
                    zm[j] -= h
                    J[:, j] = (step(zp) - step(zm)) / (2.0 * h)
            if not np.all(np.isfinite(J)):
                radius = math.inf
                break
            radius = max(radius, float(np.max(np.abs(np.linalg.eigvals(J)))))
        out.append(radius)
    return out


# ---------------------------------------------------------------------------------------------
# The report
# ---------------------------------------------------------------------------------------------


@dataclass
class MarginsReport:
    """What :func:`margins` found (see the module docstring); ``to_dict`` is ``margins.json``.

    Attributes:
        study: the study's name.
        window: the metric window [s].
        nominal_rms: RMS ||e_q|| of the nominal run over the window [rad].
        bound: the RMS a case must not exceed to pass [rad].
        uncertainty: the uncertainty set whose corners were run.
        axes: one dict per axis: name, field, start, cap, scale, unit, margin, failing,
            at_cap, evaluations (value, passed, rms, diverged).
        corners: one dict per corner: label, perturbation, rms, passed, diverged,
            diverged_at, linear (the estimate's radius).
        linear_nominal: the estimate's radius at nominal.
        linear_limit: the radius above which the estimate calls a loop unstable (a growth
            faster than :data:`GROWTH_RATE` = 1/s).
        simulations: closed-loop runs made (the nominal run included).
        elapsed_s: wall time [s].
    """

    study: str
    window: tuple[float, float]
    nominal_rms: float
    bound: float
    uncertainty: Uncertainty
    axes: list[dict[str, Any]] = field(default_factory=list)
    corners: list[dict[str, Any]] = field(default_factory=list)
    linear_nominal: float | None = None
    linear_limit: float | None = None
    simulations: int = 0
    elapsed_s: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        """The report as JSON values."""
        return {
            "format": _FORMAT,
            "study": self.study,
            "window": list(self.window),
            "nominal_rms": self.nominal_rms,
            "bound": self.bound,
            "uncertainty": self.uncertainty.to_dict(),
            "axes": self.axes,
            "corners": self.corners,
            "linear_nominal": self.linear_nominal,
            "linear_limit": self.linear_limit,
            "simulations": self.simulations,
            "elapsed_s": self.elapsed_s,
        }

    def margin(self, name: str) -> float:
        """The margin of an axis by name (``"gain up"``).

        Raises:
            StudyError: no axis has that name.
        """
        for axis in self.axes:
            if axis["name"] == name:
                return float(axis["margin"])
        names = ", ".join(a["name"] for a in self.axes)
        raise StudyError(f"no axis {name!r} in the report; it has: {names}.")

    def to_markdown(self) -> str:
        """``margins.md``: the axes' margins and the corners' pass or fail."""
        w0, w1 = self.window
        lines = [
            f"# Margins of {self.study}",
            "",
            f"Nominal RMS ‖e_q‖ over [{w0:g}, {w1:g}] s: {self.nominal_rms:.4g} rad. A case "
            f"passes if it does not diverge and its RMS is at most {self.bound:.4g} rad.",
            "",
            "| axis | nominal | cap | margin (last pass) | first failure found | runs |",
            "| --- | ---: | ---: | ---: | ---: | ---: |",
        ]
        for a in self.axes:
            margin = ("≥ " if a["at_cap"] else "") + _value(a["margin"], a)
            failing = "none up to the cap" if a["failing"] is None else _value(a["failing"], a)
            failed = [e for e in a["evaluations"] if e["value"] == a["failing"]]
            if failed:
                failing += (
                    " (diverged)" if failed[0]["diverged"] else f" (RMS {failed[0]['rms']:.3g})"
                )
            lines.append(
                f"| {a['name']} | {_value(a['start'], a)} | {_value(a['cap'], a)} | {margin} | "
                f"{failing} | {a['simulations']} |"
            )
        lines += [
            "",
            "Margins are the furthest value that passed, from the nominal value toward the cap "
            "(bisection); 'first failure found' is the nearest value shown to fail.",
            "",
            "## Corners of the uncertainty set",
            "",
            "| corner | perturbation | RMS ‖e_q‖ [rad] | passes | linear estimate ρ |",
            "| --- | --- | ---: | :---: | ---: |",
        ]
        for c in self.corners:
            rms = f"diverged at {c['diverged_at']:.3g} s" if c["diverged"] else f"{c['rms']:.4g}"
            lin = "n/a"
            if c.get("linear") is not None:
                lin = f"{c['linear']:.6f} ({'stable' if c['linear_stable'] else 'unstable'})"
            lines.append(
                f"| {c['label']} | {_changes(c['perturbation'])} | {rms} | "
                f"{'yes' if c['passed'] else 'NO'} | {lin} |"
            )
        if self.linear_nominal is not None:
            lines += [
                "",
                f"Linear estimate (an estimate, not a proof): the largest spectral radius of the "
                f"one-period closed-loop map, linearised at 5 sample times of the nominal run, is "
                f"{self.linear_nominal:.6f} at nominal; above {self.linear_limit:.6f} (a growth "
                "faster than 1/s) the estimate calls the loop, frozen at those times, "
                "unstable. It covers the deterministic part of each corner (friction, bandwidth, "
                "gain, payload), not the delay, noise or quantisation.",
            ]
        lines += [
            "",
            f"{self.simulations} simulations in {self.elapsed_s:.1f} s.",
            "",
        ]
        return "\n".join(lines)

    def figure(self) -> Figure:
        """Each axis from nominal (left) to its cap (right): the margin, the failure found."""
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(8.0, 0.45 * len(self.axes) + 1.2), layout="constrained")
        for i, a in enumerate(reversed(self.axes)):
            position = _position(a["margin"], a)
            ax.barh(i, position, color="tab:green" if a["at_cap"] else "tab:blue", height=0.6)
            if a["failing"] is not None:
                ax.plot(_position(a["failing"], a), i, "x", color="tab:red", ms=9, mew=2)
            text = ("≥ " if a["at_cap"] else "") + _value(a["margin"], a)
            ax.text(1.02, i, text, va="center", fontsize=8)
        ax.set_yticks(range(len(self.axes)), [a["name"] for a in reversed(self.axes)])
        ax.set_xlim(0.0, 1.3)
        ax.set_xticks([0.0, 1.0], ["nominal", "cap"])
        ax.set_title(
            f"Margins of {self.study}: bar = last passing value, x = first failure found "
            f"(RMS bound {self.bound:.3g} rad)",
            fontsize=9,
        )
        return fig

    def write(self, out: str | os.PathLike[str]) -> list[Path]:
        """Write ``margins.md``, ``margins.json`` and ``margins.png`` / ``.svg`` to a folder.

        Every file is written atomically.
        """
        from ..viz.plotting import save_figure

        folder = Path(out)
        written = [
            write_atomic(folder / "margins.md", self.to_markdown()),
            write_atomic(folder / "margins.json", json.dumps(_jsonable(self.to_dict()), indent=1)),
        ]
        import matplotlib.pyplot as plt

        fig = self.figure()
        try:
            written.extend(save_figure(fig, folder / "margins"))
        finally:
            plt.close(fig)
        return written


def _jsonable(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None if math.isnan(value) else ("inf" if value > 0 else "-inf")
    if isinstance(value, Mapping):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    return value


def _value(value: float, axis: Mapping[str, Any]) -> str:
    if axis["scale"] == "int":
        return f"{int(value)} samples"
    if axis["field"] == "payload":
        return f"{100 * value:.3g} %"
    if axis["unit"] == "x":
        return f"{value:.3g}x"
    return f"{value:.3g} {axis['unit']}"


def _position(value: float, axis: Mapping[str, Any]) -> float:
    """Where a value lies from nominal (0) to cap (1), on the axis's scale."""
    start, cap = float(axis["start"]), float(axis["cap"])
    if value == start:
        return 0.0
    if axis["scale"] == "log" and start > 0.0 and cap > 0.0 and value > 0.0:
        return math.log(value / start) / math.log(cap / start)
    if axis["scale"] == "log" and start == 0.0:  # decades below the cap: 4 of them shown
        return max(0.0, 1.0 + math.log10(value / cap) / 4.0)
    return (value - start) / (cap - start)


def _changes(perturbation: Mapping[str, Any]) -> str:
    nominal = Perturbation().to_dict()
    parts = [f"{k} {v:.3g}" for k, v in perturbation.items() if v != nominal[k]]
    return ", ".join(parts) or "nominal"


# ---------------------------------------------------------------------------------------------
# margins
# ---------------------------------------------------------------------------------------------


def margins(
    study: Study,
    *,
    uncertainty: Uncertainty | None = None,
    bound: float | None = None,
    steps: int = 5,
    axes: Sequence[Axis] = AXES,
    linear: bool = True,
    workers: int | None = None,
    executor: str = "process",
    scheduler: Any = None,
    progress: bool | None = None,
    security: Any = None,
) -> MarginsReport:
    """The margins of a study's controller, the corners of its uncertainty set, a linear estimate.

    See the module docstring for what is computed.

    Args:
        study: the study (digital mode, built-in plant).
        uncertainty: the set whose corners are run; default the study's ``[uncertainty]``,
            else :meth:`Uncertainty.typical`.
        bound: the RMS ||e_q|| [rad] a case must not exceed; default ``max(2 * nominal, 5e-3)``.
        steps: bisection evaluations per axis after its cap (``adaptive-ctrl margins --quick``
            takes 3).
        axes: the axes to bisect (default :data:`AXES`).
        linear: compute the linear estimate.
        workers: worker processes (``"process"``, local Dask); default the CPU count.
        executor: ``"process"``, ``"dask"`` or ``"serial"`` (as :func:`run_sweep`).
        scheduler: for ``"dask"``: see :func:`run_sweep`.
        progress: a progress bar over the axes and corners: ``None`` (the default) on a
            terminal outside CI (see :func:`~adaptive_ctrl.studies.run_sweep`).
        security: for a Dask scheduler address: see :func:`run_sweep`.

    Raises:
        StudyError: the study is not in digital mode on the built-in plant, ``bound`` is not a
            positive number, an unknown executor, or ``workers`` < 1.
        SimulationDiverged: the nominal run (the study as given) diverged.
    """
    from .sweeps import _check_executor, _check_scheduler, _check_workers, _map_in_order

    _check_executor(executor)
    _check_workers(workers)
    _check_scheduler(executor, scheduler, security)
    if study.mode != "digital" or study.plant.kind != "pinocchio":
        raise StudyError(
            "mode: margins perturb the built-in plant in digital mode; this study has mode "
            f"{study.mode!r} and plant kind {study.plant.kind!r}."
        )
    if bound is not None and not (math.isfinite(bound) and bound > 0.0):
        raise StudyError(f"bound: must be a positive RMS tracking error [rad], got {bound}.")
    if uncertainty is None:
        spec = study.uncertainty
        uncertainty = Uncertainty.typical() if spec is None else spec.to_uncertainty()
    start = time.perf_counter()
    window = study.metric_windows()[-1]
    nominal = study.run()
    nominal_rms = float(nominal.metrics(window=window)["rms_e_q_norm"])
    if bound is None:
        bound = max(2.0 * nominal_rms, 5e-3)
    corners = uncertainty.corners()
    study_dict = study.to_dict()
    jobs: list[tuple[Any, ...]] = [
        (study_dict, "axis", dataclasses.asdict(a), window, bound, steps) for a in axes
    ]
    jobs += [
        (study_dict, "corner", {"label": label, "perturbation": p.to_dict()}, window, bound, 0)
        for label, p in corners
    ]
    records = _map_in_order(
        _task,
        jobs,
        progress_bar(len(jobs), "margins", "task", progress),
        executor=executor,
        scheduler=scheduler,
        max_workers=workers,
        security=security,
    )
    axis_records, corner_records = records[: len(axes)], records[len(axes) :]
    linear_nominal = None
    if linear:
        radii = linear_estimate(study, [Perturbation()] + [p for _, p in corners])
        linear_nominal = radii[0]
        for record, radius in zip(corner_records, radii[1:], strict=True):
            record["linear"] = radius
            record["linear_stable"] = bool(radius <= math.exp(study.control_period * GROWTH_RATE))
    return MarginsReport(
        study=study.name,
        window=(float(window[0]), float(window[1])),
        nominal_rms=nominal_rms,
        bound=float(bound),
        uncertainty=uncertainty,
        axes=axis_records,
        corners=corner_records,
        linear_nominal=linear_nominal,
        linear_limit=math.exp(study.control_period * GROWTH_RATE) if linear else None,
        simulations=1 + sum(int(r["simulations"]) for r in records),
        elapsed_s=time.perf_counter() - start,
    )
