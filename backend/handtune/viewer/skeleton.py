"""The procedural hand's skeleton: nodes, joint ranges, segment lengths and shapes (pure data).

A right hand and forearm of adult size (wrist to middle fingertip 0.19 m, forearm 0.24 m),
described in the **hand model frame**, which is the frame of a :class:`~handtune.viewer.hand.
HandView`'s root node:

* origin at the centre of the wrist,
* ``+x`` distal, along the forearm towards the fingers,
* ``+y`` palmar (the palm normal) at rest,
* ``+z`` radial (towards the thumb) at rest; with ``+z`` up this is the neutral, thumb-up
  forearm position, palm facing ``+y``.

Every node is a coordinate frame whose transform relative to its parent is
``(offset, rest_wxyz ⊗ q(axis, angle))``: a fixed translation ``offset`` (metres, in the
parent's frame), a fixed rotation ``rest_wxyz`` and, for a joint, a rotation by ``angle`` about
``axis`` (a unit vector in the node's own frame after ``rest_wxyz``). Each axis is chosen so
that a positive angle is the anatomical positive direction of its DOF: flexion, abduction,
pronation. Finger and wrist flexion turn ``+x`` towards ``+y`` (rotation about ``+z``).

Sources for the sizes and ranges: typical adult anthropometry (phalanx lengths in roughly
the Fibonacci-like 1 : 0.6 : 0.5 proportion) and active ranges of motion, rounded; the
angles at 0 are a relaxed, slightly flexed hand. The ranges are documented, with the
interpolation rule, in :func:`handtune.viewer.pose.pose`.
"""

from __future__ import annotations

import dataclasses
import math

from handtune.session import DOF_NAMES

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]

IDENTITY: Quat = (1.0, 0.0, 0.0, 0.0)
# Rotation taking +z to +x (a quarter turn about +y): viser's cylinders lie along their local z.
Z_TO_X: Quat = (math.cos(math.pi / 4), 0.0, math.sin(math.pi / 4), 0.0)


@dataclasses.dataclass(frozen=True)
class Node:
    """One frame of the skeleton.

    Attributes:
        name: unique node name (a path segment in the viser scene graph).
        parent: parent node name, or None for a child of the hand's root frame.
        offset: (3,) translation in the parent's frame, metres.
        rest_wxyz: fixed rotation in the parent's frame (unit quaternion, w first).
        axis: joint axis (3,) in this node's frame, or None for a fixed node.
        dof: name of the DOF (from :data:`DOF_NAMES`) driving the joint, or None.
        range_deg: joint angle in degrees at DOF value -1, 0 and +1 (piecewise linear).
    """

    name: str
    parent: str | None
    offset: Vec3
    rest_wxyz: Quat = IDENTITY
    axis: Vec3 | None = None
    dof: str | None = None
    range_deg: tuple[float, float, float] | None = None

    @property
    def is_joint(self) -> bool:
        return self.axis is not None


@dataclasses.dataclass(frozen=True)
class Shape:
    """A primitive rigidly attached to a node (what the viewer draws).

    Attributes:
        name: unique shape name (the scene node is ``<node path>/<name>``).
        node: the node it is attached to.
        kind: "cylinder" (along its local z), "sphere" or "box".
        position: (3,) centre in the node's frame, metres.
        wxyz: orientation in the node's frame.
        size: cylinder (radius, length); sphere (radius,); box (dx, dy, dz), metres.
        scale: per-axis scale in the shape's own frame (ellipsoids, flattened cylinders).
    """

    name: str
    node: str
    kind: str
    position: Vec3
    size: tuple[float, ...]
    wxyz: Quat = IDENTITY
    scale: Vec3 = (1.0, 1.0, 1.0)


FOREARM_LENGTH = 0.24  # elbow to wrist centre
PALM_SIZE: Vec3 = (0.090, 0.026, 0.076)  # length (x), thickness (y), width (z)
PALM_CENTER: Vec3 = (0.046, 0.0, 0.0)

