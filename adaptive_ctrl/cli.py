"""The ``adaptive-ctrl`` command.

Subcommands:

* ``reproduce``: the paper's study, controllers (a) and (b), Figs. 1-3, the Lyapunov function
  along run (a) (Fig. 4), the metrics table, the saved runs, and the check that (a) is the same
  with and without the sensor's noise and fault;
* ``run STUDY.toml``: any study file (see :mod:`adaptive_ctrl.studies.study`);
* ``sweep noise``: the noise-sensitivity sweep on a process pool or a Dask cluster, resumable;
  ``sweep study STUDY.toml --vary PATH=V1,V2,...``: any grid over a study file;
* ``margins STUDY.toml``: the controller's margins along each axis of an uncertainty set, its
  corners, and a linear estimate of stability (see :mod:`adaptive_ctrl.studies.robustness`);
* ``check-urdf PATH``: the inertia audit and the model checks of a robot (with joints locked,
  inertias repaired into the physical set);
* ``schema``: the JSON Schema of a study file, for editors that complete and check TOML.
* ``modify-urdf SOURCE --out FILE``: a copy of a robot's URDF with scaled link masses or a
  payload link, for a plant that differs from the controller's model.

The command imports the numerical stack only in the subcommand that runs, so ``--help`` answers
at once.

Every file is written atomically (a temporary file beside it, then ``os.replace``), so an
interrupted command never leaves a half-written file, and ``--out`` must be a folder (a file for
``modify-urdf``).
"""

from __future__ import annotations

import argparse
import errno
import json
import math
import os
import re
import sys
import time
import tomllib
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ._progress import progress_bar
from .exceptions import AdaptiveCtrlError

if TYPE_CHECKING:  # pragma: no cover
    from .exceptions import OutputWriteError
    from .sim.results import Result
    from .studies import Study

__all__ = ["main"]


class _OutputError(AdaptiveCtrlError, ValueError):
    """The output folder cannot be used."""


def _locks(items: Sequence[str]) -> dict[str, float | None]:
    """``--lock JOINT[=VALUE] ...`` as a mapping joint -> value (None: 0 or the nearest limit)."""
    out: dict[str, float | None] = {}
    for item in items:
        joint, sep, value = item.partition("=")
        if not joint.strip():
            raise _OutputError(f"--lock {item!r}: expected JOINT or JOINT=VALUE, e.g. j2=0.5.")
        try:
            out[joint.strip()] = float(value) if sep else None
        except ValueError:
            raise _OutputError(
                f"--lock {item!r}: the value after '=' must be a number [rad or m]."
            ) from None
    return out


def _check_urdf(args: argparse.Namespace) -> int:
    from .model.arm import (
        audit_inertia,
        inertia_misses,
        load_arm,
        repair_hint,
        write_repaired_urdf,
    )
    from .model.checks import model_checks
    from .model.nonminimal import NonMinimalModel
    from .model.urdf import lenient_info

    if args.out is not None and args.repair is None:
        raise _OutputError("--out writes the repaired URDF: it needs --repair [TOL].")
    arm = load_arm(
        args.source,
        check_inertia=False,
        locked_joints=_locks(args.lock) if args.lock else None,
        lock_gripper=args.lock_gripper,
        tip=args.tip,
        repair_inertia=args.repair,
    )
    print(f"{arm!r}")
    print(f"  gravity {arm.gravity} m/s^2, armature {arm.armature}")
    if arm.locked_joints:
        print(f"  locked joints (merged into their parent bodies): {arm.locked_joints}")
    if args.repair is not None:
        print(f"Inertia repairs (repair_inertia={args.repair:g}): {len(arm.inertia_repairs)}")
        for repair in arm.inertia_repairs:
            print(f"  {repair.describe()}")
    print("Inertia audit:")
    reports = audit_inertia(arm.model)
    lines = lenient_info(arm.urdf_path).link_lines if arm.urdf_path else {}
    for report in reports:
        where = f"line {lines[report.link]}: " if report.link in lines else ""
        print(f"  {where}{report.describe()}")
    bad = [r for r in reports if not r.ok]
    if bad:
        hint = repair_hint(inertia_misses(arm.model, bad), args.repair).strip()
        print(
            "The inertia audit failed: every moving body needs mass > 0 and a positive-definite "
            "rotational inertia whose principal moments satisfy the triangle inequality; fix the "
            "URDF's <inertial> tags. The model checks need a physical arm and were skipped."
        )
        if hint:
            print(hint)
        print("Some checks FAILED.")
        return 1
    if args.out is not None:
        path = write_repaired_urdf(arm, args.out)
        locks = f" with locked_joints={list(arm.locked_joints)}" if arm.locked_joints else ""
        print(f"Wrote the repaired URDF {path} (load it{locks}).")
    try:
        model = NonMinimalModel(arm)
        print(f"Non-minimal model: {model!r}, {model.n_parameters} parameters")
        if args.show_jacobian:
            import numpy as np

            q = arm.neutral()
            with np.printoptions(precision=4, suppress=True, linewidth=120):
                print(f"J(q) at q = {q}:\n{model.jacobian(q)}")
        print(f"Model checks against Pinocchio ({args.samples} random configurations):")
        checks = model_checks(arm, samples=args.samples, seed=args.seed)
    except AdaptiveCtrlError:
        raise
    except (ArithmeticError, ValueError) as err:
        print(f"The model checks could not be computed on this arm: {type(err).__name__}: {err}")
        print("Some checks FAILED.")
        return 1
    for check in checks:
        print(f"  {check.describe()}")
    ok = all(c.passed for c in checks)
    print("All checks passed." if ok else "Some checks FAILED.")
    return 0 if ok else 1


def _modify_urdf(args: argparse.Namespace) -> int:
    from .model import urdf
    from .model.arm import modified_urdf

    scales: dict[str, float] = {}
    for item in args.link_mass_scale:
        link, sep, value = item.partition("=")
        try:
            scales[link.strip()] = float(value)
        except ValueError:
            sep = ""
        if not sep or not link.strip():
            raise _OutputError(f"--link-mass-scale {item!r}: expected LINK=FACTOR, e.g. link2=1.5.")
    payload = None
    if args.payload is not None:
        link, mass = args.payload
        payload = (link, mass, args.payload_com, args.payload_inertia)
    elif args.payload_com is not None or args.payload_inertia is not None:
        raise _OutputError("--payload-com and --payload-inertia need --payload LINK MASS.")
    path = modified_urdf(
        args.source,
        out=args.out,
        mass_scale=args.mass_scale,
        link_mass_scale=scales,
        scale_inertia=not args.keep_inertia,
        payload=payload,
    )
    masses = urdf.link_masses(urdf.parse(path))
    total = sum(masses.values())
    print(f"wrote {path}: {len(masses)} links with mass, {total:.6g} kg in all")
    for name, mass in masses.items():
        print(f"  {name}: {mass:.6g} kg")
    return 0


