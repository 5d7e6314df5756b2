"""The runtime gives the live loop's commands bit for bit: a stored session's frames, 10 000
of them with NaN, infinite, wrong-length, non-numeric, implausible and missing frames mixed
in (and a burst that latches a fault, then a resume), through the real LiveLoop on a virtual
clock and through ``Runtime.step`` of the signed export of the same parameter version."""

from __future__ import annotations

import json

import numpy as np
import pytest

from handtune.decoder import Decoder
from handtune.live import LiveLoop, LiveParams, VirtualClock
from handtune.live.control import DEFAULT_TOP_SPEED
from handtune.runtime import Runtime
from runtime_support import export_to, make_store

N_FRAMES = 10_000
FAULT_BURST = range(6000, 6012)  # 12 bad frames in a row: more than 20 % of 30 ticks
RESUME_AT = 6100


class Boom(RuntimeError):
    pass


def hostile_frames(features: np.ndarray, watched: np.ndarray, seed: int = 7) -> list:
    """10 000 frames: the session replayed (tiled), with every kind of bad input mixed in
    sparsely enough that only the burst latches a fault."""
    rng = np.random.default_rng(seed)
    reps = -(-N_FRAMES // len(features))
    frames: list = [row.copy() for row in np.tile(features, (reps, 1))[:N_FRAMES]]
    c = features.shape[1]
    unwatched = int(np.setdiff1d(np.arange(c), watched)[0])
    kinds = ["nan", "inf", "short", "long", "text", "object", "implausible", "far_unwatched",
             "none", "raise"]
    for i in rng.choice(np.arange(40, 5900), size=400, replace=False):
        kind = kinds[int(i) % len(kinds)]
        frame = frames[i].copy()
        if kind == "nan":
            frame[rng.integers(c)] = np.nan
        elif kind == "inf":
            frame[rng.integers(c)] = -np.inf
        elif kind == "short":
            frame = frame[:-1]
        elif kind == "long":
            frame = np.append(frame, 1.0)
        elif kind == "text":
            frame = "garbage"
        elif kind == "object":
            frame = {"not": "a frame"}
        elif kind == "implausible":
            frame[watched[int(i) % len(watched)]] = 1e9
        elif kind == "far_unwatched":  # a channel the filter never reads: still decoded
            frame[unwatched] = 1e9
        elif kind == "none":
            frame = None
        else:
            frame = Boom
        frames[i] = frame
    for i in FAULT_BURST:
        frames[i] = np.full(c, np.nan)
    for i in range(8000, 8010):  # a stall: silent long enough to ramp to rest
        frames[i] = None
    return frames


class ListSource:
    """The frames in order, one per tick; ``Boom`` raises; the clinician resumes at
    :data:`RESUME_AT` (the loop's resume is taken on that same tick)."""

    kind = "replay-list"

    def __init__(self, frames: list, n_channels: int):
        self.frames, self.n_channels, self.i, self.loop = frames, n_channels, 0, None

    def open(self) -> None: ...

    def close(self) -> None: ...

    def read(self, feedback):
        i, self.i = self.i, self.i + 1
        if i == RESUME_AT:
            assert self.loop.resume()
        frame = self.frames[i]
        if frame is Boom:
            raise Boom("source failed")
        return frame


class Commands:
    def __init__(self):
        self.rows: list[np.ndarray] = []

    def emit(self, tick) -> None:
        self.rows.append(tick.command)


@pytest.fixture(scope="module")
def unit(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("replay")
    store, ident, version, session = make_store(tmp)
    path, key = export_to(store, ident, version, tmp / "unit.json")
    decoder = Decoder.from_json(store.decoder_path(ident).read_text())
    params = LiveParams.from_params(store.params(ident, version), top_speed=DEFAULT_TOP_SPEED)
    store.close()
    return path, key, decoder, params, session


def test_runtime_equals_live_loop_on_a_hostile_replay(unit):
    path, key, decoder, params, session = unit
    assert params.staged and params.velocity.any() and params.leaky.any()
    frames = hostile_frames(session.features, decoder.channels_)

    source = ListSource(frames, len(decoder.baseline_))
    sink = Commands()
    loop = LiveLoop(decoder, source, params, sinks=[sink], clock=VirtualClock(), priority=None)
    source.loop = loop
    loop.run(max_ticks=N_FRAMES)
    live = np.array(sink.rows)

    runtime = Runtime.load(path, key)
    home = []
    for i, frame in enumerate(frames):
        if i == RESUME_AT:
            assert runtime.resume()
        home.append(runtime.step(None if frame is Boom else frame))
    home = np.array(home)

    assert live.shape == home.shape == (N_FRAMES, len(decoder.dof_names_))
    assert np.max(np.abs(live - home)) == 0.0
    assert np.array_equal(live, home)
    # The replay moved the hand, held it, ramped it and latched a fault: a real test.
    assert np.max(np.abs(live)) > 0.5
    assert np.all(live[FAULT_BURST.stop + 20:RESUME_AT] == 0.0)  # held at rest by the fault
    faults = loop.status().faults
    counts = runtime.counts()
    assert faults.faults == counts.faults == 1
    assert faults.nonfinite_frames == counts.nonfinite_frames > 100
    assert faults.implausible_frames == counts.implausible_frames > 20
    assert faults.wrong_length_frames == counts.wrong_length_frames > 40
    raised = sum(frame is Boom for frame in frames)
    assert faults.source_errors == raised > 20 and counts.source_errors == 0  # None at home
    assert faults.silent_ticks == counts.silent_ticks
    assert faults.nonfinite_commands == counts.nonfinite_commands == 0


def test_unit_carries_what_the_loop_steps_with(unit):
    path, _, decoder, params, _ = unit
    content = json.loads(path.read_bytes())["content"]
    assert np.array_equal(np.array(content["decoder"]["gains"]), decoder.kf_.gains_)
    assert np.array_equal(np.array(content["decoder"]["transitions"]), decoder.kf_.transitions_)
    assert content["decoder"]["channels"] == decoder.channels_.tolist()
    assert np.array_equal(np.array(content["safety"]["input_range"]), decoder.input_range_)
    runtime = Runtime.load(path, path.with_suffix(".pem"))
    for name in ("thresholds", "gains", "velocity", "leaky", "latching", "competition", "link"):
        assert np.array_equal(getattr(runtime.params, name), getattr(params, name)), name
    assert np.array_equal(runtime.params.latch, params.latch, equal_nan=True)
    assert np.array_equal(runtime.params.lock, params.lock, equal_nan=True)
    assert np.array_equal(runtime.params.gate, params.gate) and params.gate.any()
    assert content["decoder"]["gate"] == decoder.gate_.to_dict()


def test_a_unit_whose_gate_has_no_classifier_is_refused(unit):
    path, _, _, _, _ = unit
    from handtune.runtime.unit import UnitError

    content = json.loads(path.read_bytes())["content"]
    del content["decoder"]["gate"]
    with pytest.raises(UnitError, match="content.parameters: gate: this decoder has no activity"):
        Runtime(content)
    content = json.loads(path.read_bytes())["content"]
    content["decoder"]["gate"]["bias"] = "x"
    with pytest.raises(UnitError, match="gate.bias"):
        Runtime(content)


def test_the_runtime_process_loop_equals_the_live_loop(unit):
    """``python -m handtune.runtime`` runs a LiveLoop on the unit's own decoder: the same
    commands as the server's loop on the stored decoder."""
    path, key, decoder, params, session = unit
    frames = hostile_frames(session.features, decoder.channels_, seed=8)[:3000]

    def run(loop_of) -> np.ndarray:
        source, sink = ListSource(frames, len(decoder.baseline_)), Commands()
        loop = loop_of(source, sink)
        source.loop = loop
        loop.run(max_ticks=len(frames))
        return np.array(sink.rows)

    server = run(lambda source, sink: LiveLoop(decoder, source, params, sinks=[sink],
                                               clock=VirtualClock(), priority=None))
    home = run(lambda source, sink: Runtime.load(path, key).live_loop(
        source, sinks=[sink], clock=VirtualClock(), priority=None))
    assert server.shape == (3000, len(decoder.dof_names_))
    assert np.array_equal(server, home) and np.max(np.abs(server)) > 0.5