# Finger name -> (DOF, MCP position in the wrist_flex frame, phalanx lengths, radius).
# Ring and little follow middle_flex (docs/design.md, "The six DOFs and their signs").
FINGERS: dict[str, tuple[str, Vec3, Vec3, float]] = {
    "index": ("index_flex", (0.088, 0.0, 0.0285), (0.040, 0.024, 0.020), 0.0085),
    "middle": ("middle_flex", (0.092, 0.0, 0.0095), (0.045, 0.028, 0.021), 0.0090),
    "ring": ("middle_flex", (0.088, 0.0, -0.0095), (0.042, 0.027, 0.021), 0.0082),
    "little": ("middle_flex", (0.079, 0.0, -0.0285), (0.033, 0.019, 0.018), 0.0072),
}
FINGER_RANGES_DEG: dict[str, tuple[float, float, float]] = {
    "mcp": (-25.0, 10.0, 85.0),
    "pip": (0.0, 15.0, 100.0),
    "dip": (0.0, 10.0, 70.0),
}

THUMB_BASE: Vec3 = (0.012, 0.008, 0.026)  # carpometacarpal joint, wrist_flex frame
THUMB_SPLAY_DEG = 40.0  # the metacarpal points 40 deg radial of +x, in the palm plane
THUMB_LENGTHS: Vec3 = (0.042, 0.031, 0.025)  # metacarpal, proximal, distal
THUMB_RADIUS = 0.0105
TAPER: Vec3 = (1.0, 0.9, 0.8)  # radius factor of the proximal, middle, distal segment

_X: Vec3 = (1.0, 0.0, 0.0)
_Y: Vec3 = (0.0, 1.0, 0.0)
_Z: Vec3 = (0.0, 0.0, 1.0)


def _about_y(deg: float) -> Quat:
    half = math.radians(deg) / 2.0
    return (math.cos(half), 0.0, math.sin(half), 0.0)


def _build_nodes() -> tuple[Node, ...]:
    nodes = [
        # Pronation turns the palm normal +y towards -z (palm down): a positive angle about -x.
        Node("wrist_pron", None, (-FOREARM_LENGTH, 0.0, 0.0), axis=(-1.0, 0.0, 0.0),
             dof="wrist_pron", range_deg=(-90.0, 0.0, 90.0)),
        Node("wrist_flex", "wrist_pron", (FOREARM_LENGTH, 0.0, 0.0), axis=_Z,
             dof="wrist_flex", range_deg=(-60.0, 0.0, 70.0)),
    ]
    for finger, (dof, mcp, lengths, _radius) in FINGERS.items():
        parent, offset = "wrist_flex", mcp
        for joint, length in zip(("mcp", "pip", "dip"), lengths):
            name = f"{finger}_{joint}"
            nodes.append(Node(name, parent, offset, axis=_Z, dof=dof,
                              range_deg=FINGER_RANGES_DEG[joint]))
            parent, offset = name, (length, 0.0, 0.0)
        nodes.append(Node(f"{finger}_tip", parent, offset))
    # Thumb: a fixed base frame splays the chain radially in the palm plane (its +x along the
    # metacarpal, +y still palmar); abduction (about +z) lifts it palmar, out of the palm
    # plane; flexion (about +y) sweeps it distal-ulnar, across the palm.
    m, p, d = THUMB_LENGTHS
    nodes += [
        Node("thumb_base", "wrist_flex", THUMB_BASE, rest_wxyz=_about_y(-THUMB_SPLAY_DEG)),
        Node("thumb_cmc_abd", "thumb_base", (0.0, 0.0, 0.0), axis=_Z, dof="thumb_abd",
             range_deg=(0.0, 25.0, 60.0)),
        Node("thumb_cmc_flex", "thumb_cmc_abd", (0.0, 0.0, 0.0), axis=_Y, dof="thumb_flex",
             range_deg=(-20.0, 0.0, 30.0)),
        Node("thumb_mcp", "thumb_cmc_flex", (m, 0.0, 0.0), axis=_Y, dof="thumb_flex",
             range_deg=(-10.0, 10.0, 55.0)),
        Node("thumb_ip", "thumb_mcp", (p, 0.0, 0.0), axis=_Y, dof="thumb_flex",
             range_deg=(-20.0, 10.0, 75.0)),
        Node("thumb_tip", "thumb_ip", (d, 0.0, 0.0)),
    ]
    return tuple(nodes)


