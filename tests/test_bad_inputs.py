"""Bad inputs a new user meets.

Each is refused at the point of entry with the package's error, or gets the right behaviour.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import pytest

from adaptive_ctrl.cli import main
from adaptive_ctrl.control.baselines import ComputedTorque
from adaptive_ctrl.control.gains import BacksteppingGains
from adaptive_ctrl.exceptions import (
    GainError,
    RobotLoadError,
    SensorError,
    SimulationDiverged,
    SimulationError,
    StudyError,
    TrajectoryError,
)
from adaptive_ctrl.model.actuators import Actuator
from adaptive_ctrl.model.arm import load_arm
from adaptive_ctrl.model.nonminimal import NonMinimalModel
from adaptive_ctrl.sim.results import Result
from adaptive_ctrl.sim.sensors import Channel, Sensors
from adaptive_ctrl.sim.simulator import simulate
from adaptive_ctrl.sim.trajectories import PaperTrajectory, SplineTrajectory
from adaptive_ctrl.studies import Study, study_json_schema
from adaptive_ctrl.viz import viewer

ROOT = Path(__file__).resolve().parents[1]
STUDIES = ROOT / "studies"
PAPER_URDF = ROOT / "robots" / "paper_2dof" / "paper_2dof.urdf"


@pytest.fixture(scope="module")
def paper_arm():
    return load_arm("paper_2dof")


@pytest.fixture(scope="module")
def paper_a():
    """The paper's study (a) on paper_2dof, as the bundled file holds it (10 s, not run)."""
    return Study.from_toml(STUDIES / "paper_a.toml")


def _simulate(arm, **kwargs):
    """A short computed-torque run of ``arm`` on the paper's reference."""
    kwargs.setdefault("duration", 0.02)
    actuator = Actuator.paper(arm.n)
    controller = ComputedTorque(NonMinimalModel(arm), actuator, Kp=100.0, Kd=20.0)
    return simulate(arm, actuator, controller, PaperTrajectory(), **kwargs)


def _custom_urdf(folder: Path, name: str = "my_custom_arm") -> Path:
    """The paper's 2-joint URDF under another robot name, which no robot registry knows."""
    text = PAPER_URDF.read_text()
    assert '<robot name="paper_2dof">' in text
    path = folder / f"{name}.urdf"
    path.write_text(text.replace('<robot name="paper_2dof">', f'<robot name="{name}">'))
    return path


def _small_study_file(folder: Path, paper_a: Study, **values) -> Path:
    """A 0.1 s study (a) file with two explicit windows, no figures and no replay."""
    study = paper_a.with_values(
        {
            "duration": 0.1,
            "outputs.windows": [[0.0, 0.1], [0.05, 0.1]],
            "outputs.replay": False,
            "outputs.figures": False,
            **values,
        }
    )
    path = folder / "small.toml"
    path.write_text(study.to_toml())
    return path


# -- 1. --duration and the metric windows -------------------------------------------------------
def test_duration_override_rescales_the_metric_windows():
    """A new duration scales explicit windows by new / old, unless the windows are set too."""
    study = Study.from_toml(STUDIES / "panda_tracking.toml")
    assert study.outputs.windows == ((0.0, 2.0), (1.0, 2.0))
    assert study.with_values({"duration": 1.0}).outputs.windows == ((0.0, 1.0), (0.5, 1.0))
    assert study.replace(duration=1.0).outputs.windows == ((0.0, 1.0), (0.5, 1.0))
    given = study.with_values({"duration": 1.0, "outputs.windows": [[0.0, 0.5]]})
    assert given.duration == 1.0 and given.outputs.windows == ((0.0, 0.5),)
    replaced = study.replace(duration=1.0, outputs={"windows": [[0.0, 0.5]]})
    assert replaced.duration == 1.0 and replaced.outputs.windows == ((0.0, 0.5),)


