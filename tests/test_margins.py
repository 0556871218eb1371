"""Robustness margins: the uncertainty set, perturbed plants, bisection, linear estimate, CLI."""

from __future__ import annotations

import json
import math
import re
import tomllib

import numpy as np
import pytest

import adaptive_ctrl as ac
from adaptive_ctrl.cli import main
from adaptive_ctrl.exceptions import SimulationDiverged, StudyError
from adaptive_ctrl.sim.uncertainty import ENCODER_16_BIT, arm_mass
from adaptive_ctrl.studies import Study, paper_study, study_json_schema
from adaptive_ctrl.studies.robustness import AXES, bisect_margin, linear_estimate, margins

# -- the uncertainty set ------------------------------------------------------------------------


def test_typical_and_none():
    u = ac.Uncertainty.typical()
    assert u == ac.Uncertainty()
    assert u.friction == (0.0, 2.0) and u.bandwidth == (0.7, 1.3) and u.gain == (0.8, 1.2)
    assert u.delay == 1 and u.resolution == ENCODER_16_BIT and u.velocity_noise == 0.01
    assert u.torque_noise == 0.0 and u.payload == 0.1
    assert ac.Uncertainty.none().corners() == []
    assert ac.Uncertainty.from_dict(u.to_dict()) == u


@pytest.mark.parametrize(
    ("values", "key"),
    [
        ({"friction": (-0.5, 2.0)}, "friction"),
        ({"bandwidth": (1.2, 1.1)}, "bandwidth"),
        ({"bandwidth": (1.1, 1.3)}, "bandwidth"),  # excludes 1
        ({"gain": (0.5, 0.9)}, "gain"),
        ({"friction": (1.5, 2.0)}, "friction"),
        ({"bandwidth": (0.0, 1.3)}, "bandwidth"),
        ({"gain": (0.8, math.inf)}, "gain[1]"),
        ({"friction": (math.nan, 1.0)}, "friction[0]"),
        ({"delay": -1}, "delay"),
        ({"delay": 1.5}, "delay"),
        ({"resolution": -1e-3}, "resolution"),
        ({"velocity_noise": -0.1}, "velocity_noise"),
        ({"torque_noise": math.inf}, "torque_noise"),
        ({"payload": -0.1}, "payload"),
        ({"bandwidth": (1.0,)}, "bandwidth"),
    ],
)
def test_uncertainty_refuses_bad_values(values, key):
    with pytest.raises(StudyError, match="^" + re.escape(key) + ": "):
        ac.Uncertainty(**values)


def test_corners():
    corners = dict(ac.Uncertainty().corners())
    assert list(corners) == [
        "friction low",
        "friction high",
        "bandwidth low",
        "bandwidth high",
        "gain low",
        "gain high",
        "delay",
        "encoder",
        "payload",
        "all",
    ]  # fmt: skip  (no torque noise: that corner is nominal and left out)
    assert corners["friction low"] == ac.Perturbation(friction=0.0)
    assert corners["encoder"] == ac.Perturbation(resolution=ENCODER_16_BIT, velocity_noise=0.01)
    assert corners["all"] == ac.Perturbation(0.0, 0.7, 0.8, 1, ENCODER_16_BIT, 0.01, 0.0, 0.1)
    narrow = ac.Uncertainty(friction=(1.0, 1.5), bandwidth=(1.0, 1.0), gain=(1.0, 1.0), delay=0)
    labels = [label for label, _ in narrow.corners()]
    assert labels == ["friction high", "encoder", "payload", "all"]


