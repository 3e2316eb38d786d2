"""The 3D scene of the live arm; the only module that touches mjviser.

:class:`ArmScene` draws, into the dashboard's viser server:

- the arm, from the run's MuJoCo model, by ``mjviser.ViserMujocoScene``
  (camera tracking off, so our overlays line up with it);
- a translucent **ghost** at the reference posture q_r(t), posed from a
  second ``MjData`` by ``mj_kinematics``; and, while a run is pinned as A,
  a second ghost in another colour at A's posture at the same sim time
  (:meth:`ArmScene.set_pinned`). Each ghost is one batched mesh handle per
  primitive shape (unit cylinder, unit sphere, unit box) with one instance
  per geom (a capsule is a cylinder and two spheres), so the whole ghost is
  two or three handles whatever the robot. Mesh, height-field and plane geoms
  are not drawn in the ghost (the project's models have none on moving bodies);
- a **ring at each joint**, coloured by the margin to its position limits
  (:func:`margin_colors`);
- an **end-effector marker** (site ``ee``) that flashes on each event and
  glows with the event rate, and an event counter label;
- **trails** of the end effector, actual and reference, as line segments in
  chunks of :data:`TRAIL_CHUNK` segments: a frame resends only the newest
  chunk (padded to constant length, which the browser needs to stay stable);
  full chunks stay as sent until the oldest is reused.

Each frame sends only what changed (a pose, the ring colours, the marker's
colour and size), in one ``atomic`` block of the caller's.

mjviser edits ``model.vis`` and ``model`` stays the simulation's: the scene
works on its own copy of the model. mjviser's ``Viewer`` is never used.

Threading: not thread-safe; one thread (the dashboard's refresh thread) calls
every method.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import mujoco
import numpy as np
import trimesh
import viser
import viser.transforms as vtf
from mjviser import ViserMujocoScene
from mjviser.conversions import is_fixed_body

__all__ = ["ArmScene", "margin_colors", "model_fingerprint"]

_GHOST_RGB = (110, 170, 255)
_GHOST_OPACITY = 0.35
_PINNED_RGB = (170, 60, 230)
"""A's ghost (the run pinned as A): violet, apart from the reference's blue and the trails' orange."""
_PINNED_OPACITY = 0.45
_TRAIL_ACTUAL_RGB = (235, 90, 40)
_TRAIL_REF_RGB = (70, 140, 255)
_TRAIL_THICKNESS = 0.004  # [m]
TRAIL_CHUNK = 24
"""Segments per trail chunk (a frame sends at most one chunk per trail: 24 x 24 bytes)."""
_EE_RADIUS = 0.022  # [m]
_EE_IDLE_RGB = np.array([200.0, 200.0, 210.0])
_EE_FLASH_RGB = np.array([255.0, 225.0, 0.0])
_EE_RATE_RGB = np.array([255.0, 70.0, 0.0])
_RING_MINOR = 0.12  # minor radius of the ring, relative to its major radius
_RING_GAP = 1.3  # ring radius relative to the joint's widest cylinder or capsule
_RING_FALLBACK_R = 0.06  # [m] when a joint's body has no round geom
_GREEN = (60.0, 190.0, 90.0)
_ORANGE = (255.0, 150.0, 30.0)
_RED = (230.0, 40.0, 40.0)
_MARGIN_GREEN = 0.20
"""Margin, as a fraction of the joint's range, from which a ring is green."""
_MARGIN_ORANGE = 0.10
"""... is orange at this fraction and turns red towards the limit (red at <= 0.02)."""
_MARGIN_RED = 0.02


def margin_colors(q: np.ndarray, q_lo: np.ndarray, q_hi: np.ndarray) -> np.ndarray:
    """RGB (n, 3) uint8 of each joint by its margin to the position limits.

    The margin is min(q - q_lo, q_hi - q) / (q_hi - q_lo): green at
    >= 0.20 of the range, orange at 0.10, red at <= 0.02 (and beyond the
    limit), linear in between.
    """
    f = np.minimum(q - q_lo, q_hi - q) / (q_hi - q_lo)
    xs = (_MARGIN_RED, _MARGIN_ORANGE, _MARGIN_GREEN)
    rgb = np.stack([np.interp(f, xs, (_RED[c], _ORANGE[c], _GREEN[c])) for c in range(3)], axis=-1)
    return rgb.astype(np.uint8)


