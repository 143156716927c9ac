"""The Go2 navigation scene as MJCF: one slot structure for every layout, two body modes.

- ``go2``: the Menagerie Go2 (``go2_mjx.xml``, shipped in the package: ``envs_mjx.menagerie``) on a floor,
  12 position actuators driven at 50 Hz.
- ``base``: the Go2 trunk (its collision spheres and the whole robot's mass) on planar x / y / yaw
  joints with velocity servos: the same layouts, camera and wall collisions, no legs.

Walls and landmarks are boxes for the camera (ray-cast; contype 0) and capsules ("rails") at trunk
height for collisions: MJX turns boxes into convex meshes at model-build time, which would freeze
their sizes, while capsule sizes stay model data and can differ per instance. So a batch of
instances with different layouts shares one model whose geom pose/size/colour fields are batched.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import mujoco
import numpy as np

from envs_mjx.go2 import constants as C
from envs_mjx.go2.layouts import landmark_corners
from envs_mjx.menagerie import menagerie_dir as _menagerie_dir

BODIES = ("base", "go2")
# Fields of the compiled model that differ between layouts; everything else must be identical.
LAYOUT_FIELDS = ("geom_pos", "geom_quat", "geom_size", "geom_rgba", "geom_rbound", "geom_aabb")


def menagerie_dir() -> Path:
    return _menagerie_dir("unitree_go2")


@dataclass(frozen=True)
class Slots:
    """Geom ids of the scene's slots in the compiled model."""

    wall_box: tuple
    wall_rail: tuple
    landmark_box: tuple
    landmark_rail: tuple
    mat: tuple
    post: tuple  # two door posts per doorway: [(a, b), ...]
    floor: int
    trunk_body: int
    ngeom: int


def _quat_z(a: float) -> np.ndarray:
    return np.array([math.cos(a / 2), 0.0, 0.0, math.sin(a / 2)])


def _rail_quat(dx: float, dy: float) -> np.ndarray:
    """Quaternion turning a capsule's local z onto the horizontal direction (dx, dy)."""
    yaw = math.atan2(dy, dx)
    qy = np.array([math.cos(math.pi / 4), 0.0, math.sin(math.pi / 4), 0.0])  # z -> x
    qz = _quat_z(yaw)
    out = np.zeros(4)
    mujoco.mju_mulQuat(out, qz, qy)
    return out


def _add_slots(spec: mujoco.MjSpec) -> None:
    wb = spec.worldbody
    park = [0.0, 0.0, C.PARK_Z]

    def box(name, group):
        wb.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.05, 0.05, 0.05], pos=park,
                    contype=0, conaffinity=0, group=group, rgba=[1, 1, 1, 1])

    def rail(name):
        wb.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_CAPSULE, size=[C.RAIL_RADIUS, 0.05, 0],
                    pos=park, contype=2, conaffinity=0, condim=1, group=4, rgba=[1, 0, 0, 0.2])

    for k in range(C.N_WALLS):
        box(f"wall{k}", 1)
        rail(f"wall{k}_rail")
    for k in range(C.N_LANDMARKS):
        box(f"landmark{k}", 1)
        rail(f"landmark{k}_rail")
    for k in range(C.N_DOORWAYS):
        box(f"mat{k}", 1)
        box(f"post{k}a", 1)
        box(f"post{k}b", 1)


