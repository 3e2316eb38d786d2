"""The project's robot models: MJCF written from the published numeric facts.

``server/engine/models/robot_facts.yaml`` holds the numbers (kinematics, inertias,
joint ranges, damping, torque limits) with their sources; this module turns
them into three MJCF files, committed beside it:

- ``iiwa14``: KUKA LBR iiwa 14 R820, Menagerie/Drake inertial set.
- ``iiwa14_authors``: the same kinematics and COM positions, with the masses
  and principal inertias of the paper's first author's ROS 2 package
  (principal axes aligned with the link frames) and viscous damping 0.5.
- ``fr3``: Franka Research 3, Menagerie inertial set with the identified
  joint damping, armature and friction.

Each model has torque (``motor``) actuators whose ``ctrlrange`` is the real
torque limit, a site ``ee`` at the flange, a keyframe ``home``, capsule
geometry that neither collides nor contributes mass
(``inertiafromgeom="false"``), and a fixed base.

Regenerate the committed files with ``python -m server.engine.robots``; a test
checks that they equal :func:`mjcf`.
"""

from __future__ import annotations

import argparse
import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

__all__ = [
    "MODELS",
    "MODELS_DIR",
    "FACTS_PATH",
    "LinkFacts",
    "RobotFacts",
    "load_facts",
    "robot_facts",
    "check_model_name",
    "model_path",
    "mjcf",
    "mjcf_number",
    "mjcf_vector",
    "write_models",
    "main",
]

MODELS: tuple[str, ...] = ("iiwa14", "iiwa14_authors", "fr3")
"""Names of the robot models, as accepted by :func:`mjcf` and the plant."""

MODELS_DIR = Path(__file__).resolve().parent / "models"
FACTS_PATH = MODELS_DIR / "robot_facts.yaml"

# [s] Default MuJoCo timestep written into each file; the plant overrides it.
_TIMESTEP = {"iiwa14": 1e-4, "iiwa14_authors": 1e-4, "fr3": 1e-3}


@dataclass(frozen=True)
class LinkFacts:
    """One moving link and the hinge joint at its origin.

    Attributes:
        name: Body name.
        parent: Parent body name.
        parent_pos: [m] Link frame origin in the parent frame.
        parent_quat: [-] Link frame orientation in the parent frame (w, x, y, z), normalised.
        joint: Joint name.
        joint_axis: [-] Joint axis in the link frame.
        joint_range: [rad] (lo, hi).
        mass: [kg]
        com: [m] Centre of mass in the link frame.
        inertial_quat: [-] Principal-axes frame in the link frame (w, x, y, z), normalised.
        diaginertia: [kg m^2] Principal moments about the COM.
    """

    name: str
    parent: str
    parent_pos: tuple[float, float, float]
    parent_quat: tuple[float, float, float, float]
    joint: str
    joint_axis: tuple[float, float, float]
    joint_range: tuple[float, float]
    mass: float
    com: tuple[float, float, float]
    inertial_quat: tuple[float, float, float, float]
    diaginertia: tuple[float, float, float]


@dataclass(frozen=True)
class RobotFacts:
    """Everything the MJCF writer needs about one robot model.

    Attributes:
        name: Model name, one of :data:`MODELS`.
        base: Name of the fixed base body.
        base_inertial: (mass [kg], com [m], diaginertia [kg m^2]) of the base, or None
            when the source gives none (irrelevant for a fixed base).
        links: The moving links, base to flange.
        ee_pos: [m] Flange (attachment site) position in the last link's frame.
        damping: [N m s/rad] Viscous joint damping, shape (n,).
        armature: [kg m^2] Reflected rotor inertia, shape (n,).
        frictionloss: [N m] Dry joint friction, shape (n,).
        torque_limit: [N m] Symmetric torque limit, shape (n,).
        velocity_limit: [rad/s] shape (n,); not written into the MJCF (MuJoCo has none).
        home_qpos: [rad] The ``home`` keyframe.
        timestep: [s] Default timestep of the file.
        source: Where the numbers come from (written as a comment).
    """

    name: str
    base: str
    base_inertial: tuple[float, tuple[float, ...], tuple[float, ...]] | None
    links: tuple[LinkFacts, ...]
    ee_pos: tuple[float, float, float]
    damping: tuple[float, ...]
    armature: tuple[float, ...]
    frictionloss: tuple[float, ...]
    torque_limit: tuple[float, ...]
    velocity_limit: tuple[float, ...]
    home_qpos: tuple[float, ...]
    timestep: float
    source: str

    @property
    def n(self) -> int:
        return len(self.links)

    @property
    def joint_names(self) -> tuple[str, ...]:
        return tuple(link.joint for link in self.links)

    @property
    def ee_link(self) -> str:
        return self.links[-1].name


