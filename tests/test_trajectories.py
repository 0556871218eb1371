"""Properties of the reference trajectories and their derivatives."""

import math

import numpy as np
import pytest

from adaptive_ctrl.exceptions import ShapeError, TrajectoryError
from adaptive_ctrl.sim.trajectories import (
    FunctionTrajectory,
    Hold,
    PaperTrajectory,
    Sinusoids,
    SplineTrajectory,
    Trajectory,
    random_spline,
    within_limits,
)


def _waypoints(rng, K=6, n=3):
    times = np.cumsum(rng.uniform(0.3, 1.0, size=K)) - 0.2
    return times, rng.uniform(-1.0, 1.0, size=(K, n))


def _function_trajectory(order):
    w = np.array([1.0, 2.5])
    functions = [
        lambda t: np.sin(w * t),
        lambda t: w * np.cos(w * t),
        lambda t: -(w**2) * np.sin(w * t),
        lambda t: -(w**3) * np.cos(w * t),
    ]
    return FunctionTrajectory(2, *functions[: order + 1])


def _trajectories():
    rng = np.random.default_rng(0)
    times, waypoints = _waypoints(rng)
    return {
        "paper": PaperTrajectory(),
        "sinusoids": Sinusoids(
            [0.1, -0.2, 0.3], [[0.2, 0.05], [0.1, 0.0], [0.3, 0.1]], [[0.5, 2.0]], [0.0, 1.0, 2.0]
        ),
        "hold": Hold([0.3, -0.4]),
        "spline_zero": SplineTrajectory(times, waypoints),
        "spline_rest": SplineTrajectory(times, waypoints, boundary="rest"),
        "function": _function_trajectory(3),
    }


TRAJECTORIES = _trajectories()


@pytest.mark.parametrize("name", sorted(TRAJECTORIES))
def test_each_derivative_matches_central_differences_of_the_one_below(name):
    """d/dt of derivative k equals derivative k + 1, by central differences (rtol 1e-6)."""
    trajectory = TRAJECTORIES[name]
    rng = np.random.default_rng(1)
    times = rng.uniform(-0.5, 6.0, size=25)
    step = 1e-5
    for t in times:
        here = trajectory.evaluate(t)
        ahead, behind = trajectory.evaluate(t + step), trajectory.evaluate(t - step)
        for k in range(trajectory.order):
            numeric = (ahead[k] - behind[k]) / (2.0 * step)
            scale = max(1.0, float(np.abs(here[k + 1]).max()))
            np.testing.assert_allclose(numeric, here[k + 1], rtol=1e-6, atol=1e-6 * scale)


@pytest.mark.parametrize("name", sorted(TRAJECTORIES))
def test_sample_matches_evaluate_and_shapes_are_time_major(name):
    """sample(t) stacks evaluate(t_i): order + 1 arrays of shape (N, n); evaluate gives (n,)."""
    trajectory = TRAJECTORIES[name]
    times = np.linspace(-1.0, 7.0, 41)
    sampled = trajectory.sample(times)
    assert len(sampled) == trajectory.order + 1 == 4
    for k, array in enumerate(sampled):
        assert array.shape == (times.shape[0], trajectory.n)
        for i, t in enumerate(times):
            np.testing.assert_allclose(array[i], trajectory.evaluate(t)[k], rtol=1e-12, atol=1e-12)
    for order in range(4):
        values = trajectory.evaluate(0.7, order=order)
        assert len(values) == order + 1
        assert all(value.shape == (trajectory.n,) for value in values)
        assert len(trajectory.sample(times, order=order)) == order + 1


def test_paper_trajectory_is_equation_51():
    """PaperTrajectory's position is q_d of (51)."""
    t = np.random.default_rng(2).uniform(0.0, 20.0, size=50)
    expected = np.stack(
        [
            1.0 + 0.1 * np.sin(t) * np.sin(2 * np.pi * t),
            0.5 + 0.1 * np.cos(t) * np.cos(2 * np.pi * t),
        ],
        axis=1,
    )
    (q_d,) = PaperTrajectory().sample(t, order=0)
    np.testing.assert_allclose(q_d, expected, rtol=1e-14)
    assert PaperTrajectory().n == 2 and math.isinf(PaperTrajectory().duration)


