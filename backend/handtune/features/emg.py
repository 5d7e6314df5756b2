"""Raw EMG -> 30 Hz MAV features (single-ended channels and all differential pairs).

George et al. (sec. 2.4); docs/design.md, "Raw signals". Per raw sample:

1. non-finite samples are replaced by the channel's last finite value (counted, see below);
2. the :func:`~handtune.features.filters.emg_sos` cascade (15 Hz high-pass, 375 Hz low-pass,
   60/120/180 Hz notches) runs causally with its state carried between chunks;
3. the C single-ended signals and the C(C-1)/2 differences ``ch_i - ch_j`` (i < j,
   lexicographic: (0,1), (0,2), ..., (1,2), ...) of the *filtered* signals are rectified;
4. each 30 Hz frame is the mean absolute value over its 300 ms window (the frame's interval and
   the 8 before it, see :mod:`~handtune.features.framing`).

With C = 32 that is 32 + 496 = 528 features per frame. :func:`emg_features` (batch) feeds
:class:`EmgFeatures` (streaming), so both give the same numbers for any chunking.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.signal

from handtune.features.filters import emg_sos
from handtune.features.framing import (
    FrameSchedule,
    WindowSums,
    check_chunk,
    hold_nonfinite,
)


class EmgFeatures:
    """Causal streaming EMG feature extractor.

    Args:
        rate_hz: raw sample rate (above 360 Hz, for the 180 Hz notch; the 375 Hz low-pass
            only above 750 Hz).
        channels: number of raw channels C.
        block_samples: raw samples handled at once inside :meth:`process`; bounds the working
            memory (about ``block_samples * n_features * 24`` bytes) and never changes results.

    Attributes (state, updated by :meth:`process`):
        samples_seen_: raw samples consumed.
        frames_emitted_: frames returned so far.
        nonfinite_samples_: raw samples (rows) that held a NaN or inf in any channel.
        bad_frames_: frames whose 300 ms window touched such a sample.
        last_bad_: (n_frames,) bool for the frames of the last :meth:`process` call.
    """

    def __init__(self, rate_hz: float = 1000.0, channels: int = 32, *, block_samples: int = 2048):
        if int(channels) != channels or channels < 1:
            raise ValueError(f"channels: expected a positive integer, got {channels!r}")
        if int(block_samples) != block_samples or block_samples < 1:
            raise ValueError(f"block_samples: expected a positive integer, got {block_samples!r}")
        self.rate_hz = float(rate_hz)
        self.channels = int(channels)
        self.block_samples = int(block_samples)
        self.sos_ = emg_sos(self.rate_hz)
        self.reset()

    @property
    def n_features(self) -> int:
        """C + C(C-1)/2 (528 for 32 channels)."""
        return self.channels + self.channels * (self.channels - 1) // 2

    def reset(self) -> EmgFeatures:
        """Forget all state: filters at rest, no samples seen."""
        c = self.channels
        self._schedule = FrameSchedule(self.rate_hz)
        self._zi = np.zeros((self.sos_.shape[0], c, 2))
        self._tail = np.zeros((c, 0))  # filtered samples of the open frame, channels x time
        self._tail_bad = np.zeros(0, dtype=bool)
        self._hold = np.zeros(c)
        self._sums = WindowSums(self.n_features)
        self._bad_sums = WindowSums(1, dtype=np.int64)
        self.samples_seen_ = 0
        self.frames_emitted_ = 0
        self.nonfinite_samples_ = 0
        self.bad_frames_ = 0
        self.last_bad_ = np.zeros(0, dtype=bool)
        return self

    def process(self, chunk: Any) -> np.ndarray:
        """Consume raw samples, return the frames they complete.

        Args:
            chunk: (n_samples, C) raw EMG (any n_samples, including 0).
        Returns:
            (n_frames, n_features) float64 MAV frames, in the units of the raw signal.
        """
        x = check_chunk(chunk, self.channels, f"{self.channels}-channel EMG")
        frames, bads = [], []
        for start in range(0, len(x), self.block_samples):
            f, b = self._block(x[start : start + self.block_samples])
            frames.append(f)
            bads.append(b)
        if not frames:
            self.last_bad_ = np.zeros(0, dtype=bool)
            return np.zeros((0, self.n_features))
        self.last_bad_ = np.concatenate(bads)
        return np.concatenate(frames, axis=0)

    def _block(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x = np.ascontiguousarray(x, dtype=np.float64)
        x, bad, self._hold = hold_nonfinite(x, self._hold)
        self.nonfinite_samples_ += int(bad.sum())
        # channels x time inside: the pair differences and interval sums then run along
        # contiguous rows, several times faster than gathering columns
        y, self._zi = scipy.signal.sosfilt(self.sos_, x.T, axis=-1, zi=self._zi)
        y = np.concatenate([self._tail, y], axis=1)
        bad = np.concatenate([self._tail_bad, bad])
        self.samples_seen_ += len(x)

        first = self.frames_emitted_
        n_frames = self._schedule.frames_within(self.samples_seen_) - first
        base = int(self._schedule.end(first - 1))
        if n_frames == 0:
            self._tail, self._tail_bad = y, bad
            return np.zeros((0, self.n_features)), np.zeros(0, dtype=bool)
        k = np.arange(first, first + n_frames)
        ends = self._schedule.end(k) - base
        starts = np.concatenate([[0], ends[:-1]])
        sums = np.add.reduceat(self._rectified(y[:, : ends[-1]]), starts, axis=1).T
        mav = self._sums.push(sums) / self._schedule.window_samples(k)[:, None]

        interval_bad = np.logical_or.reduceat(bad[: ends[-1]], starts).astype(np.int64)
        frame_bad = self._bad_sums.push(interval_bad[:, None])[:, 0] > 0
        self.bad_frames_ += int(frame_bad.sum())

        self._tail, self._tail_bad = y[:, ends[-1] :].copy(), bad[ends[-1] :].copy()
        self.frames_emitted_ += n_frames
        return mav, frame_bad

    def _rectified(self, y: np.ndarray) -> np.ndarray:
        """(C, n) filtered -> (n_features, n): |single-ended| then |ch_i - ch_j|, i < j."""
        c = self.channels
        out = np.empty((self.n_features, y.shape[1]))
        np.abs(y, out=out[:c])
        row = c
        for i in range(c - 1):
            np.subtract(y[i], y[i + 1 :], out=out[row : row + c - 1 - i])
            row += c - 1 - i
        np.abs(out[c:], out=out[c:])
        return out


def emg_features(
    raw: Any, rate_hz: float = 1000.0, *, return_bad: bool = False
) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """Batch EMG features: exactly what :class:`EmgFeatures` streams for the same samples.

    Args:
        raw: (n_samples, C) raw EMG.
        rate_hz: its sample rate.
        return_bad: also return which frames' windows touched a non-finite raw sample.
    Returns:
        (n_frames, C + C(C-1)/2) MAV frames, n_frames = frames completed by n_samples
        (see :class:`~handtune.features.framing.FrameSchedule`); with ``return_bad``, also the
        (n_frames,) bool mask.
    """
    raw = np.asarray(raw)
    if raw.ndim != 2:
        raise ValueError(f"raw: expected shape (n_samples, channels), got {raw.shape}")
    extractor = EmgFeatures(rate_hz, raw.shape[1])
    frames = extractor.process(raw)
    return (frames, extractor.last_bad_) if return_bad else frames


__all__ = ["EmgFeatures", "emg_features"]