def test_duration_override_on_the_command_line_runs_with_rescaled_windows(
    tmp_path, monkeypatch, capsys, paper_a
):
    """`adaptive-ctrl run study.toml --duration 0.04` writes the metrics of the scaled windows."""
    monkeypatch.chdir(tmp_path)
    path = _small_study_file(tmp_path, paper_a)
    out = tmp_path / "out"
    code = main(["run", str(path), "--duration", "0.04", "--out", str(out)])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    metrics = json.loads((out / "metrics.json").read_text())
    assert list(metrics) == ["[0, 0.04] s", "[0.02, 0.04] s", "parameters"]


# -- 2. a robot given as a URDF path ------------------------------------------------------------
@pytest.fixture(scope="module")
def custom_run(tmp_path_factory):
    """A 0.02 s run of a URDF whose robot name is no bundled robot's."""
    path = _custom_urdf(tmp_path_factory.mktemp("urdf"))
    return path, _simulate(load_arm(path))


def test_a_urdf_robot_is_reloaded_from_its_file_for_the_replay(custom_run, tmp_path):
    """The result records the URDF; the viewer reloads the arm from it, also after save/load."""
    path, result = custom_run
    assert result.settings["urdf"] == str(path.resolve())
    assert viewer._as_arm(None, result).name == "my_custom_arm"
    loaded = Result.load(result.save(tmp_path / "r.npz"))
    assert loaded.settings["urdf"] == str(path.resolve())
    assert viewer._as_arm(None, loaded).name == "my_custom_arm"


def test_a_urdf_robot_replay_exports_without_arm(custom_run, tmp_path):
    """export_html finds the arm of a URDF robot's result by itself (no arm=)."""
    pytest.importorskip("meshcat")
    _, result = custom_run
    html = viewer.export_html(tmp_path / "r.html", result)
    assert Path(html).is_file() and Path(html).stat().st_size > 0


def test_a_result_whose_urdf_is_gone_says_it_cannot_reload_the_arm(tmp_path):
    """An unknown robot name and a deleted URDF: RobotLoadError, not an 'unknown robot' crash."""
    path = _custom_urdf(tmp_path, "deleted_arm")
    result = _simulate(load_arm(path))
    path.unlink()
    with pytest.raises(RobotLoadError, match="cannot reload the arm") as info:
        viewer._as_arm(None, result)
    assert "arm=" in str(info.value)


# -- 3. and 4. unreadable study files -----------------------------------------------------------
@pytest.mark.parametrize("text", ["", "# only a comment\n\n"])
def test_an_empty_study_file_holds_no_settings(tmp_path, text):
    path = tmp_path / "empty.toml"
    path.write_text(text)
    with pytest.raises(StudyError, match="holds no settings"):
        Study.from_toml(path)


def test_a_study_file_that_is_not_utf8_is_refused(tmp_path):
    path = tmp_path / "latin1.toml"
    path.write_bytes(b'name = "\xe9t\xe9"\n')
    with pytest.raises(StudyError, match="not UTF-8"):
        Study.from_toml(path)


# -- 5. too many control periods ----------------------------------------------------------------
@pytest.mark.parametrize("rate", [1e9, 1e12])
def test_a_huge_rate_in_a_study_is_refused_by_max_periods(paper_a, rate):
    """1e6 or 1e9 periods: a StudyError naming max_periods, not hours of work or a MemoryError."""
    with pytest.raises(StudyError, match=r"rate: .*more than max_periods = 500000"):
        paper_a.with_values({"rate": rate, "duration": 0.001})


def test_a_tiny_control_period_in_simulate_is_refused_by_max_periods(paper_arm):
    with pytest.raises(SimulationError, match="more than max_periods = 500000"):
        _simulate(paper_arm, duration=0.001, control_period=1e-9)


