"""Sweeps: the grid, one stored file per finished run, resuming, and executor equality."""

from __future__ import annotations

import contextlib
import json
import math
from pathlib import Path

import numpy as np
import pytest

import adaptive_ctrl as ac
from adaptive_ctrl.exceptions import StudyError
from adaptive_ctrl.sim.results import Result
from adaptive_ctrl.studies import (
    Sweep,
    noise_figures,
    noise_sensitivity,
    noise_summary,
    paper_study,
    run_studies,
    run_sweep,
)

DURATION = 0.2  # [s]: tiny runs, 201 samples each
ROBOTS = Path(ac.__file__).resolve().parents[1] / "robots"

# Dask's own start-up and shutdown chatter is not ours to fix.
DASK_NOISE = [
    "ignore::DeprecationWarning",
    "ignore::ResourceWarning",
    "ignore::pytest.PytestUnraisableExceptionWarning",
    "ignore:.*Port .* is already in use.*:UserWarning",
]


def _tiny_sweep() -> Sweep:
    """(a) and (b), two noise levels, two seeds: 8 runs of 0.2 s."""
    return noise_sensitivity(
        levels=(0.0, 0.3), fault_sizes=(0.5,), seeds=(0, 1), duration=DURATION, fault_time=0.05
    )


def _metric_columns(df) -> list[str]:  # type: ignore[no-untyped-def]
    return [c for c in df.columns if c not in ("elapsed_s", "cached")]


@pytest.fixture(scope="module")
def serial_table(tmp_path_factory):
    """The tiny sweep, serially: the reference for the other executors."""
    return run_sweep(_tiny_sweep(), tmp_path_factory.mktemp("serial"), executor="serial")


@pytest.fixture(scope="module")
def dask_cluster():
    """A two-worker Dask cluster of processes on loopback."""
    distributed = pytest.importorskip("dask.distributed")
    with _quiet():
        cluster = distributed.LocalCluster(
            n_workers=2,
            processes=True,
            threads_per_worker=1,
            host="127.0.0.1",
            dashboard_address=None,
        )
    yield cluster
    with _quiet():
        cluster.close()


class _quiet:  # noqa: N801
    """Silence warnings raised while Dask starts or stops (warnings are errors in this suite)."""

    def __enter__(self) -> None:
        import warnings

        self._ctx = warnings.catch_warnings()
        self._ctx.__enter__()
        warnings.simplefilter("ignore")

    def __exit__(self, *exc: object) -> None:
        self._ctx.__exit__(*exc)


# -- the grid ----------------------------------------------------------------------------------
def test_runs_are_the_cartesian_product_in_order():
    """Runs: the product of the grid values (last path fastest), then the seeds; keys unique."""
    sweep = Sweep(
        paper_study("a", duration=DURATION),
        {"sensors.tau.noise_std": [0.0, 0.1], "controller.gains.K_s": [4.0, 5.0, 6.0]},
        seeds=[0, 7],
    )
    runs = sweep.runs()
    assert len(sweep) == len(runs) == 12
    assert [r.index for r in runs] == list(range(12))
    assert runs[0].values == {"sensors.tau.noise_std": 0.0, "controller.gains.K_s": 4.0, "seed": 0}
    assert runs[1].values["seed"] == 7
    assert runs[2].values["controller.gains.K_s"] == 5.0
    assert runs[6].values["sensors.tau.noise_std"] == 0.1
    assert runs[3].study.seed == 7 and runs[3].study.controller.gains["K_s"] == 5.0
    assert len({r.key for r in runs}) == 12