def test_perturbation_apply_builds_the_true_plant_and_sensors():
    arm = ac.load_arm("paper_2dof")
    actuator = ac.Actuator.paper()
    p = ac.Perturbation(
        friction=3.0, bandwidth=0.5, gain=1.2, delay=2, resolution=1e-3, velocity_noise=0.1,
        torque_noise=0.2, payload=0.25,
    )  # fmt: skip
    plant, sensors = p.apply(arm, actuator, damping=0.1, friction=0.2, torque_sensor=True, seed=3)
    np.testing.assert_allclose(plant.damping, [0.3, 0.3])
    np.testing.assert_allclose(plant.friction, [0.6, 0.6])
    np.testing.assert_allclose(plant.actuator.A, 0.5 * actuator.A)
    np.testing.assert_allclose(plant.actuator.D, 0.5 * 1.2 * actuator.D)
    # the DC gain moves with the gain only, not with the bandwidth
    dc = -np.linalg.solve(plant.actuator.A, plant.actuator.D)
    np.testing.assert_allclose(dc, 1.2 * -np.linalg.solve(actuator.A, actuator.D))
    assert plant.payload is not None and plant.payload.time == 0.0
    assert plant.payload.mass == pytest.approx(0.25 * arm_mass(arm))
    assert arm_mass(arm) == pytest.approx(2.0)  # the paper's arm: two 1 kg links
    assert sensors.q.delay == 2 and sensors.q_dot.delay == 2
    assert float(sensors.q.resolution) == 1e-3
    assert float(sensors.q_dot.noise_std) == pytest.approx(0.1)
    assert sensors.tau is not None and float(sensors.tau.noise_std) == pytest.approx(0.2)
    nominal, exact = ac.Perturbation().apply(arm, actuator)
    assert nominal.actuator is actuator and exact.tau is None
    np.testing.assert_array_equal(nominal.damping, arm.damping)


def test_perturbation_adds_to_the_studys_sensors():
    study = paper_study("b", duration=0.2).with_values(
        {"sensors.q_dot.noise_std": 0.03, "sensors.q.delay": 1}
    )
    _, _, _, _, sensors, kwargs = study.build(
        perturbation=ac.Perturbation(velocity_noise=0.04, delay=2)
    )
    assert kwargs["sensors"] is sensors
    assert float(sensors.q_dot.noise_std) == pytest.approx(0.05)  # in quadrature
    assert sensors.q.delay == 3 and sensors.q_dot.delay == 2
    assert float(sensors.tau.noise_std) == pytest.approx(math.sqrt(0.05))  # the study's own


def test_perturbation_refuses_bad_values():
    with pytest.raises(StudyError, match="^gain: must be positive"):
        ac.Perturbation(gain=0.0)
    with pytest.raises(StudyError, match="^delay: expected a whole number"):
        ac.Perturbation(delay=0.5)
    with pytest.raises(StudyError, match="^colour: unknown key"):
        ac.Perturbation.from_dict({"colour": 1})


def test_run_with_a_perturbation_records_it():
    study = paper_study("a", duration=0.2)
    p = ac.Perturbation(bandwidth=0.8, payload=0.1)
    result = study.run(perturbation=p)
    assert result.settings["perturbation"] == p.to_dict()
    assert "x0.8 bandwidth" in result.settings["actuator"]
    assert result.settings["plant"]["payload"]["mass"] == pytest.approx(0.2)
    assert "perturbation" not in study.run().settings


# -- the [uncertainty] table --------------------------------------------------------------------


def test_uncertainty_table_round_trip():
    assert Study().uncertainty is None
    assert "uncertainty" not in Study().to_dict()
    empty = Study.from_dict({"uncertainty": {}})
    assert empty.uncertainty.to_uncertainty() == ac.Uncertainty.typical()
    study = Study.from_dict(
        {"duration": 1.0, "uncertainty": {"bandwidth": [0.5, 2.0], "delay": 3, "payload": 0.2}}
    )
    again = Study.from_dict(tomllib.loads(study.to_toml()))
    assert again == study
    u = again.uncertainty.to_uncertainty()
    assert u.bandwidth == (0.5, 2.0) and u.delay == 3 and u.payload == 0.2
    assert u.gain == (0.8, 1.2)  # a key left out: the typical value
    schema = study_json_schema()
    assert "uncertainty" in schema["properties"]
    text = json.dumps(schema)
    for key in ("velocity_noise", "torque_noise", "resolution"):
        assert key in text


