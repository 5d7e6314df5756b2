"""handtune.live.service: parameter snapshots from the store's listeners, in any order."""

from __future__ import annotations

import numpy as np

from handtune.live import LiveParams, LiveService
from live_support import N_CHANNELS, ScriptedSource, plain, tiny_decoder


def _params(version, threshold: float) -> LiveParams:
    return LiveParams.kalman(2).with_(thresholds=np.full((2, 2), threshold), version=version)


def test_an_older_version_arriving_late_is_ignored():
    decoder, frame = tiny_decoder()
    service = LiveService()
    source = ScriptedSource(N_CHANNELS, lambda slot: frame(np.zeros(2)))
    service.start("d1", decoder, _params(6, 0.1), source)
    try:
        loop = service.running_loop()
        assert service.params_changed("d1", _params(8, 0.3))
        # Version 7's listener ran after version 8's (another request's thread): ignored.
        assert not service.params_changed("d1", _params(7, 0.2))
        assert loop.params.version == 8 and loop.params.thresholds[0, 0] == 0.3
        assert not service.params_changed("d1", _params(8, 0.4))  # not newer either
        assert not service.params_changed("other", _params(9, 0.4))  # another decoder's
        assert service.params_changed("d1", _params(9, 0.5))
        assert loop.params.version == 9 and loop.params.thresholds[0, 0] == 0.5
    finally:
        service.shutdown()


def test_a_task_movement_the_decoder_cannot_show_is_a_422():
    import pytest

    from handtune.live import LiveError, TaskConfig

    decoder, _ = tiny_decoder()  # 2 DOFs: no wrist_pron
    service = LiveService()
    config = TaskConfig(movements=(("wrist_pron+", (0, 0, 0, 0, 0, 1.0)),), trials=1,
                        conditions=("kf",))
    try:
        with pytest.raises(LiveError, match="^movements: ") as raised:
            service.start_task("d1", decoder, config, {"kf": LiveParams.kalman(2)},
                               clock="virtual")
        assert raised.value.status == 422 and "lacks" in str(raised.value)
    finally:
        service.shutdown()


def test_a_preview_that_lands_after_the_version_it_led_to_is_ignored():
    """Calls into the live process answer concurrently: a preview of version 5 may arrive after
    the PATCH that stored version 6 from it; the loop keeps 6. Previews of the version it runs
    apply one after another; a stored version replaces a preview of an older one."""
    from handtune.live.service import _stale, preview_label

    assert _stale(preview_label(5), 6) and _stale(5, 6) and _stale(6, 6)
    assert not _stale(preview_label(6), 6)  # a gesture's first step on top of 6
    assert not _stale(preview_label(6), preview_label(6))  # its next steps
    assert not _stale(7, preview_label(6))  # the gesture stored
    assert _stale(preview_label(6), 7) and _stale(6, preview_label(6))
    assert not _stale("kf", 3) and not _stale(3, "kf")


class _Viewer:
    """The viser hand as the service sees it: what each show() put on it, in order."""

    def __init__(self) -> None:
        import threading

        self.shown: list[tuple[dict, object]] = []
        self._lock = threading.Lock()
        self.url = None

    def show(self, values, target, window) -> None:
        with self._lock:
            self.shown.append((dict(values), target))


def test_a_start_right_after_a_stop_waits_for_the_old_hand_to_rest():
    """stop() answers while the ramp runs; a start at once must not drive the hand beside the
    ramping loop, nor see the old loop's rest land after its own ticks."""
    import time

    decoder, frame = tiny_decoder()
    viewer = _Viewer()
    service = LiveService(viewer)
    deflected = frame(np.array([0.9, 0.0]))
    try:
        service.start("d1", decoder, plain(), ScriptedSource(N_CHANNELS, lambda s: deflected))
        old = service.running_loop()
        deadline = time.monotonic() + 10
        while old.last() is None or abs(old.last().command[0]) < 0.5:
            assert time.monotonic() < deadline, "the first loop never deflected the hand"
            time.sleep(0.01)
        assert service.stop()["state"] == "stopping"  # answered before the ramp
        service.start("d2", decoder, plain(), ScriptedSource(N_CHANNELS, lambda s: deflected))
        shown_by_the_old = len(viewer.shown)  # the new loop has not shown anything yet
        assert not old.running  # the old loop had ended before the new one started
        new = service.running_loop()
        while new.last() is None or len(viewer.shown) < shown_by_the_old + 10:
            assert time.monotonic() < deadline
            time.sleep(0.01)
        rests = [i for i, (values, target) in enumerate(viewer.shown)
                 if target is None and not any(values.values())]
        # the old loop's rest reached the hand, and before the new loop's first tick
        assert rests and max(rests) < shown_by_the_old, (rests, shown_by_the_old)
        assert service.running_decoder == "d2"
    finally:
        service.shutdown()
