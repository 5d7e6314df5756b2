"""The optional output stages (docs/design.md, "Output stages"): each exact to a plain
reference loop, the live loop's per-tick stages equal to the batch ones, the control modes,
and the parameter model's stage fields."""

from __future__ import annotations

import math

import numpy as np
import pytest

from handtune.decoder import Decoder, modify
from handtune.decoder.stages import staged_command
from handtune.decoder.stages.competition import (
    COMPETING_THRESHOLD_MAX,
    competition_level,
    modify_competing,
)
from handtune.decoder.stages.latch import LatchState, latch_column, latch_filter
from handtune.live import LiveLoop, LiveParams, VirtualClock
from handtune.live.control import control_step, latching_step
from handtune.live.stages import OutputStages
from handtune.params import (
    ParamsError,
    ParamSet,
    dof_from_dict,
    params_from_dicts,
    patched,
    with_arrays,
)
from handtune.signals.sources import ReplaySource

DOFS = ("thumb_flex", "thumb_abd", "index_flex", "middle_flex", "wrist_flex", "wrist_pron")


def reference_latch(y: list[float], c: float) -> list[float]:
    """out += min(1, C Δ²) Δ, Δ = y - out, from out = 0: the formula as written."""
    out, o = [], 0.0
    for value in y:
        delta = value - o
        o = o + min(1.0, c * delta * delta) * delta
        out.append(o)
    return out


def reference_modify_one(x: float, t_pos: float, t_neg: float, g_pos: float,
                         g_neg: float) -> float:
    if x >= 0:
        y = max((x * g_pos - t_pos) / (1 - t_pos), 0.0)
    else:
        y = min((x * g_neg + t_neg) / (1 - t_neg), 0.0)
    return min(max(y, -1.0), 1.0)


def reference_competition(x: np.ndarray, thresholds: np.ndarray, gains: np.ndarray,
                          c: np.ndarray) -> np.ndarray:
    """t'_d = t_d + c_d max_{j != d, j active} |x_j|, capped, then the modification, one
    sample and one DOF at a time."""
    n, d = x.shape
    active = [bool(np.any(gains[j] > 0)) for j in range(d)]
    out = np.zeros_like(x)
    for t in range(n):
        for k in range(d):
            level = max([abs(x[t, j]) for j in range(d) if j != k and active[j]], default=0.0)
            tp, tn = thresholds[k]
            if c[k] > 0:
                tp = max(tp, min(tp + c[k] * level, COMPETING_THRESHOLD_MAX))
                tn = max(tn, min(tn + c[k] * level, COMPETING_THRESHOLD_MAX))
            out[t, k] = reference_modify_one(x[t, k], tp, tn, gains[k, 0], gains[k, 1])
    return out


@pytest.fixture()
def stream():
    rng = np.random.default_rng(4)
    x = np.cumsum(rng.normal(0, 0.08, (600, 6)), axis=0)
    x = np.clip(x - x.mean(axis=0), -1.2, 1.2)
    thresholds = rng.uniform(0.05, 0.4, (6, 2))
    gains = rng.uniform(0.6, 2.5, (6, 2))
    gains[5] = 0.0  # a disabled DOF never competes
    return x, thresholds, gains


@pytest.mark.parametrize("c", [0.7, 3.0, 50.0, 1e4])
def test_latch_equals_the_formula(c):
    rng = np.random.default_rng(1)
    y = np.where(rng.random(3000) < 0.5, 0.0, rng.uniform(-1, 1, 3000))
    y = np.convolve(y, np.ones(5) / 5, mode="same")
    np.testing.assert_allclose(latch_column(y, c), reference_latch(y.tolist(), c),
                               rtol=0, atol=1e-15)


def test_latch_passes_large_steps_and_damps_small_ones():
    c = 100.0  # |Δ| >= 0.1 passes at once
    out = latch_column(np.array([0.5, 0.5, 0.52, 0.52]), c)
    assert out[0] == 0.5 and out[1] == 0.5
    assert 0.5 < out[2] < 0.501  # a jitter of 0.02 moves the output by 0.02 * 0.04


def test_live_latch_equals_the_batch_bit_for_bit(stream):
    x, thresholds, gains = stream
    y = modify(x, thresholds, gains)
    latch = np.array([2.0, np.nan, 40.0, 1.0, 500.0, np.nan])
    batch = latch_filter(y, latch)
    live = LatchState(6)
    ticks = np.array([live.step(row, latch) for row in y])
    np.testing.assert_array_equal(ticks, batch)
    np.testing.assert_array_equal(batch[:, 1], y[:, 1])  # off: the output itself


def test_competition_equals_a_reference_loop(stream):
    x, thresholds, gains = stream
    c = np.array([0.5, 0.0, 1.0, 0.25, 2.0, 0.7])
    np.testing.assert_allclose(modify_competing(x, thresholds, gains, c),
                               reference_competition(x, thresholds, gains, c),
                               rtol=0, atol=1e-14)
    # Off, it is the modification exactly.
    np.testing.assert_array_equal(modify_competing(x, thresholds, gains, np.zeros(6)),
                                  modify(x, thresholds, gains))


