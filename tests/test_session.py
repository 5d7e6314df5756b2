"""Session model, file format 1 and its validation: one test per rejection."""

from __future__ import annotations

import io
import json
import zipfile

import numpy as np
import pytest

from conftest import make_session
from handtune.session import Session, SessionError, load_session


def arrays_of(session: Session) -> dict[str, np.ndarray]:
    return {
        "features": session.features,
        "kinematics": session.kinematics,
        "rate_hz": np.asarray(session.rate_hz),
        "trial_bounds": session.trial_bounds,
        "channel_kinds": np.asarray(session.channel_kinds),
        "dof_names": np.asarray(session.dof_names),
    }


def write_npz(path, arrays) -> None:
    with open(path, "wb") as f:
        np.savez(f, **arrays)


def test_round_trip_keeps_every_field(tmp_path, small_session):
    session = make_session(
        channel_names=[f"emg{i}" for i in range(5)],
        trial_movements=["a", "b", "c", "d"],
        meta={"participant": "P1", "date": "2026-12-13"},
    )
    session.save(tmp_path / "s.npz")
    loaded = load_session(tmp_path / "s.npz")
    np.testing.assert_array_equal(loaded.features, session.features)
    np.testing.assert_array_equal(loaded.kinematics, session.kinematics)
    np.testing.assert_array_equal(loaded.trial_bounds, session.trial_bounds)
    assert loaded.rate_hz == 30.0
    assert loaded.channel_names == session.channel_names
    assert loaded.trial_movements == ("a", "b", "c", "d")
    assert loaded.meta == {"participant": "P1", "date": "2026-12-13"}
    assert not list(tmp_path.glob("*.tmp")), "temporary file left behind"


def test_segments_partition_the_session(small_session):
    segments = small_session.segments()
    # Trials at [20, 50), [70, 100), [120, 150), [170, 200); T = 220.
    np.testing.assert_array_equal(segments, [[0, 60], [60, 110], [110, 160], [160, 220]])
    assert segments[0, 0] == 0 and segments[-1, 1] == small_session.n_samples
    np.testing.assert_array_equal(segments[1:, 0], segments[:-1, 1])


def test_intended_and_movements_follow_the_cue(small_session):
    np.testing.assert_array_equal(
        small_session.intended(), [[True, False], [False, True], [True, False], [False, True]]
    )
    assert small_session.movements() == ("thumb_flex+", "thumb_abd+", "thumb_flex-", "thumb_abd-")


def test_aligned_delays_the_cue_and_moves_the_bounds(small_session):
    aligned = small_session.aligned(5)
    np.testing.assert_array_equal(aligned.kinematics[:5], 0.0)
    np.testing.assert_array_equal(aligned.kinematics[5:], small_session.kinematics[:-5])
    np.testing.assert_array_equal(aligned.trial_bounds, small_session.trial_bounds + 5)
    assert aligned.features is small_session.features
    assert aligned.movements() == small_session.movements()


def test_aligned_clips_bounds_to_the_end():
    session = make_session(n_trials=2)
    t = session.n_samples
    aligned = session.aligned(t - session.trial_bounds[-1, 0] - 3)
    assert aligned.trial_bounds[-1, 1] == t


def rejection(tmp_path, change=None, drop=None, **arrays_override):
    arrays = arrays_of(make_session())
    arrays.update(arrays_override)
    if drop:
        del arrays[drop]
    if change:
        change(arrays)
    write_npz(tmp_path / "bad.npz", arrays)
    with pytest.raises(SessionError) as info:
        load_session(tmp_path / "bad.npz")
    return str(info.value)


def test_rejects_missing_key(tmp_path):
    assert rejection(tmp_path, drop="kinematics") == "kinematics: missing key"


def test_rejects_wrong_rank(tmp_path):
    msg = rejection(tmp_path, features=np.zeros(220))
    assert msg.startswith("features: expected a 2-D array")


def test_rejects_wrong_dtype(tmp_path):
    msg = rejection(tmp_path, kinematics=np.zeros((220, 2), dtype="U3"))
    assert msg.startswith("kinematics: expected a float array")


def test_rejects_length_mismatch(tmp_path):
    msg = rejection(tmp_path, kinematics=np.zeros((219, 2)))
    assert "kinematics: 219 samples but features has 220" in msg


def test_rejects_non_finite_with_count_and_first_index(tmp_path):
    features = make_session().features.copy()
    features[7, 3] = np.nan
    features[9, 1] = np.inf
    msg = rejection(tmp_path, features=features)
    assert msg == "features: 2 non-finite values (NaN or inf), the first at index (7, 3)"