def test_a_bad_path_or_value_fails_before_any_run():
    """A typo in a grid path, a bad value, no values or no seeds: StudyError at once."""
    base = paper_study("a", duration=DURATION)
    with pytest.raises(StudyError, match=r"^sensors\.tau\.noise: unknown key"):
        Sweep(base, {"sensors.tau.noise": [0.1]})
    with pytest.raises(StudyError, match="must be non-negative"):
        Sweep(base, {"sensors.tau.noise_std": [-1.0]})
    with pytest.raises(StudyError, match="no values"):
        Sweep(base, {"seed": []})
    with pytest.raises(StudyError, match="at least one seed"):
        Sweep(base, {}, seeds=[])
    with pytest.raises(StudyError, match="executor"):
        run_sweep(Sweep(base), "unused", executor="threads")


# -- executors --------------------------------------------------------------------------------
def test_serial_table_has_one_row_per_run_with_metrics(serial_table):
    """The table: sweep order, grid columns, status, cached flags and windowed metrics."""
    df = serial_table
    assert len(df) == 8 and list(df["index"]) == list(range(8))
    assert set(df["status"]) == {"ok"} and not df["cached"].any()
    for column in (
        "controller.kind",
        "sensors.tau.noise_std",
        "sensors.tau.bias_step",
        "seed",
        "late.rms_e_q_norm",
        "late.chatter_total",
        "all.rms_e_q[1]",
        "late.window[0]",
    ):
        assert column in df.columns
    assert df["late.window[0]"].iloc[0] == pytest.approx(0.1)


@pytest.mark.filterwarnings(*DASK_NOISE)
def test_process_pool_and_dask_give_the_serial_numbers(serial_table, tmp_path, dask_cluster):
    """The same sweep on a process pool and on a Dask cluster gives the serial table exactly."""
    process = run_sweep(_tiny_sweep(), tmp_path / "process", executor="process", max_workers=2)
    dask = run_sweep(
        _tiny_sweep(), tmp_path / "dask", executor="dask", scheduler=dask_cluster.scheduler_address
    )
    columns = _metric_columns(serial_table)
    assert process[columns].equals(serial_table[columns])
    assert dask[columns].equals(serial_table[columns])


def test_run_studies_returns_results_in_order():
    """run_studies on a process pool returns each study's Result, in the given order."""
    studies = [paper_study("b", duration=0.05, seed=s) for s in (0, 1)]
    results = run_studies(studies, executor="process", max_workers=2)
    assert [r.settings["study"]["seed"] for r in results] == [0, 1]
    direct = studies[1].run()
    np.testing.assert_array_equal(results[1].u, direct.u)


# -- the store ----------------------------------------------------------------------------------
class _Stop(Exception):
    pass


def test_an_interrupted_sweep_resumes_without_redoing_finished_runs(tmp_path):
    """Stop after 3 runs; the rerun reads those 3 from the store and executes only the other 5."""
    store = tmp_path / "store"
    seen: list[int] = []

    def stop_after_three(record: dict) -> None:
        seen.append(record["index"])
        if len(seen) == 3:
            raise _Stop

    with pytest.raises(_Stop):
        run_sweep(_tiny_sweep(), store, executor="serial", on_result=stop_after_three)
    files = sorted(store.glob("*.json"))
    assert len(files) == 3
    stamps = {p.name: p.stat().st_mtime_ns for p in files}

    executed: list[int] = []
    df = run_sweep(
        _tiny_sweep(), store, executor="serial", on_result=lambda r: executed.append(r["index"])
    )
    assert sorted(executed) == sorted(set(range(8)) - set(seen))
    assert sorted(df.index[df["cached"]]) == sorted(seen)
    assert len(list(store.glob("*.json"))) == 8
    assert {p.name: p.stat().st_mtime_ns for p in files} == stamps  # not rewritten
    # A third run executes nothing.
    again: list[int] = []
    df3 = run_sweep(_tiny_sweep(), store, executor="serial", on_result=lambda r: again.append(1))
    assert again == [] and df3["cached"].all()
    columns = _metric_columns(df)
    assert df3[columns].equals(df[columns])


