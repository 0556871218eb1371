"""Grids of studies run on a process pool or a Dask cluster, each run stored as it finishes.

A :class:`Sweep` is a base :class:`~adaptive_ctrl.studies.Study`, a grid of values at dotted key
paths (``{"sensors.tau.noise_std": [0.0, 0.1], "controller.kind": [...]}``) and a list of seeds;
its runs are the Cartesian product. :func:`run_sweep` runs them and returns one row of metrics
per run. Each finished run is written to the store folder at once, as ``<key>.json`` (and
``<key>.npz`` with the whole Result when asked); the write is atomic (temporary file, then
``os.replace``). The key is a hash of everything that decides the run: its study and metric
windows, the contents of every file the study reads (the URDFs of ``robot.source`` and
``plant.urdf``, a bundled robot's ``robot.toml``) and the package version. Rerunning a sweep
reads the runs that are already stored and executes only the others, so an interrupted sweep
resumes where it stopped, and a sweep that shares runs with an earlier one reuses them. A run
stored for other inputs (an edited URDF, another version) executes again, with a warning that
says what changed; its old record stays. Each stored run is checked before it is reused; a
damaged file is renamed ``<file>.corrupt`` and its run executes again.
SIGTERM stops a sweep as Ctrl-C does (:class:`~adaptive_ctrl.exceptions.SweepTerminated`).

Executors: ``"serial"`` (in this process), ``"process"`` (a local
``concurrent.futures.ProcessPoolExecutor`` with the spawn start method, so it is safe from
threads, notebooks and macOS alike; its workers end when the sweep's process does, even when it is
killed with SIGKILL) and ``"dask"`` (``dask.distributed.Client(scheduler)``, or a local cluster
when no scheduler is given). A scheduler that does not complete Dask's handshake within
:data:`DASK_CONNECT_TIMEOUT` = 5 s (nobody listening, or a peer that is not a Dask scheduler; the
whole start-up is bounded by 5.5 s of wall-clock time) is a
:class:`~adaptive_ctrl.exceptions.SchedulerError`. A ``tls://`` scheduler
takes its certificates from ``security`` (a :class:`distributed.security.Security`, or a TOML
file of its keywords: :func:`load_security`) or from Dask's own configuration
(``distributed.comm.tls.*``). The runs are deterministic: the three executors give the same
numbers for the same seeds. A script that uses the process pool needs the usual
``if __name__ == "__main__":`` guard (spawned workers import the main module).

:func:`noise_sensitivity` is the paper's question as a sweep: the tracking error and chatter of
controllers (a) and (b) against the torque sensor's noise level and fault size.
"""

from __future__ import annotations

import contextlib
import itertools
import json
import logging
import math
import multiprocessing
import numbers
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Generator, Iterator, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .._progress import progress_bar
from .._version import __version__
from ..exceptions import (
    AdaptiveCtrlError,
    MissingExtraError,
    SchedulerError,
    SimulationDiverged,
    StudyError,
    SweepTerminated,
)
from .presets import ANY_ARM_CONTROLLERS, FIXED_BASE_ARMS, any_arm_study, paper_study
from .study import Study, write_atomic
from .tables import iter_flat_metrics, summary_metrics

if TYPE_CHECKING:  # pragma: no cover
    import pandas as pd
    from matplotlib.figure import Figure

    from ..sim.results import Result

__all__ = [
    "Sweep",
    "SweepRun",
    "any_arm_figure",
    "any_arm_sweep",
    "any_arm_table",
    "count_stored",
    "noise_figures",
    "noise_sensitivity",
    "noise_summary",
    "load_security",
    "run_studies",
    "run_sweep",
]

_RECORD_FORMAT = "adaptive_ctrl.SweepRun/1"
_EXECUTORS = ("process", "dask", "serial")
#: How long [s] the Dask executor waits to reach a scheduler given by its address.
DASK_CONNECT_TIMEOUT = 5.0
_log = logging.getLogger(__name__)
Window = tuple[float | None, float | None]


@dataclass(frozen=True)
class SweepRun:
    """One run of a sweep.

    Attributes:
        index: its position in the sweep.
        key: the hash of everything that decides the run (:attr:`run`, the package version and
            the contents of the files in :attr:`inputs`, not their paths), its file name in the
            store.
        values: the grid values of this run, by dotted key path, and its ``seed``.
        study: the study it runs.
        run: the hash of its settings alone (study and metric windows), the same across
            versions and edits of its files: how a record stored for other inputs is found.
        inputs: the package version and the SHA-256 of every file the study reads
            (``{"adaptive_ctrl": "0.1.0", "files": {path: digest or None if missing}}``).
    """

    index: int
    key: str
    values: Mapping[str, Any]
    study: Study
    run: str = ""
    inputs: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Sweep:
    """A grid of studies: ``base`` with every combination of ``grid`` values, for each seed.

    Args:
        base: the study every run starts from.
        grid: dotted key path -> the values it takes (e.g. ``"sensors.tau.noise_std"``); the runs
            are the Cartesian product, in the order given (the last path varies fastest).
        seeds: the seeds (``Study.seed``: the sensor noise) of each combination.
        windows: metric windows by label, ``{"late": (5.0, 10.0)}`` [s] (a ``None`` bound is the
            run's start or end); default ``{"all": (None, None)}``.

    Raises:
        StudyError: a path or a value is not valid for the base study (the message names the
            path), a grid entry has no values, or there is no seed.
    """

    base: Study
    grid: Mapping[str, Sequence[Any]] = field(default_factory=dict)
    seeds: Sequence[int] = (0,)
    windows: Mapping[str, Window] | None = None

    def __post_init__(self) -> None:
        grid = {str(k): tuple(v) for k, v in dict(self.grid).items()}
        for path, values in grid.items():
            if not values:
                raise StudyError(f"{path}: the sweep gives this key no values.")
        seeds = tuple(int(s) for s in self.seeds)
        if not seeds:
            raise StudyError("seeds: a sweep needs at least one seed.")
        windows = {"all": (None, None)} if self.windows is None else dict(self.windows)
        for label, window in windows.items():
            if len(window) != 2:
                raise StudyError(f"windows.{label}: expected (t0, t1), got {window!r}.")
        object.__setattr__(self, "grid", grid)
        object.__setattr__(self, "seeds", seeds)
        object.__setattr__(self, "windows", {k: tuple(v) for k, v in windows.items()})
        # Check every path with its first value now, so that a typo fails before any run.
        self.base.with_values({path: values[0] for path, values in grid.items()})

    def __len__(self) -> int:
        return math.prod(len(v) for v in self.grid.values()) * len(self.seeds)

    def runs(self) -> list[SweepRun]:
        """The runs, in order (raises StudyError on a value the base study refuses)."""
        paths = list(self.grid)
        out = []
        combos = itertools.product(*(self.grid[p] for p in paths))
        cache: dict[Any, Any] = {}
        for index, (combo, seed) in enumerate(itertools.product(list(combos), self.seeds)):
            values = dict(zip(paths, combo, strict=True))
            study = self.base.with_values({**values, "seed": seed})
            run = _hash({"study": study.to_dict(), "windows": self.windows or {}})
            read = _input_files(study, cache)
            files = {path: digest for pairs in read.values() for path, digest in pairs}
            inputs = {"adaptive_ctrl": __version__, "files": files}
            # The contents by role, not the paths: a store moved with its files stays current.
            digests = {role: [digest for _, digest in pairs] for role, pairs in read.items()}
            key = _hash({"run": run, "adaptive_ctrl": __version__, "files": digests})
            out.append(SweepRun(index, key, {**values, "seed": seed}, study, run, inputs))
        return out

    def __repr__(self) -> str:
        grid = ", ".join(f"{k}: {len(v)}" for k, v in self.grid.items())
        return f"Sweep({self.base.name!r}, {{{grid}}}, {len(self.seeds)} seeds, {len(self)} runs)"