def check_model_name(name: str) -> str:
    """Return ``name`` or raise a ValueError that lists the valid model names."""
    if name not in MODELS:
        raise ValueError(f"unknown robot model {name!r}; valid names: {', '.join(MODELS)}")
    return name


@functools.lru_cache(maxsize=4)
def _load_facts_cached(path: str) -> dict[str, Any]:
    with open(path, encoding="utf-8") as f:
        return yaml.safe_load(f)


def load_facts(path: str | Path | None = None) -> dict[str, Any]:
    """The raw facts file as a dict (cached; do not mutate).

    Args:
        path: Facts YAML; default :data:`FACTS_PATH` (the project's facts file).
    """
    return _load_facts_cached(str(Path(path or FACTS_PATH).resolve()))


def _unit_quat(q: Sequence[float]) -> tuple[float, float, float, float]:
    norm = math.sqrt(sum(float(x) ** 2 for x in q))
    if len(q) != 4 or norm == 0.0:
        raise ValueError(f"bad quaternion {list(q)}")
    return tuple(float(x) / norm for x in q)  # type: ignore[return-value]


def _floats(x: Sequence[float]) -> tuple[float, ...]:
    return tuple(float(v) for v in x)


def robot_facts(name: str, facts: dict[str, Any] | None = None) -> RobotFacts:
    """Parse the facts of one model.

    Args:
        name: One of :data:`MODELS`.
        facts: A raw facts dict (see :func:`load_facts`); default the project copy.

    Raises:
        ValueError: Unknown ``name`` (the message lists the valid names).
    """
    check_model_name(name)
    facts = facts if facts is not None else load_facts()
    # iiwa14_authors only lists masses/inertias; kinematics, ranges, COMs and
    # the home pose are those of iiwa14 (the facts say the frames were verified equal).
    kin = facts["fr3" if name == "fr3" else "iiwa14"]
    own = facts[name]
    links = []
    for i, lk in enumerate(kin["links"]):
        if name == "iiwa14_authors":
            ak = own["links"][i]
            if ak["name"] != lk["name"] or _floats(ak["com"]) != _floats(lk["com"]):
                raise ValueError(f"iiwa14_authors link {i} ({ak['name']}) does not match iiwa14 ({lk['name']})")
            mass, com, iquat, diag = ak["mass"], ak["com"], (1.0, 0.0, 0.0, 0.0), ak["diaginertia"]
        else:
            mass, com, iquat, diag = lk["mass"], lk["com"], lk["inertial_quat"], lk["diaginertia"]
        links.append(
            LinkFacts(
                name=lk["name"],
                parent=lk["parent"],
                parent_pos=_floats(lk["parent_pos"]),  # type: ignore[arg-type]
                parent_quat=_unit_quat(lk["parent_quat"]),
                joint=lk["joint"],
                joint_axis=_floats(lk["joint_axis"]),  # type: ignore[arg-type]
                joint_range=_floats(lk["joint_range"]),  # type: ignore[arg-type]
                mass=float(mass),
                com=_floats(com),  # type: ignore[arg-type]
                inertial_quat=_unit_quat(iquat),
                diaginertia=_floats(diag),  # type: ignore[arg-type]
            )
        )
    bb = own.get("base_body", kin["base_body"])
    base_inertial = None
    if "mass" in bb:
        base_inertial = (float(bb["mass"]), _floats(bb["com"]), _floats(bb["diaginertia"]))
    site = own.get("attachment_site") or own.get("ee_frame")
    if site["link"] != links[-1].name:
        raise ValueError(f"{name}: the flange site is on {site['link']}, expected the last link {links[-1].name}")
    n = len(links)
    zeros = (0.0,) * n

    def vec(key: str, default: tuple[float, ...] | None = None) -> tuple[float, ...]:
        v = own.get(key)
        if v is None:
            if default is None:
                raise ValueError(f"{name}: facts have no {key}")
            return default
        v = _floats(v)
        if len(v) != n:
            raise ValueError(f"{name}.{key} has {len(v)} values, expected {n}")
        return v

    src = own["source"]
    source = src if isinstance(src, str) else src.get("kinematics_inertia", "")
    return RobotFacts(
        name=name,
        base=bb.get("name", kin["base_body"]["name"]),
        base_inertial=base_inertial,
        links=tuple(links),
        ee_pos=_floats(site["pos"]),  # type: ignore[arg-type]
        damping=vec("joint_damping", zeros),
        armature=vec("joint_armature", zeros),
        frictionloss=vec("joint_frictionloss", zeros),
        torque_limit=vec("torque_limit"),
        velocity_limit=vec("velocity_limit"),
        home_qpos=_floats(kin["home_qpos"]),
        timestep=_TIMESTEP[name],
        source=source,
    )


