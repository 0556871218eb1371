"""Grids of studies run on a process pool or a Dask cluster, each run stored as it finishes.

A :class:`Sweep` is a base :class:`~adaptive_ctrl.studies.Study`, a grid of values at dotted key
paths (``{"sensors.tau.noise_std": [0.0, 0.1], "controller.kind": [...]}``) and a list of seeds;
its runs are the Cartesian product. :func:`run_sweep` runs them and returns one row of metrics
per run. Each finished run is written to the store folder at once, as ``<key>.json`` (and
``<key>.npz`` with the whole Result when asked), where the key is a hash of the run's settings;
the write is atomic (temporary file, then ``os.replace``). Rerunning a sweep reads the runs that
are already stored and executes only the others, so an interrupted sweep resumes where it
stopped, and a sweep that shares runs with an earlier one reuses them. Each stored run is checked
before it is reused; a damaged file is renamed ``<file>.corrupt`` and its run executes again.
SIGTERM stops a sweep as Ctrl-C does (:class:`~adaptive_ctrl.exceptions.SweepTerminated`).

Executors: ``"serial"`` (in this process), ``"process"`` (a local
``concurrent.futures.ProcessPoolExecutor`` with the spawn start method, so it is safe from
threads, notebooks and macOS alike) and ``"dask"`` (``dask.distributed.Client(scheduler)``, or a
local cluster when no scheduler is given; a scheduler that does not answer within
:data:`DASK_CONNECT_TIMEOUT` = 5 s is a :class:`~adaptive_ctrl.exceptions.SchedulerError`). The
runs are deterministic: the three executors give the same numbers for the same seeds. A script
that uses the process pool needs the usual ``if __name__ == "__main__":`` guard (spawned workers
import the main module).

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
import threading
import time
from collections.abc import Callable, Generator, Iterator, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .._progress import progress_bar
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
        key: the hash of its settings (study and metric windows), its file name in the store.
        values: the grid values of this run, by dotted key path, and its ``seed``.
        study: the study it runs.
    """

    index: int
    key: str
    values: Mapping[str, Any]
    study: Study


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
        for index, (combo, seed) in enumerate(itertools.product(list(combos), self.seeds)):
            values = dict(zip(paths, combo, strict=True))
            study = self.base.with_values({**values, "seed": seed})
            key = _run_key(study, self.windows or {})
            out.append(SweepRun(index, key, {**values, "seed": seed}, study))
        return out

    def __repr__(self) -> str:
        grid = ", ".join(f"{k}: {len(v)}" for k, v in self.grid.items())
        return f"Sweep({self.base.name!r}, {{{grid}}}, {len(self.seeds)} seeds, {len(self)} runs)"


def _run_key(study: Study, windows: Mapping[str, Window]) -> str:
    import hashlib

    text = json.dumps(
        {"study": study.to_dict(), "windows": {k: list(v) for k, v in windows.items()}},
        sort_keys=True,
        separators=(",", ":"),
    )
    return hashlib.sha256(text.encode()).hexdigest()[:20]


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
) -> Generator[tuple[int, Any], None, None]:
    """Yield (job index, fn(*job)) as the jobs finish; closing the generator cancels the rest.

    Closed early (an interrupt, an error, or the caller stops), the process pool ends its worker
    processes at once instead of letting their runs finish.
    """
    _check_executor(executor)
    _check_workers(max_workers)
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
        pool = ProcessPoolExecutor(max_workers=workers, mp_context=context)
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
    yield from _map_dask(fn, jobs, scheduler=scheduler, max_workers=max_workers)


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


def _map_dask(
    fn: Callable[..., Any],
    jobs: Sequence[tuple[Any, ...]],
    *,
    scheduler: Any,
    max_workers: int | None,
) -> Generator[tuple[int, Any], None, None]:
    try:
        from dask.distributed import Client, LocalCluster, as_completed
    except ImportError as err:
        raise MissingExtraError(
            f"the Dask executor needs dask.distributed ({err}); install it with "
            "pip install 'adaptive-ctrl[dask]'."
        ) from err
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
        try:
            client = Client(scheduler, timeout=DASK_CONNECT_TIMEOUT)
        except (OSError, ValueError) as err:  # TimeoutError is an OSError
            raise SchedulerError(
                f"cannot reach the Dask scheduler at {scheduler!r} within "
                f"{DASK_CONNECT_TIMEOUT:g} s ({type(err).__name__}: {err}); start a scheduler "
                "there (dask scheduler), or drop --scheduler (scheduler=None) to run on this "
                "machine."
            ) from err
        own = True
    else:
        client, own = scheduler, False  # an existing Client
    futures = []
    try:
        index = {}
        for i, args in enumerate(jobs):
            future = client.submit(fn, *args, pure=False)
            index[future.key] = i
            futures.append(future)
        for future in as_completed(futures):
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

    Returns:
        A DataFrame, one row per run in sweep order: ``index``, ``key``, one column per grid
        path, ``seed``, ``status``, ``diverged_at`` [s], ``nonphysical_at`` (when an adaptive
        controller's estimate first left the physical set [s], else ``None``), ``cached`` (read
        from the store),
        ``elapsed_s``, and the
        metrics as ``"<window>.<name>"`` (e.g. ``"late.rms_e_q_norm"``, ``"late.chatter[0]"``).

    Raises:
        StudyError: an unknown executor, ``max_workers`` < 1, or the store path is a file.
        MissingExtraError: the Dask executor without dask.distributed.
        SchedulerError: the Dask scheduler at ``scheduler`` cannot be reached within
            :data:`DASK_CONNECT_TIMEOUT` (5 s).
        SweepTerminated: SIGTERM arrived (the finished runs stay stored).
    """
    _check_executor(executor)
    _check_workers(max_workers)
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
    keys = list(todo)
    jobs = [(todo[k][0].study.to_dict(), windows, keep_results) for k in keys]
    bar = progress_bar(len(runs), "sweep", "run", progress, initial=len(records))
    stream = _map_unordered(
        _execute, jobs, executor=executor, scheduler=scheduler, max_workers=max_workers
    )
    try:
        for j, (record, result) in stream:
            key = keys[j]
            if result is not None:
                result.save(store / f"{key}.npz")
            first = todo[key][0]
            record = {**record, "key": key, "values": _jsonable(first.values)}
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
    progress: bool | None = None,
) -> list[Result]:
    """Run several studies side by side and return their Results, in order (nothing stored).

    Args:
        studies: the studies.
        executor: ``"process"``, ``"dask"`` or ``"serial"``.
        scheduler: see :func:`run_sweep`.
        max_workers: worker processes; default the CPU count.
        progress: a progress bar of the runs (see :func:`run_sweep`).

    Raises:
        SimulationDiverged: a run diverged.
    """
    jobs = [(s.to_dict(),) for s in studies]
    out: dict[int, Result] = {}
    stream = _map_unordered(
        _run_one, jobs, executor=executor, scheduler=scheduler, max_workers=max_workers
    )
    bar = progress_bar(len(jobs), "runs", "run", progress)
    try:
        for i, result in stream:
            out[i] = result
            bar.update(1)
    finally:
        stream.close()
        bar.close()
    return [out[i] for i in range(len(studies))]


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
