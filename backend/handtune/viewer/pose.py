"""The hand's pose as a pure function of the six DOF values, and its forward kinematics.

``pose(dof_values)`` maps decoder outputs/commands (each in [-1, 1]) to joint angles;
``forward_kinematics(pose)`` turns joint angles into each node's transform (quaternion and
position), relative to its parent (what a viser scene graph of nested frames needs) or to the
hand's root frame. Quaternions are Hamilton, scalar first (``wxyz``), like viser's. Frames,
sizes and node names: :mod:`handtune.viewer.skeleton`. Imports only numpy.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from handtune.session import DOF_NAMES
from handtune.viewer.skeleton import JOINTS, NODES

JOINT_NAMES: tuple[str, ...] = tuple(j.name for j in JOINTS)
_DOF_INDEX = {name: i for i, name in enumerate(DOF_NAMES)}
_JOINT_DOF = np.array([_DOF_INDEX[j.dof] for j in JOINTS], dtype=np.intp)  # type: ignore[index]
_RANGES = np.radians(np.array([j.range_deg for j in JOINTS], dtype=float))  # (J, 3)
_LO, _MID, _HI = _RANGES[:, 0], _RANGES[:, 1], _RANGES[:, 2]
_AXES = np.array([j.axis for j in JOINTS], dtype=float)  # (J, 3)
_REST_WXYZ = np.array([j.rest_wxyz for j in JOINTS], dtype=float)  # (J, 4)
_JOINT_INDEX = {name: i for i, name in enumerate(JOINT_NAMES)}


def dof_list(dof_values: Any) -> list[float]:
    """Normalise DOF values to 6 floats in :data:`DOF_NAMES` order (plain Python).

    Args:
        dof_values: a mapping DOF name -> value, or a 1-D sequence/array of at most 6 values
            taken as the first DOFs of :data:`DOF_NAMES`. Missing DOFs are 0 (rest).

    Returns:
        6 floats: non-finite values (NaN, ±inf: a fault, not a command) replaced by 0, the
        rest clipped to [-1, 1].

    Raises:
        ValueError: an unknown DOF name, more than 6 values, not 1-D, or not numbers.
    """
    out = [0.0] * len(DOF_NAMES)
    if isinstance(dof_values, Mapping):
        for name, value in dof_values.items():
            index = _DOF_INDEX.get(name)
            if index is None:
                raise ValueError(f"pose: unknown DOF {name!r} (expected one of {DOF_NAMES})")
            out[index] = _as_float(value, name)
    else:
        if isinstance(dof_values, (str, bytes)) or getattr(dof_values, "ndim", 1) != 1:
            raise ValueError(f"pose: expected a 1-D sequence of DOF values, got {dof_values!r}")
        try:
            values = [float(x) for x in dof_values]
        except (TypeError, ValueError) as exc:
            raise ValueError(f"pose: DOF values must be numbers, got {dof_values!r}") from exc
        if len(values) > len(DOF_NAMES):
            raise ValueError(
                f"pose: expected at most {len(DOF_NAMES)} DOF values ({', '.join(DOF_NAMES)}), "
                f"got {len(values)}"
            )
        out[: len(values)] = values
    # NaN fails both comparisons, so it lands on the else branch too: -> 0.
    return [min(1.0, max(-1.0, x)) if -math.inf < x < math.inf else 0.0 for x in out]


def dof_vector(dof_values: Any) -> np.ndarray:
    """:func:`dof_list` as a (6,) float array."""
    return np.array(dof_list(dof_values))


def _as_float(value: Any, name: str) -> float:
    try:
        return float(value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"pose: DOF {name!r} must be a number, got {value!r}") from exc


def joint_angles(dof_values: Any) -> np.ndarray:
    """The joint angles of :func:`pose` as a (J,) array in :data:`JOINT_NAMES` order (radians).

    The allocation-light form for the 30 Hz viewer; :func:`pose` is the same numbers by name.
    """
    v = dof_vector(dof_values)[_JOINT_DOF]
    return np.where(v >= 0.0, _MID + v * (_HI - _MID), _MID + v * (_MID - _LO))


def pose(dof_values: Any) -> dict[str, float]:
    """Joint angles of the virtual hand for six DOF values (a pure function).

    Args:
        dof_values: values in [-1, 1] for :data:`DOF_NAMES` = (thumb_flex, thumb_abd,
            index_flex, middle_flex, wrist_flex, wrist_pron): a mapping name -> value or a
            1-D array-like of at most 6 values in that order. Missing DOFs are 0 (rest),
            non-finite values are 0, the rest are clipped to [-1, 1] (see :func:`dof_vector`).
            +1 is flexion / abduction / pronation, -1 extension / adduction / supination.

    Returns:
        joint name -> angle in radians about the joint's axis, for the 18 joints below, in
        this order. Each angle is piecewise linear in its DOF value v: with the angles a₋, a₀,
        a₊ at v = -1, 0, +1, angle = a₀ + v·(a₊ - a₀) for v ≥ 0 and a₀ + v·(a₀ - a₋) for
        v < 0. Ring and little follow middle_flex. Axes are in the joint's own frame
        (hand model frame at rest: +x distal, +y palmar, +z radial; see
        :mod:`handtune.viewer.skeleton`); a positive angle is the anatomical positive.

    Joint ranges (degrees):

    ====================================  ====  ===========  ====  ===  ===
    joint                                 axis  DOF            -1    0   +1
    ====================================  ====  ===========  ====  ===  ===
    wrist_pron                            -x    wrist_pron    -90    0   90
    wrist_flex                            +z    wrist_flex    -60    0   70
    index_mcp                             +z    index_flex    -25   10   85
    index_pip                             +z    index_flex      0   15  100
    index_dip                             +z    index_flex      0   10   70
    middle_mcp, ring_mcp, little_mcp      +z    middle_flex   -25   10   85
    middle_pip, ring_pip, little_pip      +z    middle_flex     0   15  100
    middle_dip, ring_dip, little_dip      +z    middle_flex     0   10   70
    thumb_cmc_abd                         +z    thumb_abd       0   25   60
    thumb_cmc_flex                        +y    thumb_flex    -20    0   30
    thumb_mcp                             +y    thumb_flex    -10   10   55
    thumb_ip                              +y    thumb_flex    -20   10   75
    ====================================  ====  ===========  ====  ===  ===

    wrist_pron rotates the forearm about its long axis at the elbow (+90°: palm down);
    thumb_cmc_abd lifts the thumb out of the palm plane (0° at -1: in the palm plane);
    thumb flexion sweeps the thumb across the palm towards the little finger.

    Example: ``pose({"index_flex": 0.5})["index_pip"] == radians(15 + 0.5 * 85)``.
    """
    return dict(zip(JOINT_NAMES, joint_angles(dof_values).tolist()))


# --- quaternions (Hamilton, wxyz; same convention as viser.transforms.SO3) ---------------


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a ⊗ b of (..., 4) wxyz quaternions (rotation b, then a)."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quat_from_axis_angle(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """(..., 4) unit quaternions for rotations by ``angle`` (...) radians about unit ``axis``
    (..., 3)."""
    half = 0.5 * np.asarray(angle, dtype=float)
    return np.concatenate(
        [np.cos(half)[..., None], np.sin(half)[..., None] * np.asarray(axis, dtype=float)],
        axis=-1,
    )


def quat_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate (..., 3) vectors ``v`` by (..., 4) unit quaternions ``q``."""
    q, v = np.asarray(q, dtype=float), np.asarray(v, dtype=float)
    w, u = q[..., :1], q[..., 1:]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def joint_quaternions(angles: np.ndarray) -> np.ndarray:
    """(J, 4) local rotation of each joint frame for (J,) joint angles (:data:`JOINT_NAMES`
    order): ``rest_wxyz ⊗ q(axis, angle)``."""
    return quat_multiply(_REST_WXYZ, quat_from_axis_angle(_AXES, angles))


