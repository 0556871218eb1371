"""Matplotlib figures: the paper's Figs. 1-3, a one-run overview and noise-sweep bands.

Every function returns a :class:`matplotlib.figure.Figure` built without pyplot, so no GUI
backend is touched and nothing accumulates in pyplot's figure registry (it renders with Agg when
saved; in a notebook it displays like any figure). :func:`save_figure` writes it atomically in
one or more formats.

Joint 1 is drawn solid and joint 2 dashed, as in the paper.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

import matplotlib
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from .. import _files
from ..exceptions import ShapeError

if TYPE_CHECKING:  # pragma: no cover
    import pandas as pd

    from ..sim.results import Result

__all__ = [
    "fig_control_inputs",
    "fig_lyapunov",
    "fig_parameter_error",
    "fig_torque_estimation_error",
    "fig_tracking_errors",
    "plot_comparison",
    "plot_result",
    "plot_sweep",
    "save_figure",
]

_STYLES = ("-", "--", ":", "-.")
_COLORS = ("C0", "C1", "C2", "C3", "C4", "C5", "C6", "C7", "C8", "C9")


def _style(j: int) -> str:
    return _STYLES[j % len(_STYLES)]


def _joint_lines(
    ax: Axes, t: np.ndarray, values: np.ndarray, symbol: str, *, color: str | None = None
) -> None:
    """One line per joint: solid, dashed, dotted, ...; ``#`` in the symbol is the joint number."""
    for j in range(values.shape[1]):
        ax.plot(
            t,
            values[:, j],
            _style(j),
            color=color if color is not None else _COLORS[j % len(_COLORS)],
            lw=1.0,
            label="$" + symbol.replace("#", str(j + 1)) + "$",
        )


def _fit_ylim(ax: Axes, t: np.ndarray, values: Sequence[np.ndarray], t_from: float | None) -> bool:
    """Fit the y-range to the data after t_from; True if something earlier is off scale."""
    if t_from is None or t.size == 0 or t_from <= t[0]:
        return False
    late = t >= t_from
    if not np.any(late):
        return False
    lo = min(float(np.nanmin(v[late])) for v in values)
    hi = max(float(np.nanmax(v[late])) for v in values)
    span = hi - lo if hi > lo else max(abs(hi), 1.0)
    ax.set_ylim(lo - 0.08 * span, hi + 0.08 * span)
    early_lo = min(float(np.nanmin(v[~late])) for v in values)
    early_hi = max(float(np.nanmax(v[~late])) for v in values)
    return early_lo < lo - 0.08 * span or early_hi > hi + 0.08 * span


def _note_off_scale(ax: Axes, t_from: float) -> None:
    ax.text(
        0.99,
        0.02,
        f"y-range fitted to t ≥ {t_from:g} s (the start is off scale)",
        transform=ax.transAxes,
        ha="right",
        va="bottom",
        fontsize=7,
        color="0.35",
    )


def _torque_estimate(result: Result) -> np.ndarray:
    tau_hat = result.signals.get("tau_hat")
    if tau_hat is None or tau_hat.shape != result.tau.shape:
        raise ShapeError(
            "this run has no torque estimate (signal 'tau_hat'): the torque estimation error "
            "exists only for controller (a)."
        )
    return tau_hat


def fig_torque_estimation_error(
    result_a: Result, *, t_from: float | None = None, title: str | None = None
) -> Figure:
    """Fig. 1: the torque estimation error tau - tau_hat of controller (a), every joint.

    Args:
        result_a: a run of controller (a) (it logs ``tau_hat``).
        t_from: fit the y-range to t >= t_from [s]; ``None`` shows everything.
        title: the axes title.

    Raises:
        ShapeError: the run has no ``tau_hat``.
    """
    err = result_a.tau - _torque_estimate(result_a)
    fig = Figure(figsize=(6.4, 3.4), layout="constrained")
    ax = fig.add_subplot()
    _joint_lines(ax, result_a.t, err, r"\tilde\tau_#")
    ax.axhline(0.0, color="0.6", lw=0.6)
    if _fit_ylim(ax, result_a.t, [err], t_from) and t_from is not None:
        _note_off_scale(ax, t_from)
    ax.set_xlabel("t [s]")
    ax.set_ylabel(r"$\tau - \hat\tau$ [N m]")
    ax.set_title(title or "Fig. 1: joint torque estimation error, controller (a)")
    ax.legend(loc="upper right")
    ax.grid(alpha=0.3)
    return fig