def test_sinusoids_are_the_sum_of_their_components():
    """Sinusoids(offset, A, f, phi) is offset + sum_k A_k sin(2 pi f_k t + phi_k) per joint."""
    offset, A, f, phi = [0.1, -0.2], [[0.2, 0.05], [0.1, 0.3]], [[0.5, 2.0], [1.0, 0.25]], 0.4
    trajectory = Sinusoids(offset, A, f, phi)
    for t in (0.0, 0.3, 2.9):
        expected = np.array(offset) + np.sum(
            np.array(A) * np.sin(2 * np.pi * np.array(f) * t + phi), axis=1
        )
        np.testing.assert_allclose(trajectory.evaluate(t, order=0)[0], expected, rtol=1e-14)


def test_sinusoids_broadcast_and_refuse_bad_shapes():
    """Scalars and (n,) broadcast to (n, K); mismatched n or K raises ShapeError."""
    assert Sinusoids([0.0, 0.0, 0.0], 0.1, 1.0).n == 3
    assert Sinusoids(0.0, [0.1, 0.2], 1.0).n == 2
    with pytest.raises(ShapeError, match="do not broadcast"):
        Sinusoids([0.0, 0.0], [0.1, 0.2, 0.3], 1.0)
    with pytest.raises(ShapeError, match="do not broadcast"):
        Sinusoids(0.0, [[0.1, 0.2]], [[1.0, 2.0, 3.0]])
    with pytest.raises(TrajectoryError, match="non-finite"):
        Sinusoids(0.0, 0.1, np.inf)


def test_hold_is_constant():
    """Hold(q) returns q and zero derivatives at every time; it is at rest from t = 0."""
    trajectory = Hold([0.3, -0.4])
    q_d, *derivatives = trajectory.evaluate(12.0)
    np.testing.assert_array_equal(q_d, [0.3, -0.4])
    assert all(not np.any(d) for d in derivatives)
    assert trajectory.duration == 0.0


@pytest.mark.parametrize("boundary", ["zero", "rest"])
def test_spline_passes_through_waypoints_and_rests_at_its_ends(boundary):
    """q_d(t_k) = waypoint k; velocity and acceleration are zero at both ends and outside."""
    rng = np.random.default_rng(3)
    times, waypoints = _waypoints(rng)
    spline = SplineTrajectory(times, waypoints, boundary=boundary)
    (q_d,) = spline.sample(times, order=0)
    np.testing.assert_allclose(q_d, waypoints, atol=1e-12)
    for t in (times[0], times[-1], times[0] - 1.0, times[-1] + 5.0):
        values = spline.evaluate(t)
        np.testing.assert_allclose(values[1], 0.0, atol=1e-10)
        np.testing.assert_allclose(values[2], 0.0, atol=1e-9)
    np.testing.assert_array_equal(spline.evaluate(times[-1] + 5.0)[0], waypoints[-1])
    np.testing.assert_array_equal(spline.evaluate(times[0] - 5.0)[0], waypoints[0])
    assert spline.duration == times[-1]


@pytest.mark.parametrize("boundary", ["zero", "rest"])
def test_spline_third_derivative_is_continuous_across_knots(boundary):
    """Left and right limits of q_d_dddot agree at every interior knot (C4 / C6 spline)."""
    rng = np.random.default_rng(4)
    times, waypoints = _waypoints(rng)
    spline = SplineTrajectory(times, waypoints, boundary=boundary)
    eps = 1e-9
    for knot in spline._breaks[1:-1]:
        left, right = spline.evaluate(knot - eps)[3], spline.evaluate(knot + eps)[3]
        scale = float(np.abs(left).max())
        np.testing.assert_allclose(left, right, atol=1e-5 * max(1.0, scale))


def test_rest_boundary_makes_the_jerk_continuous_into_the_holds():
    """With boundary="rest" the jerk is zero at both ends, so it joins the holds continuously."""
    rng = np.random.default_rng(5)
    times, waypoints = _waypoints(rng)
    rest = SplineTrajectory(times, waypoints, boundary="rest")
    for t in (times[0] + 1e-9, times[-1] - 1e-9):
        np.testing.assert_allclose(rest.evaluate(t)[3], 0.0, atol=1e-5)
    zero = SplineTrajectory(times, waypoints, boundary="zero")
    assert np.abs(zero.evaluate(times[0] + 1e-9)[3]).max() > 1e-3  # the quintic's jerk jumps