def _hash(value: Any) -> str:
    import hashlib

    text = json.dumps(value, sort_keys=True, separators=(",", ":"), default=list)
    return hashlib.sha256(text.encode()).hexdigest()[:20]


def _input_files(study: Study, cache: dict[Any, Any]) -> dict[str, list[tuple[str, str | None]]]:
    """The files the study reads and their SHA-256, by the key that names them.

    ``{"robot.source": [(absolute path, digest), ...], "plant.urdf": [...]}``. ``cache`` keeps
    the files of each source and the digest of each file across the runs of a sweep (each is
    read once); a file that is not found has the digest ``None`` (its run then fails as it
    would have).
    """
    import hashlib

    from ..model.arm import robot_files

    read: dict[str, list[tuple[str, str | None]]] = {}
    for role, source in (
        ("robot.source", study.robot.source),
        ("plant.urdf", getattr(study.plant, "urdf", None)),
    ):
        if source is None:
            continue
        if ("source", source) not in cache:
            try:
                cache["source", source] = [str(p) for p in robot_files(source)]
            except AdaptiveCtrlError:
                cache["source", source] = [str(source)]
        for path in cache["source", source]:
            if ("file", path) not in cache:
                try:
                    cache["file", path] = hashlib.sha256(Path(path).read_bytes()).hexdigest()
                except OSError:
                    cache["file", path] = None
            read.setdefault(role, []).append((path, cache["file", path]))
    return read


def _what_changed(old: Any, new: Mapping[str, Any]) -> str:
    """What differs between the inputs a record was stored for and the run's, in words."""
    if not isinstance(old, dict) or not isinstance(old.get("files"), dict):
        return (
            "it was stored by an earlier version, which did not record the package version "
            "and the files it read"
        )
    changes = []
    if old.get("adaptive_ctrl") != new["adaptive_ctrl"]:
        changes.append(f"adaptive_ctrl {old.get('adaptive_ctrl')} -> {new['adaptive_ctrl']}")
    before, after = old["files"], new["files"]
    for path in sorted(set(before) | set(after)):
        if path not in after:
            changes.append(f"'{path}' is no longer read")
        elif path not in before:
            changes.append(f"'{path}' is read now")
        elif before[path] != after[path]:
            changes.append(f"'{path}' " + ("is missing" if after[path] is None else "changed"))
    return "; ".join(changes) or "its inputs differ"


def _stale_records(store: Path, runs: Mapping[str, SweepRun]) -> dict[str, tuple[Path, Any]]:
    """The records in ``store`` of the given runs (by :attr:`SweepRun.run`) for other inputs.

    A record of this version carries its run's ``run``; one of an earlier version is the file
    named by it (its key was the hash of the settings alone). Unreadable files are skipped.
    """
    found: dict[str, tuple[Path, Any]] = {}
    for path in sorted(store.glob("*.json")):
        try:
            record = json.loads(path.read_text())
        except (OSError, UnicodeDecodeError, ValueError, RecursionError):
            continue
        if not isinstance(record, dict):
            continue
        run = record.get("run", path.stem if "inputs" not in record else None)
        if isinstance(run, str) and run in runs and record.get("key") != runs[run].key:
            found[run] = (path, record.get("inputs"))
    return found


# ---------------------------------------------------------------------------------------------
# One run (executed in a worker)
# ---------------------------------------------------------------------------------------------


def _execute(
    study_dict: dict[str, Any], windows: dict[str, Window], keep_result: bool
) -> tuple[dict[str, Any], Result | None]:
    """Run one study and compute its metrics; module level, so that workers can import it."""
    study = Study.from_dict(study_dict)
    start = time.perf_counter()
    diverged_at = None
    try:
        result = study.run(progress=False)
        status, error = "ok", None
    except SimulationDiverged as err:
        result, status, error, diverged_at = err.result, "diverged", str(err), err.time
    elapsed = time.perf_counter() - start
    metrics: dict[str, float] = {}
    if status == "ok":  # a diverged run has NaN metrics (its partial run would mislead a table)
        for label, window in windows.items():
            metrics.update(iter_flat_metrics(summary_metrics(result, window), prefix=f"{label}."))
    adaptation = (result.settings.get("adaptation") or {}) if result is not None else {}
    record = {
        "format": _RECORD_FORMAT,
        "status": status,
        "error": error,
        "diverged_at": diverged_at,
        "nonphysical_at": adaptation.get("first_nonphysical_time"),
        "elapsed_s": elapsed,
        "metrics": metrics,
        "study": study.to_dict(),
    }
    return record, (result if keep_result else None)


