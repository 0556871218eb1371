"""The adaptive-ctrl command: reproduce, run, sweep and check-urdf, on tiny runs."""

from __future__ import annotations

import contextlib
import errno
import html
import io
import json
import re
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from adaptive_ctrl.cli import main
from adaptive_ctrl.exceptions import StudyError
from adaptive_ctrl.sim.results import Result
from adaptive_ctrl.studies import Study, paper_study

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def reproduced(tmp_path_factory):
    """`adaptive-ctrl reproduce` for 0.3 s, in process, with the HTML replays."""
    import contextlib
    import io

    out = tmp_path_factory.mktemp("paper")
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        code = main(["reproduce", "--out", str(out), "--duration", "0.3", "--workers", "1"])
    _PRINTED["reproduce"] = printed.getvalue()
    return code, out


_PRINTED: dict[str, str] = {}


def test_reproduce_says_which_digital_step_it_uses(reproduced):
    """The paper's loop is digital, and its header names the step (docs/theory.md, s. 12)."""
    assert "a digital loop with the semi-implicit step" in _PRINTED["reproduce"]


def test_reproduce_writes_every_output(reproduced):
    """Figs. 1-3 in PNG and SVG, the metrics in JSON and Markdown, the runs, studies, replays."""
    code, out = reproduced
    assert code == 0
    names = {p.name for p in out.iterdir()}
    for stem in ("fig1_torque_estimation_error", "fig2_tracking_errors", "fig3_control_inputs"):
        assert {f"{stem}.png", f"{stem}.svg"} <= names
    assert {"metrics.json", "metrics.md", "a.npz", "b.npz", "a_clean.npz", "b_clean.npz"} <= names
    assert {"study_a.toml", "study_b.toml", "replay_a.html", "replay_b.html"} <= names
    assert not [n for n in names if n.startswith(".")]  # no temporary files left
    assert Study.from_toml(out / "study_a.toml") == paper_study("a", duration=0.3)


def test_reproduce_reports_that_a_ignores_the_sensor(reproduced):
    """metrics.json: both windows, ratios, and (a) identical with and without noise and fault."""
    _, out = reproduced
    metrics = json.loads((out / "metrics.json").read_text())
    assert list(metrics["windows"]) == ["[0, 0.3] s", "[0.15, 0.3] s"]
    block = metrics["windows"]["[0.15, 0.3] s"]
    assert set(block) == {"window", "a", "b", "b_over_a"}
    assert block["b_over_a"]["chatter_total"] > 10  # the noisy sensor shows in (b)'s input
    assert metrics["a_identical_without_noise"] is True
    assert metrics["a_figures_identical_without_noise"] is True
    assert metrics["a_arrays_that_differ"] == []
    a, a_clean = Result.load(out / "a.npz"), Result.load(out / "a_clean.npz")
    np.testing.assert_array_equal(a.q, a_clean.q)
    np.testing.assert_array_equal(a.u, a_clean.u)
    text = (out / "metrics.md").read_text()
    assert "| RMS tracking error ‖e_q‖ | rad |" in text and "identical, bit for bit" in text


def test_reproduce_is_deterministic_and_says_what_it_found(reproduced, tmp_path, capsys):
    """The same seed on a process pool writes the same metrics, figures and runs; stdout sums up."""
    _, first = reproduced
    capsys.readouterr()
    code = main(
        ["reproduce", "--out", str(tmp_path), "--duration", "0.3", "--workers", "2", "--no-replay"]
    )
    assert code == 0
    stdout = capsys.readouterr().out
    assert "(a) torque observer: RMS tracking error" in stdout
    assert "(b)/(a) over [0.15, 0.3] s" in stdout
    assert "identical bit for bit" in stdout
    for name in (
        "metrics.json",
        "metrics.md",
        "fig2_tracking_errors.png",
        "fig3_control_inputs.svg",
    ):
        assert (tmp_path / name).read_bytes() == (first / name).read_bytes(), name
    for name in ("a", "b"):
        ours, theirs = Result.load(tmp_path / f"{name}.npz"), Result.load(first / f"{name}.npz")
        for (key, x), (_, y) in zip(ours.arrays(), theirs.arrays(), strict=True):
            np.testing.assert_array_equal(x, y, err_msg=key)
    assert not (tmp_path / "replay_a.html").exists()


