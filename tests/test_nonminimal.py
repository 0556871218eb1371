"""The non-minimal model against Pinocchio's CRBA, RNEA and gravity, and finite differences."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from adaptive_ctrl.exceptions import ParameterError, ShapeError
from adaptive_ctrl.model.arm import load_arm
from adaptive_ctrl.model.nonminimal import BlockDiagonal, NonMinimalModel

ROBOTS = ["paper_2dof", "double_pendulum", "ur5", "panda", "kinova", "xarm7"]


@pytest.fixture(scope="module", params=ROBOTS + ["ur5+armature", "panda+armature"])
def case(request):
    name = request.param
    if name.endswith("+armature"):
        rng = np.random.default_rng(7)
        base = name.split("+")[0]
        arm = load_arm(base)
        arm = load_arm(base, armature=rng.uniform(0.05, 0.5, arm.n))
    else:
        arm = load_arm(name)
    return arm, NonMinimalModel(arm)


def _samples(arm, seed, count=3):
    rng = np.random.default_rng(seed)
    for _ in range(count):
        yield (
            arm.random_configuration(rng),
            rng.normal(size=arm.n),
            rng.normal(size=arm.n),
        )


def test_rotor_rows_follow_armature(case):
    """Rotor rows are present exactly when the arm has armature; dim = 6n (+ n)."""
    arm, model = case
    assert model.has_rotors == bool(np.any(arm.armature > 0))
    assert model.dim == 6 * arm.n + (arm.n if model.has_rotors else 0)
    assert model.jacobian(arm.neutral()).shape == (model.dim, arm.n)


def test_mass_matrix_equals_crba(case):
    """J^T M J (rotor inertia included) equals pin.crba."""
    arm, model = case
    theta = model.true_parameters()
    data = arm.model.createData()
    for q, _, _ in _samples(arm, 1):
        J = model.jacobian(q)
        expected = pin.crba(arm.model, data, arm.to_pinocchio(q))
        expected = np.triu(expected) + np.triu(expected, 1).T
        np.testing.assert_allclose(J.T @ model.inertia(theta).dot(J), expected, atol=1e-12)
        np.testing.assert_allclose(model.joint_mass_matrix(q), expected, atol=1e-12)


def test_gravity_equals_generalized_gravity(case):
    """J^T g equals pin.computeGeneralizedGravity."""
    arm, model = case
    theta = model.true_parameters()
    data = arm.model.createData()
    for q, _, _ in _samples(arm, 2):
        expected = pin.computeGeneralizedGravity(arm.model, data, arm.to_pinocchio(q))
        got = model.jacobian(q).T @ model.gravity_vector(theta)
        np.testing.assert_allclose(got, expected, atol=1e-12)


def test_inverse_dynamics_equals_rnea(case):
    """J^T (M (J a + J_dot q_dot) + c(v) + g) equals pin.rnea(q, q_dot, a)."""
    arm, model = case
    theta = model.true_parameters()
    data = arm.model.createData()
    M = model.inertia(theta)
    for q, q_dot, a in _samples(arm, 3):
        J, J_dot = model.kinematics(q, q_dot)
        v = J @ q_dot
        f = M.dot(J @ a + J_dot @ q_dot) + model.gyroscopic(theta, v) + model.gravity_vector(theta)
        expected = pin.rnea(arm.model, data, arm.to_pinocchio(q), q_dot, a)
        np.testing.assert_allclose(J.T @ f, expected, atol=1e-11)


def test_jacobian_derivative_matches_central_differences(case):
    """J_dot(q, x) equals the central difference of J along x, and is linear in x."""
    arm, model = case
    h = 1e-6
    for q, x, y in _samples(arm, 4):
        fd = (model.jacobian(q + h * x) - model.jacobian(q - h * x)) / (2 * h)
        np.testing.assert_allclose(model.jacobian_derivative(q, x), fd, atol=1e-8)
        combo = model.jacobian_derivative(q, 2.0 * x - 3.0 * y)
        lin = 2.0 * model.jacobian_derivative(q, x) - 3.0 * model.jacobian_derivative(q, y)
        np.testing.assert_allclose(combo, lin, atol=1e-12)
        J, J_dot = model.kinematics(q, x)
        np.testing.assert_allclose(J, model.jacobian(q), atol=0)
        np.testing.assert_allclose(J_dot, model.jacobian_derivative(q, x), atol=0)


def test_second_order_piece_matches_mixed_differences(case):
    """[d/dq (J_dot(q, x) w)] q_dot equals a mixed second difference of J (independent of J_dot)."""
    arm, model = case
    h = 1e-4
    jac = model.jacobian
    for q, q_dot, x in _samples(arm, 5):
        w = np.random.default_rng(11).normal(size=arm.n)
        got = model.second_order(q, q_dot, x, w)
        a, b = h * q_dot, h * x
        mixed = (
            (jac(q + a + b) - jac(q + a - b) - jac(q - a + b) + jac(q - a - b)) @ w / (4 * h * h)
        )
        scale = max(np.abs(mixed).max(), 1e-3)
        np.testing.assert_allclose(got, mixed, atol=1e-6 * scale)


def test_regressor_identity(case):
    """Y(a) theta equals M(theta) a + g(theta) for random theta and a."""
    arm, model = case
    rng = np.random.default_rng(6)
    for _ in range(3):
        theta = model.true_parameters() * rng.uniform(0.5, 1.5, model.n_parameters)
        a = rng.normal(size=model.dim)
        expected = model.inertia(theta).dot(a) + model.gravity_vector(theta)
        np.testing.assert_allclose(model.regressor(a) @ theta, expected, atol=1e-12)
        np.testing.assert_allclose(model.mass_matrix(theta) @ a, model.inertia(theta).dot(a))


def test_gyroscopic_regressor_identity(case):
    """Y_c(v, v_r) theta equals C(v) v_r, and C(v) v_r is skew in v_r (v_r^T C(v) v_r = 0)."""
    arm, model = case
    rng = np.random.default_rng(8)
    theta = model.true_parameters()
    v, v_r = rng.normal(size=model.dim), rng.normal(size=model.dim)
    np.testing.assert_allclose(
        model.gyroscopic_regressor(v, v_r) @ theta, model.gyroscopic(theta, v, v_r), atol=1e-12
    )
    np.testing.assert_allclose(
        model.gyroscopic_regressor(v) @ theta, model.gyroscopic(theta, v), atol=1e-12
    )
    assert abs(v_r @ model.gyroscopic(theta, v, v_r)) < 1e-12 * (1 + np.abs(v_r).max() ** 3)


def test_pseudo_inverse_is_left_inverse(case):
    """J+ J = I and J+ equals the SVD pseudo-inverse (J has full column rank)."""
    arm, model = case
    for q, _, _ in _samples(arm, 9, count=2):
        J = model.jacobian(q)
        Jp = model.pseudo_inverse(J)
        np.testing.assert_allclose(Jp @ J, np.eye(arm.n), atol=1e-10)
        np.testing.assert_allclose(Jp, np.linalg.pinv(J), atol=1e-9)


def test_pinocchio_model_with_parameters(case):
    """pinocchio_model(theta) has the CRBA that J^T M(theta) J predicts."""
    arm, model = case
    rng = np.random.default_rng(10)
    theta = model.true_parameters() * rng.uniform(0.8, 1.2, model.n_parameters)
    # Keep inertia tensors physical: scale each body's 6 entries together.
    for i in range(arm.n):
        theta[7 * i + 1 : 7 * i + 7] = model.true_parameters()[7 * i + 1 : 7 * i + 7] * 1.1
    pm = model.pinocchio_model(theta)
    q = arm.random_configuration(rng)
    M = pin.crba(pm, pm.createData(), arm.to_pinocchio(q))
    M = np.triu(M) + np.triu(M, 1).T
    np.testing.assert_allclose(model.joint_mass_matrix(q, theta), M, atol=1e-12)


def test_paper_jacobian_is_eq45():
    """For the paper's arm, J(q)^T equals eq. (45) entry by entry."""
    model = NonMinimalModel(load_arm("paper_2dof"))
    l1, lc1, lc2 = 0.45, 0.091, 0.048
    for q1, q2 in np.random.default_rng(0).uniform(-np.pi, np.pi, (5, 2)):
        c1, s1, c12, s12 = np.cos(q1), np.sin(q1), np.cos(q1 + q2), np.sin(q1 + q2)
        eq45 = np.array(
            [
                [
                    lc1 * c1,
                    lc1 * s1,
                    0,
                    l1 * c1 + lc2 * c12,
                    l1 * s1 + lc2 * s12,
                    0,
                    0,
                    0,
                    1,
                    0,
                    0,
                    1,
                ],
                [0, 0, 0, lc2 * c12, lc2 * s12, 0, 0, 0, 0, 0, 0, 1],
            ]
        )
        np.testing.assert_allclose(model.jacobian(np.array([q1, q2])).T, eq45, atol=1e-15)


