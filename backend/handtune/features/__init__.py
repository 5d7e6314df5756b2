"""Raw EMG and neural signals -> 30 Hz features, causal and streaming.

George et al. (sec. 2.4); docs/design.md, "Raw signals".

- :class:`EmgFeatures` / :func:`emg_features`: 1 kHz EMG, 32 channels -> 528 MAV features
  (32 single-ended + 496 differential pairs), 300 ms windows every 1/30 s.
- :class:`NeuralFeatures` / :func:`neural_features` / :func:`neural_features_from_spikes`:
  30 kHz voltage (or spike times) -> one 300 ms-smoothed firing rate per electrode.
- :func:`feature_names`: ``neural42``, ``emg3``, ``emg3-emg17`` (0-based).
- :func:`raw_to_session`: a raw session file (format in :mod:`handtune.features.raw`) -> a
  format-1 :class:`~handtune.session.Session`.

Each streaming object keeps its filter state between ``process`` calls; each batch function
feeds the streaming object, so batch and streaming agree exactly for any chunking. Frame
timing: :mod:`handtune.features.framing`.
"""

from handtune.features.emg import EmgFeatures, emg_features
from handtune.features.filters import emg_filter_parts, emg_sos, neural_sos
from handtune.features.framing import FRAME_RATE_HZ, WINDOW_FRAMES, FrameSchedule
from handtune.features.names import (
    emg_feature_names,
    feature_kinds,
    feature_names,
    neural_feature_names,
)
from handtune.features.neural import (
    NeuralFeatures,
    neural_features,
    neural_features_from_spikes,
    split_spikes,
)
from handtune.features.raw import RAW_KEYS, RawFormatError, raw_to_session

__all__ = [
    "FRAME_RATE_HZ",
    "RAW_KEYS",
    "WINDOW_FRAMES",
    "EmgFeatures",
    "FrameSchedule",
    "NeuralFeatures",
    "RawFormatError",
    "emg_feature_names",
    "emg_features",
    "emg_filter_parts",
    "emg_sos",
    "feature_kinds",
    "feature_names",
    "neural_feature_names",
    "neural_features",
    "neural_features_from_spikes",
    "neural_sos",
    "raw_to_session",
    "split_spikes",
]
