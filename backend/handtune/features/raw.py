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
"""

from __future__ import annotations

import os
import zipfile
import zlib
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from handtune.features.emg import EmgFeatures
from handtune.features.framing import FRAME_RATE_HZ, FrameSchedule
from handtune.features.names import feature_kinds, feature_names
from handtune.features.neural import NeuralFeatures, split_spikes
from handtune.session import (
    DEFAULT_MAX_BYTES,
    DEFAULT_MEMORY_BYTES,
    MAX_NAME_CHARS,
    PY_STR_BYTES,
    MemoryPlan,
    Session,
    SessionError,
    TooLarge,
    check_zip_members,
    human_bytes,
    not_a_zip,
    parse_meta,
)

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
_READ_ERRORS = (ValueError, OSError, EOFError, zipfile.BadZipFile, zlib.error)


class RawFormatError(SessionError):
    """A raw session (file or arrays) is malformed; the message names the key and the problem."""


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
            return _convert(_MappingSource(source), progress, chunk_s, options, limits)
        with _NpzSource(Path(source)) as npz:
            return _convert(npz, progress, chunk_s, options, limits)
    except SessionError:
        raise
    except ValueError as exc:  # a rate the filters or the frame clock cannot take
        raise RawFormatError(str(exc)) from None


# -- the conversion -------------------------------------------------------------------------
def _convert(src: _Source, progress: Progress | None, chunk_s: float, options: dict,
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

    kin_shape = _declared_matrix(src, "kinematics")
    kin_rate = _rate(src, "kinematics_rate_hz")
    n_frames = [int(np.floor(kin_shape[0] / kin_rate * FRAME_RATE_HZ + _TIME_EPS))]

    emg_shape = neural_shape = None
    if "emg" in has:
        emg_shape = _shape2(src, "emg")
        emg_rate = _rate(src, "emg_rate_hz")
        with _about("emg_rate_hz"):
            EmgFeatures(emg_rate, emg_shape[1])  # the filters accept the rate
            n_frames.append(FrameSchedule(emg_rate).frames_within(emg_shape[0]))
    spikes = None
    neural_rate = 30000.0
    if "neural" in has:
        neural_shape = _shape2(src, "neural")
        neural_rate = _rate(src, "neural_rate_hz")
        with _about("neural_rate_hz"):
            NeuralFeatures(neural_rate, neural_shape[1], **options).process(
                np.zeros((0, neural_shape[1]))
            )
            n_frames.append(FrameSchedule(neural_rate).frames_within(neural_shape[0]))
    elif "spike_times" in has:
        n_electrodes = _integer(src, "neural_electrodes")
        if "neural_rate_hz" in has:
            neural_rate = _rate(src, "neural_rate_hz")
        duration = _rate(src, "duration_s") if "duration_s" in has else kin_shape[0] / kin_rate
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
    kinematics = _matrix(src, "kinematics")
    dof_names = _strings(src, "dof_names")
    if "spike_times" in has and "neural" not in has:
        try:
            spikes = split_spikes(
                _vector(src, "spike_times"), _vector(src, "spike_electrodes"), n_neural
            )
        except ValueError as exc:
            raise RawFormatError(str(exc)) from None
    names = _channel_names(src, n_neural, n_emg)
    kinds = feature_kinds(n_emg, n_neural)
    features = np.zeros((t, len(kinds)))
    meta: dict[str, Any] = {"source": "raw", **(_meta(src) if "meta" in has else {})}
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

    bounds_s = _matrix(src, "trial_bounds_s")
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
    movements = _strings(src, "trial_movements") if "trial_movements" in has else None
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


EMG_BLOCK_BYTES = 32 * 1024**2  # one block of rectified EMG features inside EmgFeatures
_NAME_BYTES = 48  # a feature name's characters ("emg12-emg31") beyond PY_STR_BYTES, U array


def plan_raw(src: _Source, t: int, n_emg: int, n_neural: int, rates: dict[str, float],
             chunk_s: float, limits: tuple[int | None, int | None]) -> int:
    """Check what converting ``src`` will allocate (docs/formats.md, "Memory budget") from the
    declared shapes, before anything big is read: the (t, F) float64 features, F names and
    kinds, the EMG and neural working buffers per chunk, the arrays read whole (kinematics,
    trial bounds, spikes, strings) with their float64 copies, the resampled cue; and the bytes
    of raw signal streamed. Raises :class:`~handtune.session.TooLarge`; returns the EMG block
    size (raw samples per block of :class:`EmgFeatures`, which bounds its working memory and
    never changes its results)."""
    memory_bytes, stream_bytes = limits
    plan = MemoryPlan(memory_bytes)
    n_pairs = n_emg * (n_emg - 1) // 2
    f_emg = n_emg + n_pairs
    f = n_neural + f_emg
    plan.add("features", t * f * 8,
             f"the features ({t} frames x {f} columns: {n_neural} neural, {n_emg} EMG and "
             f"{n_pairs} EMG pairs, float64)")
    name_chars = MAX_NAME_CHARS if "channel_names" in src.keys() else _NAME_BYTES  # noqa: SIM118
    plan.add("channel_names", f * (PY_STR_BYTES + 8 + 4 * min(name_chars, 2 * MAX_NAME_CHARS)),
             f"{f} feature names and kinds")
    streamed = 0
    block = 2048
    for key, columns in (("emg", n_emg), ("neural", n_neural if "neural" in src.keys() else 0)):  # noqa: SIM118
        if not columns:
            continue
        rows = max(1, int(chunk_s * rates[key]))
        n_rows = src.shape(key)[0]
        itemsize = src.dtype(key).itemsize
        streamed += n_rows * columns * itemsize
        if src.fortran(key) and columns > 1:
            plan.add(key, n_rows * columns * itemsize, f"the Fortran-ordered {key} read whole")
        per_frame = int(np.ceil(rates[key] / FRAME_RATE_HZ)) + 1
        frames = rows // max(per_frame - 1, 1) + 2
        if key == "emg":
            block = int(min(2048, max(1, EMG_BLOCK_BYTES // (8 * f_emg))))
            work = (8 * f_emg * (min(block, rows) + per_frame + 5 * frames + 20)
                    + 8 * rows * columns * 4)
            plan.add(key, work, f"the EMG working buffers ({f_emg} features per raw sample)")
        else:
            plan.add(key, 8 * rows * columns * 6 + 8 * frames * columns * 4,
                     "the neural working buffers")
    if "spike_times" in src.keys() and "neural" not in src.keys():  # noqa: SIM118
        spikes = int(np.prod(src.shape("spike_times"), dtype=np.int64))
        plan.add("spike_times", spikes * 72 + n_neural * 160,
                 f"{spikes} spikes split over {n_neural} electrodes")
        plan.add("neural_electrodes", 3 * 8 * (t + 1) * n_neural,
                 f"spike counts and rates ({t} frames x {n_neural} electrodes)")
    for key in ("kinematics", "trial_bounds_s", "dof_names", "trial_movements",
                "channel_names", "meta", "spike_times", "spike_electrodes"):
        if key not in src.keys():  # noqa: SIM118
            continue
        shape, dtype = src.shape(key), src.dtype(key)
        n = int(np.prod(shape, dtype=np.int64))
        if not src.resident(key):
            plan.add(key, n * dtype.itemsize, f"{key} read whole ({shape}, {dtype})")
        if dtype.kind == "U":
            chars = dtype.itemsize // 4
            limit = 1024**2 if key == "meta" else MAX_NAME_CHARS
            if chars > limit:
                raise RawFormatError(f"{key}: strings of up to {chars} characters declared, "
                                     f"more than the {limit} allowed")
            plan.add(key, n * (PY_STR_BYTES + chars) * (16 if key == "meta" else 1),
                     f"{key} as Python strings")
        elif dtype.kind in "fiub":
            plan.add(key, n * 9, f"{key} as float64 and its checks")
    if "kinematics" in src.keys():  # noqa: SIM118
        d = src.shape("kinematics")[1] if len(src.shape("kinematics")) == 2 else 1
        plan.add("kinematics", 3 * 8 * t * d, f"the cue resampled to {t} frames")
    plan.check()
    if stream_bytes is not None and streamed > stream_bytes:
        key = "neural" if "neural" in src.keys() else "emg"  # noqa: SIM118
        raise TooLarge(f"{key}: the raw signals declare {human_bytes(streamed)} ({streamed} "
                       f"bytes), more than the {human_bytes(stream_bytes)} of raw signal an "
                       "upload may stream through the filters (docs/formats.md, \"Memory "
                       "budget\")")
    return block


@contextmanager
def _about(key: str) -> Iterator[None]:
    """Re-raise a ValueError from the feature code as a RawFormatError naming ``key``."""
    try:
        yield
    except ValueError as exc:
        raise RawFormatError(f"{key}: {exc}") from None


def _fill(
    out: np.ndarray,
    src: _Source,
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


def _channel_names(src: _Source, n_neural: int, n_emg: int) -> list[str]:
    neural_names = emg_names = None
    if "channel_names" in src.keys():  # noqa: SIM118 (a _Source, not a dict)
        names = _strings(src, "channel_names")
        if len(names) != n_neural + n_emg:
            raise RawFormatError(
                f"channel_names: {len(names)} names for {n_neural} neural electrodes "
                f"and {n_emg} EMG channels"
            )
        neural_names, emg_names = names[:n_neural], names[n_neural:]
    return feature_names(n_emg, n_neural, emg_names=emg_names, neural_names=neural_names)


# -- reading values -------------------------------------------------------------------------
def _shape2(src: _Source, key: str) -> tuple[int, int]:
    shape, dtype = src.shape(key), src.dtype(key)
    if len(shape) != 2 or shape[1] < 1:
        raise RawFormatError(f"{key}: expected shape (n_samples, channels), got {shape}")
    if dtype.kind not in "fiu":
        raise RawFormatError(f"{key}: expected a numeric array, got dtype {dtype}")
    return int(shape[0]), int(shape[1])


def _declared_matrix(src: _Source, key: str) -> tuple[int, int]:
    """A 2-D numeric member's declared shape (its header), checked before it is read."""
    shape, dtype = src.shape(key), src.dtype(key)
    if len(shape) != 2:
        raise RawFormatError(f"{key}: expected a 2-D array, got shape {tuple(shape)}")
    if dtype.kind not in "fiu":
        raise RawFormatError(f"{key}: expected a numeric array, got dtype {dtype}")
    return int(shape[0]), int(shape[1])