def test_an_interrupted_process_pool_keeps_what_finished(tmp_path):
    """On the process pool too, an interruption leaves the finished runs stored and resumable."""
    store = tmp_path / "store"
    count = []

    def stop_after_two(record: dict) -> None:
        count.append(record["index"])
        if len(count) == 2:
            raise _Stop

    with pytest.raises(_Stop):
        run_sweep(_tiny_sweep(), store, executor="process", max_workers=2, on_result=stop_after_two)
    stored = {p.stem for p in store.glob("*.json")}
    assert len(stored) >= 2
    df = run_sweep(_tiny_sweep(), store, executor="serial")
    assert set(df.loc[df["cached"], "key"]) == stored


def test_stored_record_and_kept_result(tmp_path):
    """A run's file holds key, values, status, metrics and study; keep_results adds the npz."""
    sweep = Sweep(paper_study("a", duration=DURATION), seeds=[0])
    df = run_sweep(sweep, tmp_path, executor="serial", keep_results=True)
    key = df["key"].iloc[0]
    record = json.loads((tmp_path / f"{key}.json").read_text())
    assert record["key"] == key and record["values"] == {"seed": 0}
    assert record["status"] == "ok"
    assert record["metrics"]["all.rms_e_q_norm"] == df["all.rms_e_q_norm"].iloc[0]
    assert record["study"] == sweep.runs()[0].study.to_dict()
    result = Result.load(tmp_path / f"{key}.npz")
    np.testing.assert_array_equal(result.u, sweep.runs()[0].study.run().u)
    assert sorted(p.suffix for p in tmp_path.iterdir()) == [".json", ".npz"]


def test_a_diverged_run_is_stored_with_its_status(tmp_path):
    """A diverging run (forward-Euler observer at 1 kHz) is stored as 'diverged', NaN metrics."""
    sweep = Sweep(
        paper_study("a", duration=0.3),
        {"controller.options.discretization": ["euler", "semi-implicit"]},
    )
    df = run_sweep(sweep, tmp_path, executor="serial")
    assert list(df["status"]) == ["diverged", "ok"]
    assert 0.0 < df["diverged_at"].iloc[0] < 0.3
    assert math.isnan(df["all.rms_e_q_norm"].iloc[0])
    assert np.isfinite(df["all.rms_e_q_norm"].iloc[1])
    record = json.loads((tmp_path / f"{df['key'].iloc[0]}.json").read_text())
    assert "diverged" in record["error"]
    again = run_sweep(sweep, tmp_path, executor="serial")
    assert again["cached"].all()


def test_the_store_must_be_a_folder(tmp_path):
    """A store path that is a file is refused, and the file is left alone."""
    path = tmp_path / "file"
    path.write_text("keep me")
    with pytest.raises(StudyError, match="not a folder"):
        run_sweep(Sweep(paper_study("a", duration=DURATION)), path, executor="serial")
    assert path.read_text() == "keep me"


# -- the noise study ---------------------------------------------------------------------------
def test_noise_sweep_shows_a_immune_and_b_sensitive(serial_table):
    """(a)'s metrics are identical at every noise level and seed; (b)'s chatter grows with noise."""
    df = serial_table
    a = df[df["controller.kind"] == "observer_backstepping"]
    b = df[df["controller.kind"] == "torque_sensing_backstepping"]
    assert a["late.rms_e_q_norm"].nunique() == 1 and a["late.chatter_total"].nunique() == 1
    quiet = b[b["sensors.tau.noise_std"] == 0.0]["late.chatter_total"]
    noisy = b[b["sensors.tau.noise_std"] == 0.3]["late.chatter_total"]
    assert noisy.min() > 10 * quiet.max()
    summary = noise_summary(df)
    assert len(summary) == 4 and set(summary["seeds"]) == {2}
    assert set(summary["controller"]) == {"(a) observer", "(b) torque sensor"}
    a_rows = summary[summary["controller"] == "(a) observer"]
    assert (a_rows["rms_e_q_std"] == 0).all()