def test_rejects_kinematics_outside_unit_range(tmp_path):
    kinematics = make_session().kinematics.copy()
    kinematics[30, 0] = 1.5
    assert "kinematics: 1 values outside [-1, 1], the first at index (30, 0)" in rejection(
        tmp_path, kinematics=kinematics
    )


def test_rejects_unsorted_trials(tmp_path):
    bounds = np.array([[70, 100], [20, 50], [120, 150], [170, 200]])
    assert "trial_bounds: not sorted" in rejection(tmp_path, trial_bounds=bounds)


def test_rejects_overlapping_trials(tmp_path):
    bounds = np.array([[20, 80], [70, 100], [120, 150], [170, 200]])
    assert rejection(tmp_path, trial_bounds=bounds) == "trial_bounds: trials 0 and 1 overlap"


def test_rejects_out_of_range_trials(tmp_path):
    bounds = np.array([[20, 50], [70, 100], [120, 150], [170, 230]])
    assert "trial 3 [170, 230) is out of range [0, 220]" in rejection(tmp_path, trial_bounds=bounds)


def test_rejects_empty_trials(tmp_path):
    bounds = np.array([[20, 50], [70, 70], [120, 150], [170, 200]])
    assert "trial_bounds: trial 1 is empty" in rejection(tmp_path, trial_bounds=bounds)


def test_rejects_unknown_channel_kind(tmp_path):
    kinds = np.array(["emg", "emg", "eeg", "emg", "emg"])
    assert "channel_kinds: unknown kind 'eeg'" in rejection(tmp_path, channel_kinds=kinds)


def test_rejects_unknown_dof(tmp_path):
    assert "dof_names: unknown DOF 'pinky'" in rejection(
        tmp_path, dof_names=np.array(["thumb_flex", "pinky"])
    )


def test_rejects_repeated_dof(tmp_path):
    assert "dof_names: DOF 'thumb_flex' is repeated" in rejection(
        tmp_path, dof_names=np.array(["thumb_flex", "thumb_flex"])
    )


def test_rejects_pickled_objects(tmp_path):
    arrays = arrays_of(make_session())
    arrays["channel_kinds"] = np.array(["emg"] * 5, dtype=object)
    with open(tmp_path / "bad.npz", "wb") as f:
        np.savez(f, **arrays)  # object arrays are pickled inside the .npy
    with pytest.raises(SessionError, match="channel_kinds: pickled object arrays are not allowed"):
        load_session(tmp_path / "bad.npz")


def test_rejects_declared_size_before_reading(tmp_path):
    big = np.zeros((200_000, 5))  # 8 MB decompressed, tiny compressed
    arrays = arrays_of(make_session())
    arrays["features"] = big
    with open(tmp_path / "bomb.npz", "wb") as f:
        np.savez_compressed(f, **arrays)
    assert (tmp_path / "bomb.npz").stat().st_size < 100_000
    with pytest.raises(SessionError, match="decompressed arrays declare .* more than the 1000000"):
        load_session(tmp_path / "bomb.npz", max_bytes=1_000_000)


def test_rejects_a_file_that_is_not_a_zip(tmp_path):
    (tmp_path / "x.npz").write_bytes(b"hello, not a zip")
    with pytest.raises(SessionError, match="not a .npz"):
        load_session(tmp_path / "x.npz")


def test_rejects_truncated_file(tmp_path, small_session):
    small_session.save(tmp_path / "s.npz")
    data = (tmp_path / "s.npz").read_bytes()
    (tmp_path / "t.npz").write_bytes(data[: len(data) // 2])
    with pytest.raises(SessionError):
        load_session(tmp_path / "t.npz")


def test_rejects_unknown_member(tmp_path):
    buffer = io.BytesIO()
    arrays = arrays_of(make_session())
    np.savez(buffer, **arrays)
    with zipfile.ZipFile(buffer, "a") as z:
        z.writestr("../../etc/passwd", "x")
    (tmp_path / "m.npz").write_bytes(buffer.getvalue())
    with pytest.raises(SessionError, match="unexpected member"):
        load_session(tmp_path / "m.npz")


def test_rejects_bad_meta_json(tmp_path):
    assert "meta: not valid JSON" in rejection(tmp_path, meta=np.asarray("{not json"))


def test_meta_must_be_an_object_when_constructed():
    with pytest.raises(SessionError, match="meta: expected a JSON object"):
        make_session(meta=json.dumps({"a": 1}))


def test_rejects_mismatched_trial_movements():
    with pytest.raises(SessionError, match="trial_movements: 3 labels for 4 trials"):
        make_session(trial_movements=["a", "b", "c"])


def test_session_arrays_are_read_only(small_session):
    with pytest.raises(ValueError):
        small_session.features[0, 0] = 1.0
