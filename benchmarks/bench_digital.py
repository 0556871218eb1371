"""The digital loop's identification bias against the control rate, for both digital steps.

``studies/identify_paper.toml`` (controller (a), exact sensors, an exciting Fourier trajectory,
10 s) run digitally at 250 to 4000 Hz with ``discretization = "semi-implicit"`` (the default) and
``"trapezoidal"`` (docs/theory.md, section 12), and once in continuous time. For each run: the
two mass estimates at 10 s over the URDF's, the distance to the continuous-time estimates (the
bias: both loops carry the same transient), and the order p of the bias fitted over 1-4 kHz
(bias ~ T^p, least squares in logs). Also the cost of a period (``simulate`` wall time over the
samples), as a multiple of one ``pin.aba`` call on the Panda timed in the same process.

Then both identification studies at 1 kHz, both steps, with exact sensors and with a 16-bit
encoder on q and noise of 0.01 rad/s on q_dot: each estimate's relative error at the end.

Run: ``python benchmarks/bench_digital.py [--rates 250 500 1000 2000 4000]``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

import adaptive_ctrl as ac
from adaptive_ctrl.studies import parameter_metrics

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_controller import ready  # noqa: E402
from bench_loop import unit_us  # noqa: E402

STUDIES = Path(__file__).resolve().parents[1] / "studies"
STUDY = STUDIES / "identify_paper.toml"
NOISE = {"sensors.q": {"resolution": 2 * np.pi / 2**16}, "sensors.q_dot": {"noise_std": 0.01}}


def estimates(values: dict, aba=None) -> tuple[np.ndarray, float]:
    """theta_hat / theta_true at the end, and the run's wall time [s] in pin.aba(panda) calls.

    The unit is timed just before and just after the run (the mean of the two).
    """
    study = ac.Study.from_toml(STUDY).with_values(values)
    arm, actuator, controller, trajectory, _, kwargs = study.build()
    before = unit_us(aba) if aba is not None else 1.0
    start = time.perf_counter()
    ac.simulate(arm, actuator, controller, trajectory, **kwargs)
    wall = time.perf_counter() - start
    unit = 0.5 * (before + unit_us(aba)) if aba is not None else 1.0
    theta = controller.state[controller._layout["theta_hat"]]
    return theta / controller.theta_nominal[controller.adapted_index], wall * 1e6 / unit


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--rates", type=float, nargs="+", default=[250, 500, 1000, 2000, 4000])
    args = parser.parse_args()
    aba = ready()
    unit = unit_us(aba)
    reference, _ = estimates({"mode": "continuous"})
    duration = ac.Study.from_toml(STUDY).duration
    print(f"\ncontinuous time: theta_hat / theta = {np.round(reference, 4)}")
    print(
        "\n| step | rate [Hz] | m1_hat / m1 | m2_hat / m2 | bias (to continuous) | period [aba] |"
    )
    print("| --- | ---: | ---: | ---: | ---: | ---: |")
    for step in ("semi-implicit", "trapezoidal"):
        rates, biases = [], []
        for rate in args.rates:
            ratio, calls = estimates(
                {"mode": "digital", "rate": rate, "controller.options.discretization": step}, aba
            )
            bias = float(np.max(np.abs(ratio - reference)))
            cost = calls / (duration * rate)
            print(
                f"| {step} | {rate:.0f} | {ratio[0]:.4f} | {ratio[1]:.4f} | {bias:.2e} | "
                f"{cost:.1f} |",
                flush=True,
            )
            rates.append(rate)
            biases.append(bias)
        rates_a, biases_a = np.array(rates), np.array(biases)
        fit = (rates_a >= 1000) & (biases_a > 0)
        if fit.sum() >= 2:
            order = -np.polyfit(np.log(rates_a[fit]), np.log(biases_a[fit]), 1)[0]
            print(f"| {step}: fitted order over 1-4 kHz | | | | p = {order:.2f} | |")
    print("\n| study | step | sensors | relative errors at the end [%] | RMS e_q, 2nd half [rad] |")
    print("| --- | --- | --- | --- | ---: |")
    for name in ("identify_paper", "identify_panda"):
        study = ac.Study.from_toml(STUDIES / f"{name}.toml")
        for step in ("trapezoidal", "semi-implicit"):
            for label, values in (("exact", {}), ("16-bit, 0.01 rad/s", NOISE)):
                result = study.with_values(
                    {**values, "controller.options.discretization": step}
                ).run()
                metrics = parameter_metrics(result)
                assert metrics is not None
                errors = ", ".join(
                    f"{100 * p['relative_error']:.2f}" for p in metrics["parameters"].values()
                )
                end = result.t[-1]
                rms = result.metrics(window=(end / 2, end))["rms_e_q_norm"]
                print(f"| {name} | {step} | {label} | {errors} | {rms:.3g} |", flush=True)
    unit_after = unit_us(aba)
    print(f"\none pin.aba(panda): {unit:.2f} us before, {unit_after:.2f} us after the runs")


if __name__ == "__main__":
    main()