def test_noise_figures(serial_table):
    """noise_figures: against the noise level and the fault size, two axes each."""
    figures = noise_figures(serial_table)
    assert set(figures) == {"noise_level", "fault_size"}
    assert all(len(fig.axes) == 2 for fig in figures.values())
    # (a) and (b) for the one fault size; (a) and (b) for each of the two noise levels.
    assert len(figures["noise_level"].axes[0].get_lines()) == 2
    assert len(figures["fault_size"].axes[0].get_lines()) == 4


def test_noise_sensitivity_grid():
    """The default noise study: (a) and (b), 4 noise levels with the paper's, 3 faults, 3 seeds."""
    sweep = noise_sensitivity()
    assert len(sweep) == 2 * 4 * 3 * 3
    assert math.sqrt(0.05) in sweep.grid["sensors.tau.noise_std"]
    assert sweep.windows == {"all": (0.0, 10.0), "late": (5.0, 10.0)}
    first = sweep.runs()[0].study
    assert first.sensors.tau == {"noise_std": 0.0, "bias_step": 0.0, "bias_time": 3.0}


# -- damaged stores, bad settings, SIGTERM ------------------------------------------------------
def _one_run_sweep() -> Sweep:
    return Sweep(paper_study("a", duration=DURATION), seeds=[0])


def test_a_truncated_npz_in_the_store_is_moved_aside_and_run_again(tmp_path, caplog):
    """With keep_results, an npz that does not load is renamed .corrupt and its run executes."""
    first = run_sweep(_one_run_sweep(), tmp_path, executor="serial", keep_results=True)
    key = first["key"].iloc[0]
    npz = tmp_path / f"{key}.npz"
    damaged = npz.read_bytes()[:1000]
    npz.write_bytes(damaged)
    with caplog.at_level("WARNING", logger="adaptive_ctrl.studies.sweeps"):
        again = run_sweep(_one_run_sweep(), tmp_path, executor="serial", keep_results=True)
    assert not again["cached"].any()
    assert (tmp_path / f"{key}.npz.corrupt").read_bytes() == damaged
    message = caplog.text
    assert f"{key}.npz does not load as a Result" in message and "truncated" in message
    assert f"moved it to {key}.npz.corrupt, and run {key} runs again" in message
    Result.load(npz)  # rewritten whole
    third = run_sweep(_one_run_sweep(), tmp_path, executor="serial", keep_results=True)
    assert third["cached"].all()


@pytest.mark.parametrize(
    ("content", "reason"),
    [
        ("{truncated", "is not valid JSON"),
        ('{"format": "adaptive_ctrl.SweepRun/1"}', "has no field 'key'"),
        ("[]", "holds a JSON list"),
    ],
)
def test_a_damaged_record_is_moved_aside_and_run_again(tmp_path, caplog, content, reason):
    """A JSON record that does not parse or lacks its fields is renamed .corrupt and rerun."""
    key = run_sweep(_one_run_sweep(), tmp_path, executor="serial")["key"].iloc[0]
    (tmp_path / f"{key}.json").write_text(content)
    with caplog.at_level("WARNING", logger="adaptive_ctrl.studies.sweeps"):
        again = run_sweep(_one_run_sweep(), tmp_path, executor="serial")
    assert not again["cached"].any() and again["status"].iloc[0] == "ok"
    assert (tmp_path / f"{key}.json.corrupt").read_text() == content
    assert f"{key}.json {reason}" in caplog.text


def test_a_record_of_another_run_is_not_counted(tmp_path, caplog):
    """A record copied under another run's name (its key differs) is not that run's."""
    sweep = Sweep(paper_study("a", duration=DURATION), seeds=[0, 1])
    keys = list(run_sweep(sweep, tmp_path, executor="serial")["key"])
    (tmp_path / f"{keys[1]}.json").write_text((tmp_path / f"{keys[0]}.json").read_text())
    with caplog.at_level("WARNING", logger="adaptive_ctrl.studies.sweeps"):
        again = run_sweep(sweep, tmp_path, executor="serial")
    assert list(again["cached"]) == [True, False]
    assert f"holds run '{keys[0]}', not '{keys[1]}'" in caplog.text