def _build_shapes() -> tuple[Shape, ...]:
    shapes = [
        # Elliptical forearm (wider radial-ulnar than palmar-dorsal) so pronation is visible.
        Shape("forearm", "wrist_pron", "cylinder", (FOREARM_LENGTH / 2, 0.0, 0.0),
              (0.030, FOREARM_LENGTH), wxyz=Z_TO_X, scale=(1.0, 0.7, 1.0)),
        Shape("wrist", "wrist_flex", "sphere", (0.0, 0.0, 0.0), (0.029,),
              scale=(0.9, 0.7, 1.0)),
        # An elliptical slab: a cylinder along x flattened palmar-dorsally.
        Shape("palm", "wrist_flex", "cylinder", PALM_CENTER, (PALM_SIZE[2] / 2, PALM_SIZE[0]),
              wxyz=Z_TO_X, scale=(1.0, PALM_SIZE[1] / PALM_SIZE[2], 1.0)),
    ]
    chains = {f: (("mcp", "pip", "dip"), lengths, radius)
              for f, (_dof, _mcp, lengths, radius) in FINGERS.items()}
    chains["thumb"] = (("cmc_flex", "mcp", "ip"), THUMB_LENGTHS, THUMB_RADIUS)
    for digit, (joints, lengths, radius) in chains.items():
        for joint, length, taper in zip(joints, lengths, TAPER):
            node, r = f"{digit}_{joint}", radius * taper
            shapes.append(Shape("knuckle", node, "sphere", (0.0, 0.0, 0.0), (r,)))
            shapes.append(Shape("bone", node, "cylinder", (length / 2, 0.0, 0.0),
                                (r, length), wxyz=Z_TO_X))
        shapes.append(Shape("pad", f"{digit}_tip", "sphere", (0.0, 0.0, 0.0),
                            (radius * TAPER[-1],)))
    return tuple(shapes)


NODES: tuple[Node, ...] = _build_nodes()
"""Every frame of the hand, parents before children."""

SHAPES: tuple[Shape, ...] = _build_shapes()
"""The primitives drawn for the hand, each attached to one node."""

JOINTS: tuple[Node, ...] = tuple(n for n in NODES if n.is_joint)
"""The 18 joints, in :data:`NODES` order; :func:`~handtune.viewer.pose.pose` keys."""

TIPS: tuple[str, ...] = tuple(n.name for n in NODES if n.name.endswith("_tip"))

# DOF -> (node, offset in its frame): where that DOF's feedback sphere sits, near the joint(s)
# it moves and just clear of the hand's surface (paper Fig. 2: a sphere "on each DOF").
FEEDBACK_ANCHORS: dict[str, tuple[str, Vec3]] = {
    "thumb_flex": ("thumb_tip", (0.014, 0.0, 0.0)),
    "thumb_abd": ("thumb_cmc_flex", (0.021, 0.0, 0.021)),
    "index_flex": ("index_tip", (0.014, 0.0, 0.0)),
    "middle_flex": ("middle_tip", (0.014, 0.0, 0.0)),
    "wrist_flex": ("wrist_flex", (0.0, 0.034, 0.0)),
    "wrist_pron": ("wrist_pron", (0.16, 0.0, 0.040)),
}


def node_paths() -> dict[str, str]:
    """Node name -> its path below the hand's root, e.g. ``"wrist_pron/wrist_flex/index_mcp"``."""
    parent_of = {n.name: n.parent for n in NODES}
    paths: dict[str, str] = {}
    for node in NODES:
        parent = parent_of[node.name]
        paths[node.name] = node.name if parent is None else f"{paths[parent]}/{node.name}"
    return paths


def _check() -> None:
    """Import-time consistency check of the tables above (cheap; catches editing slips)."""
    names = [n.name for n in NODES]
    if len(set(names)) != len(names):
        raise AssertionError(f"skeleton: duplicate node names in {names}")
    seen: set[str] = set()
    for node in NODES:
        if node.parent is not None and node.parent not in seen:
            raise AssertionError(f"skeleton: {node.name!r} comes before its parent")
        seen.add(node.name)
        if node.is_joint:
            if node.dof not in DOF_NAMES or node.range_deg is None:
                raise AssertionError(f"skeleton: joint {node.name!r} needs a DOF and range")
            lo, mid, hi = node.range_deg
            if not lo <= mid <= hi:
                raise AssertionError(f"skeleton: {node.name!r} range not monotonic")
    for dof in DOF_NAMES:
        if not any(j.dof == dof for j in JOINTS) or dof not in FEEDBACK_ANCHORS:
            raise AssertionError(f"skeleton: DOF {dof!r} drives no joint or has no anchor")
    for shape in SHAPES:
        if shape.node not in seen:
            raise AssertionError(f"skeleton: shape on unknown node {shape.node!r}")


_check()
