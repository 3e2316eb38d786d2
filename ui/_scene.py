"""The 3D scene of the live arm; the only module that touches mjviser.

:class:`ArmScene` draws, into the dashboard's viser server:

- the arm, from the run's MuJoCo model: its moving geoms and sites as
  batched meshes, one handle per primitive shape and colour (a capsule is a
  tube and two caps) and one per mesh, each instance scaled to its geom, so a
  frame poses the whole arm in as many messages as it has handles (four for
  the shipped arms, where mjviser sent a pose per body). The meshes, colours
  and material are mjviser's (its GLB path: flat shaded), so it looks as
  mjviser drew it. ``mjviser.ViserMujocoScene`` draws the rest: the fixed
  bodies, the floor and the light, and any moving geom of a kind not batched
  (a height field; it is then posed by mjviser, a message per body);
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
colour and size), in one ``atomic`` block of the caller's, and each handle's
changes in one message (:func:`set_props`; viser's setters send one per
property): about ten messages for a frame in which the arm and the reference
move, none for a frame in which nothing changed. viser sends a frame's
messages to the browser in one websocket frame already (its window of up to
128 messages); the cost is per message, in Python, on the sending side.

mjviser edits ``model.vis`` and ``model`` stays the simulation's: the scene
works on its own copy of the model (and gives mjviser another, in which the
geoms drawn here are transparent). mjviser's ``Viewer`` is never used.

Threading: not thread-safe; one thread (the dashboard's refresh thread) calls
every method.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np
import trimesh
import viser
from mjviser import ViserMujocoScene
from mjviser.conversions import is_fixed_body, mujoco_mesh_to_trimesh
from viser._messages import SceneNodeUpdateMessage, SetPositionMessage

__all__ = ["ArmScene", "margin_colors", "model_fingerprint", "set_props"]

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


_SHAPE_OF = {
    int(mujoco.mjtGeom.mjGEOM_SPHERE),
    int(mujoco.mjtGeom.mjGEOM_ELLIPSOID),
    int(mujoco.mjtGeom.mjGEOM_CYLINDER),
    int(mujoco.mjtGeom.mjGEOM_CAPSULE),
    int(mujoco.mjtGeom.mjGEOM_BOX),
}
"""The geom (and site) types the arm's batches draw from unit meshes."""


def _parts(geom_type: int, size: np.ndarray) -> list[tuple[str, float, tuple[float, float, float]]]:
    """A primitive as (unit mesh, offset along its z [m], per-axis scale) parts; a capsule is a tube and two caps."""
    G = mujoco.mjtGeom
    r = float(size[0])
    if geom_type == G.mjGEOM_SPHERE:
        return [("sphere", 0.0, (r, r, r))]
    if geom_type == G.mjGEOM_ELLIPSOID:
        return [("ellipsoid", 0.0, (r, float(size[1]), float(size[2])))]
    if geom_type == G.mjGEOM_CYLINDER:
        return [("cylinder", 0.0, (r, r, float(size[1])))]
    if geom_type == G.mjGEOM_CAPSULE:
        h = float(size[1])
        return [("tube", 0.0, (r, r, h)), ("cap", h, (r, r, r)), ("cap", -h, (r, r, r))]
    return [("box", 0.0, (r, float(size[1]), float(size[2])))]


_UNIT_MESHES: dict[str, trimesh.Trimesh] = {}


def _unit_mesh(kind: str) -> trimesh.Trimesh:
    """The unit mesh of a part, tessellated as mjviser tessellates that shape (so the arm looks the same).

    A tube has the sections of mjviser's capsule (trimesh's, 64 around) and a cap is that capsule at
    zero length (a sphere of the same facets): tube and caps meet as the capsule's rings do.
    """
    if kind not in _UNIT_MESHES:
        make = {
            "sphere": lambda: trimesh.creation.icosphere(subdivisions=2, radius=1.0),
            "ellipsoid": lambda: trimesh.creation.icosphere(subdivisions=3, radius=1.0),
            "cylinder": lambda: trimesh.creation.cylinder(radius=1.0, height=2.0),
            "tube": lambda: trimesh.creation.cylinder(radius=1.0, height=2.0, sections=64),
            "cap": lambda: trimesh.creation.capsule(radius=1.0, height=0.0),
            "box": lambda: trimesh.creation.box(extents=(2.0, 2.0, 2.0)),
        }[kind]
        _UNIT_MESHES[kind] = make()
    return _UNIT_MESHES[kind]