def test_max_periods_lets_a_longer_run_through(paper_arm):
    """1000 periods: refused with max_periods=999, run with max_periods=1000."""
    with pytest.raises(SimulationError, match="more than max_periods = 999"):
        _simulate(paper_arm, duration=0.01, control_period=1e-5, max_periods=999)
    result = _simulate(paper_arm, duration=0.01, control_period=1e-5, max_periods=1000)
    assert len(result) == 1001


def test_max_state_is_set_from_a_study_file(tmp_path, paper_a):
    """`max_state = 5.0` at the top of a file: simulate's divergence bound, by that name."""
    path = _small_study_file(tmp_path, paper_a)
    Study.from_toml(path).run(progress=False)  # 0.1 s, well within the default 1e6
    path.write_text("max_state = 5.0\n" + path.read_text())
    study = Study.from_toml(path)
    assert study.max_state == 5.0 and study.build().kwargs["max_state"] == 5.0
    assert Study.from_dict(study.to_dict()) == study and "max_state = 5.0" in study.to_toml()
    with pytest.raises(SimulationDiverged, match=r">= 5\b"):
        study.run(progress=False)
    for value, message in (("-1.0", "must be positive, got -1.0"), ('"big"', "big")):
        path.write_text(f"max_state = {value}\n" + path.read_text().split("\n", 1)[1])
        with pytest.raises(StudyError, match=rf"max_state: .*{message}"):
            Study.from_toml(path)
    assert "max_state" in study_json_schema()["properties"]


# -- 6. arguments of the wrong type in simulate -------------------------------------------------
@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"duration": "1"}, "duration must be a number"),
        ({"control_period": "x"}, "control_period must be a number"),
    ],
)
def test_simulate_refuses_timing_that_is_not_a_number(paper_arm, kwargs, message):
    with pytest.raises(SimulationError, match=message):
        _simulate(paper_arm, **kwargs)


@pytest.mark.parametrize("substeps", [math.inf, math.nan, 0, 2.5])
def test_simulate_refuses_substeps_that_are_not_a_positive_integer(paper_arm, substeps):
    with pytest.raises(SimulationError, match=r"substeps must be an integer >= 1 \(or None\)"):
        _simulate(paper_arm, substeps=substeps)


@pytest.mark.parametrize("seed", [-1, 1.5, True])
def test_simulate_refuses_a_seed_that_is_not_a_non_negative_integer(paper_arm, seed):
    with pytest.raises(SimulationError, match="seed must be a non-negative integer"):
        _simulate(paper_arm, seed=seed)


# -- 7. sensor delays ---------------------------------------------------------------------------
def test_a_sensor_delay_longer_than_the_run_is_refused(paper_arm):
    """A Channel may hold a long delay; simulate refuses one that outlasts the run."""
    channel = Channel(delay=10**8)
    assert channel.delay == 10**8
    with pytest.raises(SensorError, match=r"sensors\.q: .*longer than the run"):
        _simulate(paper_arm, sensors=Sensors(q=channel))


@pytest.mark.parametrize("delay", [100000000, 1e300])
def test_a_study_sensor_delay_longer_than_the_run_is_refused(paper_a, delay):
    """The study names the key; 1e300 gives the same StudyError, not an OverflowError."""
    with pytest.raises(StudyError, match=r"sensors\.q\.delay: .*longer than the run"):
        paper_a.with_values({"sensors.q.delay": delay})


def test_a_channel_delay_past_the_limit_is_refused():
    with pytest.raises(SensorError, match=r"Channel\.delay is 1099511627776 samples, more than"):
        Channel(delay=2**40)


# -- 8. gains that are not positive numbers -----------------------------------------------------
@pytest.mark.parametrize(
    ("gains", "message"),
    [
        ({"K_L": "abc"}, r"gain K_L must be a number"),
        ({"c1": [1, 2, "x"]}, r"gain c1 must be a number"),
        ({"P": -1.0}, r"gain P must be positive"),
        ({"Gamma1": float("nan")}, r"gain Gamma1 has non-finite entries"),
    ],
)
def test_backstepping_gains_refuse_bad_values(gains, message):
    with pytest.raises(GainError, match=message):
        BacksteppingGains(**gains)


