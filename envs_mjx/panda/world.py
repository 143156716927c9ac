"""The Panda table-top scene as MJCF: one slot structure for every instance.

Built from the Menagerie ``mjx_scene.xml`` (``mjx_panda.xml`` on a plane; primitive collision
geometry), from ``envs_mjx.menagerie`` (shipped in the package). Added: a table top (the
scene's plane collides, a box is what cameras see), typed free-body object slots, three containers
(plate, bowl, open box) and a cabinet whose drawer slides on a joint.

Why the structure looks like this:
- MJX enumerates candidate contact pairs at put_model time from contype/conaffinity, so the pair
  count is what costs. Three bits: environment, object, gripper. Objects meet everything; the
  gripper (hand capsule and two finger pads, as Menagerie) meets objects, the table, the drawer
  front and its handle; environment parts never meet each other or the robot's links.
  Menagerie's collision meshes are contype 0 anyway; they are dropped so the camera may see the
  robot's primitive geoms (group 3) without casting rays at meshes.
- Objects have condim 3 (sliding friction) and a small angular damping on their free joints in
  place of condim 6's torsional and rolling friction: with condim 3 alone a released sphere or a
  capsule on its side keeps rolling, off plates and block tops (the oracle expert's L1 success
  56 %). The damping stops a pushed sphere sooner than rolling friction did, keeps the
  oracle where condim 6 had it (92 / 98 % on L1 / L2 against 88 / 96 %, on MJX as on the C
  engine) and cuts MJX's constraint rows from 431 to 139 (``bench/arm_physics.py``).
- Per-instance data is confined to LAYOUT_FIELDS: container poses are body_pos of static bodies,
  fruit sizes are sphere/capsule geom_size (box sizes would be frozen into MJX's convex meshes),
  colours are geom_rgba; object poses and the drawer's slide are initial qpos.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import mujoco
import numpy as np

from envs_mjx.menagerie import menagerie_dir as _menagerie_dir
from envs_mjx.panda import constants as C

LAYOUT_FIELDS = ("body_pos", "geom_size", "geom_rgba", "geom_rbound", "geom_aabb")
HOME = np.array([0.0, 0.3, 0.0, -1.57079, 0.0, 2.0, -0.7853, 0.04, 0.04])  # Menagerie's "home"
HOME_CTRL = np.array([0.0, 0.3, 0.0, -1.57079, 0.0, 2.0, -0.7853, 0.04])
ROBOT = "franka_emika_panda"
SCENE_GEOMGROUP = (1, 1, 0, 1, 0, 0)  # table (0), scene (1), robot primitives (3); no meshes (2)

_BOX, _SPHERE, _CAPSULE = mujoco.mjtGeom.mjGEOM_BOX, mujoco.mjtGeom.mjGEOM_SPHERE, mujoco.mjtGeom.mjGEOM_CAPSULE
_TYPES = {"sphere": _SPHERE, "capsule": _CAPSULE, "box": _BOX}


def menagerie_dir():
    return _menagerie_dir(ROBOT)


@dataclass(frozen=True)
class Slots:
    """Ids in the compiled model."""

    object_body: tuple  # [N_OBJECTS]
    object_geom: tuple
    object_qadr: tuple  # qpos address of each free joint (xyz, then wxyz)
    container_body: tuple  # in CONTAINER_NAMES order
    container_geoms: tuple  # per container: its geom ids
    cabinet_geoms: tuple
    drawer_geoms: tuple
    handle: int
    drawer_body: int
    drawer_qadr: int
    table: int
    plane: int
    hand_body: int
    agentview_body: int
    robot_geoms: tuple  # primitives the camera may see


def _quat_z(a):
    return np.array([math.cos(a / 2), 0.0, 0.0, math.sin(a / 2)])


def _mul(a, b):
    out = np.zeros(4)
    mujoco.mju_mulQuat(out, np.asarray(a, float), np.asarray(b, float))
    return out


def look_quat(pos, target) -> np.ndarray:
    """Quaternion of a frame whose x axis points from pos to target, z as up as possible."""
    f = np.asarray(target, float) - np.asarray(pos, float)
    f /= np.linalg.norm(f)
    yaw, pitch = math.atan2(f[1], f[0]), math.asin(-f[2])
    qy = np.array([math.cos(pitch / 2), 0.0, math.sin(pitch / 2), 0.0])
    return _mul(_quat_z(yaw), qy)


def _box(body, name, half, pos, rgb, contype=C.BIT_ENV, conaffinity=0, group=1):
    return body.add_geom(name=name, type=_BOX, size=list(half), pos=list(pos), rgba=[*rgb, 1],
                         contype=contype, conaffinity=conaffinity, group=group, condim=3,
                         friction=[1.0, 0.005, 0.0001])


def _container(wb, name):
    inner, floor_t, wall_h, wall_t, rgb = C.CONTAINERS[name]
    body = wb.add_body(name=name, pos=[0.5, 0.0, 0.0])
    outer = inner + wall_t
    _box(body, f"{name}_floor", (outer, outer, floor_t / 2), (0, 0, floor_t / 2), rgb)
    if wall_h > 0:
        z = floor_t + wall_h / 2
        for k, (dx, dy) in enumerate(((1, 0), (-1, 0), (0, 1), (0, -1))):
            half = (wall_t / 2, outer, wall_h / 2) if dx else (outer, wall_t / 2, wall_h / 2)
            _box(body, f"{name}_wall{k}", half, (dx * (inner + wall_t / 2), dy * (inner + wall_t / 2), z), rgb)


def _cabinet(wb):
    hx, hy, hz = C.CABINET_HALF
    w = C.CABINET_WALL
    cab = wb.add_body(name="cabinet", pos=list(C.CABINET_POS))
    rgb = C.CABINET_RGB
    _box(cab, "cabinet_top", (hx, hy, w / 2), (0, 0, 2 * hz - w / 2), rgb)
    _box(cab, "cabinet_side0", (hx, w / 2, hz), (0, hy - w / 2, hz), rgb)
    _box(cab, "cabinet_side1", (hx, w / 2, hz), (0, -(hy - w / 2), hz), rgb)
    _box(cab, "cabinet_back", (w / 2, hy, hz), (hx - w / 2, 0, hz), rgb)
    ix, iy = C.DRAWER_INNER
    t, h = 0.01, C.DRAWER_WALL_H
    # the face above the drawer: closed, the drawer's inside is out of every camera's view
    face_lo = C.DRAWER_FLOOR_Z + h + 0.025
    _box(cab, "cabinet_face", (w / 2, hy, (2 * hz - face_lo) / 2), (-(hx - w / 2), 0, (2 * hz + face_lo) / 2), rgb)
    drw = cab.add_body(name="drawer", pos=[0.0, 0.0, C.DRAWER_FLOOR_Z])
    drw.add_joint(name="drawer_slide", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[-1, 0, 0],
                  range=list(C.DRAWER_RANGE), damping=8.0, armature=0.05)
    drw.explicitinertial = True
    drw.mass = 0.6
    drw.inertia = [0.004, 0.004, 0.006]
    rgb = C.DRAWER_RGB
    _box(drw, "drawer_floor", (ix + t, iy + t, t / 2), (0, 0, -t / 2), rgb)
    _box(drw, "drawer_front", (t / 2, hy - w, h / 2 + 0.01), (-(ix + t / 2), 0, h / 2 + 0.005), rgb,
         conaffinity=C.BIT_GRIPPER)
    _box(drw, "drawer_back", (t / 2, iy + t, h / 2), (ix + t / 2, 0, h / 2), rgb)
    _box(drw, "drawer_side0", (ix, t / 2, h / 2), (0, iy + t / 2, h / 2), rgb)
    _box(drw, "drawer_side1", (ix, t / 2, h / 2), (0, -(iy + t / 2), h / 2), rgb)
    # The handle bar runs along y in front of the drawer; only the gripper meets it.
    drw.add_geom(name="handle", type=_CAPSULE, size=[C.HANDLE_RADIUS, C.HANDLE_HALF_LEN, 0],
                 pos=[-(ix + t) - 0.035, 0, h / 2], quat=[math.cos(math.pi / 4), math.sin(math.pi / 4), 0, 0],
                 rgba=[*C.HANDLE_RGB, 1], contype=0, conaffinity=C.BIT_GRIPPER, group=1, condim=3)
    for k, y in enumerate((-C.HANDLE_HALF_LEN, C.HANDLE_HALF_LEN)):  # the bar's posts (camera only)
        _box(drw, f"handle_post{k}", (0.0175, 0.006, 0.006), (-(ix + t) - 0.0175, y, h / 2), C.HANDLE_RGB,
             contype=0)


def _objects(wb):
    for k, (slot, kind) in enumerate(C.OBJECT_SLOTS):
        body = wb.add_body(name=slot, pos=[0.4, 0.1 * k, 0.1])
        body.add_freejoint(name=f"{slot}_free")
        size = [C.BLOCK_HALF] * 3 if kind == "box" else ([0.03, 0, 0] if kind == "sphere" else [0.02, 0.03, 0])
        body.add_geom(name=slot, type=_TYPES[kind], size=size, rgba=[1, 1, 1, 1], mass=C.OBJECT_MASS,
                      contype=C.BIT_OBJECT, conaffinity=C.BIT_ENV | C.BIT_OBJECT | C.BIT_GRIPPER,
                      condim=3, friction=[1.0, 0.03, 0.003], solref=[0.01, 1], group=1)


@lru_cache(maxsize=None)
def build_model() -> tuple[mujoco.MjModel, Slots]:
    spec = mujoco.MjSpec.from_file(str(menagerie_dir() / "mjx_scene.xml"))
    spec.modelname = "panda_arena"
    spec.option.timestep = C.TIMESTEP
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    # Menagerie's commented-out MJX option line: one Newton iteration (the scene's default) lets
    # a capsule lying on the table chatter and jump at this timestep (and sent 6 of 16 instances
    # to NaN); three keep resting objects within 1.3 mm.
    spec.option.iterations, spec.option.ls_iterations = 3, 5
    for g in list(spec.geoms):
        if g.type == mujoco.mjtGeom.mjGEOM_MESH and g.group == 3:  # contype-0 collision meshes
            spec.delete(g)
        elif g.name in ("hand_capsule", "left_finger_pad", "right_finger_pad"):
            g.contype, g.conaffinity = C.BIT_GRIPPER, 0
        elif g.name == "floor":
            g.contype, g.conaffinity, g.group = C.BIT_ENV, C.BIT_GRIPPER, 4
    # MJX only: the C engine ignores these. Each collision function keeps its 16 closest candidate
    # pairs (bounding spheres) of the ~170; 32 contacts per condim (Menagerie's 12 drops resting
    # contacts once six objects lie on the table, and MJX would then disagree with the C engine).
    for n in spec.numerics:
        if n.name == "max_contact_points":
            n.data = [32.0]
    spec.add_numeric(name="max_geom_pairs", data=[16.0])
    wb = spec.worldbody
    tx, ty = C.TABLE_CENTER
    _box(wb, "table", C.TABLE_HALF, (tx, ty, -C.TABLE_HALF[2]), C.TABLE_RGB, contype=0, group=0)
    for name in C.CONTAINER_NAMES:
        _container(wb, name)
    _cabinet(wb)
    _objects(wb)
    wb.add_body(name="agentview", pos=list(C.AGENTVIEW_POS),
                quat=look_quat(C.AGENTVIEW_POS, C.AGENTVIEW_TARGET).tolist())
    # The C engine's mid-phase uses bounding volumes computed at compile time, i.e. for the
    # default sizes; per-instance fruit sizes would make it cull real contacts.
    spec.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_MIDPHASE
    model = spec.compile()
    set_spin_damping(model, C.OBJECT_SPIN_DAMPING)
    gid = lambda n: model.geom(n).id  # noqa: E731
    bid = lambda n: model.body(n).id  # noqa: E731
    cont = tuple(tuple(g for g in range(model.ngeom) if model.geom_bodyid[g] == bid(n)) for n in C.CONTAINER_NAMES)
    drawer = bid("drawer")
    robot = tuple(g for g in range(model.ngeom) if model.geom_group[g] == 3)
    slots = Slots(
        object_body=tuple(bid(s) for s, _ in C.OBJECT_SLOTS),
        object_geom=tuple(gid(s) for s, _ in C.OBJECT_SLOTS),
        object_qadr=tuple(int(model.jnt_qposadr[model.joint(f"{s}_free").id]) for s, _ in C.OBJECT_SLOTS),
        container_body=tuple(bid(n) for n in C.CONTAINER_NAMES), container_geoms=cont,
        cabinet_geoms=tuple(g for g in range(model.ngeom) if model.geom_bodyid[g] == bid("cabinet")),
        drawer_geoms=tuple(g for g in range(model.ngeom) if model.geom_bodyid[g] == drawer
                           and g != gid("handle") and not model.geom(g).name.startswith("handle")),
        handle=gid("handle"), drawer_body=drawer,
        drawer_qadr=int(model.jnt_qposadr[model.joint("drawer_slide").id]),
        table=gid("table"), plane=gid("floor"), hand_body=bid("hand"), agentview_body=bid("agentview"),
        robot_geoms=robot)
    return model, slots


def set_spin_damping(model: mujoco.MjModel, damping: float) -> None:
    """Damping on the objects' rotational dofs only (a free joint's own damping would damp all six)."""
    for slot, _ in C.OBJECT_SLOTS:
        dof = model.jnt_dofadr[model.joint(f"{slot}_free").id]
        model.dof_damping[dof + 3:dof + 6] = damping


def contact_pairs(model: mujoco.MjModel) -> list[tuple[int, int]]:
    """Geom pairs that pass the contype/conaffinity, same-body, static-static and parent filters
    (the candidate pairs both engines consider)."""
    pairs = []
    weld = model.body_weldid
    par = model.body_parentid
    for a in range(model.ngeom):
        for b in range(a + 1, model.ngeom):
            ba, bb = model.geom_bodyid[a], model.geom_bodyid[b]
            if not ((model.geom_contype[a] & model.geom_conaffinity[b])
                    or (model.geom_contype[b] & model.geom_conaffinity[a])):
                continue
            wa, wb = weld[ba], weld[bb]
            if wa == wb:
                continue
            if wa != 0 and wb != 0 and (weld[par[wa]] == wb or weld[par[wb]] == wa):
                continue  # parent-child filter
            pairs.append((a, b))
    return pairs


def instance_arrays(model: mujoco.MjModel, slots: Slots, inst: dict):
    """An instance's LAYOUT_FIELDS, its semantic-code table [ngeom] int16 and its qpos [nq]."""
    f = {name: getattr(model, name).copy() for name in LAYOUT_FIELDS}
    seg = np.full(model.ngeom, C.SEG_NONE, np.int16)
    seg[slots.table] = C.SEG_TABLE
    seg[list(slots.robot_geoms)] = C.SEG_ROBOT
    seg[list(slots.cabinet_geoms)] = C.SEG_CABINET
    seg[list(slots.drawer_geoms)] = C.SEG_DRAWER
    seg[[g for g in range(model.ngeom) if model.geom(g).name.startswith("handle")]] = C.SEG_HANDLE
    for k, name in enumerate(C.CONTAINER_NAMES):
        x, y = inst["containers"][name]
        f["body_pos"][slots.container_body[k]] = [x, y, 0.0]
        seg[list(slots.container_geoms[k])] = C.SEG_CONTAINER_BASE + k
    qpos = HOME.copy()
    qpos = np.concatenate([qpos, np.zeros(model.nq - len(HOME))])
    for k, obj in enumerate(inst["objects"]):
        g = slots.object_geom[k]
        size, rgb = object_look(obj["name"])
        kind = C.OBJECT_SLOTS[k][1]
        if kind != "box":
            r, h = size[0], (size[1] if kind == "capsule" else 0.0)
            f["geom_size"][g] = [r, h, 0.0]
            f["geom_rbound"][g] = r + h
            f["geom_aabb"][g] = [0, 0, 0, r, r, r + h]
        f["geom_rgba"][g] = [*rgb, 1.0]
        seg[g] = C.object_seg(obj["name"])
        a = slots.object_qadr[k]
        qpos[a:a + 3] = obj["pos"]
        qpos[a + 3:a + 7] = obj["quat"]
    qpos[slots.drawer_qadr] = inst.get("drawer", 0.0)
    return f, seg, qpos