def test_out_that_is_a_file_is_refused_and_kept(tmp_path, capsys):
    """--out naming a file: exit 2, a clear error, and the file is untouched."""
    path = tmp_path / "notes.txt"
    path.write_text("my notes")
    assert main(["reproduce", "--out", str(path), "--duration", "0.1"]) == 2
    assert "exists and is a file" in capsys.readouterr().err
    assert path.read_text() == "my notes"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.txt"]


def _study_file(tmp_path: Path, **changes) -> Path:
    study = paper_study("a", duration=0.2).with_values(changes)
    path = tmp_path / "study.toml"
    path.write_text(study.to_toml())
    return path


def test_run_writes_the_study_outputs(tmp_path, capsys):
    """`run STUDY.toml` writes the study, the Result, metrics, the figures and a replay.

    The controller adapts parameters, so the metrics hold their final errors and a figure shows
    them over time.
    """
    path = _study_file(tmp_path, name="tiny")
    out = tmp_path / "out"
    assert main(["run", str(path), "--out", str(out), "--seed", "3"]) == 0
    names = {p.name for p in out.iterdir()}
    assert names == {
        "study.toml",
        "result.npz",
        "metrics.json",
        "metrics.md",
        "overview.png",
        "overview.svg",
        "parameters.png",
        "parameters.svg",
        "replay.html",
    }
    assert Study.from_toml(out / "study.toml").seed == 3
    result = Result.load(out / "result.npz")
    assert result.settings["study"]["name"] == "tiny" and len(result) == 201
    metrics = json.loads((out / "metrics.json").read_text())
    assert list(metrics) == ["[0, 0.2] s", "[0.1, 0.2] s", "parameters"]
    assert set(metrics["parameters"]["parameters"]) == {"link1.mass", "link2.mass"}
    assert "RMS tracking error" in capsys.readouterr().out


def test_run_honours_the_outputs_table(tmp_path):
    """outputs.figures/result/replay = false skip those files."""
    path = _study_file(tmp_path, **{"outputs.figures": False, "outputs.replay": False,
                                    "outputs.result": False})  # fmt: skip
    out = tmp_path / "out"
    assert main(["run", str(path), "--out", str(out)]) == 0
    assert {p.name for p in out.iterdir()} == {"study.toml", "metrics.json", "metrics.md"}


@pytest.mark.parametrize("command", ["run", "sweep"])
@pytest.mark.parametrize("name", ["../../escaped", "ABSOLUTE", "..", "a\\b"])
def test_a_study_name_never_writes_outside_results(tmp_path, monkeypatch, capsys, command, name):
    """The default output folders results/<name> and results/<name>_sweep stay in results/."""
    work = tmp_path / "work" / "deep"
    work.mkdir(parents=True)
    monkeypatch.chdir(work)
    if name == "ABSOLUTE":
        name = str(tmp_path / "absolute")
    path = work / "study.toml"
    toml = paper_study("a", duration=0.02).to_toml()
    path.write_text(toml.replace('name = "paper_a"', f"name = {json.dumps(name)}"))
    argv = (
        ["run", str(path), "--no-replay"]
        if command == "run"
        else ["sweep", "study", str(path), "--vary", "seed=1", "--executor", "serial"]
    )
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "study.toml: name: names the output folder results/<name>" in err
    assert f"got {name!r}" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["work"]
    assert sorted(p.name for p in work.iterdir()) == ["study.toml"]


def _without_warnings(err: str) -> str:
    """Standard error less the warnings (the tiny study's fault at 3 s is after its end)."""
    return "".join(
        line for line in err.splitlines(True) if not line.startswith("adaptive-ctrl: warning:")
    )