def _matrix(src: _Source, key: str) -> np.ndarray:
    value = src.get(key)
    if value.ndim != 2:
        raise RawFormatError(f"{key}: expected a 2-D array, got shape {value.shape}")
    if value.dtype.kind not in "fiu":
        raise RawFormatError(f"{key}: expected a numeric array, got dtype {value.dtype}")
    value = value.astype(np.float64)
    if not np.isfinite(value).all():
        raise RawFormatError(f"{key}: contains non-finite values")
    return value


def _vector(src: _Source, key: str) -> np.ndarray:
    value = src.get(key)
    if value.ndim != 1:
        raise RawFormatError(f"{key}: expected a 1-D array, got shape {value.shape}")
    if value.size and value.dtype.kind not in "fiu":
        raise RawFormatError(f"{key}: expected numbers, got dtype {value.dtype}")
    return value


def _scalar(src: _Source, key: str) -> float:
    if int(np.prod(src.shape(key), dtype=np.int64)) != 1:  # never read a big "scalar"
        raise RawFormatError(f"{key}: expected a number, got {src.dtype(key)} of shape "
                             f"{tuple(src.shape(key))}")
    value = src.get(key)
    if value.shape != () or value.dtype.kind not in "fiu":
        raise RawFormatError(f"{key}: expected a number, got {value.dtype} of shape {value.shape}")
    return float(value)