@pytest.mark.parametrize(
    ("table", "path"),
    [
        ({"bandwidth": [1.1, 1.3]}, "uncertainty.bandwidth"),
        ({"gain": [1.2, 0.8]}, "uncertainty.gain"),
        ({"friction": [-1.0, 2.0]}, "uncertainty.friction"),
        ({"friction": [0.0, "2"]}, r"uncertainty.friction\[1\]"),
        ({"bandwidth": [0.7]}, "uncertainty.bandwidth"),
        ({"delay": -1}, "uncertainty.delay"),
        ({"delay": 0.5}, "uncertainty.delay"),
        ({"delay": 1000}, "uncertainty.delay"),  # 1 s at 1 kHz: not shorter than the run
        ({"resolution": -0.1}, "uncertainty.resolution"),
        ({"velocity_noise": float("nan")}, "uncertainty.velocity_noise"),
        ({"payload": -0.5}, "uncertainty.payload"),
        ({"mass": 1.0}, "uncertainty.mass"),
    ],
)
def test_uncertainty_table_refuses_bad_values(table, path):
    with pytest.raises(StudyError, match=rf"^{path}: "):
        Study.from_dict({"duration": 1.0, "uncertainty": table})


# -- bisection ----------------------------------------------------------------------------------


def test_bisection_on_a_toy_function():
    threshold = 3.7
    found = bisect_margin(lambda v: v <= threshold, 0.0, 10.0, steps=6, scale="linear")
    assert not found["at_cap"] and found["margin"] <= threshold < found["failing"]
    assert found["failing"] - found["margin"] == pytest.approx(10.0 / 2**6)
    assert len(found["evaluations"]) == 7 and found["evaluations"][0] == [10.0, False]
    exact = bisect_margin(lambda v: v <= 7, 0, 20, steps=10, scale="int")
    assert (exact["margin"], exact["failing"]) == (7, 8)
    assert len(exact["evaluations"]) <= 6  # stops once the interval is one sample wide
    down = bisect_margin(lambda v: v >= 0.3, 1.0, 0.1, steps=6, scale="log")
    assert 0.3 <= down["margin"] < 0.3 * (1 / 0.1) ** (1 / 2**6) and down["failing"] < 0.3
    from_zero = bisect_margin(lambda v: v <= 2e-3, 0.0, 1.0, steps=5, scale="log")
    assert [v for v, _ in from_zero["evaluations"][:3]] == [1.0, 0.1, 0.01]
    assert 0.0 < from_zero["margin"] <= 2e-3 < from_zero["failing"]
    capped = bisect_margin(lambda v: True, 1.0, 10.0)
    assert capped == {
        "margin": 10.0,
        "failing": None,
        "at_cap": True,
        "evaluations": [[10.0, True]],
    }
    with pytest.raises(StudyError, match="^scale"):
        bisect_margin(lambda v: True, 0.0, 1.0, scale="cubic")  # type: ignore[arg-type]


# -- margins ------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def paper_margins():
    """The margins of controller (a) on the paper's study, 1 s, along gain up and delay."""
    study = paper_study("a", duration=1.0)
    axes = [a for a in AXES if a.name in ("gain up", "delay", "bandwidth down")]
    report = margins(study, axes=axes, steps=4, executor="serial", progress=False)
    return study, report


def test_a_diverging_case_is_never_inside_the_margins(paper_margins):
    """Re-simulate each margin: it passes; every case that diverged lies beyond the margin."""
    study, report = paper_margins
    window = study.metric_windows()[-1]
    diverged = 0
    for axis in report.axes:
        start, margin = axis["start"], axis["margin"]
        for e in axis["evaluations"]:
            if e["diverged"]:
                diverged += 1
                assert abs(e["value"] - start) > abs(margin - start), (axis["name"], e)
        values = {axis["field"]: margin}
        if margin != start:
            result = study.run(perturbation=ac.Perturbation(**values))
            assert result.metrics(window=window)["rms_e_q_norm"] <= report.bound
        if axis["failing"] is not None:
            failing = {axis["field"]: axis["failing"]}
            try:
                rms = study.run(perturbation=ac.Perturbation(**failing)).metrics(window=window)
                assert rms["rms_e_q_norm"] > report.bound
            except SimulationDiverged:
                pass
    assert diverged >= 2  # the gain and the delay were pushed until the loop diverged
    assert report.margin("gain up") < 10.0 and report.margin("delay") < 20


