"""The record of one simulated run: time-major arrays, metrics, files and a DataFrame view.

A :class:`Result` holds every logged signal sampled at the control instants t_k (N samples):
the true state (q, q_dot, tau), the applied input u, the reference (q_d and two derivatives),
what the sensors returned, and the controller's internal signals (s, tau_hat, theta_hat, V, ...).
Arrays are time-major, ``(N, n)`` for joint signals and ``(N, ...)`` for controller signals.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

import numpy as np

from .. import _files
from ..exceptions import ResultFileError, ShapeError, SimulationError

if TYPE_CHECKING:  # pragma: no cover
    import pandas as pd

__all__ = ["Result"]

#: The joint signals of a Result, in the order of files and DataFrame columns.
_JOINT_FIELDS = (
    "q",
    "q_dot",
    "tau",
    "u",
    "q_d",
    "q_d_dot",
    "q_d_ddot",
    "meas_q",
    "meas_q_dot",
    "meas_tau",
)
_FORMAT = "adaptive_ctrl.Result/1"
#: The keys of a saved Result's metadata and their JSON types.
_META_TYPES: dict[str, tuple[type, str]] = {
    "format": (str, "a string"),
    "arm_name": (str, "a string"),
    "settings": (dict, "an object"),
    "signals": (dict, "an object"),
    "meas_tau": (bool, "a boolean"),
}


@dataclass(eq=False)
class Result:
    """The time-major record of one run.

    Attributes:
        t: sample times (N,) [s].
        q: joint positions (N, n) [rad or m].
        q_dot: joint velocities (N, n) [rad/s].
        tau: true actuator torques (N, n) [N m].
        u: applied (saturated) inputs (N, n) [unit of u], held over [t_k, t_k+1).
        q_d: desired positions (N, n).
        q_d_dot: desired velocities (N, n).
        q_d_ddot: desired accelerations (N, n).
        meas_q: measured positions (N, n).
        meas_q_dot: measured velocities (N, n).
        meas_tau: measured torques (N, n), or ``None`` without a torque sensor.
        signals: the controller's signals, name -> (N, ...) array.
        settings: a JSON-serialisable description of the run (robot, controller, actuator,
            trajectory, sensors, timing, seed, mode).
        arm_name: the robot's name.

    Raises:
        ShapeError: the arrays disagree on N or n.
    """

    t: np.ndarray
    q: np.ndarray
    q_dot: np.ndarray
    tau: np.ndarray
    u: np.ndarray
    q_d: np.ndarray
    q_d_dot: np.ndarray
    q_d_ddot: np.ndarray
    meas_q: np.ndarray
    meas_q_dot: np.ndarray
    meas_tau: np.ndarray | None = None
    signals: dict[str, np.ndarray] = field(default_factory=dict)
    settings: dict[str, Any] = field(default_factory=dict)
    arm_name: str = ""

    def __post_init__(self) -> None:
        self.t = np.asarray(self.t, dtype=float)
        if self.t.ndim != 1:
            raise ShapeError(f"Result.t has shape {self.t.shape}; expected (N,).")
        N = self.t.shape[0]
        self.q = np.asarray(self.q)
        if self.q.ndim != 2 or self.q.shape[0] != N:
            raise ShapeError(f"Result.q has shape {self.q.shape}; expected ({N}, n).")
        shape = self.q.shape
        for name in _JOINT_FIELDS[1:]:
            value = getattr(self, name)
            if value is None:
                if name == "meas_tau":
                    continue
                raise ShapeError(f"Result.{name} is missing; expected shape {shape}.")
            value = np.asarray(value)
            if value.shape != shape:
                raise ShapeError(f"Result.{name} has shape {value.shape}; expected {shape}.")
            setattr(self, name, value)
        signals = {}
        for key, value in dict(self.signals).items():
            arr = np.asarray(value)
            if arr.ndim < 1 or arr.shape[0] != N:
                raise ShapeError(
                    f"Result.signals[{key!r}] has shape {arr.shape}; its first axis must be the "
                    f"{N} samples."
                )
            signals[str(key)] = arr
        self.signals = signals
        # Normalise to what JSON gives back (tuples -> lists), so that load(save(r)) == r.
        self.settings = json.loads(json.dumps(dict(self.settings)))
        self.arm_name = str(self.arm_name)

    # -- sizes ----------------------------------------------------------------------------------
    def __len__(self) -> int:
        return int(self.t.shape[0])

    @property
    def n(self) -> int:
        """Number of joints."""
        return int(self.q.shape[1])

    @property
    def e_q(self) -> np.ndarray:
        """The tracking error e_q = q - q_d (N, n) [rad]."""
        return self.q - self.q_d

    def arrays(self) -> Iterator[tuple[str, np.ndarray]]:
        """(name, array) of every joint signal present, then ``signals[...]`` by name."""
        for name in _JOINT_FIELDS:
            value = getattr(self, name)
            if value is not None:
                yield name, value
        for key, value in self.signals.items():
            yield f"signals[{key!r}]", value

    # -- views ----------------------------------------------------------------------------------
    def _mask(self, t0: float | None, t1: float | None) -> np.ndarray:
        lo = -math.inf if t0 is None else float(t0)
        hi = math.inf if t1 is None else float(t1)
        if lo > hi:
            raise SimulationError(f"a time window needs t0 <= t1; got ({lo}, {hi}).")
        return (self.t >= lo) & (self.t <= hi)

    def slice(self, t0: float | None = None, t1: float | None = None) -> Result:
        """The samples with t0 <= t <= t1 [s], as a new Result (copies).

        Args:
            t0: start [s]; ``None`` for the first sample.
            t1: end [s]; ``None`` for the last sample.
        """
        return self._take(self._mask(t0, t1))

    def _take(self, index: Any) -> Result:
        def take(a: np.ndarray | None) -> np.ndarray | None:
            return None if a is None else np.array(a[index])

        return Result(
            t=np.array(self.t[index]),
            q=np.array(self.q[index]),
            q_dot=np.array(self.q_dot[index]),
            tau=np.array(self.tau[index]),
            u=np.array(self.u[index]),
            q_d=np.array(self.q_d[index]),
            q_d_dot=np.array(self.q_d_dot[index]),
            q_d_ddot=np.array(self.q_d_ddot[index]),
            meas_q=np.array(self.meas_q[index]),
            meas_q_dot=np.array(self.meas_q_dot[index]),
            meas_tau=take(self.meas_tau),
            signals={k: np.array(v[index]) for k, v in self.signals.items()},
            settings=self.settings,
            arm_name=self.arm_name,
        )

    # -- metrics --------------------------------------------------------------------------------
    def metrics(self, window: tuple[float | None, float | None] | None = None) -> dict[str, Any]:
        """Tracking, estimation and effort figures over a time window.

        With e = q - q_d over the samples t0 <= t_k <= t1 (K of them):

        * ``rms_e_q`` (n,) = sqrt(mean_k e_k^2) and ``max_e_q`` (n,) = max_k |e_k| [rad, or m on a
          prismatic joint], per joint; ``rms_e_q_norm`` = sqrt(mean_k ||e_k||^2) and
          ``max_e_q_norm`` = max_k ||e_k||, overall (in rad when every joint turns);
        * ``e_q_by_unit``, when the arm's joints have more than one unit (settings
          ``joint_units``): the two norms over the joints of each unit, ``{"rad": {...}, "m":
          {...}}``;
        * ``rms_tau_error`` (n,) and ``rms_tau_error_norm``: the same RMS for tau_hat - tau
          [N m], present when the controller logs ``"tau_hat"``;
        * ``rms_u`` (n,): RMS of the input [unit of u];
        * ``chatter`` (n,): total variation of u per second, sum_k |u_k+1 - u_k| / (t_K - t_1)
          [unit of u / s];
        * ``theta_hat_final``: the last row of signal ``"theta_hat"``, when logged;
        * ``window`` (t_1, t_K) [s] and ``samples`` K.

        Args:
            window: (t0, t1) [s]; ``None`` (or a ``None`` bound) for the whole run.

        Returns:
            A dict of floats and (n,) arrays.

        Raises:
            SimulationError: the window holds fewer than two samples.
        """
        t0, t1 = (None, None) if window is None else window
        mask = self._mask(t0, t1)
        K = int(np.count_nonzero(mask))
        if K < 2:
            raise SimulationError(
                f"the window {window} holds {K} sample(s); metrics need at least 2 "
                f"(the run covers [{self.t[0] if len(self) else 'n/a'}, "
                f"{self.t[-1] if len(self) else 'n/a'}] s)."
            )
        t = self.t[mask]
        e = self.e_q[mask]
        u = self.u[mask]
        span = float(t[-1] - t[0])
        out: dict[str, Any] = {
            "window": (float(t[0]), float(t[-1])),
            "samples": K,
            "rms_e_q": np.sqrt(np.mean(e**2, axis=0)),
            "max_e_q": np.max(np.abs(e), axis=0),
            "rms_e_q_norm": float(np.sqrt(np.mean(np.sum(e**2, axis=1)))),
            "max_e_q_norm": float(np.max(np.linalg.norm(e, axis=1))),
            "rms_u": np.sqrt(np.mean(u**2, axis=0)),
            "chatter": np.sum(np.abs(np.diff(u, axis=0)), axis=0) / span,
        }
        units = self.settings.get("joint_units")
        if isinstance(units, list | tuple) and len(units) == e.shape[1] and len(set(units)) > 1:
            out["e_q_by_unit"] = {
                unit: {
                    "rms_e_q_norm": float(np.sqrt(np.mean(np.sum(part**2, axis=1)))),
                    "max_e_q_norm": float(np.max(np.linalg.norm(part, axis=1))),
                }
                for unit in dict.fromkeys(units)
                for part in [e[:, [u_ == unit for u_ in units]]]
            }
        tau_hat = self.signals.get("tau_hat")
        if tau_hat is not None and tau_hat.shape == self.tau.shape:
            err = tau_hat[mask] - self.tau[mask]
            out["rms_tau_error"] = np.sqrt(np.mean(err**2, axis=0))
            out["rms_tau_error_norm"] = float(np.sqrt(np.mean(np.sum(err**2, axis=1))))
        theta_hat = self.signals.get("theta_hat")
        if theta_hat is not None:
            out["theta_hat_final"] = np.array(theta_hat[mask][-1])
        return out

    # -- files ----------------------------------------------------------------------------------
    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the Result to an ``.npz`` file, losslessly, without ever clobbering a file.

        The arrays are stored as they are (dtype and bits); the settings as a JSON string. The
        file is written to a temporary file in the same folder and moved over ``path`` with
        ``os.replace``, so a crash leaves either the old file or the new one, never half of one.
        A missing folder is created (with its parents); a folder at ``path`` is never replaced.

        Args:
            path: the file to write (no suffix is added).

        Returns:
            The path written.

        Raises:
            ResultFileError: ``path`` is a folder, or its folder is a file or cannot be created
                (the message names the path).
            OSError: the file cannot be written (disk full, no permission); an existing file at
                ``path`` is then left as it was.
        """
        target = Path(path)
        if target.is_dir():
            raise ResultFileError(
                f"cannot save the Result to '{target}': it is a folder; give a file path such "
                f"as '{target / 'run.npz'}'."
            )
        folder = target.parent
        if folder.exists() and not folder.is_dir():
            raise ResultFileError(
                f"cannot save the Result to '{target}': '{folder}' is a file, not a folder."
            )
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise ResultFileError(
                f"cannot save the Result to '{target}': its folder '{folder}' cannot be created "
                f"({err.strerror or err})."
            ) from err
        arrays: dict[str, np.ndarray] = {"t": self.t}
        for name in _JOINT_FIELDS:
            value = getattr(self, name)
            if value is not None:
                arrays[name] = value
        signal_keys = {}
        for i, (key, value) in enumerate(self.signals.items()):
            entry = f"signal_{i:04d}"
            signal_keys[entry] = key
            arrays[entry] = value
        meta = {
            "format": _FORMAT,
            "arm_name": self.arm_name,
            "settings": self.settings,
            "signals": signal_keys,
            "meas_tau": self.meas_tau is not None,
        }
        arrays["__meta__"] = np.array(json.dumps(meta))
        return _files.write_atomically(
            target, lambda fh: np.savez(fh, allow_pickle=False, **arrays)
        )

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Result:
        """Read a Result written by :meth:`save`, checking everything it reads.

        The file must be a complete ``.npz`` archive whose metadata (``__meta__``, a JSON object
        with ``format``, ``arm_name``, ``settings``, ``signals`` and ``meas_tau`` of the right
        types) describes its entries: ``t`` (N,) floats, every joint field (N, n) real numbers
        (``meas_tau`` exactly when the metadata says so), and each signal numbers with N rows.

        The sizes in the zip's directory are checked before any entry is read: entries that
        would expand to more than 20 times the file's size (and more than 64 MiB) are refused,
        and each entry's ``.npy`` header must describe exactly the bytes the directory gives it,
        so that a crafted file cannot make it allocate more.

        Raises:
            ResultFileError: the file is missing, a folder, empty, not a zip/npz file, truncated
                or corrupted, too large once expanded, or its metadata or entries are not those
                of a saved Result (the message names the file and what is wrong). A
                :class:`SimulationError`.
        """
        source = Path(path)
        entries = _read_npz(source)
        where = f"Result file '{source}'"
        meta = _read_meta(where, entries.pop("__meta__", None))
        signal_entries: dict[str, str] = meta["signals"]
        expected = {"t", *_JOINT_FIELDS}
        if not meta["meas_tau"]:
            expected.discard("meas_tau")
        missing = [name for name in ("t", *_JOINT_FIELDS) if name in expected - set(entries)]
        if missing:
            names = ", ".join(f"'{name}'" for name in missing)
            verb = "is" if len(missing) == 1 else "are"
            hint = (
                " (its metadata says the run had a torque sensor)" if "meas_tau" in missing else ""
            )
            raise ResultFileError(
                f"{where}: field{'s' if len(missing) > 1 else ''} {names} {verb} missing{hint}; "
                f"a saved Result has t, {', '.join(_JOINT_FIELDS)}."
            )
        for entry in signal_entries:
            if entry not in entries:
                raise ResultFileError(
                    f"{where}: the entry {entry!r} of signal {signal_entries[entry]!r} is missing."
                )
        unknown = sorted(set(entries) - expected - set(signal_entries))
        if unknown:
            hint = (
                " (its metadata says the run had no torque sensor)"
                if unknown == ["meas_tau"]
                else ""
            )
            raise ResultFileError(
                f"{where}: it has an entry {unknown[0]!r} that its metadata does not "
                f"describe{hint}; a saved Result has t, the joint fields and the listed signals."
            )
        t = entries["t"]
        if t.dtype.kind != "f" or t.ndim != 1:
            raise ResultFileError(
                f"{where}: field 't' is a {t.dtype} array of shape {t.shape}; expected the "
                "sample times, floats of shape (N,)."
            )
        N = t.shape[0]
        q = entries["q"]
        if q.dtype.kind not in "iuf" or q.ndim != 2:
            raise ResultFileError(
                f"{where}: field 'q' is a {q.dtype} array of shape {q.shape}; expected real "
                f"numbers of shape (N, n) = ({N}, n)."
            )
        for name in _JOINT_FIELDS:
            if name not in entries:
                continue
            value = entries[name]
            if value.dtype.kind not in "iuf":
                raise ResultFileError(
                    f"{where}: field {name!r} has dtype {value.dtype}; expected real numbers."
                )
            if value.ndim != 2 or value.shape[0] != N:
                raise ResultFileError(
                    f"{where}: field {name!r} has shape {value.shape}: "
                    f"{value.shape[0] if value.ndim else 0} samples, t has {N}; expected "
                    f"({N}, n)."
                )
            if value.shape != q.shape:
                raise ResultFileError(
                    f"{where}: field {name!r} has shape {value.shape}; expected {q.shape} like q."
                )
        signals = {}
        for entry, key in signal_entries.items():
            value = entries[entry]
            if value.dtype.kind not in "biufc":
                raise ResultFileError(
                    f"{where}: signal {key!r} has dtype {value.dtype}; expected numbers."
                )
            samples = value.shape[0] if value.ndim else 0
            if value.ndim == 0 or samples != N:
                raise ResultFileError(
                    f"{where}: signal {key!r} has {samples} samples, t has {N} (its shape is "
                    f"{value.shape}; expected ({N}, ...))."
                )
            signals[key] = value
        return cls(
            **{name: entries[name] for name in ("t", *_JOINT_FIELDS) if name in entries},
            signals=signals,
            settings=meta["settings"],
            arm_name=meta["arm_name"],
        )

    # -- tables ---------------------------------------------------------------------------------
    def to_dataframe(self) -> pd.DataFrame:
        """A pandas view: index ``t`` [s], one column per entry, e.g. ``"q[0]"``, ``"u[1]"``.

        Controller signals follow the joint signals: a per-sample scalar is one column
        (``"V"``), a vector gives ``"tau_hat[0]"``, ..., and a matrix ``"name[i,j]"``.
        """
        import pandas as pd

        columns: dict[str, np.ndarray] = {}
        for name, value in self._named_arrays():
            columns.update(_columns(name, value))
        frame = pd.DataFrame(columns, index=pd.Index(self.t, name="t"))
        return frame

    def _named_arrays(self) -> Iterator[tuple[str, np.ndarray]]:
        for name in _JOINT_FIELDS:
            value = getattr(self, name)
            if value is not None:
                yield name, value
        yield from self.signals.items()

    def __repr__(self) -> str:
        span = f"[{self.t[0]:.6g}, {self.t[-1]:.6g}] s" if len(self) else "empty"
        return (
            f"Result({self.arm_name!r}, n={self.n}, N={len(self)}, {span}, "
            f"signals={list(self.signals)})"
        )