def test_paper_mass_matrix_is_textbook():
    """For the paper's arm, J^T M J equals the textbook 2-link planar mass matrix."""
    model = NonMinimalModel(load_arm("paper_2dof"))
    m1 = m2 = 1.0
    l1, lc1, lc2, Iz = 0.45, 0.091, 0.048, 0.05
    for q in np.random.default_rng(1).uniform(-np.pi, np.pi, (5, 2)):
        c2 = np.cos(q[1])
        m11 = m1 * lc1**2 + Iz + m2 * (l1**2 + lc2**2 + 2 * l1 * lc2 * c2) + Iz
        m12 = m2 * (lc2**2 + l1 * lc2 * c2) + Iz
        m22 = m2 * lc2**2 + Iz
        np.testing.assert_allclose(model.joint_mass_matrix(q), [[m11, m12], [m12, m22]], atol=1e-15)


def test_paper_gravity_is_eq50():
    """For the paper's arm, g = [0, 9.81 m1, 0, 0, 9.81 m2, 0, 0 ...] (eq. (50))."""
    model = NonMinimalModel(load_arm("paper_2dof"))
    expected = np.zeros(12)
    expected[1] = expected[4] = 9.81
    np.testing.assert_allclose(model.gravity_vector(model.true_parameters()), expected)


