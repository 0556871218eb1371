"""The adaptation laws in the closed loop: projected (default), gradient and natural.

The physical set and the two laws are tested on their own in ``test_physical.py``; here they run
inside controllers (a) and (b) on the plant.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import adaptive_ctrl as ac
from adaptive_ctrl.studies import parameter_metrics


@pytest.fixture(scope="module")
def panda() -> tuple[ac.Arm, ac.NonMinimalModel]:
    arm = ac.load_arm("panda")
    return arm, ac.NonMinimalModel(arm)


def _panda_run(panda, law: str, duration: float, kernel: str = "auto") -> tuple[ac.Result, object]:
    """Controller (a) on the Panda, all 49 parameters from a 20 % overestimate, Gamma1 = 1e-3.

    The uniform Gamma1 is aggressive for the light wrist bodies: the paper's law (20) drives
    some of their inertias out of the physical set within 10 ms.
    """
    arm, model = panda
    actuator = ac.Actuator.torque_source(7, 20 * np.pi)
    theta = model.true_parameters() * 1.2
    base = ac.BacksteppingGains.for_arm(model, actuator, theta_nominal=theta, adapted="all")
    controller = ac.ObserverBacksteppingController(
        model,
        actuator,
        dataclasses.replace(base, Gamma1=1e-3),
        adapted="all",
        theta_nominal=theta,
        gyroscopic=True,
        adaptation=law,
        kernel=kernel,
    )
    trajectory = ac.random_spline(
        7,
        arm.model.lowerPositionLimit,
        arm.model.upperPositionLimit,
        duration=5.0,
        n_waypoints=6,
        rng=0,
        boundary="rest",
    )
    plant = ac.Plant(arm, actuator, damping=0.0, friction=0.0)
    result = ac.simulate(
        arm, actuator, controller, trajectory, duration=duration, plant=plant, progress=False
    )
    return result, controller


def _outside(controller, result: ac.Result) -> int:
    return sum(not controller.physical.contains(theta) for theta in result.signals["theta_hat"])


def test_the_paper_law_leaves_the_physical_set_and_the_projection_keeps_it(panda) -> None:
    gradient, c_gradient = _panda_run(panda, "gradient", 0.2)
    checker = ac.PhysicalSet(c_gradient.model, c_gradient.adapted_index)
    inside = [checker.contains(theta) for theta in gradient.signals["theta_hat"]]
    assert not all(inside)  # the unconstrained law does leave it
    assert gradient.settings["adaptation"]["projections"] == 0
    # The run reports when: the batched check agrees with contains() sample by sample.
    first = inside.index(False)
    assert gradient.settings["adaptation"]["first_nonphysical_time"] == gradient.t[first]

    projected, c_projected = _panda_run(panda, "projected", 0.2)
    assert _outside(c_projected, projected) == 0
    report = projected.settings["adaptation"]
    assert report["law"] == "projected"
    assert report["projections"] > 0
    assert 0.0 < report["max_distance"] <= report["total_distance"]
    assert report["first_time"] is not None and report["first_time"] < 0.2
    assert report["first_nonphysical_time"] is None


def test_the_projection_is_the_same_on_both_kernels(panda) -> None:
    pytest.importorskip("numba")
    fast, _ = _panda_run(panda, "projected", 0.05, kernel="numba")
    slow, _ = _panda_run(panda, "projected", 0.05, kernel="numpy")
    np.testing.assert_allclose(
        fast.signals["theta_hat"], slow.signals["theta_hat"], rtol=1e-9, atol=1e-12
    )
    assert fast.settings["adaptation"]["projections"] == slow.settings["adaptation"]["projections"]


def test_the_natural_law_stays_physical_by_construction(panda) -> None:
    result, controller = _panda_run(panda, "natural", 0.1)
    assert controller.kernel == "numpy"  # the compiled step does not cover it
    assert _outside(controller, result) == 0
    assert result.settings["adaptation"]["natural_gain"] > 0.0


def test_the_projection_changes_nothing_while_the_estimates_are_physical() -> None:
    study = ac.paper_study("a").with_values({"duration": 1.0})
    projected = study.run()
    gradient = study.with_values({"controller.options.adaptation": "gradient"}).run()
    assert projected.settings["adaptation"]["projections"] == 0
    np.testing.assert_array_equal(projected.q, gradient.q)
    np.testing.assert_array_equal(projected.signals["theta_hat"], gradient.signals["theta_hat"])


def test_a_non_physical_initial_estimate_starts_on_the_set() -> None:
    arm = ac.load_arm("paper_2dof")
    model = ac.NonMinimalModel(arm)
    controller = ac.ObserverBacksteppingController(
        model,
        ac.Actuator.paper(),
        ac.BacksteppingGains.paper(),
        initial=ac.ObserverInitialState(theta_hat=[-1.0, 1.0]),
        observer="paper",
    )
    result = ac.simulate(
        arm, ac.Actuator.paper(), controller, ac.PaperTrajectory(), duration=0.01, progress=False
    )
    assert result.signals["theta_hat"][0, 0] > 0.0
    assert result.settings["adaptation"]["first_time"] == 0.0


def test_study_options_choose_the_law_and_the_bounds() -> None:
    study = ac.paper_study("a").with_values(
        {
            "duration": 0.05,
            "controller.options.adaptation": "projected",
            "controller.options.bounds": 0.1,
            "controller.initial.theta_hat": [1.5, 1.3],
        }
    )
    result = study.run()
    theta = result.signals["theta_hat"]
    # +-10 % of the nominal masses (1 kg): the 1.5 and 1.3 kg start is projected to 1.1 kg.
    assert np.all(theta <= 1.1 + 1e-12)
    metrics = parameter_metrics(result)
    assert metrics is not None
    assert set(metrics["parameters"]) == {"link1.mass", "link2.mass"}
    assert metrics["adaptation"]["projections"] > 0
    with pytest.raises(ac.StudyError, match="controller.options.adaptation"):
        study.with_values({"controller.options.adaptation": "fast"})


def test_a_fourier_study_builds_an_exciting_trajectory() -> None:
    study = ac.paper_study("a").with_values(
        {
            "duration": 0.05,
            "trajectory": {
                "kind": "fourier",
                "parameters": {"base_frequency": 0.2, "harmonics": 3, "candidates": 5},
            },
        }
    )
    arm, _, _, trajectory, _, _ = study.build()
    assert isinstance(trajectory, ac.FourierTrajectory)
    q_min, q_max = trajectory.position_range()
    assert np.all(q_min >= arm.lower) and np.all(q_max <= arm.upper)
    np.testing.assert_allclose(trajectory.evaluate(0.0, 1)[1], 0.0, atol=1e-12)  # at rest


def test_the_lyapunov_function_still_decreases_with_the_projection_acting() -> None:
    """The paper's continuous loop with the masses held in [0.95, 1.05] kg by the projection.

    From 0.96 kg both estimates reach a bound within 0.1 s (link 1 the lower, link 2 the lower
    and then the upper one) and the projection holds them there. The true masses (1 kg) lie in
    the set, so the projection only adds a non-positive term to V_dot (Krstic et al. 1995,
    Lemma E.1): V falls as in ``test_paper_loop``, never rising by more than 1 % after the
    transient (measured: it never rises). RK4 steps of 0.5 ms cross a bound by at most 1e-4 kg
    (measured 1.6e-5).
    """
    from adaptive_ctrl.control.lyapunov import lyapunov_terms

    arm = ac.load_arm("paper_2dof")
    model = ac.NonMinimalModel(arm)
    actuator = ac.Actuator.paper()
    bounds = ac.PhysicalSet.relative(model, model.select("masses"), 0.05)
    initial = dataclasses.replace(ac.ObserverInitialState.paper(), theta_hat=[0.96, 0.96])
    controller = ac.ObserverBacksteppingController(
        model,
        actuator,
        ac.BacksteppingGains.paper(),
        initial=initial,
        observer="paper",
        physical=bounds,
        kernel="numpy",
    )
    result = ac.simulate(
        arm,
        actuator,
        controller,
        ac.PaperTrajectory(),
        duration=2.0,
        mode="continuous",
        substeps=2,
        initial_state={"q": [1.6 - np.pi / 4, 1 - np.pi / 6]},
        progress=False,
    )
    theta = result.signals["theta_hat"]
    assert np.all(theta >= 0.95 - 1e-4) and np.all(theta <= 1.05 + 1e-4)
    assert theta[:, 0].min() < 0.951 and theta[-1, 1] > 1.049  # the bounds were reached
    terms = lyapunov_terms(result, controller)
    V, t = terms["V"], result.t
    after = t >= 0.05
    assert V[-1] < 0.05 * V[0]
    rises = np.diff(V[after]) / V[after][:-1]
    assert rises.max() < 1e-2


@pytest.mark.slow
def test_controller_a_identifies_the_masses_on_an_exciting_trajectory() -> None:
    """studies/identify_paper.toml, digital at 1 kHz: both masses within 1 % after 20 s.

    From 50 % and 30 % too large; measured 0.72 % and 0.54 % (continuous time: 0.48 % and
    0.93 %, the transient both share). The same study with the default semi-implicit step ends
    41 % off, with the paper's K_o2 = 100 the trapezoidal step 6 % off (docs/theory.md,
    section 12). Along the paper's own reference, with the same gains, link 1's mass converges
    more slowly (measured in continuous time: 4.6 % off after 10 s).
    """
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "studies" / "identify_paper.toml"
    result = ac.Study.from_toml(path).run()
    metrics = parameter_metrics(result)
    assert metrics is not None
    assert metrics["max_relative_error"] < 0.01


@pytest.mark.slow
def test_controller_a_identifies_five_panda_masses_on_an_exciting_trajectory() -> None:
    """studies/identify_panda.toml, digital at 1 kHz: the masses of links 3-7 within 2 %.

    The loop is the robot's: 1 kHz, the trapezoidal step (docs/theory.md, section 12), exact
    measurements, a model exact but for the five adapted masses (gyroscopic term on, no friction
    in the plant). Measured at 10 s: 0.43, 0.16, 0.11, 0.15 and 0.05 % (in continuous time 0.34 %
    at most). The same run with the semi-implicit step ends 6.6 % off (link 5) and must be at
    least 3 times worse, which is the bias the trapezoidal step removes. It fails on the known
    ways to get this wrong: without the gyroscopic term the estimates settle 3 % off (links 3
    and 4), and with the rule's default c1 = 1 1/s link 5 is 18 % off at 10 s.
    """
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "studies" / "identify_panda.toml"
    study = ac.Study.from_toml(path)
    worst = {}
    for step in ("trapezoidal", "semi-implicit"):
        result = study.with_values({"controller.options.discretization": step}).run()
        metrics = parameter_metrics(result)
        assert metrics is not None
        errors = {k: v["relative_error"] for k, v in metrics["parameters"].items()}
        assert len(errors) == 5
        worst[step] = max(errors.values())
    assert worst["trapezoidal"] < 0.02, worst
    assert worst["semi-implicit"] > 3 * worst["trapezoidal"], worst


def test_a_fourier_study_takes_parameter_names_and_refuses_unknown_ones() -> None:
    base = ac.paper_study("a").with_values({"duration": 0.05})
    fourier = {"kind": "fourier", "parameters": {"harmonics": 3, "candidates": 3}}
    fourier["parameters"]["indices"] = ["link2.mass"]
    _, _, _, trajectory, _, _ = base.with_values({"trajectory": fourier}).build()
    assert isinstance(trajectory, ac.FourierTrajectory)
    fourier["parameters"]["indices"] = ["link9.mass"]
    with pytest.raises(ac.StudyError, match="trajectory"):
        base.with_values({"trajectory": fourier}).build()


def test_a_sweep_reports_when_the_estimates_left_the_physical_set(tmp_path) -> None:
    """studies/panda_fast_adaptation.toml: the paper's law leaves the set, the projected law not.

    The sweep row's ``nonphysical_at`` is the run's ``first_nonphysical_time`` (about 12 ms here:
    some wrist inertias of the Panda go non-physical under the fast adaptation).
    """
    from pathlib import Path

    from adaptive_ctrl.studies import Sweep, run_sweep

    path = Path(__file__).resolve().parents[1] / "studies" / "panda_fast_adaptation.toml"
    base = ac.Study.from_toml(path).with_values({"duration": 0.05})
    sweep = Sweep(base, {"controller.options.adaptation": ["gradient", "projected"]})
    df = run_sweep(sweep, tmp_path, executor="serial")
    rows = df.set_index("controller.options.adaptation")
    assert (rows["status"] == "ok").all()
    left = rows.loc["gradient", "nonphysical_at"]
    assert left is not None and 0.0 < float(left) < 0.05
    assert rows.loc["projected", "nonphysical_at"] is None or np.isnan(
        rows.loc["projected", "nonphysical_at"]
    )
