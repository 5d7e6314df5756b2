"""Raw neural voltage (or spike times) -> 30 Hz smoothed firing rates, one per electrode.

George et al. (sec. 2.4); docs/design.md, "Raw signals". Per electrode:

1. non-finite samples are replaced by the electrode's last finite value (counted);
2. 250 Hz high-pass (4th-order Butterworth, :func:`~handtune.features.filters.neural_sos`),
   state carried between chunks;
3. **adaptive threshold.** A running mean of squares ``m`` is updated once per 30 Hz frame
   with the frame's mean square ``s``: ``m <- m + a (s - m)``, ``a = max(1/n, 1 - exp(-dt/tau))``
   where n counts the frames used so far and dt = 1/30 s, ``tau = rms_tau_s`` (5 s by
   default). So ``m`` is the plain mean of everything seen for the first ``tau`` seconds, then
   an exponential average with time constant ``tau``. Frames whose samples held a non-finite
   value do not update ``m``. Frame k is compared with ``-threshold * sqrt(m)`` from the frames
   *before* it (causal). During the first ``settle_s`` seconds (30 frames by default) nothing is
   counted, while ``m`` settles;
4. a **crossing** is a sample below the threshold whose predecessor was not (each sample is
   compared with the threshold of its own frame); crossings are counted per frame interval
   (33.3 ms bin);
5. the feature is the firing rate over the 300 ms window: crossings in the frame's interval and
   the 8 before it, divided by the window's duration, in Hz.

Spike times instead of voltage (:meth:`NeuralFeatures.process_spikes`) skip steps 1-4: a spike at
time t counts in the bin holding raw sample ``floor(t * rate_hz + 1e-6)``.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from typing import Any

import numpy as np
import scipy.signal

from handtune.features.filters import neural_sos
from handtune.features.framing import (
    FRAME_RATE_HZ,
    FrameSchedule,
    WindowSums,
    check_chunk,
    hold_nonfinite,
)

_TIME_EPS = 1e-6  # samples: a time that is a whole number of samples up to rounding lands on it


class NeuralFeatures:
    """Causal streaming threshold-crossing firing rates.

    Args:
        rate_hz: raw sample rate (30 kHz normally; above 500 Hz).
        electrodes: number of electrodes E.
        threshold: crossings are counted below ``-threshold * running RMS`` (6 in the paper).
        rms_tau_s: time constant of the running mean of squares, seconds.
        settle_s: no crossing is counted before this time, seconds (rounded to whole frames,
            at least one frame).
        block_samples: raw samples handled at once inside :meth:`process`; bounds the working
            memory and never changes results.

    Attributes (state):
        samples_seen_, frames_emitted_: raw samples consumed, frames returned.
        mean_square_: (E,) running mean of squares of the filtered signal (0 before any frame).
        threshold_: (E,) the threshold (negative, in raw units) the next frame uses; ``-inf``
            while settling.
        nonfinite_samples_: raw samples (rows) that held a NaN or inf on any electrode.
        bad_frames_, last_bad_: as in :class:`~handtune.features.emg.EmgFeatures`.
    """

    def __init__(
        self,
        rate_hz: float = 30000.0,
        electrodes: int = 192,
        *,
        threshold: float = 6.0,
        rms_tau_s: float = 5.0,
        settle_s: float = 1.0,
        block_samples: int = 4096,
    ):
        if int(electrodes) != electrodes or electrodes < 1:
            raise ValueError(f"electrodes: expected a positive integer, got {electrodes!r}")
        if not threshold > 0:
            raise ValueError(f"threshold: expected a positive multiple of the RMS, got {threshold}")
        if not rms_tau_s > 0:
            raise ValueError(f"rms_tau_s: expected a positive time constant, got {rms_tau_s}")
        if not settle_s >= 0:
            raise ValueError(f"settle_s: expected a non-negative time, got {settle_s}")
        if int(block_samples) != block_samples or block_samples < 1:
            raise ValueError(f"block_samples: expected a positive integer, got {block_samples!r}")
        self.rate_hz = float(rate_hz)
        self.electrodes = int(electrodes)
        self.threshold = float(threshold)
        self.rms_tau_s = float(rms_tau_s)
        self.settle_s = float(settle_s)
        self.block_samples = int(block_samples)
        self.reset()

    @property
    def n_features(self) -> int:
        return self.electrodes

    @property
    def settle_frames(self) -> int:
        """Frames during which nothing is counted (at least 1: the threshold needs data)."""
        return max(1, round(self.settle_s * FRAME_RATE_HZ))

    def reset(self) -> NeuralFeatures:
        """Forget all state."""
        e = self.electrodes
        self._schedule = FrameSchedule(self.rate_hz)
        self._mode: str | None = None  # "voltage" or "spikes", fixed by the first call
        self._sos: np.ndarray | None = None
        self._zi: np.ndarray | None = None
        self._tail = np.zeros((0, e))
        self._tail_bad = np.zeros(0, dtype=bool)
        self._hold = np.zeros(e)
        self._below = np.zeros(e, dtype=bool)
        self._updates = 0
        self._alpha = 1.0 - np.exp(-1.0 / (FRAME_RATE_HZ * self.rms_tau_s))
        self._pending = np.zeros(e, dtype=np.int64)  # spike mode: counts of the open frame
        self._counts = WindowSums(e, dtype=np.int64)
        self._bad_sums = WindowSums(1, dtype=np.int64)
        self.mean_square_ = np.zeros(e)
        self.samples_seen_ = 0
        self.frames_emitted_ = 0
        self.nonfinite_samples_ = 0
        self.bad_frames_ = 0
        self.last_bad_ = np.zeros(0, dtype=bool)
        return self

    @property
    def threshold_(self) -> np.ndarray:
        """(E,) threshold of the next frame (negative; ``-inf`` while settling)."""
        return self._threshold_for(self.frames_emitted_)

    # -- voltage ----------------------------------------------------------------------------
    def process(self, chunk: Any) -> np.ndarray:
        """Consume raw voltage, return the frames it completes.

        Args:
            chunk: (n_samples, E) raw voltage.
        Returns:
            (n_frames, E) float64 firing rates in Hz.
        """
        self._set_mode("voltage")
        x = check_chunk(chunk, self.electrodes, f"{self.electrodes}-electrode neural voltage")
        if self._sos is None:
            self._sos = neural_sos(self.rate_hz)
            self._zi = np.zeros((self._sos.shape[0], 2, self.electrodes))
        frames, bads = [], []
        for start in range(0, len(x), self.block_samples):
            f, b = self._block(x[start : start + self.block_samples])
            frames.append(f)
            bads.append(b)
        return self._finish(frames, bads)

    def _block(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x = np.ascontiguousarray(x, dtype=np.float64)
        x, bad, self._hold = hold_nonfinite(x, self._hold)
        self.nonfinite_samples_ += int(bad.sum())
        y, self._zi = scipy.signal.sosfilt(self._sos, x, axis=0, zi=self._zi)
        if len(self._tail):
            y = np.concatenate([self._tail, y], axis=0)
            bad = np.concatenate([self._tail_bad, bad])
        self.samples_seen_ += len(x)

        first = self.frames_emitted_
        n_frames = self._schedule.frames_within(self.samples_seen_) - first
        if n_frames == 0:
            self._tail, self._tail_bad = y, bad
            return np.zeros((0, self.electrodes)), np.zeros(0, dtype=bool)
        base = int(self._schedule.end(first - 1))
        ends = self._schedule.end(np.arange(first, first + n_frames)) - base
        counts = np.empty((n_frames, self.electrodes), dtype=np.int64)
        interval_bad = np.empty(n_frames, dtype=bool)
        start = 0
        for i, stop in enumerate(ends):
            segment = y[start:stop]
            interval_bad[i] = bad[start:stop].any()
            # all False while settling, where the threshold is -inf
            below = segment < self._threshold_for(first + i)
            counts[i] = np.count_nonzero(below[1:] & ~below[:-1], axis=0)
            counts[i] += below[0] & ~self._below
            self._below = below[-1].copy()
            if not interval_bad[i]:
                # running mean of squares: the plain mean at first, then exponential (tau)
                self._updates += 1
                alpha = max(1.0 / self._updates, self._alpha)
                square = np.square(segment).sum(axis=0) / len(segment)
                self.mean_square_ = self.mean_square_ + alpha * (square - self.mean_square_)
            start = stop
        self._tail, self._tail_bad = y[start:].copy(), bad[start:].copy()
        return self._rates(counts, interval_bad)

    def _threshold_for(self, frame: int) -> np.ndarray:
        if frame < self.settle_frames:
            return np.full(self.electrodes, -np.inf)
        return -self.threshold * np.sqrt(self.mean_square_)

    # -- spike times ------------------------------------------------------------------------
    def process_spikes(self, spike_times: Sequence[Any], until_s: float) -> np.ndarray:
        """Consume detected spikes up to time ``until_s``, return the frames that completes.

        Args:
            spike_times: E arrays of spike times in seconds since the start of the recording,
                each within ``[time already consumed, until_s)``.
            until_s: the stream's time after this call, seconds.
        Returns:
            (n_frames, E) float64 firing rates in Hz (the frames ending at or before until_s).
        """
        self._set_mode("spikes")
        if len(spike_times) != self.electrodes:
            raise ValueError(
                f"spike_times: expected {self.electrodes} arrays (one per electrode), "
                f"got {len(spike_times)}"
            )
        until = int(np.floor(float(until_s) * self.rate_hz + _TIME_EPS))
        if until < self.samples_seen_:
            raise ValueError(
                f"until_s: {until_s} s is before the {self.samples_seen_ / self.rate_hz} s "
                "already consumed"
            )
        first = self.frames_emitted_
        n_frames = self._schedule.frames_within(until) - first
        ends = self._schedule.end(np.arange(first, first + n_frames + 1))  # + the open frame
        counts = np.zeros((n_frames + 1, self.electrodes), dtype=np.int64)
        for e, times in enumerate(spike_times):
            times = np.asarray(times, dtype=np.float64).ravel()
            if times.size == 0:
                continue
            samples = np.floor(times * self.rate_hz + _TIME_EPS)
            outside = (samples < self.samples_seen_) | (times >= until_s) | ~np.isfinite(times)
            if outside.any():
                bad_time = float(times[np.argmax(outside)])
                raise ValueError(
                    f"spike_times[{e}]: spike at {bad_time} s is outside "
                    f"[{self.samples_seen_ / self.rate_hz}, {until_s}) s"
                )
            frame = np.searchsorted(ends, samples.astype(np.int64), side="right")
            counts[:, e] = np.bincount(frame, minlength=n_frames + 1)[: n_frames + 1]
        counts[0] += self._pending
        self._pending = counts[n_frames].copy()
        self.samples_seen_ = until
        rates, bad = self._rates(counts[:n_frames], np.zeros(n_frames, dtype=bool))
        self.last_bad_ = bad
        return rates

    # -- shared -----------------------------------------------------------------------------
    def _rates(self, counts: np.ndarray, interval_bad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        k = np.arange(self.frames_emitted_, self.frames_emitted_ + len(counts))
        seconds = self._schedule.window_samples(k) / self.rate_hz
        rates = self._counts.push(counts) / seconds[:, None]
        frame_bad = self._bad_sums.push(interval_bad.astype(np.int64)[:, None])[:, 0] > 0
        self.bad_frames_ += int(frame_bad.sum())
        self.frames_emitted_ += len(counts)
        return rates, frame_bad

    def _finish(self, frames: list[np.ndarray], bads: list[np.ndarray]) -> np.ndarray:
        if not frames:
            self.last_bad_ = np.zeros(0, dtype=bool)
            return np.zeros((0, self.electrodes))
        self.last_bad_ = np.concatenate(bads)
        return np.concatenate(frames, axis=0)

    def _set_mode(self, mode: str) -> None:
        if self._mode is None:
            self._mode = mode
        elif self._mode != mode:
            raise ValueError(
                f"NeuralFeatures: this stream takes {self._mode}; call reset() before "
                f"feeding {mode}"
            )


def neural_features(
    raw: Any, rate_hz: float = 30000.0, *, return_bad: bool = False, **options: Any
) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """Batch firing rates from raw voltage: exactly what :class:`NeuralFeatures` streams.

    Args:
        raw: (n_samples, E) raw voltage.
        rate_hz: its sample rate.
        return_bad: also return the (n_frames,) mask of frames touched by non-finite samples.
        **options: ``threshold``, ``rms_tau_s``, ``settle_s`` of :class:`NeuralFeatures`.
    Returns:
        (n_frames, E) firing rates in Hz (and the mask with ``return_bad``).
    """
    raw = np.asarray(raw)
    if raw.ndim != 2:
        raise ValueError(f"raw: expected shape (n_samples, electrodes), got {raw.shape}")
    extractor = NeuralFeatures(rate_hz, raw.shape[1], **options)
    frames = extractor.process(raw)
    return (frames, extractor.last_bad_) if return_bad else frames


def neural_features_from_spikes(
    spike_times: Sequence[Any], duration_s: float, rate_hz: float = 30000.0
) -> np.ndarray:
    """Batch firing rates from spike times, one array of times (seconds) per electrode.

    Args:
        spike_times: E arrays of spike times in ``[0, duration_s)``.
        duration_s: the recording's length; frames ending after it are not emitted.
        rate_hz: the sample clock the spike times refer to (sets the frame schedule).
    Returns:
        (n_frames, E) firing rates in Hz, n_frames = frames within ``duration_s``.
    """
    extractor = NeuralFeatures(rate_hz, max(len(spike_times), 1))
    if len(spike_times) == 0:
        raise ValueError("spike_times: expected one array per electrode, got none")
    return extractor.process_spikes(spike_times, duration_s)


def split_spikes(times: Any, electrodes: Any, n_electrodes: int) -> list[np.ndarray]:
    """Flat spike lists (``spike_times``, ``spike_electrodes``) -> one sorted array per electrode.

    Args:
        times: (S,) spike times in seconds.
        electrodes: (S,) 0-based electrode index of each spike.
        n_electrodes: E.
    """
    times = np.asarray(times, dtype=np.float64).ravel()
    electrodes = np.asarray(electrodes).ravel()
    if times.shape != electrodes.shape:
        raise ValueError(
            f"spike_electrodes: {electrodes.size} entries for {times.size} spike_times"
        )
    if (
        electrodes.size
        and electrodes.dtype.kind not in "iu"
        and (electrodes.dtype.kind != "f" or np.any(electrodes != np.round(electrodes)))
    ):
        raise ValueError(f"spike_electrodes: expected integers, got dtype {electrodes.dtype}")
    electrodes = electrodes.astype(np.int64)
    outside = (electrodes < 0) | (electrodes >= n_electrodes)
    if outside.any():
        raise ValueError(
            f"spike_electrodes: electrode {int(electrodes[np.argmax(outside)])} is outside "
            f"[0, {n_electrodes})"
        )
    order = np.lexsort((times, electrodes))
    bounds = np.searchsorted(electrodes[order], np.arange(n_electrodes + 1))
    return [times[order[a:b]] for a, b in itertools.pairwise(bounds)]
