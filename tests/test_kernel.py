"""The compiled step of controllers (a) and (b) against its oracle, the numpy implementation.

At random states (plant and controller) and random references, on every test arm and for every
option the kernel covers, the two give the same u, the same next state (digital form), the same
state derivative (continuous form) and the same signals, to 1e-12 relative (norm-wise). Options
the kernel does not cover fall back to numpy under ``kernel="auto"`` and are refused under
``kernel="numba"``.
"""

from __future__ import annotations

import itertools
import os

import numpy as np
import pytest

from adaptive_ctrl.control.backstepping import (
    ObserverBacksteppingController,
    TorqueSensingBacksteppingController,
)
from adaptive_ctrl.control.base import Measurement, Reference
from adaptive_ctrl.control.gains import BacksteppingGains
from adaptive_ctrl.exceptions import GainError
from adaptive_ctrl.model.actuators import Actuator
from adaptive_ctrl.model.arm import load_arm
from adaptive_ctrl.model.nonminimal import NonMinimalModel
from adaptive_ctrl.sim.simulator import simulate
from adaptive_ctrl.sim.trajectories import PaperTrajectory

pytest.importorskip("numba")

TOL = 1e-12
ARMS = ("paper_2dof", "double_pendulum", "ur3", "ur5", "panda", "kinova", "xarm7")
OPTIONS = [
    {},
    {"observer": "paper"},
    {"friction": "adapt"},
    {"friction": "none", "adapted": "all", "gyroscopic": True},
    {"observer": "paper", "friction": "adapt", "gyroscopic": True, "adapted": "all"},
    {"rho_velocity": "measured"},
    {"discretization": "euler", "observer": "paper"},
    {"discretization": "euler"},
    {"disturbance": 3.0},
    {"disturbance": 3.0, "observer": "paper", "friction": "adapt", "adapted": "all"},
    {"torque_coupling": 10.0},  # Z below 1 on every joint of these arms
    {"torque_coupling": 10.0, "observer": "paper", "adapted": "all", "gyroscopic": True},
]
CLASSES = (ObserverBacksteppingController, TorqueSensingBacksteppingController)


@pytest.fixture(scope="module", params=ARMS)
def setup(request):
    arm = load_arm(request.param)
    return arm, NonMinimalModel(arm)


def _relative(a, b):
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    scale = max(np.linalg.norm(b), 1e-300)
    return np.linalg.norm(a - b) / scale


def _pair(cls, model, actuator, **options):
    nominal = model.true_parameters() * 1.2
    rule = {
        name: options.pop(name) for name in ("disturbance", "torque_coupling") if name in options
    }
    if rule:  # the rule's gains with the disturbance estimate or a weight of z1
        options["gains"] = BacksteppingGains.for_arm(
            model, actuator, theta_nominal=nominal, adapted=options.get("adapted", "masses"), **rule
        )
    make = {
        kernel: cls(model, actuator, theta_nominal=nominal, kernel=kernel, **options)
        for kernel in ("numba", "numpy")
    }
    return make["numba"], make["numpy"]


def _random_sample(arm, controller, rng):
    """A random plant measurement, reference and controller state near the nominal estimates."""
    n = arm.n
    q = arm.random_configuration(rng)
    meas = Measurement(q, rng.normal(size=n), 5.0 * rng.normal(size=n))
    ref = Reference(*(rng.normal(size=n) for _ in range(4)))
    controller.reset(0.0, meas, ref)
    x = controller.state.copy()
    # Perturb every part relatively (inertias of light wrists are 1e-4 kg m^2).
    x *= 1.0 + 0.1 * rng.normal(size=x.size)
    x += 0.05 * rng.normal(size=x.size) * (np.abs(x) < 1e-9)
    if "theta_f_hat" in controller.state_names:
        part = controller._layout["theta_f_hat"]
        x[part] = np.abs(x[part]) + 0.01 * rng.random(part.stop - part.start)
    return meas, ref, x


@pytest.mark.parametrize(("cls", "options"), list(itertools.product(CLASSES, OPTIONS)))
def test_kernel_matches_numpy(setup, cls, options):
    """u, the next state, x_c_dot and every signal agree with the numpy step to 1e-12."""
    arm, model = setup
    rng = np.random.default_rng(abs(hash((arm.name, cls.__name__, str(options)))) % 2**32)
    n = arm.n
    if options.get("friction") == "adapt":  # a drift h = h_0 + H_v q_dot, no input limit
        actuator = Actuator(
            -30.0 * np.eye(n), 50.0 * np.eye(n), np.full(n, 0.5), h_velocity=np.full(n, 0.2)
        )
    else:
        actuator = Actuator.torque_source(n, 20 * np.pi, u_max=50.0)
    compiled, oracle = _pair(cls, model, actuator, **dict(options))
    assert compiled.kernel == "numba" and oracle.kernel == "numpy"
    for _ in range(3):
        meas, ref, x = _random_sample(arm, oracle, rng)
        for c in (compiled, oracle):
            c.reset(0.0, meas, ref)
            c.state = x.copy()
        u_c = compiled.step(0.0, meas, ref, 1e-3)
        u_o = oracle.step(0.0, meas, ref, 1e-3)
        assert _relative(u_c, u_o) < TOL
        assert _relative(compiled.state, oracle.state) < TOL
        signals_c, signals_o = compiled.signals, oracle.signals
        assert set(signals_c) == set(signals_o)
        for name, value in signals_o.items():
            assert _relative(signals_c[name], value) < TOL, name
        u_c, x_dot_c = compiled.evaluate(0.0, x, meas, ref)
        u_o, x_dot_o = oracle.evaluate(0.0, x, meas, ref)
        assert _relative(u_c, u_o) < TOL
        assert _relative(x_dot_c, x_dot_o) < TOL