def test_parameter_layout_and_selection():
    """7 parameters per body, named '<link>.<field>'; 'masses' selects the paper's theta."""
    model = NonMinimalModel(load_arm("paper_2dof"))
    assert model.parameter_names[:7] == (
        "link1.mass",
        "link1.Ixx",
        "link1.Ixy",
        "link1.Ixz",
        "link1.Iyy",
        "link1.Iyz",
        "link1.Izz",
    )
    masses = model.select("masses")
    np.testing.assert_array_equal(masses, [0, 7])
    np.testing.assert_allclose(model.true_parameters()[masses], [1.0, 1.0])
    np.testing.assert_allclose(model.true_parameters()[:7], [1, 0.5, 0, 0, 0.5, 0, 0.05])
    np.testing.assert_array_equal(model.select(["link2.Izz", "link1.mass"]), [0, 13])
    assert len(model.select("all")) == 14
    with pytest.raises(ParameterError, match="unknown parameter names \\['link3.mass'\\]"):
        model.select(["link3.mass"])
    with pytest.raises(ParameterError, match="unknown parameter subset 'mass'"):
        model.select("mass")
    with pytest.raises(ShapeError, match="14 parameters"):
        model.mass_matrix(np.ones(3))


def test_armature_parameters_are_named():
    """With armature, each joint adds a '<joint>.armature' parameter read from the model."""
    arm = load_arm("ur5", armature=0.3)
    model = NonMinimalModel(arm)
    idx = model.select("armature")
    assert [model.parameter_names[i] for i in idx][0] == "shoulder_pan_joint.armature"
    np.testing.assert_allclose(model.true_parameters()[idx], 0.3)


def test_block_diagonal_operations():
    """BlockDiagonal products, solves and inverse agree with the dense matrix."""
    rng = np.random.default_rng(3)
    A = rng.normal(size=(4, 3, 3))
    blocks = A @ np.swapaxes(A, 1, 2) + np.eye(3)
    M = BlockDiagonal(blocks, rng.uniform(1, 2, 2))
    dense = M.dense()
    x = rng.normal(size=14)
    np.testing.assert_allclose(M.dot(x), dense @ x)
    np.testing.assert_allclose(M.solve(x), np.linalg.solve(dense, x))
    np.testing.assert_allclose(M.inverse().dense(), np.linalg.inv(dense), atol=1e-12)
    X = rng.normal(size=(14, 3))
    np.testing.assert_allclose(M.dot(X), dense @ X)
    assert BlockDiagonal.from_dense(dense, 4) is not None
    dense[0, 5] = 1.0
    assert BlockDiagonal.from_dense(dense, 4) is None
    assert M.min_eigenvalue() == pytest.approx(np.linalg.eigvalsh(M.dense()).min())


