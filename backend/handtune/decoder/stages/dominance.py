"""DOF dominance, a soft winner-take-most output stage (issue 25; docs/design.md, "Output
stages"). Each DOF's modified output is scaled by its share of the leading DOF's:

    out_d = y_d · (|y_d| / max_j |y_j|)^p_d

(j over all DOFs; a disabled DOF outputs 0 and never leads). The leading DOF passes
unchanged, one at 90 % of the leader with p = 8 is scaled by 0.43, one at half of it by
0.004; p_d = 0 is off (out_d = y_d exactly), and so is a tick where every output is 0. No
output grows or changes sign. Unlike thresholds raised by the others' state it suppresses
cross-talk without cutting the leading movement's amplitude.

It acts on the modified output, after the thresholds stages and before the latching filter
(``before="latch"``; its JSON key comes last). It has no state: :func:`dominate` is both the
batch form, (T, D), and the live loop's one tick, (D,).

Tuning: it couples the DOFs (each output is scaled by the leader's), so each DOF's p is
searched in [0, :data:`DOMINANCE_MAX`] on the *whole* objective, after every DOF's
thresholds and gains (and the stages before it), DOF by DOF, :data:`DOMINANCE_SWEEPS` times
over (a DOF's p changes what the others' cost). For reach a DOF's p is halved, and switched
off below :data:`DOMINANCE_FLOOR`.
"""

from __future__ import annotations

import numpy as np

from .context import DofContext
from .registry import Stage, Tuning, halving, register, values_on
from .whole import WholeTerm

DOMINANCE_MAX = 32.0  # p beyond this is a hard winner-take-all to within 3 % (0.9^32)
DOMINANCE_BOUNDS = (0.0, DOMINANCE_MAX)  # the optimiser's search interval
DOMINANCE_SWEEPS = 2
DOMINANCE_FLOOR = 0.25  # a power halved below this for reach is switched off


def dominate(y: np.ndarray, power: np.ndarray | None) -> np.ndarray:
    """``y`` (..., D) with DOF dominance of ``power`` (D,) p per DOF (None or all 0: ``y``
    itself). Each sample (row) is scaled on its own."""
    y = np.asarray(y, dtype=np.float64)
    power = values_on("dominance", power, y)
    if power is None:
        return y
    size = np.abs(y)
    top = size.max(axis=-1, keepdims=True)
    share = np.divide(size, top, out=np.ones_like(size), where=top > 0.0)
    return np.where(power > 0.0, y * share ** power, y)


def _term(context: DofContext) -> WholeTerm:
    return WholeTerm(context, "dominance", dominate)


STAGE = register(Stage(
    name="dominance", label="DOF dominance", where="output", before="latch",
    description=(f"DOF dominance p in [0, {DOMINANCE_MAX:g}]: out = y·(|y|/max|y_j|)^p, "
                 "the leading DOF unchanged; 0: off"),
    default=0.0, minimum=0.0, maximum=DOMINANCE_MAX, heading="dominate",
    batch=dominate,
    tuning=Tuning(bounds=DOMINANCE_BOUNDS, start=0.0, term=_term, back_off=halving(DOMINANCE_FLOOR),
                  sweeps=DOMINANCE_SWEEPS),
))
