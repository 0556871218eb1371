"""Figures: the right axes and lines, off-scale notes, atomic and reproducible files."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from matplotlib.figure import Figure

from adaptive_ctrl.exceptions import ShapeError
from adaptive_ctrl.sim.results import Result
from adaptive_ctrl.viz.plotting import (
    fig_control_inputs,
    fig_torque_estimation_error,
    fig_tracking_errors,
    plot_comparison,
    plot_result,
    plot_sweep,
    save_figure,
)


def _result(kind: str = "a", n: int = 2, N: int = 200, seed: int = 0) -> Result:
    """A synthetic run: decaying errors, a large initial input, the signals of (a) or (b)."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 1.0, N)
    decay = np.exp(-5.0 * t)[:, None] * np.arange(1, n + 1)
    q_d = np.sin(t)[:, None] * np.ones(n)
    tau = np.cos(t)[:, None] * np.ones(n)
    u = np.ones((N, n)) + 0.01 * rng.standard_normal((N, n))
    u[0] = 1000.0
    signals: dict[str, np.ndarray] = {"theta_hat": 1.0 + decay[:, :1] * np.ones((N, 2))}
    if kind == "a":
        signals["tau_hat"] = tau - 0.5 * decay
    else:
        signals["tau_m"] = tau + 0.1 * rng.standard_normal((N, n))
    return Result(
        t=t,
        q=q_d + 0.1 * decay,
        q_dot=np.zeros((N, n)),
        tau=tau,
        u=u,
        q_d=q_d,
        q_d_dot=np.zeros((N, n)),
        q_d_ddot=np.zeros((N, n)),
        meas_q=q_d + 0.1 * decay,
        meas_q_dot=np.zeros((N, n)),
        signals=signals,
        settings={"controller": kind},
        arm_name="synthetic",
    )


def _lines(ax) -> int:  # type: ignore[no-untyped-def]
    """Data lines of an axes (not the zero line drawn with axhline)."""
    return sum(1 for line in ax.get_lines() if len(line.get_xdata()) > 2)


def test_fig1_has_one_axes_with_a_line_per_joint():
    """Fig. 1: one axes, tau - tau_hat for each joint, solid then dashed, in N m."""
    result = _result("a", n=3)
    fig = fig_torque_estimation_error(result)
    assert isinstance(fig, Figure) and len(fig.axes) == 1
    ax = fig.axes[0]
    assert _lines(ax) == 3
    lines = [line for line in ax.get_lines() if len(line.get_xdata()) > 2]
    assert [line.get_linestyle() for line in lines[:2]] == ["-", "--"]
    np.testing.assert_allclose(
        lines[0].get_ydata(), result.tau[:, 0] - result.signals["tau_hat"][:, 0]
    )
    assert "N m" in ax.get_ylabel()


def test_fig1_needs_a_torque_estimate():
    """A run without tau_hat (controller (b)) has no Fig. 1."""
    with pytest.raises(ShapeError, match="tau_hat"):
        fig_torque_estimation_error(_result("b"))


def test_fig2_and_fig3_have_two_panels_sharing_the_y_range():
    """Figs. 2 and 3: two axes (a), (b), one line per joint each, the same y-limits."""
    ra, rb = _result("a"), _result("b")
    for fig in (fig_tracking_errors(ra, rb), fig_control_inputs(ra, rb)):
        assert len(fig.axes) == 2
        assert [_lines(ax) for ax in fig.axes] == [2, 2]
        assert fig.axes[0].get_ylim() == fig.axes[1].get_ylim()
        assert fig.axes[0].get_title().startswith("(a)")
        assert fig.axes[1].get_title().startswith("(b)")


def test_fig3_fits_the_range_after_the_start_and_says_so():
    """The initial |u| = 1000 is off scale by default (t >= 50 ms), with a note; None shows it."""
    ra, rb = _result("a"), _result("b")
    fitted = fig_control_inputs(ra, rb)
    assert fitted.axes[0].get_ylim()[1] < 10.0
    assert any("off scale" in text.get_text() for text in fitted.axes[-1].texts)
    full = fig_control_inputs(ra, rb, t_from=None)
    assert full.axes[0].get_ylim()[1] >= 1000.0
    assert not any("off scale" in text.get_text() for text in full.axes[-1].texts)


@pytest.mark.parametrize(("kind", "panels"), [("a", 4), ("b", 4)])
def test_plot_result_panels(kind, panels):
    """plot_result: e_q, u, tau (with tau_hat or tau_m dotted), theta_hat."""
    fig = plot_result(_result(kind))
    assert len(fig.axes) == panels
    assert _lines(fig.axes[2]) == 4  # tau and the torque the controller uses, per joint
    assert _lines(fig.axes[3]) == 2


