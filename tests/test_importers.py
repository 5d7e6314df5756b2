"""handtune.importers: MATLAB v5 / v7.3 round trips, NinaPro DB1/DB2, the dispatcher."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest
import scipy.io
import scipy.signal

from conftest import make_session, require_ninapro
from handtune.decoder import Decoder
from handtune.features import emg_features, raw_to_session
from handtune.importers import (
    FORMATS,
    ImportFormatError,
    import_file,
    import_mat,
    import_ninapro,
)
from handtune.session import DOF_NAMES, Session, SessionError


# -- helpers ----------------------------------------------------------------------------------
def session_variables(session) -> dict:
    """A session as MATLAB would hold it: doubles, cell arrays and char matrices."""
    variables = {
        "features": session.features,
        "kinematics": session.kinematics,
        "rate_hz": session.rate_hz,
        "trial_bounds": session.trial_bounds.astype(float),  # MATLAB numbers are doubles
        "channel_kinds": list(session.channel_kinds),
        "dof_names": list(session.dof_names),
        "trial_movements": list(session.movements()),
        "meta": json.dumps(session.meta),
    }
    if session.channel_names is not None:
        variables["channel_names"] = list(session.channel_names)
    return variables


def write_v5(path, variables: dict) -> None:
    """scipy.io.savemat; lists of strings become cell arrays (char matrices for dof_names)."""
    out = {}
    for key, value in variables.items():
        if isinstance(value, list) and key != "dof_names":
            cell = np.empty((1, len(value)), dtype=object)
            cell[0, :] = value
            out[key] = cell
        elif isinstance(value, list):
            out[key] = np.array(value)  # a space-padded char matrix
        else:
            out[key] = value
    scipy.io.savemat(path, out)


def write_v73(path, variables: dict) -> None:
    """An HDF5 file laid out as MATLAB 7.3 writes one: column-major, char as uint16, cells as
    references, a 512-byte user block."""
    with h5py.File(path, "w", userblock_size=512) as f:
        for key, value in variables.items():
            if isinstance(value, str):
                _char(f, key, value)
            elif isinstance(value, list):
                refs = [
                    _char(f.require_group("#refs#"), f"{key}{i}", s).ref
                    for i, s in enumerate(value)
                ]
                ds = f.create_dataset(key, data=np.array(refs, dtype=h5py.ref_dtype)[:, None])
                ds.attrs["MATLAB_class"] = np.bytes_("cell")
            else:
                value = np.atleast_2d(np.asarray(value, dtype=float))
                ds = f.create_dataset(key, data=value.T)
                ds.attrs["MATLAB_class"] = np.bytes_("double")
    with open(path, "r+b") as f:
        f.write(b"MATLAB 7.3 MAT-file, written by handtune's tests")


def _char(group, name: str, text: str):
    ds = group.create_dataset(name, data=np.array([[ord(c)] for c in text], dtype=np.uint16))
    ds.attrs["MATLAB_class"] = np.bytes_("char")
    return ds


def assert_same_session(a, b) -> None:
    np.testing.assert_array_equal(a.features, b.features)
    np.testing.assert_array_equal(a.kinematics, b.kinematics)
    np.testing.assert_array_equal(a.trial_bounds, b.trial_bounds)
    assert a.rate_hz == b.rate_hz
    assert a.channel_kinds == b.channel_kinds and a.dof_names == b.dof_names
    assert a.channel_names == b.channel_names and a.movements() == b.movements()
    assert a.meta == b.meta


def raw_variables() -> dict:
    rng = np.random.default_rng(0)
    t = np.arange(300) / 100.0
    return {
        "emg": rng.standard_normal((3000, 3)),
        "emg_rate_hz": 1000.0,
        "spike_times": np.sort(rng.uniform(0, 3, 50)),
        "spike_electrodes": rng.integers(0, 4, 50).astype(float),
        "neural_electrodes": 4.0,
        "kinematics": np.column_stack([0.5 * np.sin(t), np.zeros_like(t)]),
        "kinematics_rate_hz": 100.0,
        "trial_bounds_s": np.array([[0.2, 1.0], [1.5, 2.5]]),
        "dof_names": ["index_flex", "wrist_flex"],
        "channel_names": ["n0", "n1", "n2", "n3", "left", "mid", "right"],
    }


def raw_arrays(variables: dict) -> dict:
    """The same raw session as numpy arrays, as in a raw .npz."""
    out = {}
    for key, value in variables.items():
        out[key] = np.array(value) if isinstance(value, list) else np.asarray(value)
    out["spike_electrodes"] = out["spike_electrodes"].astype(int)
    out["neural_electrodes"] = np.asarray(4)
    return out


# -- MATLAB -----------------------------------------------------------------------------------
@pytest.mark.parametrize("writer", [write_v5, write_v73], ids=["v5", "v7.3"])
def test_mat_format1_round_trip(tmp_path, writer):
    session = make_session(
        n_channels=4,
        channel_names=["a", "bb", "ccc", "d"],
        trial_movements=["one", "two", "one", "two"],
        meta={"participant": "P7", "notes": "héllo"},
    )
    path = tmp_path / "session.mat"
    writer(path, session_variables(session))
    assert_same_session(import_mat(path), session)
    assert_same_session(import_file("mat", path), session)


@pytest.mark.parametrize("writer", [write_v5, write_v73], ids=["v5", "v7.3"])
def test_mat_raw_keys_become_features(tmp_path, writer):
    variables = raw_variables()
    path = tmp_path / "raw.mat"
    writer(path, variables)
    fractions: list[float] = []
    session = import_mat(path, fractions.append)
    expected = raw_to_session(raw_arrays(variables))
    assert_same_session(session, expected)
    assert session.channel_names[:5] == ("n0", "n1", "n2", "n3", "left")
    assert "left-mid" in session.channel_names
    np.testing.assert_allclose(session.features[:, 4:], emg_features(variables["emg"]), atol=1e-12)
    assert fractions[-1] == 1.0


def test_mat_problems_are_named(tmp_path):
    session = make_session()
    variables = session_variables(session)
    write_v5(tmp_path / "extra.mat", {**variables, "oops": 1.0})
    with pytest.raises(ImportFormatError, match="oops: unknown key"):
        import_mat(tmp_path / "extra.mat")
    write_v5(tmp_path / "frac.mat", {**variables, "trial_bounds": variables["trial_bounds"] + 0.5})
    with pytest.raises(ImportFormatError, match="trial_bounds: expected whole numbers"):
        import_mat(tmp_path / "frac.mat")
    missing = {k: v for k, v in variables.items() if k != "dof_names"}
    write_v5(tmp_path / "missing.mat", missing)
    with pytest.raises(ImportFormatError, match="dof_names: missing key"):
        import_mat(tmp_path / "missing.mat")
    write_v5(tmp_path / "bad.mat", {**variables, "kinematics": 2 * variables["kinematics"]})
    with pytest.raises(SessionError, match="kinematics"):
        import_mat(tmp_path / "bad.mat")
    write_v5(tmp_path / "nothing.mat", {"x": 1.0})
    with pytest.raises(ImportFormatError, match="neither format-1 keys"):
        import_mat(tmp_path / "nothing.mat")
    (tmp_path / "junk.mat").write_bytes(b"definitely not MATLAB")
    with pytest.raises(ImportFormatError, match="junk.mat: not a MATLAB file"):
        import_mat(tmp_path / "junk.mat")
    with pytest.raises(ImportFormatError, match="no such file"):
        import_mat(tmp_path / "absent.mat")
    with h5py.File(tmp_path / "struct.mat", "w") as f:
        f.create_group("features")
    with pytest.raises(ImportFormatError, match="structs are not supported"):
        import_mat(tmp_path / "struct.mat")


def test_import_file_dispatches_and_rejects_unknown_formats(tmp_path):
    assert FORMATS == ("mat", "ninapro", "raw")
    np.savez(tmp_path / "raw.npz", **raw_arrays(raw_variables()))
    session = import_file("raw", tmp_path / "raw.npz")
    assert session.n_channels == 4 + 6
    with pytest.raises(ImportFormatError, match="unknown format 'csv'"):
        import_file("csv", tmp_path / "raw.npz")


# -- NinaPro ----------------------------------------------------------------------------------
def fake_ninapro(path, runs, rate=100.0, electrodes=10, exercise=1, seed=0) -> np.ndarray:
    """A NinaPro-like file: runs = [(code, seconds)], 0 = rest. Returns the label."""
    label = np.concatenate([np.full(round(sec * rate), code) for code, sec in runs])
    rng = np.random.default_rng(seed)
    emg = np.abs(rng.standard_normal((len(label), electrodes))) * (1 + (label[:, None] > 0))
    scipy.io.savemat(
        path,
        {
            "emg": emg,
            "restimulus": label[:, None].astype(np.uint8),
            "rerepetition": (label[:, None] > 0).astype(np.uint8),
            "subject": np.array([[3]], dtype=np.uint8),
            "exercise": np.array([[exercise]], dtype=np.uint8),
            "glove": np.zeros((len(label), 22)),
        },
    )
    return label


def test_ninapro_db1_labels_cues_and_trials(tmp_path):
    path = tmp_path / "S3_A1_E1.mat"
    runs = [(0, 2.0), (1, 3.0), (0, 2.0), (5, 2.0), (0, 1.0), (10, 1.5), (9, 1.5), (0, 2.0)]
    label = fake_ninapro(path, runs)
    session = import_ninapro(path)
    data = scipy.io.loadmat(path)
    np.testing.assert_array_equal(
        session.features, scipy.signal.resample_poly(data["emg"], 3, 10, axis=0)
    )
    assert session.rate_hz == 30.0 and session.dof_names == DOF_NAMES
    assert session.channel_names == tuple(f"emg{i}" for i in range(10))
    # 30 Hz label = the nearest 100 Hz sample; runs of one code are trials (10 then 9 split)
    frame_label = label[np.round(np.arange(session.n_samples) * 10 / 3).astype(int)]
    np.testing.assert_array_equal(
        session.trial_bounds, [[60, 150], [210, 270], [300, 345], [345, 390]]
    )
    assert np.all(frame_label[60:150] == 1) and frame_label[59] == 0
    assert session.movements() == ("index_flex+", "ring_flex+", "thumb_abd+", "thumb_abd-")
    index = DOF_NAMES.index
    np.testing.assert_array_equal(session.kinematics[60:150, index("index_flex")], 1.0)
    np.testing.assert_array_equal(session.kinematics[300:345, index("thumb_abd")], 1.0)
    np.testing.assert_array_equal(session.kinematics[345:390, index("thumb_abd")], -1.0)
    assert session.kinematics[210:270].sum() == 0.0  # ring moves no DOF of this hand
    assert np.abs(session.kinematics).sum() == 90 + 45 + 45
    intended = session.intended()
    assert intended[0].tolist() == [False, False, True, False, False, False]
    assert not intended[1].any()
    assert session.meta["subject"] == 3 and "Atzori" in session.meta["citation"]
    assert session.meta["trial_repetitions"] == [1, 1, 1, 1]


def test_ninapro_db2_raw_emg_becomes_mav_features(tmp_path):
    path = tmp_path / "S1_E1_A1.mat"
    fake_ninapro(path, [(0, 1.0), (13, 2.0), (0, 1.0)], rate=2000.0, electrodes=12)
    with pytest.raises(ImportFormatError, match="no DOF mapping for DB2 exercise 1"):
        import_ninapro(path)
    mapping = {13: ("wrist_flex+", {"wrist_flex": 1.0})}
    session = import_ninapro(path, mapping=mapping)
    assert session.n_channels == 12 + 66 and session.n_samples == 120
    np.testing.assert_allclose(
        session.features, emg_features(scipy.io.loadmat(path)["emg"], 2000.0), atol=1e-12
    )
    # frame k is labelled by its last raw sample: frames 30..89 are the movement
    np.testing.assert_array_equal(session.trial_bounds, [[30, 90]])
    assert session.channel_names[12] == "emg0-emg1"
    with pytest.raises(ImportFormatError, match="unknown DOF"):
        import_ninapro(path, mapping={13: ("x", {"pinky": 1.0})})
    with pytest.raises(ImportFormatError, match="code 13 is not in the mapping"):
        import_ninapro(path, mapping={1: ("x", {})})


def test_ninapro_rejects_files_without_its_keys(tmp_path):
    scipy.io.savemat(tmp_path / "x.mat", {"emg": np.zeros((10, 10))})
    with pytest.raises(ImportFormatError, match="restimulus: missing key"):
        import_ninapro(tmp_path / "x.mat")


@pytest.mark.realdata
def test_ninapro_s1_imports_into_a_session_that_trains():
    path = require_ninapro() / "S1_A1_E1.mat"
    session = import_file("ninapro", path)
    n_raw = len(scipy.io.loadmat(path, variable_names=["restimulus"])["restimulus"])
    assert session.n_samples == int(np.ceil(n_raw * 3 / 10))
    assert session.n_trials == 120 and session.n_channels == 10
    movements = session.movements()
    assert {m: movements.count(m) for m in set(movements)} == {
        name: 10
        for name in [
            "index_flex+",
            "index_flex-",
            "middle_flex+",
            "middle_flex-",
            "ring_flex+",
            "ring_flex-",
            "little_flex+",
            "little_flex-",
            "thumb_abd+",
            "thumb_abd-",
            "thumb_flex+",
            "thumb_flex-",
        ]
    }
    intended = session.intended()
    np.testing.assert_array_equal(intended.sum(axis=0), [20, 20, 20, 20, 0, 0])
    decoder = Decoder(channels=10).fit(session)
    decoded = decoder.predict(session.features)
    assert np.isfinite(decoded).all() and np.all(np.abs(decoded) <= 1.0)
    cue = session.aligned(decoder.lag_).kinematics
    for dof in ("thumb_abd", "index_flex", "middle_flex"):
        d = DOF_NAMES.index(dof)
        assert np.corrcoef(decoded[:, d], cue[:, d])[0, 1] > 0.2, dof


def test_mat_variables_are_size_checked_before_loading(tmp_path, monkeypatch):

    from handtune import importers
    from handtune.importers import matlab

    path = tmp_path / "bomb.mat"
    scipy.io.savemat(path, {"features": np.zeros((2000, 100))}, do_compression=True)
    assert path.stat().st_size < 50_000
    monkeypatch.setattr(matlab, "MAX_MAT_BYTES", 1_000_000)  # the .mat reader's limit
    with pytest.raises(importers.ImportFormatError, match="declare 1600000 bytes, more than"):
        importers.import_mat(path)
    # v7.3 (HDF5, chunked and compressed): the same, from the datasets' declared shapes;
    # raw signals are exempt (read by rows, never whole).
    path = tmp_path / "bomb73.mat"
    with h5py.File(path, "w") as f:
        f.create_dataset("features", shape=(100, 2000), dtype="f8", compression="gzip")
        f.create_dataset("emg", shape=(32, 10**6), dtype="f8", compression="gzip")
    assert path.stat().st_size < 200_000
    with pytest.raises(importers.ImportFormatError,
                       match="bomb73.mat: variables other than raw signals declare 1600000 "
                             "bytes, more than"):
        importers.import_mat(path)
    # ... also what a cell array refers to, which the cell itself declares as a few refs.
    path = tmp_path / "cellbomb73.mat"
    with h5py.File(path, "w") as f:
        target = f.create_dataset("#refs#/a", shape=(100, 2000), dtype="f8", compression="gzip")
        f.create_dataset("channel_names", data=np.array([[target.ref]], dtype=h5py.ref_dtype))
    with pytest.raises(importers.ImportFormatError, match="declare 16000.. bytes, more than"):
        importers.import_mat(path)


def test_corrupt_v73_file_is_an_import_error(tmp_path):

    from handtune.importers import ImportFormatError, import_mat

    path = tmp_path / "broken.mat"
    with h5py.File(path, "w") as f:
        f["features"] = np.zeros((10, 2))
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 3])  # the superblock stays, the rest is gone
    with pytest.raises(ImportFormatError, match="broken.mat: not a readable MATLAB"):
        import_mat(path)


# -- what a file declares, before it is read (issue 14) ---------------------------------------
def test_mat5_scan_reads_what_each_variable_holds(tmp_path):
    from handtune.importers import mat5

    cell = np.empty((1, 3), dtype=object)
    cell[0, :] = ["a", "bb", "emg3"]
    for compressed in (False, True):
        path = tmp_path / f"v{compressed}.mat"
        scipy.io.savemat(path, {"channel_names": cell, "features": np.ones((10, 3)),
                                "x": np.uint8([1, 2])}, do_compression=compressed)
        names, found = mat5.scan(path)
        assert names == ["channel_names", "features", "x"]
        assert [(i.kind, i.dims) for i in found["channel_names"].items] == [
            ("char", (1, 1)), ("char", (1, 2)), ("char", (1, 4))]
        assert (found["features"].kind, found["features"].dims) == ("double", (10, 3))
        assert found["features"].memory == 2 * 10 * 3 * 8  # the read buffer and the array
        assert found["x"].memory == 2 + 2
        _, only = mat5.scan(path, {"x"})
        assert set(only) == {"x"}
    scipy.io.savemat(tmp_path / "s.mat", {"s": {"a": 1}})
    with pytest.raises(mat5.MatError, match="struct arrays are not supported"):
        mat5.scan(tmp_path / "s.mat")
    data = (tmp_path / "vFalse.mat").read_bytes()
    (tmp_path / "cut.mat").write_bytes(data[: len(data) - 40])
    with pytest.raises(mat5.MatError, match="incomplete file"):
        mat5.scan(tmp_path / "cut.mat")


def test_mat5_refuses_a_hidden_matrix_from_its_header(tmp_path):
    """A cell array in a string key holding 400 MB of zeros (a few KB compressed): refused
    from the entry's header, without decompressing it."""
    import tracemalloc

    session = make_session(n_trials=8)
    variables = session_variables(session)
    big = np.empty((1, 1), dtype=object)
    big[0, 0] = np.zeros((50_000, 1000))
    out = {k: v for k, v in variables.items() if k not in ("channel_kinds", "dof_names",
                                                            "trial_movements")}
    out.update(channel_kinds=np.asarray(variables["channel_kinds"], dtype=object),
               dof_names=np.asarray(variables["dof_names"], dtype=object), channel_names=big)
    scipy.io.savemat(tmp_path / "hide.mat", out, do_compression=True)
    del big, out
    tracemalloc.start()
    with pytest.raises(ImportFormatError, match=r"channel_names: a cell entry is a double array "
                                                r"of \(50000, 1000\)"):
        import_file("mat", tmp_path / "hide.mat")
    with pytest.raises(ImportFormatError):
        import_file("ninapro", tmp_path / "hide.mat")  # NinaPro reads none of its variables
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak < 20 * 1024**2, peak  # not the 400 MB