def _full_disk(monkeypatch, full: list[Path]) -> None:
    """Every write into the folders of ``full`` (but a study.toml) fails: No space left."""
    from adaptive_ctrl import _files

    write = _files.write_atomically

    def refuse(target, data):  # type: ignore[no-untyped-def]
        target = Path(target)
        if target.name != "study.toml" and any(target.is_relative_to(f) for f in full):
            raise OSError(errno.ENOSPC, "No space left on device")
        return write(target, data)

    monkeypatch.setattr(_files, "write_atomically", refuse)


def test_a_full_disk_keeps_the_computed_run_elsewhere(tmp_path, monkeypatch, capsys):
    """One line, exit 2, and the run saved in the system's temporary folder."""
    path = _study_file(tmp_path, name="tiny")
    out, spare = tmp_path / "out", tmp_path / "spare"
    spare.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(spare))
    _full_disk(monkeypatch, [out])
    assert main(["run", str(path), "--out", str(out), "--no-replay"]) == 2
    err = _without_warnings(capsys.readouterr().err)
    assert err.count("\n") == 1 and err.startswith("adaptive-ctrl: error: cannot write into ")
    assert "(No space left on device); the computed run is saved to '" in err
    assert err.endswith(" Written before the error: study.toml.\n")
    (kept,) = spare.glob("adaptive-ctrl-tiny-*/result.npz")
    assert f"'{kept}' instead." in err
    result = Result.load(kept)
    assert len(result) == 201 and result.settings["study"]["name"] == "tiny"
    assert Study.from_toml(kept.parent / "study.toml").name == "tiny"
    assert sorted(p.name for p in out.iterdir()) == ["study.toml"]


def test_a_full_disk_everywhere_says_the_run_is_lost(tmp_path, monkeypatch, capsys):
    path = _study_file(tmp_path, name="tiny")
    out, spare = tmp_path / "out", tmp_path / "spare"
    spare.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(spare))
    _full_disk(monkeypatch, [out, spare])
    assert main(["run", str(path), "--out", str(out), "--no-replay"]) == 2
    err = _without_warnings(capsys.readouterr().err)
    assert err.count("\n") == 1
    assert "the computed run (201 samples) is lost: it cannot be saved in '" in err
    assert "either (No space left on device). Written before the error: study.toml." in err


def test_a_full_disk_after_the_result_points_to_it(tmp_path, monkeypatch, capsys):
    """result.npz was written before the disk filled: the message says the run is there."""
    from adaptive_ctrl import _files

    path = _study_file(tmp_path, name="tiny")
    out = tmp_path / "out"
    write = _files.write_atomically

    def refuse_metrics(target, data):  # type: ignore[no-untyped-def]
        if Path(target).name == "metrics.json":
            raise OSError(errno.ENOSPC, "No space left on device")
        return write(target, data)

    monkeypatch.setattr(_files, "write_atomically", refuse_metrics)
    assert main(["run", str(path), "--out", str(out), "--no-replay"]) == 2
    err = capsys.readouterr().err
    assert f"the computed run is in '{out / 'result.npz'}'." in err
    assert err.endswith("Written before the error: study.toml, result.npz.\n")
    assert len(Result.load(out / "result.npz")) == 201


def test_a_full_disk_under_any_command_is_one_line(tmp_path, monkeypatch, capsys):
    """A sweep on a full disk: exit 2, one line; modify-urdf names its file."""
    path = _study_file(tmp_path)
    _full_disk(monkeypatch, [tmp_path])
    argv = ["sweep", "study", str(path), "--vary", "seed=0", "--out", str(tmp_path / "out"),
            "--executor", "serial"]  # fmt: skip
    assert main(argv) == 2
    err = _without_warnings(capsys.readouterr().err)
    assert err == (
        "adaptive-ctrl: error: the disk is full (No space left on device); the files written "
        "before stay as they are, and no file was left half-written.\n"
    )
    out = tmp_path / "heavy.urdf"
    assert main(["modify-urdf", "paper_2dof", "--mass-scale", "1.2", "--out", str(out)]) == 2
    err = _without_warnings(capsys.readouterr().err)
    assert err.count("\n") == 1 and f"cannot write '{out}'" in err and not out.exists()


