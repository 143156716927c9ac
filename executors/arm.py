"""The Panda's VLA action interface: forward kinematics and differential IK in pure JAX.

A VLA for the Panda outputs, at 20 Hz, a 7-D action: an end-effector delta (dx, dy, dz in metres
in the world/base frame; a rotation delta as an axis-angle 3-vector in radians, world frame) and a
gripper command (+1 open, -1 close, values in between allowed). ``ArmIK.ctrl`` turns it into the
Menagerie position targets: 7 joint targets and ``actuator8``'s finger target in [0, 0.04] m.

Constants (chain offsets, joint axes, masses, servo gains) are read once from the compiled model
``envs_mjx.panda.world.build_model()``; everything after that is jittable and vmappable JAX, the
same for qpos from either physics backend.

Why the controller looks like this. Menagerie's arm servos are plain PD position actuators
(kp 300-1000) with no gravity compensation: holding the home pose they sag 0.04 rad at joint 2,
and with kv + joint damping they lag tau = (kv + damping) / kp = 13-60 ms. The joint target is
therefore ``q + hold(q) + G * dq``: hold = g(q) / kp is the gravity torque of the chain's masses
over the servo gain (a zero action holds the arm still), and G = 1 / (1 - exp(-dt / tau)) is the
gain under which a first-order servo moves exactly dq in one control step dt. The arm's inertia
is not modelled, so fast motions are tracked loosely (measured over 20 steps on the C engine:
~1 cm at 0.16 m/s, ~4 cm at 0.26 m/s, a few mm below 0.1 m/s); like robosuite's OSC deltas, the
interface is meant for a closed-loop policy that re-reads the pose every step.

Limits: the EE point is the ``gripper`` site (between the fingertips); the fingers' small mass
is taken at their closed position in the gravity term; an object in the hand is not modelled
(0.08 kg: a few millimetres of sag, which a closed-loop policy removes).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from envs_mjx.panda.constants import CONTROL_DT

ARM_JOINTS = tuple(f"joint{i}" for i in range(1, 8))
EE_SITE = "gripper"
# Action limits per control step (0.05 s). Translation: per axis; rotation: the vector's norm.
MAX_POS_DELTA = 0.03  # m per step (0.6 m/s)
MAX_ROT_DELTA = 0.2  # rad per step (4 rad/s)
MAX_JOINT_DELTA = 0.2  # rad per step on any joint target after IK
GRIPPER_OPEN = 0.04  # actuator8 target (m of one finger's slide) at command +1; 0 at -1
DAMPING = 0.05  # damped least squares lambda (m / rad)
NULL_GAIN = 0.02  # fraction of the way to world.HOME per step in the Jacobian's null space
ROT_WEIGHT = 0.3  # metres per radian: how the 6-D error is weighted in the least squares


def _quat_mat(q):
    m = np.zeros(9)
    mujoco.mju_quat2Mat(m, np.asarray(q, float))
    return m.reshape(3, 3)


@dataclass(frozen=True)
class Chain:
    """The arm as numpy constants: per link k (link1..link7 then hand), its offset in the parent
    frame (pos [8, 3], rot [8, 3, 3]); joint k's axis and anchor in link k's frame; the EE site in
    the hand frame; per link the mass and the centre of mass (bodies rigidly attached to it, the
    fingers included, lumped in); servo kp, the lag tau = (kv + damping) / kp and ctrlrange."""

    base_pos: np.ndarray
    base_rot: np.ndarray
    pos: np.ndarray
    rot: np.ndarray
    axis: np.ndarray
    anchor: np.ndarray
    site_pos: np.ndarray
    site_rot: np.ndarray
    mass: np.ndarray
    com: np.ndarray
    kp: np.ndarray
    tau: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    home: np.ndarray
    gravity: np.ndarray
    qadr: np.ndarray


@lru_cache(maxsize=None)
def chain() -> Chain:
    from envs_mjx.panda import world
    m, _ = world.build_model()
    bodies = [m.joint(j).bodyid[0] for j in ARM_JOINTS] + [m.body("hand").id]
    base = m.body_parentid[bodies[0]]
    if base != m.body("link0").id or m.body_parentid[base] != 0:
        raise ValueError("unexpected Panda chain: link0 must hang from the world")
    pos = np.stack([m.body_pos[b] for b in bodies])
    rot = np.stack([_quat_mat(m.body_quat[b]) for b in bodies])
    jid = [m.joint(j).id for j in ARM_JOINTS]
    # Mass lumped per chain link: the hand also carries the fingers (at their closed pose).
    mass, com = np.zeros(8), np.zeros((8, 3))
    for k, b in enumerate(bodies):
        mass[k], com[k] = m.body_mass[b], m.body_mass[b] * m.body_ipos[b]
    for name in ("left_finger", "right_finger"):
        b = m.body(name).id
        r = _quat_mat(m.body_quat[b])
        mass[7] += m.body_mass[b]
        com[7] += m.body_mass[b] * (m.body_pos[b] + r @ m.body_ipos[b])
    com = com / mass[:, None]
    act = [next(a for a in range(m.nu) if m.actuator_trnid[a, 0] == j) for j in jid]
    kp = m.actuator_gainprm[act, 0]
    tau = (-m.actuator_biasprm[act, 2] + m.dof_damping[m.jnt_dofadr[jid]]) / kp
    sid = m.site(EE_SITE).id
    if m.site_bodyid[sid] != bodies[-1]:
        raise ValueError("the EE site must sit on the hand")
    return Chain(base_pos=m.body_pos[base].copy(), base_rot=_quat_mat(m.body_quat[base]), pos=pos, rot=rot,
                 axis=m.jnt_axis[jid].copy(), anchor=m.jnt_pos[jid].copy(), site_pos=m.site_pos[sid].copy(),
                 site_rot=_quat_mat(m.site_quat[sid]), mass=mass, com=com, kp=kp, tau=tau,
                 lo=m.actuator_ctrlrange[act, 0].copy(), hi=m.actuator_ctrlrange[act, 1].copy(),
                 home=np.asarray(world.HOME[:7]), gravity=m.opt.gravity.copy(),
                 qadr=m.jnt_qposadr[jid].copy())


def _axis_angle(axis, angle):
    """Rotation matrix of a unit axis [3] by angle (Rodrigues)."""
    x, y, z = axis
    k = jnp.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return jnp.eye(3) + jnp.sin(angle) * k + (1 - jnp.cos(angle)) * (k @ k)


def _links(q):
    """World frames of link1..hand for one arm configuration q [7]: poses, joint axes and anchors."""
    c = chain()
    p, r = jnp.asarray(c.base_pos), jnp.asarray(c.base_rot)
    ps, rs, axes, anchors = [], [], [], []
    for k in range(8):
        p = p + r @ jnp.asarray(c.pos[k])
        r = r @ jnp.asarray(c.rot[k])
        if k < 7:
            a_local, anc_local = jnp.asarray(c.axis[k]), jnp.asarray(c.anchor[k])
            anchor = p + r @ anc_local
            axes.append(r @ a_local)
            anchors.append(anchor)
            r = r @ _axis_angle(a_local, q[k])
            p = anchor - r @ anc_local
        ps.append(p)
        rs.append(r)
    return jnp.stack(ps), jnp.stack(rs), jnp.stack(axes), jnp.stack(anchors)


def _ee_one(q):
    c = chain()
    ps, rs, _, _ = _links(q)
    return ps[7] + rs[7] @ jnp.asarray(c.site_pos), rs[7] @ jnp.asarray(c.site_rot)


def arm_q(qpos):
    """The 7 arm joint angles [..., 7] of qpos [..., nq]."""
    return qpos[..., :7]


def ee_pose(qpos):
    """EE site pose: (pos [B, 3], rot [B, 3, 3]) from qpos [B, nq] (any backend)."""
    return jax.vmap(_ee_one)(arm_q(jnp.asarray(qpos, jnp.float32)))


def finger_width(qpos):
    """[B] gap between the finger pads (m): the two finger slides added."""
    return qpos[..., 7] + qpos[..., 8]


def _jacobian_one(q):
    """Geometric Jacobian [6, 7] (linear rows, then angular) of the EE site, world frame."""
    c = chain()
    ps, rs, axes, anchors = _links(q)
    site = ps[7] + rs[7] @ jnp.asarray(c.site_pos)
    lin = jnp.cross(axes, site - anchors)
    return jnp.concatenate([lin.T, axes.T], axis=0)


def gravity_torque(q):
    """[7] joint torques that hold configuration q [7] against gravity (MuJoCo's qfrc_bias at
    rest, up to the fingers' slide)."""
    c = chain()
    ps, rs, axes, anchors = _links(q)
    coms = ps + jnp.einsum("kij,kj->ki", rs, jnp.asarray(c.com))
    force = jnp.asarray(c.mass)[:, None] * jnp.asarray(c.gravity)[None]  # [8, 3]
    # Joint k carries every link from k on (link k+1 .. hand).
    moment = jnp.cross(coms[None] - anchors[:, None], force[None])  # [7, 8, 3]
    below = jnp.asarray(np.arange(8)[None, :] >= np.arange(7)[:, None], jnp.float32)
    return -jnp.einsum("kli,ki,kl->k", moment, axes, below)


def rotation_error(r_des, r):
    """Axis-angle 3-vector (world frame) of r_des @ r.T, for [.., 3, 3] inputs."""
    e = r_des @ jnp.swapaxes(r, -1, -2)
    v = 0.5 * jnp.stack([e[..., 2, 1] - e[..., 1, 2], e[..., 0, 2] - e[..., 2, 0], e[..., 1, 0] - e[..., 0, 1]], -1)
    s = jnp.linalg.norm(v, axis=-1, keepdims=True)
    cos = jnp.clip((jnp.trace(e, axis1=-2, axis2=-1)[..., None] - 1) / 2, -1.0, 1.0)
    angle = jnp.arctan2(s, cos)
    return jnp.where(s > 1e-9, v / jnp.maximum(s, 1e-9) * angle, v)


def clip_action(action):
    """An action [B, 7] within the documented limits (translation per axis, rotation by norm,
    gripper in [-1, 1])."""
    a = jnp.asarray(action, jnp.float32)
    dp = jnp.clip(a[:, :3], -MAX_POS_DELTA, MAX_POS_DELTA)
    dr = a[:, 3:6]
    n = jnp.linalg.norm(dr, axis=-1, keepdims=True)
    dr = dr * jnp.minimum(1.0, MAX_ROT_DELTA / jnp.maximum(n, 1e-9))
    return jnp.concatenate([dp, dr, jnp.clip(a[:, 6:7], -1.0, 1.0)], -1)


def _ik_one(a, q):
    c = chain()
    jac = _jacobian_one(q)
    w = jnp.array([1.0, 1.0, 1.0, ROT_WEIGHT, ROT_WEIGHT, ROT_WEIGHT])
    jw = jac * w[:, None]
    err = a[:6] * w
    jjt = jw @ jw.T + DAMPING ** 2 * jnp.eye(6)
    pinv = jw.T @ jnp.linalg.solve(jjt, jnp.eye(6))  # [7, 6]
    dq = pinv @ err
    null = jnp.eye(7) - pinv @ jw
    dq = dq + null @ (NULL_GAIN * (jnp.asarray(c.home) - q))
    dq = jnp.clip(dq, -MAX_JOINT_DELTA, MAX_JOINT_DELTA)
    hold = gravity_torque(q) / jnp.asarray(c.kp)
    gain = 1.0 / (1.0 - jnp.exp(-CONTROL_DT / jnp.asarray(c.tau)))
    # Joint limits apply to where the joint goes; the servo's gravity offset rides on top.
    ref = jnp.clip(q + dq, jnp.asarray(c.lo), jnp.asarray(c.hi))
    u = jnp.clip(q + gain * (ref - q) + hold, jnp.asarray(c.lo), jnp.asarray(c.hi))
    grip = GRIPPER_OPEN * 0.5 * (a[6] + 1.0)
    return jnp.concatenate([u, grip[None]])


class ArmIK:
    """Damped-least-squares differential IK from 7-D EE-delta actions to the Panda's 8 position
    targets, with a null-space pull to world.HOME, per-step clipping and the ctrlrange respected.
    Stateless: each step moves from the measured pose (see the module docstring)."""

    name = "panda-diffik"
    action_dim = 7
    nu = 8

    def ctrl(self, action, qpos, qvel):
        """action [B, 7], qpos [B, nq], qvel [B, nv] -> ctrl [B, 8] (float32)."""
        a = clip_action(action)
        qpos = jnp.asarray(qpos, jnp.float32)
        qvel = jnp.asarray(qvel, jnp.float32)
        del qvel  # the servo model is first order (see the module docstring)
        return jax.vmap(_ik_one)(a, arm_q(qpos))
