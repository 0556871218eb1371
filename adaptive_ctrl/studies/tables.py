"""The metrics of a run and the paper's comparison table.

:func:`summary_metrics` gives a run's tracking error, torque error, input and chatter over a time
window, :func:`parameter_metrics` its parameter estimates against the true values, and
:func:`compare_paper` with :func:`paper_table_markdown` the table of the paper's Section V for
controllers (a) and (b). :func:`iter_flat_metrics` flattens nested metrics into the columns of a
sweep.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from ..exceptions import AdaptiveCtrlError
from .schema import plain
from .study import Study

if TYPE_CHECKING:  # pragma: no cover
    from ..sim.results import Result

__all__ = [
    "compare_paper",
    "identical_runs",
    "iter_flat_metrics",
    "paper_table_markdown",
    "parameter_metrics",
    "summary_metrics",
]


# ---------------------------------------------------------------------------------------------
# The paper's comparison table
# ---------------------------------------------------------------------------------------------


def _used_torque_error(result: Result) -> np.ndarray | None:
    """The torque the controller used minus the true one: tau_hat - tau (a), tau_m - tau (b)."""
    for name in ("tau_hat", "tau_m"):
        value = result.signals.get(name)
        if value is not None and value.shape == result.tau.shape:
            return value - result.tau
    return None


def summary_metrics(result: Result, window: tuple[float | None, float | None]) -> dict[str, Any]:
    """The figures the paper's comparison and the sweeps report, over a window, as JSON values.

    ``rms_e_q_norm``, ``rms_e_q`` (per joint), ``max_e_q_norm``, ``max_e_q`` [rad]; the RMS
    error of the torque the controller uses, ``rms_torque_error_norm`` and per joint (tau_hat -
    tau for (a), the sensor's tau_m - tau for (b), ``None`` for controllers that use neither)
    [N m]; ``rms_u_norm``, ``rms_u``; ``chatter_total`` and ``chatter`` (total variation of u
    per second) [unit of u / s]; ``max_abs_u``, the peak input max_t max_i |u_i| [unit of u];
    the ``window`` actually covered [s]. ``e_q_unit`` is the unit of the e_q figures: ``"rad"``,
    ``"m"`` (every joint prismatic) or ``"rad and m"``, in which case ``e_q_by_unit`` holds the
    two norms over the revolute and over the prismatic joints.
    """
    m = result.metrics(window=window)
    lo, hi = m["window"]
    mask = (result.t >= lo) & (result.t <= hi)
    err = _used_torque_error(result)
    torque = None if err is None else err[mask]
    return {
        "rms_e_q_norm": m["rms_e_q_norm"],
        "rms_e_q": np.asarray(m["rms_e_q"]).tolist(),
        "max_e_q_norm": m["max_e_q_norm"],
        "max_e_q": np.asarray(m["max_e_q"]).tolist(),
        "rms_torque_error_norm": (
            None if torque is None else float(np.sqrt(np.mean(np.sum(torque**2, axis=1))))
        ),
        "rms_torque_error": (
            None if torque is None else np.sqrt(np.mean(torque**2, axis=0)).tolist()
        ),
        "rms_u_norm": float(np.sqrt(np.sum(np.asarray(m["rms_u"]) ** 2))),
        "rms_u": np.asarray(m["rms_u"]).tolist(),
        "chatter_total": float(np.sum(m["chatter"])),
        "chatter": np.asarray(m["chatter"]).tolist(),
        "max_abs_u": float(np.max(np.abs(result.u[mask]))) if np.any(mask) else float("nan"),
        "window": list(m["window"]),
        **({"e_q_by_unit": m["e_q_by_unit"]} if "e_q_by_unit" in m else {}),
        "e_q_unit": _e_q_unit(result),
    }


def _e_q_unit(result: Result) -> str:
    """The unit of ||e_q||: rad, m, or "rad and m" for an arm with both kinds of joints."""
    units = result.settings.get("joint_units") or ["rad"]
    kinds = list(dict.fromkeys(units))
    return kinds[0] if len(kinds) == 1 else " and ".join(kinds)


def parameter_metrics(result: Result) -> dict[str, Any] | None:
    """How far the adapted parameters ended from the truth, as JSON values (``None`` if unknown).

    Needs a run of :meth:`Study.run` with an adaptive controller (its settings hold
    ``theta_true``, the plant's URDF values of the adapted parameters) and the logged
    ``theta_hat``. Per parameter: ``true``, ``final``, ``relative_error`` = |final - true| /
    ``scale`` and ``relative_to``, what the scale is (see
    :func:`~adaptive_ctrl.model.error_scales`): the true value for masses, moments and
    armatures; for a product of inertia, whose true value is often 0, its body's largest true
    moment. ``max_relative_error`` and ``rms_relative_error`` over them; ``adaptation``: the
    law and how often and how far the projection acted.
    """
    from ..model.nonminimal import error_scales

    truth = result.settings.get("theta_true")
    theta = result.signals.get("theta_hat")
    if not truth or theta is None or len(result) == 0:
        return None
    true = np.array(list(truth.values()), dtype=float)
    final = np.asarray(theta[-1], dtype=float)
    if final.shape != true.shape:
        return None
    scales, bases = error_scales(list(truth), true)
    rel = np.abs(final - true) / scales
    return {
        "parameters": {
            name: {
                "true": float(t),
                "final": float(f),
                "relative_error": float(r),
                "scale": float(c),
                "relative_to": b,
            }
            for name, t, f, r, c, b in zip(truth, true, final, rel, scales, bases, strict=True)
        },
        "max_relative_error": float(rel.max()),
        "rms_relative_error": float(np.sqrt(np.mean(rel**2))),
        "adaptation": result.settings.get("adaptation"),
    }


#: Rows of the table: key, label, unit, compare (b)/(a).
_TABLE_ROWS = (
    ("rms_e_q_norm", "RMS tracking error ‖e_q‖", "rad"),
    ("max_e_q_norm", "max tracking error ‖e_q‖", "rad"),
    (
        "rms_torque_error_norm",
        "RMS error of the torque used (τ̂ − τ for (a), τ_m − τ for (b))",
        "N m",
    ),
    ("rms_u_norm", "RMS control input ‖u‖", "unit of u"),
    ("chatter_total", "chatter: total variation of u per second, summed over joints", "u/s"),
)


def identical_runs(first: Result, second: Result, *, ignore: Sequence[str] = ()) -> list[str]:
    """The names of the arrays that differ (bit for bit) between two runs; [] if none.

    The measured torque ``meas_tau`` and the signal ``tau_m`` (the sensor's reading) are
    compared too unless listed in ``ignore``.
    """
    differ = []
    a = dict(first.arrays())
    b = dict(second.arrays())
    for name in sorted(set(a) | set(b)):
        if name in ignore:
            continue
        if name not in a or name not in b or not np.array_equal(a[name], b[name], equal_nan=True):
            differ.append(name)
    return differ


def compare_paper(
    result_a: Result,
    result_b: Result,
    *,
    result_a_clean: Result | None = None,
    windows: Sequence[tuple[float, float]] | None = None,
) -> dict[str, Any]:
    """The paper's comparison of controllers (a) and (b), as a JSON-ready dict.

    For each window: the RMS and max tracking error, the RMS error of the torque each controller
    uses (tau_hat - tau for (a), the sensor's tau_m - tau for (b)), the RMS input, the chatter
    (total variation of u per second), and the ratios (b)/(a). Also the final theta_hat of each,
    and, given a run of (a) with an exact torque sensor, whether (a)'s run is bit-for-bit the
    same without the sensor's noise and fault.

    Args:
        result_a: controller (a) with the noisy, faulty sensor.
        result_b: controller (b) with the same sensor.
        result_a_clean: controller (a) with an exact sensor, or ``None``.
        windows: time windows [s]; default the whole run and its second half.
    """
    t_end = float(min(result_a.t[-1], result_b.t[-1]))
    if windows is None:
        windows = ((0.0, t_end), (0.5 * t_end, t_end))
    out: dict[str, Any] = {"windows": {}}
    for window in windows:
        label = f"[{window[0]:g}, {window[1]:g}] s"
        a, b = summary_metrics(result_a, window), summary_metrics(result_b, window)
        ratio = {}
        for key, _, _ in _TABLE_ROWS:
            va, vb = a[key], b[key]
            ratio[key] = None if va is None or vb is None or va == 0 else vb / va
        out["windows"][label] = {"window": list(window), "a": a, "b": b, "b_over_a": ratio}
    theta = {}
    for name, result in (("a", result_a), ("b", result_b)):
        value = result.signals.get("theta_hat")
        theta[name] = None if value is None else np.asarray(value[-1]).tolist()
    out["theta_hat_final"] = theta
    out["theta_true"] = _theta_true(result_a)
    if result_a_clean is not None:
        differ = identical_runs(result_a, result_a_clean, ignore=("meas_tau",))
        out["a_identical_without_noise"] = not differ
        out["a_arrays_that_differ"] = differ
    return out


def _theta_true(result: Result) -> list[float] | None:
    study = result.settings.get("study")
    if not study:
        return None
    try:
        from ..model.arm import load_arm
        from ..model.nonminimal import NonMinimalModel

        s = Study.from_dict(study)
        arm = load_arm(s.robot.source, **s.robot.load_options())
        model = NonMinimalModel(arm)
        adapted = "masses" if s.controller.adapted is None else plain(s.controller.adapted)
        return model.true_parameters()[model.select(adapted)].tolist()
    except AdaptiveCtrlError:
        return None


def _fmt(value: Any) -> str:
    if value is None:
        return "n/a"
    return f"{value:.4g}"


def paper_table_markdown(comparison: Mapping[str, Any]) -> str:
    """The comparison of :func:`compare_paper` as a Markdown table (one block per window)."""
    lines = []
    for label, block in comparison["windows"].items():
        lines.append(f"**Window {label}**")
        lines.append("")
        lines.append("| metric | unit | (a) observer | (b) sensor | (b)/(a) |")
        lines.append("| --- | --- | ---: | ---: | ---: |")
        for key, name, unit in _TABLE_ROWS:
            a, b, r = block["a"][key], block["b"][key], block["b_over_a"][key]
            lines.append(f"| {name} | {unit} | {_fmt(a)} | {_fmt(b)} | {_fmt(r)} |")
        per_joint = ", ".join(
            f"e_q{j + 1}: {_fmt(x)} / {_fmt(y)}"
            for j, (x, y) in enumerate(
                zip(block["a"]["rms_e_q"], block["b"]["rms_e_q"], strict=True)
            )
        )
        lines.append("")
        lines.append(f"Per joint RMS tracking error (a) / (b) [rad]: {per_joint}.")
        lines.append("")
    theta = comparison["theta_hat_final"]
    true = comparison.get("theta_true")
    lines.append(
        "Final theta_hat (masses [kg]): (a) "
        + _vec(theta["a"])
        + ", (b) "
        + _vec(theta["b"])
        + ("" if true is None else f", true {_vec(true)}")
        + "."
    )
    if "a_identical_without_noise" in comparison:
        same = comparison["a_identical_without_noise"]
        lines.append("")
        lines.append(
            "Controller (a) with and without the sensor noise and fault: "
            + (
                "identical, bit for bit (q, q_dot, tau, u and every logged signal)."
                if same
                else f"DIFFERENT ({', '.join(comparison['a_arrays_that_differ'])})."
            )
        )
    return "\n".join(lines) + "\n"


def _vec(values: Sequence[float] | None) -> str:
    if values is None:
        return "n/a"
    return "[" + ", ".join(f"{v:.4g}" for v in values) + "]"


def iter_flat_metrics(metrics: Mapping[str, Any], prefix: str = "") -> Iterator[tuple[str, Any]]:
    """(name, scalar) pairs of a metrics dict: a vector gives ``name[0]``, ``name[1]``, ...

    ``None`` gives NaN; strings are skipped; a nested dict gives ``name.key``.
    """
    for key, value in metrics.items():
        if isinstance(value, str):
            continue
        if isinstance(value, Mapping):
            yield from iter_flat_metrics(value, prefix=f"{prefix}{key}.")
            continue
        if value is None:
            yield f"{prefix}{key}", math.nan
            continue
        arr = np.asarray(value, dtype=float)
        if arr.ndim == 0:
            yield f"{prefix}{key}", float(arr)
        else:
            for i, v in enumerate(arr.ravel()):
                yield f"{prefix}{key}[{i}]", float(v)