def _base_body(spec: mujoco.MjSpec, trunk: list[tuple[float, np.ndarray]], mass: float) -> None:
    body = spec.worldbody.add_body(name="base", pos=[0, 0, C.BASE_HEIGHT])
    body.add_joint(name="x", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[1, 0, 0], damping=0.0)
    body.add_joint(name="y", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[0, 1, 0], damping=0.0)
    body.add_joint(name="yaw", type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0, 0, 1], damping=0.0)
    body.explicitinertial = True
    body.mass = mass
    body.inertia = [0.2, 0.4, 0.45]
    for k, (r, pos) in enumerate(trunk):
        body.add_geom(name=f"trunk{k}", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[r, 0, 0], pos=pos.tolist(),
                      contype=0, conaffinity=2, condim=1, group=3)
    for name, kv, force in (("x", 3000.0, 400.0), ("y", 3000.0, 400.0), ("yaw", 60.0, 40.0)):
        act = spec.add_actuator(name=f"v{name}", target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_velocity(kv=kv)
        act.forcelimited = True
        act.forcerange = [-force, force]


def _add_looks(spec: mujoco.MjSpec, floor) -> None:
    """What only a lit renderer uses (envs_mjx.render): a sun with shadows, a dimmer headlight and
    0.5 m floor tiles in the floor's colour (they show a camera its own motion)."""
    spec.worldbody.add_light(name="sun", type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL, dir=[0.35, 0.25, -1.0],
                             diffuse=[0.55] * 3, ambient=[0.35] * 3, specular=[0.1] * 3, castshadow=True)
    spec.visual.headlight.ambient = [0.1] * 3
    spec.visual.headlight.diffuse = [0.3] * 3
    spec.visual.headlight.specular = [0.0] * 3
    spec.add_texture(name="floor_tiles", type=mujoco.mjtTexture.mjTEXTURE_2D, builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER,
                     rgb1=[1.0] * 3, rgb2=[0.84] * 3, width=64, height=64)
    mat = spec.add_material(name="floor_tiles", texuniform=True, texrepeat=[1, 1], specular=0.1)
    mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = "floor_tiles"
    floor.material = "floor_tiles"


@lru_cache(maxsize=None)
def build_model(body: str) -> tuple[mujoco.MjModel, Slots]:
    """Compile the scene for one body mode with every slot parked."""
    if body not in BODIES:
        raise ValueError(f"unknown body {body!r}; known: {', '.join(BODIES)}")
    go2_xml = menagerie_dir() / "go2_mjx.xml"
    go2 = mujoco.MjSpec.from_file(str(go2_xml))
    ref = go2.compile()
    trunk_id = ref.body("base").id
    trunk = [(float(ref.geom_size[g, 0]), ref.geom_pos[g].copy()) for g in range(ref.ngeom)
             if ref.geom_bodyid[g] == trunk_id and ref.geom_group[g] == 3]
    if body == "go2":
        spec = go2
        for g in spec.geoms:  # trunk spheres also meet the wall rails (contype 2)
            if g.name == "" and g.group == 3 and g.parent.name == "base":
                g.conaffinity = 3
    else:
        spec = mujoco.MjSpec()
        spec.modelname = "go2_base"
        spec.option.timestep = 0.005
        spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
        _base_body(spec, trunk, float(ref.body_subtreemass[trunk_id]))
    floor = spec.worldbody.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0, 0, 0.05],
                                    rgba=[*C.FLOOR_RGB, 1], group=0, contype=1, conaffinity=1)
    _add_looks(spec, floor)
    _add_slots(spec)
    spec.add_material(name="unused")  # mjx.ray indexes mat_rgba even for geoms without material
    # The C engine's mid-phase uses bounding volumes computed at compile time, i.e. for parked
    # slots; with per-layout geom poses it would cull real contacts. The broad phase suffices here.
    spec.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_MIDPHASE
    model = spec.compile()
    gid = lambda n: model.geom(n).id  # noqa: E731
    slots = Slots(
        wall_box=tuple(gid(f"wall{k}") for k in range(C.N_WALLS)),
        wall_rail=tuple(gid(f"wall{k}_rail") for k in range(C.N_WALLS)),
        landmark_box=tuple(gid(f"landmark{k}") for k in range(C.N_LANDMARKS)),
        landmark_rail=tuple(gid(f"landmark{k}_rail") for k in range(C.N_LANDMARKS)),
        mat=tuple(gid(f"mat{k}") for k in range(C.N_DOORWAYS)),
        post=tuple((gid(f"post{k}a"), gid(f"post{k}b")) for k in range(C.N_DOORWAYS)),
        floor=gid("floor"), trunk_body=model.body("base").id, ngeom=model.ngeom)
    # Slots are compiled parked with an identity frame; the compiler would mark them as sharing
    # their body's rotation and the C engine would then ignore the per-layout geom_quat.
    for g in slots.wall_box + slots.wall_rail + slots.landmark_box + slots.landmark_rail + slots.mat \
            + sum(slots.post, ()):
        model.geom_sameframe[g] = 0
    return model, slots


