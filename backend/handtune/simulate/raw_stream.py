"""A simulated participant's raw signals, live: raw EMG at any rate and raw neural voltage at
30 kHz rendered one 30 Hz frame at a time from what the participant intends; the
:class:`~.mimic.CueFollower` (importable from here) turns the cue the participant *sees* into
that intent.

This is what a recording test or a demo puts behind a Lab Streaming Layer outlet: the
participant watches handtune's cue (closed loop), follows it late and with a per-trial effort,
timing and co-activation like :meth:`Participant.respond`, and their muscles and neurons
produce raw samples that handtune turns into features with :mod:`handtune.features`.

- **EMG** (the model of :func:`~handtune.simulate.simulate_raw`): each muscle an independent
  Gaussian carrier band-limited to 20-300 Hz (4th-order Butterworth; the upper edge at 0.4 of
  the rate when that is lower), amplitude-modulated by its saturating activation with the
  preset's per-frame muscle fluctuation and the slow wobble and involuntary activity, mixed
  into the electrodes by ``muscle_gain``; plus each electrode's band-limited noise floor and
  mains hum.
- **Neural**: spikes drawn per frame (Poisson, at the electrode's rate for the frame's
  activity), each a 1 ms biphasic waveform of ``spike_uv`` (negative peak) placed at a uniform
  sample of the frame, over white noise of ``neural_noise_uv`` RMS. With the default 8 uV
  noise and 80 uV spikes, the 6 x RMS threshold of :class:`~handtune.features.NeuralFeatures`
  finds nearly every spike and almost no noise crossing.
- **Faults** for the signal checks: a channel can be ``flat`` (a constant), ``clipped`` (the
  amplifier's rails at +-1.5 x its noise floor), ``mains50`` / ``mains60`` (hum 20 x its noise
  floor) or ``noisy`` (broadband noise 10 x its floor).

Frames follow :class:`~handtune.features.FrameSchedule`: frame k holds raw samples
``[end(k-1), end(k))`` of each stream, so a frame's samples at two rates cover the same
instants.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from scipy import signal

from ..features.framing import FrameSchedule
from .exact import _MAX_ACTIVITY
from .mimic import CueFollower  # importable from here as before
from .noise import _directions, _Noise, _unit_noise
from .participant import Participant
from .presets import _seed_seq

FAULTS = ("flat", "clipped", "mains50", "mains60", "noisy")
SPIKE_MS = 1.2  # length of the spike waveform


class RawParticipantStream:
    """Raw EMG and neural voltage of a participant, one 30 Hz frame per :meth:`frame`.

    Args:
        participant: who (their muscles, electrodes and neurons).
        emg_rate_hz: raw EMG rate (500 Hz - 4 kHz); None: no EMG.
        neural_rate_hz: raw neural rate (30 kHz normally); None: no neural stream.
        neural_electrodes: how many of the participant's electrodes to render (the first
            ones; default all).
        seed: the signals' random stream.
        hum_uv: mains hum on every EMG electrode (uV amplitude, random phase).
        mains_hz: the hum's frequency (50 or 60).
        neural_noise_uv: RMS of the neural background noise.
        spike_uv: negative peak of a spike.
        faults: raw channel name (``emg3``, ``neural7``) -> one of :data:`FAULTS`.
    """

    def __init__(
        self,
        participant: Participant,
        *,
        emg_rate_hz: float | None = 2000.0,
        neural_rate_hz: float | None = 30000.0,
        neural_electrodes: int | None = None,
        seed: int = 0,
        hum_uv: float = 2.0,
        mains_hz: float = 60.0,
        neural_noise_uv: float = 8.0,
        spike_uv: float = 80.0,
        faults: Mapping[str, str] | None = None,
    ):
        p = participant
        pr = p.preset
        self.participant = p
        self.emg_rate_hz = None if emg_rate_hz is None else float(emg_rate_hz)
        self.neural_rate_hz = None if neural_rate_hz is None else float(neural_rate_hz)
        n_neural = p.neural_tuning.shape[1]
        self.n_neural = n_neural if neural_electrodes is None else int(neural_electrodes)
        if not 0 <= self.n_neural <= n_neural:
            raise ValueError(f"neural_electrodes: expected 0..{n_neural}, got {neural_electrodes}")
        if self.neural_rate_hz is None:
            self.n_neural = 0
        self.n_emg = p.muscle_gain.shape[0] if self.emg_rate_hz is not None else 0
        if self.n_emg == 0 and self.n_neural == 0:
            raise ValueError("RawParticipantStream: neither EMG nor neural electrodes to render")
        self.hum_uv, self.mains_hz = float(hum_uv), float(mains_hz)
        self.neural_noise_uv, self.spike_uv = float(neural_noise_uv), float(spike_uv)
        self.faults = dict(faults or {})
        for name, fault in self.faults.items():
            if fault not in FAULTS:
                raise ValueError(f"faults[{name!r}]: {fault!r} is not one of {FAULTS}")
            if name not in self.emg_names + self.neural_names:
                raise ValueError(f"faults: no raw channel {name!r}")
        streams = _seed_seq(pr, p.seed, 4, 1000 + int(seed)).spawn(4)
        self._noise = _Noise(pr, streams[0])
        self._rng_emg = np.random.default_rng(streams[1])
        self._rng_neural = np.random.default_rng(streams[2])
        self._rng_phase = np.random.default_rng(streams[3])
        self.frames_ = 0
        if self.n_emg:
            rate = self.emg_rate_hz
            self._emg_schedule = FrameSchedule(rate)
            high = min(300.0, 0.4 * rate)
            self._sos = signal.butter(4, [20.0, high], btype="bandpass", fs=rate, output="sos")
            impulse = signal.sosfilt(self._sos, np.r_[1.0, np.zeros(8191)])
            self._unit = 1.0 / np.sqrt(np.sum(impulse**2))
            m = pr.n_muscles
            self._zi = np.zeros((self._sos.shape[0], 2, m + self.n_emg))
            self._phase = self._rng_phase.uniform(0.0, 2 * np.pi, self.n_emg)
            self._fault_phase = self._rng_phase.uniform(0.0, 2 * np.pi, self.n_emg)
            self.emg_samples_ = 0
        if self.n_neural:
            rate = self.neural_rate_hz
            self._neural_schedule = FrameSchedule(rate)
            n = max(round(SPIKE_MS * 1e-3 * rate), 2)
            t = np.arange(n) / rate * 1e3  # ms
            wave = -np.exp(-((t - 0.25) / 0.1) ** 2 / 2) + 0.35 * np.exp(-((t - 0.6) / 0.2) ** 2 / 2)
            self._wave = self.spike_uv * wave / -wave.min()
            self._carry = np.zeros((n, self.n_neural))  # spike tails into the next frame
            self.neural_samples_ = 0

    # -- description ------------------------------------------------------------------------
    @property
    def emg_names(self) -> list[str]:
        return [f"emg{i}" for i in range(self.n_emg)]

    @property
    def neural_names(self) -> list[str]:
        return [f"neural{i}" for i in range(self.n_neural)]

    def frame_samples(self, k: int) -> dict[str, int]:
        """Raw samples of frame k per stream."""
        out = {}
        if self.n_emg:
            out["emg"] = int(self._emg_schedule.end(k) - self._emg_schedule.end(k - 1))
        if self.n_neural:
            out["neural"] = int(self._neural_schedule.end(k) - self._neural_schedule.end(k - 1))
        return out

    # -- rendering --------------------------------------------------------------------------
    def frame(self, intent: Any) -> dict[str, np.ndarray]:
        """(6,) intent during the next frame -> ``{"emg": (n, C) float32, "neural": (m, E)
        float32}`` (the streams rendered) for that frame's raw samples."""
        p = self.participant
        x = p._check_intent(intent, 1)[None, :]
        wobble, involuntary = self._noise.slow_noise(1)
        r = np.clip(_directions(x) * (1.0 + wobble) + involuntary, 0.0, _MAX_ACTIVITY)
        out: dict[str, np.ndarray] = {}
        k = self.frames_
        if self.n_emg:
            out["emg"] = self._emg(r, self.frame_samples(k)["emg"])
        if self.n_neural:
            out["neural"] = self._neural(r, self.frame_samples(k)["neural"])
        self.frames_ += 1
        return out

    def frames(self, intents: Any) -> dict[str, np.ndarray]:
        """Many frames at once: (n, 6) intents -> the concatenated streams."""
        parts = [self.frame(row) for row in np.asarray(intents, dtype=np.float64)]
        return {key: np.concatenate([part[key] for part in parts]) for key in parts[0]}

    def _emg(self, r: np.ndarray, n: int) -> np.ndarray:
        p, pr = self.participant, self.participant.preset
        drive = r @ p.muscle_weights + pr.muscle_tone
        active = drive / np.sqrt(1.0 + (drive / pr.saturation) ** 2)
        active = active * _unit_noise(self._noise.muscle, active.shape, pr.muscle_noise)
        m = pr.n_muscles
        white = self._rng_emg.standard_normal((n, m + self.n_emg))
        sources, self._zi = signal.sosfilt(self._sos, white, axis=0, zi=self._zi)
        sources *= self._unit
        chunk = (active * sources[:, :m]) @ p.muscle_gain.T + sources[:, m:] * p.emg_noise_uv
        t = (self.emg_samples_ + np.arange(n)) / self.emg_rate_hz
        chunk += self.hum_uv * np.sin(2 * np.pi * self.mains_hz * t[:, None] + self._phase)
        for name, fault in self.faults.items():
            if name.startswith("emg"):
                c = int(name[3:])
                chunk[:, c] = self._fault(fault, chunk[:, c], t, p.emg_noise_uv[c],
                                          self._fault_phase[c])
        self.emg_samples_ += n
        return chunk.astype(np.float32)

    def _neural(self, r: np.ndarray, n: int) -> np.ndarray:
        p, rate = self.participant, self.neural_rate_hz
        e = self.n_neural
        hz = (r @ p.neural_tuning[:, :e] + p.neural_baseline[:e])[0]
        counts = self._rng_neural.poisson(np.maximum(hz, 0.0) * n / rate)
        width = len(self._wave)
        out = np.zeros((n + width, e))
        out[:width] += self._carry
        for electrode in np.flatnonzero(counts):
            for at in self._rng_neural.integers(0, n, counts[electrode]):
                out[at : at + width, electrode] += self._wave
        self._carry = out[n:].copy()
        chunk = out[:n] + self._rng_neural.standard_normal((n, e)) * self.neural_noise_uv
        t = (self.neural_samples_ + np.arange(n)) / rate
        for name, fault in self.faults.items():
            if name.startswith("neural"):
                c = int(name[6:])
                chunk[:, c] = self._fault(fault, chunk[:, c], t, self.neural_noise_uv, 0.0)
        self.neural_samples_ += n
        return chunk.astype(np.float32)

    def _fault(self, fault: str, x: np.ndarray, t: np.ndarray, floor: float,
               phase: float) -> np.ndarray:
        if fault == "flat":
            return np.full_like(x, 12.5)
        if fault == "clipped":
            return np.clip(x, -1.5 * floor, 1.5 * floor)
        if fault in ("mains50", "mains60"):
            hz = 50.0 if fault == "mains50" else 60.0
            return x + 20.0 * floor * np.sin(2 * np.pi * hz * t + phase)
        return x + 10.0 * floor * self._rng_emg.standard_normal(len(x))  # noisy


def lsl_stream_infos(stream: RawParticipantStream, *, name: str = "handtune-sim",
                     stream_type: str = "EXG", source_id: str = "handtune-sim") -> list[Any]:
    """``pylsl.StreamInfo`` of each raw stream (``<name>-emg``, ``<name>-neural``; both of
    type ``stream_type``), float32, with channel labels and kinds in ``desc``."""
    import pylsl

    infos = []
    for kind, names, rate in (("emg", stream.emg_names, stream.emg_rate_hz),
                              ("neural", stream.neural_names, stream.neural_rate_hz)):
        if not names:
            continue
        info = pylsl.StreamInfo(f"{name}-{kind}", stream_type, len(names), rate,
                                pylsl.cf_float32, f"{source_id}-{kind}")
        channels = info.desc().append_child("channels")
        for label in names:
            ch = channels.append_child("channel")
            ch.append_child_value("label", label)
            ch.append_child_value("type", kind.upper())
            ch.append_child_value("unit", "microvolts")
        infos.append(info)
    return infos


__all__: Sequence[str] = ["FAULTS", "CueFollower", "RawParticipantStream", "lsl_stream_infos"]