# ---------------------------------------------------------------------------------------------
# Executors
# ---------------------------------------------------------------------------------------------


def _check_executor(executor: str) -> None:
    if executor not in _EXECUTORS:
        raise StudyError(f"executor: unknown value {executor!r}; allowed values: {_EXECUTORS}.")


def _check_workers(max_workers: int | None) -> None:
    if max_workers is None:
        return
    if (
        isinstance(max_workers, bool)
        or not isinstance(max_workers, numbers.Integral)
        or max_workers < 1
    ):
        raise StudyError(
            f"max_workers must be an integer >= 1 (the number of worker processes), or None for "
            f"the CPU count; got {max_workers!r}."
        )


def _map_unordered(
    fn: Callable[..., Any],
    jobs: Sequence[tuple[Any, ...]],
    *,
    executor: str,
    scheduler: Any,
    max_workers: int | None,
    security: Any = None,
) -> Generator[tuple[int, Any], None, None]:
    """Yield (job index, fn(*job)) as the jobs finish; closing the generator cancels the rest.

    Closed early (an interrupt, an error, or the caller stops), the process pool ends its worker
    processes at once instead of letting their runs finish.
    """
    _check_executor(executor)
    _check_workers(max_workers)
    _check_scheduler(executor, scheduler, security)
    if not jobs:
        return
    if executor == "serial":
        for i, args in enumerate(jobs):
            yield i, _call(fn, args, i)
        return
    if executor == "process":
        workers = max(1, min(len(jobs), max_workers or os.cpu_count() or 1))
        # Compile (or load) the controller kernel here once, so that the workers load it from
        # numba's cache instead of each compiling it.
        from ..control import compiled

        if compiled.available():
            compiled.warmup()
        context = multiprocessing.get_context("spawn")
        pool = ProcessPoolExecutor(
            max_workers=workers,
            mp_context=context,
            initializer=_watch_parent,
            initargs=(os.getpid(),),
        )
        finished = False
        try:
            futures = {pool.submit(fn, *args): i for i, args in enumerate(jobs)}
            pending = set(futures)
            while pending:
                done, pending = wait(pending, return_when=FIRST_COMPLETED)
                for future in sorted(done, key=futures.__getitem__):
                    yield futures[future], _result(future, jobs[futures[future]])
            finished = True
        finally:
            if not finished:
                _end_workers(pool)
            pool.shutdown(wait=True, cancel_futures=True)
        return
    yield from _map_dask(fn, jobs, scheduler=scheduler, max_workers=max_workers, security=security)


def _map_in_order(
    fn: Callable[..., Any],
    jobs: Sequence[tuple[Any, ...]],
    bar: Any,
    *,
    executor: str,
    scheduler: Any,
    max_workers: int | None,
    security: Any = None,
) -> list[Any]:
    """[fn(*job) for job in jobs], run by :func:`_map_unordered`, ticking ``bar`` per job."""
    done: dict[int, Any] = {}
    stream = _map_unordered(
        fn, jobs, executor=executor, scheduler=scheduler, max_workers=max_workers,
        security=security,
    )  # fmt: skip
    try:
        for i, value in stream:
            done[i] = value
            bar.update(1)
    finally:
        stream.close()
        bar.close()
    return [done[i] for i in range(len(jobs))]


#: How often [s] a worker checks that the sweep that started it is still alive.
_PARENT_POLL = 0.5


def _watch_parent(parent: int) -> None:
    """In a worker: end this process when the sweep's process ``parent`` ends.

    A sweep killed with SIGKILL cannot end its workers, which would otherwise run (and hold
    their memory) for ever. On Linux the kernel sends SIGKILL to the worker when its parent
    dies (``PR_SET_PDEATHSIG``); elsewhere, and as a fallback, a daemon thread polls the
    parent's pid every :data:`_PARENT_POLL` s and exits when the worker has been reparented.
    """
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            import ctypes

            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(1, signal.SIGKILL, 0, 0, 0)  # 1 = PR_SET_PDEATHSIG
    if os.getppid() != parent:  # the parent died before the request above
        os._exit(1)

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(_PARENT_POLL)
        os._exit(1)

    threading.Thread(target=watch, name="adaptive_ctrl-parent-watch", daemon=True).start()


def _end_workers(pool: ProcessPoolExecutor) -> None:
    """End the pool's worker processes now (their runs are abandoned; nothing is stored)."""
    # The executor has no public way to do this before Python 3.14 (terminate_workers).
    processes = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for process in processes:
        if process.is_alive():
            process.terminate()
    for process in processes:
        process.join(timeout=5.0)
        if process.is_alive():  # pragma: no cover - a worker that ignores SIGTERM
            process.kill()
            process.join()


def _check_scheduler(executor: str, scheduler: Any, security: Any) -> None:
    """Refuse a scheduler of the wrong type, an empty address, or one given to another executor."""
    if scheduler is None:
        if security is not None:
            raise StudyError(
                "security: applies to a Dask scheduler given by its address (scheduler="
                "'tls://host:8786', --scheduler); a local cluster needs none."
            )
        return
    if executor != "dask":
        raise StudyError(
            f"scheduler: applies to executor 'dask', not {executor!r}; drop the scheduler or "
            "choose executor 'dask' (on the command line: --executor dask, or no --executor)."
        )
    if isinstance(scheduler, str):
        if not scheduler.strip():
            raise StudyError(
                f"scheduler: {scheduler!r} is not an address; give a Dask scheduler address such "
                "as 'tcp://10.0.0.5:8786', or None to start a local cluster."
            )
        return
    try:
        from dask.distributed import Client

        is_client = isinstance(scheduler, Client)
    except ImportError:  # without distributed nothing is a Client
        is_client = False
    if not is_client:
        raise StudyError(
            f"scheduler: expected a Dask scheduler address (a string such as "
            f"'tcp://10.0.0.5:8786'), a dask.distributed.Client, or None for a local cluster; got "
            f"{scheduler!r} ({type(scheduler).__name__})."
        )
    if security is not None:
        raise StudyError(
            "security: the Client given as scheduler is already connected with its own "
            "security; drop security, or give the scheduler's address instead."
        )


