"""Frame timing and the pieces every streaming feature extractor shares.

**Frame schedule.** Features come at exactly 30 Hz whatever the raw rate. Frame k (0-based)
covers the raw samples ``[end(k-1), end(k))`` with ``end(k) = floor((k + 1) * rate_hz / 30)``,
computed in exact rational arithmetic. At 30 kHz every frame is 1000 samples; at 1 kHz the
frames are 33, 33, 34, 33, 33, 34, ... samples, and frame k always ends at the raw sample
nearest below the instant (k + 1) / 30 s. A frame is emitted once its last sample has been
seen, so a stream and a batch over the same samples emit the same frames.

**300 ms windows.** 300 ms is exactly 9 frame intervals. A frame's window is its own interval
and the 8 before it: raw samples ``[end(k-9), end(k))``. Before the recording starts the
signal counts as zero (the window still spans 300 ms), so the first 8 frames ramp up.

Per-interval sums are added in a fixed order (oldest first), so a frame's value depends only on
the samples, never on how the stream was cut into chunks.
"""

from __future__ import annotations

from fractions import Fraction
from typing import Any

import numpy as np

from handtune.session import RATE_HZ

FRAME_RATE_HZ = int(RATE_HZ)  # an int: frame instants are exact fractions of the raw rate
WINDOW_FRAMES = 9  # 300 ms at 30 Hz


class FrameSchedule:
    """The exact rational 30 Hz frame schedule for a raw sample rate.

    Args:
        rate_hz: raw sample rate; at least 30 Hz (one sample per frame).
    """

    def __init__(self, rate_hz: float) -> None:
        rate = Fraction(rate_hz).limit_denominator(1_000_000)
        if rate < FRAME_RATE_HZ:
            raise ValueError(
                f"rate_hz: {rate_hz} Hz gives less than one raw sample per 1/30 s frame"
            )
        self.rate_hz = float(rate_hz)
        self._num = rate.numerator
        self._den = rate.denominator * FRAME_RATE_HZ

    def end(self, k: Any) -> Any:
        """Exclusive end sample of frame(s) k: ``floor((k + 1) * rate / 30)`` (int or int64 array)."""
        return ((np.asarray(k, dtype=np.int64) + 1) * self._num) // self._den

    def frames_within(self, n_samples: int) -> int:
        """Number of frames that end at or before raw sample count ``n_samples``."""
        # largest m with floor(m * num / den) <= n  <=>  m * num < (n + 1) * den
        return ((n_samples + 1) * self._den - 1) // self._num

    def window_samples(self, k: np.ndarray) -> np.ndarray:
        """(n,) int64: raw samples in the 300 ms windows of frames k (zeros before the start count)."""
        return self.end(k) - self.end(k - WINDOW_FRAMES)


class WindowSums:
    """Running sums of the last 9 per-interval sums, zero history before the start.

    ``push`` takes (n, C) interval sums and returns the (n, C) window sums of the same
    intervals, each computed as ``((s[k-8] + s[k-7]) + ...) + s[k]`` -- the same order
    whatever the chunking, hence bit-identical between streaming and batch.
    """

    def __init__(self, n_columns: int, dtype: Any = np.float64) -> None:
        self._history = np.zeros((WINDOW_FRAMES - 1, n_columns), dtype=dtype)

    def push(self, sums: np.ndarray) -> np.ndarray:
        n = len(sums)
        if n == 0:
            return np.zeros((0, self._history.shape[1]), dtype=self._history.dtype)
        stacked = np.concatenate([self._history, sums], axis=0)
        total = stacked[0:n].copy()
        for i in range(1, WINDOW_FRAMES):
            total += stacked[i : i + n]
        self._history = stacked[-(WINDOW_FRAMES - 1) :].copy()
        return total


def check_chunk(chunk: Any, n_columns: int, what: str) -> np.ndarray:
    """The chunk as a (n_samples, n_columns) numeric array, or a ValueError naming the problem.

    Not converted yet: callers convert block by block to float64, which bounds the memory.
    """
    array = np.asarray(chunk)
    if array.ndim != 2 or array.shape[1] != n_columns:
        raise ValueError(
            f"chunk: expected shape (n_samples, {n_columns}) for {what}, got {array.shape}"
        )
    if array.dtype.kind not in "fiu" or array.dtype.kind == "b":
        raise ValueError(f"chunk: expected a float array, got dtype {array.dtype}")
    return array


def hold_nonfinite(x: np.ndarray, last: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Replace non-finite samples by the channel's last finite value (0 before any).

    Holding (rather than zeroing) avoids feeding a step into the high-pass filters, so a short
    dropout leaves only a short trace. The hold value carries across chunks, which keeps the
    replacement -- and so everything downstream -- independent of the chunking.

    Args:
        x: (n, C) samples (not modified).
        last: (C,) last finite value per channel before ``x``.
    Returns:
        (filled (n, C), bad (n,) bool rows that had a non-finite value, new last (C,)).
    """
    finite = np.isfinite(x)
    if finite.all():
        return x, np.zeros(len(x), dtype=bool), (x[-1].copy() if len(x) else last)
    n = len(x)
    # index of the most recent finite row per channel; row 0 of `padded` is the carried value
    padded = np.concatenate([last[None, :], x], axis=0)
    ok = np.concatenate([np.ones((1, x.shape[1]), dtype=bool), finite], axis=0)
    index = np.where(ok, np.arange(n + 1)[:, None], 0)
    np.maximum.accumulate(index, axis=0, out=index)
    filled = np.take_along_axis(padded, index, axis=0)
    return filled[1:], ~finite.all(axis=1), filled[-1].copy()