def test_a_record_of_an_earlier_version_is_read_with_a_warning_and_run_again(tmp_path, caplog):
    """A store written before the key held the files and the version: the run executes again."""
    sweep = _one_run_sweep()
    (run,) = sweep.runs()
    first = run_sweep(sweep, tmp_path, executor="serial")
    record = json.loads((tmp_path / f"{run.key}.json").read_text())
    assert record["run"] == run.run and record["inputs"] == run.inputs
    assert set(record["inputs"]["files"]) == {
        str(ROBOTS / "paper_2dof" / "robot.toml"),
        str(ROBOTS / "paper_2dof" / "paper_2dof.urdf"),
    }
    # The same record as the earlier version wrote it: named by the settings' hash alone.
    old = {k: v for k, v in record.items() if k not in ("run", "inputs")} | {"key": run.run}
    (tmp_path / f"{run.key}.json").unlink()
    (tmp_path / f"{run.run}.json").write_text(json.dumps(old))
    with caplog.at_level("WARNING", logger="adaptive_ctrl.studies.sweeps"):
        again = run_sweep(sweep, tmp_path, executor="serial")
    assert not again["cached"].any()
    assert f"{run.run}.json holds run 0 {{'seed': 0}} for other inputs (it was stored by an " in (
        caplog.text
    )
    assert f"it runs again as {run.key}.json (the old record stays)" in caplog.text
    assert (tmp_path / f"{run.run}.json").exists()
    metrics = [c for c in first.columns if c.startswith("all.")]
    assert again[metrics].equals(first[metrics])


def test_another_package_version_runs_again(tmp_path, caplog, monkeypatch):
    import adaptive_ctrl.studies.sweeps as sweeps

    first = run_sweep(_one_run_sweep(), tmp_path, executor="serial")
    monkeypatch.setattr(sweeps, "__version__", "99.0")
    with caplog.at_level("WARNING", logger="adaptive_ctrl.studies.sweeps"):
        again = run_sweep(_one_run_sweep(), tmp_path, executor="serial")
    assert not again["cached"].any() and again["key"].iloc[0] != first["key"].iloc[0]
    assert f"for other inputs (adaptive_ctrl {ac.__version__} -> 99.0)" in caplog.text
    assert run_sweep(_one_run_sweep(), tmp_path, executor="serial")["cached"].all()


def test_the_key_holds_the_contents_of_the_files_not_their_paths(tmp_path, monkeypatch):
    """The same files elsewhere (an install in another folder) give the same keys."""
    import shutil

    import adaptive_ctrl.model.arm as arm_module

    here = [run.key for run in Sweep(paper_study("a"), seeds=[0, 1]).runs()]
    copies = []
    for name in ("robot.toml", "paper_2dof.urdf"):
        copies.append(tmp_path / name)
        shutil.copyfile(ROBOTS / "paper_2dof" / name, copies[-1])
    monkeypatch.setattr(arm_module, "robot_files", lambda source: list(copies))
    runs = Sweep(paper_study("a"), seeds=[0, 1]).runs()
    assert [run.key for run in runs] == here
    assert set(runs[0].inputs["files"]) == {str(p) for p in copies}
    copies[0].write_text(copies[0].read_text() + "\n# an edit\n")
    assert Sweep(paper_study("a"), seeds=[0]).runs()[0].key != here[0]


def test_workers_below_one_are_refused():
    """max_workers 0 or -3: StudyError naming the value, before any run or store."""
    for value in (0, -3):
        with pytest.raises(StudyError, match=rf"max_workers must be an integer >= 1.*got {value}"):
            run_sweep(_one_run_sweep(), "unused", max_workers=value)
        with pytest.raises(StudyError, match="max_workers must be an integer >= 1"):
            run_studies([paper_study("a", duration=DURATION)], max_workers=value)