def _tolerance(text: str) -> float:
    """The argparse type of ``check-urdf --repair``: a relative tolerance >= 0."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value >= 0.0):
        raise argparse.ArgumentTypeError(
            f"must be a relative tolerance >= 0, e.g. 0.01 for 1 %; got {text!r}"
        )
    return value


def _sample_count(text: str) -> int:
    """The argparse type of ``check-urdf --samples``: an integer >= 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not an integer; --samples must be an integer >= 1"
        ) from None
    if value < 1:
        raise argparse.ArgumentTypeError(
            f"{value} random configurations would check nothing; --samples must be >= 1"
        )
    return value


# -- shared helpers -----------------------------------------------------------------------------
def _out_dir(path: str | os.PathLike[str], option: str = "--out") -> Path:
    """The output folder, created if missing; refuse a path that is a file or not writable.

    ``option`` names where the path came from, for the message (``--out`` or a study's
    ``outputs.dir``).
    """
    out = Path(path)
    fix = f"give {option} a folder (it is created if missing); nothing was written."
    if out.exists() and not out.is_dir():
        raise _OutputError(f"{option}: '{out}' exists and is a file, not a folder: {fix}")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise _OutputError(
            f"{option}: cannot create the folder '{out}' ({err.strerror or err}): {fix}"
        ) from None
    if not os.access(out, os.W_OK | os.X_OK):
        raise _OutputError(f"{option}: the folder '{out}' is not writable: {fix}")
    return out


def _save_replay(result: Result, path: Path, title: str) -> Path | None:
    """Write the meshcat HTML replay atomically; None (with a note) without the viewer extra."""
    from .exceptions import MissingExtraError

    try:
        from .viz.viewer import export_html
    except ImportError as err:  # pragma: no cover - the module ships with the package
        print(f"note: no HTML replay ({err}).")
        return None
    try:
        return export_html(path, result, overlays=["e_q"], title=title)
    except MissingExtraError as err:
        print(f"note: no HTML replay: {err}")
        return None


def _workers(value: int | None) -> int:
    """The reproduce runs' processes: as asked, else up to 4, and 1 on a 1- or 2-core machine.

    A worker process spends about 3 s importing the package and loading the controller kernel,
    longer than one of the paper's 10 s runs takes (1.5 s): on 2 cores the four runs finish
    sooner in this process (6 s) than on two workers (8 s).

    Raises:
        StudyError: ``value`` is less than 1.
    """
    if value is not None:
        if value < 1:
            from .exceptions import StudyError

            raise StudyError(f"--workers must be >= 1 (the number of processes); got {value}.")
        return value
    cores = os.cpu_count() or 1
    return 1 if cores <= 2 else min(4, cores)


def _fmt(value: Any, spec: str = ".4g") -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "n/a"
    return format(value, spec)


def _relative(paths: Sequence[Path], out: Path) -> str:
    return ", ".join(str(p.relative_to(out)) if p.is_relative_to(out) else str(p) for p in paths)


