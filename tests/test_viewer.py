"""The viser hand: pose() against hand-computed angles, forward kinematics by its geometric
properties, and the viewer as a browser sees it (viser's own WebSocket protocol)."""

from __future__ import annotations

import errno
import math
import re
import threading
from collections.abc import Callable

import numpy as np
import pytest

from handtune.session import DOF_NAMES
from handtune.viewer import forward_kinematics, pose
from handtune.viewer.feedback import feedback_states
from handtune.viewer.pose import (
    JOINT_NAMES,
    dof_vector,
    joint_angles,
    joint_quaternions,
    joint_rotations,
    quat_rotate,
)
from handtune.viewer.skeleton import FEEDBACK_ANCHORS, FINGERS, JOINTS, NODES, THUMB_LENGTHS

rad = math.radians
REST = pose(np.zeros(6))


def _dofs(**values: float) -> np.ndarray:
    return np.array([values.get(name, 0.0) for name in DOF_NAMES])


def _changed(p: dict[str, float]) -> set[str]:
    return {j for j in JOINT_NAMES if abs(p[j] - REST[j]) > 1e-12}


# --- pose ----------------------------------------------------------------------------------


def test_rest_pose_is_a_relaxed_hand():
    expected_deg = {"wrist_pron": 0, "wrist_flex": 0, "thumb_cmc_abd": 25, "thumb_cmc_flex": 0,
                    "thumb_mcp": 10, "thumb_ip": 10}
    for finger in ("index", "middle", "ring", "little"):
        expected_deg |= {f"{finger}_mcp": 10, f"{finger}_pip": 15, f"{finger}_dip": 10}
    assert list(REST) == list(JOINT_NAMES) and len(REST) == 18
    for joint, deg in expected_deg.items():
        assert REST[joint] == pytest.approx(rad(deg), abs=1e-12), joint


@pytest.mark.parametrize(
    "value, mcp, pip, dip",
    [(1.0, 85, 100, 70), (0.5, 47.5, 57.5, 40), (-0.5, -7.5, 7.5, 5), (-1.0, -25, 0, 0)],
)
def test_index_flex_is_piecewise_linear_between_documented_angles(value, mcp, pip, dip):
    # 0.5: halfway from the rest angle to the +1 angle, e.g. MCP 10 + 0.5 * (85 - 10) = 47.5.
    p = pose(_dofs(index_flex=value))
    assert p["index_mcp"] == pytest.approx(rad(mcp), abs=1e-12)
    assert p["index_pip"] == pytest.approx(rad(pip), abs=1e-12)
    assert p["index_dip"] == pytest.approx(rad(dip), abs=1e-12)
    assert _changed(p) == {"index_mcp", "index_pip", "index_dip"}


@pytest.mark.parametrize("value", [-1.0, -0.4, 0.3, 1.0])
def test_ring_and_little_follow_middle(value):
    p = pose({"middle_flex": value})
    for joint in ("mcp", "pip", "dip"):
        assert p[f"ring_{joint}"] == p[f"middle_{joint}"] == p[f"little_{joint}"]
    assert _changed(p) == {f"{f}_{j}" for f in ("middle", "ring", "little")
                           for j in ("mcp", "pip", "dip")}


@pytest.mark.parametrize("value, deg", [(-1.0, 0.0), (-0.3, 17.5), (0.7, 49.5), (1.0, 60.0)])
def test_thumb_abd_moves_only_the_abduction_joint(value, deg):
    p = pose({"thumb_abd": value})
    assert p["thumb_cmc_abd"] == pytest.approx(rad(deg), abs=1e-12)
    assert _changed(p) == {"thumb_cmc_abd"}