def test_the_description_goes_into_metrics_md_as_text(tmp_path):
    """Markup and HTML in a study's description are escaped: the page shows the text as it is."""
    description = (
        "<script>alert(1)</script> | col | *bold* [x](javascript:alert(1)) &amp; `code`\n"
        "# not a heading\n- not a list\n1. not a list"
    )
    path = _study_file(tmp_path, name="x_*y*", description=description,
                       **{"outputs.figures": False, "outputs.replay": False})  # fmt: skip
    out = tmp_path / "out"
    assert main(["run", str(path), "--out", str(out)]) == 0
    lines = (out / "metrics.md").read_text().splitlines()
    assert lines[0] == "# x\\_\\*y\\*"
    text = lines[2]
    assert not re.search(r"(?<!\\)[<>*`|\[\]]", text)  # every markup character escaped
    assert not re.match(r"#|-|\d+\.", text)
    shown = html.unescape(re.sub(r"\\(.)", r"\1", text))  # what a Markdown viewer shows
    assert shown == " ".join(description.split())
    assert sum(line.startswith("| [") for line in lines) == 2  # the table's two windows


def test_run_reports_a_bad_study_by_its_key_path(tmp_path, capsys):
    """A bad study file: exit 2 and the file and key path in the message."""
    path = tmp_path / "bad.toml"
    path.write_text("[controller.gains]\nK_s = -5\n")
    assert main(["run", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "bad.toml: controller.gains.K_s: must be positive" in err


def test_run_keeps_the_partial_run_of_a_diverging_study(tmp_path, capsys):
    """A diverging study: exit 1, the error on stderr, the partial run saved."""
    path = _study_file(tmp_path, **{"controller.options.discretization": "euler"})
    out = tmp_path / "out"
    assert main(["run", str(path), "--out", str(out)]) == 1
    assert "diverged" in capsys.readouterr().err
    partial = Result.load(out / "result_partial.npz")
    assert 0 < len(partial) < 201


def test_sweep_noise_writes_tables_and_figures_and_resumes(tmp_path, capsys):
    """`sweep noise`: the runs store, sweep.csv, noise.md and figures; a rerun executes nothing."""
    argv = [
        "sweep", "noise", "--out", str(tmp_path), "--executor", "serial", "--levels", "0", "0.3",
        "--faults", "0", "--seeds", "0", "--duration", "0.2", "--fault-time", "0.05",
    ]  # fmt: skip
    assert main(argv) == 0
    first = capsys.readouterr().out
    assert "4 runs (0 read from the store, 4 executed)" in first
    names = {p.name for p in tmp_path.iterdir()}
    assert {"runs", "sweep.csv", "noise.md", "noise_summary.csv"} <= names
    assert {"noise_vs_noise_level.png", "noise_vs_fault_size.svg"} <= names
    assert len(list((tmp_path / "runs").glob("*.json"))) == 4
    assert "(b) torque sensor" in (tmp_path / "noise.md").read_text()
    assert main(argv) == 0
    assert "4 runs (4 read from the store, 0 executed)" in capsys.readouterr().out


def test_sweep_study_varies_key_paths(tmp_path, capsys):
    """`sweep study FILE --vary PATH=V1,V2`: the grid of a study file."""
    path = _study_file(tmp_path)
    out = tmp_path / "out"
    argv = ["sweep", "study", str(path), "--vary", "controller.gains.K_s=4.0,6.0",
            "--seeds", "0", "1", "--out", str(out), "--executor", "serial"]  # fmt: skip
    assert main(argv) == 0
    stdout = capsys.readouterr().out
    assert "4 runs" in stdout and "controller.gains.K_s" in stdout
    assert len(list((out / "runs").glob("*.json"))) == 4
    bad = ["sweep", "study", str(path), "--vary", "controller.gains.K_s", "--out", str(out)]
    assert main(bad) == 2
    assert "expected PATH=V1,V2" in capsys.readouterr().err


def test_a_sweep_runs_again_when_a_urdf_it_reads_changed(tmp_path, capsys, caplog):
    """Heavier links in the study's URDF: the stored run is stale, says why, and runs again."""
    urdf = tmp_path / "arm.urdf"
    urdf.write_text((ROOT / "robots" / "paper_2dof" / "paper_2dof.urdf").read_text())
    study = paper_study("a", duration=0.2).with_values({"robot.source": "arm.urdf"})
    path = tmp_path / "study.toml"
    path.write_text(study.to_toml().replace(f'"{tmp_path}/arm.urdf"', '"arm.urdf"'))
    out = tmp_path / "out"
    argv = ["sweep", "study", str(path), "--vary", "controller.gains.K_s=5.0", "--out", str(out),
            "--executor", "serial"]  # fmt: skip

    def rms() -> float:
        return float(np.genfromtxt(out / "sweep.csv", delimiter=",", names=True)["w0rms_e_q_norm"])

    assert main(argv) == 0
    assert "(0 read from the store, 1 executed)" in capsys.readouterr().out
    before = rms()
    assert main(argv) == 0
    assert "(1 read from the store, 0 executed)" in capsys.readouterr().out
    text = urdf.read_text()
    assert text.count('<mass value="1.0"/>') == 2
    urdf.write_text(text.replace('<mass value="1.0"/>', '<mass value="1.6"/>'))
    with caplog.at_level("WARNING", logger="adaptive_ctrl.studies.sweeps"):
        assert main(argv) == 0
    assert "(0 read from the store, 1 executed)" in capsys.readouterr().out
    assert f"for other inputs ('{urdf}' changed); it runs again as" in caplog.text
    assert rms() != pytest.approx(before, rel=1e-3)
    assert len(list((out / "runs").glob("*.json"))) == 2  # the old record stays


def test_check_urdf_still_works(capsys):
    """check-urdf on the bundled paper arm passes its checks."""
    assert main(["check-urdf", "paper_2dof", "--samples", "1"]) == 0
    assert "All checks passed." in capsys.readouterr().out


def test_shipped_paper_study_file_runs(tmp_path):
    """studies/paper_b.toml runs through the command (shortened)."""
    out = tmp_path / "out"
    argv = ["run", str(ROOT / "studies" / "paper_b.toml"), "--out", str(out),
            "--duration", "0.1", "--no-replay"]  # fmt: skip
    assert main(argv) == 0
    assert Result.load(out / "result.npz").meas_tau is not None


def test_warmup_readies_the_kernel(capsys):
    """adaptive-ctrl warmup compiles or loads the controller kernel and says where it is kept."""
    assert main(["warmup"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("controller kernel ready in ") and "(" in out


# -- sweeps: bad worker counts and SIGTERM ------------------------------------------------------
@pytest.mark.parametrize("value", ["0", "-3", "two"])
def test_sweep_refuses_workers_below_one(tmp_path, capsys, value):
    """`sweep --workers 0` (or -3): an argparse error naming the option and the value."""
    argv = ["sweep", "noise", "--out", str(tmp_path / "out"), "--workers", value]
    with pytest.raises(SystemExit) as info:
        main(argv)
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert (
        f"--workers must be an integer >= 1 (the number of worker processes); got '{value}'" in err
    )
    assert not (tmp_path / "out").exists()


def test_reproduce_refuses_workers_below_one(tmp_path, capsys):
    """`reproduce --workers 0`: the package's error and status 2, before any run."""
    assert main(["reproduce", "--out", str(tmp_path), "--workers", "0"]) == 2
    assert "--workers must be >= 1 (the number of processes); got 0" in capsys.readouterr().err


def _session(sid: int) -> list[tuple[int, str]]:
    """(pid, command name) of every live process of session ``sid``, read from /proc."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        name = stat[stat.index("(") + 1 : stat.rindex(")")]
        state, _ppid, _pgrp, session = stat[stat.rindex(")") + 2 :].split()[:4]
        if int(session) == sid and state != "Z":
            found.append((int(entry.name), name))
    return found


def _noise_sweep(out: Path, duration: str) -> tuple[list[str], Any]:
    """`sweep noise` (16 runs) on 2 worker processes, started in its own session: argv, process."""
    import os
    import subprocess
    import sys

    argv = [
        "sweep", "noise", "--out", str(out), "--levels", "0", "0.3", "--faults", "0", "0.5",
        "--seeds", "0", "1", "--duration", duration, "--fault-time", "0.05",
    ]  # fmt: skip
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")])),
    }
    proc = subprocess.Popen(
        [sys.executable, "-m", "adaptive_ctrl.cli", *argv, "--executor", "process",
         "--workers", "2"],
        start_new_session=True,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )  # fmt: skip
    return argv, proc


def _when_a_run_is_stored(proc: Any, out: Path) -> list[tuple[int, str]]:
    """Wait until the sweep has stored a run; the other processes of its session then."""
    import time

    deadline = time.monotonic() + 240
    while not list(out.glob("runs/*.json")):
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "no run was stored in time"
        time.sleep(0.05)
    return [p for p in _session(proc.pid) if p[0] != proc.pid]


def _until_gone(sid: int, seconds: float = 10.0) -> list[tuple[int, str]]:
    """The live processes of session ``sid`` once they are gone or ``seconds`` have passed."""
    import time

    deadline = time.monotonic() + seconds
    while _session(sid) and time.monotonic() < deadline:
        time.sleep(0.1)
    return _session(sid)


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads processes from /proc")
def test_sigterm_stops_a_sweep_like_ctrl_c_and_leaves_no_process(tmp_path, capsys):
    """SIGTERM to `sweep` on 2 workers: the Ctrl-C message, status 143, no process left.

    The same command then finishes the other runs.
    """
    import os
    import signal

    out = tmp_path / "out"
    argv, proc = _noise_sweep(out, "0.3")
    try:
        workers = _when_a_run_is_stored(proc, out)
        assert len(workers) >= 2, workers  # the two workers (and the resource tracker)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 143, err
    stored = len(list(out.glob("runs/*.json")))
    assert 1 <= stored < 16
    assert f"Interrupted: {stored} of 16 runs are stored in {out / 'runs'}/; run the same" in err
    assert "adaptive-ctrl: terminated (SIGTERM)." in err
    assert _until_gone(proc.pid) == []
    capsys.readouterr()
    assert main([*argv, "--executor", "serial"]) == 0
    assert (
        f"16 runs ({stored} read from the store, {16 - stored} executed)" in capsys.readouterr().out
    )


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads processes from /proc")
def test_kill_9_of_a_sweep_leaves_no_worker_behind(tmp_path):
    """SIGKILL to `sweep` on 2 workers while it runs: its workers and resource tracker end too.

    Nothing can run in the killed process, so the workers see it go (they would otherwise live
    on with parent 1, each holding its memory).
    """
    import os
    import signal

    out = tmp_path / "out"
    _, proc = _noise_sweep(out, "0.5")
    try:
        others = _when_a_run_is_stored(proc, out)
        assert len(others) >= 3, others  # the two workers and the resource tracker
        os.kill(proc.pid, signal.SIGKILL)
        proc.communicate(timeout=10)
        assert len(list(out.glob("runs/*.json"))) < 16  # killed while it ran
        left = _until_gone(proc.pid)
        assert left == [], f"left running: {left}"
    finally:
        for pid, _ in _session(proc.pid):
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_schema_prints_a_json_schema_that_every_shipped_study_file_meets(capsys):
    """`adaptive-ctrl schema` is a valid JSON Schema; each file in studies/ meets it, a bad one not.

    The sections with kinds are unions told apart by ``kind``, each kind's keys closed.
    """
    import tomllib

    import jsonschema

    assert main(["schema"]) == 0
    schema = json.loads(capsys.readouterr().out)
    jsonschema.Draft202012Validator.check_schema(schema)
    validator = jsonschema.Draft202012Validator(schema)
    files = sorted((ROOT / "studies").glob("*.toml"))
    assert len(files) >= 5
    for path in files:
        data = tomllib.loads(path.read_text())
        assert not list(validator.iter_errors(data)), path.name
        assert isinstance(Study.from_dict(data), Study)  # and the models accept it
    kinds = {
        "actuator": {"paper", "dc_motor", "torque_source", "matrix"},
        "controller": {
            "observer_backstepping",
            "torque_sensing_backstepping",
            "computed_torque",
            "pd_gravity",
            "slotine_li",
        },
        "trajectory": {"paper", "sinusoids", "spline", "random_spline", "hold", "fourier"},
        "plant": {"pinocchio", "mujoco"},
    }
    for section, expected in kinds.items():
        union = schema["properties"][section]
        assert union["discriminator"]["propertyName"] == "kind"
        assert set(union["discriminator"]["mapping"]) == expected
    assert schema["$defs"]["PDGains"]["additionalProperties"] is False
    base = tomllib.loads((ROOT / "studies" / "paper_a.toml").read_text())
    for bad in (
        {**base, "speed": 1.0},
        {**base, "controller": {"kind": "lqr"}},
        {**base, "controller": {"kind": "pd_gravity", "gains": {"Kp": 1.0}}},
        {**base, "controller": {"gains": {"K_s": -1.0}}},
        {**base, "plant": {"kind": "unknown"}},
        {**base, "seed": 1.5},
    ):
        assert list(validator.iter_errors(bad)), bad


def _keywords(node, names=False):
    """Every keyword of a JSON Schema (the keys of properties and $defs are names, skipped)."""
    if isinstance(node, list):
        return {k for v in node for k in _keywords(v)}
    if not isinstance(node, dict):
        return set()
    if names:
        return {k for v in node.values() for k in _keywords(v)}
    found = set(node)
    for key, value in node.items():
        found |= _keywords(value, names=key in ("properties", "$defs"))
    return found


def test_the_schema_bounds_values_with_json_schemas_own_keywords(capsys):
    """Bounds are minimum/exclusiveMinimum/..., so a checker refuses duration = -5 or rate = 0."""
    import tomllib

    import jsonschema

    assert main(["schema"]) == 0
    schema = json.loads(capsys.readouterr().out)
    keywords = _keywords(schema)
    assert not keywords & {"gt", "ge", "lt", "le"}
    assert {"exclusiveMinimum", "minimum", "exclusiveMaximum"} <= keywords
    validator = jsonschema.Draft202012Validator(schema)
    base = tomllib.loads((ROOT / "studies" / "paper_a.toml").read_text())
    assert not list(validator.iter_errors(base))
    for key, value in (("duration", -5.0), ("rate", 0.0), ("seed", -1), ("substeps", 0)):
        bad = {**base, key: value}
        with pytest.raises(StudyError):
            Study.from_dict(bad)
        errors = list(validator.iter_errors(bad))
        assert [list(e.path) for e in errors] == [[key]], (key, errors)
    noisy = {**base, "sensors": {"tau": {"variance": -0.05}}}
    assert list(validator.iter_errors(noisy))


def test_a_saved_study_reruns_from_any_folder(tmp_path, monkeypatch, capsys):
    """`run` saves URDF paths (robot.source, plant.urdf) absolute; the copy runs elsewhere."""
    from adaptive_ctrl.model import modified_urdf

    project, elsewhere = tmp_path / "project", tmp_path / "elsewhere"
    project.mkdir()
    elsewhere.mkdir()
    modified_urdf("paper_2dof", mass_scale=1.2, out=project / "heavy.urdf")
    study = paper_study("a", duration=0.05).with_values(
        {"robot.source": "heavy.urdf", "plant.urdf": "heavy.urdf", "outputs.replay": False}
    )
    (project / "study.toml").write_text(study.to_toml())
    monkeypatch.chdir(project)
    assert main(["run", "study.toml", "--out", "out"]) == 0
    saved = Study.from_toml(project / "out" / "study.toml")
    assert saved.robot.source == saved.plant.urdf == str((project / "heavy.urdf").resolve())
    monkeypatch.chdir(elsewhere)
    assert main(["run", str(project / "out" / "study.toml"), "--out", "again"]) == 0
    first = Result.load(project / "out" / "result.npz")
    again = Result.load(elsewhere / "again" / "result.npz")
    np.testing.assert_array_equal(first.q, again.q)
    capsys.readouterr()
    (tmp_path / "lost.toml").write_text(study.to_toml())
    assert main(["run", "../lost.toml", "--out", "lost"]) == 2
    err = capsys.readouterr().err
    assert "robot.source: the URDF file 'heavy.urdf' is not found" in err
    assert f"'{elsewhere.parent / 'heavy.urdf'}' (next to the study file)" in err
    assert f"'{elsewhere / 'heavy.urdf'}' (the current folder)" in err


def test_run_warns_of_a_fault_that_a_shorter_run_never_reaches(tmp_path, capsys):
    """`run --duration 0.3` of the paper's study names the fault at 3 s that never happens."""
    out = tmp_path / "out"
    argv = ["run", str(ROOT / "studies" / "paper_a.toml"), "--out", str(out), "--no-replay"]
    assert main([*argv, "--duration", "0.3"]) == 0
    err = capsys.readouterr().err
    assert (
        "adaptive-ctrl: warning: sensors.tau.bias_time: the bias step at 3 s is at or after the "
        "end of the run (0.3 s), so it never happens" in err
    )
    assert main([*argv, "--duration", "3.2"]) == 0
    assert "warning" not in capsys.readouterr().err
    argv = ["sweep", "noise", "--duration", "2", "--out", str(tmp_path / "noise")]
    assert main(argv) == 2
    assert "fault_time: the fault at 3 s is at or after the end of the run (2 s)" in (
        capsys.readouterr().err
    )


class _Terminal(io.StringIO):
    """A stderr that says it is a terminal, and keeps what is written to it."""

    def isatty(self) -> bool:
        return True


def test_progress_bars_show_on_a_terminal_and_not_in_ci_or_a_pipe(tmp_path, monkeypatch):
    """The default: bars on a terminal; none when piped or with CI set; the flags force them."""
    path = _study_file(tmp_path, name="tiny", **{"outputs.replay": False})
    shown = {}
    for label, terminal, ci, flag in (
        ("terminal", True, None, []),
        ("ci", True, "true", []),
        ("pipe", False, None, []),
        ("forced", False, "true", ["--progress"]),
        ("refused", True, None, ["--no-progress"]),
    ):
        err = _Terminal() if terminal else io.StringIO()
        monkeypatch.setattr(sys, "stderr", err)
        if ci is None:
            monkeypatch.delenv("CI", raising=False)
        else:
            monkeypatch.setenv("CI", ci)
        assert main(["run", str(path), "--out", str(tmp_path / label), *flag]) == 0
        sweep = ["sweep", "study", str(path), "--vary", "seed=0,1", "--executor", "serial"]
        assert main([*sweep, "--out", str(tmp_path / f"{label}_sweep"), *flag]) == 0
        text = err.getvalue()
        shown[label] = [bar for bar in ("simulate", "writing:", "sweep:") if bar in text]
    assert shown == {
        "terminal": ["simulate", "writing:", "sweep:"],
        "ci": [],
        "pipe": [],
        "forced": ["simulate", "writing:", "sweep:"],
        "refused": [],
    }


def test_reproduce_shows_its_runs_and_what_it_writes_on_a_terminal(tmp_path, monkeypatch):
    """Two bars: the four runs, then the figures and the check of (a) without noise."""
    err = _Terminal()
    monkeypatch.setattr(sys, "stderr", err)
    monkeypatch.delenv("CI", raising=False)
    argv = ["reproduce", "--out", str(tmp_path), "--duration", "0.2", "--workers", "1"]
    assert main([*argv, "--no-replay"]) == 0
    text = err.getvalue()
    assert "runs: 100%" in text and "4/4" in text
    assert "writing: 100%" in text and "5/5" in text
