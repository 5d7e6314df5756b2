"""The movement gate, an output stage that lets a DOF direction move only while the movement
classifier sees a movement that moves it (issue 25; docs/design.md, "Output stages"):

    out_d = y_d · min(1, a_d / s_d)

a_d the decoder's activity (:mod:`handtune.decoder.gate`) of the direction y_d points in,
s_d in (0, :data:`GATE_MAX`] per DOF, 0 off. The output passes whole once the classifier's
smoothed belief in a movement of that direction reaches s, and shrinks in proportion below
it (a permissive gate: it holds back what the classifier is sure is not this movement, not
what it is merely unsure of): cross-talk while
another DOF moves, the output of movements no DOF follows and the jitter at rest go; the
movement the classifier recognises keeps its proportional amplitude. No output grows or changes
sign. It acts on the modified output before DOF dominance (``before="dominance"``) and reads
the decoder's ``activity``; a decoder without a gate (a file older than it) cannot use it.

Tuning: per DOF, in its turn after its gains (the factor depends on that DOF's own output and
activity only), on the DOF's term over s in [0, :data:`GATE_MAX`]. For reach s halves, and is
switched off below :data:`GATE_FLOOR`.
"""

from __future__ import annotations

import numpy as np

from .context import DofContext, OutputTerm
from .registry import Stage, Tuning, halving, register, values_on

# Above this the gate holds back movements the classifier is merely unsure of: in the
# simulated hand-matching task s up to 1 cost +22 % intended movement, up to 0.15 +8 %
# (NinaPro S1-S3 offline: median cut 51 % against 47 %; docs/design.md).
GATE_MAX = 0.15
GATE_BOUNDS = (0.0, GATE_MAX)  # the optimiser's search interval
GATE_FLOOR = 0.01  # a strength halved below this for reach is switched off


def gate(y: np.ndarray, strength: np.ndarray | None, activity: np.ndarray) -> np.ndarray:
    """``y`` (..., D) through the movement gate of ``strength`` (D,) s per DOF (None or all
    0: ``y`` itself), ``activity`` (..., D, 2) [positive, negative] per DOF."""
    y = np.asarray(y, dtype=np.float64)
    strength = values_on("gate", strength, y)
    if strength is None:
        return y
    activity = np.asarray(activity, dtype=np.float64)
    if activity.shape != y.shape + (2,):
        raise ValueError(f"gate: activity: expected shape {y.shape + (2,)}, "
                         f"got {activity.shape}")
    belief = np.where(y >= 0.0, activity[..., 0], activity[..., 1])
    on = strength > 0.0
    factor = np.minimum(1.0, belief / np.where(on, strength, 1.0))
    return np.where(on, y * factor, y)


def _term(context: DofContext) -> OutputTerm | None:
    activity = getattr(context.scorer, "inputs", {}).get("activity")
    if activity is None:  # a decoder without a gate: nothing to tune
        return None
    end = int(context.scorer.bounds[:, 1].max())
    own = activity[:end, context.d, None]  # (T, 1, 2): this DOF as a one-DOF stream

    def transform(y: np.ndarray, s: float) -> np.ndarray:
        return gate(y[:, None], np.array([s]), own)[:, 0]

    return OutputTerm(context, transform)


STAGE = register(Stage(
    name="gate", label="movement gate", where="output", before="dominance",
    description=(f"movement gate s in [0, {GATE_MAX:g}]: out = y·min(1, a/s), a the "
                 "classifier's belief in a movement of y's direction; 0: off"),
    default=0.0, minimum=0.0, maximum=GATE_MAX, heading="gate",
    batch=gate, inputs=("activity",),
    tuning=Tuning(bounds=GATE_BOUNDS, start=0.0, term=_term, back_off=halving(GATE_FLOOR)),
))
