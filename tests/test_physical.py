"""Physically consistent estimates: projection, the smooth rate projection, the natural law."""

from __future__ import annotations

import functools

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

import adaptive_ctrl
from adaptive_ctrl.exceptions import GainError, ParameterError, ShapeError
from adaptive_ctrl.model.arm import load_arm
from adaptive_ctrl.model.nonminimal import NonMinimalModel
from adaptive_ctrl.model.physical import PhysicalSet, _sigma_of, natural_rate, natural_step

ROBOTS = ("paper_2dof", "panda")
SUBSETS = ("all", "masses")
FUZZ = settings(max_examples=200, deadline=None, derandomize=True)


@functools.cache
def _model(robot: str) -> NonMinimalModel:
    return NonMinimalModel(load_arm(robot))


@functools.cache
def _set(robot: str, kind: str) -> PhysicalSet:
    """The sets under test: plain "all" / "masses", relative bounds with a total mass, partial."""
    model = _model(robot)
    if kind in SUBSETS:
        return PhysicalSet(model, model.select(kind))
    if kind == "relative+total":
        index = model.select("all")
        masses = model.true_parameters()[model.select("masses")]
        return PhysicalSet.relative(model, index, 0.5, total_mass=1.1 * float(masses.sum()))
    body = load_arm(robot).body_names[-1]
    names = [f"{body}.Ixx", f"{body}.Iyy", f"{body}.Ixy", f"{load_arm(robot).body_names[0]}.mass"]
    index = model.select(names)
    upper = np.full(index.size, np.inf)
    upper[[model.parameter_names[i].endswith("Ixy") for i in index]] = 0.05
    return PhysicalSet(model, index, upper=upper)


CASES = [(r, k) for r in ROBOTS for k in SUBSETS]
ALL_CASES = CASES + [(r, k) for r in ROBOTS for k in ("relative+total", "partial")]
case_index = st.integers(0, len(CASES) - 1)
all_case_index = st.integers(0, len(ALL_CASES) - 1)
seeds = st.integers(0, 2**32 - 1)


def _physical(phys: PhysicalSet, theta: np.ndarray, moment_tol: float = 1e-9) -> bool:
    """The floors checked directly (masses, armature, eigenvalues of Sigma), and finiteness."""
    if not np.all(np.isfinite(theta)):
        return False
    if np.any(theta[phys._mass_pos] < phys.min_mass):
        return False
    if phys._in_body.size:
        low = np.linalg.eigvalsh(phys.sigma(theta))[:, 0]
        if np.any(low < phys.min_moment * (1 - moment_tol)):
            return False
    return True


def _random_theta(phys: PhysicalSet, rng: np.random.Generator, scale: float) -> np.ndarray:
    """A perturbed nominal point, physical or not (large scales make most of them not)."""
    nominal = phys.nominal
    typical = np.abs(nominal) + 0.1 * np.abs(nominal).max() * (nominal == 0)
    return nominal + scale * typical * rng.normal(size=nominal.size)


def _random_gamma(rng: np.random.Generator, size: int, log_cond: float) -> np.ndarray:
    Q, _ = np.linalg.qr(rng.normal(size=(size, size)))
    eigs = 10.0 ** rng.uniform(-log_cond / 2, log_cond / 2, size)
    G = (Q * eigs) @ Q.T
    return 0.5 * (G + G.T)


def _on_hyperplane(phys: PhysicalSet, theta: np.ndarray) -> np.ndarray:
    if phys.total_mass is not None:
        m = theta[phys._mass_pos]
        theta = theta.copy()
        theta[phys._mass_pos] = m + (phys.total_mass - m.sum()) / m.size
    return theta


# -- the set ------------------------------------------------------------------------------------
@pytest.mark.parametrize(("robot", "kind"), ALL_CASES)
def test_nominal_is_inside_and_default_floors(robot, kind):
    phys = _set(robot, kind)
    if kind == "relative+total":
        assert not phys.contains(phys.nominal)  # the nominal masses miss the total
        return
    assert phys.contains(phys.nominal)
    assert phys.violation(phys.nominal) < 0
    out, dist = phys.project(phys.nominal)
    assert dist == 0.0 and out is not None
    np.testing.assert_array_equal(out, phys.nominal)
    if kind == "all":
        np.testing.assert_allclose(phys.min_mass, np.maximum(1e-3 * phys.nominal[::7], 1e-6))
        low = np.linalg.eigvalsh(phys.sigma(phys.nominal))[:, 0]
        np.testing.assert_allclose(phys.min_moment, np.maximum(1e-3 * low, 1e-12))


