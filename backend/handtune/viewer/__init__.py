"""The viser 3D virtual hand.

``pose`` / ``forward_kinematics`` (pure numpy geometry, :mod:`.pose`, :mod:`.skeleton`) and the
viser adapter ``HandView`` (:mod:`.hand`), ``FeedbackSpheres`` (:mod:`.feedback`) and the
``Viewer`` facade (:mod:`.server`). The adapter is
imported on first use, so the geometry works without loading viser.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from handtune.viewer.pose import JOINT_NAMES, dof_vector, forward_kinematics, pose

if TYPE_CHECKING:
    from handtune.viewer.feedback import FeedbackSpheres
    from handtune.viewer.hand import HandView
    from handtune.viewer.server import Viewer

_LAZY = {"FeedbackSpheres": "feedback", "HandView": "hand", "Viewer": "server"}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(f"handtune.viewer.{_LAZY[name]}"), name)
    raise AttributeError(f"module 'handtune.viewer' has no attribute {name!r}")


__all__ = ["JOINT_NAMES", "FeedbackSpheres", "HandView", "Viewer", "dof_vector",
           "forward_kinematics", "pose"]