# Per-joint constants as Python floats for joint_rotations (plain-Python per-tick path).
_FAST = [
    (int(d), float(lo), float(mid), float(hi), tuple(float(a) for a in axis))
    for d, lo, mid, hi, axis in zip(_JOINT_DOF, _LO, _MID, _HI, _AXES)
]
if np.any(_REST_WXYZ != (1.0, 0.0, 0.0, 0.0)):
    raise AssertionError("pose: joint_rotations assumes joints have no rest rotation")


def joint_rotations(dof_values: Any) -> list[tuple[float, float, float, float]]:
    """Local wxyz of every joint frame (:data:`JOINT_NAMES` order) for DOF values.

    The same numbers as ``joint_quaternions(joint_angles(dof_values))`` computed in plain
    Python: for 18 joints numpy's per-call overhead would dominate the 30 Hz viewer update.
    """
    v = dof_list(dof_values)
    out = []
    for dof, lo, mid, hi, (ax, ay, az) in _FAST:
        x = v[dof]
        half = 0.5 * (mid + x * (hi - mid) if x >= 0.0 else mid + x * (mid - lo))
        s = math.sin(half)
        out.append((math.cos(half), s * ax, s * ay, s * az))
    return out


def forward_kinematics(
    joint_pose: Mapping[str, float] | None = None, *, world: bool = False
) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Transform of every skeleton node for given joint angles.

    Args:
        joint_pose: joint name -> angle (radians), as returned by :func:`pose`; None is the
            rest pose (every DOF 0). Joints it leaves out are at their rest angle.
        world: False: each node relative to its parent (``p_parent = R p_local + t``; viser's
            ``wxyz``/``position`` of a nested frame). True: relative to the hand's root frame.

    Returns:
        node name -> (wxyz (4,), position (3,) in metres), for every node of
        :data:`handtune.viewer.skeleton.NODES` (joints, fixed frames and fingertips), parents
        before children.

    Raises:
        ValueError: an unknown joint name.
    """
    angles = _MID.copy()
    for name, angle in (joint_pose or {}).items():
        index = _JOINT_INDEX.get(name)
        if index is None:
            raise ValueError(f"forward_kinematics: unknown joint {name!r} ({JOINT_NAMES})")
        angles[index] = float(angle)
    joint_q = joint_quaternions(angles)
    out: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for node in NODES:
        index = _JOINT_INDEX.get(node.name)
        q = joint_q[index] if index is not None else np.array(node.rest_wxyz, dtype=float)
        t = np.array(node.offset, dtype=float)
        if world and node.parent is not None:
            parent_q, parent_t = out[node.parent]
            q, t = quat_multiply(parent_q, q), parent_t + quat_rotate(parent_q, t)
        out[node.name] = (q, t)
    return out


def rest_angle(joint: str) -> float:
    """Angle (radians) of ``joint`` at rest (all DOFs 0)."""
    return float(_MID[_JOINT_INDEX[joint]])


__all__ = [
    "JOINT_NAMES",
    "dof_list",
    "dof_vector",
    "forward_kinematics",
    "joint_angles",
    "joint_quaternions",
    "joint_rotations",
    "pose",
    "quat_from_axis_angle",
    "quat_multiply",
    "quat_rotate",
    "rest_angle",
]
