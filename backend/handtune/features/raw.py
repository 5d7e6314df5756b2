"""Raw session files -> training sessions (format 1).

**Raw session file** (``.npz``, no pickles; or a mapping of arrays, e.g. from a ``.mat``):

==========================  ==============  ==================================================
key                         shape, type     meaning
==========================  ==============  ==================================================
``emg``                     (N_e, C) float  raw EMG, one column per channel (C = 32 normally)
``emg_rate_hz``             () float        its sample rate (1000 normally); with ``emg``
``neural``                  (N_n, E) float  raw neural voltage, one column per electrode
``neural_rate_hz``          () float        its sample rate (30000 normally); with ``neural``
``spike_times``             (S,) float      instead of ``neural``: spike times, seconds
``spike_electrodes``        (S,) int        0-based electrode of each spike
``neural_electrodes``       () int          E, the number of electrodes (with spikes)
``duration_s``              () float        optional, with spikes: recording length
                                            (default: the kinematics' length)
``kinematics``              (N_k, D) float  cued trajectory in [-1, 1]
``kinematics_rate_hz``      () float        its sample rate
``trial_bounds_s``          (N, 2) float    ``[start, stop)`` of each trial's cue, seconds
``dof_names``               (D,) str        DOF names (``thumb_flex``, ...)
``channel_names``           (E + C,) str    optional: raw names, neural electrodes then EMG
``trial_movements``         (N,) str        optional: movement label per trial
``meta``                    () str          optional: JSON object, copied into the session
==========================  ==============  ==================================================

At least one of ``emg``, ``neural`` or ``spike_times`` must be present (``neural`` and
``spike_times`` exclude each other); every time axis starts at 0 s. Signals are processed in
chunks straight from the file (member by member, rows streamed out of the zip), so the raw
30 kHz data are never held in memory -- write the arrays in C order (numpy's default), or a
Fortran-ordered member is read whole.

**The session.** Frames come at 30 Hz (:mod:`~handtune.features.framing`); frame k stands for
the instant (k + 1)/30 s, the end of its window. Columns: neural rates, then EMG MAVs
(:mod:`~handtune.features.names`). Kinematics are linearly interpolated at the frame instants
(held after the last sample). A trial ``[t0, t1)`` s owns the frames whose instant lies in it.
The session ends with the shortest of the signals and the kinematics. ``meta`` records the
raw rates, the feature settings, and the counts of non-finite raw samples and affected frames.

This module holds the format (:data:`RAW_KEYS`) and the conversion, :func:`raw_to_session`;
reading the arrays is :mod:`~handtune.features.raw_source` (:class:`RawFormatError` is defined
there) and their memory budget :mod:`~handtune.features.raw_budget` (:func:`plan_raw`), both
re-exported here. See ``docs/design.md``, "Raw signals", and ``docs/formats.md``, "Raw
session (``.npz``)".
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from handtune.features.emg import EmgFeatures
from handtune.features.framing import FRAME_RATE_HZ, FrameSchedule
from handtune.features.names import feature_kinds, feature_names
from handtune.features.neural import NeuralFeatures, split_spikes
from handtune.features.raw_budget import EMG_BLOCK_BYTES, plan_raw
from handtune.features.raw_source import (
    MAX_WHOLE_MEMBER_BYTES,
    MappingSource,
    NpzSource,
    RawFormatError,
    Source,
    matrix_shape,
    read_integer,
    read_matrix,
    read_meta,
    read_rate,
    read_strings,
    read_vector,
    signal_shape,
)
from handtune.session import DEFAULT_MEMORY_BYTES, Session, SessionError

__all__ = [
    "EMG_BLOCK_BYTES", "MAX_WHOLE_MEMBER_BYTES", "RAW_KEYS", "RawFormatError", "plan_raw",
    "raw_to_session",
]

_NpzSource = NpzSource  # its name before raw_source (tests open one directly)

RAW_KEYS = (
    "emg",
    "emg_rate_hz",
    "neural",
    "neural_rate_hz",
    "spike_times",
    "spike_electrodes",
    "neural_electrodes",
    "duration_s",
    "kinematics",
    "kinematics_rate_hz",
    "trial_bounds_s",
    "dof_names",
    "channel_names",
    "trial_movements",
    "meta",
)
_TIME_EPS = 1e-6  # frames: an instant that is a whole frame up to rounding lands on it

Progress = Callable[[float], Any]


def raw_to_session(
    source: str | os.PathLike[str] | Mapping[str, Any],
    progress: Progress | None = None,
    *,
    chunk_s: float = 0.25,
    neural_options: Mapping[str, Any] | None = None,
    memory_bytes: int | None = DEFAULT_MEMORY_BYTES,
    stream_bytes: int | None = None,
) -> Session:
    """Turn a raw session into a format-1 session of 30 Hz features.

    Args:
        source: path of a raw ``.npz``, or a mapping key -> array-like. Big arrays in a mapping
            only need ``.shape``, ``.dtype`` and row slicing (``value[a:b]``), e.g. h5py
            datasets, so they too are read chunk by chunk.
        progress: called with the fraction done (0..1) after every chunk.
        chunk_s: seconds of raw signal read at once.
        neural_options: ``threshold``, ``rms_tau_s``, ``settle_s`` for
            :class:`~handtune.features.NeuralFeatures`.
        memory_bytes: what the conversion may allocate (:func:`plan_raw`: the features, the
            names, the working buffers, the arrays read whole), checked from the shapes before
            anything big is read; None: no budget.
        stream_bytes: how many bytes of raw signal (``emg`` and ``neural`` as declared) may be
            streamed through the filters; None: no limit (an upload sets one).
    Returns:
        The validated :class:`~handtune.session.Session`.
    Raises:
        RawFormatError: a key is missing, unknown or malformed.
        TooLarge: the conversion would need more than ``memory_bytes``, or the signals are
            longer than ``stream_bytes``.
        SessionError: the result is not a valid session (e.g. kinematics outside [-1, 1]).
    """
    options = dict(neural_options or {})
    limits = (memory_bytes, stream_bytes)
    try:
        if isinstance(source, Mapping):
            return _convert(MappingSource(source), progress, chunk_s, options, limits)
        with NpzSource(Path(source)) as npz:
            return _convert(npz, progress, chunk_s, options, limits)
    except SessionError:
        raise
    except ValueError as exc:  # a rate the filters or the frame clock cannot take
        raise RawFormatError(str(exc)) from None


# -- the conversion -------------------------------------------------------------------------
def _convert(src: Source, progress: Progress | None, chunk_s: float, options: dict,
             limits: tuple[int | None, int | None] = (DEFAULT_MEMORY_BYTES, None)) -> Session:
    unknown = sorted(set(src.keys()) - set(RAW_KEYS))
    if unknown:
        raise RawFormatError(f"{unknown[0]}: unknown key (expected some of {', '.join(RAW_KEYS)})")
    has = set(src.keys())
    if not has & {"emg", "neural", "spike_times"}:
        raise RawFormatError("emg, neural, spike_times: none present (need at least one signal)")
    if {"neural", "spike_times"} <= has:
        raise RawFormatError("neural, spike_times: give voltage or spikes, not both")
    for key in ("kinematics", "kinematics_rate_hz", "trial_bounds_s", "dof_names"):
        if key not in has:
            raise RawFormatError(f"{key}: missing key")

    kin_shape = matrix_shape(src, "kinematics")
    kin_rate = read_rate(src, "kinematics_rate_hz")
    n_frames = [int(np.floor(kin_shape[0] / kin_rate * FRAME_RATE_HZ + _TIME_EPS))]

    emg_shape = neural_shape = None
    if "emg" in has:
        emg_shape = signal_shape(src, "emg")
        emg_rate = read_rate(src, "emg_rate_hz")
        with _about("emg_rate_hz"):
            EmgFeatures(emg_rate, emg_shape[1])  # the filters accept the rate
            n_frames.append(FrameSchedule(emg_rate).frames_within(emg_shape[0]))
    spikes = None
    neural_rate = 30000.0
    if "neural" in has:
        neural_shape = signal_shape(src, "neural")
        neural_rate = read_rate(src, "neural_rate_hz")
        with _about("neural_rate_hz"):
            NeuralFeatures(neural_rate, neural_shape[1], **options).process(
                np.zeros((0, neural_shape[1]))
            )
            n_frames.append(FrameSchedule(neural_rate).frames_within(neural_shape[0]))
    elif "spike_times" in has:
        n_electrodes = read_integer(src, "neural_electrodes")
        if "neural_rate_hz" in has:
            neural_rate = read_rate(src, "neural_rate_hz")
        duration = read_rate(src, "duration_s") if "duration_s" in has else kin_shape[0] / kin_rate
        neural_shape = (round(duration * neural_rate), n_electrodes)
        with _about("neural_rate_hz"):
            n_frames.append(FrameSchedule(neural_rate).frames_within(neural_shape[0]))
    t = min(n_frames)
    if t < 1:
        raise RawFormatError("kinematics: the recording is shorter than one 1/30 s frame")

    n_neural = neural_shape[1] if neural_shape else 0
    n_emg = emg_shape[1] if emg_shape else 0
    rates = {"emg": emg_rate if emg_shape else 0.0, "neural": neural_rate}
    emg_block = plan_raw(src, t, n_emg, n_neural, rates, chunk_s, limits)
    kinematics = read_matrix(src, "kinematics")
    dof_names = read_strings(src, "dof_names")
    if "spike_times" in has and "neural" not in has:
        try:
            spikes = split_spikes(
                read_vector(src, "spike_times"), read_vector(src, "spike_electrodes"), n_neural
            )
        except ValueError as exc:
            raise RawFormatError(str(exc)) from None
    names = _channel_names(src, n_neural, n_emg)
    kinds = feature_kinds(n_emg, n_neural)
    features = np.zeros((t, len(kinds)))
    meta: dict[str, Any] = {"source": "raw", **(read_meta(src) if "meta" in has else {})}
    meta["features"] = {"frame_rate_hz": FRAME_RATE_HZ, "window_s": 0.3}
    work = (neural_shape[0] * n_neural if "neural" in has else 0) + (
        emg_shape[0] * n_emg if emg_shape else 0
    )
    done = [0]

    def advance(n: int) -> None:
        done[0] += n
        if progress is not None and work:
            progress(min(done[0] / work, 1.0))

    if "neural" in has or spikes is not None:
        extractor = NeuralFeatures(neural_rate, n_neural, **options)
        if spikes is not None:
            until_s = float(FrameSchedule(neural_rate).end(t - 1)) / neural_rate
            try:
                out = extractor.process_spikes([s[s < until_s] for s in spikes], until_s)
            except ValueError as exc:
                raise RawFormatError(str(exc)) from None
            features[:, :n_neural] = out[:t]
        else:
            _fill(features[:, :n_neural], src, "neural", neural_rate, chunk_s, extractor, advance)
        meta["neural_rate_hz"] = neural_rate
        meta["features"]["neural"] = {
            "input": "spikes" if spikes is not None else "voltage",
            "threshold_rms": extractor.threshold,
            "rms_tau_s": extractor.rms_tau_s,
            "settle_s": extractor.settle_s,
            "nonfinite_samples": extractor.nonfinite_samples_,
            "bad_frames": extractor.bad_frames_,
        }
    if emg_shape:
        extractor_emg = EmgFeatures(emg_rate, n_emg, block_samples=emg_block)
        _fill(features[:, n_neural:], src, "emg", emg_rate, chunk_s, extractor_emg, advance)
        meta["emg_rate_hz"] = emg_rate
        meta["features"]["emg"] = {
            "nonfinite_samples": extractor_emg.nonfinite_samples_,
            "bad_frames": extractor_emg.bad_frames_,
        }

    instants = (np.arange(t) + 1.0) / FRAME_RATE_HZ
    sample_times = np.arange(len(kinematics)) / kin_rate
    resampled = np.column_stack(
        [np.interp(instants, sample_times, kinematics[:, d]) for d in range(kinematics.shape[1])]
    ).reshape(t, kinematics.shape[1])

    bounds_s = read_matrix(src, "trial_bounds_s")
    if bounds_s.ndim != 2 or bounds_s.shape[1] != 2:
        raise RawFormatError(f"trial_bounds_s: expected shape (N, 2), got {bounds_s.shape}")
    if np.any(bounds_s[:, 1] <= bounds_s[:, 0]) or np.any(bounds_s < 0):
        i = int(np.argmax((bounds_s[:, 1] <= bounds_s[:, 0]) | np.any(bounds_s < 0, axis=1)))
        raise RawFormatError(
            f"trial_bounds_s: trial {i} {bounds_s[i].tolist()} is empty or negative"
        )
    # frame k (instant (k+1)/30) is in [t0, t1) when k >= 30 t0 - 1 and k < 30 t1 - 1
    bounds = np.ceil(bounds_s * FRAME_RATE_HZ - 1.0 - _TIME_EPS).astype(np.int64)
    bounds = np.clip(bounds, 0, t)
    keep = bounds[:, 1] > bounds[:, 0]
    movements = read_strings(src, "trial_movements") if "trial_movements" in has else None
    if movements is not None and len(movements) != len(bounds):
        raise RawFormatError(f"trial_movements: {len(movements)} labels for {len(bounds)} trials")
    if not keep.any():
        raise RawFormatError(
            f"trial_bounds_s: all {len(bounds)} trials fall outside the recording "
            f"({t / FRAME_RATE_HZ:.3f} s of frames), so the session would have no trials"
        )
    if not keep.all():
        meta["dropped_trials"] = int((~keep).sum())  # they fell outside the recording
        bounds = bounds[keep]
        if movements is not None:
            movements = tuple(m for m, k in zip(movements, keep) if k)

    if progress is not None:
        progress(1.0)
    features.flags.writeable = False  # the Session owns it as it is, without a private copy
    return Session(
        features=features,
        kinematics=resampled,
        rate_hz=float(FRAME_RATE_HZ),
        trial_bounds=bounds,
        channel_kinds=tuple(kinds),
        dof_names=dof_names,
        channel_names=tuple(names),
        trial_movements=movements,
        meta=meta,
    )



@contextmanager
def _about(key: str) -> Iterator[None]:
    """Re-raise a ValueError from the feature code as a RawFormatError naming ``key``."""
    try:
        yield
    except ValueError as exc:
        raise RawFormatError(f"{key}: {exc}") from None


def _fill(
    out: np.ndarray,
    src: Source,
    key: str,
    rate: float,
    chunk_s: float,
    extractor: EmgFeatures | NeuralFeatures,
    advance: Callable[[int], None],
) -> None:
    """Stream ``key`` through ``extractor`` into ``out`` (T, n_features); stop once full."""
    rows = max(1, int(chunk_s * rate))
    row = 0
    for chunk in src.chunks(key, rows):
        try:
            frames = extractor.process(chunk)
        except ValueError as exc:
            raise RawFormatError(f"{key}: {exc}") from None
        take = min(len(frames), len(out) - row)
        out[row : row + take] = frames[:take]
        row += take
        advance(chunk.size)
        if row >= len(out):
            break


def _channel_names(src: Source, n_neural: int, n_emg: int) -> list[str]:
    neural_names = emg_names = None
    if "channel_names" in src.keys():  # noqa: SIM118 (a Source, not a dict)
        names = read_strings(src, "channel_names")
        if len(names) != n_neural + n_emg:
            raise RawFormatError(
                f"channel_names: {len(names)} names for {n_neural} neural electrodes "
                f"and {n_emg} EMG channels"
            )
        neural_names, emg_names = names[:n_neural], names[n_neural:]
    return feature_names(n_emg, n_neural, emg_names=emg_names, neural_names=neural_names)