def test_two_waypoints_give_a_smooth_rest_to_rest_move():
    """K = 2 is allowed: a single polynomial from rest to rest."""
    spline = SplineTrajectory([0.0, 2.0], [[0.0, 1.0], [1.0, -1.0]])
    np.testing.assert_allclose(spline.evaluate(1.0)[0], [0.5, 0.0], atol=1e-12)


@pytest.mark.parametrize(
    ("times", "waypoints", "error", "pattern"),
    [
        ([0.0, 1.0, 1.0], np.zeros((3, 2)), TrajectoryError, r"strictly increasing.*times\[1\]"),
        ([0.0, 2.0, 1.0], np.zeros((3, 2)), TrajectoryError, "strictly increasing"),
        ([0.0, 1.0], np.zeros((3, 2)), ShapeError, r"waypoints has shape \(3, 2\)"),
        ([[0.0, 1.0]], np.zeros((2, 2)), ShapeError, "times has shape"),
        ([0.0], np.zeros((1, 2)), TrajectoryError, "at least 2 waypoints"),
        ([0.0, np.nan], np.zeros((2, 2)), TrajectoryError, "times has non-finite"),
        ([0.0, 1.0], [[0.0, np.inf], [0.0, 0.0]], TrajectoryError, "waypoints has non-finite"),
    ],
)
def test_spline_validation_names_the_problem(times, waypoints, error, pattern):
    """Bad times or waypoints raise an error that says what is wrong."""
    with pytest.raises(error, match=pattern):
        SplineTrajectory(times, waypoints)


def test_spline_refuses_an_unknown_boundary():
    """An unknown boundary raises and lists the valid ones."""
    with pytest.raises(TrajectoryError, match=r"'rest', 'zero'"):
        SplineTrajectory([0.0, 1.0], np.zeros((2, 1)), boundary="natural")


def test_position_range_bounds_dense_samples_tightly():
    """position_range() contains every sample and is attained up to the grid resolution."""
    rng = np.random.default_rng(6)
    times, waypoints = _waypoints(rng)
    spline = SplineTrajectory(times, waypoints)
    low, high = spline.position_range()
    (q_d,) = spline.sample(np.linspace(times[0], times[-1], 20001), order=0)
    assert np.all(q_d >= low - 1e-12) and np.all(q_d <= high + 1e-12)
    np.testing.assert_allclose(q_d.min(axis=0), low, atol=1e-6)
    np.testing.assert_allclose(q_d.max(axis=0), high, atol=1e-6)


def test_random_spline_stays_within_limits_and_is_reproducible():
    """random_spline stays inside the limits for all t; the same seed gives the same spline."""
    lower, upper = np.array([-2.0, 0.0, -np.inf]), np.array([1.0, 0.5, np.inf])
    for seed in range(10):
        spline = random_spline(3, lower, upper, duration=4.0, n_waypoints=8, rng=seed)
        low, high = spline.position_range()
        assert np.all(low >= [-2.0, 0.0, -np.pi]) and np.all(high <= [1.0, 0.5, np.pi])
        assert within_limits(spline, lower, upper)
        spline.check_limits(lower, upper)
    first = random_spline(3, lower, upper, duration=4.0, n_waypoints=8, rng=1)
    second = random_spline(3, lower, upper, duration=4.0, n_waypoints=8, rng=1)
    np.testing.assert_array_equal(first.waypoints, second.waypoints)
    generator = np.random.default_rng(1)
    assert random_spline(1, -1.0, 1.0, duration=1.0, n_waypoints=3, rng=generator).n == 1


def test_random_spline_replaces_one_sided_infinite_limits_by_a_2_pi_span():
    """With only an upper limit u, waypoints lie in [u - 2 pi, u] (shrunk by the margin)."""
    spline = random_spline(1, -np.inf, 10.0, duration=2.0, n_waypoints=20, rng=0, margin=0.1)
    span = 2.0 * np.pi
    assert np.all(spline.waypoints >= 10.0 - 0.9 * span) and np.all(spline.waypoints <= 10.0)