def layout_arrays(model: mujoco.MjModel, slots: Slots, layout: dict) -> tuple[dict, np.ndarray]:
    """Per-layout values of LAYOUT_FIELDS and the semantic-code table ([ngeom] int16)."""
    f = {name: getattr(model, name).copy() for name in LAYOUT_FIELDS}
    seg = np.full(model.ngeom, C.SEG_NONE, np.int16)
    seg[slots.floor] = C.SEG_FLOOR

    def place_box(g, centre_xy, half, yaw, rgb, z=None):
        f["geom_pos"][g] = [centre_xy[0], centre_xy[1], half[2] if z is None else z]
        f["geom_quat"][g] = _quat_z(yaw)
        f["geom_size"][g] = half
        f["geom_rgba"][g] = [*rgb, 1.0]

    def place_rail(g, a, b, radius):
        a, b = np.asarray(a, float), np.asarray(b, float)
        half_len = max(np.linalg.norm(b - a) / 2, 1e-3)
        mid = (a + b) / 2
        f["geom_pos"][g] = [mid[0], mid[1], C.RAIL_HEIGHT]
        f["geom_quat"][g] = _rail_quat(*(b - a)) if np.linalg.norm(b - a) > 1e-6 else [1, 0, 0, 0]
        f["geom_size"][g] = [radius, half_len, 0]

    for k, (x0, y0, x1, y1) in enumerate(layout["walls"]):
        length = math.hypot(x1 - x0, y1 - y0)
        yaw = math.atan2(y1 - y0, x1 - x0)
        place_box(slots.wall_box[k], ((x0 + x1) / 2, (y0 + y1) / 2),
                  (length / 2 + C.WALL_HALF_THICKNESS, C.WALL_HALF_THICKNESS, C.WALL_HEIGHT / 2), yaw, C.WALL_RGB)
        place_rail(slots.wall_rail[k], (x0, y0), (x1, y1), C.RAIL_RADIUS)
        seg[slots.wall_box[k]] = C.SEG_WALL
    for k, lm in enumerate(layout["landmarks"]):
        half = C.LANDMARK_CLASSES[lm["cls"]][0]
        place_box(slots.landmark_box[k], lm["center"], half, lm["yaw"] - math.pi / 2, C.COLORS[lm["color"]])
        corners = landmark_corners(lm)
        # The rail runs along the footprint's long axis, as thick as its short half-width.
        long_axis = (corners[0] + corners[3]) / 2, (corners[1] + corners[2]) / 2
        r = min(half[0], half[1])
        u = (long_axis[1] - long_axis[0]) / np.linalg.norm(long_axis[1] - long_axis[0])
        inset = u * r if half[0] > half[1] else u * half[0]
        place_rail(slots.landmark_rail[k], long_axis[0] + inset, long_axis[1] - inset, r)
        seg[slots.landmark_box[k]] = C.semantic_code(lm["cls"], lm["color"])
    for k, d in enumerate(layout["doorways"]):
        yaw = 0.0 if d["axis"] == "x" else math.pi / 2  # the mat spans the doorway's width
        place_box(slots.mat[k], d["center"], C.MAT_HALF, yaw, C.COLORS[d["color"]], z=C.MAT_HALF[2])
        code = C.semantic_code("doorway", d["color"])
        seg[slots.mat[k]] = code
        along = np.array([1.0, 0.0]) if d["axis"] == "x" else np.array([0.0, 1.0])
        for g, side in zip(slots.post[k], (-1, 1)):  # coloured jambs: visible from across a room
            xy = np.array(d["center"]) + side * (C.DOOR_WIDTH / 2 - C.POST_HALF[0]) * along
            place_box(g, xy, C.POST_HALF, yaw, C.COLORS[d["color"]])
            seg[g] = code
    for g in range(model.ngeom):  # bounding data the engines use for culling
        if f["geom_pos"][g, 2] != C.PARK_Z:
            size = f["geom_size"][g]
            if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX:
                f["geom_rbound"][g] = float(np.linalg.norm(size))
                f["geom_aabb"][g] = [0, 0, 0, *size]
            elif model.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE:
                f["geom_rbound"][g] = size[0] + size[1]
                f["geom_aabb"][g] = [0, 0, 0, size[0], size[0], size[0] + size[1]]
    return f, seg


def initial_qpos(model: mujoco.MjModel, body: str, start) -> np.ndarray:
    x, y, yaw = start
    if body == "base":
        return np.array([x, y, yaw])
    q = model.key("home").qpos.copy()
    q[0:2] = [x, y]
    q[3:7] = _quat_z(yaw)
    return q


def camera_rays(width: int, height: int) -> np.ndarray:
    """Unit ray directions [H*W, 3] in the trunk frame (x forward, y left, z up), row-major from
    the top-left pixel."""
    hf = math.tan(math.radians(C.CAMERA_HFOV_DEG) / 2)
    vf = hf * height / width
    u = (np.arange(width) + 0.5) / width * 2 - 1
    v = (np.arange(height) + 0.5) / height * 2 - 1
    U, V = np.meshgrid(u, v)
    d = np.stack([np.ones_like(U), -U * hf, -V * vf], -1).reshape(-1, 3)
    p = math.radians(C.CAMERA_PITCH_DEG)
    rot = np.array([[math.cos(p), 0, -math.sin(p)], [0, 1, 0], [math.sin(p), 0, math.cos(p)]])
    d = d @ rot.T
    return d / np.linalg.norm(d, axis=1, keepdims=True)


CAMERA_OFFSET = np.array([C.CAMERA_FORWARD, 0.0, C.CAMERA_HEIGHT - C.BASE_HEIGHT])
SCENE_GEOMGROUP = (1, 1, 0, 0, 0, 0)  # floor (0) and walls/landmarks/mats (1); never the robot
