"""The arm scene's messages: what one frame sends (``ui._scene.ArmScene``), without a browser.

A frame's cost on a classroom's page is mostly viser's cost per message, so these count them: the arm is
posed in one message per batched handle whatever its body count, an unchanged frame sends nothing, and the
batches stand where MuJoCo puts the geoms.
"""

from __future__ import annotations

import collections
from collections.abc import Iterator

import mujoco
import numpy as np
import pytest
import viser
import viser.transforms as vtf
from viser._messages import SceneNodeUpdateMessage, SetPositionMessage
from viser.infra._async_message_buffer import AsyncMessageBuffer

from server.live.session import LiveSession
from server.schema import load_preset
from ui._scene import ArmScene, set_props

_SCENE_MESSAGES = ("SceneNodeUpdateMessage", "SetPositionMessage", "SetOrientationMessage", "SetSceneNodeVisibilityMessage")

_TWO_LINKS = """<mujoco>
  <asset>
    <mesh name="tet" vertex="0 0 0 1 0 0 0 1 0 0 0 1" scale="0.1 0.1 0.1"/>
    <hfield name="hf" nrow="3" ncol="3" size="0.1 0.1 0.02 0.01"/>
  </asset>
  <worldbody>
    <body name="a">
      <joint name="j1" type="hinge" axis="0 0 1" range="-2 2"/>
      <geom type="mesh" mesh="tet" rgba="1 0 0 1"/>
      <geom type="box" size="0.1 0.05 0.02" pos="0 0 0.2"/>
      <body name="b" pos="0 0 0.3">
        <joint name="j2" type="hinge" axis="0 1 0" range="-2 2"/>
        <geom type="mesh" mesh="tet" rgba="1 0 0 1"/>
        <geom type="hfield" hfield="hf" contype="0" conaffinity="0"/>
      </body>
    </body>
  </worldbody>
</mujoco>"""


class _Sent:
    """The scene messages queued while it counts (every viser buffer of the process), by node name."""

    def __init__(self) -> None:
        self.names: collections.Counter[str] = collections.Counter()
        self.messages: list[object] = []

    def clear(self) -> None:
        self.names.clear()
        self.messages.clear()

    @property
    def total(self) -> int:
        return sum(self.names.values())


@pytest.fixture
def sent(monkeypatch: pytest.MonkeyPatch) -> Iterator[_Sent]:
    out = _Sent()
    push = AsyncMessageBuffer.push

    def counting(self: AsyncMessageBuffer, message: object) -> None:
        if type(message).__name__ in _SCENE_MESSAGES:
            out.names[getattr(message, "name", "")] += 1
            out.messages.append(message)
        push(self, message)

    monkeypatch.setattr(AsyncMessageBuffer, "push", counting)
    yield out