def _rate(src: _Source, key: str) -> float:
    if key not in src.keys():  # noqa: SIM118
        raise RawFormatError(f"{key}: missing key")
    rate = _scalar(src, key)
    if not np.isfinite(rate) or rate <= 0:
        raise RawFormatError(f"{key}: expected a positive finite number, got {rate}")
    return rate


def _integer(src: _Source, key: str) -> int:
    if key not in src.keys():  # noqa: SIM118
        raise RawFormatError(f"{key}: missing key")
    value = _scalar(src, key)
    if value != int(value) or value < 1:
        raise RawFormatError(f"{key}: expected a positive integer, got {value}")
    return int(value)


def _strings(src: _Source, key: str) -> tuple[str, ...]:
    value = src.get(key)
    if value.ndim != 1 or (value.size and value.dtype.kind != "U"):
        raise RawFormatError(
            f"{key}: expected a 1-D array of strings, got {value.dtype} {value.shape}"
        )
    return tuple(str(s) for s in value)


def _meta(src: _Source) -> dict[str, Any]:
    value = src.get("meta")
    if value.shape != () or value.dtype.kind != "U":
        raise RawFormatError("meta: expected a scalar JSON string")
    meta = parse_meta(str(value), RawFormatError)
    if not isinstance(meta, dict):
        raise RawFormatError("meta: expected a JSON object")
    return meta


# -- sources --------------------------------------------------------------------------------
class _Source:
    def keys(self) -> list[str]:
        raise NotImplementedError

    def shape(self, key: str) -> tuple[int, ...]:
        raise NotImplementedError

    def dtype(self, key: str) -> np.dtype:
        raise NotImplementedError

    def get(self, key: str) -> np.ndarray:
        raise NotImplementedError

    def chunks(self, key: str, rows: int) -> Iterator[np.ndarray]:
        raise NotImplementedError

    def fortran(self, key: str) -> bool:
        """Whether the member must be read whole to be streamed (column-major in a file)."""
        return False

    def resident(self, key: str) -> bool:
        """Whether the value is in memory already (reading it allocates nothing)."""
        return False


