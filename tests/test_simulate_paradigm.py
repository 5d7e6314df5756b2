"""The cued paradigm: trial timing, blocks, targets and validation of its settings."""

from __future__ import annotations

import numpy as np
import pytest

from handtune.simulate import MOVEMENTS_13, cue_trajectory, movement_target


@pytest.mark.parametrize("hold_s", [5.0, 2.0, 0.1])
def test_cue_windows_have_the_paper_timing(hold_s):
    kinematics, bounds, labels = cue_trajectory(trials=4, hold_s=hold_s, rest_s=2.0)
    assert bounds.shape == (52, 2) and len(labels) == 52
    window = (0.7 + hold_s + 0.7) * 30
    assert np.all(np.abs(np.diff(bounds, axis=1)[:, 0] - window) <= 1)
    # Blocked: all trials of movement 1, then movement 2, ...
    assert labels == tuple(label for label, _ in MOVEMENTS_13 for _ in range(4))
    # The cue is away from rest exactly inside the windows, and reaches each target.
    inside = np.zeros(len(kinematics), dtype=bool)
    for (start, stop), label in zip(bounds, labels):
        inside[start:stop] = True
        window = kinematics[start:stop]
        assert np.all(np.any(window != 0, axis=1))
        peak = window[np.argmax(np.abs(window).sum(axis=1))]
        np.testing.assert_allclose(peak, movement_target(label), atol=0.02)
    assert not np.any(kinematics[~inside])
    assert np.all(np.abs(kinematics) <= 1)


def test_cue_trajectory_rejects_bad_input():
    with pytest.raises(ValueError, match="movement"):
        cue_trajectory(["thumb_twist+"])
    with pytest.raises(ValueError, match="trials"):
        cue_trajectory(trials=0)
    with pytest.raises(ValueError, match="hold_s"):
        cue_trajectory(hold_s=-1.0)