#: The keys of a security file (:func:`load_security`): ``Security``'s own keywords.
_SECURITY_KEYS = {
    "tls_ca_file": "file",
    "tls_client_cert": "file",
    "tls_client_key": "file",
    "require_encryption": "bool",
}


def load_security(path: str | os.PathLike[str]) -> Any:
    """A :class:`distributed.security.Security` from a TOML file of its keyword arguments.

    The keys are ``tls_ca_file`` (the certificate authority that signed the scheduler's
    certificate), ``tls_client_cert``, ``tls_client_key`` (this client's certificate and key;
    the key may be in the certificate file) and ``require_encryption`` (true: refuse a
    ``tcp://`` address). A relative path is taken relative to the file's folder. Keys the file
    does not set come from Dask's configuration (``distributed.comm.tls.*``).

    Raises:
        StudyError: the file cannot be read or parsed, has an unknown key or a value of the
            wrong type, or names a file that does not exist.
        MissingExtraError: dask.distributed is not installed.
    """
    import tomllib

    security_class = _dask_module().Security
    path = Path(path)
    try:
        with path.open("rb") as fh:
            data = tomllib.load(fh)
    except OSError as err:
        raise StudyError(f"cannot read the security file '{path}': {err.strerror}.") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise StudyError(f"{path}: not a TOML file ({err}).") from None
    kwargs: dict[str, Any] = {}
    for key, value in data.items():
        kind = _SECURITY_KEYS.get(key)
        if kind is None:
            raise StudyError(
                f"{path}: {key}: unknown key; allowed keys: {', '.join(_SECURITY_KEYS)}."
            )
        if kind == "bool":
            if not isinstance(value, bool):
                raise StudyError(f"{path}: {key}: expected true or false, got {value!r}.")
            kwargs[key] = value
            continue
        if not isinstance(value, str) or not value:
            raise StudyError(f"{path}: {key}: expected the path of a file, got {value!r}.")
        file = Path(value).expanduser()
        file = file if file.is_absolute() else path.parent / file
        if not file.is_file():
            raise StudyError(f"{path}: {key}: no file '{file}'.")
        kwargs[key] = str(file)
    return security_class(**kwargs)


def _dask_module() -> Any:
    try:
        import distributed
    except ImportError as err:
        raise MissingExtraError(
            f"the Dask executor needs dask.distributed ({err}); install it with "
            "pip install 'adaptive-ctrl[dask]'."
        ) from err
    return distributed


def _connect(scheduler: str, security: Any) -> Any:
    """A Client of the scheduler at the address, or SchedulerError within the timeout.

    ``Client(address, timeout=...)`` bounds the TCP connection but not Dask's handshake, which
    waits for ever on a peer that accepts and says nothing; the start-up is bounded here as a
    whole (the handshake, the identity exchange, the registration).
    """
    distributed = _dask_module()
    if security is None:
        security = distributed.Security()  # Dask's configuration: distributed.comm.tls.*
    elif isinstance(security, str | os.PathLike):
        security = load_security(security)
    elif not isinstance(security, distributed.Security):
        raise StudyError(
            "security: expected a distributed.security.Security or the path of a security file "
            f"(TOML), got {security!r} ({type(security).__name__})."
        )
    if scheduler.startswith("tls://"):
        if security.get_connection_args("client").get("ssl_context") is None:
            raise SchedulerError(
                f"the scheduler {scheduler!r} speaks TLS, but no certificates are set: pass "
                "--scheduler-security FILE (security= in Python; a TOML file with tls_ca_file, "
                "tls_client_cert, tls_client_key), or set Dask's configuration "
                "distributed.comm.tls.ca-file, .client.cert and .client.key."
            )
    timeout = DASK_CONNECT_TIMEOUT
    try:
        return _bounded_client()(scheduler, timeout=timeout, security=security)
    except TimeoutError as err:  # the bound on the whole start-up
        reason = "connected, but the peer did not complete Dask's handshake"
        error: Exception = err
    except (OSError, ValueError) as err:  # Dask's own errors; ssl.SSLError is an OSError
        reason, error = f"{type(err).__name__}: {err}", err
    raise SchedulerError(
        f"cannot reach the Dask scheduler at {scheduler!r} within {timeout:g} s ({reason}); "
        "start a scheduler there (dask scheduler), check that the address is a Dask "
        "scheduler's, or drop --scheduler (scheduler=None) to run on this machine."
    ) from error


_BOUNDED_CLIENT: Any = None


def _bounded_client() -> Any:
    """The class of :func:`_connect`'s Client: its start bounded by its timeout, wall-clock."""
    global _BOUNDED_CLIENT
    if _BOUNDED_CLIENT is None:
        from dask.distributed import Client

        class BoundedClient(Client):
            def start(self, **kwargs: Any) -> None:
                # distributed.utils.sync bounds the whole start with callback_timeout; a little
                # more than the connection's own timeout, so that Dask's errors (refused,
                # unreachable, timed out) come first when there is no peer at all.
                try:
                    super().start(callback_timeout=self._timeout + 0.5, **kwargs)
                except BaseException:
                    with contextlib.suppress(Exception):
                        self.close(timeout=1.0)
                    raise

        _BOUNDED_CLIENT = BoundedClient
    return _BOUNDED_CLIENT


def _map_dask(
    fn: Callable[..., Any],
    jobs: Sequence[tuple[Any, ...]],
    *,
    scheduler: Any,
    max_workers: int | None,
    security: Any = None,
) -> Generator[tuple[int, Any], None, None]:
    distributed = _dask_module()
    Client, LocalCluster = distributed.Client, distributed.LocalCluster  # noqa: N806
    cluster = None
    if scheduler is None:
        cluster = LocalCluster(
            n_workers=max_workers or os.cpu_count() or 1,
            threads_per_worker=1,
            processes=True,
            dashboard_address=None,
        )
        client = Client(cluster)
        own = True
    elif isinstance(scheduler, str):
        client, own = _connect(scheduler, security), True
    else:
        client, own = scheduler, False  # an existing Client
    futures = []
    try:
        index = {}
        for i, args in enumerate(jobs):
            future = client.submit(fn, *args, pure=False)
            index[future.key] = i
            futures.append(future)
        for future in distributed.as_completed(futures):
            i = index[future.key]
            yield i, _result(future, jobs[i])
    finally:
        client.cancel([f for f in futures if not f.done()])
        if own:
            client.close()
        if cluster is not None:
            cluster.close()


