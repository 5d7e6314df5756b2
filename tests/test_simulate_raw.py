"""Raw mode: 1 kHz EMG and spike trains carry what the 30 Hz model does; file round trip."""

from __future__ import annotations

import json

import numpy as np

from handtune.session import DOF_NAMES
from handtune.simulate import save_raw, simulate_raw, simulate_session


def corr(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.corrcoef(a, b)[0, 1])


def test_raw_mode_shapes_and_rates(tmp_path):
    movements = ["index_flex+", "wrist_flex-"]
    raw = simulate_raw("amputee-emg", seed=1, trials=1, hold_s=2.0, movements=movements)
    session = simulate_session("amputee-emg", seed=1, trials=1, hold_s=2.0, movements=movements)
    duration = session.duration_s
    assert float(raw["emg_rate_hz"]) == 1000.0 and float(raw["kinematics_rate_hz"]) == 30.0
    assert raw["emg"].shape == (round(duration * 1000), 32)
    np.testing.assert_array_equal(raw["kinematics"], session.kinematics)
    np.testing.assert_allclose(raw["trial_bounds_s"], session.trial_bounds / 30.0)
    assert tuple(raw["dof_names"]) == DOF_NAMES
    assert tuple(raw["trial_movements"]) == session.trial_movements
    assert int(raw["neural_electrodes"]) == 192 and float(raw["duration_s"]) == duration
    times, electrodes = raw["spike_times"], raw["spike_electrodes"]
    assert len(times) == len(electrodes) > 100
    assert np.all(np.diff(times) >= 0) and times[0] >= 0 and times[-1] < duration
    assert electrodes.min() >= 0 and electrodes.max() < 192
    # Spike counts per electrode follow the 30 Hz model's mean rates.
    counts = np.bincount(electrodes, minlength=192) / duration
    model = session.features[:, :192].mean(axis=0)
    assert corr(counts, model) > 0.95
    # EMG: MAV rises with the movement; a little 60 Hz hum.
    emg = raw["emg"].astype(np.float64)
    (a, b), rest = session.trial_bounds[0] * 1000 // 30, slice(0, 1500)
    rise = np.abs(emg[a + 600 : b - 300]).mean(axis=0) / np.abs(emg[rest]).mean(axis=0)
    assert rise.max() > 3 and np.median(rise) > 1
    spectrum = np.abs(np.fft.rfft(emg[rest, 0]))
    freqs = np.fft.rfftfreq(1500, 1e-3)
    assert spectrum[np.argmin(np.abs(freqs - 60))] > 3 * np.median(
        spectrum[(freqs > 40) & (freqs < 80)]
    )
    json.loads(str(raw["meta"]))
    save_raw(tmp_path / "raw.npz", raw)
    with np.load(tmp_path / "raw.npz", allow_pickle=False) as f:
        assert set(f.files) == set(raw)
        np.testing.assert_array_equal(f["emg"], raw["emg"])


def test_raw_mode_without_neural_and_end_to_end():
    from handtune.features import raw_to_session

    raw = simulate_raw("intact-semg", seed=0, trials=1, hold_s=2.0)
    assert "spike_times" not in raw and raw["emg"].shape[1] == 32
    features = raw_to_session(raw).features
    model = simulate_session("intact-semg", seed=0, trials=1, hold_s=2.0).features
    n = min(len(features), len(model))
    r = [corr(features[:n, k], model[:n, k]) for k in range(528)]
    assert np.median(r) > 0.7  # the raw signals carry the same information as the model
    ratio = features[:n].mean(axis=0) / model[:n].mean(axis=0)
    assert 0.8 < np.median(ratio) < 1.1  # and the same MAV scale