def test_thumb_and_wrist_ranges():
    flexed, extended = pose({"thumb_flex": 1.0}), pose({"thumb_flex": -1.0})
    assert [math.degrees(flexed[j]) for j in ("thumb_cmc_flex", "thumb_mcp", "thumb_ip")] == \
        pytest.approx([30, 55, 75])
    assert [math.degrees(extended[j]) for j in ("thumb_cmc_flex", "thumb_mcp", "thumb_ip")] == \
        pytest.approx([-20, -10, -20])
    assert _changed(flexed) == {"thumb_cmc_flex", "thumb_mcp", "thumb_ip"}
    assert math.degrees(pose({"wrist_flex": 1})["wrist_flex"]) == pytest.approx(70)
    assert math.degrees(pose({"wrist_flex": -1})["wrist_flex"]) == pytest.approx(-60)
    assert math.degrees(pose({"wrist_pron": 1})["wrist_pron"]) == pytest.approx(90)
    assert math.degrees(pose({"wrist_pron": -0.5})["wrist_pron"]) == pytest.approx(-45)
    assert _changed(pose({"wrist_pron": 1})) == {"wrist_pron"}


def test_inputs_are_clipped_and_non_finite_is_rest():
    assert pose([2.0, -3.0, 1.5, -1.01, 7.0, -9.0]) == pose([1, -1, 1, -1, 1, -1])
    assert pose([math.nan] * 6) == REST
    assert pose([math.inf, -math.inf, math.nan, 0.2]) == pose([0, 0, 0, 0.2])
    assert pose({"index_flex": math.nan, "wrist_flex": 5.0}) == pose({"wrist_flex": 1.0})
    np.testing.assert_array_equal(dof_vector([math.nan, 2.0]), [0, 1, 0, 0, 0, 0])


def test_fewer_dofs_and_mappings_mean_rest_for_the_missing():
    assert pose([0.3]) == pose({"thumb_flex": 0.3}) == pose([0.3, 0, 0, 0, 0, 0])
    assert pose([]) == pose({}) == REST
    assert pose(np.array([0.1, 0.2, 0.3])) == pose((0.1, 0.2, 0.3))


@pytest.mark.parametrize(
    "bad, message",
    [({"pinky_flex": 1.0}, "pinky_flex"), (np.zeros(7), "at most 6"),
     (np.zeros((2, 6)), "1-D"), (["a"], "numbers"), ({"index_flex": "x"}, "index_flex")],
)
def test_bad_inputs_raise_naming_the_problem(bad, message):
    with pytest.raises(ValueError, match=message):
        pose(bad)


def test_docstring_table_matches_the_skeleton():
    rows = re.findall(r"^\s+([a-z_, ]+?)\s+([+-][xyz])\s+([a-z_]+)\s+(-?\d+)\s+(-?\d+)\s+(-?\d+)$",
                      pose.__doc__, flags=re.MULTILINE)
    documented = {}
    for joints, axis, dof, lo, mid, hi in rows:
        for joint in joints.split(", "):
            documented[joint] = (axis, dof, (float(lo), float(mid), float(hi)))
    assert set(documented) == set(JOINT_NAMES)
    axis_names = {(1, 0, 0): "+x", (-1, 0, 0): "-x", (0, 1, 0): "+y", (0, 0, 1): "+z"}
    for j in JOINTS:
        assert documented[j.name] == (axis_names[tuple(int(a) for a in j.axis)], j.dof,
                                      j.range_deg), j.name


def test_fast_rotations_equal_the_numpy_reference():
    rng = np.random.default_rng(1)
    for v in rng.uniform(-1.2, 1.2, size=(50, 6)):
        fast = np.array(joint_rotations(v))
        np.testing.assert_allclose(fast, joint_quaternions(joint_angles(v)), atol=1e-12)
        local = forward_kinematics(pose(v))
        np.testing.assert_allclose(fast, [local[j][0] for j in JOINT_NAMES], atol=1e-12)


# --- forward kinematics ---------------------------------------------------------------------