def _frame_oracle(arm, q, x):
    """J and J_dot from Pinocchio's frame Jacobians at each CoM (LWA linear, LOCAL angular)."""
    model = pin.Model(arm.model)
    frames = []
    for j in range(1, model.njoints):
        placement = pin.SE3(np.eye(3), np.array(model.inertias[j].lever))
        frames.append(model.addFrame(pin.Frame(f"com{j}", j, 0, placement, pin.FrameType.OP_FRAME)))
    data = model.createData()
    pin.computeJointJacobiansTimeVariation(model, data, arm.to_pinocchio(q), x)
    pin.updateFramePlacements(model, data)
    lwa, local = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED, pin.ReferenceFrame.LOCAL
    jac, jdot = pin.getFrameJacobian, pin.getFrameJacobianTimeVariation
    J = np.vstack(
        [jac(model, data, f, lwa)[:3] for f in frames]
        + [jac(model, data, f, local)[3:] for f in frames]
    )
    Jd = np.vstack(
        [jdot(model, data, f, lwa)[:3] for f in frames]
        + [jdot(model, data, f, local)[3:] for f in frames]
    )
    return J, Jd


def test_jacobian_matches_frame_jacobians(case):
    """J and J_dot equal Pinocchio's CoM frame Jacobians and their time variations."""
    arm, model = case
    n = arm.n
    for q, x, _ in _samples(arm, 12):
        J_ref, Jd_ref = _frame_oracle(arm, q, x)
        J, Jd = model.kinematics(q, x)
        np.testing.assert_allclose(J[: 6 * n], J_ref, atol=1e-13)
        np.testing.assert_allclose(Jd[: 6 * n], Jd_ref, atol=1e-12)
        if model.has_rotors:
            np.testing.assert_array_equal(J[6 * n :], np.eye(n))
            np.testing.assert_array_equal(Jd[6 * n :], 0.0)


def test_jacobian_derivatives_and_gradient(case):
    """jacobian_derivatives equals jacobian_derivative per x; T = dJ/dq gives T x and FD of J."""
    arm, model = case
    rng = np.random.default_rng(13)
    q = arm.random_configuration(rng)
    xs = [rng.normal(size=arm.n) for _ in range(3)]
    many = model.jacobian_derivatives(q, xs)
    assert len(many) == 3 and model.jacobian_derivatives(q, []) == []
    for x, Jd in zip(xs, many, strict=True):
        np.testing.assert_array_equal(Jd, model.jacobian_derivative(q, x))
    T = model.jacobian_gradient(q)
    assert T.shape == (model.dim, arm.n, arm.n)
    for x, Jd in zip(xs, many, strict=True):
        np.testing.assert_allclose(T @ x, Jd, atol=1e-12)
    h = 1e-6
    for k in range(arm.n):
        e = np.zeros(arm.n)
        e[k] = h
        fd = (model.jacobian(q + e) - model.jacobian(q - e)) / (2 * h)
        np.testing.assert_allclose(T[:, :, k], fd, atol=1e-8)


def test_results_do_not_depend_on_call_history(case):
    """Values are by configuration, not by call order; returned arrays are independent copies."""
    arm, model = case
    rng = np.random.default_rng(14)
    q1, q2 = arm.random_configuration(rng), arm.random_configuration(rng)
    x, w = rng.normal(size=arm.n), rng.normal(size=arm.n)
    J1, Jd1 = model.kinematics(q1, x)
    s1 = model.second_order(q1, x, w, x)
    model.kinematics(q2, w)
    J1[:] = 0.0  # must not touch the model's state
    q = q1.copy()
    model.jacobian(q)
    q[:] = q2  # same array, new values
    np.testing.assert_array_equal(model.jacobian(q), model.jacobian(q2))
    J1b, Jd1b = model.kinematics(q1, x)
    np.testing.assert_array_equal(Jd1b, Jd1)
    np.testing.assert_array_equal(J1b, _fresh_jacobian(arm, q1))
    np.testing.assert_array_equal(model.second_order(q1, x, w, x), s1)


def _fresh_jacobian(arm, q):
    return NonMinimalModel(arm).jacobian(q)


def test_second_order_is_exact_and_bilinear(case):
    """The second-order piece is linear in w, and in x, and symmetric in (q_dot, x)."""
    arm, model = case
    rng = np.random.default_rng(15)
    q = arm.random_configuration(rng)
    y, x, x2, w, w2 = (rng.normal(size=arm.n) for _ in range(5))
    s = model.second_order
    scale = 1 + np.abs(s(q, y, x, w)).max()
    np.testing.assert_allclose(
        s(q, y, x, 2 * w - w2), 2 * s(q, y, x, w) - s(q, y, x, w2), atol=1e-12 * scale
    )
    np.testing.assert_allclose(
        s(q, y, 3 * x + x2, w), 3 * s(q, y, x, w) + s(q, y, x2, w), atol=1e-12 * scale
    )
    # d^2 J / dq_k dq_l is symmetric in (k, l).
    np.testing.assert_allclose(s(q, y, x, w), s(q, x, y, w), atol=1e-12 * scale)
    np.testing.assert_array_equal(s(q, np.zeros(arm.n), x, w), 0.0)


