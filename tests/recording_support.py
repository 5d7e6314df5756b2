"""Helpers of the signal and recording tests: a viewer that records what the hand shows, and a
simulated participant behind real LSL outlets on loopback who follows that cue in lock step
(closed loop).

Lock step: the participant waits until the hand shows something new, then sends the raw
samples of one 30 Hz frame (EMG and neural, with the sender's timestamps ``t0 + n / rate``)
made from what it intends after seeing that cue, and keeps every sample and the cue it saw.
handtune shows the next frame's cue once it has the frame: no frame and no cue is ever lost,
whatever the machine's load, so the tests compare numbers, never timing.
"""

from __future__ import annotations

import threading
import time
import uuid
from collections.abc import Callable

import numpy as np

from handtune.session import DOF_NAMES
from handtune.simulate import Participant
from handtune.simulate.raw_stream import CueFollower, RawParticipantStream, lsl_stream_infos


class CueViewer:
    """Stands in for the viser hand: keeps each pose it is shown (the cue)."""

    def __init__(self) -> None:
        self.cond = threading.Condition()
        self.shown = 0
        self.cue = np.zeros(len(DOF_NAMES))
        self.url = None

    def show(self, values, target, window) -> None:
        with self.cond:
            self.cue = np.array([values[d] for d in DOF_NAMES], dtype=np.float64)
            self.shown += 1
            self.cond.notify_all()

    def stop(self) -> None:
        pass


class LockStepParticipant:
    """A participant of ``preset``/``seed`` streaming raw signals over LSL (stream type
    ``stream_type``, names ``<type>-emg`` and ``<type>-neural``), following ``viewer``.

    Args:
        on_frame: called with the frame index before that frame's samples are sent (a test
            gives the clinician's commands there, at exact frames); returning ``"stop"`` ends
            the lock step there (that frame is not sent).

    The attacks of the source-check tests: ``nan_frames`` (frames sent as NaN), ``t0`` moved
    on (a gap in the sender's timestamps), :meth:`kill` and :meth:`restart` (the outlets gone,
    and back at another rate under the same name, type and source id).
    """

    def __init__(self, viewer: CueViewer, *, preset: str = "amputee-emg", seed: int = 1,
                 emg_rate_hz: float = 2000.0, neural_rate_hz: float | None = 30000.0,
                 neural_electrodes: int | None = 16, faults: dict | None = None,
                 on_frame: Callable[[int], None] | None = None, stream_type: str | None = None):
        import pylsl

        self.viewer = viewer
        self.participant = Participant.from_preset(preset, seed)
        self.raw = RawParticipantStream(self.participant, emg_rate_hz=emg_rate_hz,
                                        neural_rate_hz=neural_rate_hz,
                                        neural_electrodes=neural_electrodes, faults=faults)
        self.follower = CueFollower(self.participant, seed=0)
        self.stream_type = stream_type or f"handtune-test-{uuid.uuid4().hex[:8]}"
        self.rates = {"emg": emg_rate_hz, "neural": neural_rate_hz}
        self.faults = faults
        self.outlets: dict = {}
        self._open_outlets()
        self.on_frame = on_frame
        self.nan_frames: set[int] = set()
        self.t0 = pylsl.local_clock()
        self.sent: dict[str, list[np.ndarray]] = {k: [] for k in self.outlets}
        self.seen: list[np.ndarray] = []  # the cue seen before sending frame k
        self.frames = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def _open_outlets(self) -> None:
        import pylsl

        # a source id of its own: liblsl re-connects an inlet by it (never to another test's)
        infos = lsl_stream_infos(self.raw, name=self.stream_type, stream_type=self.stream_type,
                                 source_id=self.stream_type)
        self.outlets = {info.name().rsplit("-", 1)[1]: pylsl.StreamOutlet(info, chunk_size=0,
                                                                           max_buffered=60)
                        for info in infos}

    def kill(self) -> None:
        """The outlets gone (the sender crashed)."""
        self.outlets = {}

    def restart(self, emg_rate_hz: float) -> None:
        """The outlets back under the same name, type and source id, the EMG at
        ``emg_rate_hz``, timestamps from now on (the time away is a gap)."""
        import pylsl

        self.raw = RawParticipantStream(self.participant, emg_rate_hz=emg_rate_hz,
                                        neural_rate_hz=self.rates["neural"],
                                        neural_electrodes=self.raw.n_neural or None,
                                        faults=self.faults)
        # from now, and at least 1 s after the last stamp sent (lock step may run ahead)
        last = max(self.t0 + sum(map(len, x)) / self.rates[k] for k, x in self.sent.items())
        self.rates["emg"] = emg_rate_hz
        self._open_outlets()
        self.t0 = max(pylsl.local_clock(), last + 1.0)
        self.sent = {k: [] for k in self.outlets}

    @property
    def spec(self) -> dict:
        return {"kind": "lsl-raw", "name": None, "type": self.stream_type, "timeout_s": 5.0}

    def start(self) -> LockStepParticipant:
        self._thread = threading.Thread(target=self._run, daemon=True, name="participant")
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5)

    def _run(self) -> None:
        seen = 0
        while not self._stop.is_set():
            with self.viewer.cond:
                if not self.viewer.cond.wait_for(
                        lambda seen=seen: self.viewer.shown > seen or self._stop.is_set(),
                        timeout=0.5):
                    continue
                if self._stop.is_set():
                    return
            # handtune waits for this frame now: a command given here takes effect at it (the
            # call returns once applied, and the hand shows the cue the command made)
            if self.on_frame is not None and self.on_frame(self.frames) == "stop":
                return
            with self.viewer.cond:
                seen = self.viewer.shown
                cue = self.viewer.cue.copy()
            self.send(cue)

    def send(self, cue: np.ndarray) -> None:
        """One frame of raw samples made after seeing ``cue``."""
        self.seen.append(np.asarray(cue, dtype=np.float64))
        chunk = self.raw.frame(self.follower.step(cue))
        if self.frames in self.nan_frames:
            chunk = {kind: np.full_like(x, np.nan) for kind, x in chunk.items()}
        for kind, x in chunk.items():
            n0 = sum(len(a) for a in self.sent[kind])
            # Both streams start at t0, but each inlet's clock correction moves them by a few
            # µs: the neural stream's first stamp seen 17 µs (half a sample at 30 kHz) early
            # made the receiver's alignment drop one neural sample, and frame 0, waited for
            # in lock step, never completed. 0.1 ms later it stays the later stream.
            lead = 1e-4 if kind == "neural" else 0.0
            stamps = self.t0 + lead + (n0 + np.arange(len(x))) / self.rates[kind]
            self.outlets[kind].push_chunk(x, stamps.tolist())
            self.sent[kind].append(x)
        self.frames += 1

    def samples(self, kind: str) -> np.ndarray:
        return np.concatenate(self.sent[kind])

    def stream_free(self, rate_hz: float = 30.0, seconds: float = 1.0) -> None:
        """Send ``seconds`` of rest frames at once (the monitor tests: no cue to follow)."""
        for _ in range(round(seconds * rate_hz)):
            self.send(np.zeros(len(DOF_NAMES)))


def wait_for(predicate: Callable[[], bool], timeout: float, interval: float = 0.02) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(interval)
    return bool(predicate())