def test_quaternions_are_unit_and_match_viser_convention():
    import viser.transforms as tf

    rng = np.random.default_rng(2)
    for v in rng.uniform(-1, 1, size=(20, 6)):
        for world in (False, True):
            for q, _t in forward_kinematics(pose(v), world=world).values():
                assert np.linalg.norm(q) == pytest.approx(1.0, abs=1e-12)
                vec = rng.normal(size=3)
                np.testing.assert_allclose(quat_rotate(q, vec), tf.SO3(q).as_matrix() @ vec,
                                           atol=1e-12)


def _planar_tip(base: tuple[float, float, float], lengths, angles_deg) -> np.ndarray:
    """Fingertip of a planar chain flexing about +z from +x towards +y (by hand)."""
    x, y, total = base[0], base[1], 0.0
    for length, angle in zip(lengths, angles_deg):
        total += rad(angle)
        x, y = x + length * math.cos(total), y + length * math.sin(total)
    return np.array([x, y, base[2]])


def test_rest_fingertips_are_where_the_chain_puts_them():
    world = forward_kinematics(None, world=True)
    for finger, (_dof, mcp, lengths, _r) in FINGERS.items():
        np.testing.assert_allclose(world[f"{finger}_tip"][1],
                                   _planar_tip(mcp, lengths, (10, 15, 10)), atol=1e-12)
    # The index tip by hand: x = 0.088 + .040 cos10° + .024 cos25° + .020 cos35° = 0.16553.
    np.testing.assert_allclose(world["index_tip"][1], [0.165526, 0.028561, 0.0285], atol=1e-6)
    # Wrist at the origin, elbow 0.24 m proximal.
    np.testing.assert_allclose(world["wrist_flex"][1], 0.0, atol=1e-15)
    np.testing.assert_allclose(world["wrist_pron"][1], [-0.24, 0, 0])


def test_flexing_moves_fingertips_towards_the_palm():
    palm = np.array([0.046, 0.0, 0.0])  # centre of the palm box
    for dof, tip in (("index_flex", "index_tip"), ("middle_flex", "ring_tip"),
                     ("thumb_flex", "thumb_tip")):
        tips = [forward_kinematics(pose({dof: v}), world=True)[tip][1]
                for v in np.linspace(0, 1, 6)]
        distance = np.linalg.norm(np.array(tips) - palm, axis=1)
        assert np.all(np.diff(distance) < 0), (dof, distance)
    fist = forward_kinematics(pose({"index_flex": 1.0}), world=True)["index_tip"][1]
    assert np.linalg.norm(fist - palm) < 0.04 and fist[1] > 0.013  # curled, on the palm side
    np.testing.assert_allclose(fist, _planar_tip(FINGERS["index"][1], FINGERS["index"][2],
                                                 (85, 100, 70)), atol=1e-12)
    # Extension lifts the fingertip dorsally (-y), away from the palm side.
    extended = forward_kinematics(pose({"index_flex": -1.0}), world=True)["index_tip"][1]
    assert extended[1] < 0 < forward_kinematics(None, world=True)["index_tip"][1][1]


def test_wrist_and_thumb_move_the_right_way():
    def world(**dofs):
        return forward_kinematics(pose(dofs), world=True)

    palm_normal = (0.0, 1.0, 0.0)
    np.testing.assert_allclose(quat_rotate(world(wrist_pron=1)["wrist_flex"][0], palm_normal),
                               [0, 0, -1], atol=1e-12)  # pronated: palm down
    np.testing.assert_allclose(quat_rotate(world(wrist_pron=-1)["wrist_flex"][0], palm_normal),
                               [0, 0, 1], atol=1e-12)  # supinated: palm up
    tip = world(wrist_flex=1)["middle_tip"][1]
    rest_tip = world()["middle_tip"][1]
    angle = math.atan2(tip[1], tip[0]) - math.atan2(rest_tip[1], rest_tip[0])
    assert angle == pytest.approx(rad(70))  # the hand turns palmar about the wrist
    assert world(thumb_abd=1)["thumb_tip"][1][1] > world(thumb_abd=-1)["thumb_tip"][1][1] + 0.02
    assert world(thumb_flex=1)["thumb_tip"][1][2] < world()["thumb_tip"][1][2] - 0.03  # ulnar