def _columns(name: str, value: np.ndarray) -> Mapping[str, np.ndarray]:
    if value.ndim == 1:
        return {name: value}
    flat = value.reshape(value.shape[0], -1)
    index = np.ndindex(*value.shape[1:])
    return {f"{name}[{','.join(str(i) for i in idx)}]": flat[:, k] for k, idx in enumerate(index)}


def _json_type(value: Any) -> str:
    if isinstance(value, bool):
        return "boolean"
    if isinstance(value, int | float):
        return "number"
    names = {str: "string", dict: "object", list: "array", type(None): "null"}
    return names.get(type(value), type(value).__name__)


def _read_npz(path: Path) -> dict[str, np.ndarray]:
    """Every entry of the npz file ``path``; ResultFileError for anything that is not one."""
    where = f"Result file '{path}'"
    try:
        fh = open(path, "rb")  # closed by the with below, also when parsing fails
    except FileNotFoundError as err:
        raise ResultFileError(
            f"{where} does not exist; give the path of a file written by Result.save."
        ) from err
    except IsADirectoryError as err:
        raise ResultFileError(
            f"{where} is a folder; give the path of a file written by Result.save."
        ) from err
    except OSError as err:
        raise ResultFileError(f"{where} cannot be read: {err.strerror or err}.") from err
    with fh:
        head = fh.read(8)
        if not head:
            raise ResultFileError(
                f"{where} is empty (0 bytes), not a saved Result; it was cut off or never written."
            )
        if not head.startswith((b"PK\x03\x04", b"PK\x05\x06")):
            kind = "a .npy array file" if head.startswith(b"\x93NUMPY") else f"starts with {head!r}"
            raise ResultFileError(
                f"{where} is not a zip/npz file ({kind}); Result.load reads the .npz files that "
                "Result.save writes."
            )
        fh.seek(0)
        _check_sizes(where, fh, os.fstat(fh.fileno()).st_size)
        fh.seek(0)
        try:
            data = np.load(fh, allow_pickle=False)
        except Exception as err:  # any failure to parse the archive means a damaged file
            raise ResultFileError(
                f"{where} is truncated or corrupted: it starts like a zip/npz file but its zip "
                f"directory cannot be read ({type(err).__name__}: {err}); save the run again."
            ) from err
        entries: dict[str, np.ndarray] = {}
        with data:
            for name in data.files:
                try:
                    entries[name] = data[name]
                except Exception as err:  # as above: bad CRC, short data, bad header, pickle
                    raise ResultFileError(
                        f"{where} is truncated or corrupted: its entry {name!r} cannot be read "
                        f"({type(err).__name__}: {err}); save the run again."
                    ) from err
                if not isinstance(entries[name], np.ndarray):  # numpy hands back other bytes
                    raise ResultFileError(
                        f"{where} is corrupted: its entry {name!r} is not a .npy array (its "
                        "header is damaged); save the run again."
                    )
    return entries


