"""DOF link (docs/design.md, "Output stages"): a DOF's command follows another DOF's (as ring
and little follow middle in the hand itself), after control and the lock; a leader is never
itself linked. The JSON value is the leader's name (None: not linked), its array value the
leader's index (-1). Not tuned: the clinician's."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .registry import Stage, register


def link_command(command: np.ndarray, link: np.ndarray) -> np.ndarray:
    """The command (..., D) with linked DOFs following their leader's (-1: not linked)."""
    out = np.array(command, dtype=np.float64)
    for d in np.flatnonzero(np.asarray(link) >= 0):
        out[..., d] = out[..., int(link[d])]
    return out


def check_links(values: Sequence[str | None], names: Sequence[str]) -> tuple[int, str] | None:
    """(index, message) of the first DOF whose link names itself, an unknown DOF or a DOF
    that is itself linked (no chains); None when every link is fine."""
    for i, (name, link) in enumerate(zip(names, values)):
        if link is None:
            continue
        if link == name:
            return i, "a DOF cannot follow itself"
        if link not in names:
            return i, f"unknown DOF {link!r} (this decoder has {list(names)})"
        if values[list(names).index(link)] is not None:
            return i, (f"{link!r} follows another DOF itself; link to a DOF that is not "
                       "linked")
    return None


def check_link_array(link: np.ndarray) -> None:
    """ValueError unless each is a DOF index (not itself, not a linked DOF) or -1."""
    link = np.asarray(link)
    linked = link >= 0
    if np.any(link >= len(link)) or np.any(link < -1) \
            or np.any(link[linked] == np.flatnonzero(linked)) or np.any(link[link[linked]] >= 0):
        raise ValueError("link: each a DOF index (not itself, not a linked DOF) or -1")


STAGE = register(Stage(
    name="link", label="DOF link", where="command", kind="dof",
    description="the DOF whose command this one follows; null: none",
    default=None, nullable=True, heading="link", batch=link_command, check_set=check_links,
    validate=check_link_array,
))