def test_v73_raw_signal_never_written_is_refused(tmp_path):
    path = tmp_path / "never.mat"
    write_v73(path, {k: v for k, v in raw_variables().items() if k != "emg"})
    with h5py.File(path, "a") as f:
        f.create_dataset("emg", shape=(4, 10_000_000), dtype="f8", chunks=(4, 10_000))
    with pytest.raises(ImportFormatError, match=r"emg: declares \(10000000, 4\) \(320000000 "
                                                r"bytes\) but the file stores none of it"):
        import_mat(path)


def test_the_raw_plan_bounds_what_an_import_allocates(tmp_path):
    """The plan is an upper bound of the real peak (numpy's allocations, as tracemalloc sees
    them) and not a wild one: a budget at the measured peak is refused, three times it is not."""
    import tracemalloc

    from handtune.session import TooLarge
    from handtune.simulate import save_raw, simulate_raw

    path = tmp_path / "raw.npz"
    save_raw(path, simulate_raw("amputee-emg", seed=0, trials=1, hold_s=2.0))
    tracemalloc.start()
    raw_to_session(path, memory_bytes=None)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    with pytest.raises(TooLarge, match="memory budget"):
        raw_to_session(path, memory_bytes=peak)
    assert raw_to_session(path, memory_bytes=3 * peak).n_channels == 720


def test_compact_saving_keeps_the_session(tmp_path):
    from handtune.session import compact_dtype, load_session
    from handtune.store.arrays import map_member

    base = make_session(n_trials=8, n_channels=4)
    cases = [(np.round(base.features * 100), np.uint8), (np.round(base.features * 1000),
                                                         np.uint16),
             (np.round(base.features * 1000) - 5000, np.int16),
             (base.features.astype(np.float32).astype(np.float64), np.float32),
             (base.features, np.float64)]
    for features, dtype in cases:
        session = Session(**{**{k: getattr(base, k) for k in (
            "kinematics", "rate_hz", "trial_bounds", "channel_kinds", "dof_names")},
            "features": features})
        assert compact_dtype(session.features) == np.dtype(dtype)
        session.save(tmp_path / "c.npz", compact=True)
        assert map_member(tmp_path / "c.npz", "features").dtype == np.dtype(dtype)
        again = load_session(tmp_path / "c.npz")
        np.testing.assert_array_equal(again.features, session.features)
        assert again.fingerprint() == session.fingerprint()