def model_fingerprint(model: mujoco.MjModel) -> bytes:
    """What the scene depends on (bodies, geoms, joints, sites); equal -> the same drawing.

    A reset makes a new ``MjModel`` even for the same robot; the scene is
    rebuilt only when this changes (another robot, a payload on or off).
    """
    parts = [
        np.array([model.nbody, model.ngeom, model.njnt, model.nsite, model.nq]),
        model.body_parentid,
        model.body_pos,
        model.body_quat,
        model.geom_type,
        model.geom_bodyid,
        model.geom_size,
        model.geom_pos,
        model.geom_quat,
        model.geom_rgba,
        model.jnt_bodyid,
        model.jnt_pos,
        model.jnt_axis,
        model.site_pos,
    ]
    return b"".join(np.ascontiguousarray(p).tobytes() for p in parts)


def _z_to(axes: np.ndarray) -> np.ndarray:
    """Quaternions (wxyz) rotating +z onto each unit vector of ``axes`` (k, 3)."""
    w = 1.0 + axes[:, 2]
    q = np.stack([w, -axes[:, 1], axes[:, 0], np.zeros(len(axes))], axis=1)
    flip = w < 1e-9  # axis = -z: any half turn about a horizontal axis
    q[flip] = (0.0, 1.0, 0.0, 0.0)
    return q / np.linalg.norm(q, axis=1, keepdims=True)


@dataclass
class _Batch:
    """One primitive shape of the ghost: geom ids, per-instance scale and offset along the geom's z."""

    handle: viser.BatchedMeshHandle
    geoms: np.ndarray  # (k,) geom ids, one instance each
    z_offset: np.ndarray  # (k,) [m] along the geom's z axis (capsule caps)