def _call(fn: Callable[..., Any], args: tuple[Any, ...], i: int) -> Any:
    try:
        return fn(*args)
    except Exception as err:
        err.add_note(f"(in run {i} of the sweep: {_describe_job(args)})")
        raise


def _result(future: Any, args: tuple[Any, ...]) -> Any:
    try:
        return future.result()
    except Exception as err:
        err.add_note(f"(in a sweep run: {_describe_job(args)})")
        raise


def _describe_job(args: tuple[Any, ...]) -> str:
    study = args[0] if args else None
    if isinstance(study, Mapping):
        return f"study {study.get('name')!r}, seed {study.get('seed')}"
    return repr(study)


# ---------------------------------------------------------------------------------------------
# Sweeps
# ---------------------------------------------------------------------------------------------


#: The fields of a stored run's record and the JSON types they may have.
_RECORD_FIELDS: dict[str, tuple[type, ...]] = {
    "format": (str,),
    "key": (str,),
    "status": (str,),
    "error": (str, type(None)),
    "diverged_at": (int, float, type(None)),
    "elapsed_s": (int, float),
    "metrics": (dict,),
    "study": (dict,),
    "values": (dict,),
    "run": (str,),
    "inputs": (dict,),
}


class _InvalidEntry(AdaptiveCtrlError, ValueError):
    """A stored run's file is not what run_sweep writes (the message says why)."""

    def __init__(self, path: Path, reason: str) -> None:
        super().__init__(f"'{path}': {reason}")
        self.path = path
        self.reason = reason


def _read_record(path: Path, key: str) -> dict[str, Any]:
    """The stored record of run ``key`` at ``path``, checked; _InvalidEntry if it is not one."""
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as err:
        raise _InvalidEntry(path, f"cannot be read ({err})") from err
    try:
        record = json.loads(text)
    except (ValueError, RecursionError) as err:
        raise _InvalidEntry(path, f"is not valid JSON ({err})") from err
    if not isinstance(record, dict):
        raise _InvalidEntry(path, f"holds a JSON {type(record).__name__}, not a run's record")
    if record.get("format") != _RECORD_FORMAT:
        raise _InvalidEntry(
            path, f"has format {record.get('format')!r}, expected {_RECORD_FORMAT!r}"
        )
    for name, types in _RECORD_FIELDS.items():
        if name not in record:
            raise _InvalidEntry(path, f"has no field {name!r}")
        value = record[name]
        if isinstance(value, bool) or not isinstance(value, types):
            raise _InvalidEntry(path, f"field {name!r} has the wrong type ({value!r})")
    if record["key"] != key:
        raise _InvalidEntry(path, f"holds run {record['key']!r}, not {key!r}")
    if record["status"] not in ("ok", "diverged"):
        raise _InvalidEntry(path, f"has status {record['status']!r}, expected 'ok' or 'diverged'")
    return record


def _read_stored(store: Path, key: str, keep_results: bool) -> dict[str, Any] | None:
    """The checked record of a stored run; None if it is not stored (no JSON file).

    Raises:
        _InvalidEntry: its JSON, or with ``keep_results`` its npz, is damaged or not its run's.
    """
    from ..sim.results import Result

    path = store / f"{key}.json"
    if not path.exists():
        return None
    record = _read_record(path, key)
    if keep_results:
        npz = store / f"{key}.npz"
        if not npz.exists():
            return None  # stored before results were kept: run it again for its Result
        try:
            Result.load(npz)
        except AdaptiveCtrlError as err:
            raise _InvalidEntry(npz, f"does not load as a Result ({err})") from err
    return record


def _move_aside(path: Path) -> Path:
    """Rename a damaged file to ``<name>.corrupt`` (``.corrupt.1``, ... if that is taken)."""
    target = path.with_name(f"{path.name}.corrupt")
    i = 0
    while target.exists():
        i += 1
        target = path.with_name(f"{path.name}.corrupt.{i}")
    os.replace(path, target)
    return target


def count_stored(
    sweep: Sweep, store_dir: str | os.PathLike[str], *, keep_results: bool = False
) -> int:
    """How many of the sweep's runs the store holds, as :func:`run_sweep` would read them.

    Only each run's JSON record is checked (its npz, with ``keep_results``, only for being
    there: the record is written after it), so counting is quick.
    """
    store = Path(store_dir)
    count = 0
    for run in sweep.runs():
        try:
            _read_record(store / f"{run.key}.json", run.key)
        except _InvalidEntry:
            continue
        if not keep_results or (store / f"{run.key}.npz").exists():
            count += 1
    return count