def test_block_diagonal_congruence_solve_and_errors():
    """J^T M J, matrix right-hand sides and singular blocks."""
    rng = np.random.default_rng(16)
    for tail in (rng.uniform(1, 2, 3), np.zeros(0)):
        A = rng.normal(size=(5, 3, 3))
        M = BlockDiagonal(A, tail)
        dense = M.dense()
        J = rng.normal(size=(M.size, 4))
        np.testing.assert_allclose(M.congruence(J), J.T @ dense @ J, atol=1e-12)
        B = rng.normal(size=(M.size, 2))
        np.testing.assert_allclose(M.solve(B), np.linalg.solve(dense, B), atol=1e-10)
        np.testing.assert_allclose(M.dot(B), dense @ B, atol=1e-12)
        b = rng.normal(size=M.size)
        np.testing.assert_allclose(M.solve(b), np.linalg.solve(dense, b), atol=1e-10)
        np.testing.assert_allclose(M.dot(b), dense @ b, atol=1e-12)
    singular = np.array(A)
    singular[2] = np.outer([1.0, 2.0, 3.0], [0.5, -1.0, 2.0])
    with pytest.raises(np.linalg.LinAlgError):
        BlockDiagonal(singular, np.ones(1)).solve(np.ones(16))
    with pytest.raises(np.linalg.LinAlgError):
        BlockDiagonal(A, np.array([1.0, 0.0])).solve(np.ones(17))
    with pytest.raises(np.linalg.LinAlgError):
        BlockDiagonal(singular, np.ones(1)).inverse()


def test_model_joint_mass_matrix_with_rotor_rows():
    """joint_mass_matrix adds the armature through the rotor rows."""
    arm = load_arm("ur5", armature=0.2)
    model = NonMinimalModel(arm)
    q = arm.random_configuration(np.random.default_rng(17))
    M = pin.crba(arm.model, arm.model.createData(), arm.to_pinocchio(q))
    np.testing.assert_allclose(model.joint_mass_matrix(q), np.triu(M) + np.triu(M, 1).T, atol=1e-12)


_TREE_URDF = """<?xml version="1.0"?>
<robot name="tree">
  <link name="base"/>
  {links}
  <joint name="j1" type="revolute"><parent link="base"/><child link="l1"/>
    <origin xyz="0.1 0 0.2" rpy="0.3 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-2" upper="2" effort="1" velocity="1"/></joint>
  <joint name="j2" type="prismatic"><parent link="l1"/><child link="l2"/>
    <origin xyz="0 0.3 0" rpy="0 0.4 0.1"/><axis xyz="0.6 0 0.8"/>
    <limit lower="-0.5" upper="0.5" effort="1" velocity="1"/></joint>
  <joint name="j3" type="revolute"><parent link="l2"/><child link="l3"/>
    <origin xyz="0.2 0 0.1" rpy="0 0 0.7"/><axis xyz="1 2 2"/>
    <limit lower="-2" upper="2" effort="1" velocity="1"/></joint>
  <joint name="j4" type="continuous"><parent link="l1"/><child link="l4"/>
    <origin xyz="-0.2 0.1 0.3" rpy="0.5 -0.2 0"/><axis xyz="0 1 0"/></joint>
  <joint name="j5" type="revolute"><parent link="l4"/><child link="l5"/>
    <origin xyz="0 0 0.25"/><axis xyz="0.3 -0.4 0.866"/>
    <limit lower="-2" upper="2" effort="1" velocity="1"/></joint>
</robot>"""

_TREE_LINK = """<link name="{name}"><inertial><origin xyz="{c}" rpy="0.2 0.1 -0.3"/>
    <mass value="{m}"/><inertia ixx="0.05" ixy="0.001" ixz="-0.002" iyy="0.04" iyz="0.003"
    izz="0.03"/></inertial></link>"""