@pytest.mark.parametrize("name", ["paper_2dof", "panda"])
def test_compiled_run_equals_the_numpy_run(name):
    """A closed-loop run with the compiled step logs the same run as the numpy step."""
    arm = load_arm(name)
    model = NonMinimalModel(arm)
    actuator = Actuator.paper(arm.n)
    runs = {}
    for kernel in ("numba", "numpy"):
        if name == "paper_2dof":
            gains = BacksteppingGains.paper()
            controller = ObserverBacksteppingController(
                model, actuator, gains, observer="paper", friction="none", kernel=kernel
            )
        else:
            controller = ObserverBacksteppingController(
                model, actuator, theta_nominal=1.2 * model.true_parameters(), kernel=kernel
            )
        trajectory = PaperTrajectory() if name == "paper_2dof" else None
        if trajectory is None:
            from adaptive_ctrl.sim.trajectories import Sinusoids

            trajectory = Sinusoids(arm.neutral() + 0.2, 0.2, 0.25)
        runs[kernel] = simulate(arm, actuator, controller, trajectory, duration=0.3)
    a, b = runs["numba"], runs["numpy"]
    assert np.max(np.abs(a.q - b.q)) < 1e-10
    assert set(a.signals) == set(b.signals)
    for key in b.signals:
        assert np.allclose(a.signals[key], b.signals[key], rtol=1e-8, atol=1e-10), key


def test_signals_are_copies_the_next_step_does_not_change():
    """controller.signals read after a step keep their values after the next step."""
    arm = load_arm("paper_2dof")
    model = NonMinimalModel(arm)
    c = ObserverBacksteppingController(model, Actuator.paper(2), kernel="numba")
    meas = Measurement(np.array([0.1, 0.2]), np.array([0.3, -0.1]))
    ref = Reference(*(np.full(2, 0.1 * k) for k in range(4)))
    c.reset(0.0, meas, ref)
    c.step(0.0, meas, ref, 1e-3)
    first = c.signals
    kept = {k: v.copy() for k, v in first.items()}
    c.step(1e-3, Measurement(np.array([0.5, 0.6]), np.zeros(2)), ref, 1e-3)
    for key, value in kept.items():
        np.testing.assert_array_equal(first[key], value)
    assert not np.array_equal(c.signals["e_q"], kept["e_q"])


@pytest.mark.parametrize("kernel", ["numba", "numpy"])
def test_a_state_kept_by_reference_is_never_overwritten(kernel):
    """controller.state after a step keeps its values through later steps, as with numpy."""
    arm = load_arm("paper_2dof")
    c = ObserverBacksteppingController(NonMinimalModel(arm), Actuator.paper(2), kernel=kernel)
    ref = Reference(*(np.full(2, 0.1 * k) for k in range(4)))
    c.reset(0.0, Measurement(np.array([0.1, 0.2]), np.array([0.3, -0.1])), ref)
    kept = []
    for k in range(4):
        c.step(k * 1e-3, Measurement(np.array([0.1 + k, 0.2]), np.array([0.3, -0.1])), ref, 1e-3)
        kept.append((c.state, c.state.copy()))
    for state, values in kept:
        np.testing.assert_array_equal(state, values)
    assert len({id(state) for state, _ in kept}) == 4
    assert not np.array_equal(kept[0][1], kept[2][1])


def test_uncovered_options_fall_back_or_are_refused():
    """Auto runs numpy where the kernel does not apply; numba says why it cannot."""
    arm = load_arm("paper_2dof")
    model = NonMinimalModel(arm)
    callable_D = Actuator(-20 * np.pi * np.eye(2), lambda q, q_dot, t: 100.0 * np.eye(2))
    auto = ObserverBacksteppingController(model, callable_D)
    assert auto.kernel == "numpy"
    with pytest.raises(GainError, match="callable actuator input matrix"):
        ObserverBacksteppingController(model, callable_D, kernel="numba")
    dense = BacksteppingGains.paper()
    K_s = np.eye(12) * 2.0
    K_s[0, 5] = K_s[5, 0] = 0.1  # couples two bodies: not in M's block layout
    dense = BacksteppingGains(**{**dense.__dict__, "K_s": K_s})
    with pytest.raises(GainError, match="dense K_s"):
        ObserverBacksteppingController(model, Actuator.paper(2), dense, kernel="numba")
    with pytest.raises(GainError, match="kernel must be one of"):
        ObserverBacksteppingController(model, Actuator.paper(2), kernel="fortran")