_TERM_LABELS = {
    "s_Ks_s": r"$-s^T K_s s$",
    "z1_c1_z1": r"$-z_1^T c_1 z_1$",
    "qt_KqKo1_qt": r"$-\tilde q^T K_q K_{o1} \tilde q$",
    "vt_Ko2_vt": r"$-\tilde v^T K_{o2} \tilde v$",
    "taut_Q_taut": r"$-\frac{1}{2}\tilde\tau^T Q \tilde\tau$",
    "eq_KL_eq": r"$-e_q^T K_\Lambda e_q$",
    "eq_Jp_s": r"$e_q^T J^+ s$",
    "cross_rho": r"$-s^T M \partial_q(v_r) \dot{\tilde q}$",
    "vt_Jperp_f": r"$\tilde v^T J_\perp f$",
}


def fig_lyapunov(
    terms: Mapping[str, np.ndarray], t: np.ndarray, *, title: str | None = None
) -> Figure:
    """V(t) and the terms of V_dot along a run (docs/theory.md, section 7).

    Args:
        terms: the output of :func:`adaptive_ctrl.control.lyapunov_terms`.
        t: the run's sample times (N,) [s].
        title: the figure title.

    Raises:
        ShapeError: ``terms`` lacks ``"V"`` or a term of V_dot.
    """
    missing = [k for k in ("V", "V_dot", *_TERM_LABELS) if k not in terms]
    if missing:
        raise ShapeError(f"the Lyapunov terms lack {missing}; use lyapunov_terms(result, ...).")
    fig = Figure(figsize=(8.0, 6.0), layout="constrained")
    top, bottom = fig.subplots(2, 1, sharex=True)
    top.semilogy(t, np.maximum(terms["V"], 1e-300), color="C0", lw=1.2, label="$V$")
    top.set_ylabel("V")
    top.grid(alpha=0.3, which="both")
    top.legend(loc="upper right")
    top.set_title("Lyapunov function (33) along the run", fontsize=10)
    for j, (key, label) in enumerate(_TERM_LABELS.items()):
        bottom.plot(t, terms[key], _style(j), color=_COLORS[j % len(_COLORS)], lw=0.9,
                    label=label)  # fmt: skip
    bottom.plot(t, terms["V_dot"], color="k", lw=1.2, label=r"$\dot V$ (sum)")
    bottom.set_yscale("symlog", linthresh=1e-3)
    bottom.set_ylabel(r"terms of $\dot V$")
    bottom.set_xlabel("t [s]")
    bottom.grid(alpha=0.3)
    # Beside the panel, not on it: the terms fill the whole V_dot axis.
    bottom.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7, borderaxespad=0.0)
    fig.suptitle(title or "Lyapunov function and the terms of its derivative, controller (a)")
    return fig


def _two_panels(
    results: Sequence[Result],
    labels: Sequence[str],
    values: Sequence[np.ndarray],
    symbol: str,
    ylabel: str,
    title: str,
    t_from: float | None,
) -> Figure:
    fig = Figure(figsize=(6.4, 2.6 * len(results) + 0.6), layout="constrained")
    axes = fig.subplots(len(results), 1, sharex=True, sharey=True, squeeze=False)[:, 0]
    for ax, result, label, value in zip(axes, results, labels, values, strict=True):
        _joint_lines(ax, result.t, value, symbol)
        ax.axhline(0.0, color="0.6", lw=0.6)
        ax.set_ylabel(ylabel)
        ax.set_title(label, fontsize=10)
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right")
    off = False
    for ax, result in zip(axes, results, strict=True):
        off = _fit_ylim(ax, result.t, list(values), t_from) or off
    if off and t_from is not None:
        _note_off_scale(axes[-1], t_from)
    axes[-1].set_xlabel("t [s]")
    fig.suptitle(title)
    return fig


def fig_tracking_errors(
    result_a: Result,
    result_b: Result,
    *,
    t_from: float | None = None,
    labels: Sequence[str] = (
        "(a) torque estimates (observer)",
        "(b) torque measurement (noisy sensor, fault at 3 s)",
    ),
) -> Figure:
    """Fig. 2: the joint tracking errors e_q = q - q_d of controllers (a) and (b), two panels.

    Args:
        result_a: a run of controller (a).
        result_b: a run of controller (b).
        t_from: fit the (shared) y-range to t >= t_from [s]; ``None`` shows everything.
        labels: the panel titles.
    """
    return _two_panels(
        (result_a, result_b),
        labels,
        (result_a.e_q, result_b.e_q),
        "e_{q#}",
        "e_q [rad]",
        "Fig. 2: joint angle tracking errors",
        t_from,
    )