# ----------------------------------------------------------------------------
# MJCF writer

# Colours (rgba) and sizes [m] of the visual geometry.
_STYLE = {
    "iiwa": {
        "link_rgba": "1 0.45 0.05 1",
        "joint_rgba": "0.55 0.55 0.58 1",
        "base_rgba": "0.45 0.45 0.48 1",
        "link_r": 0.055,
        "joint_r": 0.068,
        "joint_hl": 0.06,
        "flange_r": 0.04,
    },
    "fr3": {
        "link_rgba": "0.95 0.95 0.95 1",
        "joint_rgba": "0.2 0.2 0.22 1",
        "base_rgba": "0.2 0.2 0.22 1",
        "link_r": 0.045,
        "joint_r": 0.058,
        "joint_hl": 0.055,
        "flange_r": 0.035,
    },
}


def mjcf_number(x: float) -> str:
    """Shortest round-trip text of a float (integers without ``.0``).

    Full precision matters: pinocchio must load the very same numbers that
    MuJoCo compiles (``MjSpec.to_xml`` would write only 6 significant digits).
    """
    x = float(x)
    if x == 0.0:
        return "0"  # also folds -0.0
    if x.is_integer() and abs(x) < 1e15:
        return str(int(x))
    return repr(x)


_num = mjcf_number


def mjcf_vector(xs: Sequence[float]) -> str:
    """Space-separated :func:`mjcf_number` of each element."""
    return " ".join(_num(x) for x in xs)


_vec = mjcf_vector


def _is_identity(q: Sequence[float]) -> bool:
    return tuple(q) == (1.0, 0.0, 0.0, 0.0)