# -- reproduce ----------------------------------------------------------------------------------
def _reproduce(args: argparse.Namespace) -> int:
    from .studies import (
        compare_paper,
        paper_study,
        paper_table_markdown,
        run_studies,
        summary_metrics,
        write_atomic,
    )
    from .viz.plotting import (
        fig_control_inputs,
        fig_lyapunov,
        fig_torque_estimation_error,
        fig_tracking_errors,
        save_figure,
    )

    out = _out_dir(args.out)
    timing = {"seed": args.seed, "duration": args.duration, "rate": args.rate}
    studies = {
        "a": paper_study("a", **timing),
        "b": paper_study("b", **timing),
        "a_clean": paper_study("a", noisy=False, **timing),
        "b_clean": paper_study("b", noisy=False, **timing),
    }
    _warn_missed_events(*studies.values())
    workers = _workers(args.workers)
    spec = studies["a"].to_dict()
    if spec["mode"] == "digital":
        step = spec["controller"].get("options", {}).get("discretization", "semi-implicit")
        loop = f"a digital loop with the {step} step (docs/theory.md, section 12)"
    else:
        loop = "a continuous-time loop"
    print(
        f"Reproducing the paper's Section V: controllers (a) and (b), {args.duration:g} s at "
        f"{args.rate:g} Hz, {loop}, seed {args.seed}; 4 runs (noisy/faulty and exact torque "
        f"sensor) on {workers} process{'es' if workers > 1 else ''} ...",
        flush=True,
    )
    start = time.perf_counter()
    runs = run_studies(
        list(studies.values()),
        executor="serial" if workers == 1 else "process",
        max_workers=workers,
        progress=args.progress,
    )
    elapsed = time.perf_counter() - start
    results = dict(zip(studies, runs, strict=True))
    ra, rb, ra_clean, rb_clean = (results[k] for k in ("a", "b", "a_clean", "b_clean"))

    written: list[Path] = []
    for name, study in studies.items():
        written.append(write_atomic(out / f"study_{name}.toml", study.to_toml()))
    for name, result in results.items():
        written.append(result.save(out / f"{name}.npz"))

    figures = {
        "fig1_torque_estimation_error": fig_torque_estimation_error(ra),
        "fig2_tracking_errors": fig_tracking_errors(ra, rb),
        "fig3_control_inputs": fig_control_inputs(ra, rb),
    }
    # V(t) and the terms of V_dot of controller (a)'s noisy run: the truth is known here.
    from .control.lyapunov import lyapunov_terms

    controller_a = studies["a"].build().controller
    figures["fig4_lyapunov"] = fig_lyapunov(lyapunov_terms(ra, controller_a), ra.t)
    steps = len(figures) + 1 + (0 if args.no_replay else 2)
    bar = progress_bar(steps, "writing", "output", args.progress, leave=False)
    for name, fig in figures.items():
        written.extend(save_figure(fig, out / name))
        bar.update(1)
    # (a)'s figures from the exact-sensor run, compared byte for byte with the ones above.
    same_figures = _same_png(fig_torque_estimation_error(ra), fig_torque_estimation_error(ra_clean))
    same_figures &= _same_png(fig_tracking_errors(ra, rb), fig_tracking_errors(ra_clean, rb))
    bar.update(1)

    t_end = float(ra.t[-1])
    windows = ((0.0, t_end), (0.5 * t_end, t_end))
    comparison = compare_paper(ra, rb, result_a_clean=ra_clean, windows=windows)
    comparison["a_figures_identical_without_noise"] = same_figures
    comparison["b_exact_sensor"] = {
        label: summary_metrics(rb_clean, tuple(block["window"]))
        for label, block in comparison["windows"].items()
    }
    comparison["settings"] = {**timing, "studies": {k: s.to_dict() for k, s in studies.items()}}
    written.append(write_atomic(out / "metrics.json", json.dumps(comparison, indent=2) + "\n"))
    late = list(comparison["windows"])[-1]
    b_exact = comparison["b_exact_sensor"][late]
    markdown = (
        f"# The paper's study (Section V): controller (a) against controller (b)\n\n"
        f"Seed {args.seed}, {args.duration:g} s at {args.rate:g} Hz. Both controllers run with "
        "the same torque sensor fitted: noise of variance 0.05 (N m)^2 and a 0.5 N m step from "
        "t = 3 s. Controller (a) never reads it; (b) uses it in place of the observer.\n\n"
        + paper_table_markdown(comparison)
        + f"\nController (b) with an exact torque sensor, window {late}: RMS tracking error "
        f"{_fmt(b_exact['rms_e_q_norm'])} rad, chatter {_fmt(b_exact['chatter_total'])} u/s.\n"
    )
    written.append(write_atomic(out / "metrics.md", markdown))

    if not args.no_replay:
        for name in ("a", "b"):
            path = _save_replay(
                results[name], out / f"replay_{name}.html", f"Paper study, controller ({name})"
            )
            if path is not None:
                written.append(path)
            bar.update(1)
    bar.close()

    blocks = comparison["windows"]
    whole, last = blocks[list(blocks)[0]], blocks[late]
    print(f"Done in {elapsed:.1f} s of simulation (wall clock).")
    for key, label in (("a", "(a) torque observer"), ("b", "(b) torque sensor  ")):
        m, w = last[key], whole[key]
        print(
            f"  {label}: RMS tracking error {_fmt(m['rms_e_q_norm'], '.3e')} rad over {late} "
            f"({_fmt(w['rms_e_q_norm'], '.3e')} over the whole run), max "
            f"{_fmt(m['max_e_q_norm'], '.3e')} rad; RMS error of the torque it uses "
            f"{_fmt(m['rms_torque_error_norm'], '.3g')} N m; chatter "
            f"{_fmt(m['chatter_total'], '.3g')} u/s"
        )
    ratio = last["b_over_a"]
    print(
        f"  (b)/(a) over {late}: tracking error x{_fmt(ratio['rms_e_q_norm'], '.3g')}, chatter "
        f"x{_fmt(ratio['chatter_total'], '.3g')}, RMS input x{_fmt(ratio['rms_u_norm'], '.3g')}"
    )
    print(
        f"  (b) with an exact sensor: RMS tracking error {_fmt(b_exact['rms_e_q_norm'], '.3e')} "
        f"rad, chatter {_fmt(b_exact['chatter_total'], '.3g')} u/s over {late}"
    )
    theta = comparison["theta_hat_final"]
    print(
        f"  final theta_hat (masses, true {comparison['theta_true']}): (a) "
        f"{[round(float(x), 4) for x in theta['a']]}, (b) "
        f"{[round(float(x), 4) for x in theta['b']]}"
    )
    # The sufficient condition of the paper's proof, for the gains of the run (eq. (32)).
    from .control.lyapunov import gain_condition

    built = studies["a"].build()
    report = gain_condition(built.controller, built.trajectory, t_end=args.duration)
    condition = "satisfied" if report.satisfied else "NOT satisfied"
    print(
        f"  gain condition H1 > 0 of eq. (32) for the paper's gains: {condition}; smallest "
        f"eigenvalue {report.min_eigenvalue:.4g} (k_Jm = {report.k_Jm:.3g}, "
        f"k_JM = {report.k_JM:.3g} sampled over the joint range)"
    )
    same = comparison["a_identical_without_noise"]
    print(
        "  (a) with and without the sensor noise and fault: "
        + (
            "identical bit for bit (q, q_dot, tau, u and every logged signal"
            + ("; Figs. 1 and 2 byte-identical)" if same_figures else "; figures DIFFER)")
            if same
            else f"DIFFERENT: {', '.join(comparison['a_arrays_that_differ'])}"
        )
    )
    print(f"Wrote to {out}/: {_relative(written, out)}")
    return 0 if same and same_figures else 1


def _same_png(first: Any, second: Any) -> bool:
    import io

    buffers = []
    for fig in (first, second):
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=80)
        buffers.append(buf.getvalue())
    return buffers[0] == buffers[1]


# -- run ----------------------------------------------------------------------------------------
def _warn_missed_events(*studies: Study) -> None:
    """One warning line per event past the end of a run (a fault or payload that never comes)."""
    for message in dict.fromkeys(m for study in studies for m in study.missed_events()):
        print(f"adaptive-ctrl: warning: {message}", file=sys.stderr, flush=True)


def _study_overrides(study: Study, args: argparse.Namespace) -> Study:
    changes = {
        key: getattr(args, key)
        for key in ("seed", "duration", "rate")
        if getattr(args, key, None) is not None
    }
    return study.with_values(changes) if changes else study


_MARKDOWN_MARKUP = re.compile(r"([\\`*_\[\]<>#|~])")
_MARKDOWN_BLOCK = re.compile(r"^(\d*)([-+=.)])")


def _markdown_text(text: str) -> str:
    r"""``text`` as one Markdown paragraph that shows it as it is: no markup, no HTML.

    White space (line breaks too) is folded to single spaces, ``&`` becomes ``&amp;``, the
    characters that make markup anywhere (``\ ` * _ [ ] < > # | ~``) are escaped with a
    backslash, and so is a leading one that would start a list, a rule or a heading.
    """
    folded = " ".join(text.split()).replace("&", "&amp;")
    return _MARKDOWN_BLOCK.sub(r"\1\\\2", _MARKDOWN_MARKUP.sub(r"\\\1", folded))


def _metrics_markdown(study: Study, metrics: dict[str, dict[str, Any]]) -> str:
    lines = [
        f"# {_markdown_text(study.name)}",
        "",
        _markdown_text(study.description),
        "",
        f"{_markdown_text(study.robot.source)}, {study.controller.kind}, "
        f"{study.trajectory.kind} trajectory, "
        f"{study.duration:g} s at {study.rate:g} Hz, seed {study.seed}.",
        "",
    ]
    first = next(iter(metrics.values()), {})
    units = list(first.get("e_q_by_unit") or [first.get("e_q_unit", "rad")])
    error_columns = [f"RMS ‖e_q‖ [{u}]" for u in units] + [f"max ‖e_q‖ [{u}]" for u in units]
    lines += [
        f"| window | {' | '.join(error_columns)} | RMS torque error [N m] | RMS ‖u‖ | "
        "chatter [u/s] |",
        "| --- |" + " ---: |" * (len(error_columns) + 3),
    ]
    for label, m in metrics.items():
        parts = m.get("e_q_by_unit") or {units[0]: m}
        errors = [_fmt(parts[u]["rms_e_q_norm"]) for u in units]
        errors += [_fmt(parts[u]["max_e_q_norm"]) for u in units]
        lines.append(
            f"| {label} | {' | '.join(errors)} | "
            f"{_fmt(m['rms_torque_error_norm'])} | {_fmt(m['rms_u_norm'])} | "
            f"{_fmt(m['chatter_total'])} |"
        )
    return "\n".join(lines) + "\n"


