"""Properties of Result: exact files, the DataFrame view, metrics, slicing, validation."""

import io
import json
import os
from pathlib import Path

import numpy as np
import pytest

from adaptive_ctrl.exceptions import ResultFileError, ShapeError, SimulationError
from adaptive_ctrl.sim.results import Result


def _result(rng, N=50, n=3, with_torque=True, **extra):
    t = np.arange(N) * 1e-2
    fields = {
        name: rng.normal(size=(N, n))
        for name in ("q", "q_dot", "tau", "u", "q_d", "q_d_dot", "q_d_ddot", "meas_q", "meas_q_dot")
    }
    signals = {
        "V": rng.random(N),
        "tau_hat": rng.normal(size=(N, n)),
        "theta_hat": rng.normal(size=(N, 2)),
        "M_hat": rng.normal(size=(N, 2, 2)),
        "flag": (rng.random(N) > 0.5).astype(np.int64),
        "odd name/with.dots": rng.normal(size=(N, 1)),
    }
    settings = {"robot": "test", "gains": (1.0, 2.0), "nested": {"a": [1, 2, None]}, "rate": 100.0}
    return Result(
        t=t,
        meas_tau=rng.normal(size=(N, n)) if with_torque else None,
        signals=signals,
        settings=settings,
        arm_name="test",
        **fields,
        **extra,
    )


def _assert_identical(a, b):
    names_a = [name for name, _ in a.arrays()]
    names_b = [name for name, _ in b.arrays()]
    assert names_a == names_b
    for (name, x), (_, y) in zip(a.arrays(), b.arrays(), strict=True):
        assert x.dtype == y.dtype, name
        assert np.array_equal(x, y), name
    assert np.array_equal(a.t, b.t)
    assert (a.meas_tau is None) == (b.meas_tau is None)
    assert a.settings == b.settings
    assert a.arm_name == b.arm_name


@pytest.mark.parametrize("with_torque", [True, False])
def test_save_load_round_trip_is_exact(tmp_path: Path, with_torque):
    """load(save(r)) has every array bit-equal (dtype too), equal settings and None fields."""
    rng = np.random.default_rng(0)
    result = _result(rng, with_torque=with_torque)
    path = result.save(tmp_path / "run.npz")
    loaded = Result.load(path)
    _assert_identical(result, loaded)
    assert list(loaded.signals) == list(result.signals)
    assert loaded.settings["gains"] == [1.0, 2.0]  # JSON's view, fixed at construction
    assert os.listdir(tmp_path) == ["run.npz"]


def test_save_keeps_the_path_as_given(tmp_path: Path):
    """No suffix is appended: the file lands exactly at the path."""
    result = _result(np.random.default_rng(1))
    assert result.save(tmp_path / "run.result") == tmp_path / "run.result"
    _assert_identical(result, Result.load(tmp_path / "run.result"))