def fig_control_inputs(
    result_a: Result,
    result_b: Result,
    *,
    t_from: float | None = 0.05,
    labels: Sequence[str] = ("(a) torque estimates (observer)", "(b) torque measurement"),
) -> Figure:
    """Fig. 3: the control inputs u of controllers (a) and (b), two panels with a shared y-range.

    The paper's example starts with |u| in the thousands for about 20 ms (the observer's initial
    v_hat = 1); by default the y-range is fitted to t >= 50 ms so that the rest is readable.

    Args:
        result_a: a run of controller (a).
        result_b: a run of controller (b).
        t_from: fit the y-range to t >= t_from [s]; ``None`` shows everything.
        labels: the panel titles.
    """
    return _two_panels(
        (result_a, result_b),
        labels,
        (result_a.u, result_b.u),
        "u_#",
        "u",
        "Fig. 3: control inputs",
        t_from,
    )


def plot_result(result: Result, *, t_from: float | None = None, title: str | None = None) -> Figure:
    """An overview of one run: tracking error, input, torque (with its estimate), theta_hat.

    Panels: e_q; u; tau (solid per joint) with tau_hat (a) or tau_m (b) dotted when logged; and
    theta_hat when the controller adapts parameters (at most 12 entries drawn).

    Args:
        result: any run.
        t_from: fit the y-ranges of e_q and u to t >= t_from [s].
        title: the figure title; default the robot and controller names.
    """
    theta = result.signals.get("theta_hat")
    panels = 3 + (theta is not None)
    fig = Figure(figsize=(7.0, 2.1 * panels + 0.6), layout="constrained")
    axes = fig.subplots(panels, 1, sharex=True, squeeze=False)[:, 0]
    t = result.t
    _joint_lines(axes[0], t, result.e_q, "e_{q#}")
    axes[0].set_ylabel("e_q [rad]")
    if _fit_ylim(axes[0], t, [result.e_q], t_from) and t_from is not None:
        _note_off_scale(axes[0], t_from)
    _joint_lines(axes[1], t, result.u, "u_#")
    axes[1].set_ylabel("u")
    if _fit_ylim(axes[1], t, [result.u], t_from) and t_from is not None:
        _note_off_scale(axes[1], t_from)
    _joint_lines(axes[2], t, result.tau, r"\tau_#")
    for name, symbol in (("tau_hat", r"\hat\tau_#"), ("tau_m", r"\tau_{m#}")):
        other = result.signals.get(name)
        if other is not None and other.shape == result.tau.shape:
            for j in range(other.shape[1]):
                axes[2].plot(
                    t, other[:, j], ":", color=_COLORS[j % len(_COLORS)], lw=0.8,
                    label="$" + symbol.replace("#", str(j + 1)) + "$",
                )  # fmt: skip
            break
    axes[2].set_ylabel(r"$\tau$ [N m]")
    if theta is not None:
        shown = theta.reshape(theta.shape[0], -1)[:, :12]
        for j in range(shown.shape[1]):
            axes[3].plot(t, shown[:, j], lw=1.0, color=_COLORS[j % len(_COLORS)])
        axes[3].set_ylabel(r"$\hat\theta$")
    for ax in axes:
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0] and result.n <= 7:
            ax.legend(loc="upper right", fontsize=7, ncol=min(result.n, 4))
    axes[-1].set_xlabel("t [s]")
    controller = result.settings.get("controller", "")
    fig.suptitle(title or f"{result.arm_name}: {controller}".strip(": "))
    return fig