def object_look(name: str):
    """(size, rgb) of a catalogue object; blocks are '<colour> block'."""
    if name.endswith(" block"):
        return (C.BLOCK_HALF,) * 3, C.BLOCK_COLORS[name[:-len(" block")]]
    _, size, rgb = C.FRUIT[name]
    return size, rgb


def camera_rays(width: int, height: int, hfov_deg: float, frame=np.eye(3)) -> np.ndarray:
    """Unit ray directions [H*W, 3] in a body frame, row-major from the top-left pixel. ``frame``
    maps camera axes (x forward, y left, z up) to body axes (its columns)."""
    hf = math.tan(math.radians(hfov_deg) / 2)
    vf = hf * height / width
    u = (np.arange(width) + 0.5) / width * 2 - 1
    v = (np.arange(height) + 0.5) / height * 2 - 1
    U, V = np.meshgrid(u, v)
    d = np.stack([np.ones_like(U), -U * hf, -V * vf], -1).reshape(-1, 3) @ np.asarray(frame).T
    return d / np.linalg.norm(d, axis=1, keepdims=True)


# The wrist camera looks along the hand's z (the fingers' direction), image up = hand -x.
WRIST_FRAME = np.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
WRIST_OFFSET = np.array([0.055, 0.0, 0.05])
