"""Per-DOF feedback spheres: green inside the target window, red outside (paper Fig. 2)."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import viser

from handtune.evaluate.metrics import HOLD_WINDOW
from handtune.session import DOF_NAMES
from handtune.viewer.hand import HandView
from handtune.viewer.skeleton import FEEDBACK_ANCHORS

GREEN = (40, 190, 80)
RED = (225, 45, 45)
GREY = (160, 160, 160)
STATES = ("grey", "green", "red")
_COLORS = (GREY, GREEN, RED)  # indexed like STATES
_GREY, _GREEN, _RED = 0, 1, 2
# Float slack so a difference equal to the window as written (|0.55 - 0.5| <= 0.05) is inside.
_WINDOW_EPS = 1e-9


def aligned(values: Any, dof_names: Sequence[str], what: str) -> list[float]:
    """``values`` as floats in ``dof_names`` order: a sequence of exactly that length, or a
    mapping name -> value (missing names 0). Nothing is clipped or replaced.

    Raises:
        ValueError: wrong length, not 1-D, an unknown name, or not numbers.
    """
    if isinstance(values, Mapping):
        unknown = set(values) - set(dof_names)
        if unknown:
            raise ValueError(f"{what}: unknown DOF(s) {sorted(unknown)} (have {tuple(dof_names)})")
        return [float(values.get(name, 0.0)) for name in dof_names]
    if isinstance(values, (str, bytes)) or getattr(values, "ndim", 1) != 1:
        raise ValueError(f"{what}: expected a 1-D sequence, got {values!r}")
    try:
        out = [float(x) for x in values]
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{what}: values must be numbers, got {values!r}") from exc
    if len(out) != len(dof_names):
        raise ValueError(
            f"{what}: expected {len(dof_names)} values for {tuple(dof_names)}, got {len(out)}"
        )
    return out


def feedback_states(command: Sequence[float], target: Sequence[float] | None,
                    window: float) -> list[int]:
    """Per DOF: 1 (green) if |command - target| <= window, 2 (red) if not, 0 (grey) without a
    target (``target`` None, or that entry NaN). Both are read as the hands show them: a
    non-finite command is 0 and both are clipped to [-1, 1]. Indices into :data:`STATES`."""
    if target is None:
        return [_GREY] * len(command)
    out = []
    for c, t in zip(command, target):
        if math.isnan(t):  # no target for this DOF
            out.append(_GREY)
            continue
        c = min(1.0, max(-1.0, c)) if -math.inf < c < math.inf else 0.0
        t = min(1.0, max(-1.0, t))
        out.append(_GREEN if abs(c - t) <= window + _WINDOW_EPS else _RED)
    return out


class FeedbackSpheres:
    """One sphere per DOF, coloured by :func:`feedback_states`.

    Args:
        server: the viser server.
        dof_names: the DOFs shown (from :data:`DOF_NAMES`), in the order ``update``'s
            sequences use.
        hand: with a hand, each sphere rides on it near the joint its DOF moves
            (:data:`~handtune.viewer.skeleton.FEEDBACK_ANCHORS`); without, the spheres
            stand in a labelled row above the origin under ``name``.
        radius: sphere radius in metres.
    """

    def __init__(
        self,
        server: viser.ViserServer,
        dof_names: Sequence[str] = DOF_NAMES,
        *,
        hand: HandView | None = None,
        name: str = "/feedback",
        radius: float = 0.007,
    ) -> None:
        unknown = [d for d in dof_names if d not in DOF_NAMES]
        if unknown:
            raise ValueError(f"FeedbackSpheres: unknown DOF(s) {unknown} (known {DOF_NAMES})")
        self.dof_names = tuple(dof_names)
        self._handles: list[viser.IcosphereHandle] = []
        for i, dof in enumerate(self.dof_names):
            if hand is not None:
                node, offset = FEEDBACK_ANCHORS[dof]
                path, position = f"{hand.node_path(node)}/feedback_{dof}", offset
            else:
                path, position = f"{name}/{dof}", (0.03 * i, 0.0, 0.16)
                server.scene.add_label(f"{path}/label", dof, position=(0.0, 0.0, 0.015))
            self._handles.append(server.scene.add_icosphere(
                path, radius=radius, color=GREY, subdivisions=2, position=position,
                cast_shadow=False, receive_shadow=False,
            ))
        self._state = [_GREY] * len(self.dof_names)

    @property
    def states(self) -> dict[str, str]:
        """DOF -> "grey" | "green" | "red", as last shown."""
        return {d: STATES[s] for d, s in zip(self.dof_names, self._state)}

    def pending(self, command: Any, target: Any = None,
                window: float = HOLD_WINDOW) -> list[tuple[int, int]]:
        """(sphere index, new state) for each sphere whose colour would change; see
        :meth:`update`. Pass it to :meth:`apply`."""
        if target is None:
            if not any(self._state):  # all grey already
                return []
            states = [_GREY] * len(self._state)
        else:
            c = aligned(command, self.dof_names, "FeedbackSpheres command")
            t = aligned(target, self.dof_names, "FeedbackSpheres target")
            states = feedback_states(c, t, window)
        return [(i, s) for i, s in enumerate(states) if s != self._state[i]]

    def apply(self, changes: list[tuple[int, int]]) -> None:
        """Send what :meth:`pending` found."""
        for i, state in changes:
            self._handles[i].color = _COLORS[state]
            self._state[i] = state

    def update(self, command: Any, target: Any = None, window: float = HOLD_WINDOW) -> None:
        """Colour the spheres for ``command`` against ``target`` (each (D,) in
        :attr:`dof_names` order or name -> value; ``target`` None: all grey). Only changed
        colours are sent."""
        self.apply(self.pending(command, target, window))
