"""DOF lock (docs/design.md, "Output stages"): the command held at a fixed position in
[-1, 1] after control; None (NaN in arrays) is not locked. Not tuned: the clinician's."""

from __future__ import annotations

import numpy as np

from .registry import Stage, register


def lock_command(command: np.ndarray, lock: np.ndarray) -> np.ndarray:
    """The command (..., D) with locked DOFs at their lock position (NaN: not locked)."""
    out = np.array(command, dtype=np.float64)
    locked = np.isfinite(lock)
    if locked.any():
        out[..., locked] = np.asarray(lock)[locked]
    return out


STAGE = register(Stage(
    name="lock", label="DOF lock", where="command",
    description="the command position the DOF is locked at; null: not locked",
    default=None, minimum=-1.0, maximum=1.0, nullable=True, heading="lock",
    batch=lock_command,
))
