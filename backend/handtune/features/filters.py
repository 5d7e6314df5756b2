"""Filter designs for raw EMG and neural signals, as second-order sections.

docs/design.md, "Raw signals", and George et al. (sec. 2.4): EMG is band-passed by a
6th-order Butterworth high-pass at 15 Hz and a 2nd-order Butterworth low-pass at 375 Hz, with
notches at 60, 120 and 180 Hz; neural voltage is high-passed at 250 Hz (4th-order Butterworth).
Every design is a plain ``(n_sections, 6)`` SOS array for :func:`scipy.signal.sosfilt`, so the
streaming and batch paths run literally the same filter.
"""

from __future__ import annotations

import numpy as np
import scipy.signal

EMG_HIGHPASS_HZ = 15.0
EMG_HIGHPASS_ORDER = 6
EMG_LOWPASS_HZ = 375.0
EMG_LOWPASS_ORDER = 2
EMG_NOTCHES_HZ = (60.0, 120.0, 180.0)
NOTCH_Q = 30.0  # -3 dB width = f0 / Q: 2 Hz at 60 Hz, 6 Hz at 180 Hz
NEURAL_HIGHPASS_HZ = 250.0
NEURAL_HIGHPASS_ORDER = 4


def emg_filter_parts(rate_hz: float) -> dict[str, np.ndarray]:
    """The EMG filter's stages by name (``highpass``, ``lowpass``, ``notch60``, ...).

    At rates of 750 Hz and below the 375 Hz low-pass is left out: the signal holds nothing
    above its Nyquist frequency anyway (e.g. 500 Hz EMG, band-limited by its amplifier).

    Returns:
        name -> (n_sections, 6) SOS array at ``rate_hz``.
    Raises:
        ValueError: a notch is not below the Nyquist frequency of ``rate_hz``.
    """
    nyquist = rate_hz / 2.0
    highest = max(EMG_NOTCHES_HZ)
    if not highest < nyquist:
        raise ValueError(
            f"rate_hz: {rate_hz} Hz is too low for the EMG filters "
            f"(needs a Nyquist frequency above {highest} Hz, i.e. rate_hz > {2 * highest})"
        )
    parts = {
        "highpass": scipy.signal.butter(
            EMG_HIGHPASS_ORDER, EMG_HIGHPASS_HZ, "highpass", fs=rate_hz, output="sos"
        ),
    }
    if EMG_LOWPASS_HZ < nyquist:
        parts["lowpass"] = scipy.signal.butter(
            EMG_LOWPASS_ORDER, EMG_LOWPASS_HZ, "lowpass", fs=rate_hz, output="sos"
        )
    for f0 in EMG_NOTCHES_HZ:
        b, a = scipy.signal.iirnotch(f0, NOTCH_Q, fs=rate_hz)
        parts[f"notch{f0:g}"] = scipy.signal.tf2sos(b, a)
    return parts


def emg_sos(rate_hz: float) -> np.ndarray:
    """The whole EMG filter (high-pass, low-pass, notches in that order) as one SOS cascade.

    Returns:
        (7, 6) SOS array: 3 high-pass, 1 low-pass and 3 notch sections (6 at 750 Hz and
        below, without the low-pass).
    """
    return np.concatenate(list(emg_filter_parts(rate_hz).values()), axis=0)


def neural_sos(rate_hz: float) -> np.ndarray:
    """The neural high-pass (250 Hz, 4th-order Butterworth) as a (2, 6) SOS array."""
    if not NEURAL_HIGHPASS_HZ < rate_hz / 2.0:
        raise ValueError(
            f"rate_hz: {rate_hz} Hz is too low for the {NEURAL_HIGHPASS_HZ} Hz neural high-pass"
        )
    return scipy.signal.butter(
        NEURAL_HIGHPASS_ORDER, NEURAL_HIGHPASS_HZ, "highpass", fs=rate_hz, output="sos"
    )