def test_competition_level_ignores_the_dof_itself_and_disabled_dofs():
    x = np.array([[0.9, -0.3, 0.1, 0.0, 0.0, 0.8]])
    active = np.array([True, True, True, True, True, False])
    np.testing.assert_array_equal(competition_level(x, active),
                                  [[0.3, 0.9, 0.9, 0.9, 0.9, 0.9]])


def lock_and_link(command, lock, link):
    return staged_command(command, {k: v for k, v in (("lock", lock), ("link", link))
                                    if v is not None})


def test_lock_and_link():
    command = np.array([0.2, -0.4, 0.6, 0.1, 0.3, -0.9])
    lock = np.array([np.nan, np.nan, np.nan, np.nan, np.nan, 0.25])
    link = np.array([-1, -1, -1, 2, -1, -1])  # middle follows index
    out = lock_and_link(command, lock, link)
    np.testing.assert_array_equal(out, [0.2, -0.4, 0.6, 0.6, 0.3, 0.25])
    np.testing.assert_array_equal(lock_and_link(command, None, None), command)


def test_leaky_and_latching_control():
    dt, top = 1 / 30, 1.0
    c = np.array([0.5, 0.5, 0.5, -0.2, 0.0, 0.5])
    y = np.array([0.0, 0.7, 0.3, 0.4, 0.3, -0.1])
    np.testing.assert_array_equal(latching_step(c, y), [0.5, 0.7, 0.5, 0.4, 0.3, -0.1])
    no = np.zeros(6, dtype=bool)
    leaky = np.ones(6, dtype=bool)
    out = control_step(c, y, no, top, dt, leaky=leaky, leak=2.0)
    np.testing.assert_allclose(out, c + (y * top - 2.0 * c) * dt)
    velocity = control_step(c, y, no, top, dt, leaky=leaky, leak=0.0)  # no leak: velocity
    np.testing.assert_allclose(velocity, control_step(c, y, ~no, top, dt))
    held = np.full(6, 0.4)
    for _ in range(300):  # a leaky command returns to rest at output 0
        held = control_step(held, np.zeros(6), no, top, dt, leaky=leaky, leak=1.0)
    assert np.all(np.abs(held) < 1e-3)


def test_output_stages_tick_by_tick_equal_a_reference_loop(stream):
    x, thresholds, gains = stream
    dt = 1 / 30
    modes = ["position", "velocity", "leaky", "latching", "position", "position"]
    stages = {"latch": np.array([3.0, np.nan, 20.0, np.nan, 1.0, np.nan]),
              "competition": np.array([0.3, 0.0, 0.6, 0.2, 0.0, 0.0]),
              "leak": np.full(6, 1.5),
              "lock": np.array([np.nan] * 5 + [0.1]),
              "link": np.array([-1, -1, -1, -1, 2, -1])}
    params = LiveParams.build(thresholds, gains, modes=modes, stages=stages)
    assert params.staged
    live = OutputStages(6)
    command = np.zeros(6)
    outputs, commands = [], []
    for row in x:
        output, command = live.step(row, command, params, dt)
        outputs.append(output)
        commands.append(command)
    # The reference: competition, modify, latch over the whole stream, then control, lock,
    # link tick by tick with the formulas written out.
    y = reference_competition(x, thresholds, gains, stages["competition"])
    for d in (0, 2, 4):
        y[:, d] = reference_latch(y[:, d].tolist(), stages["latch"][d])
    np.testing.assert_allclose(outputs, y, rtol=0, atol=1e-14)
    c = np.zeros(6)
    expected = []
    for t in range(len(y)):
        new = c.copy()
        new[0] = y[t, 0]
        new[1] = c[1] + y[t, 1] * dt
        new[2] = c[2] + (y[t, 2] - 1.5 * c[2]) * dt
        prev, out = c[3], y[t, 3]
        further = out != 0 and (prev == 0 or (math.copysign(1, out) == math.copysign(1, prev)
                                              and abs(out) > abs(prev)))
        reverse = out != 0 and prev != 0 and math.copysign(1, out) != math.copysign(1, prev)
        new[3] = out if further or reverse else prev
        new[4] = y[t, 4]
        new[5] = y[t, 5]
        new = np.clip(new, -1, 1)
        new[5] = 0.1  # locked
        new[4] = new[2]  # wrist flexion follows index
        expected.append(new)
        c = new
    np.testing.assert_allclose(commands, expected, rtol=0, atol=1e-13)


def test_unstaged_params_are_modify_and_control_exactly(stream):
    x, thresholds, gains = stream
    params = LiveParams.build(thresholds, gains, modes=["velocity"] + ["position"] * 5)
    assert not params.staged
    live = OutputStages(6)
    command = np.zeros(6)
    for row in x[:50]:
        output, new = live.step(row, command, params, 1 / 30)
        np.testing.assert_array_equal(output, modify(row, thresholds, gains))
        np.testing.assert_array_equal(
            new, control_step(command, output, params.velocity, params.top_speed, 1 / 30))
        command = new