class _MappingSource(_Source):
    def __init__(self, mapping: Mapping[str, Any]) -> None:
        self._mapping = mapping

    def keys(self) -> list[str]:
        return list(self._mapping.keys())

    def shape(self, key: str) -> tuple[int, ...]:
        value = self._mapping[key]
        return tuple(value.shape) if hasattr(value, "shape") else np.shape(value)

    def dtype(self, key: str) -> np.dtype:
        value = self._mapping[key]
        return np.dtype(value.dtype) if hasattr(value, "dtype") else np.asarray(value).dtype

    def resident(self, key: str) -> bool:
        return isinstance(self._mapping[key], np.ndarray)

    def get(self, key: str) -> np.ndarray:
        value = np.asarray(self._mapping[key])
        if value.dtype.hasobject:
            raise RawFormatError(f"{key}: object arrays are not allowed")
        return value

    def chunks(self, key: str, rows: int) -> Iterator[np.ndarray]:
        value = self._mapping[key]
        n = self.shape(key)[0]
        for start in range(0, n, rows):
            yield np.asarray(value[start : start + rows])


MAX_WHOLE_MEMBER_BYTES = DEFAULT_MAX_BYTES // 2  # a member read into memory at once


class _NpzSource(_Source):
    """A raw ``.npz`` read member by member; 2-D C-ordered members stream row blocks."""

    def __init__(self, path: Path) -> None:
        if path.is_file():
            check_zip_members(path, RawFormatError)
        try:
            self._zip = zipfile.ZipFile(path)
        except FileNotFoundError:
            raise RawFormatError(f"{path.name}: no such file") from None
        except (zipfile.BadZipFile, OSError) as exc:
            raise RawFormatError(f"{path.name}: {not_a_zip(path, exc)}") from None
        self._headers: dict[str, tuple[tuple[int, ...], bool, np.dtype]] = {}
        for info in self._zip.infolist():
            if not info.filename.endswith(".npy"):
                raise RawFormatError(f"{info.filename}: unexpected member (only .npy arrays)")
            key = info.filename[:-4]
            with self._zip.open(info) as f:
                self._headers[key] = _read_header(key, f)

    def __enter__(self) -> _NpzSource:  # noqa: PYI034
        return self

    def __exit__(self, *exc: object) -> None:
        self._zip.close()

    def keys(self) -> list[str]:
        return list(self._headers)

    def shape(self, key: str) -> tuple[int, ...]:
        return self._headers[key][0]

    def dtype(self, key: str) -> np.dtype:
        return self._headers[key][2]

    def fortran(self, key: str) -> bool:
        return self._headers[key][1]

    def get(self, key: str) -> np.ndarray:
        shape, _, dtype = self._headers[key]
        declared = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
        if declared > MAX_WHOLE_MEMBER_BYTES:  # streamed members never come here in C order
            raise RawFormatError(
                f"{key}: declares {declared} bytes, more than the {MAX_WHOLE_MEMBER_BYTES} read "
                "whole (write signals in C order so they stream)"
            )
        with self._zip.open(key + ".npy") as f:
            try:
                return np.lib.format.read_array(f, allow_pickle=False)
            except _READ_ERRORS as exc:
                raise RawFormatError(f"{key}: unreadable array: {exc}") from None

    def chunks(self, key: str, rows: int) -> Iterator[np.ndarray]:
        shape, fortran, dtype = self._headers[key]
        if fortran and len(shape) > 1 and shape[1] > 1:
            whole = self.get(key)  # column-major: rows are not contiguous in the file
            for start in range(0, shape[0], rows):
                yield whole[start : start + rows]
            return
        row_bytes = int(np.prod(shape[1:], dtype=np.int64)) * dtype.itemsize
        with self._zip.open(key + ".npy") as f:
            _read_header(key, f)
            for start in range(0, shape[0], rows):
                n = min(rows, shape[0] - start)
                data = f.read(n * row_bytes)
                if len(data) != n * row_bytes:
                    raise RawFormatError(f"{key}: file ends early (truncated array)")
                yield np.frombuffer(data, dtype=dtype).reshape((n, *shape[1:]))


def _read_header(key: str, f: Any) -> tuple[tuple[int, ...], bool, np.dtype]:
    try:
        version = np.lib.format.read_magic(f)
        if version == (1, 0):
            shape, fortran, dtype = np.lib.format.read_array_header_1_0(f)
        else:
            shape, fortran, dtype = np.lib.format.read_array_header_2_0(f)
    except _READ_ERRORS as exc:
        raise RawFormatError(f"{key}: unreadable array header: {exc}") from None
    if dtype.hasobject:
        raise RawFormatError(f"{key}: pickled object arrays are not allowed")
    return tuple(int(s) for s in shape), bool(fortran), dtype