@FUZZ
@given(case=all_case_index, seed=seeds, scale=st.sampled_from([0.1, 1.0, 3.0, 30.0]))
def test_project_lands_in_the_set_and_is_idempotent(case, seed, scale):
    phys = _set(*ALL_CASES[case])
    rng = np.random.default_rng(seed)
    theta = _random_theta(phys, rng, scale)
    out, dist = phys.project(theta)
    assert phys.contains(out), phys.violation(out)
    assert _physical(phys, out)
    assert dist == pytest.approx(np.linalg.norm(out - theta), rel=1e-12, abs=0)
    again, dist2 = phys.project(out)
    np.testing.assert_allclose(again, out, rtol=0, atol=1e-12 * max(1.0, np.abs(out).max()))
    assert dist2 <= 1e-12 * max(1.0, np.abs(out).max())
    if phys.total_mass is not None:
        assert out[phys._mass_pos].sum() == pytest.approx(phys.total_mass, rel=1e-12)
    assert np.all(out >= phys._lo_all) and np.all(out <= phys.upper)


@FUZZ
@given(case=case_index, seed=seeds)
def test_project_leaves_interior_points_unchanged(case, seed):
    phys = _set(*CASES[case])
    rng = np.random.default_rng(seed)
    theta = phys.nominal.copy()
    theta[phys._mass_pos] *= rng.uniform(0.01, 10.0, phys._mass_pos.size)
    if phys._in_body.size:  # a random Sigma with eigenvalues well above the floor
        k = phys._in_body.size
        Q, _ = np.linalg.qr(rng.normal(size=(k, 3, 3)))
        eigs = phys.min_moment[:, None] * 10.0 ** rng.uniform(0.5, 5, (k, 3))
        from adaptive_ctrl.model.physical import _entries_of

        theta[phys._in_pos] = _entries_of((Q * eigs[:, None, :]) @ np.swapaxes(Q, 1, 2))[
            phys._in_row, phys._in_col
        ]
    assert phys.contains(theta)
    out, dist = phys.project(theta)
    assert dist == 0.0
    np.testing.assert_array_equal(out, theta)


def test_project_masses_is_the_euclidean_projection_with_total_mass():
    """Masses with a total: m = clip(x - nu, lo, hi) for one nu (the KKT conditions)."""
    phys = _set("panda", "relative+total")
    rng = np.random.default_rng(3)
    for _ in range(50):
        theta = _random_theta(phys, rng, 1.0)
        out, _ = phys.project(theta)
        x, m = theta[phys._mass_pos], out[phys._mass_pos]
        free = (m > phys._mass_lo) & (m < phys._mass_hi)
        shift = x - m
        if free.any():
            nu = shift[free].mean()
            np.testing.assert_allclose(shift[free], nu, atol=1e-12)
            assert np.all(shift[m == phys._mass_lo] <= nu + 1e-12)
            assert np.all(shift[m == phys._mass_hi] >= nu - 1e-12)


def test_project_partial_inertia_keeps_the_non_adapted_entries_and_the_box():
    phys = _set("panda", "partial")
    theta = phys.nominal.copy()
    theta[[n.endswith(("Ixx", "Iyy")) for n in phys.names]] = -1.0  # far from physical
    theta[[n.endswith("Ixy") for n in phys.names]] = 0.3  # above its upper bound 0.05
    out, dist = phys.project(theta)
    assert phys.contains(out) and dist > 0
    assert out[[n.endswith("Ixy") for n in phys.names]][0] <= 0.05


def test_relative_bounds_only_on_masses_and_armature():
    model = _model("panda")
    phys = PhysicalSet.relative(model, model.select("all"), 0.25)
    masses = phys._mass_pos
    np.testing.assert_allclose(phys.lower[masses], 0.75 * phys.nominal[masses])
    np.testing.assert_allclose(phys.upper[masses], 1.25 * phys.nominal[masses])
    inertia = phys._in_pos
    assert np.all(np.isinf(phys.lower[inertia])) and np.all(np.isinf(phys.upper[inertia]))