def test_kernel_module_works_without_a_writable_cache_folder(tmp_path):
    """With no cache location numba can write to, the kernel compiles in memory and still runs.

    numba looks next to the source, then in the user's cache folder; every locator is made to
    fail here (as on a read-only install whose user has no writable home).
    """
    script = tmp_path / "no_cache.py"
    script.write_text(
        "import numpy as np\n"
        "import numba.core.caching as caching\n"
        "for cls in caching.CacheImpl._locator_classes:\n"
        "    cls.from_function = classmethod(lambda cls, function, source: None)\n"
        "from adaptive_ctrl.control import _kernel\n"
        "from adaptive_ctrl.sim import _rk4_kernel\n"
        "assert type(_kernel.parameter_size._cache).__name__ == 'NullCache'\n"
        "n = 2\n"
        "ints = np.zeros(_kernel.H_LEN, dtype=np.int64)\n"
        "ints[_kernel.H_N], ints[_kernel.H_DIM], ints[_kernel.H_NPAR] = n, 6 * n, 7 * n\n"
        "size = _kernel.parameter_size(np.zeros(200), np.zeros((12, 4, 4)), np.zeros((8, 3, 3)),"
        " ints, np.zeros((2, n, n), dtype=np.int64))\n"
        "assert size == 3 + 7 * n + 5 * n + 1 + n, size\n"
        "_rk4_kernel.warm()\n"
        "print('ok')\n"
    )
    import subprocess
    import sys

    done = subprocess.run(
        [sys.executable, str(script)], capture_output=True, text=True, timeout=600
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "ok"


def test_cache_folder_is_named_and_warmup_returns():
    """warmup() compiles or loads the kernel; cache_folder() says where numba keeps it."""
    from adaptive_ctrl.control import compiled

    assert compiled.warmup(quiet=True) >= 0.0
    folder = compiled.cache_folder()
    assert folder.startswith("memory") or os.path.isdir(folder)


def test_first_use_says_it_compiles_and_later_uses_stay_quiet(monkeypatch, capsys, tmp_path):
    """One line before a compilation and one with its time after, once per process.

    Nothing is printed when the kernel loads from numba's cache.
    """
    from types import SimpleNamespace

    from adaptive_ctrl.control import compiled

    def dispatcher(index, misses):
        cache_file = SimpleNamespace(_index_path=str(index))
        return SimpleNamespace(
            _cache=SimpleNamespace(_cache_file=cache_file),
            stats=SimpleNamespace(cache_misses={"sig": misses}),
        )

    monkeypatch.setattr(compiled, "_ANNOUNCED", False)
    monkeypatch.setattr(compiled, "cache_folder", lambda: str(tmp_path))
    assert compiled._compile_notice(dispatcher(tmp_path / "none.nbi", 1), lambda: 7, False) == 7
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 2
    assert err[0].startswith("adaptive_ctrl: compiling the controller kernel")
    assert err[1].startswith("adaptive_ctrl: controller kernel compiled in ")
    assert str(tmp_path) in err[1]
    compiled._compile_notice(dispatcher(tmp_path / "none.nbi", 1), lambda: 7, False)
    assert capsys.readouterr().err == ""  # announced once per process
    monkeypatch.setattr(compiled, "_ANNOUNCED", False)
    index = tmp_path / "kernel.nbi"
    index.write_text("")
    compiled._compile_notice(dispatcher(index, 0), lambda: 7, False)
    assert capsys.readouterr().err == ""  # loaded from the cache


def test_without_numba_auto_runs_numpy_and_numba_says_what_to_install(monkeypatch):
    """kernel="auto" needs no numba; kernel="numba" without it names the package."""
    from adaptive_ctrl.control import compiled

    monkeypatch.setattr(compiled, "available", lambda: False)
    model = NonMinimalModel(load_arm("paper_2dof"))
    assert ObserverBacksteppingController(model, Actuator.paper(2)).kernel == "numpy"
    with pytest.raises(GainError, match="pip install numba"):
        ObserverBacksteppingController(model, Actuator.paper(2), kernel="numba")


def test_a_state_of_the_wrong_size_never_reaches_the_kernel():
    """step() before reset(), or a state of another size, is a ShapeError naming the parts."""
    from adaptive_ctrl.exceptions import ShapeError

    model = NonMinimalModel(load_arm("paper_2dof"))
    c = ObserverBacksteppingController(model, Actuator.paper(2), kernel="numba")
    meas = Measurement(np.array([0.1, 0.2]), np.zeros(2))
    ref = Reference(*(np.zeros(2) for _ in range(4)))
    with pytest.raises(ShapeError, match=r"call reset\(\) before the first step"):
        c.step(0.0, meas, ref, 1e-3)
    c.reset(0.0, meas, ref)
    with pytest.raises(ShapeError, match="q_hat, w, tau_hat, theta_hat"):
        c.evaluate(0.0, np.zeros(3), meas, ref)
    with pytest.raises(ShapeError, match="seven vectors of 2 entries"):
        c.step(0.0, Measurement(np.zeros(3), np.zeros(3)), ref, 1e-3)