@contextlib.contextmanager
def _sigterm_as_interrupt() -> Iterator[None]:
    """While the block runs, SIGTERM raises SweepTerminated (a KeyboardInterrupt) once.

    Installed only in the main thread and only over the default action (a handler the program
    set itself is left alone); the previous handler is restored afterwards. A second SIGTERM
    while the sweep stops is ignored, so that the clean-up finishes.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.getsignal(signal.SIGTERM)
    if previous != signal.SIG_DFL:
        yield
        return
    fired = False

    def handler(signum: int, frame: Any) -> None:
        nonlocal fired
        if fired:
            return
        fired = True
        raise SweepTerminated(f"the sweep received signal {signal.Signals(signum).name}")

    signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def run_sweep(
    sweep: Sweep,
    store_dir: str | os.PathLike[str],
    *,
    executor: str = "process",
    scheduler: Any = None,
    max_workers: int | None = None,
    keep_results: bool = False,
    on_result: Callable[[dict[str, Any]], None] | None = None,
    progress: bool | None = None,
    security: Any = None,
) -> pd.DataFrame:
    """Run the sweep's runs that are not in the store yet; return every run's metrics.

    Each run that finishes is written at once to ``store_dir/<key>.json`` (status, metrics,
    elapsed time, the study), and with ``keep_results`` its Result to ``<key>.npz`` first. A run
    whose JSON file exists (and, with ``keep_results``, whose npz too) is read, not run again. A
    run that diverges is stored with status ``"diverged"`` and NaN metrics; any other error
    stops the sweep (the runs finished so far stay stored).

    Each stored run is checked before it counts: its JSON must parse, be a run record (format,
    key, status, metrics, study, values, ... of the right types) and carry the run's key, and
    with ``keep_results`` its npz must load through :meth:`Result.load
    <adaptive_ctrl.sim.Result.load>`. A damaged file is never deleted: it is renamed to
    ``<file>.corrupt`` (``.corrupt.1``, ... if taken), a warning on the
    ``adaptive_ctrl.studies.sweeps`` logger says so, and the run executes again.

    SIGTERM stops the sweep as Ctrl-C does: while it runs (in the main thread, when SIGTERM has
    its default action) a SIGTERM raises :class:`~adaptive_ctrl.exceptions.SweepTerminated`, a
    ``KeyboardInterrupt``; the worker processes are ended, the finished runs stay stored, and
    the previous handler is restored when the sweep returns or stops.

    Args:
        sweep: the sweep.
        store_dir: the store folder (created if missing).
        executor: ``"process"`` (local process pool), ``"dask"`` or ``"serial"``.
        scheduler: for ``"dask"``: a scheduler address (``"tcp://host:8786"``), an existing
            ``dask.distributed.Client``, or ``None`` for a local cluster of ``max_workers``.
        max_workers: worker processes (``"process"``, local Dask); default the CPU count.
        keep_results: also store each run's Result (``Result.load`` reads it).
        on_result: called in this process with each newly stored record (a dict with ``index``,
            ``key``, ``values``, ``status``, ``metrics``, ...), after it is written; an exception
            raised there stops the sweep.
        progress: a tqdm progress bar of the runs on stderr: ``None`` (the default) shows one
            when stderr is a terminal and the environment variable ``CI`` is unset.
        security: for a scheduler address: a ``distributed.security.Security``, or the path of
            a security file (:func:`load_security`); default Dask's configuration
            (``distributed.comm.tls.*``). A ``tls://`` address needs certificates from one or
            the other.

    Returns:
        A DataFrame, one row per run in sweep order: ``index``, ``key``, one column per grid
        path, ``seed``, ``status``, ``diverged_at`` [s], ``nonphysical_at`` (when an adaptive
        controller's estimate first left the physical set [s], else ``None``), ``cached`` (read
        from the store),
        ``elapsed_s``, and the
        metrics as ``"<window>.<name>"`` (e.g. ``"late.rms_e_q_norm"``, ``"late.chatter[0]"``).

    Raises:
        StudyError: an unknown executor, ``max_workers`` < 1, the store path is a file, a
            scheduler that is neither an address, a Client nor None (or an empty address, or
            one given to another executor than ``"dask"``), or a bad security file.
        MissingExtraError: the Dask executor without dask.distributed.
        SchedulerError: the Dask scheduler at ``scheduler`` does not complete Dask's handshake
            within :data:`DASK_CONNECT_TIMEOUT` (5 s, wall-clock), or a ``tls://`` address has
            no certificates.
        SweepTerminated: SIGTERM arrived (the finished runs stay stored).
    """
    _check_executor(executor)
    _check_workers(max_workers)
    _check_scheduler(executor, scheduler, security)
    with _sigterm_as_interrupt():
        return _run_sweep(
            sweep,
            Path(store_dir),
            executor=executor,
            scheduler=scheduler,
            max_workers=max_workers,
            keep_results=keep_results,
            on_result=on_result,
            progress=progress,
            security=security,
        )


def _run_sweep(
    sweep: Sweep,
    store: Path,
    *,
    executor: str,
    scheduler: Any,
    max_workers: int | None,
    keep_results: bool,
    on_result: Callable[[dict[str, Any]], None] | None,
    progress: bool | None,
    security: Any,
) -> pd.DataFrame:
    import pandas as pd

    if store.exists() and not store.is_dir():
        raise StudyError(f"the sweep store '{store}' exists and is not a folder.")
    store.mkdir(parents=True, exist_ok=True)
    runs = sweep.runs()
    windows = dict(sweep.windows or {})
    records: dict[int, dict[str, Any]] = {}
    todo: dict[str, list[SweepRun]] = {}
    stored: dict[str, dict[str, Any] | None] = {}
    for run in runs:
        if run.key not in stored:
            try:
                stored[run.key] = _read_stored(store, run.key, keep_results)
            except _InvalidEntry as err:
                moved = _move_aside(err.path)
                _log.warning(
                    "sweep store: %s %s; moved it to %s, and run %s runs again.",
                    err.path.name,
                    err.reason,
                    moved.name,
                    run.key,
                )
                stored[run.key] = None
        record = stored[run.key]
        if record is not None:
            records[run.index] = {**record, "cached": True}
        else:
            todo.setdefault(run.key, []).append(run)
    if todo:
        missing = {todo[k][0].run: todo[k][0] for k in todo}
        for run_id, (path, inputs) in _stale_records(store, missing).items():
            run = missing[run_id]
            _log.warning(
                "sweep store: %s holds run %s %s for other inputs (%s); it runs again as %s "
                "(the old record stays).",
                path.name,
                run.index,
                _jsonable(run.values),
                _what_changed(inputs, run.inputs),
                f"{run.key}.json",
            )
    keys = list(todo)
    jobs = [(todo[k][0].study.to_dict(), windows, keep_results) for k in keys]
    bar = progress_bar(len(runs), "sweep", "run", progress, initial=len(records))
    stream = _map_unordered(
        _execute,
        jobs,
        executor=executor,
        scheduler=scheduler,
        max_workers=max_workers,
        security=security,
    )
    try:
        for j, (record, result) in stream:
            key = keys[j]
            if result is not None:
                result.save(store / f"{key}.npz")
            first = todo[key][0]
            record = {
                **record,
                "key": key,
                "values": _jsonable(first.values),
                "run": first.run,
                "inputs": dict(first.inputs),
            }
            write_atomic(store / f"{key}.json", json.dumps(record, indent=1))
            for run in todo[key]:
                records[run.index] = {**record, "cached": False}
                if on_result is not None:
                    on_result({**record, "index": run.index, "values": dict(run.values)})
            bar.update(len(todo[key]))
    finally:
        stream.close()
        bar.close()
    rows = []
    for run in runs:
        record = records[run.index]
        row: dict[str, Any] = {"index": run.index, "key": run.key}
        row.update(run.values)
        row["status"] = record["status"]
        row["diverged_at"] = record.get("diverged_at")
        row["nonphysical_at"] = record.get("nonphysical_at")
        row["cached"] = record["cached"]
        row["elapsed_s"] = record.get("elapsed_s", math.nan)
        row.update(record.get("metrics", {}))
        rows.append(row)
    return pd.DataFrame(rows).set_index("index", drop=False).rename_axis(None)


def _jsonable(values: Mapping[str, Any]) -> dict[str, Any]:
    return json.loads(json.dumps(dict(values), default=lambda v: getattr(v, "tolist", str)()))


def run_studies(
    studies: Sequence[Study],
    *,
    executor: str = "process",
    scheduler: Any = None,
    max_workers: int | None = None,
    security: Any = None,
    progress: bool | None = None,
) -> list[Result]:
    """Run several studies side by side and return their Results, in order (nothing stored).

    Args:
        studies: the studies.
        executor: ``"process"``, ``"dask"`` or ``"serial"``.
        scheduler: see :func:`run_sweep`.
        max_workers: worker processes; default the CPU count.
        security: see :func:`run_sweep`.
        progress: a progress bar of the runs (see :func:`run_sweep`).

    Raises:
        SimulationDiverged: a run diverged.
    """
    _check_scheduler(executor, scheduler, security)
    jobs = [(s.to_dict(),) for s in studies]
    return _map_in_order(
        _run_one,
        jobs,
        progress_bar(len(jobs), "runs", "run", progress),
        executor=executor,
        scheduler=scheduler,
        max_workers=max_workers,
        security=security,
    )


def _run_one(study_dict: dict[str, Any]) -> Result:
    return Study.from_dict(study_dict).run(progress=False)


# ---------------------------------------------------------------------------------------------
# The noise-sensitivity study
# ---------------------------------------------------------------------------------------------

_KINDS = {
    "observer_backstepping": "(a) observer",
    "torque_sensing_backstepping": "(b) torque sensor",
}
NOISE_PATH = "sensors.tau.noise_std"
FAULT_PATH = "sensors.tau.bias_step"


def noise_sensitivity(
    levels: Sequence[float] = (0.0, 0.1, math.sqrt(0.05), 0.5),
    fault_sizes: Sequence[float] = (0.0, 0.5, 1.0),
    seeds: Sequence[int] = (0, 1, 2),
    *,
    duration: float = 10.0,
    rate: float = 1000.0,
    fault_time: float = 3.0,
) -> Sweep:
    """The paper's study of controllers (a) and (b) against the torque sensor's quality.

    The base is :func:`~adaptive_ctrl.studies.paper_study`; the grid is the controller (a or b),
    the torque noise standard deviation ``levels`` [N m] (the paper's variance 0.05 (N m)^2 is
    std 0.2236) and the bias step ``fault_sizes`` [N m] from ``fault_time`` on. The metric
    windows are ``"all"`` = [0, duration] and ``"late"`` = [duration / 2, duration].

    Args:
        levels: torque noise standard deviations [N m].
        fault_sizes: bias steps [N m] (0 for none).
        seeds: noise seeds.
        duration: run length [s].
        rate: control rate [Hz].
        fault_time: when the bias step starts [s].

    Returns:
        The :class:`Sweep` (run it with :func:`run_sweep`).

    Raises:
        StudyError: a non-zero fault size with ``fault_time`` at or after ``duration`` (its runs
            would be the fault-free ones).
    """
    if fault_time >= duration and any(float(f) != 0.0 for f in fault_sizes):
        raise StudyError(
            f"fault_time: the fault at {fault_time:g} s is at or after the end of the run "
            f"({duration:g} s), so it never happens and the fault rows would repeat the "
            f"fault-free ones; give a fault time below {duration:g} s (--fault-time) or a "
            "longer duration."
        )
    base = paper_study("a", duration=duration, rate=rate).with_values(
        {
            "name": "noise_sensitivity",
            "description": "Controllers (a) and (b) against torque-sensor noise and fault size.",
            "sensors.tau": {"noise_std": 0.0, "bias_step": 0.0, "bias_time": float(fault_time)},
        }
    )
    return Sweep(
        base,
        {
            "controller.kind": list(_KINDS),
            NOISE_PATH: [float(x) for x in levels],
            FAULT_PATH: [float(x) for x in fault_sizes],
        },
        seeds=tuple(seeds),
        windows={"all": (0.0, duration), "late": (0.5 * duration, duration)},
    )


def noise_summary(df: pd.DataFrame, window: str = "late") -> pd.DataFrame:
    """Mean, std, min and max over seeds of the noise sweep's tracking error and chatter.

    Args:
        df: the table of :func:`run_sweep` on :func:`noise_sensitivity`.
        window: the metric window label.

    Returns:
        One row per (controller, noise std, fault size), with columns ``rms_e_q_mean``,
        ``rms_e_q_std``, ``rms_e_q_min``, ``rms_e_q_max`` [rad] and the same for ``chatter``
        [u/s], and ``seeds`` (how many runs).
    """
    frame = df.assign(controller=df["controller.kind"].map(_KINDS))
    grouped = frame.groupby(["controller", NOISE_PATH, FAULT_PATH])
    out = grouped[f"{window}.rms_e_q_norm"].agg(["mean", "std", "min", "max"])
    out.columns = [f"rms_e_q_{c}" for c in out.columns]
    chatter = grouped[f"{window}.chatter_total"].agg(["mean", "std", "min", "max"])
    chatter.columns = [f"chatter_{c}" for c in chatter.columns]
    out = out.join(chatter)
    out["seeds"] = grouped.size()
    out = out.reset_index().rename(columns={NOISE_PATH: "noise_std", FAULT_PATH: "fault"})
    return out


def noise_figures(df: pd.DataFrame, window: str = "late", band: str = "std") -> dict[str, Figure]:
    """The noise sweep's figures: metrics against the noise level, and against the fault size.

    Returns:
        ``{"noise_level": fig, "fault_size": fig}``; each has two axes (RMS tracking error and
        chatter over the window), one colour per controller, one line style per value of the
        other swept quantity, bands over the seeds.
    """
    from ..viz.plotting import plot_sweep

    frame = df.assign(controller=df["controller.kind"].map(_KINDS))
    ys = [f"{window}.rms_e_q_norm", f"{window}.chatter_total"]
    lo, hi = _window_bounds(df, window)
    labels = [
        f"RMS ‖e_q‖ over [{lo}, {hi}] s [rad]",
        f"chatter over [{lo}, {hi}] s [u/s]",
    ]
    return {
        "noise_level": plot_sweep(
            frame, NOISE_PATH, ys, hue="controller", style=FAULT_PATH, band=band, logy=True,
            ylabels=labels, style_format="fault {:g} N m", xlabel="torque sensor noise std [N m]",
            title="Sensitivity to torque-sensor noise",
        ),
        "fault_size": plot_sweep(
            frame, FAULT_PATH, ys, hue="controller", style=NOISE_PATH, band=band, logy=True,
            ylabels=labels, style_format="noise std {:.4g} N m",
            xlabel="torque sensor fault (bias step) [N m]",
            title="Sensitivity to a torque-sensor fault",
        ),
    }  # fmt: skip


def _window_bounds(df: pd.DataFrame, window: str) -> tuple[str, str]:
    """The window's bounds as the runs covered them [s], formatted."""
    lo = df.get(f"{window}.window[0]")
    hi = df.get(f"{window}.window[1]")
    if lo is None or hi is None:
        return ("t0", "t1")
    return (f"{float(lo.min()):g}", f"{float(hi.max()):g}")