def _tracking(metrics: dict[str, Any], key: str) -> str:
    """A tracking-error figure with its unit; per unit for an arm with rad and m joints."""
    parts = metrics.get("e_q_by_unit")
    if parts:
        return ", ".join(f"{_fmt(v[key], '.3e')} {unit}" for unit, v in parts.items())
    return f"{_fmt(metrics[key], '.3e')} {metrics.get('e_q_unit', 'rad')}"


def _parameters_markdown(parameters: dict[str, Any] | None) -> str:
    if parameters is None:
        return ""
    lines = [
        "",
        "Adapted parameters at the end of the run (true values from the URDF):",
        "",
        "| parameter | true | final | relative error | relative to |",
        "| --- | ---: | ---: | ---: | --- |",
    ]
    for name, p in parameters["parameters"].items():
        lines.append(
            f"| {name} | {_fmt(p['true'])} | {_fmt(p['final'])} | {_fmt(p['relative_error'])} "
            f"| {p.get('relative_to', 'true value')} |"
        )
    law = parameters.get("adaptation") or {}
    if law:
        lines += [
            "",
            f"Adaptation law: {law.get('law')}; the projection acted in "
            f"{law.get('projections', 0)} periods (largest move {_fmt(law.get('max_distance'))}).",
        ]
        left = law.get("first_nonphysical_time")
        if "first_nonphysical_time" in law:
            lines.append(
                "The estimates stayed physically consistent throughout."
                if left is None
                else f"The estimates left the physically consistent set at t = {left:g} s."
            )
    return "\n".join(lines) + "\n"


def _run(args: argparse.Namespace) -> int:
    from .exceptions import SimulationDiverged
    from .studies import Study, write_atomic

    study = _study_overrides(Study.from_toml(args.study), args)
    if args.out:
        out = _out_dir(args.out)
    elif study.outputs.dir:
        out = _out_dir(study.outputs.dir, f"outputs.dir of {args.study}")
    else:
        out = _out_dir(Path("results") / study.name)
    written: list[Path] = []
    try:
        written.append(write_atomic(out / "study.toml", study.to_toml()))
    except OSError as err:
        raise _write_failed(err, out, written, None, study, "") from err
    _warn_missed_events(study)
    print(f"Running {study!r} ...", flush=True)
    start = time.perf_counter()
    try:
        result = study.run(progress=args.progress)
    except SimulationDiverged as err:
        if err.result is not None and len(err.result) > 0:
            try:
                written.append(err.result.save(out / "result_partial.npz"))
            except OSError as failure:
                raise _write_failed(
                    failure, out, written, err.result, study, "result_partial.npz"
                ) from failure
        print(f"adaptive-ctrl: the run diverged: {err}", file=sys.stderr)
        print(f"Wrote to {out}/: {_relative(written, out)}")
        return 1
    elapsed = time.perf_counter() - start
    try:
        metrics, parameters = _write_run(args, study, result, out, written)
    except OSError as err:
        raise _write_failed(err, out, written, result, study, "result.npz") from err
    print(f"Done in {elapsed:.1f} s ({len(result)} samples).")
    for label, m in metrics.items():
        print(
            f"  {label}: RMS tracking error {_tracking(m, 'rms_e_q_norm')}, max "
            f"{_tracking(m, 'max_e_q_norm')}, RMS torque error "
            f"{_fmt(m['rms_torque_error_norm'], '.3g')} N m, chatter "
            f"{_fmt(m['chatter_total'], '.3g')} u/s"
        )
    if parameters is not None:
        entries = parameters["parameters"]
        worst = max(entries, key=lambda name: entries[name]["relative_error"])
        products = any(p.get("relative_to", "true value") != "true value" for p in entries.values())
        print(
            f"  parameters: largest relative error {parameters['max_relative_error']:.3g} "
            f"({worst}), RMS {parameters['rms_relative_error']:.3g} (of {len(entries)}"
            + (
                "; products of inertia relative to their body's largest moment)"
                if products
                else ")"
            )
        )
    print(f"Wrote to {out}/: {_relative(written, out)}")
    return 0


def _write_run(
    args: argparse.Namespace, study: Study, result: Result, out: Path, written: list[Path]
) -> tuple[dict[str, Any], dict[str, Any] | None]:
    """Write the outputs of a finished run into ``out`` (appending to ``written``).

    Returns:
        The metrics by window label, and those of the adapted parameters (None if none).
    """
    from .studies import parameter_metrics, summary_metrics, write_atomic
    from .viz.plotting import fig_parameter_error, plot_result, save_figure

    outputs = study.outputs
    t_end = float(result.t[-1])
    metrics = {}
    for t0, t1 in study.metric_windows():
        window = (t0, min(t1, t_end))
        metrics[f"[{window[0]:g}, {window[1]:g}] s"] = summary_metrics(result, window)
    parameters = parameter_metrics(result)

    def write_metrics() -> list[Path]:
        document = metrics if parameters is None else {**metrics, "parameters": parameters}
        markdown = _metrics_markdown(study, metrics) + _parameters_markdown(parameters)
        return [
            write_atomic(out / "metrics.json", json.dumps(document, indent=2) + "\n"),
            write_atomic(out / "metrics.md", markdown),
        ]

    def replay() -> list[Path]:
        path = _save_replay(result, out / "replay.html", study.name)
        return [] if path is None else [path]

    tasks: list[tuple[str, Callable[[], list[Path]]]] = []
    if outputs.result:
        tasks.append(("result.npz", lambda: [result.save(out / "result.npz")]))
    if outputs.metrics:
        tasks.append(("metrics", write_metrics))
    if outputs.figures:
        overview = out / "overview"
        tasks.append(("overview", lambda: save_figure(plot_result(result, t_from=0.05), overview)))
        if parameters is not None:
            figure = out / "parameters"
            tasks.append(("parameters", lambda: save_figure(fig_parameter_error(result), figure)))
    if outputs.replay and not args.no_replay:
        tasks.append(("replay.html", replay))
    with progress_bar(len(tasks), "writing", "output", args.progress, leave=False) as bar:
        for label, task in tasks:
            bar.set_postfix_str(label, refresh=True)
            written.extend(task())
            bar.update(1)
    return metrics, parameters