def test_segment_lengths_are_rigid():
    rng = np.random.default_rng(3)
    parent = {n.name: n.parent for n in NODES}
    offsets = {n.name: np.linalg.norm(n.offset) for n in NODES}
    for v in rng.uniform(-1, 1, size=(10, 6)):
        world = forward_kinematics(pose(v), world=True)
        for name, p in parent.items():
            if p is not None:
                assert np.linalg.norm(world[name][1] - world[p][1]) == \
                    pytest.approx(offsets[name], abs=1e-12)
    thumb = forward_kinematics(None, world=True)
    assert np.linalg.norm(thumb["thumb_tip"][1] - thumb["thumb_ip"][1]) == \
        pytest.approx(THUMB_LENGTHS[2])


def test_feedback_states_window():
    assert feedback_states([0.55, 0.56, 0.44, 0.0, 1.3], [0.5, 0.5, 0.5, math.nan, 1.0],
                           0.05) == [1, 2, 2, 0, 1]
    assert feedback_states([0.2, math.nan], None, 0.05) == [0, 0]
    assert feedback_states([math.nan], [0.0], 0.05) == [1]  # a NaN command shows as rest


# --- the viewer over viser's WebSocket ------------------------------------------------------


class BrowserLikeClient:
    """Connects like viser's web client (subprotocol ``viser-v<version>``) and decodes every
    broadcast frame: [u64 msgpack size][u64 zstd size][zstd(msgpack)][binary buffers]."""

    def __init__(self, port: int) -> None:
        import msgspec
        import viser
        import zstandard
        from websockets.sync.client import connect

        self._decode = msgspec.msgpack.decode
        self._unzstd = zstandard.ZstdDecompressor()
        self._ws = connect(f"ws://127.0.0.1:{port}", max_size=None,
                           subprotocols=[f"viser-v{viser.__version__}"])
        self.messages: list[dict] = []
        self._cond = threading.Condition()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        from websockets.exceptions import ConnectionClosed

        while True:
            try:
                raw = self._ws.recv()
            except ConnectionClosed:
                return
            size, zsize = int.from_bytes(raw[:8], "little"), int.from_bytes(raw[8:16], "little")
            body = self._decode(self._unzstd.decompress(raw[16:16 + zsize],
                                                        max_output_size=size))
            with self._cond:
                self.messages.extend(body["messages"])
                self._cond.notify_all()

    def wait_for(self, done: Callable[[list[dict]], bool], timeout: float = 5.0) -> list[dict]:
        with self._cond:
            self._cond.wait_for(lambda: done(self.messages), timeout=timeout)
            return list(self.messages)

    def close(self) -> None:
        self._ws.close()
        self._thread.join(timeout=5)


def orientations(messages: list[dict], since: int = 0) -> dict[str, np.ndarray]:
    """Scene node -> its latest wxyz from SetOrientationMessages (what the client shows)."""
    return {m["name"]: np.array(m["wxyz"]) for m in messages[since:]
            if m["type"] == "SetOrientationMessage"}


IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])


def client_pose(messages: list[dict], paths: dict[str, str]) -> dict[str, np.ndarray]:
    """joint -> the orientation a client shows: the latest SetOrientationMessage, else the
    identity every frame starts with (viser sends no pose equal to the default)."""
    got = orientations(messages)
    return {joint: got.get(path, IDENTITY) for joint, path in paths.items()}


@pytest.fixture(scope="module")
def viewer():
    from handtune.viewer import Viewer

    v = Viewer.start("127.0.0.1", 0)
    yield v
    v.stop()