# -- the smooth projection of the rate ----------------------------------------------------------
@FUZZ
@given(
    case=all_case_index,
    seed=seeds,
    scale=st.sampled_from([0.1, 1.0, 3.0]),
    log_cond=st.sampled_from([0.0, 2.0, 8.0]),
    on_boundary=st.booleans(),
)
def test_project_rate_never_increases_the_lyapunov_derivative(
    case, seed, scale, log_cond, on_boundary
):
    """(theta - theta*)^T Gamma^{-1} (Proj(theta, rate) - rate) <= 0 for theta* = nominal."""
    phys = _set(*ALL_CASES[case])
    rng = np.random.default_rng(seed)
    theta = _random_theta(phys, rng, scale)
    if on_boundary:
        theta = phys.project(theta)[0]
    theta = _on_hyperplane(phys, theta)
    star = _on_hyperplane(phys, phys.nominal)
    Gamma = _random_gamma(rng, phys.size, log_cond)
    rate = -Gamma @ rng.normal(size=phys.size) * 10.0 ** rng.uniform(-3, 3)
    projected = phys.project_rate(theta, rate, Gamma)
    delta = np.linalg.solve(Gamma, projected - rate)
    lhs = float((theta - star) @ delta)
    assert lhs <= 1e-6 * np.linalg.norm(theta - star) * np.linalg.norm(delta) + 1e-300
    if phys.total_mass is not None:
        assert abs(projected[phys._mass_pos].sum()) <= 1e-9 * np.abs(projected).sum()


@FUZZ
@given(case=all_case_index, seed=seeds)
def test_project_rate_leaves_the_rate_alone_away_from_the_boundary(case, seed):
    phys = _set(*ALL_CASES[case])
    rng = np.random.default_rng(seed)
    theta = _on_hyperplane(phys, phys.nominal)
    rate = rng.normal(size=phys.size)
    projected = phys.project_rate(theta, rate, 1.0)
    if phys.total_mass is None:
        np.testing.assert_array_equal(projected, rate)
    else:  # only the tangent projection onto sum(m_dot) = 0
        assert abs(projected[phys._mass_pos].sum()) <= 1e-12 * np.abs(rate).sum()


def _shortfalls(phys: PhysicalSet, theta: np.ndarray) -> np.ndarray:
    """Each floor or bound's shortfall as a fraction of its boundary layer (<= 0 inside)."""
    low = np.linalg.eigvalsh(phys.sigma(theta))[:, 0] if phys._in_body.size else np.zeros(0)
    return np.concatenate(
        (
            ((phys._lo_all - theta) / phys._eps_lo)[np.isfinite(phys._lo_all)],
            ((theta - phys.upper) / phys._eps)[np.isfinite(phys.upper)],
            (phys.min_moment - low) / phys._eps_moment,
        )
    )


@pytest.mark.parametrize(("robot", "kind"), ALL_CASES)
def test_euler_integration_of_the_projected_rate_stays_in_the_set(robot, kind):
    """Euler steps of Proj(theta, -Gamma g(t)) from a boundary point, g pushing outward.

    The layers lie inside the set, so the exact flow stays in it; Euler steps of 5 % of the
    thinnest layer overshoot by a few percent of a layer at most. The projection acts (the
    unprojected run leaves the set).
    """
    phys = _set(robot, kind)
    rng = np.random.default_rng(11)
    start = _random_theta(phys, rng, 3.0)
    start[phys._mass_pos] = -1.0  # projected onto the mass floors
    start = phys.project(_on_hyperplane(phys, start))[0]
    assert phys.contains(start)
    Gamma = _random_gamma(rng, phys.size, 2.0)
    eps = np.concatenate((phys._eps_lo, phys._eps_moment))
    worst = {True: -np.inf, False: -np.inf}
    for project in (True, False):
        theta = start
        for step in range(300):
            if step % 50 == 0:  # a new gradient, pointing to a random non-physical point
                target = _random_theta(phys, rng, 5.0)
                g = np.linalg.solve(Gamma, theta - target)
            rate = -Gamma @ g
            h = 0.05 * eps.min() / max(np.abs(rate).max(), 1e-300)
            theta = theta + h * (phys.project_rate(theta, rate, Gamma) if project else rate)
            worst[project] = max(worst[project], _shortfalls(phys, theta).max())
        if project and phys.total_mass is not None:
            assert theta[phys._mass_pos].sum() == pytest.approx(phys.total_mass, rel=1e-12)
    assert worst[True] <= 0.05, worst
    assert worst[False] > max(worst[True], 0.0), worst


def test_project_rate_checks_gamma():
    phys = _set("paper_2dof", "all")
    theta, rate = phys.nominal, np.zeros(phys.size)
    with pytest.raises(GainError):
        phys.project_rate(theta, rate, -1.0)
    with pytest.raises(GainError):
        phys.project_rate(theta, rate, np.triu(np.ones((phys.size, phys.size))))
    with pytest.raises(ShapeError):
        phys.project_rate(theta, rate, np.eye(3))