def test_plot_result_without_adaptation_has_three_panels():
    """A run that logs no theta_hat gets three panels."""
    result = _result("a")
    result.signals.pop("theta_hat")
    assert len(plot_result(result).axes) == 3


def test_plot_comparison_one_line_per_run():
    """plot_comparison: ||e_q|| of each run on one axes, the torque error on a second."""
    runs = {"(a)": _result("a"), "(b)": _result("b", seed=1)}
    fig = plot_comparison(runs, torque=True)
    assert len(fig.axes) == 2
    assert [_lines(ax) for ax in fig.axes] == [2, 2]
    assert [t.get_text() for t in fig.axes[0].get_legend().get_texts()] == ["(a)", "(b)"]
    assert fig.axes[0].get_yscale() == "log"


def _sweep_table() -> pd.DataFrame:
    rows = []
    for kind in ("a", "b"):
        for noise in (0.0, 0.1, 0.2):
            for fault in (0.0, 0.5):
                for seed in range(3):
                    rows.append(
                        {
                            "kind": kind,
                            "noise": noise,
                            "fault": fault,
                            "seed": seed,
                            "rms": 1e-3 + (kind == "b") * (noise + fault) * (1 + 0.1 * seed),
                            "chatter": 1.0 + (kind == "b") * 100 * noise,
                        }
                    )
    return pd.DataFrame(rows)


@pytest.mark.parametrize("band", ["std", "minmax", None])
def test_plot_sweep_lines_and_bands(band):
    """plot_sweep: one axes per metric, a line per (hue, style), a band each unless band=None."""
    df = _sweep_table()
    fig = plot_sweep(df, "noise", ["rms", "chatter"], hue="kind", style="fault", band=band)
    assert len(fig.axes) == 2
    for ax in fig.axes:
        lines = ax.get_lines()
        assert len(lines) == 4
        np.testing.assert_array_equal(lines[0].get_xdata(), [0.0, 0.1, 0.2])
        assert len(ax.collections) == (0 if band is None else 4)
    # The mean over the seeds.
    b_lines = fig.axes[0].get_lines()[3]
    expected = df[(df.kind == "b") & (df.fault == 0.5)].groupby("noise")["rms"].mean()
    np.testing.assert_allclose(b_lines.get_ydata(), expected.to_numpy())


def test_plot_sweep_refuses_unknown_columns_and_bands():
    """A missing column is a KeyError listing the columns; an unknown band a ValueError."""
    df = _sweep_table()
    with pytest.raises(KeyError, match="columns"):
        plot_sweep(df, "noise", "nope")
    with pytest.raises(ValueError, match="band"):
        plot_sweep(df, "noise", "rms", band="iqr")


def test_save_figure_writes_png_and_svg_atomically(tmp_path):
    """save_figure writes PNG and SVG (no temporary files left); SVG bytes are reproducible."""
    fig = fig_tracking_errors(_result("a"), _result("b"))
    paths = save_figure(fig, tmp_path / "figs" / "fig2.png")
    assert [p.name for p in paths] == ["fig2.png", "fig2.svg"]
    assert paths[0].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert b"<svg" in paths[1].read_bytes()[:500]
    assert sorted(p.name for p in (tmp_path / "figs").iterdir()) == ["fig2.png", "fig2.svg"]
    first = {p.name: p.read_bytes() for p in paths}
    save_figure(fig_tracking_errors(_result("a"), _result("b")), tmp_path / "figs" / "fig2")
    assert {p.name: p.read_bytes() for p in paths} == first


def test_lyapunov_figure_draws_v_and_every_term():
    """fig_lyapunov draws V on a log axis and the nine terms of V_dot plus their sum."""
    import numpy as np

    from adaptive_ctrl.control.lyapunov import lyapunov_terms
    from adaptive_ctrl.studies import paper_study
    from adaptive_ctrl.viz.plotting import fig_lyapunov

    study = paper_study("a", noisy=False, duration=0.2)
    result = study.run()
    terms = lyapunov_terms(result, study.build().controller)
    fig = fig_lyapunov(terms, result.t)
    top, bottom = fig.axes
    assert top.get_yscale() == "log"
    assert len(bottom.get_lines()) == 10
    np.testing.assert_allclose(bottom.get_lines()[-1].get_ydata(), terms["V_dot"])