@pytest.fixture(scope="module")
def client(viewer):
    c = BrowserLikeClient(viewer.port)
    c.wait_for(lambda ms: any(m["type"] == "ReplayDoneMessage" for m in ms))
    yield c
    c.close()


def _joint_paths(viewer, root: str = "/hand") -> dict[str, str]:
    hand = viewer.hand if root == "/hand" else viewer.target
    return {j: hand.node_path(j) for j in JOINT_NAMES}


def _wait_for_pose(client, paths: dict[str, str], expected: dict[str, np.ndarray]) -> dict:
    """Wait until the client shows ``expected`` (or 5 s), then return what it shows."""
    def arrived(messages):
        got = client_pose(messages, paths)
        return all(np.allclose(got[j], expected[j], atol=1e-6) for j in paths)

    return client_pose(client.wait_for(arrived), paths)


def test_start_serves_the_scene_with_share_button_off(viewer, client):
    assert viewer.url == f"http://127.0.0.1:{viewer.port}/"
    messages = client.wait_for(lambda ms: True)
    theme = [m for m in messages if m["type"] == "ThemeConfigurationMessage"]
    assert theme and theme[-1]["show_share_button"] is False
    created = {m["name"] for m in messages if m["type"] == "FrameMessage"}
    assert set(_joint_paths(viewer).values()) <= created
    assert set(_joint_paths(viewer, "/target").values()) <= created


def test_client_receives_the_pose_of_the_command(viewer, client):
    command = [0.8, -0.6, 0.9, -0.4, 0.5, -0.7]
    viewer.show(command)
    expected = forward_kinematics(pose(command))  # local: each frame relative to its parent
    paths = _joint_paths(viewer)
    got = _wait_for_pose(client, paths, {j: expected[j][0] for j in JOINT_NAMES})
    for joint in paths:
        np.testing.assert_allclose(got[joint], expected[joint][0], atol=1e-6, err_msg=joint)
    assert viewer.spheres.states == dict.fromkeys(DOF_NAMES, "grey")


def test_target_hand_and_spheres(viewer, client):
    command = [0.5, 0.0, 0.52, 0.2, 0.0, 0.0]
    target = [0.5, 0.0, 0.5, 0.5, 0.0, math.nan]  # wrist_pron: no target
    viewer.show(command, target)
    expected = forward_kinematics(pose(target))
    paths = _joint_paths(viewer, "/target")
    got = _wait_for_pose(client, paths, {j: expected[j][0] for j in JOINT_NAMES})
    for joint in paths:
        np.testing.assert_allclose(got[joint], expected[joint][0], atol=1e-6, err_msg=joint)
    green, red, grey = [40, 190, 80], [225, 45, 45], [160, 160, 160]
    want = {"thumb_flex": green, "thumb_abd": green, "index_flex": green, "middle_flex": red,
            "wrist_flex": green, "wrist_pron": grey}
    sphere = {d: f"{viewer.hand.node_path(FEEDBACK_ANCHORS[d][0])}/feedback_{d}"
              for d in DOF_NAMES}

    def colours(messages):
        out = {}
        for m in messages:
            if m["type"] == "SceneNodeUpdateMessage" and "color" in m["updates"]:
                out[m["name"]] = list(m["updates"]["color"])
        return out

    def arrived(messages):
        c = colours(messages)
        return all(c.get(sphere[d], grey) == want[d] for d in DOF_NAMES)

    got_colours = colours(client.wait_for(arrived))
    assert {d: got_colours.get(sphere[d], grey) for d in DOF_NAMES} == want
    visibility = [m for m in client.wait_for(lambda ms: True)
                  if m["type"] == "SetSceneNodeVisibilityMessage" and m["name"] == "/target"]
    assert visibility[-1]["visible"] is True
    viewer.show(command)  # no target: target hand hidden, spheres grey
    assert not viewer.target.visible
    assert viewer.spheres.states == dict.fromkeys(DOF_NAMES, "grey")