@pytest.mark.filterwarnings(*DASK_NOISE)
def test_an_unreachable_scheduler_is_a_package_error_soon(tmp_path, monkeypatch):
    """A scheduler address nobody listens on: SchedulerError naming it, after the timeout."""
    pytest.importorskip("dask.distributed")
    import socket
    import time

    from adaptive_ctrl.exceptions import SchedulerError
    from adaptive_ctrl.studies import sweeps

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        address = f"tcp://127.0.0.1:{sock.getsockname()[1]}"
    monkeypatch.setattr(sweeps, "DASK_CONNECT_TIMEOUT", 1.0)
    start = time.perf_counter()
    with _quiet(), pytest.raises(SchedulerError) as info:
        run_sweep(_one_run_sweep(), tmp_path, executor="dask", scheduler=address)
    assert time.perf_counter() - start < 15.0
    message = str(info.value)
    assert f"cannot reach the Dask scheduler at '{address}' within 1 s" in message
    assert "start a scheduler there" in message and "drop --scheduler" in message
    assert isinstance(info.value, ConnectionError)


def test_the_sigterm_handler_is_installed_only_while_a_sweep_runs(tmp_path):
    """During a sweep SIGTERM has the sweep's handler; afterwards the previous one again."""
    import signal

    seen = []
    before = signal.getsignal(signal.SIGTERM)
    run_sweep(
        _one_run_sweep(),
        tmp_path,
        executor="serial",
        on_result=lambda r: seen.append(signal.getsignal(signal.SIGTERM)),
    )
    assert before == signal.SIG_DFL
    assert seen[0] not in (signal.SIG_DFL, None) and callable(seen[0])
    assert signal.getsignal(signal.SIGTERM) == before

    def own(signum, frame):  # a program's own handler is left alone
        pass

    signal.signal(signal.SIGTERM, own)
    try:
        seen.clear()
        run_sweep(
            _one_run_sweep(),
            tmp_path / "other",
            executor="serial",
            on_result=lambda r: seen.append(signal.getsignal(signal.SIGTERM)),
        )
        assert seen == [own]
    finally:
        signal.signal(signal.SIGTERM, before)


# -- Dask: a peer that is not a scheduler, TLS, bad scheduler values -----------------------------
@pytest.mark.filterwarnings(*DASK_NOISE)
def test_a_peer_that_accepts_and_says_nothing_fails_within_the_timeout(tmp_path):
    """A plain TCP server that never answers Dask's handshake: SchedulerError in about 5 s.

    The server lets its connections go after 30 s, so that a connection without a wall-clock
    bound fails this test instead of hanging it.
    """
    pytest.importorskip("dask.distributed")
    import socket
    import threading
    import time

    from adaptive_ctrl.exceptions import SchedulerError

    server = socket.create_server(("127.0.0.1", 0))
    accepted: list[socket.socket] = []

    def serve() -> None:
        server.settimeout(30.0)
        with contextlib.suppress(OSError):  # the timeout, or the test closed the server
            while True:
                accepted.append(server.accept()[0])
        for conn in accepted:
            conn.close()

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    address = f"tcp://127.0.0.1:{server.getsockname()[1]}"
    start = time.perf_counter()
    try:
        with _quiet(), pytest.raises(SchedulerError) as info:
            run_sweep(_one_run_sweep(), tmp_path, executor="dask", scheduler=address)
        elapsed = time.perf_counter() - start
    finally:
        server.close()
        thread.join()
    assert accepted, "the sweep never connected"
    assert elapsed < 8.0, elapsed
    assert f"cannot reach the Dask scheduler at '{address}' within 5 s" in str(info.value)
    assert "connected, but the peer did not complete Dask's handshake" in str(info.value)