def test_a_study_gain_that_is_not_a_number_names_its_key(paper_a):
    with pytest.raises(StudyError, match=r"controller\.gains\.K_L: .*'abc'"):
        paper_a.with_values({"controller.gains.K_L": "abc"})


# -- 9. a metric window past the end of the run -------------------------------------------------
def test_a_metric_window_after_the_run_is_refused(paper_a):
    with pytest.raises(StudyError, match=r"outputs\.windows\[0\]: .*ends after the run"):
        paper_a.with_values({"duration": 2.0, "outputs.windows": [[5.0, 10.0]]})


# -- 10. an initial estimate of the wrong size --------------------------------------------------
def test_an_initial_q_hat_of_the_wrong_length_says_one_per_joint(paper_a):
    study = paper_a.with_values({"controller.initial.q_hat": [1.0, 2.0, 3.0]})
    with pytest.raises(StudyError, match=r"controller\.initial\.q_hat: .*one per joint") as info:
        study.build()
    assert "adapted parameter" not in str(info.value)


# -- 11. output folders that cannot be written --------------------------------------------------
@pytest.mark.parametrize("out", ["a_file", "a_file/sub", "/proc/x"])
def test_run_refuses_an_out_that_is_not_a_writable_folder(
    tmp_path, monkeypatch, capsys, paper_a, out
):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "a_file").write_text("not a folder\n")
    path = _small_study_file(tmp_path, paper_a)
    code = main(["run", str(path), "--out", out])
    captured = capsys.readouterr()
    assert code == 2
    assert captured.err.startswith("adaptive-ctrl: error: --out: ")
    assert "Traceback" not in captured.err + captured.out
    assert not (tmp_path / "results").exists()


def test_run_names_outputs_dir_when_the_study_folder_is_a_file(
    tmp_path, monkeypatch, capsys, paper_a
):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "a_file").write_text("not a folder\n")
    path = _small_study_file(tmp_path, paper_a, **{"outputs.dir": "a_file"})
    code = main(["run", str(path)])
    captured = capsys.readouterr()
    assert code == 2
    message = r"adaptive-ctrl: error: outputs\.dir .*'a_file' exists and is a file"
    assert re.search(message, captured.err)
    assert "--out" not in captured.err
    assert "Traceback" not in captured.err + captured.out


# -- 12. trajectories that no spline can follow -------------------------------------------------
def test_a_spline_through_uneven_times_is_refused():
    with pytest.raises(TrajectoryError, match="no spline"):
        SplineTrajectory([0.0, 1e-300, 1.0], [[0, 0], [1, 1], [2, 2]])


@pytest.mark.parametrize("duration", [1e300, 1e-300])
def test_a_random_spline_of_an_absurd_duration_is_refused(paper_a, duration):
    """A StudyError naming the trajectory, not a LinAlgError or a bare ValueError."""
    study = paper_a.with_values(
        {"trajectory": {"kind": "random_spline", "parameters": {"duration": duration}}}
    )
    with pytest.raises(StudyError, match=r"trajectory: no spline"):
        study.build()


def test_the_guides_errors_table_lists_every_package_error() -> None:
    import re
    from pathlib import Path

    import adaptive_ctrl as ac

    section = Path(__file__).resolve().parents[1].joinpath("docs/guide/errors.md").read_text()
    listed = set(re.findall(r"^\| `(\w+)`", section, flags=re.MULTILINE))
    exported = {
        name
        for name in ac.__all__
        if isinstance(getattr(ac, name), type)
        and issubclass(getattr(ac, name), ac.AdaptiveCtrlError)
        and name != "AdaptiveCtrlError"
    }
    assert listed == exported
    assert issubclass(ac.SweepTerminated, KeyboardInterrupt)
    assert not issubclass(ac.SweepTerminated, Exception)