def test_only_changed_joints_are_sent(viewer, client):
    base = [0.1, 0.2, 0.3, 0.4, 0.1, 0.2]
    viewer.show(base)
    expected = forward_kinematics(pose(base))
    _wait_for_pose(client, _joint_paths(viewer), {j: expected[j][0] for j in JOINT_NAMES})
    assert viewer.hand.update(base) == 0  # unchanged: nothing to send
    start = len(client.wait_for(lambda ms: True))
    viewer.show([0.1, 0.2, -0.3, 0.4, 0.1, 0.2])  # index only
    viewer.show([0.1, 0.2, -0.3, 0.4, 0.1, 0.9])  # then pronation only: an end marker
    marker = viewer.hand.node_path("wrist_pron")
    messages = client.wait_for(lambda ms: marker in orientations(ms, start))
    sent = [m["name"] for m in messages[start:] if m["type"] == "SetOrientationMessage"]
    index = {viewer.hand.node_path(j) for j in ("index_mcp", "index_pip", "index_dip")}
    assert len(sent) == 4 and set(sent[:3]) == index and sent[3] == marker


def test_a_second_viewer_on_the_same_port_raises(viewer, client):
    from handtune.viewer import Viewer

    with pytest.raises(OSError, match=str(viewer.port)) as info:
        Viewer.start("127.0.0.1", viewer.port)
    assert info.value.errno == errno.EADDRINUSE
    viewer.show([0.0, 0.0, 0.0, 0.0, 0.0, 0.33])  # the first one still serves
    path = viewer.hand.node_path("wrist_pron")
    expected = forward_kinematics(pose({"wrist_pron": 0.33}))["wrist_pron"][0]
    got = orientations(client.wait_for(
        lambda ms: path in orientations(ms) and np.allclose(orientations(ms)[path], expected)))
    np.testing.assert_allclose(got[path], expected, atol=1e-6)


def test_show_checks_its_input(viewer):
    with pytest.raises(ValueError, match="expected 6 values"):
        viewer.show([0.0, 0.0])
    with pytest.raises(ValueError, match="unknown DOF"):
        viewer.show({"elbow": 0.0})
    viewer.show({"index_flex": 0.25})  # a mapping: missing DOFs at rest
    np.testing.assert_allclose(viewer.hand.joint_wxyz["index_pip"],
                               forward_kinematics(pose({"index_flex": 0.25}))["index_pip"][0])


def test_viewer_with_fewer_dofs():
    import viser

    from handtune.viewer import Viewer

    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    v = Viewer(server, dof_names=("index_flex", "wrist_pron"))
    try:
        v.show([1.0, -1.0], target=[0.98, 0.5])
        sent = v.hand.joint_wxyz
        expected = forward_kinematics(pose({"index_flex": 1.0, "wrist_pron": -1.0}))
        for joint in JOINT_NAMES:
            np.testing.assert_allclose(sent[joint], expected[joint][0], atol=1e-12)
        assert v.spheres.states == {"index_flex": "green", "wrist_pron": "red"}
        with pytest.raises(ValueError, match="dof_names"):
            Viewer(server, dof_names=("index_flex", "index_flex"))
    finally:
        v.stop()
    v.show([0.0, 0.0])  # after stop: nothing (a late tick must not warn or raise)
    v.stop()


def test_many_frames_end_at_the_last_command(viewer, client):
    rng = np.random.default_rng(4)
    commands = rng.uniform(-1, 1, size=(60, 6))
    for c in commands:
        viewer.show(c, target=np.full(6, 0.5))
    expected = forward_kinematics(pose(commands[-1]))
    got = _wait_for_pose(client, _joint_paths(viewer), {j: expected[j][0] for j in JOINT_NAMES})
    for joint in JOINT_NAMES:
        np.testing.assert_allclose(got[joint], expected[joint][0], atol=1e-6, err_msg=joint)