def _write_failed(
    err: OSError, out: Path, written: list[Path], result: Result | None, study: Study, name: str
) -> OutputWriteError:
    """The one-line error of an output that cannot be written, after keeping the run elsewhere.

    The computed run (``result``, if any) is saved as ``name`` into a new folder of the system's
    temporary folder when it is not already in ``out``; the message says where, or that it is
    lost because it fits nowhere.
    """
    import tempfile

    from .exceptions import OutputWriteError
    from .studies import write_atomic

    reason = err.strerror or str(err)
    before = f" Written before the error: {_relative(written, out)}." if written else ""
    if result is None:
        return OutputWriteError(f"cannot write into '{out}' ({reason}); nothing was run.{before}")
    if out / name in written:
        kept = f"the computed run is in '{out / name}'"
    else:
        folder = None
        try:
            folder = Path(tempfile.mkdtemp(prefix=f"adaptive-ctrl-{study.name}-"))
            result.save(folder / name)
            write_atomic(folder / "study.toml", study.to_toml())
            kept = f"the computed run is saved to '{folder / name}' instead"
        except OSError as again:
            where = folder if folder is not None else tempfile.gettempdir()
            kept = (
                f"the computed run ({len(result)} samples) is lost: it cannot be saved in "
                f"'{where}' either ({again.strerror or again})"
            )
    return OutputWriteError(f"cannot write into '{out}' ({reason}); {kept}.{before}")


# -- margins ------------------------------------------------------------------------------------
def _margins(args: argparse.Namespace) -> int:
    from .studies import Study
    from .studies.robustness import margins

    study = Study.from_toml(args.study)
    _warn_missed_events(study)
    out = _out_dir(args.out if args.out else Path("results") / f"{study.name}_margins")
    steps = 3 if args.quick else 5
    print(f"Margins of {study!r} ({steps} bisection steps per axis) ...", flush=True)
    report = margins(
        study,
        bound=args.bound,
        steps=steps,
        workers=args.workers,
        executor=_executor(args),
        scheduler=args.scheduler,
        progress=args.progress,
        security=args.scheduler_security,
    )
    written = report.write(out)
    print(
        f"Nominal RMS ||e_q|| {report.nominal_rms:.3e} rad; bound {report.bound:.3e} rad; "
        f"{report.simulations} simulations in {report.elapsed_s:.1f} s."
    )
    for axis in report.axes:
        at = ">= " if axis["at_cap"] else ""
        print(f"  {axis['name']:>15}: margin {at}{axis['margin']:.4g} (cap {axis['cap']:.4g})")
    failed = [c["label"] for c in report.corners if not c["passed"]]
    print(
        f"  corners: {len(report.corners) - len(failed)} of {len(report.corners)} pass"
        + (f"; failing: {', '.join(failed)}" if failed else "")
    )
    print(f"Wrote to {out}/: {_relative(written, out)}")
    return 0


# -- sweep --------------------------------------------------------------------------------------
def _executor(args: argparse.Namespace) -> str:
    if args.executor is not None:
        return str(args.executor)
    return "dask" if args.scheduler is not None else "process"


def _markdown_table(rows: list[dict[str, Any]], columns: Sequence[tuple[str, str]]) -> str:
    lines = [
        "| " + " | ".join(title for _, title in columns) + " |",
        "| " + " | ".join("---" for _ in columns) + " |",
    ]
    for row in rows:
        cells = [row[key] if isinstance(row[key], str) else _fmt(row[key]) for key, _ in columns]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _run_sweep_command(
    sweep: Any, out: Path, args: argparse.Namespace
) -> tuple[Any, list[Path], float]:
    """Run the sweep into ``out/runs``; on Ctrl-C or SIGTERM say what is stored, then stop.

    Ctrl-C ends the command with status 130 (as before), SIGTERM with 143 (128 + 15, what a
    shell reports for a process that SIGTERM killed); either way the worker processes are ended
    and a rerun of the same command finishes the other runs.
    """
    from .exceptions import SweepTerminated
    from .studies import count_stored, run_sweep
    from .studies.sweeps import _check_scheduler

    executor = _executor(args)
    _check_scheduler(executor, args.scheduler, args.scheduler_security)
    store = out / "runs"
    total = len(sweep)
    print(
        f"{sweep!r}: running on {executor}"
        + (f" at {args.scheduler}" if args.scheduler is not None else "")
        + f"; finished runs are stored in {store}/ (rerun to resume) ...",
        flush=True,
    )
    start = time.perf_counter()
    try:
        df = run_sweep(
            sweep,
            store,
            executor=executor,
            scheduler=args.scheduler,
            max_workers=args.workers,
            keep_results=args.keep_results,
            progress=args.progress,
            security=args.scheduler_security,
        )
    except KeyboardInterrupt as err:
        stored = count_stored(sweep, store, keep_results=args.keep_results)
        print(
            f"\nInterrupted: {stored} of {total} runs are stored in {store}/; run the same "
            "command again to finish the others.",
            file=sys.stderr,
            flush=True,
        )
        if isinstance(err, SweepTerminated):
            print("adaptive-ctrl: terminated (SIGTERM).", file=sys.stderr, flush=True)
            raise SystemExit(143) from None
        raise
    elapsed = time.perf_counter() - start
    cached = int(df["cached"].sum())
    print(
        f"{total} runs ({cached} read from the store, {total - cached} executed) in "
        f"{elapsed:.1f} s; {int((df['status'] != 'ok').sum())} diverged."
    )
    from .studies import write_atomic

    csv = write_atomic(out / "sweep.csv", df.to_csv(index=False))
    return df, [csv], elapsed


