"""Exact products: the binary grids that make the feature model's matrix products exact.

Inputs of the matrix products in :meth:`Participant._frames` keep ``_INPUT_BITS`` significant
bits on a binary grid, weights the bits left so that every partial sum is an integer multiple
of the product grid below 2**52. Float64 then adds exactly, in any order, so BLAS gives the
same bits for one frame (live) as for a chunk of frames (batch).
"""

from __future__ import annotations

import numpy as np

_INPUT_BITS = 24
_MAX_ACTIVITY = 4.0  # a direction's activity is clipped here (its drive has long saturated)


def _exponent(bound: float) -> int:
    """Smallest e with bound <= 2**e."""
    return int(np.ceil(np.log2(max(float(bound), 2.0**-30))))


def _snap(x: np.ndarray, bits: int) -> np.ndarray:
    """Round to the nearest multiple of 2**-bits (scaling by powers of two is exact)."""
    return np.round(np.asarray(x, dtype=np.float64) * 2.0**bits) * 2.0**-bits


def _weight_grid(w: np.ndarray, n_terms: int) -> int:
    """Grid exponent for weights ``w`` multiplied by ``n_terms`` inputs of _INPUT_BITS bits."""
    return 52 - _INPUT_BITS - _exponent(n_terms) - _exponent(np.max(np.abs(w), initial=0.0))


_ACTIVITY_GRID = _INPUT_BITS - _exponent(_MAX_ACTIVITY)
