"""Feature column names and kinds.

Scheme (0-based, the same numbering as the columns of the raw arrays):

- ``neural42``: firing rate of raw neural electrode 42 (column 42 of ``neural``);
- ``emg3``: MAV of single-ended raw EMG channel 3 (column 3 of ``emg``);
- ``emg3-emg17``: MAV of the difference channel 3 minus channel 17 (always lower - higher).

A session built from raw signals holds the neural columns first, then the EMG columns (the
order of :data:`handtune.session.CHANNEL_KINDS`): E neural, C single-ended, C(C-1)/2 pairs in
lexicographic order (0-1, 0-2, ..., 0-31, 1-2, ...). When the raw file names its channels,
those names replace ``neural<i>`` / ``emg<i>`` (pairs become ``<name_i>-<name_j>``).
"""

from __future__ import annotations

from collections.abc import Sequence


def emg_feature_names(channels: int = 32, names: Sequence[str] | None = None) -> list[str]:
    """The C + C(C-1)/2 EMG feature names, in :class:`~handtune.features.EmgFeatures` order."""
    raw = _raw_names("emg", channels, names)
    pairs = [f"{raw[i]}-{raw[j]}" for i in range(channels) for j in range(i + 1, channels)]
    return raw + pairs


def neural_feature_names(electrodes: int, names: Sequence[str] | None = None) -> list[str]:
    """The E neural feature names."""
    return _raw_names("neural", electrodes, names)


def feature_names(
    emg_channels: int = 32,
    neural_electrodes: int = 0,
    *,
    emg_names: Sequence[str] | None = None,
    neural_names: Sequence[str] | None = None,
) -> list[str]:
    """All feature names of a raw-derived session: neural first, then EMG.

    Args:
        emg_channels: raw EMG channels C (0 for none).
        neural_electrodes: neural electrodes E (0 for none).
        emg_names, neural_names: raw channel names to use instead of ``emg<i>`` / ``neural<i>``.
    Returns:
        E + C + C(C-1)/2 names, e.g. 192 + 528 = 720 for the paper's setup.
    """
    out = neural_feature_names(neural_electrodes, neural_names) if neural_electrodes else []
    if emg_channels:
        out += emg_feature_names(emg_channels, emg_names)
    return out


def feature_kinds(emg_channels: int = 32, neural_electrodes: int = 0) -> list[str]:
    """``"neural"`` / ``"emg"`` per column, matching :func:`feature_names`."""
    n_emg = emg_channels + emg_channels * (emg_channels - 1) // 2
    return ["neural"] * neural_electrodes + ["emg"] * n_emg


def _raw_names(prefix: str, n: int, names: Sequence[str] | None) -> list[str]:
    if n < 0:
        raise ValueError(f"{prefix}: expected a non-negative count, got {n}")
    if names is None:
        return [f"{prefix}{i}" for i in range(n)]
    names = [str(name) for name in names]
    if len(names) != n:
        raise ValueError(f"{prefix} names: {len(names)} names for {n} raw channels")
    return names