# -- the natural law ----------------------------------------------------------------------------
def _hessian(phys: PhysicalSet, theta: np.ndarray) -> np.ndarray:
    """The Hessian of -log m - log det Sigma: 1/m^2 and tr(S^-1 A_i S^-1 A_j), A_i = dS/dtheta_i."""
    H = np.zeros((phys.size, phys.size))
    for p in phys._mass_pos:
        H[p, p] = 1.0 / theta[p] ** 2
    for p in phys._arm_pos:
        H[p, p] = 1.0 / theta[p] ** 2
    for row in range(phys._in_body.size):
        pos = phys._in_pos[phys._in_row == row]
        cols = phys._in_col[phys._in_row == row]
        S_inv = np.linalg.inv(phys.sigma(theta)[row])
        basis = [_sigma_of(np.eye(6)[c]) for c in cols]  # Sigma is linear in the entries
        for i, Ai in zip(pos, basis, strict=True):
            for j, Aj in zip(pos, basis, strict=True):
                H[i, j] = np.trace(S_inv @ Ai @ S_inv @ Aj)
    return H


@pytest.mark.parametrize(("robot", "kind"), CASES)
def test_natural_rate_is_the_inverse_hessian_gradient(robot, kind):
    phys = _set(robot, kind)
    rng = np.random.default_rng(5)
    for _ in range(5):
        theta = phys.project(_random_theta(phys, rng, 0.05))[0]  # H well conditioned
        g = rng.normal(size=phys.size)
        H = _hessian(phys, theta)
        got = natural_rate(phys, theta, g, 2.5)
        # H got = -2.5 g (a residual test: H is badly conditioned on the Panda's thin link 2)
        residual = np.abs(H @ got + 2.5 * g).max()
        assert residual <= 1e-10 * np.abs(H).max() * np.abs(got).max()
        if robot == "paper_2dof":
            np.testing.assert_allclose(got, -2.5 * np.linalg.solve(H, g), rtol=1e-7)


def test_hessian_matches_finite_differences_of_the_barrier():
    phys = _set("paper_2dof", "all")
    theta = phys.nominal

    def psi(t):
        return -np.log(t[phys._mass_pos]).sum() - np.linalg.slogdet(phys.sigma(t))[1].sum()

    H = _hessian(phys, theta)
    h = 1e-4 * np.abs(theta).max()
    for i in range(phys.size):
        for j in range(phys.size):
            e_i, e_j = np.eye(phys.size)[i] * h, np.eye(phys.size)[j] * h
            fd = (
                psi(theta + e_i + e_j)
                - psi(theta + e_i - e_j)
                - psi(theta - e_i + e_j)
                + psi(theta - e_i - e_j)
            ) / (4 * h * h)
            assert fd == pytest.approx(H[i, j], rel=1e-4, abs=1e-6 * np.abs(H).max())


@pytest.mark.parametrize(("robot", "kind"), CASES)
def test_natural_step_is_first_order_the_natural_rate(robot, kind):
    phys = _set(robot, kind)
    rng = np.random.default_rng(9)
    theta = phys.project(_random_theta(phys, rng, 0.05))[0]
    g = rng.normal(size=phys.size)
    rate = natural_rate(phys, theta, g, 1.0)
    errors = []
    for dt in (1e-5, 1e-6):
        step = (natural_step(phys, theta, g, 1.0, dt) - theta) / dt
        errors.append(np.abs(step - rate).max())
    assert errors[1] <= 1e-4 * np.abs(rate).max()
    assert errors[1] <= 0.2 * errors[0] + 1e-9 * np.abs(rate).max()  # second order in dt


@FUZZ
@given(
    case=case_index,
    seed=seeds,
    g_scale=st.sampled_from([1e-3, 1.0, 1e3, 1e8]),
    dt=st.sampled_from([0.0, 1e-3, 1.0, 1e3, 1e12]),
)
def test_natural_step_never_leaves_the_set(case, seed, g_scale, dt):
    phys = _set(*CASES[case])
    rng = np.random.default_rng(seed)
    theta = phys.project(_random_theta(phys, rng, 3.0))[0]
    for _ in range(3):
        g = g_scale * rng.normal(size=phys.size)
        theta = natural_step(phys, theta, g, 10.0 ** rng.uniform(-2, 2), dt)
        assert phys.contains(theta), phys.violation(theta)
        assert _physical(phys, theta)