def plot_comparison(
    results: Mapping[str, Result],
    *,
    logy: bool = True,
    torque: bool = False,
    title: str | None = None,
) -> Figure:
    """Several runs on one set of axes: the tracking error norm ||e_q(t)||, one line per run.

    Args:
        results: label -> run (e.g. one per controller).
        logy: a logarithmic y-axis (convergence over decades).
        torque: add a second axes with the norm of the error of the torque each controller uses
            (tau_hat - tau or tau_m - tau; runs with neither are skipped).
        title: the figure title.
    """
    fig = Figure(figsize=(7.0, 3.2 * (1 + torque) + 0.4), layout="constrained")
    axes = fig.subplots(1 + torque, 1, sharex=True, squeeze=False)[:, 0]
    for i, (label, result) in enumerate(results.items()):
        color = _COLORS[i % len(_COLORS)]
        axes[0].plot(result.t, np.linalg.norm(result.e_q, axis=1), color=color, lw=1.0, label=label)
        if torque:
            for name in ("tau_hat", "tau_m"):
                used = result.signals.get(name)
                if used is not None and used.shape == result.tau.shape:
                    err = np.linalg.norm(used - result.tau, axis=1)
                    axes[1].plot(result.t, err, color=color, lw=0.8, label=label)
                    break
    axes[0].set_ylabel(r"$\|e_q\|$ [rad]")
    if torque:
        axes[1].set_ylabel(r"$\|\tau_{used} - \tau\|$ [N m]")
    for ax in axes:
        if logy:
            ax.set_yscale("log")
        ax.grid(alpha=0.3, which="both")
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8)
    axes[-1].set_xlabel("t [s]")
    if title:
        fig.suptitle(title)
    return fig


def plot_sweep(
    df: pd.DataFrame,
    x: str,
    y: str | Sequence[str],
    *,
    hue: str | None = None,
    style: str | None = None,
    band: str | None = "std",
    logy: bool = False,
    ylabels: Sequence[str] | None = None,
    xlabel: str | None = None,
    title: str | None = None,
    hue_labels: dict[Any, str] | None = None,
    style_format: str | None = None,
) -> Figure:
    """Metrics of a sweep against one swept value, averaged over the other rows, with bands.

    Rows are grouped by (hue, style, x); each group (typically the seeds of one setting) gives
    the mean and a band: mean ± std (``band="std"``), the min-max range (``"minmax"``) or none.
    One axes per entry of ``y``.

    Args:
        df: the table of :func:`~adaptive_ctrl.studies.run_sweep` (one row per run).
        x: the column along the horizontal axis.
        y: the metric column(s).
        hue: a column whose values get a colour each (e.g. the controller).
        style: a column whose values get a line style each (e.g. the fault size).
        band: ``"std"``, ``"minmax"`` or ``None``.
        logy: logarithmic y-axes.
        ylabels: y-axis labels (default the column names).
        xlabel: x-axis label (default the column name).
        title: the figure title.
        hue_labels: legend names of the hue values.
        style_format: the legend text of a style value, a format string such as
            ``"fault {:g} N m"`` (default ``"<column> = {}"``).

    Raises:
        KeyError: a named column is missing (the message lists the columns).
        ValueError: an unknown band.
    """
    ys = [y] if isinstance(y, str) else list(y)
    for column in [x, *ys, *(c for c in (hue, style) if c is not None)]:
        if column not in df.columns:
            raise KeyError(f"column {column!r} is not in the table; columns: {list(df.columns)}")
    if band not in ("std", "minmax", None):
        raise ValueError(f"band must be 'std', 'minmax' or None; got {band!r}.")
    fig = Figure(figsize=(6.4, 3.0 * len(ys) + 0.6), layout="constrained")
    axes = fig.subplots(len(ys), 1, sharex=True, squeeze=False)[:, 0]
    hues = [None] if hue is None else sorted(df[hue].dropna().unique(), key=str)
    styles = [None] if style is None else sorted(df[style].dropna().unique())
    for ax, column, k in zip(axes, ys, range(len(ys)), strict=True):
        for i, h in enumerate(hues):
            for s_i, s in enumerate(styles):
                rows = df
                if hue is not None:
                    rows = rows[rows[hue] == h]
                if style is not None:
                    rows = rows[rows[style] == s]
                if rows.empty:
                    continue
                stats = rows.groupby(x)[column].agg(["mean", "std", "min", "max"]).sort_index()
                xs = stats.index.to_numpy(dtype=float)
                mean = stats["mean"].to_numpy(dtype=float)
                parts = []
                if hue is not None:
                    parts.append((hue_labels or {}).get(h, f"{h}"))
                if style is not None:
                    parts.append((style_format or f"{style} = {{}}").format(s))
                color = _COLORS[i % len(_COLORS)]
                ax.plot(
                    xs, mean, _style(s_i), marker="o", ms=3, color=color,
                    label=", ".join(parts) or column,
                )  # fmt: skip
                if band == "std":
                    spread = np.nan_to_num(stats["std"].to_numpy(dtype=float))
                    lo, hi = mean - spread, mean + spread
                elif band == "minmax":
                    lo, hi = stats["min"].to_numpy(float), stats["max"].to_numpy(float)
                else:
                    continue
                if logy:
                    lo = np.where(lo > 0, lo, mean)
                ax.fill_between(xs, lo, hi, color=color, alpha=0.18, lw=0)
        ax.set_ylabel(ylabels[k] if ylabels is not None else column)
        if logy:
            ax.set_yscale("log")
        ax.grid(alpha=0.3, which="both")
    if axes[0].get_legend_handles_labels()[0]:
        axes[0].legend(fontsize=7, ncols=2 if len(hues) * len(styles) > 3 else 1)
    axes[-1].set_xlabel(xlabel or x)
    if title:
        fig.suptitle(title)
    return fig