#: The most that the entries of a Result file may expand to: this many times the file's size
#: (Result.save stores its arrays uncompressed, about 1 time), or _MIN_BOUND if that is larger.
_MAX_EXPANSION = 20
_MIN_BOUND = 64 * 2**20


def _check_sizes(where: str, fh: IO[bytes], file_size: int) -> None:
    """Refuse an archive whose entries would expand past the bound, before reading any of them.

    The sizes come from the zip's directory; each entry's ``.npy`` header (read alone, a few
    bytes) must then describe exactly the bytes its directory entry holds, so that no array is
    allocated larger than what the bound let through (the zip module stops an entry there).

    Raises:
        ResultFileError: the entries are too large, or an entry is not a plain ``.npy`` array of
            the size its directory entry says.
    """
    import zipfile

    bound = max(_MAX_EXPANSION * file_size, _MIN_BOUND)
    try:
        with zipfile.ZipFile(fh) as archive:
            infos = archive.infolist()
            total = sum(info.file_size for info in infos)
            if total > bound:
                largest = max(infos, key=lambda info: info.file_size)
                raise ResultFileError(
                    f"{where} is refused: its entries would expand to {total} bytes, more than "
                    f"{_MAX_EXPANSION} times the file's {file_size} bytes (entry "
                    f"{largest.filename!r}: {largest.compress_size} bytes that expand to "
                    f"{largest.file_size}); Result.save stores its arrays uncompressed."
                )
            for info in infos:
                with archive.open(info) as entry:
                    _check_entry(where, info, entry)
    except ResultFileError:
        raise
    except Exception as err:  # any failure to parse a header means a damaged file (as below)
        raise ResultFileError(
            f"{where} is truncated or corrupted: its zip directory or an entry's header cannot "
            f"be read ({type(err).__name__}: {err}); save the run again."
        ) from err