def _geom_rgba(m: mujoco.MjModel, g: int) -> tuple[int, ...]:
    """A geom's flat colour as mjviser resolves it (the material's, else the geom's), RGBA uint8."""
    matid = int(m.geom_matid[g])
    rgba = m.mat_rgba[matid] if 0 <= matid < m.nmat else m.geom_rgba[g]
    return tuple(int(c) for c in (np.clip(rgba, 0, 1) * 255).astype(np.uint8))


@dataclass
class _Batch:
    """One batched handle of the arm or a ghost: its instances' geom (or site) ids and offsets along their z axis."""

    handle: viser.BatchedMeshHandle | viser.BatchedGlbHandle
    geoms: np.ndarray  # (k,) geom ids (site ids if ``sites``), one instance each
    z_offset: np.ndarray  # (k,) [m] along the geom's z axis (capsule caps)
    bodies: np.ndarray  # (k,) their bodies
    quats: np.ndarray  # (k, 4) wxyz: their orientation in their body's frame
    sites: bool = False

    @classmethod
    def of(cls, model: mujoco.MjModel, handle: Any, ids: list[int], z_offset: list[float], *, sites: bool = False) -> _Batch:
        """The batch of geoms (or sites) ``ids`` of ``model``, drawn by ``handle``."""
        idx = np.array(ids, dtype=int)
        bodies = (model.site_bodyid if sites else model.geom_bodyid)[idx]
        quats = (model.site_quat if sites else model.geom_quat)[idx]
        return cls(handle, idx, np.array(z_offset, dtype=float), bodies, quats, sites)


def set_props(handle: Any, **props: Any) -> bool:
    """Assign several properties of a viser scene handle in one message; returns whether one was sent.

    viser's setters send one ``SceneNodeUpdateMessage`` per property (and
    cast each through ``typing`` on the way, the larger part of a small
    update's cost). This sends the changed ones together in one, and
    nothing when none changed: arrays are cast to the dtype the handle
    stores them in (float32 poses; colours must be uint8 already) and
    compared with what it holds. Properties that are not the
    handle's props (``position``, ``visible``: their own messages) go
    through the ordinary setters.
    """
    impl = handle._impl
    if impl.removed:
        raise RuntimeError(f"Cannot assign to a removed {type(handle).__name__}.")
    hints = handle._prop_hints
    updates: dict[str, Any] = {}
    for name, value in props.items():
        if name not in hints or (isinstance(value, np.ndarray) and not isinstance(getattr(impl.props, name), np.ndarray)):
            setattr(handle, name, value)  # (an array prop unset so far: viser's setter knows its dtype)
            continue
        current = getattr(impl.props, name)
        if isinstance(current, np.ndarray):
            value = np.asarray(value, dtype=current.dtype)
            if value.shape == current.shape and value.tobytes() == current.tobytes():  # (small arrays: cheaper)
                continue
            setattr(impl.props, name, value.copy())  # a new array: a queued message's never changes after
            updates[name] = value.copy()
        elif current != value:
            setattr(impl.props, name, value)
            updates[name] = value
    if not updates:
        return False
    impl.api._queue_scene_message(SceneNodeUpdateMessage(impl.name, updates))
    for name in updates:  # the handle's own invariants between props (as viser's setter runs them)
        handle._on_prop_assigned(name)
    return True


