"""The signal monitor: per-channel levels and flags of raw signals or feature frames, over the
last second, updated ten times a second (docs/design.md, "Signals and recording").

Each stream (one rate: raw EMG, raw neural, or 30 Hz feature frames) is cut into 100 ms bins
on the exact rational schedule ``end(b) = floor((b + 1) * rate / 10)``; a bin keeps per channel
its sample count, sum, sum of squares, extremes, the samples lying at an extreme in a run of
two or more equal samples, and (raw streams) its projections on the mains frequencies with
their absolute phase. The **window** is the last :data:`WINDOW_BINS` bins (1 s); every channel
is judged on it:

- ``level``: raw streams the RMS about the mean (the signal's units, e.g. uV); feature frames
  the mean (a MAV or a firing rate).

Each channel is judged by the rules of what it carries (:func:`rules_of`). **Raw signals**
(``raw``):

- ``flat``: the standard deviation is 0, or below :data:`FLAT_FRACTION` of the median over the
  channels of its kind (at least :data:`MIN_PEERS` of them);
- ``saturated``: at least :data:`SATURATED_SHARE` of the samples sit at the window's minimum
  or maximum right after a sample of the same value (a run of L equal extreme samples counts
  L - 1: an amplifier's rail; a sine or noise never repeats its extreme sample exactly), and
  the channel is not flat;
- ``mains``: sinusoids at 50 Hz and its harmonics (100, 150 Hz), or 60 Hz and its (120,
  180 Hz), explain at least :data:`MAINS_SHARE` of the variance (least-squares fits over the
  window; only the harmonics below the Nyquist frequency). ``mains_hz`` says which;
- ``noisy``: the RMS left after removing the mains fit exceeds :data:`NOISY_FACTOR` times the
  median of that over the non-flat channels of its kind (at least :data:`MIN_PEERS`).

**EMG envelopes** of feature frames (``envelope``; any feature but a neural rate): ``flat`` and
``saturated`` as above (a MAV of a live electrode is never constant); ``noisy`` when the level
exceeds :data:`NOISY_ENVELOPE_FACTOR` times the median level of its non-flat peers: noise
lifts an envelope's floor, while its variation is the participant's activity (a simulated
participant's movements lift an envelope up to ~5x its peers' median). No ``mains``: the
features' filters notch it.

**Neural firing rates** of feature frames (``rate``): never ``flat`` (a silent electrode's rate
is legitimately 0 and a steady unit's constant; check dead electrodes on the raw signal) nor
``saturated`` (a count repeats its extremes by nature); ``noisy`` when the rate is at least
:data:`NOISY_RATE_HZ` (a threshold crossed by each cycle of hum) and above
:data:`NOISY_FACTOR` times the median of its kind's non-zero rates.

A simulated participant at rest or moving (every preset, seeds 0-4) raises none of these on
its feature frames (tests/test_live_signals.py).

Cost: about ten vector passes over each raw sample and a (n x 12) product for the mains
projections (bench/recording.py measures it with the recorder).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from fractions import Fraction
from typing import Any

import numpy as np

from ..decoder.threads import blas_threads

BIN_RATE_HZ = 10  # bins per second: levels are updated this often
WINDOW_BINS = 10  # the flags' window: 1 s
FLAT_FRACTION = 0.01
SATURATED_SHARE = 0.01
MAINS_SHARE = 0.5
NOISY_FACTOR = 5.0
NOISY_ENVELOPE_FACTOR = 10.0  # movement lifts an envelope ~5x over its peers' median
NOISY_RATE_HZ = 50.0  # a rate's floor for noisy: a threshold crossed by each cycle of hum
MIN_PEERS = 3
MAINS_HZ = (50.0, 60.0)
MAINS_HARMONICS = 3
FLAGS = ("flat", "saturated", "mains", "noisy")


@dataclasses.dataclass(frozen=True)
class Channel:
    """One monitored channel: ``index`` in the monitor's list, ``name``, ``kind`` (``emg`` or
    ``neural``), ``stream`` (the stream's index) and its ``rate_hz``."""

    index: int
    name: str
    kind: str
    stream: int
    rate_hz: float


class _Bins:
    """The exact 10 Hz bin schedule of one rate."""

    def __init__(self, rate_hz: float):
        rate = Fraction(rate_hz).limit_denominator(1_000_000)
        self._num, self._den = rate.numerator, rate.denominator * BIN_RATE_HZ

    def end(self, b: int) -> int:
        return ((b + 1) * self._num) // self._den


class StreamMonitor:
    """Bins and window statistics of one stream's channels.

    Args:
        rate_hz: the stream's rate.
        n_channels: its channels.
        mains: fit the mains frequencies (raw streams).
    """

    def __init__(self, rate_hz: float, n_channels: int, *, mains: bool = True):
        self.rate_hz = float(rate_hz)
        self.n = int(n_channels)
        self._bins = _Bins(self.rate_hz)
        freqs = [f * h for f in MAINS_HZ for h in range(1, MAINS_HARMONICS + 1)]
        self._freqs = np.array([f for f in freqs if f < 0.5 * self.rate_hz]) if mains else \
            np.zeros(0)
        self._omega = 2 * np.pi * self._freqs / self.rate_hz
        self._family = np.array([0 if f % 50 == 0 and f / 50 <= MAINS_HARMONICS else 1
                                 for f in self._freqs], dtype=int)
        longest = self._bins.end(0) + 2
        i = np.arange(longest)[:, None] * self._omega[None, :]
        self._basis = np.concatenate([np.cos(i), np.sin(i)], axis=1)  # (longest, 2M)
        self.bin = 0  # the open bin
        self.samples = 0
        self._history: list[dict[str, np.ndarray]] = []  # closed bins, newest last
        self._buffer = np.zeros((longest, self.n))  # the open bin's samples
        self._filled = 0

    def _empty(self) -> dict[str, Any]:
        n, m = self.n, len(self._freqs)
        return {"count": 0, "sum": np.zeros(n), "sumsq": np.zeros(n),
                "min": np.full(n, np.inf), "max": np.full(n, -np.inf),
                "at_min": np.zeros(n, np.int64), "at_max": np.zeros(n, np.int64),
                "proj": np.zeros((n, 2 * m)), "basis": np.zeros(2 * m)}

    def push(self, x: np.ndarray) -> int:
        """Consume (k, C) samples; returns how many bins closed. Samples wait in a buffer
        until their bin is complete, which is then judged in one pass."""
        closed = 0
        at = 0
        k = len(x)
        while at < k:
            stop = self._bins.end(self.bin)
            take = min(stop - self.samples, k - at)
            if take > 0:
                self._buffer[self._filled : self._filled + take] = x[at : at + take]
                self._filled += take
                at += take
                self.samples += take
            if self.samples >= stop:
                self._history.append(self._close(self._buffer[: self._filled],
                                                 self.samples - self._filled))
                del self._history[:-WINDOW_BINS]
                self._filled = 0
                self.bin += 1
                closed += 1
        return closed

    def _close(self, x: np.ndarray, n0: int) -> dict[str, Any]:
        """The statistics of one complete bin (``n0``: the stream's index of its first
        sample)."""
        b = self._empty()
        b["count"] = len(x)
        b["sum"] = x.sum(axis=0)
        b["sumsq"] = np.einsum("ij,ij->j", x, x)
        for key, fn, other in (("min", np.min, "at_min"), ("max", np.max, "at_max")):
            extreme = fn(x, axis=0)
            eq = x == extreme
            # samples at the extreme whose predecessor is too: a run of L counts L - 1
            b[other] = np.count_nonzero(eq[1:] & eq[:-1], axis=0)
            b[key] = extreme
        if len(self._freqs):
            basis = self._basis[: len(x)]
            with blas_threads():  # a small product: BLAS's thread pool would only spin
                p = x.T @ basis  # (C, 2M): sum x cos(w i), sum x sin(w i)
            m = len(self._freqs)
            c, s = np.cos(self._omega * n0), np.sin(self._omega * n0)
            pc, ps = p[:, :m], p[:, m:]
            b["proj"] = np.concatenate([pc * c - ps * s, pc * s + ps * c], axis=1)
            bc, bs = basis[:, :m].sum(axis=0), basis[:, m:].sum(axis=0)
            b["basis"] = np.concatenate([bc * c - bs * s, bc * s + bs * c])
        return b

    @property
    def settled(self) -> bool:
        return len(self._history) >= WINDOW_BINS

    def window(self) -> dict[str, np.ndarray] | None:
        """Per channel over the last closed bins (up to 1 s): ``mean``, ``std``, ``saturated``
        share, ``mains`` share and ``mains_hz``, ``residual`` RMS; None before any bin."""
        bins = self._history
        if not bins:
            return None
        count = sum(b["count"] for b in bins)
        total = sum(b["sum"] for b in bins)
        sumsq = sum(b["sumsq"] for b in bins)
        mean = total / count
        var = np.maximum(sumsq / count - mean**2, 0.0)
        low = np.min([b["min"] for b in bins], axis=0)
        high = np.max([b["max"] for b in bins], axis=0)
        at = np.zeros(self.n)
        for b in bins:
            at += np.where(b["min"] == low, b["at_min"], 0)
            at += np.where(b["max"] == high, b["at_max"], 0)
        saturated = np.where(high > low, at / count, 0.0)
        explained = np.zeros((self.n, len(MAINS_HZ)))
        m = len(self._freqs)
        if m:
            proj = sum(b["proj"] for b in bins)
            basis = sum(b["basis"] for b in bins)
            cos = proj[:, :m] - mean[:, None] * basis[None, :m]  # without the mean's leak
            sin = proj[:, m:] - mean[:, None] * basis[None, m:]
            power = 2.0 * (cos**2 + sin**2) / count**2  # mean power of each fitted sinusoid
            for family in range(len(MAINS_HZ)):
                explained[:, family] = power[:, self._family == family].sum(axis=1)
        best = np.argmax(explained, axis=1)
        share = np.where(var > 0, explained[np.arange(self.n), best] / np.where(var > 0, var, 1),
                         0.0)
        residual = np.sqrt(np.maximum(var - explained[np.arange(self.n), best], 0.0))
        return {"mean": mean, "std": np.sqrt(var), "saturated": saturated,
                "mains": np.clip(share, 0.0, 1.0), "mains_hz": np.array(MAINS_HZ)[best],
                "residual": residual}


def _median_peers(values: np.ndarray, kinds: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Per channel, the median of ``values`` over the channels of its kind in ``mask`` (NaN
    when fewer than MIN_PEERS)."""
    out = np.full(len(values), np.nan)
    for kind in np.unique(kinds):
        peers = (kinds == kind) & mask
        if peers.sum() >= MIN_PEERS:
            out[kinds == kind] = np.median(values[peers])
    return out


def rules_of(kind: str, raw: bool) -> str:
    """Which rules judge a channel: ``raw`` (a raw stream), ``rate`` (a feature frame's neural
    firing rate) or ``envelope`` (a feature frame's EMG envelope, or any other feature)."""
    if raw:
        return "raw"
    return "rate" if kind == "neural" else "envelope"


class SignalMonitor:
    """Levels and flags of every channel of one source.

    Args:
        channels: the channels, in the monitor's order.
        streams: per stream ``(rate_hz, raw)``; channel ``c`` belongs to stream
            ``channels[c].stream``, in order.
    """

    def __init__(self, channels: Sequence[Channel], streams: Sequence[tuple[float, bool]]):
        self.channels = list(channels)
        self.kinds = np.array([c.kind for c in self.channels])
        self._members = [np.array([c.index for c in self.channels if c.stream == s], dtype=int)
                         for s in range(len(streams))]
        self.streams = [StreamMonitor(rate, len(m), mains=raw)
                        for (rate, raw), m in zip(streams, self._members)]
        self.raw = [raw for _, raw in streams]
        self.rules = np.array([rules_of(c.kind, self.raw[c.stream]) for c in self.channels],
                              dtype=object).astype(str)
        self.bins = 0  # bins closed in the first stream: the monitor's clock
        self._levels = np.full(len(self.channels), np.nan)
        self._flags: list[list[str]] = [[] for _ in self.channels]
        self._details: dict[str, np.ndarray] = {}
        self._settled = False

    def push(self, stream: int, samples: np.ndarray, *, update: bool = True) -> bool:
        """Consume a stream's samples; True when it closed a bin. Levels and flags are judged
        again then (``update=False``: the caller calls :meth:`update` once it has pushed
        every stream's block)."""
        if not len(samples):
            return False
        closed = self.streams[stream].push(samples)
        if stream == 0:
            self.bins += closed
        if closed and update:
            self.update()
        return bool(closed)

    def update(self) -> None:
        """Judge every channel on its stream's latest window, by the rules of what it carries
        (:func:`rules_of`)."""
        n = len(self.channels)
        std, mean = np.full(n, np.nan), np.full(n, np.nan)
        sat, mains, hz, residual = np.zeros(n), np.zeros(n), np.zeros(n), np.full(n, np.nan)
        ready = np.zeros(n, dtype=bool)
        for monitor, members in zip(self.streams, self._members):
            w = monitor.window()
            if w is None:
                continue
            std[members], mean[members] = w["std"], w["mean"]
            sat[members], mains[members] = w["saturated"], w["mains"]
            hz[members], residual[members] = w["mains_hz"], w["residual"]
            ready[members] = monitor.settled
        rules = self.rules
        raw, envelope, rate = rules == "raw", rules == "envelope", rules == "rate"
        levels = np.where(raw, std, mean)
        groups = np.char.add(np.char.add(self.kinds.astype(str), ":"), rules.astype(str))
        # flat: no variance, or far less than the channel's peers; never a firing rate (a
        # silent electrode's rate is 0, a steady unit's constant)
        flat_peer = _median_peers(std, groups, np.isfinite(std) & ~rate)
        flat = ready & ~rate & ((std == 0) | (np.isfinite(flat_peer)
                                              & (std < FLAT_FRACTION * flat_peer)))
        # noisy: raw, the RMS left after the mains fit; envelopes and rates, the level (noise
        # raises an envelope's floor and makes crossings; activity only varies them)
        spread = np.where(raw, residual, mean)
        peers = ready & ~flat & np.isfinite(spread) & (~rate | (mean > 0))
        noisy_peer = _median_peers(spread, groups, peers)
        factor = np.where(envelope, NOISY_ENVELOPE_FACTOR, NOISY_FACTOR)
        noisy = np.isfinite(noisy_peer) & (spread > factor * noisy_peer)
        noisy &= ~rate | (mean >= NOISY_RATE_HZ)
        saturated = (sat >= SATURATED_SHARE) & ~rate  # a count repeats its extremes by nature
        mains_on = raw & (mains >= MAINS_SHARE)
        flags: list[list[str]] = []
        for c in range(n):
            f: list[str] = []
            if ready[c]:
                if flat[c]:
                    f.append("flat")
                else:
                    if saturated[c]:
                        f.append("saturated")
                    if mains_on[c]:
                        f.append("mains")
                    if noisy[c]:
                        f.append("noisy")
            flags.append(f)
        self._levels, self._flags = levels, flags
        self._settled = bool(ready.all()) if n else False
        self._details = {"std": std, "mean": mean, "saturated_share": sat,
                         "mains_share": mains, "mains_hz": hz, "residual": residual,
                         "ready": ready}

    @property
    def settled(self) -> bool:
        """Whether the flags were last judged on a full window of every stream."""
        return self._settled

    def levels(self) -> list[float | None]:
        return [None if not np.isfinite(v) else round(float(v), 4) for v in self._levels]

    def flags(self) -> list[list[str]]:
        return [list(f) for f in self._flags]

    def channel(self, c: int) -> dict[str, Any]:
        """Channel ``c``'s level, flags and the numbers they were judged on."""
        d = self._details
        out: dict[str, Any] = {"level": self.levels()[c], "flags": list(self._flags[c])}
        if d:
            out["stats"] = {
                "std": _num(d["std"][c]), "mean": _num(d["mean"][c]),
                "saturated_share": _num(d["saturated_share"][c]),
                "mains_share": _num(d["mains_share"][c]),
                "mains_hz": _num(d["mains_hz"][c]) if d["mains_share"][c] > 0 else None,
                "residual_rms": _num(d["residual"][c]),
            }
        return out


def _num(v: Any) -> float | None:
    v = float(v)
    return round(v, 6) if np.isfinite(v) else None