def test_margins_report_corners_and_estimate(paper_margins):
    _, report = paper_margins
    labels = [c["label"] for c in report.corners]
    assert labels == [label for label, _ in ac.Uncertainty.typical().corners()]
    for c in report.corners:
        assert c["passed"] == (not c["diverged"] and c["rms"] <= report.bound)
        assert c["linear"] > 0.0
    assert report.linear_nominal is not None and report.linear_nominal < report.linear_limit
    assert report.simulations == 1 + sum(a["simulations"] for a in report.axes) + len(labels)
    text = report.to_markdown()
    assert "| gain up |" in text and "Linear estimate (an estimate" in text


def test_linear_estimate_agrees_with_simulation():
    """Stable vs unstable: the estimate's verdict and the simulation's, on >= 90 % of the cases.

    Known disagreement: bandwidth x0.1, which the estimate calls unstable (a growth of about
    2.6/s) and which does not diverge within the 1 s run (its RMS still fails the bound).
    """
    study = paper_study("a", duration=1.0)
    cases = [ac.Perturbation(gain=g) for g in (0.5, 2.0, 5.0, 9.0, 10.0, 15.0)]
    cases += [ac.Perturbation(bandwidth=b) for b in (0.02, 0.1, 0.3, 3.0)]
    cases += [ac.Perturbation(gain=5.0, bandwidth=2.0)]
    radii = linear_estimate(study, cases)
    limit = math.exp(study.control_period * 1.0)
    agree = 0
    unstable = 0
    for p, radius in zip(cases, radii, strict=True):
        try:
            study.run(perturbation=p)
            diverged = False
        except SimulationDiverged:
            diverged = True
        unstable += diverged
        agree += (radius > limit) == diverged
    assert unstable >= 4 and len(cases) - unstable >= 4  # both verdicts are represented
    assert agree / len(cases) >= 0.9


def test_margins_refuses_bad_settings():
    with pytest.raises(StudyError, match="^bound"):
        margins(paper_study("a", duration=0.2), bound=-1.0, executor="serial", progress=False)
    with pytest.raises(StudyError, match="^executor"):
        margins(paper_study("a", duration=0.2), executor="threads", progress=False)


# -- the command --------------------------------------------------------------------------------


def test_cli_writes_the_margins(tmp_path):
    study = tmp_path / "tiny.toml"
    study.write_text(
        'name = "tiny"\nduration = 0.5\n[robot]\nsource = "paper_2dof"\n'
        "[initial]\nq = [0.8146, 0.4764]\n[uncertainty]\nbandwidth = [0.5, 1.5]\n"
    )
    out = tmp_path / "out"
    code = main(
        ["margins", str(study), "--out", str(out), "--quick", "--executor", "serial",
         "--no-progress", "--bound", "0.5"]
    )  # fmt: skip
    assert code == 0
    assert {"margins.md", "margins.json", "margins.png", "margins.svg"} <= {
        p.name for p in out.iterdir()
    }
    document = json.loads((out / "margins.json").read_text())
    assert document["bound"] == 0.5 and document["study"] == "tiny"
    assert [a["name"] for a in document["axes"]] == [a.name for a in AXES]
    assert document["uncertainty"]["bandwidth"] == [0.5, 1.5]
    assert "bandwidth low" in (out / "margins.md").read_text()


def test_linear_estimate_says_it_linearizes_the_predictor_of_a_trapezoidal_step():
    """The trapezoidal step keeps the last sample besides its state: the estimate says so."""
    study = paper_study("a", duration=0.05).with_values(
        {"controller.options.discretization": "trapezoidal"}
    )
    with pytest.warns(UserWarning, match="trapezoidal step also carries the last sample"):
        radii = linear_estimate(study, [ac.Perturbation()], points=1)
    assert len(radii) == 1 and np.isfinite(radii[0])