class ArmScene:
    """The arm, its ghost, joint rings, end-effector marker and trails.

    Args:
        server: The dashboard's viser server.
        model: The run's MuJoCo model (copied: mjviser edits ``model.vis``).
        trail_points: Points per trail, about (whole chunks of :data:`TRAIL_CHUNK` segments; the
            oldest chunk is reused when the newest fills, so a trail holds between
            ``trail_points - TRAIL_CHUNK`` and ``trail_points`` points).

    Attributes:
        model: The scene's copy of the model.
        fingerprint: :func:`model_fingerprint` of the model it was built from.
    """

    def __init__(self, server: viser.ViserServer, model: mujoco.MjModel, *, trail_points: int = 240) -> None:
        self.server = server
        self.fingerprint = model_fingerprint(model)
        self.model = m = copy.deepcopy(model)
        self._data = mujoco.MjData(m)
        self._ref = mujoco.MjData(m)
        self._pin = mujoco.MjData(m)
        self._mj = ViserMujocoScene(server, m, num_envs=1)
        self._mj.camera_tracking_enabled = False
        self._root = server.scene.add_frame("/petc", show_axes=False)
        self._nq = int(m.nq)
        site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "ee")
        self._ee_site = int(site) if site >= 0 else None
        self._ee_body = int(m.nbody - 1)
        self._batches = self._build_ghost("ghost", _GHOST_RGB, _GHOST_OPACITY)
        self._pin_batches = self._build_ghost("ghost_a", _PINNED_RGB, _PINNED_OPACITY)
        for b in self._pin_batches:
            b.handle.visible = False
        self._last_qa: np.ndarray | None = None  # A's posture last sent (None: A's ghost hidden)
        self._build_rings()
        self._ee = server.scene.add_icosphere(
            "/petc/ee", radius=_EE_RADIUS, color=tuple(int(c) for c in _EE_IDLE_RGB), subdivisions=2, cast_shadow=False
        )
        mujoco.mj_kinematics(m, self._data)
        top = float(np.max(self._data.xpos[:, 2])) if m.nbody > 1 else 1.0
        self._label = server.scene.add_label(
            "/petc/events", "events 0", position=(0.0, 0.0, top + 0.12), anchor="bottom-center", font_screen_scale=0.9
        )
        self._label_text = "events 0"
        self._trail_chunks = max(2, -(-(int(trail_points) - 1) // TRAIL_CHUNK))
        zeros = np.zeros((TRAIL_CHUNK, 2, 3), dtype=np.float32)
        self._trail_h = {
            name: [
                server.scene.add_line_segments(f"/petc/{name}/{i}", zeros, rgb, thickness=_TRAIL_THICKNESS)
                for i in range(self._trail_chunks)
            ]
            for name, rgb in (("trail_actual", _TRAIL_ACTUAL_RGB), ("trail_reference", _TRAIL_REF_RGB))
        }
        self._trail_cur: dict[str, list[np.ndarray]] = {name: [] for name in self._trail_h}  # the newest chunk's points
        self._trail_slot = 0  # the chunk being drawn
        self._trail_stale = False  # chunks of an earlier run still drawn (cleared with the next point)
        self._last_q: np.ndarray | None = None
        self._last_qr: np.ndarray | None = None
        self._last_pulse = -1.0
        self._last_lim: tuple[np.ndarray, np.ndarray] | None = None  # q_lo, q_hi of the ring colours sent
        self._last_colors: np.ndarray | None = None  # the ring colours sent
        self._last_ee: tuple[tuple[int, ...], float] | None = None  # the marker's colour and scale sent

    # -- building -------------------------------------------------------------

    def _build_ghost(self, name: str, rgb: tuple[int, int, int], opacity: float) -> list[_Batch]:
        m = self.model
        G = mujoco.mjtGeom
        cyl: list[tuple[int, float, tuple[float, float, float]]] = []  # (geom, z offset, scale)
        sph: list[tuple[int, float, tuple[float, float, float]]] = []
        box: list[tuple[int, float, tuple[float, float, float]]] = []
        for g in range(m.ngeom):
            if is_fixed_body(m, int(m.geom_bodyid[g])) or m.geom_rgba[g, 3] == 0 or m.geom_group[g] > 2:
                continue
            t, s = int(m.geom_type[g]), m.geom_size[g]
            if t == G.mjGEOM_CYLINDER:
                cyl.append((g, 0.0, (s[0], s[0], s[1])))
            elif t == G.mjGEOM_CAPSULE:
                cyl.append((g, 0.0, (s[0], s[0], s[1])))
                sph.append((g, float(s[1]), (s[0],) * 3))
                sph.append((g, -float(s[1]), (s[0],) * 3))
            elif t == G.mjGEOM_SPHERE:
                sph.append((g, 0.0, (s[0],) * 3))
            elif t == G.mjGEOM_ELLIPSOID:
                sph.append((g, 0.0, (s[0], s[1], s[2])))
            elif t == G.mjGEOM_BOX:
                box.append((g, 0.0, (s[0], s[1], s[2])))
        shapes = (
            ("cylinders", trimesh.creation.cylinder(radius=1.0, height=2.0, sections=24), cyl),
            ("spheres", trimesh.creation.icosphere(subdivisions=2, radius=1.0), sph),
            ("boxes", trimesh.creation.box(extents=(2.0, 2.0, 2.0)), box),
        )
        batches = []
        for shape, mesh, items in shapes:
            if not items:
                continue
            k = len(items)
            handle = self.server.scene.add_batched_meshes_simple(
                f"/petc/{name}/{shape}",
                mesh.vertices,
                mesh.faces,
                batched_wxyzs=np.tile([1.0, 0.0, 0.0, 0.0], (k, 1)),
                batched_positions=np.zeros((k, 3)),
                batched_scales=np.array([it[2] for it in items], dtype=np.float32),
                batched_colors=rgb,
                opacity=opacity,
                lod="off",
                cast_shadow=False,
                receive_shadow=False,
            )
            batches.append(_Batch(handle, np.array([it[0] for it in items]), np.array([it[1] for it in items])))
        return batches

    def _build_rings(self) -> None:
        m = self.model
        G = mujoco.mjtGeom
        self._jnt = np.arange(m.njnt)
        radii = []
        for j in self._jnt:
            b = m.jnt_bodyid[j]
            r = [
                m.geom_size[g, 0]
                for g in range(m.ngeom)
                if m.geom_bodyid[g] == b and m.geom_type[g] in (G.mjGEOM_CYLINDER, G.mjGEOM_CAPSULE)
            ]
            radii.append(_RING_GAP * max(r) if r else _RING_FALLBACK_R)
        self._ring_r = np.array(radii)
        torus = trimesh.creation.torus(major_radius=1.0, minor_radius=_RING_MINOR, major_sections=32, minor_sections=8)
        k = len(self._jnt)
        self._rings = self.server.scene.add_batched_meshes_simple(
            "/petc/joint_rings",
            torus.vertices,
            torus.faces,
            batched_wxyzs=np.tile([1.0, 0.0, 0.0, 0.0], (k, 1)),
            batched_positions=np.zeros((k, 3)),
            batched_scales=self._ring_r.astype(np.float32),
            batched_colors=np.tile(np.array(_GREEN, dtype=np.uint8), (k, 1)),
            lod="off",
            cast_shadow=False,
        )

    # -- per frame --------------------------------------------------------------

    def update(
        self,
        q: np.ndarray,
        q_ref: np.ndarray,
        q_lo: np.ndarray,
        q_hi: np.ndarray,
        *,
        flash: float = 0.0,
        rate: float = 0.0,
    ) -> bool:
        """Pose everything for one frame; returns False if nothing changed (nothing sent).

        Args:
            q: [rad] The arm's joint positions, shape (nq,).
            q_ref: [rad] The reference posture (the ghost).
            q_lo, q_hi: [rad] Position limits of the constraints (ring colours).
            flash: In [0, 1]: 1 in a frame with a new event, decaying after.
            rate: In [0, 1]: events per monitoring instant in the last frame.
        """
        if q.shape != (self._nq,) or q_ref.shape != (self._nq,):
            return False
        pulse = max(flash, rate)
        moved = self._last_q is None or not (np.array_equal(q, self._last_q) and np.array_equal(q_ref, self._last_qr))
        # A limits retune while paused changes the ring colours without moving the arm.
        retuned = self._last_lim is None or not (
            np.array_equal(q_lo, self._last_lim[0]) and np.array_equal(q_hi, self._last_lim[1])
        )
        if not moved and not retuned and pulse == self._last_pulse:
            return False
        m, d, dr = self.model, self._data, self._ref
        with self.server.atomic():
            if moved:
                arm_moved = self._last_q is None or not np.array_equal(q, self._last_q)
                ref_moved = self._last_qr is None or not np.array_equal(q_ref, self._last_qr)
                d.qpos[:] = q
                dr.qpos[:] = q_ref
                if arm_moved:
                    mujoco.mj_kinematics(m, d)
                    self._mj.update_from_mjdata(d)
                    # Rings: at the joint anchors, around the joint axes.
                    self._rings.batched_positions = d.xanchor[self._jnt]
                    self._rings.batched_wxyzs = _z_to(d.xaxis[self._jnt])
                    self._ee.position = self._ee_pos(d)
                if ref_moved:  # the reference holds still past its end: its ghost is not resent
                    mujoco.mj_kinematics(m, dr)
                    self._pose_ghost(dr, self._batches)
                self._append_trails()
                self._last_q, self._last_qr = q.copy(), q_ref.copy()
            if len(q_lo) == len(self._jnt):  # coloured by margin: sent only when a colour changes
                colors = margin_colors(q, np.asarray(q_lo), np.asarray(q_hi))
                if self._last_colors is None or not np.array_equal(colors, self._last_colors):
                    self._rings.batched_colors = colors
                    self._last_colors = colors
            self._last_lim = (np.array(q_lo, dtype=float), np.array(q_hi, dtype=float))
            rgb = _EE_IDLE_RGB + (_EE_FLASH_RGB - _EE_IDLE_RGB) * min(1.0, flash)
            rgb = rgb + (_EE_RATE_RGB - rgb) * min(1.0, rate)
            ee = (tuple(int(c) for c in rgb), 1.0 + 0.8 * min(1.0, flash) + 1.2 * min(1.0, rate))
            if ee != self._last_ee:
                self._ee.color, self._ee.scale = ee
                self._last_ee = ee
            self._last_pulse = pulse
        return True

    def set_pinned(self, q_a: np.ndarray | None) -> bool:
        """Pose A's ghost at ``q_a`` [rad] (shape (nq,)), or hide it (None); returns False if nothing was sent.

        A run of another robot (another joint count) is not drawn: its posture means nothing on this arm.
        """
        if q_a is not None and np.shape(q_a) != (self._nq,):
            q_a = None
        if q_a is None:
            if self._last_qa is None:
                return False
            with self.server.atomic():
                for b in self._pin_batches:
                    b.handle.visible = False
            self._last_qa = None
            return True
        if self._last_qa is not None and np.array_equal(q_a, self._last_qa):
            return False
        d = self._pin
        with self.server.atomic():
            d.qpos[:] = q_a
            mujoco.mj_kinematics(self.model, d)
            self._pose_ghost(d, self._pin_batches)
            if self._last_qa is None:
                for b in self._pin_batches:
                    b.handle.visible = True
        self._last_qa = np.array(q_a, dtype=float)
        return True

    def set_event_text(self, text: str) -> None:
        """The label above the arm (the event counter); sent only when it changes."""
        if text != self._label_text:
            self._label.text = text
            self._label_text = text

    def clear_trails(self) -> None:
        """Forget the trails (a new run): they restart with the next frame."""
        for pts in self._trail_cur.values():
            pts.clear()
        self._trail_slot = 0
        self._trail_stale = True
        self._last_q = None

    def remove(self) -> None:
        """Remove every node this scene added (mjviser's included)."""
        for name in ("/bodies", "/fixed_bodies"):
            self.server.scene.remove_by_name(name)
        self._root.remove()

    # -- helpers ----------------------------------------------------------------

    def _ee_pos(self, d: mujoco.MjData) -> np.ndarray:
        return d.site_xpos[self._ee_site] if self._ee_site is not None else d.xpos[self._ee_body]

    @staticmethod
    def _pose_ghost(dr: mujoco.MjData, batches: list[_Batch]) -> None:
        for b in batches:
            R = dr.geom_xmat[b.geoms].reshape(-1, 3, 3)
            b.handle.batched_positions = dr.geom_xpos[b.geoms] + R[:, :, 2] * b.z_offset[:, None]
            b.handle.batched_wxyzs = vtf.SO3.from_matrix(R).wxyz

    def _append_trails(self) -> None:
        """Add the end effector's point to each trail; send the newest chunk only."""
        if self._trail_stale:  # a new run: empty every chunk once
            empty = np.zeros((TRAIL_CHUNK, 2, 3), dtype=np.float32)
            for handles in self._trail_h.values():
                for h in handles:
                    h.points = empty
            self._trail_stale = False
        full = False
        for (name, handles), d in zip(self._trail_h.items(), (self._data, self._ref)):
            pts = self._trail_cur[name]
            pts.append(self._ee_pos(d).astype(np.float32))
            p = np.array(pts)
            if len(p) < TRAIL_CHUNK + 1:  # pad with the newest point (zero-length segments)
                p = np.concatenate([p, np.repeat(p[-1:], TRAIL_CHUNK + 1 - len(p), axis=0)])
            handles[self._trail_slot].points = np.stack([p[:-1], p[1:]], axis=1)
            full = len(pts) == TRAIL_CHUNK + 1
        if full:  # the next chunk (the oldest, reused) starts where this one ends
            self._trail_slot = (self._trail_slot + 1) % self._trail_chunks
            for pts in self._trail_cur.values():
                del pts[:-1]