def save_figure(
    fig: Figure,
    path: str | os.PathLike[str],
    formats: Sequence[str] = ("png", "svg"),
    *,
    dpi: float = 150,
) -> list[Path]:
    """Write a figure in each format, atomically (temporary file, then ``os.replace``).

    Args:
        fig: the figure.
        path: the file name; its suffix, if any, is replaced by each format's.
        formats: file formats, e.g. ``("png", "svg")``.
        dpi: resolution of raster formats.

    Returns:
        The paths written.
    """
    base = Path(path)
    if base.suffix.lstrip(".") in {"png", "svg", "pdf", "jpg", "jpeg"}:
        base = base.with_suffix("")
    base.parent.mkdir(parents=True, exist_ok=True)
    written = []
    engine = fig.get_layout_engine()
    try:
        for fmt in formats:
            written.append(_save_one(fig, base, fmt, dpi))
            # The layout is laid out once: later formats reuse the positions (a constrained
            # layout pass costs about as much as writing an SVG).
            fig.set_layout_engine("none")
    finally:
        fig.set_layout_engine(engine)
    return written


def _save_one(fig: Figure, base: Path, fmt: str, dpi: float) -> Path:
    """Write one format of a figure atomically; returns its path."""
    # SVG: no date stamp and fixed ids, so that the same run gives the same file.
    metadata = {"Date": None} if fmt == "svg" else None

    def write(fh: IO[bytes]) -> None:
        with matplotlib.rc_context({"svg.hashsalt": "adaptive_ctrl"}):
            fig.savefig(fh, format=fmt, dpi=dpi, metadata=metadata)

    return _files.write_atomically(base.with_name(f"{base.name}.{fmt}"), write)


def fig_parameter_error(
    results: Mapping[str, Result] | Result, *, title: str | None = None
) -> Figure:
    """The relative error |theta_hat_j - theta_j| / scale_j of each adapted parameter over time.

    The scale is the true value, but for a product of inertia (often 0) its body's largest true
    moment (:func:`~adaptive_ctrl.model.error_scales`).

    Args:
        results: one Result or several by label, each from :meth:`~adaptive_ctrl.studies.Study.run`
            (their settings hold ``theta_true``) with ``theta_hat`` logged.
        title: the figure title.

    Raises:
        ShapeError: a result has no ``theta_hat`` signal or no ``theta_true`` setting.
    """
    from ..model.nonminimal import error_scales
    from ..sim.results import Result

    runs = {"": results} if isinstance(results, Result) else dict(results)
    fig = Figure(figsize=(7.2, 2.6 * len(runs) + 0.6), layout="constrained")
    axes = np.atleast_1d(fig.subplots(len(runs), 1, sharex=True, squeeze=False)[:, 0])
    for ax, (label, result) in zip(axes, runs.items(), strict=True):
        truth = result.settings.get("theta_true")
        theta = result.signals.get("theta_hat")
        if not truth or theta is None:
            raise ShapeError(
                f"run {label or result.arm_name!r} has no theta_hat or theta_true: use the "
                "Result of Study.run with an adaptive controller."
            )
        true = np.array(list(truth.values()), dtype=float)
        names = list(truth)
        rel = np.abs(theta - true) / error_scales(names, true)[0]
        for j in range(rel.shape[1]):
            ax.semilogy(result.t, np.maximum(rel[:, j], 1e-6), lw=0.9,
                        label=names[j] if len(names) <= 10 else None)  # fmt: skip
        ax.set_ylabel("relative error")
        ax.grid(alpha=0.3, which="both")
        if label:
            ax.set_title(label, fontsize=9)
        if len(names) <= 10:
            ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7, borderaxespad=0)
    axes[-1].set_xlabel("t [s]")
    fig.suptitle(title or "Parameter estimates: relative error against the URDF's values")
    return fig
