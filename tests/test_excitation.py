"""Fourier excitation trajectories, the identification regressor and its condition number."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

import adaptive_ctrl as ac
from adaptive_ctrl.exceptions import ParameterError, ShapeError, TrajectoryError
from adaptive_ctrl.model.arm import load_arm
from adaptive_ctrl.model.nonminimal import NonMinimalModel
from adaptive_ctrl.sim.excitation import (
    DEFAULT_ACCELERATION_LIMIT,
    FourierTrajectory,
    exciting_trajectory,
    fourier_candidates,
    identifiable,
    identification_regressor,
    parameter_scale,
    regressor_condition,
)
from adaptive_ctrl.sim.trajectories import Sinusoids


@pytest.fixture(scope="module")
def planar():
    return NonMinimalModel(load_arm("paper_2dof"))


@pytest.fixture(scope="module")
def panda():
    return NonMinimalModel(load_arm("panda"))


def _random_fourier(seed=0, n=3, L=4, frequency=0.3):
    rng = np.random.default_rng(seed)
    return FourierTrajectory(
        rng.normal(size=n), rng.normal(size=(n, L)), rng.normal(size=(n, L)), frequency
    )


def _dense(trajectory, samples=20_000):
    times = np.linspace(0.0, trajectory.period, samples)
    return trajectory.sample(times, order=2)


# -- FourierTrajectory ---------------------------------------------------------------------------
def test_fourier_derivatives_match_central_differences():
    """d/dt of derivative k equals derivative k + 1 for k = 0, 1, 2 (central, rtol 1e-6)."""
    trajectory = _random_fourier()
    times = np.random.default_rng(1).uniform(-2.0, 8.0, size=20)
    h = 1e-5
    for t in times:
        values = trajectory.evaluate(t)
        plus, minus = trajectory.evaluate(t + h), trajectory.evaluate(t - h)
        for k in range(3):
            difference = (plus[k] - minus[k]) / (2 * h)
            scale = np.abs(values[k + 1]).max()
            np.testing.assert_allclose(difference, values[k + 1], rtol=0, atol=1e-6 * scale)


def test_fourier_sample_equals_evaluate():
    trajectory = _random_fourier(2)
    times = np.linspace(-1.0, 5.0, 7)
    sampled = trajectory.sample(times)
    for i, t in enumerate(times):
        for k, value in enumerate(trajectory.evaluate(t)):
            np.testing.assert_allclose(sampled[k][i], value, rtol=1e-13, atol=1e-13)


def test_one_harmonic_against_the_hand_formula():
    """The series with one harmonic: q = q0 + a/w sin(w t) - b/w cos(w t), w = 2 pi f."""
    q0, a, b, f = 0.3, 0.8, -0.5, 0.25
    trajectory = FourierTrajectory([q0], [[a]], [[b]], f)
    w = 2 * math.pi * f
    for t in (0.0, 0.7, 1.9, 3.3):
        q, qd, qdd, qddd = (float(v[0]) for v in trajectory.evaluate(t))
        s, c = math.sin(w * t), math.cos(w * t)
        assert q == pytest.approx(q0 + a / w * s - b / w * c, abs=1e-14)
        assert qd == pytest.approx(a * c + b * s, abs=1e-14)
        assert qdd == pytest.approx(w * (-a * s + b * c), abs=1e-14)
        assert qddd == pytest.approx(-(w**2) * (a * c + b * s), abs=1e-14)
    assert trajectory.period == pytest.approx(4.0)
    np.testing.assert_allclose(trajectory.evaluate(4.0)[0], trajectory.evaluate(0.0)[0])


def test_fourier_properties_and_repr():
    trajectory = _random_fourier(3, n=2, L=3, frequency=0.5)
    assert trajectory.n == 2 and trajectory.harmonics == 3 and trajectory.order == 3
    assert trajectory.base_frequency == 0.5 and trajectory.period == 2.0
    assert trajectory.duration == math.inf
    assert trajectory.a.shape == trajectory.b.shape == (2, 3) and trajectory.q0.shape == (2,)
    assert repr(trajectory) == "FourierTrajectory(n=2, harmonics=3, base_frequency=0.5 Hz)"
    # q0 is the mean position over a period.
    q, _, _ = _dense(trajectory, 4000)
    np.testing.assert_allclose(q[:-1].mean(axis=0), trajectory.q0, atol=1e-12)


def test_ranges_and_peaks_on_the_grid_and_their_bounds():
    trajectory = _random_fourier(4, L=6)
    q, qd, qdd = _dense(trajectory, 200_000)
    low, high = trajectory.position_range()
    np.testing.assert_allclose(low, q.min(axis=0), rtol=1e-4)
    np.testing.assert_allclose(high, q.max(axis=0), rtol=1e-4)
    blow, bhigh = trajectory.position_range(bound=True)
    assert np.all(blow <= q.min(axis=0)) and np.all(bhigh >= q.max(axis=0))
    for peak, values in (
        (trajectory.velocity_peak, qd),
        (trajectory.acceleration_peak, qdd),
    ):
        true = np.abs(values).max(axis=0)
        np.testing.assert_allclose(peak(), true, rtol=1e-4)
        assert np.all(peak(bound=True) >= true)
        assert np.all(peak(bound=True) <= 1.02 * true)
    with pytest.raises(TrajectoryError, match="samples >"):
        trajectory.velocity_peak(30, bound=True)


@pytest.mark.parametrize(
    ("arguments", "error", "match"),
    [
        (([0.0], [[1.0]], [[1.0]], -0.1), TrajectoryError, "base_frequency must be positive"),
        (([0.0], [[1.0]], [[1.0]], 0.0), TrajectoryError, "base_frequency must be positive"),
        (([0.0], [[1.0]], [[1.0]], math.inf), TrajectoryError, "base_frequency"),
        (([0.0], [[1.0]], [[1.0]], "fast"), TrajectoryError, "base_frequency"),
        (([0.0], [[math.nan]], [[1.0]], 0.1), TrajectoryError, "a has non-finite"),
        (([math.nan], [[1.0]], [[1.0]], 0.1), TrajectoryError, "q0 has non-finite"),
        (([0.0], [1.0, 2.0], [1.0, 2.0], 0.1), ShapeError, r"a has shape \(2,\), expected"),
        (([0.0], [[1.0, 2.0]], [[1.0]], 0.1), ShapeError, "b has shape"),
        (([0.0, 1.0], [[1.0]], [[1.0]], 0.1), ShapeError, "q0 has shape"),
        (([0.0], np.zeros((1, 0)), np.zeros((1, 0)), 0.1), ShapeError, "L >= 1"),
        (([0.0], [[1.0], [2.0, 3.0]], [[1.0]], 0.1), ShapeError, "not a rectangular array"),
    ],
)
def test_bad_fourier_arguments_are_refused(arguments, error, match):
    with pytest.raises(error, match=match):
        FourierTrajectory(*arguments)


# -- the regressor -------------------------------------------------------------------------------
def _continuous_planar(tmp_path):
    text = load_arm("paper_2dof").urdf_path.read_text()
    path = tmp_path / "continuous.urdf"
    path.write_text(text.replace('name="elbow" type="revolute"', 'name="elbow" type="continuous"'))
    return load_arm(path, gravity=[0.0, -9.81, 0.0])


@pytest.mark.parametrize(
    "name", ["paper_2dof", "ur5", "panda", "panda+armature", "paper_2dof+continuous"]
)
def test_regressor_times_true_parameters_is_rnea(name, tmp_path):
    if name == "panda+armature":
        arm = load_arm("panda", armature=np.linspace(0.1, 0.4, 7))
    elif name == "paper_2dof+continuous":
        arm = _continuous_planar(tmp_path)
        assert arm.model.nq == 3
    else:
        arm = load_arm(name)
    model = NonMinimalModel(arm)
    assert model.has_rotors == (name == "panda+armature")
    theta = model.true_parameters()
    data = arm.model.createData()
    rng = np.random.default_rng(5)
    for _ in range(4):
        q, qd, qdd = arm.random_configuration(rng), rng.normal(size=arm.n), rng.normal(size=arm.n)
        Y = identification_regressor(model, q, qd, qdd)
        assert Y.shape == (arm.n, model.n_parameters)
        tau = pin.rnea(arm.model, data, arm.to_pinocchio(q), qd, qdd)  # armature included
        np.testing.assert_allclose(Y @ theta, tau, rtol=0, atol=1e-10 * max(1.0, np.abs(tau).max()))


def test_batched_regressor_equals_single_calls(panda):
    rng = np.random.default_rng(6)
    q = np.array([panda.arm.random_configuration(rng) for _ in range(5)])
    qd, qdd = rng.normal(size=q.shape), rng.normal(size=q.shape)
    Y = identification_regressor(panda, q, qd, qdd)
    assert Y.shape == (5, 7, panda.n_parameters)
    for k in range(5):
        np.testing.assert_array_equal(Y[k], identification_regressor(panda, q[k], qd[k], qdd[k]))


def test_bad_regressor_arguments_are_refused(planar):
    with pytest.raises(ShapeError, match=r"q has shape \(3,\)"):
        identification_regressor(planar, np.zeros(3), np.zeros(2), np.zeros(2))
    with pytest.raises(ShapeError, match="share one shape"):
        identification_regressor(planar, np.zeros(2), np.zeros((1, 2)), np.zeros(2))
    with pytest.raises(ShapeError, match="q_dot has non-finite"):
        identification_regressor(planar, np.zeros(2), [math.nan, 0.0], np.zeros(2))
    with pytest.raises(ParameterError, match="expected a NonMinimalModel"):
        identification_regressor(planar.arm, np.zeros(2), np.zeros(2), np.zeros(2))


# -- conditioning and identifiability ------------------------------------------------------------
def test_planar_arm_identifies_masses_and_izz(planar):
    trajectory, _ = exciting_trajectory(planar, candidates=3)
    kept = identifiable(planar, trajectory)
    names = [planar.parameter_names[k] for k in kept]
    assert names == ["link1.mass", "link1.Izz", "link2.mass", "link2.Izz"]
    with pytest.raises(ParameterError, match=r"'link1.Ixx'.*cannot be identified"):
        regressor_condition(planar, trajectory)
    condition = regressor_condition(planar, trajectory, indices=kept)
    assert 1.0 <= condition < 1e3
    # Given indices, a rank-deficient selection returns a (huge) number instead of raising.
    assert regressor_condition(planar, trajectory, indices="all") > 1e12
    with pytest.raises(ParameterError, match=r"'link1.Ixx'.*indices=\"identifiable\""):
        exciting_trajectory(planar, indices="all", candidates=2)


def test_default_scale_is_the_nominal_size(planar):
    trajectory, _ = exciting_trajectory(planar, candidates=2)
    scale = parameter_scale(planar)
    theta = planar.true_parameters()
    np.testing.assert_allclose(scale[[0, 7]], theta[[0, 7]])  # masses
    np.testing.assert_allclose(scale[1:7], (0.5 + 0.5 + 0.05) / 3)  # mean principal moment
    default = regressor_condition(planar, trajectory, indices="masses")
    assert regressor_condition(planar, trajectory, indices="masses", scale=scale) == default
    # A common factor on every column (a change of the unit of all parameters) changes nothing;
    # one column's factor does.
    assert regressor_condition(
        planar, trajectory, indices="masses", scale=1000 * scale
    ) == pytest.approx(default, rel=1e-12)
    lopsided = scale.copy()
    lopsided[0] *= 1000
    assert regressor_condition(planar, trajectory, indices="masses", scale=lopsided) > 10 * default


def test_condition_of_a_trajectory_that_is_not_periodic(planar):
    sinusoids = Sinusoids([0.1, 0.2], [[0.5, 0.1], [0.4, 0.2]], [[0.2, 0.7]])
    with pytest.raises(TrajectoryError, match="pass duration"):
        regressor_condition(planar, sinusoids, indices="masses")
    assert regressor_condition(planar, sinusoids, indices="masses", duration=10.0) >= 1.0
    with pytest.raises(ShapeError, match="scale has shape"):
        regressor_condition(planar, sinusoids, duration=1.0, indices="masses", scale=[1.0])
    with pytest.raises(ParameterError, match="distinct integers"):
        regressor_condition(planar, sinusoids, duration=1.0, indices=[0, 99])
    with pytest.raises(ParameterError, match="unknown parameter names"):
        regressor_condition(planar, sinusoids, duration=1.0, indices=["link9.mass"])
    with pytest.raises(ShapeError, match="3 joints"):
        regressor_condition(planar, _random_fourier(), indices="masses")


# -- the search ----------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["paper_2dof", "panda"])
def test_exciting_trajectory_respects_the_limits(name, planar, panda):
    model = planar if name == "paper_2dof" else panda
    arm = model.arm
    margin = 0.15
    trajectory, condition = exciting_trajectory(model, candidates=8, seed=11, margin=margin)
    assert isinstance(trajectory, FourierTrajectory) and math.isfinite(condition)
    q, qd, qdd = _dense(trajectory)
    span = arm.upper - arm.lower
    assert np.all(q.min(axis=0) >= arm.lower + margin * span)
    assert np.all(q.max(axis=0) <= arm.upper - margin * span)
    assert np.all(np.abs(qd).max(axis=0) <= arm.velocity_limit)
    assert np.all(np.abs(qdd).max(axis=0) <= DEFAULT_ACCELERATION_LIMIT)
    # Each joint reaches one of its limits (within the bound's slack).
    reached = np.maximum.reduce(
        [
            (q.max(axis=0) - q.min(axis=0)) / (span * (1 - 2 * margin)),
            np.abs(qd).max(axis=0) / arm.velocity_limit,
            np.abs(qdd).max(axis=0) / DEFAULT_ACCELERATION_LIMIT,
        ]
    )
    assert np.all(reached > 0.98)
    # At rest at t = 0.
    _, qd0, qdd0, _ = trajectory.evaluate(0.0)
    np.testing.assert_allclose(qd0, 0.0, atol=1e-12)
    np.testing.assert_allclose(qdd0, 0.0, atol=1e-12)


def test_given_limits_and_start_in_motion(planar):
    trajectory, _ = exciting_trajectory(
        planar,
        candidates=4,
        harmonics=3,
        base_frequency=0.5,
        velocity_limit=[1.0, 0.5],
        acceleration_limit=2.0,
        start_at_rest=False,
    )
    assert trajectory.harmonics == 3 and trajectory.period == 2.0
    _, qd, qdd = _dense(trajectory)
    assert np.all(np.abs(qd).max(axis=0) <= [1.0, 0.5])
    assert np.all(np.abs(qdd).max(axis=0) <= 2.0)
    assert np.abs(trajectory.evaluate(0.0)[1]).max() > 1e-3  # not at rest


def test_the_chosen_trajectory_is_the_best_candidate(planar):
    options = {"candidates": 12, "seed": 3, "harmonics": 4}
    best, condition = exciting_trajectory(planar, indices="masses", **options)
    candidates = fourier_candidates(planar, **options)
    conditions = [regressor_condition(planar, c, indices="masses") for c in candidates]
    assert condition == pytest.approx(min(conditions), rel=1e-9)
    assert condition <= min(conditions) * (1 + 1e-9)
    assert condition < np.median(conditions)
    assert regressor_condition(planar, best, indices="masses") == pytest.approx(condition)
    # Same seed, same result.
    again, _ = exciting_trajectory(planar, indices="masses", **options)
    np.testing.assert_array_equal(again.a, best.a)


def test_refinement_does_not_worsen_the_condition(planar):
    _, searched = exciting_trajectory(planar, candidates=5, indices="identifiable")
    refined, condition = exciting_trajectory(
        planar, candidates=5, indices="identifiable", refine=40
    )
    assert condition <= searched * (1 + 1e-9)
    _, qd, _ = _dense(refined)
    assert np.all(np.abs(qd).max(axis=0) <= planar.arm.velocity_limit)


@pytest.mark.parametrize(
    ("options", "error", "match"),
    [
        ({"harmonics": 1}, TrajectoryError, "start_at_rest needs harmonics >= 2"),
        ({"harmonics": 0, "start_at_rest": False}, TrajectoryError, "harmonics must be"),
        ({"base_frequency": -1.0}, TrajectoryError, "base_frequency must be positive"),
        ({"margin": 0.5}, TrajectoryError, r"margin must be in \[0, 0.5\)"),
        ({"candidates": 0}, TrajectoryError, "candidates must be"),
        ({"velocity_limit": [1.0]}, ShapeError, "velocity_limit has shape"),
        ({"acceleration_limit": -2.0}, TrajectoryError, "acceleration_limit must be positive"),
        ({"refine": -1}, TrajectoryError, "refine must be"),
        ({"samples": 0}, ParameterError, "samples must be"),
        ({"base_frequency": "slow"}, TrajectoryError, "base_frequency must be positive"),
        ({"indices": "everything"}, ParameterError, "unknown parameter subset"),
    ],
)
def test_bad_search_arguments_are_refused(planar, options, error, match):
    with pytest.raises(error, match=match):
        exciting_trajectory(planar, candidates=options.pop("candidates", 1), **options)


def test_public_names_are_exported():
    assert ac.FourierTrajectory is FourierTrajectory
    assert ac.exciting_trajectory is exciting_trajectory
    assert ac.identification_regressor is identification_regressor
    for name in ("fourier_candidates", "identifiable", "parameter_scale", "regressor_condition"):
        assert name in ac.__all__ and callable(getattr(ac, name))