def mjcf(name: str, facts: dict[str, Any] | None = None) -> str:
    """The MJCF text of one model.

    Args:
        name: One of :data:`MODELS`.
        facts: A raw facts dict; default the project copy.

    Returns:
        The XML, deterministic (the committed file is exactly this text).
    """
    rf = robot_facts(name, facts)
    st = _STYLE["fr3" if name == "fr3" else "iiwa"]
    out: list[str] = []
    w = out.append
    w(f'<mujoco model="{name}">')
    w("  <!-- Generated by `python -m server.engine.robots` from server/engine/models/robot_facts.yaml; do not edit. -->")
    w(f"  <!-- Kinematics/inertia: {rf.source.replace('--', '-')} -->")
    w('  <compiler angle="radian" inertiafromgeom="false" autolimits="true"/>')
    w(f'  <option timestep="{_num(rf.timestep)}" integrator="implicitfast"/>')
    w("")
    w("  <default>")
    # No contacts anywhere (the study has none); geoms are visual only and,
    # with inertiafromgeom="false", carry no mass.
    w('    <geom contype="0" conaffinity="0" group="1"/>')
    w("  </default>")
    w("")
    w("  <worldbody>")
    w('    <light name="top" pos="0 0 2.5" dir="0 0 -1" directional="true"/>')
    w('    <geom name="floor" type="plane" size="1.5 1.5 0.05" rgba="0.82 0.84 0.86 1" group="0"/>')

    # Base (fixed: no joint) and then the chain, one nesting level per link.
    indent = "    "
    w(f'{indent}<body name="{rf.base}">')
    if rf.base_inertial is not None:
        m, com, diag = rf.base_inertial
        w(f'{indent}  <inertial pos="{_vec(com)}" mass="{_num(m)}" diaginertia="{_vec(diag)}"/>')
    else:
        # The source gives none (irrelevant for a fixed base), but pinocchio's
        # MJCF parser needs an inertial on every body: a massless placeholder.
        w(f'{indent}  <inertial pos="0 0 0" mass="0" diaginertia="0 0 0"/>')
    # A pedestal up to the first joint (both arms' first joint sits straight above the base origin).
    hz = round(rf.links[0].parent_pos[2] / 2, 6) if rf.links[0].parent_pos[2] > 0 else 0.02
    w(
        f'{indent}  <geom name="{rf.base}_geom" type="cylinder" size="{_num(round(st["joint_r"] * 1.1, 6))} {_num(hz)}" '
        f'pos="0 0 {_num(hz)}" rgba="{st["base_rgba"]}"/>'
    )
    for i, lk in enumerate(rf.links):
        indent += "  "
        if i > 0 and lk.parent != rf.links[i - 1].name:
            raise ValueError(f"{name}: {lk.name}'s parent {lk.parent} is not the previous link")
        quat = "" if _is_identity(lk.parent_quat) else f' quat="{_vec(lk.parent_quat)}"'
        w(f'{indent}<body name="{lk.name}" pos="{_vec(lk.parent_pos)}"{quat}>')
        w(
            f'{indent}  <inertial pos="{_vec(lk.com)}" quat="{_vec(lk.inertial_quat)}" mass="{_num(lk.mass)}" '
            f'diaginertia="{_vec(lk.diaginertia)}"/>'
        )
        w(
            f'{indent}  <joint name="{lk.joint}" type="hinge" axis="{_vec(lk.joint_axis)}" '
            f'range="{_vec(lk.joint_range)}" limited="true" damping="{_num(rf.damping[i])}" '
            f'armature="{_num(rf.armature[i])}" frictionloss="{_num(rf.frictionloss[i])}"/>'
        )
        # A joint housing: a cylinder along the joint axis (every axis is z in the facts).
        last = i == rf.n - 1
        r_j = round(st["flange_r"] * 1.2, 6) if last else st["joint_r"]
        w(
            f'{indent}  <geom name="{lk.name}_joint" type="cylinder" size="{_num(r_j)} {_num(st["joint_hl"])}" '
            f'rgba="{st["joint_rgba"]}"/>'
        )
        # The link: a capsule from this joint to the next one (or to the flange).
        tip = rf.ee_pos if last else rf.links[i + 1].parent_pos
        if math.dist(tip, (0.0, 0.0, 0.0)) > 1e-6:
            r = st["flange_r"] if last else st["link_r"]
            w(
                f'{indent}  <geom name="{lk.name}_link" type="capsule" size="{_num(r)}" '
                f'fromto="0 0 0 {_vec(tip)}" rgba="{st["link_rgba"]}"/>'
            )
        if last:
            w(f'{indent}  <site name="ee" pos="{_vec(rf.ee_pos)}" size="0.012" rgba="0.9 0.1 0.1 1"/>')
    for i in range(rf.n, -1, -1):
        w(f"{'    ' + '  ' * i}</body>")
    w("  </worldbody>")
    w("")
    w("  <actuator>")
    for lk, lim in zip(rf.links, rf.torque_limit):
        w(f'    <motor name="{lk.joint}" joint="{lk.joint}" gear="1" ctrllimited="true" ctrlrange="{_num(-lim)} {_num(lim)}"/>')
    w("  </actuator>")
    w("")
    w("  <keyframe>")
    w(f'    <key name="home" qpos="{_vec(rf.home_qpos)}" ctrl="{_vec((0.0,) * rf.n)}"/>')
    w("  </keyframe>")
    w("</mujoco>")
    return "\n".join(out) + "\n"


def model_path(name: str) -> Path:
    """Path of the committed MJCF of model ``name``."""
    return MODELS_DIR / f"{check_model_name(name)}.xml"


def write_models(out_dir: str | Path | None = None, names: Sequence[str] = MODELS) -> list[Path]:
    """Write the MJCF files; return their paths.

    Args:
        out_dir: Target directory; default :data:`MODELS_DIR` (the committed files).
        names: Models to write.
    """
    d = Path(out_dir) if out_dir is not None else MODELS_DIR
    d.mkdir(parents=True, exist_ok=True)
    paths = []
    for name in names:
        p = d / f"{check_model_name(name)}.xml"
        p.write_text(mjcf(name), encoding="utf-8")
        paths.append(p)
    return paths


def main(argv: Sequence[str] | None = None) -> int:
    """Regenerate ``server/engine/models/*.xml`` from the facts."""
    ap = argparse.ArgumentParser(prog="python -m server.engine.robots", description=main.__doc__)
    ap.add_argument("--out", default=None, help="output directory (default: server/engine/models)")
    args = ap.parse_args(argv)
    for p in write_models(args.out):
        print(p)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
