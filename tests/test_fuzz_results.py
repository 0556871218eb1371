"""Result.load on damaged files: whatever the bytes, it loads or raises the package's error."""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st
from hypothesis.extra import numpy as hnp

from adaptive_ctrl.exceptions import AdaptiveCtrlError, ResultFileError
from adaptive_ctrl.sim.results import Result

FUZZ = settings(
    max_examples=300,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
N, n = 10, 2


def _small_result() -> Result:
    rng = np.random.default_rng(0)
    joint = {
        name: rng.normal(size=(N, n))
        for name in ("q", "q_dot", "tau", "u", "q_d", "q_d_dot", "q_d_ddot", "meas_q", "meas_q_dot")
    }
    return Result(
        t=np.arange(N) * 1e-3,
        meas_tau=rng.normal(size=(N, n)),
        signals={
            "V": rng.random(N),
            "theta_hat": rng.normal(size=(N, 3)),
            "M_hat": rng.normal(size=(N, 2, 2)),
            "flag": np.arange(N, dtype=np.int64),
        },
        settings={"robot": "paper_2dof", "rate": 1000.0, "nested": {"a": [1, None]}},
        arm_name="paper_2dof",
        **joint,
    )


@pytest.fixture(scope="module")
def saved(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, bytes, dict[str, np.ndarray]]:
    """A small saved Result: its folder, its bytes and its entries (as np.load gives them)."""
    folder = tmp_path_factory.mktemp("fuzz")
    path = _small_result().save(folder / "run.npz")
    with np.load(path) as data:
        entries = {name: data[name] for name in data.files}
    return folder, path.read_bytes(), entries


def _load(path: Path) -> None:
    """Result.load; only the package's errors may come out."""
    try:
        Result.load(path)
    except AdaptiveCtrlError as err:
        assert str(path) in str(err)


def _write_npz(path: Path, entries: dict[str, Any]) -> None:
    buffer = io.BytesIO()
    np.savez(buffer, allow_pickle=False, **entries)
    path.write_bytes(buffer.getvalue())


# -- byte-level damage ----------------------------------------------------------------------------
@FUZZ
@given(data=st.data())
def test_truncated_files_raise_the_package_error(saved, data):
    """A file cut anywhere (to nothing up to all but one byte) raises ResultFileError."""
    folder, raw, _ = saved
    cut = data.draw(st.integers(0, len(raw) - 1))
    path = folder / "cut.npz"
    path.write_bytes(raw[:cut])
    with pytest.raises(ResultFileError, match="cut.npz"):
        Result.load(path)


@FUZZ
@given(data=st.data())
def test_flipped_bytes_load_or_raise_the_package_error(saved, data):
    """Random bytes changed anywhere: a load (timestamps, say) or the package's error."""
    folder, raw, _ = saved
    damaged = bytearray(raw)
    flips = data.draw(
        st.lists(
            st.tuples(st.integers(0, len(raw) - 1), st.integers(1, 255)), min_size=1, max_size=8
        )
    )
    for position, mask in flips:
        damaged[position] ^= mask
    path = folder / "flipped.npz"
    path.write_bytes(bytes(damaged))
    _load(path)


@FUZZ
@given(data=st.data())
def test_inserted_or_deleted_bytes_load_or_raise_the_package_error(saved, data):
    """Bytes inserted or deleted at a random place: a load or the package's error."""
    folder, raw, _ = saved
    position = data.draw(st.integers(0, len(raw)))
    if data.draw(st.booleans()):
        damaged = raw[:position] + data.draw(st.binary(min_size=1, max_size=32)) + raw[position:]
    else:
        damaged = raw[:position] + raw[position + data.draw(st.integers(1, 64)) :]
    path = folder / "shifted.npz"
    path.write_bytes(damaged)
    _load(path)


# -- well-formed archives with the wrong content --------------------------------------------------
_json = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False) | st.text(max_size=8),
    lambda children: (
        st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=8), children, max_size=4)
    ),
    max_leaves=12,
)


@FUZZ
@given(data=st.data())
def test_random_metadata_raises_the_package_error(saved, data):
    """__meta__ replaced by text, random JSON, or the real one with a key dropped or replaced."""
    folder, _, entries = saved
    meta = json.loads(str(entries["__meta__"]))
    choice = data.draw(st.sampled_from(["text", "json", "drop", "replace", "array"]))
    if choice == "text":
        new: Any = np.array(data.draw(st.text(max_size=40)))
    elif choice == "json":
        new = np.array(json.dumps(data.draw(_json)))
    elif choice == "drop":
        del meta[data.draw(st.sampled_from(sorted(meta)))]
        new = np.array(json.dumps(meta))
    elif choice == "replace":
        meta[data.draw(st.sampled_from(sorted(meta)))] = data.draw(_json)
        new = np.array(json.dumps(meta))
    else:
        new = data.draw(hnp.arrays(hnp.scalar_dtypes(), hnp.array_shapes(min_dims=0, max_side=3)))
    path = folder / "meta.npz"
    _write_npz(path, {**entries, "__meta__": new})
    _load(path)


@FUZZ
@given(data=st.data())
def test_dropped_or_replaced_entries_raise_the_package_error(saved, data):
    """Entries dropped, or replaced by arrays of random dtype and shape: loaded or refused."""
    folder, _, entries = saved
    names = sorted(name for name in entries if name != "__meta__")
    changed = dict(entries)
    dropped = data.draw(st.lists(st.sampled_from(names), unique=True, max_size=3))
    for name in dropped:
        del changed[name]
    replaced = data.draw(st.lists(st.sampled_from(names), unique=True, max_size=2))
    for name in replaced:
        changed[name] = data.draw(
            hnp.arrays(
                st.one_of(hnp.scalar_dtypes(), hnp.unicode_string_dtypes()),
                hnp.array_shapes(min_dims=0, max_dims=3, max_side=N + 1),
            )
        )
    if data.draw(st.booleans()):
        changed[data.draw(st.sampled_from(["extra", "signal_0099"]))] = np.zeros(N)
    path = folder / "entries.npz"
    _write_npz(path, changed)
    _load(path)


@FUZZ
@given(data=st.data())
def test_a_damaged_member_of_a_valid_zip_raises_the_package_error(saved, data):
    """An archive rewritten with one member's bytes cut or changed (CRCs updated to match)."""
    folder, raw, _ = saved
    with zipfile.ZipFile(io.BytesIO(raw)) as archive:
        members = {info.filename: archive.read(info) for info in archive.infolist()}
    name = data.draw(st.sampled_from(sorted(members)))
    body = bytearray(members[name])
    if data.draw(st.booleans()):
        body = body[: data.draw(st.integers(0, max(0, len(body) - 1)))]
    else:
        for position, mask in data.draw(
            st.lists(
                st.tuples(st.integers(0, len(body) - 1), st.integers(1, 255)),
                min_size=1,
                max_size=4,
            )
        ):
            body[position] ^= mask
    members[name] = bytes(body)
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w") as archive:
        for member, content in members.items():
            archive.writestr(member, content)
    path = folder / "member.npz"
    path.write_bytes(buffer.getvalue())
    _load(path)


def test_the_unchanged_file_loads(saved):
    """The undamaged file loads to the Result that was saved."""
    folder, raw, _ = saved
    path = folder / "same.npz"
    path.write_bytes(raw)
    loaded = Result.load(path)
    expected = _small_result()
    for (name, x), (_, y) in zip(loaded.arrays(), expected.arrays(), strict=True):
        np.testing.assert_array_equal(x, y, err_msg=name)