def test_natural_step_with_masses_only_moves_only_the_masses():
    phys = _set("panda", "masses")
    rng = np.random.default_rng(2)
    theta = phys.nominal
    g = rng.normal(size=phys.size)
    nxt = natural_step(phys, theta, g, 2.0, 0.1)
    np.testing.assert_allclose(nxt, theta * np.exp(-2.0 * 0.1 * theta * g), rtol=1e-14)


def test_natural_law_refuses_partial_inertia_and_bad_gains():
    phys = _set("panda", "partial")
    with pytest.raises(ParameterError, match="all six inertia entries"):
        natural_rate(phys, phys.nominal, np.zeros(phys.size), 1.0)
    full = _set("panda", "all")
    g = np.zeros(full.size)
    with pytest.raises(GainError):
        natural_step(full, full.nominal, g, 0.0, 1.0)
    with pytest.raises(GainError):
        natural_step(full, full.nominal, g, 1.0, -1.0)
    bad = full.nominal.copy()
    bad[0] = -1.0
    with pytest.raises(ParameterError, match="project it first"):
        natural_step(full, bad, g, 1.0, 1.0)


# -- validation and exports ---------------------------------------------------------------------
def test_bad_construction_is_refused():
    model = _model("panda")
    everything = model.select("all")
    masses = model.select("masses")
    size = everything.size
    with pytest.raises(ParameterError, match="min_mass"):
        PhysicalSet(model, everything, min_mass=0.0)
    with pytest.raises(ParameterError, match="min_moment"):
        PhysicalSet(model, everything, min_moment=-1.0)
    with pytest.raises(ParameterError, match="min_moment must be below"):
        PhysicalSet(model, everything, min_moment=1.0)
    with pytest.raises(ParameterError, match="lower must be below upper"):
        PhysicalSet(model, everything, lower=np.ones(size), upper=np.ones(size))
    with pytest.raises(ShapeError):
        PhysicalSet(model, everything, lower=np.zeros(3))
    with pytest.raises(ParameterError, match="distinct"):
        PhysicalSet(model, [0, 0])
    with pytest.raises(ParameterError, match="total_mass"):
        PhysicalSet(model, everything, total_mass=-1.0)
    with pytest.raises(ParameterError, match="incompatible"):
        PhysicalSet.relative(model, masses, 0.1, total_mass=100.0)
    with pytest.raises(ParameterError, match="no mass is adapted"):
        PhysicalSet(model, model.select("inertias"), total_mass=10.0)
    with pytest.raises(ParameterError, match="nominal value"):
        PhysicalSet(model, model.select(["panda_link1.Ixx"]), upper=[0.1])
    with pytest.raises(GainError):
        PhysicalSet(model, everything, layer=0.0)
    with pytest.raises(ParameterError, match="fraction"):
        PhysicalSet.relative(model, everything, 1.5)


def test_public_names_are_exported():
    for name in ("PhysicalSet", "natural_rate", "natural_step"):
        assert name in adaptive_ctrl.__all__
        assert getattr(adaptive_ctrl, name) is not None


@settings(max_examples=60, deadline=None, derandomize=True)
@given(case=all_case_index, seed=seeds, rows=st.integers(1, 12), inside=st.integers(0, 12))
def test_first_outside_agrees_with_contains_row_by_row(case, seed, rows, inside) -> None:
    """The batched membership of a history is contains() on each row, in every kind of set."""
    phys = _set(*ALL_CASES[case])
    model = _model(ALL_CASES[case][0])
    nominal = model.true_parameters()[phys.adapted_index]
    rng = np.random.default_rng(seed)
    thetas = nominal * (1.0 + 0.5 * rng.standard_normal((rows, phys.size)))
    for k in range(min(inside, rows)):  # the first rows projected onto the set
        thetas[k] = phys.project(thetas[k])[0]
    expected = next((k for k, x in enumerate(thetas) if not phys.contains(x)), None)
    assert phys.first_outside(thetas) == expected
    with pytest.raises(ShapeError, match="one row of"):
        phys.first_outside(thetas[0])


def test_first_outside_finds_a_row_past_the_first_block() -> None:
    """A long history is checked in blocks; the index counts from the history's first row."""
    phys = _set("panda", "all")
    inside = phys.project(_model("panda").true_parameters()[phys.adapted_index])[0]
    thetas = np.tile(inside, (10_000, 1))
    assert phys.first_outside(thetas) is None
    thetas[5_000, 0] = -1.0  # a negative mass
    assert phys.first_outside(thetas) == 5_000