def test_branching_tree_prismatic_unaligned_continuous(tmp_path):
    """A tree (two branches), a prismatic joint, unaligned axes and a continuous joint."""
    links = "\n  ".join(
        _TREE_LINK.format(name=f"l{i}", c=c, m=m)
        for i, (c, m) in enumerate(
            [
                ("0.1 0 0.05", 1.0),
                ("0 0.1 0.2", 0.8),
                ("0.05 0.05 0", 0.6),
                ("0 0 0.1", 0.7),
                ("0.1 -0.1 0", 0.5),
            ],
            start=1,
        )
    )
    path = tmp_path / "tree.urdf"
    path.write_text(_TREE_URDF.format(links=links))
    arm = load_arm(path, armature=[0.1, 0.0, 0.2, 0.3, 0.1])
    assert arm.model.nq == arm.n + 1  # the continuous joint
    model = NonMinimalModel(arm)
    theta = model.true_parameters()
    M, g = model.inertia(theta), model.gravity_vector(theta)
    data = arm.model.createData()
    rng = np.random.default_rng(18)
    for _ in range(3):
        q, qd, a = arm.random_configuration(rng), rng.normal(size=arm.n), rng.normal(size=arm.n)
        q_pin = arm.to_pinocchio(q)
        J, Jd = model.kinematics(q, qd)
        crba = pin.crba(arm.model, data, q_pin)
        np.testing.assert_allclose(M.congruence(J), np.triu(crba) + np.triu(crba, 1).T, atol=1e-12)
        f = M.dot(J @ a + Jd @ qd) + model.gyroscopic(theta, J @ qd) + g
        np.testing.assert_allclose(J.T @ f, pin.rnea(arm.model, data, q_pin, qd, a), atol=1e-11)
        J_ref, Jd_ref = _frame_oracle(arm, q, qd)
        np.testing.assert_allclose(J[: 6 * arm.n], J_ref, atol=1e-13)
        np.testing.assert_allclose(Jd[: 6 * arm.n], Jd_ref, atol=1e-12)
        h = 1e-4
        x, w = rng.normal(size=arm.n), rng.normal(size=arm.n)
        jac = model.jacobian
        u, v = h * qd, h * x
        mixed = (
            (jac(q + u + v) - jac(q + u - v) - jac(q - u + v) + jac(q - u - v)) @ w / (4 * h * h)
        )
        np.testing.assert_allclose(
            model.second_order(q, qd, x, w), mixed, atol=1e-6 * max(np.abs(mixed).max(), 1e-3)
        )


def test_pickle_round_trip():
    """A pickled model (e.g. sent to a worker) computes the same J, J_dot and second order."""
    import copy
    import pickle

    arm = load_arm("panda", armature=0.1)
    model = NonMinimalModel(arm)
    rng = np.random.default_rng(19)
    q, x, w = arm.random_configuration(rng), rng.normal(size=arm.n), rng.normal(size=arm.n)
    model.kinematics(q, x)
    for other in (pickle.loads(pickle.dumps(model)), copy.deepcopy(model)):
        assert other.has_rotors and other.dim == model.dim
        for a, b in zip(other.kinematics(q, x), model.kinematics(q, x), strict=True):
            np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(
            other.second_order(q, x, w, x), model.second_order(q, x, w, x)
        )


@pytest.mark.parametrize(
    ("method", "bad", "message"),
    [
        ("jacobian", "q", r"q has shape \(3,\); .* needs shape \(2,\): 2 entries, one per joint"),
        ("jacobian_derivative", "q", r"q has shape \(3,\); .* needs shape \(2,\)"),
        ("jacobian_derivative", "x", r"x \(the velocity argument of J_dot\) has shape \(3,\)"),
        ("gravity_vector", "theta", r"theta has shape \(13,\); .* 14 parameters \(7 per body\)"),
        ("regressor", "a", r"a has shape \(5,\); .* needs shape \(12,\): 12 stacked entries"),
        ("jacobian", "text", r"q has entries that are not numbers"),
    ],
)
def test_model_methods_refuse_vectors_of_the_wrong_size(method, bad, message):
    """Each method names the argument, its shape and the shape it needs, as mass_matrix does."""
    model = NonMinimalModel(load_arm("paper_2dof"))
    theta = model.true_parameters()
    args = {
        "jacobian": {"q": (np.zeros(3),), "text": ("ab",)},
        "jacobian_derivative": {"q": (np.zeros(3), np.zeros(2)), "x": (np.zeros(2), np.zeros(3))},
        "gravity_vector": {"theta": (theta[:-1],)},
        "regressor": {"a": (np.zeros(5),)},
    }[method][bad]
    with pytest.raises(ShapeError, match=message):
        getattr(model, method)(*args)
