"""The movement vocabulary: the six DOFs, movement labels, their targets and the paper's
movement lists (docs/design.md, "The six DOFs and their signs").

A movement is a (D,) target over :data:`DOF_NAMES`, each DOF at -1, 0 or +1,
and its label names the moved DOFs in DOF order, each followed by its sign:
``"thumb_flex- index_flex-"`` (``"rest"`` when nothing moves). This is the format of
:meth:`handtune.session.Session.movements` and of a session's ``trial_movements``.

The lists are those of George et al., "Intuitive Neuromyoelectric Control of a Dexterous
Bionic Arm Using a Modified Kalman Filter": :data:`MOVEMENTS_13`, the 13 trained movements
(section 2.5.1: the 12 individuated directions, both of each DOF in :data:`PAPER_ORDER`, then
the simultaneous extension of thumb and index), and :data:`MOVEMENTS_16`, those plus the 3
untrained combination movements (section 2.5.2).

This module is the domain's, not the simulator's: it imports only numpy, so the session
model, the API and the live loop use it without the simulator.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

#: The DOFs of the hand, in the order of a decoder's state; +1 / -1 are flexion / extension
#: (thumb: abduction / adduction; wrist rotation: pronation / supination), 0 is rest.
DOF_NAMES: tuple[str, ...] = (
    "thumb_flex",
    "thumb_abd",
    "index_flex",
    "middle_flex",
    "wrist_flex",
    "wrist_pron",
)
_N_DOFS = len(DOF_NAMES)

#: The order in which the paper lists the DOFs' movements (not the DOF order of a session).
PAPER_ORDER: tuple[str, ...] = (
    "thumb_flex",
    "index_flex",
    "middle_flex",
    "wrist_flex",
    "wrist_pron",
    "thumb_abd",
)


def _target(**values: float) -> np.ndarray:
    target = np.zeros(_N_DOFS)
    for name, value in values.items():
        target[DOF_NAMES.index(name)] = value
    target.flags.writeable = False
    return target


def movement_label(target: np.ndarray, dof_names: Sequence[str] = DOF_NAMES) -> str:
    """``"thumb_flex- index_flex-"``: the signed DOFs of a (D,) target over ``dof_names``
    (default all six) in their order, the format of :meth:`Session.movements`."""
    parts = [f"{n}{'+' if v > 0 else '-'}" for n, v in zip(dof_names, target) if v != 0]
    return " ".join(parts) if parts else "rest"


def movement_target(label: str) -> np.ndarray:
    """(D,) target of a label like ``"thumb_flex- index_flex-"`` (each DOF at +-1)."""
    target = np.zeros(_N_DOFS)
    for part in label.split():
        name, sign = part[:-1], part[-1:]
        if name not in DOF_NAMES or sign not in "+-":
            raise ValueError(f"movement {label!r}: {part!r} is not a DOF name followed by + or -")
        if target[DOF_NAMES.index(name)]:
            raise ValueError(f"movement {label!r}: names {name} twice")
        target[DOF_NAMES.index(name)] = 1.0 if sign == "+" else -1.0
    if not target.any():
        raise ValueError(f"movement {label!r}: moves no DOF")
    return target


def _movement_list(targets: Sequence[np.ndarray]) -> tuple[tuple[str, np.ndarray], ...]:
    return tuple((movement_label(t), t) for t in targets)


#: The paper's 13 trained movements (section 2.5.1): (label, read-only (D,) target) pairs.
MOVEMENTS_13: tuple[tuple[str, np.ndarray], ...] = _movement_list(
    [_target(**{name: sign}) for name in PAPER_ORDER for sign in (1.0, -1.0)]
    + [_target(thumb_flex=-1.0, index_flex=-1.0)]
)
#: :data:`MOVEMENTS_13` and the paper's 3 untrained combination movements (section 2.5.2).
MOVEMENTS_16: tuple[tuple[str, np.ndarray], ...] = MOVEMENTS_13 + _movement_list(
    [
        _target(thumb_flex=1.0, index_flex=1.0, middle_flex=1.0),
        _target(thumb_flex=-1.0, index_flex=-1.0, middle_flex=-1.0),
        _target(thumb_flex=1.0, index_flex=1.0),
    ]
)


@dataclasses.dataclass(frozen=True)
class TrainingPhases:
    """The phases of the paper's training session (section 2.5.1): every movement ``trials``
    times in a block, each a ``ramp_s`` minimum-jerk ramp from rest, a ``hold_s`` hold and a
    ``ramp_s`` return ("a 0.7 s flexion/extension away from the resting hand position, a 5-s
    hold-time ..., and then a 0.7-s extension/flexion returning", four repetitions), with
    ``rest_s`` at rest before each trial and after the last (the paper gives no rest; 2 s).

    The one set of defaults of the simulator's sessions, the recording API and the page (which
    reads them from ``GET /api/limits``).
    """

    trials: int = 4
    ramp_s: float = 0.7
    hold_s: float = 5.0
    rest_s: float = 2.0


#: The paper's training-session phases (:class:`TrainingPhases`).
TRAINING = TrainingPhases()
