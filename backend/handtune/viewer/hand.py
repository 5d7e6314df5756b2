"""viser adapter for one articulated hand: the scene graph and its per-tick update.

Thin by design: every rotation comes from :mod:`handtune.viewer.pose`, every size from
:mod:`handtune.viewer.skeleton`. Each skeleton node is a viser frame nested in its parent
(``/hand/wrist_pron/wrist_flex/index_mcp/...``) whose ``position`` is fixed at creation; an
update only sets joint frames' ``wxyz``, and only for the joints that moved.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import viser

from handtune.viewer.pose import JOINT_NAMES, dof_list, forward_kinematics, joint_rotations
from handtune.viewer.private import orientation_sender
from handtune.viewer.skeleton import NODES, SHAPES, Shape, node_paths

SKIN = (226, 186, 156)
TARGET_BLUE = (90, 150, 235)

# viser's pose setters skip a value np.allclose() to the current one (rtol 1e-5, atol 1e-8:
# viser/_scene_handles.py, _set_pose_vector). HandView applies the same test itself, so a
# frame is touched only when viser would send, and `_sent` mirrors what clients hold.
_RTOL, _ATOL = 1e-5, 1e-8

Wxyz = tuple[float, float, float, float]
Pending = tuple[list[float], list[tuple[int, Wxyz]]]


class HandView:
    """One articulated hand in a viser scene.

    Args:
        server: the viser server (or a client handle: anything with ``.scene``).
        name: scene path of the hand's root frame (the hand model frame of
            :mod:`handtune.viewer.skeleton`, origin at the wrist).
        color: RGB of every segment.
        opacity: 1 for opaque; below 1 translucent (e.g. 0.3 for a target hand).
        position, wxyz: the root frame's pose in the world.
    """

    def __init__(
        self,
        server: viser.ViserServer,
        *,
        name: str = "/hand",
        color: tuple[int, int, int] = SKIN,
        opacity: float = 1.0,
        position: tuple[float, float, float] = (0.0, 0.0, 0.0),
        wxyz: Wxyz = (1.0, 0.0, 0.0, 0.0),
    ) -> None:
        if not 0.0 < opacity <= 1.0:
            raise ValueError(f"HandView: opacity must be in (0, 1], got {opacity}")
        scene = server.scene
        self.name = name
        self._root = scene.add_frame(name, show_axes=False, position=position, wxyz=wxyz)
        self._paths = {node: f"{name}/{path}" for node, path in node_paths().items()}
        rest = forward_kinematics(None)
        frames = {
            node.name: scene.add_frame(
                self._paths[node.name], show_axes=False, wxyz=rest[node.name][0],
                position=rest[node.name][1],
            )
            for node in NODES
        }
        translucent = opacity < 1.0
        for shape in SHAPES:
            _add_shape(scene, f"{self._paths[shape.node]}/{shape.name}", shape, color,
                       opacity=opacity if translucent else None, shadows=not translucent)
        self._send = [orientation_sender(frames[joint]) for joint in JOINT_NAMES]
        self._sent: list[Wxyz] = [tuple(rest[joint][0].tolist()) for joint in JOINT_NAMES]
        self._values = dof_list(())  # the DOF values last applied: rest
        self._visible = True

    def node_path(self, node: str) -> str:
        """Scene path of a skeleton node's frame, e.g. ``/hand/wrist_pron/wrist_flex``."""
        return self._paths[node]

    @property
    def visible(self) -> bool:
        return self._visible

    @visible.setter
    def visible(self, visible: bool) -> None:
        if visible != self._visible:  # skip viser's handle machinery on the common no-op
            self._root.visible = visible
            self._visible = visible

    @property
    def joint_wxyz(self) -> dict[str, np.ndarray]:
        """joint -> (4,) orientation last sent for it (what connected clients show)."""
        return {joint: np.array(q) for joint, q in zip(JOINT_NAMES, self._sent)}

    def pending(self, dof_values: Any) -> Pending:
        """What :meth:`update` would send for ``dof_values``, without sending it: the
        normalised DOF values and (joint index, wxyz) for every joint whose rotation moved
        beyond viser's np.allclose tolerance. Pass it to :meth:`apply`."""
        values = dof_list(dof_values)
        if values == self._values:  # same DOFs, same rotations: nothing to send
            return values, []
        changes = []
        sent = self._sent
        for i, q in enumerate(joint_rotations(values)):
            w, x, y, z = q
            w0, x0, y0, z0 = sent[i]
            if not (
                abs(w - w0) <= _ATOL + _RTOL * abs(w0)
                and abs(x - x0) <= _ATOL + _RTOL * abs(x0)
                and abs(y - y0) <= _ATOL + _RTOL * abs(y0)
                and abs(z - z0) <= _ATOL + _RTOL * abs(z0)
            ):
                changes.append((i, q))
        return values, changes

    def apply(self, pending: Pending) -> None:
        """Send what :meth:`pending` found (call inside ``server.atomic()`` to group it)."""
        values, changes = pending
        for i, q in changes:
            self._send[i](q)
            self._sent[i] = q
        self._values = values

    def update(self, dof_values: Any) -> int:
        """Pose the hand for DOF values (anything :func:`~handtune.viewer.pose.pose` takes).

        Sets the orientation of each joint frame whose rotation changed; the others send
        nothing. Returns how many were set.
        """
        pending = self.pending(dof_values)
        self.apply(pending)
        return len(pending[1])


def _add_shape(
    scene: viser.SceneApi,
    path: str,
    shape: Shape,
    color: tuple[int, int, int],
    *,
    opacity: float | None,
    shadows: bool,
) -> None:
    common: dict[str, Any] = {
        "color": color, "opacity": opacity, "position": shape.position, "wxyz": shape.wxyz,
        "scale": shape.scale, "cast_shadow": shadows, "receive_shadow": shadows,
    }
    if shape.kind == "cylinder":
        radius, length = shape.size
        scene.add_cylinder(path, radius=radius, height=length, radial_segments=20, **common)
    elif shape.kind == "sphere":
        scene.add_icosphere(path, radius=shape.size[0], subdivisions=2, **common)
    elif shape.kind == "box":
        scene.add_box(path, dimensions=shape.size, flat_shading=False, **common)
    else:
        raise ValueError(f"HandView: shape {shape.name!r} has unknown kind {shape.kind!r}")