@pytest.mark.parametrize(
    ("kwargs", "pattern"),
    [
        ({"margin": 0.5}, "margin"),
        ({"duration": 0.0}, "duration"),
        ({"n_waypoints": 1}, "n_waypoints"),
        ({"lower": 1.0, "upper": -1.0}, "lower < upper"),
    ],
)
def test_random_spline_refuses_bad_settings(kwargs, pattern):
    """Bad margin, duration, waypoint count or limits raise TrajectoryError naming them."""
    settings = {"lower": -1.0, "upper": 1.0, "duration": 1.0, "n_waypoints": 4, "rng": 0}
    settings.update(kwargs)
    with pytest.raises(TrajectoryError, match=pattern):
        random_spline(2, **settings)


def test_check_limits_names_joint_time_and_value():
    """check_limits raises with the joint index, the time and the value that leaves the range."""
    trajectory = PaperTrajectory()
    with pytest.raises(TrajectoryError) as info:
        trajectory.check_limits([0.0, 0.0], [np.inf, 0.55], t_end=2.0, samples=2001)
    message = str(info.value)
    assert "joint index 1" in message and "t = 0 s" in message and "q_d = 0.6" in message
    assert "upper 0.55" in message
    assert not within_limits(trajectory, [0.0, 0.0], [np.inf, 0.55], t_end=2.0)
    assert within_limits(trajectory, [0.85, 0.35], [1.15, 0.65], t_end=10.0)
    with pytest.raises(TrajectoryError, match="finite t_end"):
        trajectory.check_limits(-1.0, 1.0)
    with pytest.raises(ShapeError, match="lower"):
        trajectory.check_limits([0.0, 0.0, 0.0], 1.0, t_end=1.0)


def test_order_2_trajectory_refuses_the_third_derivative():
    """A trajectory without jerk has order 2 and refuses order=3, saying what provides it."""
    trajectory = _function_trajectory(2)
    assert trajectory.order == 2
    assert len(trajectory.evaluate(0.1, order=2)) == 3
    expected = (
        "FunctionTrajectory provides derivatives up to order 2 (acceleration q_d_ddot); "
        "the third derivative q_d_dddot (jerk) (order 3) is missing. Trajectories that provide "
        "it: PaperTrajectory, Sinusoids, Hold, SplineTrajectory, or FunctionTrajectory given "
        "jerk=...."
    )
    with pytest.raises(TrajectoryError) as info:
        trajectory.evaluate(0.1)
    assert str(info.value) == expected
    with pytest.raises(TrajectoryError, match="is missing"):
        trajectory.sample(np.zeros(3))
    with pytest.raises(TrajectoryError, match="velocity q_d_dot"):
        _function_trajectory(0).evaluate(0.0, order=1)


def test_orders_outside_0_to_3_are_refused():
    """An order above 3 or below 0 raises TrajectoryError."""
    for order in (-1, 4):
        with pytest.raises(TrajectoryError, match="between 0 and 3"):
            PaperTrajectory().evaluate(0.0, order=order)


def test_function_trajectory_validates_its_callables():
    """A derivative without the lower ones, or a wrong output shape, raises."""
    with pytest.raises(TrajectoryError, match="acceleration q_d_ddot is given but the velocity"):
        FunctionTrajectory(1, lambda t: np.zeros(1), acceleration=lambda t: np.zeros(1))
    with pytest.raises(TrajectoryError, match="needs at least the position"):
        FunctionTrajectory(1, None)  # type: ignore[arg-type]
    with pytest.raises(TrajectoryError, match="velocity q_d_dot must be a callable"):
        FunctionTrajectory(1, lambda t: np.zeros(1), np.zeros(1))  # type: ignore[arg-type]
    with pytest.raises(ShapeError, match=r"position q_d callable returned shape \(3,\)"):
        FunctionTrajectory(2, lambda t: np.zeros(3))


def test_trajectory_is_abstract():
    """The base class cannot be instantiated; subclasses implement _evaluate."""
    with pytest.raises(TypeError):
        Trajectory(2)  # type: ignore[abstract]
    with pytest.raises(ShapeError, match="at least one joint"):
        FunctionTrajectory(0, lambda t: np.zeros(0))