def _set_position(handle: Any, position: np.ndarray) -> None:
    """``handle.position = position``, without viser's cast through ``typing`` and its ``np.allclose``: the
    message is sent when the position changed at all (the end effector's marker, every frame the arm moves)."""
    impl = handle._impl
    if impl.removed:
        raise RuntimeError(f"Cannot assign to a removed {type(handle).__name__}.")
    value = np.asarray(position, dtype=np.float64)
    if np.array_equal(value, impl.position):
        return
    impl.position[:] = value
    impl.api._queue_scene_message(SetPositionMessage(impl.name, (float(value[0]), float(value[1]), float(value[2]))))


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton products of quaternions (wxyz), row by row: ``a`` (k, 4) times ``b`` (k, 4)."""
    aw, ax, ay, az = a.T
    bw, bx, by, bz = b.T
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=1,
    )


class _Poser:
    """Poses a list of batches from an ``MjData`` with one numpy pass over all their instances.

    A frame's cost is mostly per numpy call and per message, not per instance: the instances of
    every batch are gathered, offset and turned at once, then sent in one message per batch.
    """

    def __init__(self, model: mujoco.MjModel, batches: list[_Batch]) -> None:
        self.batches = batches
        self._sites = any(b.sites for b in batches)
        # Rows of geom_xpos, then of site_xpos (after the geoms') when a batch is of sites.
        rows = [b.geoms + (model.ngeom if b.sites else 0) for b in batches]
        self._rows = np.concatenate(rows) if rows else np.zeros(0, dtype=int)
        self._z = np.concatenate([b.z_offset for b in batches]) if batches else np.zeros(0)
        self._any_z = bool(self._z.any())
        self._bodies = np.concatenate([b.bodies for b in batches]) if batches else np.zeros(0, dtype=int)
        self._quats = np.concatenate([b.quats for b in batches]) if batches else np.zeros((0, 4))
        ends = np.cumsum([len(b.geoms) for b in batches])
        self._slices = [slice(int(e - len(b.geoms)), int(e)) for b, e in zip(batches, ends)]

    def pose(self, d: mujoco.MjData) -> None:
        """Pose every batch from ``d`` (after ``mj_kinematics``): one message per batch that moved.

        The orientations are the bodies' (``xquat``) times the geoms' own: what ``mj_kinematics`` turns
        into ``geom_xmat``, without converting matrices back to quaternions (most of a frame's cost before).
        """
        if not self.batches:
            return
        if self._sites:
            xpos, xmat = np.concatenate((d.geom_xpos, d.site_xpos)), np.concatenate((d.geom_xmat, d.site_xmat))
        else:
            xpos, xmat = d.geom_xpos, d.geom_xmat
        pos = xpos[self._rows]
        if self._any_z:  # along each geom's z axis: the third column of its rotation
            pos += xmat[self._rows][:, 2::3] * self._z[:, None]
        wxyz = _quat_mul(d.xquat[self._bodies], self._quats)
        for b, sl in zip(self.batches, self._slices):
            set_props(b.handle, batched_positions=pos[sl], batched_wxyzs=wxyz[sl])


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
        self._root = server.scene.add_frame("/petc", show_axes=False)
        self._arm_batches, geoms, sites = self._build_arm()
        # mjviser draws the rest (the fixed bodies, the floor, the environment light, any moving geom of a
        # kind the arm's batches do not draw), from its own copy: the geoms drawn here are made transparent
        # in it (mjviser skips those) and the sites put in a hidden group.
        mj_model = copy.deepcopy(m)
        mj_model.geom_rgba[geoms, 3] = 0.0
        mj_model.site_group[sites] = 5
        self._mj = ViserMujocoScene(server, mj_model, num_envs=1)
        self._mj.camera_tracking_enabled = False
        moving = [g for g in range(m.ngeom) if not is_fixed_body(m, int(m.geom_bodyid[g]))]
        self._mj_moving = any(mj_model.geom_rgba[g, 3] > 0 and m.geom_group[g] <= 2 for g in moving)
        """Whether mjviser draws a moving geom (then posed by ``update_from_mjdata``, a message per body)."""
        self._nq = int(m.nq)
        site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "ee")
        self._ee_site = int(site) if site >= 0 else None
        self._ee_body = int(m.nbody - 1)
        self._batches = self._build_ghost("ghost", _GHOST_RGB, _GHOST_OPACITY)
        self._pin_batches = self._build_ghost("ghost_a", _PINNED_RGB, _PINNED_OPACITY)
        for b in self._pin_batches:
            b.handle.visible = False
        self._arm_poser, self._ghost_poser, self._pin_poser = (
            _Poser(m, b) for b in (self._arm_batches, self._batches, self._pin_batches)
        )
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
        # The newest chunk's points (the first _trail_n rows of each buffer; the rest repeats the newest point).
        self._trail_buf = {name: np.zeros((TRAIL_CHUNK + 1, 3), dtype=np.float32) for name in self._trail_h}
        self._trail_seg = np.zeros((TRAIL_CHUNK, 2, 3), dtype=np.float32)  # the chunk's segments, built in place
        self._trail_n = 0
        self._trail_slot = 0  # the chunk being drawn
        self._trail_stale = False  # chunks of an earlier run still drawn (cleared with the next point)
        self._last_q: np.ndarray | None = None
        self._last_qr: np.ndarray | None = None
        self._last_pulse = -1.0
        self._last_lim: tuple[np.ndarray, np.ndarray] | None = None  # q_lo, q_hi of the ring colours sent
        self._last_colors: np.ndarray | None = None  # the ring colours sent
        self._last_ee: tuple[tuple[int, ...], float] | None = None  # the marker's colour and scale sent

    # -- building -------------------------------------------------------------

    def _build_arm(self) -> tuple[list[_Batch], list[int], list[int]]:
        """The arm's moving geoms and sites as batched meshes: one handle per shape and colour (or mesh).

        Each is drawn as mjviser would (its meshes, colours and GLB material: flat shading) but posed in
        one message per handle whatever the body count. Returns the batches and the geom and site ids drawn.
        """
        m = self.model
        G = mujoco.mjtGeom
        items: dict[tuple[Any, ...], list[tuple[int, float, tuple[float, float, float]]]] = {}
        geoms: list[int] = []
        for g in range(m.ngeom):
            if is_fixed_body(m, int(m.geom_bodyid[g])) or m.geom_rgba[g, 3] == 0 or m.geom_group[g] > 2:
                continue
            t, sz, rgba = int(m.geom_type[g]), m.geom_size[g], _geom_rgba(m, g)
            if t == G.mjGEOM_MESH:
                key = ("mesh", int(m.geom_dataid[g]), int(m.geom_matid[g]), rgba)
                items.setdefault(key, []).append((g, 0.0, (1.0, 1.0, 1.0)))
            elif t in _SHAPE_OF:
                for kind, z, scale in _parts(t, sz):
                    items.setdefault(("geom", kind, rgba), []).append((g, z, scale))
            else:  # a plane, height field, ...: mjviser's
                continue
            geoms.append(g)
        sites: list[int] = []
        for i in range(m.nsite):
            if is_fixed_body(m, int(m.site_bodyid[i])) or m.site_group[i] > 2 or int(m.site_type[i]) not in _SHAPE_OF:
                continue
            rgba = m.site_rgba[i] if np.any(m.site_rgba[i] != 0) else np.array([0.5, 0.5, 0.5, 1.0])
            rgba8 = tuple(int(c) for c in (np.clip(rgba, 0, 1) * 255).astype(np.uint8))
            for kind, z, scale in _parts(int(m.site_type[i]), m.site_size[i]):
                items.setdefault(("site", kind, rgba8), []).append((i, z, scale))
            sites.append(i)
        batches = []
        for n, (key, its) in enumerate(items.items()):
            k = len(its)
            if key[0] == "mesh":
                mesh = mujoco_mesh_to_trimesh(m, its[0][0])
                lod_ratio = 1000.0 / mesh.vertices.shape[0]  # as mjviser: a lower level of detail for large meshes
                lod: Any = ((2.0, lod_ratio),) if lod_ratio < 0.5 else "off"
                scales = None
            else:
                mesh = _unit_mesh(key[1]).copy()
                mesh.visual = trimesh.visual.ColorVisuals(
                    vertex_colors=np.tile(np.array(key[2], np.uint8), (len(mesh.vertices), 1))
                )
                lod, scales = "off", np.array([it[2] for it in its], dtype=np.float32)
            handle = self.server.scene.add_batched_meshes_trimesh(
                f"/petc/arm/{n}_{key[0]}_{key[1]}",
                mesh,
                batched_wxyzs=np.tile([1.0, 0.0, 0.0, 0.0], (k, 1)),
                batched_positions=np.zeros((k, 3)),
                batched_scales=scales,
                lod=lod,
            )
            batches.append(_Batch.of(m, handle, [it[0] for it in its], [it[1] for it in its], sites=key[0] == "site"))
        return batches, geoms, sites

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
            batches.append(_Batch.of(m, handle, [it[0] for it in items], [it[1] for it in items]))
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
            rings: dict[str, np.ndarray] = {}  # the rings' changes, sent in one message
            if moved:
                arm_moved = self._last_q is None or not np.array_equal(q, self._last_q)
                ref_moved = self._last_qr is None or not np.array_equal(q_ref, self._last_qr)
                d.qpos[:] = q
                dr.qpos[:] = q_ref
                if arm_moved:
                    mujoco.mj_kinematics(m, d)
                    self._arm_poser.pose(d)
                    if self._mj_moving:
                        self._mj.update_from_mjdata(d)
                    # Rings: at the joint anchors, around the joint axes.
                    rings["batched_positions"] = d.xanchor[self._jnt]
                    rings["batched_wxyzs"] = _z_to(d.xaxis[self._jnt])
                    _set_position(self._ee, self._ee_pos(d))
                if ref_moved:  # the reference holds still past its end: its ghost is not resent
                    mujoco.mj_kinematics(m, dr)
                    self._ghost_poser.pose(dr)
                self._append_trails()
                self._last_q, self._last_qr = q.copy(), q_ref.copy()
            if len(q_lo) == len(self._jnt):  # coloured by margin: sent only when a colour changes
                rings["batched_colors"] = margin_colors(q, np.asarray(q_lo), np.asarray(q_hi))
            if rings:
                set_props(self._rings, **rings)
            self._last_lim = (np.array(q_lo, dtype=float), np.array(q_hi, dtype=float))
            rgb = _EE_IDLE_RGB + (_EE_FLASH_RGB - _EE_IDLE_RGB) * min(1.0, flash)
            rgb = rgb + (_EE_RATE_RGB - rgb) * min(1.0, rate)
            ee = (tuple(int(c) for c in rgb), 1.0 + 0.8 * min(1.0, flash) + 1.2 * min(1.0, rate))
            if ee != self._last_ee:
                set_props(self._ee, color=ee[0], scale=ee[1])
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
            self._pin_poser.pose(d)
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
        self._trail_n = 0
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

    def _append_trails(self) -> None:
        """Add the end effector's point to each trail; send the newest chunk only."""
        if self._trail_stale:  # a new run: empty every chunk once
            empty = np.zeros((TRAIL_CHUNK, 2, 3), dtype=np.float32)
            for handles in self._trail_h.values():
                for h in handles:
                    set_props(h, points=empty)
            self._trail_stale = False
        n = self._trail_n
        seg = self._trail_seg
        for (name, handles), d in zip(self._trail_h.items(), (self._data, self._ref)):
            p = self._trail_buf[name]
            p[n:] = self._ee_pos(d)  # the newest point, and the padding after it (zero-length segments)
            seg[:, 0], seg[:, 1] = p[:-1], p[1:]
            set_props(handles[self._trail_slot], points=seg)  # (copied there)
        self._trail_n = n + 1
        if self._trail_n == TRAIL_CHUNK + 1:  # the next chunk (the oldest, reused) starts where this one ends
            self._trail_slot = (self._trail_slot + 1) % self._trail_chunks
            for p in self._trail_buf.values():
                p[0] = p[-1]
            self._trail_n = 1