@pytest.fixture(scope="module")
def tls_cluster(tmp_path_factory):
    """A one-worker Dask cluster (in this process) that speaks TLS only, and a security file."""
    distributed = pytest.importorskip("dask.distributed")
    import shutil
    import subprocess

    if shutil.which("openssl") is None:
        pytest.skip("openssl makes the test's certificate")
    folder = tmp_path_factory.mktemp("tls")
    subprocess.run(
        ["openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", "key.pem",
         "-out", "cert.pem", "-days", "2", "-subj", "/CN=localhost",
         "-addext", "subjectAltName=IP:127.0.0.1,DNS:localhost"],
        cwd=folder, check=True, capture_output=True,
    )  # fmt: skip
    cert, key = str(folder / "cert.pem"), str(folder / "key.pem")
    security = distributed.Security(
        tls_ca_file=cert,
        tls_scheduler_cert=cert,
        tls_scheduler_key=key,
        tls_worker_cert=cert,
        tls_worker_key=key,
        tls_client_cert=cert,
        tls_client_key=key,
        require_encryption=True,
    )
    (folder / "security.toml").write_text(
        'tls_ca_file = "cert.pem"\ntls_client_cert = "cert.pem"\ntls_client_key = "key.pem"\n'
        "require_encryption = true\n"
    )
    with _quiet():
        cluster = distributed.LocalCluster(
            n_workers=1,
            processes=False,
            threads_per_worker=1,
            security=security,
            protocol="tls://",
            host="127.0.0.1",
            dashboard_address=None,
        )
    yield cluster.scheduler_address, folder / "security.toml"
    with _quiet():
        cluster.close()


@pytest.mark.filterwarnings(*DASK_NOISE)
def test_a_tls_scheduler_runs_the_sweep_with_a_security_file(tmp_path, tls_cluster):
    """tls:// with the security file: the serial numbers; without certificates: a clear error."""
    from adaptive_ctrl.exceptions import SchedulerError

    address, security = tls_cluster
    assert address.startswith("tls://")
    serial = run_sweep(_one_run_sweep(), tmp_path / "serial", executor="serial")
    with _quiet():
        df = run_sweep(
            _one_run_sweep(), tmp_path / "tls", executor="dask", scheduler=address,
            security=security,
        )  # fmt: skip
    columns = _metric_columns(serial)
    assert df[columns].equals(serial[columns])
    with _quiet(), pytest.raises(SchedulerError, match=r"speaks TLS, but no certificates are set"):
        run_sweep(_one_run_sweep(), tmp_path / "none", executor="dask", scheduler=address)


@pytest.mark.filterwarnings(*DASK_NOISE)
def test_a_tls_scheduler_from_the_command_line(tmp_path, tls_cluster, capsys):
    """`sweep study ... --scheduler tls://... --scheduler-security FILE` runs on the cluster."""
    from adaptive_ctrl.cli import main

    address, security = tls_cluster
    study = tmp_path / "tiny.toml"
    study.write_text(paper_study("a", duration=DURATION).to_toml())
    argv = ["sweep", "study", str(study), "--out", str(tmp_path / "out")]
    with _quiet():
        code = main([*argv, "--scheduler", address, "--scheduler-security", str(security)])
    assert code == 0
    out = capsys.readouterr().out
    assert f"running on dask at {address}" in out
    assert "1 runs (0 read from the store, 1 executed)" in out
    assert len(list((tmp_path / "out" / "runs").glob("*.json"))) == 1