def _sweep_noise(args: argparse.Namespace) -> int:
    from .studies import noise_figures, noise_sensitivity, noise_summary, write_atomic
    from .viz.plotting import save_figure

    out = _out_dir(args.out)
    sweep = noise_sensitivity(
        levels=args.levels,
        fault_sizes=args.faults,
        seeds=args.seeds,
        duration=args.duration,
        rate=args.rate,
        fault_time=args.fault_time,
    )
    df, written, _ = _run_sweep_command(sweep, out, args)
    summary = noise_summary(df)
    rows = summary.to_dict("records")
    half = 0.5 * args.duration
    text = (
        "# Noise sensitivity: controllers (a) and (b) against the torque sensor\n\n"
        f"Paper study, {args.duration:g} s at {args.rate:g} Hz; torque-sensor noise std and a "
        f"bias step (fault) from t = {args.fault_time:g} s; seeds {list(args.seeds)}. "
        f"Metrics over [{half:g}, {args.duration:g}] s, mean ± std (min-max) over the seeds.\n\n"
        + _markdown_table(
            [
                {
                    **r,
                    "rms": f"{_fmt(r['rms_e_q_mean'], '.3e')} ± {_fmt(r['rms_e_q_std'], '.1e')}",
                    "chatter": f"{_fmt(r['chatter_mean'], '.4g')} "
                    f"({_fmt(r['chatter_min'], '.4g')}-{_fmt(r['chatter_max'], '.4g')})",
                }
                for r in rows
            ],
            (
                ("controller", "controller"),
                ("noise_std", "noise std [N m]"),
                ("fault", "fault [N m]"),
                ("rms", "RMS ‖e_q‖ [rad]"),
                ("chatter", "chatter [u/s]"),
                ("seeds", "runs"),
            ),
        )
    )
    written.append(write_atomic(out / "noise.md", text))
    written.append(write_atomic(out / "noise_summary.csv", summary.to_csv(index=False)))
    for name, fig in noise_figures(df).items():
        written.extend(save_figure(fig, out / f"noise_vs_{name}"))
    print(text.split("\n\n", 2)[-1].rstrip())
    print(f"Wrote to {out}/: {_relative(written, out)} and runs/")
    return 0


def _sweep_any_arm(args: argparse.Namespace) -> int:
    from .studies import any_arm_figure, any_arm_sweep, any_arm_table, write_atomic
    from .viz.plotting import save_figure

    out = _out_dir(args.out)
    sweep = any_arm_sweep(
        args.arms, args.controllers, args.seeds, duration=args.duration, rate=args.rate
    )
    df, written, _ = _run_sweep_command(sweep, out, args)
    table = any_arm_table(df)
    half = 0.5 * args.duration
    text = (
        "# Every fixed-base arm: the paper's controllers against the baselines\n\n"
        f"{args.duration:g} s at {args.rate:g} Hz, seeds {list(args.seeds)}: every inertial "
        "parameter 20 % too large (adapted by (a), (b) and Slotine-Li), the URDF's friction in "
        "the plant, a torque source of bandwidth 20 pi, a random spline in the middle of the "
        "joint ranges. (a) and (b) take their gains from the arm (BacksteppingGains.for_arm); "
        "the baselines have fixed gains. RMS ‖e_q‖ [rad] over "
        f"[{half:g}, {args.duration:g}] s and the peak |u_i| of the run (peak u).\n\n"
        + _markdown_table(table.to_dict("records"), [(c, c) for c in table.columns])
    )
    written.append(write_atomic(out / "any_arm.md", text))
    written.append(write_atomic(out / "any_arm.csv", table.to_csv(index=False)))
    written.extend(save_figure(any_arm_figure(df), out / "any_arm"))
    print(text.split("\n\n", 2)[-1].rstrip())
    print(f"Wrote to {out}/: {_relative(written, out)} and runs/")
    return 0


def _parse_vary(items: Sequence[str]) -> dict[str, list[Any]]:
    from .exceptions import StudyError

    grid: dict[str, list[Any]] = {}
    for item in items:
        path, sep, values = item.partition("=")
        if not sep or not path:
            raise StudyError(f"--vary {item!r}: expected PATH=V1,V2,... (e.g. seed=0,1).")
        try:
            parsed = tomllib.loads(f"v = [{values}]")["v"]
        except tomllib.TOMLDecodeError as err:
            raise StudyError(
                f"--vary {item!r}: the values must be TOML values separated by commas (quote "
                f'strings: controller.kind="pd_gravity","computed_torque"): {err}'
            ) from err
        grid[path.strip()] = parsed
    return grid


def _sweep_study(args: argparse.Namespace) -> int:
    from .studies import Study, Sweep

    base = _study_overrides(Study.from_toml(args.study), args)
    out = _out_dir(args.out or Path("results") / f"{base.name}_sweep")
    windows = {f"w{i}": w for i, w in enumerate(base.metric_windows())}
    sweep = Sweep(base, _parse_vary(args.vary), seeds=args.seeds, windows=windows)
    _warn_missed_events(*(run.study for run in sweep.runs()))
    df, written, _ = _run_sweep_command(sweep, out, args)
    columns = [c for c in df.columns if c.endswith("rms_e_q_norm") or c.endswith("chatter_total")]
    show = ["seed", *sweep.grid, "status", *columns]
    if "nonphysical_at" in df.columns and df["nonphysical_at"].notna().any():
        show.insert(show.index("status") + 1, "nonphysical_at")
    with_pandas = df[[c for c in dict.fromkeys(show) if c in df.columns]]
    print(with_pandas.to_string(index=False))
    print("windows: " + ", ".join(f"{k} = [{v[0]:g}, {v[1]:g}] s" for k, v in windows.items()))
    print(f"Wrote to {out}/: {_relative(written, out)} and runs/")
    return 0