# ---------------------------------------------------------------------------------------------
# The any-arm comparison
# ---------------------------------------------------------------------------------------------


def any_arm_sweep(
    arms: Sequence[str] = FIXED_BASE_ARMS,
    controllers: Sequence[str] = tuple(ANY_ARM_CONTROLLERS),
    seeds: Sequence[int] = (0,),
    *,
    duration: float = 5.0,
    rate: float = 1000.0,
) -> Sweep:
    """Every arm against every controller of :data:`ANY_ARM_CONTROLLERS`.

    The base is :func:`any_arm_study` at its own duration (5 s), then set to ``duration``: the
    reference keeps its time scale (a shorter run is the start of the same motion, a longer one
    holds its end). The windows are ``"all"`` and ``"late"`` = [duration / 2, duration].
    """
    unknown = [c for c in controllers if c not in ANY_ARM_CONTROLLERS]
    if unknown:
        raise StudyError(
            f"controllers: unknown {unknown}; allowed values: {list(ANY_ARM_CONTROLLERS)}."
        )
    base = any_arm_study(arms[0], rate=rate)  # the spline of the default run, and its pace
    return Sweep(
        base if duration == base.duration else base.with_values({"duration": duration}),
        {
            "robot.source": list(arms),
            "controller": [ANY_ARM_CONTROLLERS[c] for c in controllers],
        },
        seeds=tuple(seeds),
        windows={"all": (0.0, duration), "late": (0.5 * duration, duration)},
    )


