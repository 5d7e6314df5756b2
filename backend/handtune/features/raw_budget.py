"""The memory budget of turning a raw session into features: :func:`plan_raw` adds up, from
the declared shapes and before anything big is read, what the conversion will allocate, and
bounds the raw signal streamed through the filters. See ``docs/design.md``, "Raw signals",
and ``docs/formats.md``, "Memory budget".
"""

from __future__ import annotations

import numpy as np

from handtune.features.framing import FRAME_RATE_HZ
from handtune.features.raw_source import RawFormatError, Source
from handtune.session import MAX_NAME_CHARS, PY_STR_BYTES, MemoryPlan, TooLarge, human_bytes

__all__ = ["EMG_BLOCK_BYTES", "plan_raw"]

EMG_BLOCK_BYTES = 32 * 1024**2  # one block of rectified EMG features inside EmgFeatures
_NAME_BYTES = 48  # a feature name's characters ("emg12-emg31") beyond PY_STR_BYTES, U array


def plan_raw(src: Source, t: int, n_emg: int, n_neural: int, rates: dict[str, float],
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