# -- the parser ---------------------------------------------------------------------------------
def _add_sweep_options(p: argparse.ArgumentParser, *, keep_results: bool = True) -> None:
    def workers(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = 0
        if value < 1:
            raise argparse.ArgumentTypeError(
                f"--workers must be an integer >= 1 (the number of worker processes); got {text!r}"
            )
        return value

    p.add_argument(
        "--executor",
        choices=("process", "dask", "serial"),
        default=None,
        help="where the runs execute (default: process, or dask with --scheduler)",
    )

    def address(text: str) -> str:
        if not text.strip():
            raise argparse.ArgumentTypeError(
                f"--scheduler needs a Dask scheduler address such as tcp://10.0.0.5:8786; got "
                f"{text!r} (leave --scheduler out to run on this machine)"
            )
        return text

    p.add_argument(
        "--scheduler",
        type=address,
        default=None,
        help="a Dask scheduler address, e.g. tcp://10.0.0.5:8786 or tls://... (it must answer "
        "within 5 s)",
    )
    p.add_argument(
        "--scheduler-security",
        default=None,
        metavar="FILE",
        help="a TOML file of the scheduler's TLS settings: tls_ca_file, tls_client_cert, "
        "tls_client_key, require_encryption (default: Dask's configuration)",
    )
    p.add_argument(
        "--workers", type=workers, default=None, help="worker processes (default: the CPU count)"
    )
    if keep_results:
        p.add_argument("--keep-results", action="store_true", help="store every run's Result too")
    _add_progress_option(p)


def _add_progress_option(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--progress",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="progress bars on stderr (default: on a terminal, off in CI or when piped)",
    )


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="adaptive-ctrl",
        description="Adaptive backstepping control of robot arms with actuator dynamics.",
    )
    sub = parser.add_subparsers(dest="command", required=True)

    rep = sub.add_parser(
        "reproduce",
        help="reproduce the paper's study: Figs. 1-4, the metrics table and the saved runs",
        description="Run the paper's Section V with controllers (a) and (b) (and both with an "
        "exact torque sensor), and write Figs. 1-3 of the paper and Fig. 4 (the Lyapunov "
        "function along run (a)) as PNG and SVG, metrics.md, metrics.json, the runs (a.npz, "
        "b.npz, ...), the study files and HTML replays to --out.",
    )
    rep.add_argument("--out", default="results/paper", help="output folder (default: %(default)s)")
    rep.add_argument("--seed", type=int, default=0, help="sensor-noise seed (default: 0)")
    rep.add_argument("--duration", type=float, default=10.0, help="run length [s] (default: 10)")
    rep.add_argument("--rate", type=float, default=1000.0, help="control rate [Hz] (default: 1000)")
    rep.add_argument(
        "--workers",
        type=int,
        default=None,
        help="processes (default: up to 4, and 1, in process, on 2 cores or fewer)",
    )
    rep.add_argument("--no-replay", action="store_true", help="skip the HTML replays")
    _add_progress_option(rep)
    rep.set_defaults(func=_reproduce)

    run = sub.add_parser(
        "run",
        help="run a study file",
        description="Run a study file (TOML; see the examples in studies/) and write the study, "
        "the Result, its metrics, an overview figure and an HTML replay.",
    )
    run.add_argument("study", help="the study file (.toml)")
    run.add_argument(
        "--out", default=None, help="output folder (default: outputs.dir or results/<name>)"
    )
    run.add_argument("--seed", type=int, default=None, help="override the study's seed")
    run.add_argument("--duration", type=float, default=None, help="override the duration [s]")
    run.add_argument("--rate", type=float, default=None, help="override the control rate [Hz]")
    run.add_argument("--no-replay", action="store_true", help="skip the HTML replay")
    _add_progress_option(run)
    run.set_defaults(func=_run)

    sweep = sub.add_parser("sweep", help="run a grid of studies (resumable)")
    kinds = sweep.add_subparsers(dest="sweep", required=True)
    noise = kinds.add_parser(
        "noise",
        help="controllers (a) and (b) against torque-sensor noise and fault size",
        description="The paper's study swept over the torque sensor's noise level and fault "
        "size, for controllers (a) and (b) and several seeds. Writes sweep.csv, noise.md, "
        "noise_summary.csv and the figures noise_vs_noise_level and noise_vs_fault_size; every "
        "run is stored in runs/ as it finishes, so an interrupted sweep resumes.",
    )
    noise.add_argument(
        "--out", default="results/noise", help="output folder (default: %(default)s)"
    )
    noise.add_argument(
        "--levels", type=float, nargs="+", default=[0.0, 0.1, math.sqrt(0.05), 0.5],
        help="torque noise std [N m] (default: 0 0.1 0.2236 0.5; the paper's is 0.2236)",
    )  # fmt: skip
    noise.add_argument(
        "--faults", type=float, nargs="+", default=[0.0, 0.5, 1.0],
        help="bias steps [N m] (default: 0 0.5 1)",
    )  # fmt: skip
    noise.add_argument("--fault-time", type=float, default=3.0, help="fault start [s] (default: 3)")
    noise.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], help="(default: 0 1 2)")
    noise.add_argument("--duration", type=float, default=10.0, help="run length [s] (default: 10)")
    noise.add_argument("--rate", type=float, default=1000.0, help="control rate [Hz]")
    _add_sweep_options(noise)
    noise.set_defaults(func=_sweep_noise)
    from .studies import ANY_ARM_CONTROLLERS, FIXED_BASE_ARMS

    arms = kinds.add_parser(
        "any-arm",
        help="every fixed-base arm against the paper's controllers and the baselines",
        description="Controllers (a) and (b) with the gains they pick for each arm, computed "
        "torque, Slotine-Li and PD + gravity, on every fixed-base arm of example-robot-data. "
        "Writes any_arm.md, any_arm.csv and the figure any_arm.png/.svg; every run is stored as "
        "it finishes (rerun to resume).",
    )
    arms.add_argument(
        "--out", default="results/any_arm", help="output folder (default: %(default)s)"
    )
    arms.add_argument(
        "--arms", nargs="+", default=list(FIXED_BASE_ARMS), help="(default: every fixed-base arm)"
    )
    arms.add_argument(
        "--controllers", nargs="+", default=list(ANY_ARM_CONTROLLERS),
        choices=list(ANY_ARM_CONTROLLERS), help="(default: all five)",
    )  # fmt: skip
    arms.add_argument("--seeds", type=int, nargs="+", default=[0], help="(default: 0)")
    arms.add_argument("--duration", type=float, default=5.0, help="run length [s] (default: 5)")
    arms.add_argument("--rate", type=float, default=1000.0, help="control rate [Hz]")
    _add_sweep_options(arms)
    arms.set_defaults(func=_sweep_any_arm)
    grid = kinds.add_parser(
        "study",
        help="any grid over a study file",
        description="Sweep a study file over values at dotted key paths, e.g. "
        "--vary sensors.tau.noise_std=0,0.1,0.2 --vary controller.gains.K_s=2,5.",
    )
    grid.add_argument("study", help="the study file (.toml)")
    grid.add_argument(
        "--vary", action="append", default=[], metavar="PATH=V1,V2",
        help="a key path and its values (TOML values, comma-separated); repeatable",
    )  # fmt: skip
    grid.add_argument("--seeds", type=int, nargs="+", default=[0], help="(default: 0)")
    grid.add_argument("--out", default=None, help="output folder (default: results/<name>_sweep)")
    grid.add_argument("--duration", type=float, default=None, help="override the duration [s]")
    grid.add_argument("--rate", type=float, default=None, help="override the control rate [Hz]")
    _add_sweep_options(grid)
    grid.set_defaults(func=_sweep_study)

    marg = sub.add_parser(
        "margins",
        help="how robust is the controller: margins per axis, the uncertainty set's corners",
        description="Bisect, for each way the true system may differ from the model (friction, "
        "actuator bandwidth and gain, delay, encoder resolution, velocity noise, payload), the "
        "largest difference the study's controller takes before it diverges or its RMS "
        "tracking error exceeds the bound; run every corner of the study's [uncertainty] set "
        "(default: a typical real arm); and estimate stability from the linearised one-period "
        "map. Writes margins.md, margins.json and margins.png/.svg to --out.",
    )
    marg.add_argument("study", help="the study file (.toml)")
    marg.add_argument("--out", default=None, help="output folder (default: results/<name>_margins)")
    marg.add_argument(
        "--bound",
        type=float,
        default=None,
        help="the RMS tracking error [rad] a case must meet (default: max(2 x nominal, 5e-3))",
    )
    marg.add_argument(
        "--quick", action="store_true", help="3 bisection steps per axis instead of 5"
    )
    _add_sweep_options(marg, keep_results=False)
    marg.set_defaults(func=_margins)

    warm = sub.add_parser(
        "warmup",
        help="compile the controller kernel now (it is cached for later runs)",
        description="Compile the compiled step of controllers (a) and (b) for this machine, or "
        "load it from numba's cache; prints where the cache is and how long it took.",
    )
    warm.set_defaults(func=_warmup)

    check = sub.add_parser(
        "check-urdf",
        help="audit a robot's inertia and check its model against Pinocchio",
        description="Load a robot (refusing a URDF that is malformed, has a closed loop, a "
        "floating, planar or mimic joint, a zero axis or no moving joint), audit the inertia of "
        "every moving body (mass > 0, positive-definite inertia, triangle inequality) and, if "
        "the audit passes, compare the non-minimal model with Pinocchio (CRBA, gravity, RNEA, "
        "J_dot, J+ J) at random configurations. --lock, --lock-gripper and --tip lock joints "
        "(a gripper, the rest of a tree); --repair moves inertias within a tolerance of the "
        "physical set into it and --out writes the repaired URDF. Exits 0 if every check "
        "passes, 1 if one fails, 2 if the robot cannot be loaded.",
    )
    check.add_argument("source", help="URDF path, bundled robot or example-robot-data name")
    check.add_argument(
        "--samples", type=_sample_count, default=5,
        help="random configurations of the model checks, >= 1 (default: %(default)s)",
    )  # fmt: skip
    check.add_argument(
        "--seed", type=int, default=0, help="seed of the configurations (default: %(default)s)"
    )
    check.add_argument(
        "--show-jacobian", action="store_true",
        help="print J at the neutral configuration (default: %(default)s)",
    )  # fmt: skip
    check.add_argument(
        "--lock", nargs="+", action="extend", default=[], metavar="JOINT[=VALUE]",
        help="lock joints (at VALUE [rad or m], default 0 or the nearest limit); replaces the "
        "robot's default locks (default: the robot's, e.g. the Panda's fingers)",
    )  # fmt: skip
    check.add_argument(
        "--lock-gripper", action="store_true",
        help="lock every gripper: each chain of mimic joints and the joints of the bodies it "
        "carries (default: %(default)s)",
    )  # fmt: skip
    check.add_argument(
        "--tip", default=None, metavar="LINK",
        help="keep the one chain of a tree that ends at LINK; lock every other joint "
        "(default: the whole tree)",
    )  # fmt: skip
    check.add_argument(
        "--repair", nargs="?", type=_tolerance, const=0.01, default=None, metavar="TOL",
        help="move every body within TOL (relative, Frobenius norm; 0.01 if no TOL is given) "
        "of the physical inertias to the nearest one, and report how far (default: off)",
    )  # fmt: skip
    check.add_argument(
        "--out", default=None, metavar="FIXED.urdf",
        help="with --repair: write the repaired URDF there (default: none)",
    )  # fmt: skip
    check.set_defaults(func=_check_urdf)

    schema = sub.add_parser(
        "schema",
        help="print the JSON Schema of a study file",
        description="Print the JSON Schema (draft 2020-12) of a study file, so that an editor "
        "can complete and check study files: save it, e.g. as study.schema.json, and put "
        "'#:schema ./study.schema.json' on the first line of a study (taplo, Even Better TOML).",
    )
    schema.set_defaults(func=_schema)

    modify = sub.add_parser(
        "modify-urdf",
        help="write a copy of a robot's URDF with scaled link masses or a payload link",
        description="Write a copy of a robot's URDF in which link masses are scaled (with their "
        "rotational inertia, unless --keep-inertia) and/or a payload link is welded to a link, "
        "for a plant that differs from the model the controller keeps. Mesh paths become "
        "absolute; every other element is kept. Gravity and locked joints are not part of a "
        "URDF: give them again when loading the copy.",
    )
    modify.add_argument("source", help="URDF path, bundled robot or example-robot-data name")
    modify.add_argument("--out", required=True, help="the URDF file to write (its folder exists)")
    modify.add_argument(
        "--mass-scale", type=float, default=1.0,
        help="factor on every link's mass (default: %(default)s)",
    )  # fmt: skip
    modify.add_argument(
        "--link-mass-scale", action="append", default=[], metavar="LINK=FACTOR",
        help="a further factor on one link's mass; repeat for more links (default: none)",
    )  # fmt: skip
    modify.add_argument(
        "--keep-inertia", action="store_true",
        help="keep each link's rotational inertia about its CoM (default: scaled with the mass)",
    )  # fmt: skip
    modify.add_argument(
        "--payload", nargs=2, metavar=("LINK", "MASS"), default=None,
        help="weld a payload of MASS [kg] to LINK (default: none)",
    )  # fmt: skip
    modify.add_argument(
        "--payload-com", nargs=3, type=float, metavar=("X", "Y", "Z"), default=None,
        help="the payload's CoM in LINK's frame [m] (default: its origin)",
    )  # fmt: skip
    modify.add_argument(
        "--payload-inertia", nargs=3, type=float, metavar=("IXX", "IYY", "IZZ"), default=None,
        help="the payload's principal moments about its CoM [kg m^2] (default: a point mass)",
    )  # fmt: skip
    modify.set_defaults(func=_modify_urdf)
    return parser