def _controller_label(kind: str) -> str:
    for label, spec in ANY_ARM_CONTROLLERS.items():
        if spec["kind"] == kind:
            return label
    return kind


def any_arm_table(df: pd.DataFrame) -> pd.DataFrame:
    """One row per arm; per controller its late RMS ||e_q|| and peak |u| (or its divergence).

    Where a run diverged, its RMS cell reads "diverged at t s".
    """
    import pandas as pd

    rows: dict[str, dict[str, Any]] = {}
    kinds = df["controller"].map(lambda c: c["kind"])
    arms = df["robot.source"]
    for arm, kind, (_, row) in zip(arms, kinds, df.iterrows(), strict=True):
        label = _controller_label(kind)
        entry = rows.setdefault(arm, {"arm": arm})
        if row["status"] == "ok":
            entry[f"{label} RMS e_q"] = row["late.rms_e_q_norm"]
            entry[f"{label} peak u"] = row["all.max_abs_u"]
        else:
            entry[f"{label} RMS e_q"] = f"diverged at {row['diverged_at']:.3g} s"
            entry[f"{label} peak u"] = float("nan")
    return pd.DataFrame(list(rows.values()))


def any_arm_figure(df: pd.DataFrame) -> Figure:
    """RMS ||e_q|| over the late window per arm and controller (log scale; x marks a divergence)."""
    import matplotlib.pyplot as plt
    import numpy as np

    table = any_arm_table(df)
    labels = [c[: -len(" RMS e_q")] for c in table.columns if c.endswith(" RMS e_q")]
    fig, ax = plt.subplots(figsize=(max(6.0, 0.7 * len(table)), 4.0), layout="constrained")
    width = 0.8 / max(1, len(labels))
    x = np.arange(len(table))
    top = 1.0
    for i, label in enumerate(labels):
        values = table[f"{label} RMS e_q"]
        ok = np.array([isinstance(v, float) and np.isfinite(v) for v in values])
        heights = np.where(ok, [v if isinstance(v, float) else np.nan for v in values], np.nan)
        ax.bar(x[ok] + (i - 0.5 * (len(labels) - 1)) * width, heights[ok], width, label=label)
        ax.plot(
            x[~ok] + (i - 0.5 * (len(labels) - 1)) * width,
            np.full(int((~ok).sum()), top),
            "kx",
            markersize=7,
        )
    ax.set_yscale("log")
    ax.set_xticks(x, list(table["arm"]), rotation=45, ha="right")
    ax.set_ylabel("RMS ‖e_q‖, second half [rad]")
    ax.set_title("Every fixed-base arm, a new user's gains (x: diverged)")
    fig.legend(loc="outside upper center", ncols=len(labels), fontsize="small")
    return fig
