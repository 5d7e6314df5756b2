"""The bridge from stored decoders and parameters to the live loop (handtune.live.bridge)."""

from __future__ import annotations

import numpy as np
import pytest

from handtune.errors import Refused
from handtune.live import LiveBridge, LiveParams, LiveService
from handtune.params import defaults_for, patched
from live_support import tiny_decoder


class _Store:
    """The part of the store the bridge reads: one decoder and its parameter versions."""

    def __init__(self, decoder):
        self.decoder = decoder
        self.versions = [defaults_for(decoder)]
        self.param_listeners = []
        self.busy_checks = []

    def get_decoder(self, ident):
        return {"id": ident, "session": None}

    def get_session(self, ident):
        raise LookupError(ident)

    def load_session(self, ident):
        raise LookupError(ident)

    def decoder_model(self, ident):
        return self.decoder

    def params(self, decoder_id, version=None):
        if version is None:
            return self.versions[-1]
        for v in self.versions:
            if v.version == version:
                return v
        raise LookupError(version)

    def commit(self, decoder_id, dof, patch):
        new = patched(self.versions[-1], dof, patch, self.versions[-1].version + 1)
        self.versions.append(new)
        for listener in self.param_listeners:
            listener(decoder_id, new)


def test_task_reference_conditions_ignore_the_clinicians_modes():
    """'kf' is the unmodified filter and 'mkf' the paper's defaults, both with position
    control, even when the clinician made every DOF velocity-controlled."""
    decoder, _ = tiny_decoder()
    bridge = LiveBridge(LiveService(), _Store(decoder))
    current = LiveParams.build(np.full((2, 2), 0.4), np.full((2, 2), 1.7),
                               modes=["velocity", "velocity"], top_speed=2.5, version=5)
    kf = bridge.condition_params("kf", "d", decoder, current)
    assert kf.version == "kf" and not kf.velocity.any()
    np.testing.assert_array_equal(kf.thresholds, np.zeros((2, 2)))
    np.testing.assert_array_equal(kf.gains, np.ones((2, 2)))
    mkf = bridge.condition_params("mkf", "d", decoder, current)
    assert mkf.version == "mkf" and not mkf.velocity.any()
    np.testing.assert_array_equal(mkf.thresholds, np.full((2, 2), 0.2))
    np.testing.assert_array_equal(mkf.gains, np.where(decoder.cued_, 1.0, 0.0))
    assert bridge.condition_params("current", "d", decoder, current) is current
    stored = bridge.condition_params("v1", "d", decoder, current)
    assert stored.version == 1 and stored.top_speed == 2.5
    for name in ("v2", "v01x", "x", "v"):
        with pytest.raises(Refused) as info:
            bridge.condition_params(name, "d", decoder, current)
        assert info.value.status == 422 and "conditions" in str(info.value)


class _Service:
    """A loop runner that records the snapshots it is given (top speed 1.5)."""

    top_speed = 1.5
    running_decoder = "d"

    def __init__(self):
        self.swaps = []

    def params_changed(self, decoder_id, params):
        self.swaps.append((decoder_id, params))
        return True

    def in_use(self):
        return "d", "s-replayed"

    def shutdown(self):
        pass


def test_a_committed_change_reaches_the_running_loop_and_only_while_subscribed():
    decoder, _ = tiny_decoder()
    store = _Store(decoder)
    service = _Service()
    bridge = LiveBridge(service, store)
    bridge.start()
    assert store.param_listeners == [bridge._params_changed]
    name = decoder.dof_names_[0]
    store.commit("d", name, {"threshold": {"pos": 0.33}})
    (decoder_id, snapshot), = service.swaps
    assert decoder_id == "d" and snapshot.version == 2 and snapshot.top_speed == 1.5
    assert snapshot.thresholds[0, 0] == pytest.approx(0.33)
    # What drives the hand cannot be deleted: the store's busy check names it.
    (check,) = store.busy_checks
    assert "drives the hand" in check(["s-other", "d"])
    assert "replays session s-replayed" in check(["s-replayed"])
    assert check(["s-other", "d-other"]) is None
    bridge.stop()
    assert store.param_listeners == [] and store.busy_checks == []
    store.commit("d", name, {"threshold": {"pos": 0.34}})
    assert len(service.swaps) == 1


def test_sources_are_refused_with_the_field_that_is_wrong():
    decoder, _ = tiny_decoder()
    bridge = LiveBridge(LiveService(), _Store(decoder))
    for spec, status, words in (
        ({"kind": "replay"}, 409, "source.session"),
        ({"kind": "simulator"}, 422, "source.preset"),
        ({"kind": "simulator", "preset": "nobody", "seed": 1}, 422, "unknown 'nobody'"),
        ({"kind": "lsl"}, 422, "exactly one of name or type"),
        ({"kind": "serial"}, 422, "source.kind"),
    ):
        with pytest.raises(Refused) as info:
            bridge.resolve_source(spec, "d", decoder)
        assert info.value.status == status and words in str(info.value), spec


def test_a_simulator_started_from_the_page_is_the_participant_of_the_offline_study():
    """Without correction / integral in the request the participant keeps its own visuomotor
    loop (simulate/behaviour.py: integral correction, no proportional one), not the plain
    proportional loop; explicit values still override it, and the status says which."""
    from handtune.decoder import Decoder
    from handtune.live.specs import make_source
    from handtune.simulate import Participant, simulate_session

    session = simulate_session("amputee-emg", 1, trials=1, hold_s=1.0)
    decoder = Decoder(channels=8).fit(session)
    bridge = LiveBridge(LiveService(), _Store(decoder))
    own = Participant.from_preset("amputee-emg", 1).online_behaviour()
    assert own.integral > 0 and own.correction == 0.0  # what the page must not lose
    resolved, info = bridge.resolve_source({"kind": "simulator", "preset": "amputee-emg",
                                            "seed": 1}, "d", decoder)
    assert (resolved["correction"], resolved["integral"]) == (None, None)
    assert (info["correction"], info["integral"]) == (own.correction, own.integral)
    assert make_source(resolved, decoder).behaviour == own
    resolved, info = bridge.resolve_source({"kind": "simulator", "preset": "amputee-emg",
                                            "seed": 1, "correction": 0.5}, "d", decoder)
    source = make_source(resolved, decoder)
    assert (info["correction"], info["integral"]) == (0.5, own.integral)
    assert (source.behaviour.correction, source.behaviour.integral) == (0.5, own.integral)