def test_the_live_loop_runs_the_stages_as_the_batch_decode(small_session):
    decoder = Decoder(channels=4).fit(small_session)
    d = small_session.n_dofs
    thresholds, gains = np.full((d, 2), 0.1), np.full((d, 2), 1.3)
    latch, competition = np.array([5.0, np.nan]), np.array([0.4, 0.2])
    params = LiveParams.build(thresholds, gains,
                              stages={"latch": latch, "competition": competition})
    source = ReplaySource(small_session.features, loop=False)
    record = []

    class Sink:
        def emit(self, tick):
            record.append(tick)

    loop = LiveLoop(decoder, source, params, sinks=[Sink()], clock=VirtualClock(),
                    priority=None)
    loop.run(max_ticks=small_session.n_samples)
    state = decoder.decode(small_session.features, gains)
    expected = latch_filter(modify_competing(state, thresholds, gains, competition), latch)
    np.testing.assert_allclose(np.array([t.output for t in record]), expected, rtol=0,
                               atol=1e-12)
    np.testing.assert_allclose(np.array([t.command for t in record]), expected, atol=1e-12)


# -- the parameter model -------------------------------------------------------------------
def dof(name: str, **extra) -> dict:
    return {"name": name, "threshold": {"pos": 0.2, "neg": 0.2},
            "gain": {"pos": 1.0, "neg": 1.0}, **extra}


def test_stored_versions_without_stage_fields_load_unchanged():
    old = [dof(n, mode="position", enabled=True) for n in DOFS]
    params = params_from_dicts(3, old, DOFS)
    first = params.dofs[0]
    assert (first.latch, first.competition, first.leak, first.lock, first.link) == (
        None, 0.0, 1.0, None, None)
    assert params.tuned_stages() is None
    live = LiveParams.from_params(params)
    assert not live.staged  # today's behaviour exactly
    leaves = params.leaves()
    for field in ("latch", "competition", "leak", "lock", "link"):
        assert f"thumb_flex.{field}" in leaves
    again = params_from_dicts(3, [d.to_dict() for d in params.dofs], DOFS)
    assert again == params


def test_stage_fields_are_validated_with_their_paths():
    for extra, path in (({"latch": 0.0}, "dofs[0].latch"), ({"latch": -1}, "dofs[0].latch"),
                        ({"competition": 5.0}, "dofs[0].competition"),
                        ({"lock": 1.5}, "dofs[0].lock"), ({"leak": 99}, "dofs[0].leak"),
                        ({"link": "thumb_flex"}, "dofs[0].link"),
                        ({"link": "little"}, "dofs[0].link")):
        with pytest.raises(ParamsError) as err:
            params_from_dicts(1, [dof("thumb_flex", **extra)] + [dof(n) for n in DOFS[1:]],
                              DOFS)
        assert err.value.path == path, extra
    chained = [dof("thumb_flex", link="thumb_abd"), dof("thumb_abd", link="index_flex")]
    with pytest.raises(ParamsError, match="follows another DOF"):
        params_from_dicts(1, chained + [dof(n) for n in DOFS[2:]], DOFS)
    assert dof_from_dict("x", dof("thumb_flex", lock=-1)).lock == -1.0


def test_patch_and_diff_of_stage_fields():
    params = params_from_dicts(1, [dof(n) for n in DOFS], DOFS)
    new = patched(params, "middle_flex", {"link": "index_flex", "latch": 30.0}, 2)
    assert new.dofs[3].link == "index_flex" and new.dofs[3].latch == 30.0
    from handtune.params import diff

    assert diff(params, new) == [("middle_flex.latch", None, 30.0),
                                 ("middle_flex.link", None, "index_flex")]
    live = LiveParams.from_params(new)
    assert live.staged and live.link[3] == 2 and live.latch[3] == 30.0
    with pytest.raises(ParamsError, match="follows another DOF"):
        patched(new, "index_flex", {"link": "thumb_flex"}, 3)
    off = patched(new, "middle_flex", {"latch": None}, 3)
    assert off.dofs[3].latch is None


def test_applying_an_optimisation_keeps_untuned_stages():
    params = params_from_dicts(1, [dof(n, lock=0.5 if n == "wrist_pron" else None,
                                       mode="leaky" if n == "thumb_flex" else "position")
                                   for n in DOFS], DOFS)
    t, g = np.full((6, 2), 0.3), np.full((6, 2), 1.2)
    new = with_arrays(params, t, g, {"latch": [2.0, None, None, None, None, None],
                                     "competition": [0.1] * 6})
    assert new.dofs[0].mode == "leaky" and new.dofs[5].lock == 0.5
    assert new.dofs[0].latch == 2.0 and new.dofs[1].latch is None
    assert all(d.competition == 0.1 for d in new.dofs)
    kept = with_arrays(new, t, g)  # no stages tuned: the set's own stay
    assert kept.dofs[0].latch == 2.0 and isinstance(kept, ParamSet)