def _check_entry(where: str, info: Any, entry: IO[bytes]) -> None:
    """An entry's ``.npy`` header must describe exactly the bytes the zip says it holds."""
    readers = {
        (1, 0): np.lib.format.read_array_header_1_0,
        (2, 0): np.lib.format.read_array_header_2_0,
    }
    version = np.lib.format.read_magic(entry)
    if version not in readers:
        raise ResultFileError(
            f"{where} is not a saved Result: its entry {info.filename!r} is a .npy file of "
            f"version {version}; Result.save writes versions 1.0 and 2.0."
        )
    shape, _, dtype = readers[version](entry)
    expected = entry.tell() + math.prod(shape) * dtype.itemsize
    if dtype.hasobject or expected != info.file_size:
        raise ResultFileError(
            f"{where} is corrupted: its entry {info.filename!r} has a header for a {dtype} "
            f"array of shape {shape} ({expected} bytes with the header), but the entry holds "
            f"{info.file_size} bytes; save the run again."
        )


def _read_meta(where: str, value: np.ndarray | None) -> dict[str, Any]:
    """The checked metadata of a saved Result, from its ``__meta__`` entry."""
    if value is None:
        raise ResultFileError(
            f"{where} is not a saved Result (no __meta__ entry; Result.save writes one with the "
            "metadata)."
        )
    if value.ndim != 0 or value.dtype.kind != "U":
        raise ResultFileError(
            f"{where}: its metadata (__meta__) is a {value.dtype} array of shape {value.shape}; "
            "expected one JSON string."
        )
    try:
        meta = json.loads(str(value))
    except (ValueError, RecursionError) as err:
        raise ResultFileError(
            f"{where}: its metadata (__meta__) is not valid JSON ({err})."
        ) from err
    keys = ", ".join(_META_TYPES)
    if not isinstance(meta, dict):
        raise ResultFileError(
            f"{where}: its metadata (__meta__) is a JSON {_json_type(meta)}; expected an object "
            f"with the keys {keys}."
        )
    if "format" in meta and meta["format"] != _FORMAT:
        raise ResultFileError(f"{where} has format {meta['format']!r}; expected {_FORMAT!r}.")
    for key, (kind, name) in _META_TYPES.items():
        if key not in meta:
            raise ResultFileError(
                f"{where}: its metadata key {key!r} is missing; a saved Result's metadata has "
                f"{keys}."
            )
        if not isinstance(meta[key], kind):
            raise ResultFileError(
                f"{where}: its metadata {key!r} is a JSON {_json_type(meta[key])}; expected {name}."
            )
    seen: set[str] = set()
    for entry, key in meta["signals"].items():
        if not isinstance(key, str):
            raise ResultFileError(
                f"{where}: its metadata names signal entry {entry!r} with a JSON "
                f"{_json_type(key)}; expected a string."
            )
        if key in seen:
            raise ResultFileError(f"{where}: its metadata lists signal {key!r} twice.")
        if entry in ("t", "__meta__", *_JOINT_FIELDS):
            raise ResultFileError(
                f"{where}: its metadata lists the field {entry!r} as signal {key!r}."
            )
        seen.add(key)
    return meta