def test_save_never_clobbers_on_failure(tmp_path: Path, monkeypatch):
    """A save that fails midway leaves the old file intact and no temporary file behind."""
    rng = np.random.default_rng(2)
    old = _result(rng)
    path = old.save(tmp_path / "run.npz")
    before = path.read_bytes()

    def broken(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez", broken)
    with pytest.raises(OSError, match="disk full"):
        _result(rng).save(path)
    assert path.read_bytes() == before
    assert os.listdir(tmp_path) == ["run.npz"]


def test_save_replaces_an_existing_file(tmp_path: Path):
    """Saving over a file replaces it whole."""
    rng = np.random.default_rng(3)
    path = _result(rng).save(tmp_path / "run.npz")
    new = _result(rng, N=7)
    new.save(path)
    _assert_identical(new, Result.load(path))


def test_load_refuses_other_files(tmp_path: Path):
    """A .npz that is not a saved Result raises SimulationError."""
    np.savez(tmp_path / "other.npz", a=np.zeros(3))
    with pytest.raises(SimulationError, match="not a saved Result"):
        Result.load(tmp_path / "other.npz")


def test_dataframe_has_one_column_per_entry():
    """Columns are 'q[0]'.., 'u[1]'.., 'V', 'tau_hat[0]'.., 'M_hat[0,1]'; the index is t."""
    rng = np.random.default_rng(4)
    result = _result(rng, N=20, n=3)
    frame = result.to_dataframe()
    assert frame.index.name == "t"
    np.testing.assert_array_equal(frame.index.to_numpy(), result.t)
    expected = ["q[0]", "q[2]", "u[1]", "q_d_ddot[2]", "meas_tau[0]", "V", "tau_hat[2]"]
    expected += ["theta_hat[1]", "M_hat[0,1]", "M_hat[1,0]", "flag", "odd name/with.dots[0]"]
    for column in expected:
        assert column in frame.columns, column
    np.testing.assert_array_equal(frame["u[1]"].to_numpy(), result.u[:, 1])
    np.testing.assert_array_equal(frame["M_hat[1,0]"].to_numpy(), result.signals["M_hat"][:, 1, 0])
    np.testing.assert_array_equal(frame["V"].to_numpy(), result.signals["V"])
    joint_columns = 10 * 3
    signal_columns = 1 + 3 + 2 + 4 + 1 + 1
    assert frame.shape == (20, joint_columns + signal_columns)
    assert "meas_tau[0]" not in _result(rng, with_torque=False).to_dataframe().columns


def test_metrics_match_their_definitions():
    """RMS/max errors, torque-estimate RMS, effort, chatter and final estimates over a window."""
    rng = np.random.default_rng(5)
    result = _result(rng, N=101, n=2)
    m = result.metrics(window=(0.2, 0.6))
    mask = (result.t >= 0.2) & (result.t <= 0.6)
    e = (result.q - result.q_d)[mask]
    np.testing.assert_allclose(m["rms_e_q"], np.sqrt(np.mean(e**2, axis=0)))
    np.testing.assert_allclose(m["max_e_q"], np.abs(e).max(axis=0))
    np.testing.assert_allclose(m["rms_e_q_norm"], np.sqrt(np.mean(np.sum(e**2, axis=1))))
    np.testing.assert_allclose(m["max_e_q_norm"], np.linalg.norm(e, axis=1).max())
    tau_err = (result.signals["tau_hat"] - result.tau)[mask]
    np.testing.assert_allclose(m["rms_tau_error"], np.sqrt(np.mean(tau_err**2, axis=0)))
    np.testing.assert_allclose(m["rms_u"], np.sqrt(np.mean(result.u[mask] ** 2, axis=0)))
    np.testing.assert_array_equal(m["theta_hat_final"], result.signals["theta_hat"][mask][-1])
    assert m["samples"] == 41
    np.testing.assert_allclose(m["window"], (0.2, 0.6))


def test_chatter_is_the_total_variation_of_u_per_second():
    """U alternating +-1 every 10 ms has a total variation of 200 per second per joint."""
    rng = np.random.default_rng(6)
    result = _result(rng, N=101, n=2)
    result.u[:] = np.where(np.arange(101) % 2 == 0, 1.0, -1.0)[:, None]
    np.testing.assert_allclose(result.metrics()["chatter"], [200.0, 200.0])
    result.u[:] = np.linspace(0, 3, 101)[:, None]  # monotone: variation 3 over 1 s
    np.testing.assert_allclose(result.metrics()["chatter"], [3.0, 3.0])


def test_metrics_need_two_samples():
    """A window with fewer than two samples raises SimulationError."""
    result = _result(np.random.default_rng(7))
    with pytest.raises(SimulationError, match="at least 2"):
        result.metrics(window=(0.1, 0.1))
    with pytest.raises(SimulationError, match="t0 <= t1"):
        result.metrics(window=(0.3, 0.1))


def test_slice_keeps_the_inclusive_window_as_copies():
    """slice(t0, t1) keeps t0 <= t <= t1 in every array; it does not alias the original."""
    rng = np.random.default_rng(8)
    result = _result(rng)
    part = result.slice(0.1, 0.2)
    np.testing.assert_allclose(part.t, result.t[10:21])
    np.testing.assert_array_equal(part.signals["M_hat"], result.signals["M_hat"][10:21])
    np.testing.assert_array_equal(part.meas_tau, result.meas_tau[10:21])
    np.testing.assert_array_equal(part.e_q, result.e_q[10:21])
    part.q[0, 0] = 1e9
    assert result.q[10, 0] != 1e9
    assert len(part) == 11 and len(result) == 50


def test_inconsistent_arrays_raise_shape_error():
    """Arrays that disagree on N or n, or signals without the time axis, raise ShapeError."""
    rng = np.random.default_rng(9)
    with pytest.raises(ShapeError, match="Result.u"):
        _result(rng).__class__(**{**_fields(rng), "u": np.zeros((5, 2))})
    with pytest.raises(ShapeError, match="signals"):
        Result(**_fields(rng), signals={"V": np.zeros(4)})
    with pytest.raises(ShapeError, match="Result.t"):
        Result(**{**_fields(rng), "t": np.zeros((5, 1))})


def _fields(rng, N=5, n=3):
    out = {
        name: rng.normal(size=(N, n))
        for name in ("q", "q_dot", "tau", "u", "q_d", "q_d_dot", "q_d_ddot", "meas_q", "meas_q_dot")
    }
    out["t"] = np.arange(N, dtype=float)
    return out


def test_saved_file_has_the_normal_mode(tmp_path):
    """A saved Result gets the mode of a normally created file (not mkstemp's 0600)."""
    probe = tmp_path / "probe"
    probe.write_text("")
    t = np.linspace(0.0, 1.0, 3)
    z = np.zeros((3, 2))
    result = Result(t, z, z, z, z, z, z, z, z, z)
    path = result.save(tmp_path / "run.npz")
    assert os.stat(path).st_mode & 0o777 == os.stat(probe).st_mode & 0o777


# -- damaged files ------------------------------------------------------------------------------
def _entries(path: Path) -> dict:
    with np.load(path) as data:
        return {name: data[name] for name in data.files}


def _rewrite(path: Path, entries: dict) -> Path:
    np.savez(path, allow_pickle=False, **entries)
    return path


def _damaged_files(tmp_path: Path) -> dict[str, tuple[Path, str]]:
    """Each damaged file and a phrase its error must contain."""
    path = _result(np.random.default_rng(5)).save(tmp_path / "run.npz")
    raw = path.read_bytes()
    entries = _entries(path)
    meta = json.loads(str(entries["__meta__"]))
    out: dict[str, tuple[Path, str]] = {}

    def put(name: str, content: bytes, phrase: str) -> None:
        (tmp_path / name).write_bytes(content)
        out[name] = (tmp_path / name, phrase)

    put("truncated.npz", raw[: len(raw) // 2], "truncated")
    flipped = bytearray(raw)
    flipped[len(raw) // 3] ^= 0xFF
    put("corrupted.npz", bytes(flipped), "corrupted")
    put("empty.npz", b"", "empty (0 bytes)")
    put("text.npz", b"t,q\n0,1\n", "not a zip/npz file")
    no_q = {k: v for k, v in entries.items() if k != "q"}
    out["no_q.npz"] = (_rewrite(tmp_path / "no_q.npz", no_q), "field 'q' is missing")
    short = {**entries, "signal_0000": entries["signal_0000"][:5]}
    out["short.npz"] = (
        _rewrite(tmp_path / "short.npz", short),
        "signal 'V' has 5 samples, t has 50",
    )
    bad_json = {**entries, "__meta__": np.array("{'format': 1")}
    out["bad_json.npz"] = (
        _rewrite(tmp_path / "bad_json.npz", bad_json),
        "metadata (__meta__) is not valid JSON",
    )
    no_key = {**entries, "__meta__": np.array(json.dumps({**meta, "signals": None}))}
    out["no_key.npz"] = (
        _rewrite(tmp_path / "no_key.npz", no_key),
        "metadata 'signals' is a JSON null; expected an object",
    )
    text_u = {**entries, "u": entries["u"].astype(str)}
    out["text_u.npz"] = (_rewrite(tmp_path / "text_u.npz", text_u), "field 'u' has dtype <U")
    wide = {**entries, "tau": np.zeros((50, 4))}
    out["wide.npz"] = (_rewrite(tmp_path / "wide.npz", wide), "expected (50, 3) like q")
    return out


def test_load_refuses_every_damaged_file_with_one_error(tmp_path: Path):
    """Each damaged file raises ResultFileError naming the file and what is wrong.

    Truncated, corrupted, empty, text, a missing field, a short signal, bad metadata, bad dtypes
    and shapes.
    """
    for name, (path, phrase) in _damaged_files(tmp_path).items():
        with pytest.raises(ResultFileError) as info:
            Result.load(path)
        message = str(info.value)
        assert str(path) in message, name
        assert phrase in message, (name, message)
        assert isinstance(info.value, SimulationError) and isinstance(info.value, ValueError)


def test_load_of_a_missing_file_or_a_folder(tmp_path: Path):
    """A missing path or a folder: ResultFileError saying so."""
    with pytest.raises(ResultFileError, match="does not exist"):
        Result.load(tmp_path / "nope.npz")
    with pytest.raises(ResultFileError, match="is a folder"):
        Result.load(tmp_path)


def test_save_to_a_folder_is_refused_and_a_missing_folder_is_created(tmp_path: Path):
    """save() to a folder names it and leaves it; a missing parent folder is created."""
    result = _result(np.random.default_rng(6))
    (tmp_path / "keep").mkdir()
    (tmp_path / "keep" / "inside.txt").write_text("keep me")
    with pytest.raises(ResultFileError, match=r"it is a folder; give a file path such as"):
        result.save(tmp_path / "keep")
    assert (tmp_path / "keep" / "inside.txt").read_text() == "keep me"
    path = result.save(tmp_path / "new" / "deeper" / "run.npz")
    _assert_identical(result, Result.load(path))
    (tmp_path / "file").write_text("x")
    with pytest.raises(ResultFileError, match="is a file, not a folder"):
        result.save(tmp_path / "file" / "run.npz")


def _bomb(path: Path, megabytes: int) -> Path:
    """A 0.1 MB zip whose one deflated entry is a valid .npy of ``megabytes`` MB of zeros."""
    import zipfile

    count = megabytes * 2**20 // 8
    header = io.BytesIO()
    np.lib.format.write_array_header_1_0(
        header, {"descr": "<f8", "fortran_order": False, "shape": (count,)}
    )
    chunk = bytes(2**20)
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as archive:
        with archive.open("t.npy", "w", force_zip64=True) as entry:
            entry.write(header.getvalue())
            for _ in range(megabytes):
                entry.write(chunk)
    return path


def test_load_refuses_a_zip_bomb_before_reading_it(tmp_path: Path):
    """A small file with one entry that expands 1000-fold: refused, with little memory used."""
    import tracemalloc

    path = _bomb(tmp_path / "bomb.npz", 100)
    assert path.stat().st_size < 2**20
    tracemalloc.start()
    try:
        with pytest.raises(ResultFileError, match=r"bomb\.npz' is refused: its entries would "):
            Result.load(path)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 8 * 2**20


def test_load_refuses_an_entry_whose_header_claims_more_than_it_holds(tmp_path: Path):
    """A header for 10^12 floats in a 100-byte entry: refused before any array is made."""
    import zipfile

    header = io.BytesIO()
    np.lib.format.write_array_header_1_0(
        header, {"descr": "<f8", "fortran_order": False, "shape": (10**12,)}
    )
    path = tmp_path / "liar.npz"
    with zipfile.ZipFile(path, "w") as archive:
        archive.writestr("t.npy", header.getvalue() + bytes(100))
    with pytest.raises(ResultFileError, match=r"entry 't.npy' has a header for a float64 array"):
        Result.load(path)