def _schema(args: argparse.Namespace) -> int:
    from .studies import study_json_schema

    print(json.dumps(study_json_schema(), indent=2))
    return 0


def _warmup(args: argparse.Namespace) -> int:
    from .control import compiled

    if not compiled.available():
        print("numba is not installed: the controllers run their numpy step.", file=sys.stderr)
        return 1
    seconds = compiled.warmup()
    print(f"controller kernel ready in {seconds:.1f} s ({compiled.cache_folder()}).")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit status.

    0: done (every check passed); 1: the command ran, but a run diverged or a check failed;
    2: an error (bad input: the message says what); 130: interrupted.
    """
    from .exceptions import SimulationDiverged

    args = _parser().parse_args(argv)
    try:
        return int(args.func(args))
    except SimulationDiverged as err:
        print(f"adaptive-ctrl: the run diverged: {err}", file=sys.stderr)
        return 1
    except AdaptiveCtrlError as err:
        print(f"adaptive-ctrl: error: {err}", file=sys.stderr)
        return 2
    except OSError as err:
        if err.errno not in (errno.ENOSPC, errno.EDQUOT):
            raise
        where = f" writing '{err.filename}'" if err.filename else ""
        print(
            f"adaptive-ctrl: error: the disk is full{where} ({err.strerror}); the files written "
            "before stay as they are, and no file was left half-written.",
            file=sys.stderr,
        )
        return 2
    except KeyboardInterrupt:
        print("adaptive-ctrl: interrupted.", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
