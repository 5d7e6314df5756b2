"""Position / velocity control and the live parameter snapshot."""

from __future__ import annotations

import numpy as np
import pytest

from handtune.live import LiveParams, control_step
from live_support import ScriptedSource, plain, run_virtual, tiny_decoder

DT = 1 / 30


def test_position_command_is_the_output():
    out = control_step(np.array([0.9, -0.9]), np.array([0.25, -0.5]), np.array([False, False]),
                       1.0, DT)
    np.testing.assert_array_equal(out, [0.25, -0.5])


def test_velocity_integrates_at_tick_rate_with_top_speed():
    command = np.zeros(2)
    velocity = np.array([True, True])
    for _ in range(10):
        command = control_step(command, np.array([0.6, -0.3]), velocity, 1.0, DT)
    np.testing.assert_allclose(command, [10 * 0.6 / 30, -10 * 0.3 / 30], atol=1e-15)
    # top speed 2: twice as far in the same ticks
    command = np.zeros(2)
    for _ in range(10):
        command = control_step(command, np.array([0.6, -0.3]), velocity, 2.0, DT)
    np.testing.assert_allclose(command, [0.4, -0.2], atol=1e-15)


def test_velocity_is_clamped_to_the_range():
    command = np.zeros(2)
    velocity = np.array([True, False])
    for _ in range(100):  # 100 ticks at output 1 would reach 3.33 unclamped
        command = control_step(command, np.array([1.0, 1.0]), velocity, 1.0, DT)
        assert np.all(np.abs(command) <= 1.0)
    np.testing.assert_array_equal(command, [1.0, 1.0])
    for _ in range(15):  # back down at the same speed: 15 ticks of -1 -> 1 - 0.5
        command = control_step(command, np.array([-1.0, 0.0]), velocity, 1.0, DT)
    np.testing.assert_allclose(command, [0.5, 0.0], atol=1e-12)


def test_control_never_passes_a_non_finite_value():
    out = control_step(np.zeros(3), np.array([np.nan, np.inf, -np.inf]), np.array([True] * 3),
                       1.0, DT)
    assert np.all(np.isfinite(out)) and np.all(np.abs(out) <= 1)


def test_velocity_in_the_loop_integrates_each_tick():
    decoder, frame_for = tiny_decoder()
    frame = frame_for([0.6, -0.4])
    params = plain(velocity=np.array([True, False]))
    _, rec = run_virtual(decoder, ScriptedSource(6, lambda slot: frame), params, 120)
    r = rec.recording()
    expected = np.clip(np.cumsum(r.output[:, 0]) / 30.0, -1, 1)  # never clipped before 1
    assert expected[-1] == 1.0
    first_full = int(np.argmax(expected >= 1.0))
    np.testing.assert_allclose(r.command[:first_full, 0], expected[:first_full], atol=1e-12)
    assert np.all(r.command[first_full:, 0] == 1.0)
    np.testing.assert_array_equal(r.command[:, 1], r.output[:, 1])  # position DOF


def test_live_params_validate_and_zero_disabled_dofs():
    p = LiveParams.build(np.full((2, 2), 0.2), np.ones((2, 2)), enabled=[True, False],
                         modes=["position", "velocity"], top_speed=0.5, version=3)
    np.testing.assert_array_equal(p.gains, [[1, 1], [0, 0]])
    np.testing.assert_array_equal(p.velocity, [False, True])
    assert p.top_speed == 0.5 and p.version == 3 and p.n_dofs == 2
    with pytest.raises(ValueError, match="thresholds"):
        LiveParams(np.full((2, 2), 1.0), np.ones((2, 2)), np.zeros(2, bool))
    with pytest.raises(ValueError, match="gains"):
        LiveParams(np.zeros((2, 2)), -np.ones((2, 2)), np.zeros(2, bool))
    with pytest.raises(ValueError, match=r"gains: expected shape \(2, 2\)"):
        LiveParams(np.zeros((2, 2)), np.ones((3, 2)), np.zeros(2, bool))
    with pytest.raises(ValueError, match="modes"):
        LiveParams.build(np.zeros((2, 2)), np.ones((2, 2)), modes=["position", "speed"])
    with pytest.raises(ValueError, match="top_speed"):
        LiveParams.build(np.zeros((2, 2)), np.ones((2, 2)), top_speed=0)
    with pytest.raises(ValueError):  # frozen arrays
        p.thresholds[0, 0] = 0.5