@pytest.mark.parametrize(
    ("scheduler", "executor", "message"),
    [
        (42, "dask", r"scheduler: expected a Dask scheduler address .*got 42 \(int\)"),
        (b"tcp://127.0.0.1:8786", "dask", r"scheduler: expected .* \(bytes\)"),
        ("", "dask", r"scheduler: '' is not an address"),
        ("  ", "dask", r"scheduler: '  ' is not an address"),
        ("tcp://127.0.0.1:8786", "process", r"scheduler: applies to executor 'dask', not 'proc"),
    ],
)
def test_a_bad_scheduler_is_refused_by_type_before_any_run(tmp_path, scheduler, executor, message):
    with pytest.raises(StudyError, match=message):
        run_sweep(_one_run_sweep(), tmp_path / "store", executor=executor, scheduler=scheduler)
    assert not (tmp_path / "store").exists()
    with pytest.raises(StudyError, match=message):
        run_studies([paper_study("a", duration=DURATION)], executor=executor, scheduler=scheduler)


def test_an_empty_scheduler_on_the_command_line_is_refused(tmp_path, capsys):
    """`--scheduler ''` is an argparse error, not a silent run on the local pool."""
    from adaptive_ctrl.cli import main

    with pytest.raises(SystemExit) as info:
        main(["sweep", "noise", "--out", str(tmp_path / "out"), "--scheduler", ""])
    assert info.value.code == 2
    assert "--scheduler needs a Dask scheduler address such as tcp://10.0.0.5:8786; got ''" in (
        capsys.readouterr().err
    )
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ('tls_ca = "ca.pem"\n', r"tls_ca: unknown key; allowed keys: tls_ca_file, tls_client_cert"),
        ('tls_ca_file = "missing.pem"\n', r"tls_ca_file: no file '.*missing.pem'"),
        ("require_encryption = 1\n", r"require_encryption: expected true or false, got 1"),
        ("tls_ca_file = [\n", r"not a TOML file"),
    ],
)
def test_a_bad_security_file_is_refused_by_key(tmp_path, text, message):
    pytest.importorskip("dask.distributed")
    from adaptive_ctrl.studies import load_security

    path = tmp_path / "security.toml"
    path.write_text(text)
    with pytest.raises(StudyError, match=message):
        load_security(path)


def test_security_without_a_scheduler_address_is_refused(tmp_path, capsys):
    """Security settings for a local cluster, or on the command line without --scheduler."""
    from adaptive_ctrl.cli import main

    message = "security: applies to a Dask scheduler given by its address"
    with pytest.raises(StudyError, match=message):
        run_sweep(_one_run_sweep(), tmp_path / "store", executor="dask", security="s.toml")
    argv = ["sweep", "noise", "--out", str(tmp_path / "out"), "--scheduler-security", "s.toml"]
    assert main(argv) == 2
    assert f"adaptive-ctrl: error: {message}" in capsys.readouterr().err
    assert not (tmp_path / "store").exists()


def test_a_short_any_arm_sweep_runs_the_start_of_the_default_motion(tmp_path):
    """`any_arm_sweep(duration=1)` keeps the 5 s spline's pace: (a) tracks talos_arm."""
    from adaptive_ctrl.studies import any_arm_study, any_arm_sweep

    assert any_arm_sweep(["talos_arm"]).base == any_arm_study("talos_arm")
    sweep = any_arm_sweep(["talos_arm"], ["(a) observer"], duration=1.0)
    (run,) = sweep.runs()
    t = np.linspace(0.0, 1.0, 11)
    np.testing.assert_array_equal(
        run.study.build().trajectory.sample(t, 2),
        any_arm_study("talos_arm").build().trajectory.sample(t, 2),
    )
    df = run_sweep(sweep, tmp_path / "runs", executor="serial")
    assert list(df["status"]) == ["ok"] and df["late.rms_e_q_norm"].iloc[0] < 5e-3


def test_the_noise_sweep_refuses_a_fault_after_the_run():
    """A fault time at or after the end would make the fault rows repeat the fault-free ones."""
    with pytest.raises(StudyError, match=r"^fault_time: the fault at 3 s is at or after the end"):
        noise_sensitivity(duration=2.0)
    assert len(noise_sensitivity(fault_sizes=(0.0,), duration=2.0)) == 24