def _scene(server: viser.ViserServer, preset: str) -> tuple[ArmScene, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    session = LiveSession(load_preset(preset))
    snap = session.snapshot()
    lim = snap.preset.limits
    return ArmScene(server, session.plant_model), snap.q, snap.q_ref, np.asarray(lim.q_lo), np.asarray(lim.q_hi)


@pytest.mark.parametrize("preset", ["fr3_paper_h1", "iiwa14_paper"])
def test_a_frame_poses_the_arm_in_one_message_per_batch_whatever_its_bodies(server, sent, preset):
    arm, q, q_ref, lo, hi = _scene(server, preset)
    moving_bodies = {int(arm.model.geom_bodyid[g]) for b in arm._arm_batches for g in b.geoms if not b.sites}
    assert len(moving_bodies) >= 7 and len(arm._arm_batches) <= 4  # 7 links: in 4 handles (2 colours, 3 shapes, the site)
    arm.update(q, q_ref, lo, hi)
    sent.clear()
    arm.update(q + 0.01, q_ref + 0.01, lo, hi, flash=1.0)  # every joint and the reference move, an event flashes
    arm_msgs = sum(n for name, n in sent.names.items() if name.startswith("/petc/arm/"))
    assert arm_msgs == len(arm._arm_batches)
    assert not any(name.startswith("/bodies/") for name in sent.names)  # mjviser poses nothing: no body of its moves
    # The whole frame: the arm, the ghost (a handle per shape), rings, marker (its place, then colour and
    # size in one), and one chunk of each trail. mjviser's scene sent 25.
    assert sent.total <= len(arm._arm_batches) + len(arm._batches) + 1 + 2 + 2 <= 11


@pytest.mark.parametrize("preset", ["fr3_paper_h1", "iiwa14_paper"])
def test_an_unchanged_frame_sends_nothing(server, sent, preset):
    arm, q, q_ref, lo, hi = _scene(server, preset)
    assert arm.update(q + 0.01, q_ref, lo, hi, flash=0.5)
    sent.clear()
    assert not arm.update(q + 0.01, q_ref, lo, hi, flash=0.5)
    assert sent.total == 0
    # Only the flash fades: the marker's colour and size, in one message, and nothing else.
    assert arm.update(q + 0.01, q_ref, lo, hi, flash=0.25)
    assert dict(sent.names) == {"/petc/ee": 1}
    (msg,) = sent.messages
    assert isinstance(msg, SceneNodeUpdateMessage) and set(msg.updates) == {"color", "scale"}


@pytest.mark.parametrize("preset", ["fr3_paper_h1", "iiwa14_paper"])
def test_the_arm_batches_stand_where_mujoco_puts_the_geoms(server, preset):
    arm, q, q_ref, lo, hi = _scene(server, preset)
    q = q + np.random.default_rng(1).uniform(-1.0, 1.0, q.shape)
    arm.update(q, q_ref, lo, hi)
    d = mujoco.MjData(arm.model)
    d.qpos[:] = q
    mujoco.mj_kinematics(arm.model, d)
    drawn = set()
    for b in arm._arm_batches:
        xpos, xmat = (d.site_xpos, d.site_xmat) if b.sites else (d.geom_xpos, d.geom_xmat)
        R = xmat[b.geoms].reshape(-1, 3, 3)
        np.testing.assert_allclose(vtf.SO3(b.handle.batched_wxyzs.astype(float)).as_matrix(), R, atol=1e-6)
        # A capsule's caps sit at the ends of its axis.
        np.testing.assert_allclose(b.handle.batched_positions, xpos[b.geoms] + R[:, :, 2] * b.z_offset[:, None], atol=1e-6)
        drawn |= {int(g) for g in b.geoms if not b.sites}
    moving = {
        g for g in range(arm.model.ngeom) if arm.model.geom_bodyid[g] > 0 and arm.model.body_weldid[arm.model.geom_bodyid[g]] > 0
    }
    assert drawn == {g for g in moving if arm.model.geom_rgba[g, 3] > 0}


def test_mesh_geoms_are_batched_per_mesh_and_mjviser_keeps_what_cannot_be(server, sent):
    m = mujoco.MjModel.from_xml_string(_TWO_LINKS)
    arm = ArmScene(server, m)
    by_name = {b.handle.name: b for b in arm._arm_batches}
    (mesh,) = [b for name, b in by_name.items() if "_mesh_" in name]
    assert sorted(m.geom_bodyid[mesh.geoms]) == [1, 2]  # the two links' tetrahedra: one handle
    assert len(by_name) == 2  # and the box; the height field is mjviser's
    assert arm._mj_moving
    assert any(n.startswith("/bodies/b/") for n in server.scene._handle_from_node_name)
    arm.update(np.zeros(2), np.zeros(2), np.array([-2.0, -2.0]), np.array([2.0, 2.0]))
    sent.clear()
    arm.update(np.array([0.3, 0.4]), np.zeros(2), np.array([-2.0, -2.0]), np.array([2.0, 2.0]))
    assert sent.names["/petc/arm/0_mesh_0"] == 1
    assert any(name.startswith("/bodies/b/") for name in sent.names)  # mjviser poses its height field


def test_set_props_sends_the_changed_props_in_one_message(server, sent):
    h = server.scene.add_batched_meshes_simple(
        "/t", np.eye(3), np.array([[0, 1, 2]]), batched_wxyzs=np.array([[1.0, 0, 0, 0]] * 2), batched_positions=np.zeros((2, 3))
    )
    pos, wxyz = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]]), np.array([[0.0, 1.0, 0.0, 0.0]] * 2)
    sent.clear()
    assert set_props(h, batched_positions=pos, batched_wxyzs=wxyz)
    (msg,) = sent.messages
    assert set(msg.updates) == {"batched_positions", "batched_wxyzs"}
    np.testing.assert_array_equal(h.batched_positions, pos)  # the handle reads what was sent
    assert not set_props(h, batched_positions=pos.astype(np.float32), batched_wxyzs=wxyz)
    assert sent.total == 1
    wire = msg.updates["batched_positions"].copy()
    h.batched_positions = np.ones((2, 3))  # viser's own setter (it writes its array in place)
    np.testing.assert_array_equal(msg.updates["batched_positions"], wire)  # the message queued is not changed
    h.remove()
    with pytest.raises(RuntimeError, match="removed"):
        set_props(h, batched_positions=pos)


def test_the_marker_follows_the_end_effector_in_one_position_message(server, sent):
    arm, q, q_ref, lo, hi = _scene(server, "fr3_paper_h1")
    arm.update(q, q_ref, lo, hi)
    sent.clear()
    arm.update(q + 0.01, q_ref, lo, hi)  # the arm moves, the marker's colour and size stay
    (msg,) = [m for m in sent.messages if getattr(m, "name", "") == "/petc/ee"]
    want = arm._ee_pos(arm._data)
    assert isinstance(msg, SetPositionMessage) and msg.position == tuple(float(x) for x in want)
    np.testing.assert_array_equal(arm._ee.position, want)  # what viser's handle holds and replays to a new client
    arm._ee.remove()
    with pytest.raises(RuntimeError, match="removed"):
        arm.update(q + 0.02, q_ref, lo, hi)
