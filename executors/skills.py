"""Scripted manipulation skills for the Panda as one batched state machine in pure JAX.

Each skill is a fixed table of phases (waypoint, gripper command, speed, tolerances); a phase
ends when the EE is at its waypoint (and orientation) and has spent its minimum steps there.
``skill_step`` turns the state into the 7-D EE-delta action of ``executors.arm`` (a P-controller
on position and orientation, clipped to the phase's speed). It is the building block a procedural
VLA sequences; it knows the arena's cabinet geometry (``constants.CABINET_*``) and nothing else.

Targets (world frame, given every step, may move): pick: the object's centre; place: the centre
of the place's surface (its z is the surface); open/close_drawer: the handle bar's centre.
Grasps are top-down at ``yaw`` (the fingers' closing direction, radians about z; 0 = along +x;
of yaw and yaw + pi the one that keeps joint 7 mid-range), and a place turns it with the arm's
swing;
the drawer's bar is pinched from above-behind with the hand pitched 45 degrees, so the hand's
collision capsule clears the drawer front. The held object's half-height is taken as half the
finger gap at the grasp (true for spheres, capsules held across, blocks held across faces).

Limits: no obstacle avoidance beyond carrying over the cabinet (the gripper only meets objects,
the table and the drawer front); joint 7 is kept in range from the EE pose alone (the skills do
not see the joints), by the relation in ``centred_yaw``; a long object lying along x in the drawer
snags on the cabinet's face when lifted out;
a phase that overruns its step budget sets ``failed``; a grasp that closes to less than
MIN_GRASP_WIDTH (nothing between the pads) sets ``failed``.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from envs_mjx.panda import constants as C
from envs_mjx.panda.world import HOME
from executors import arm

SKILLS = ("idle", "pick", "place", "open_drawer", "close_drawer")
IDLE, PICK, PLACE, OPEN_DRAWER, CLOSE_DRAWER = range(len(SKILLS))

FAST = 0.0175  # m per step in free space (0.35 m/s)
SLOW = 0.005  # m per step on the last centimetres (0.1 m/s)
PULL = 0.0075  # m per step moving the drawer (0.15 m/s)
GAIN = 0.6  # fraction of the remaining position error commanded per step
ROT_GAIN = 0.6
LIFT_Z = 0.20  # carrying height of the EE (clears the box's walls with any held object)
APPROACH = 0.10  # pre-grasp height above the target
RISE_Z = 0.12  # a pick starting lower first rises to this height (no sweeping through objects)
GRASP_DZ = 0.003  # EE site above the object's centre when closing (hand capsule clears r <= 3.3 cm)
PLACE_GAP = 0.002  # held object's bottom above the surface when releasing
MIN_GRASP_WIDTH = 0.01  # m between the pads after closing: below it nothing is held
DRAWER_OPEN_TO = 0.185  # slide (m) the open skill pulls to (Open is >= OPEN_THRESHOLD)
HANDLE_X_CLOSED = C.CABINET_POS[0] - C.DRAWER_INNER[0] - 0.01 - 0.035  # bar centre x at slide 0
CABINET_FRONT_X = C.CABINET_POS[0] - C.CABINET_HALF[0]
OUT_OF_CABINET = 0.10  # a pick inside the cabinet's footprint slides out this far before lifting
HALF_OPEN = 0.0  # gripper command for a 4 cm gap (the bar's pinch approach)
RELEASE = 2.0  # gripper code: open to the held object's width + 2 RELEASE_GAP, caging it while it
# settles (a sphere or lying capsule given any push rolls on: condim 3 has no rolling friction)
RELEASE_GAP = 0.0025
ROT_TOL = 0.06
HOME_Q7 = float(HOME[6])
REHOME_DIST = 0.06  # a drawer approach farther than this from its waypoint keeps the wrist home
CABINET_CLEAR_Z = 2 * C.CABINET_HALF[2] + 0.06  # carrying height over the cabinet (top + held object)
CABINET_MARGIN = 0.08  # a carry passing this close to the cabinet's footprint goes over it

# Phase table columns: ref (0 live target, 1 target latched at skill start, 2 EE at phase
# start), offset xyz, absolute z (nan: none), absolute x (nan: none), gripper, speed, tolerance,
# min steps, max steps, orientation (0 top-down at yaw, 1 drawer pinch, 2 drawer pinch after
# re-homing the wrist), grasp check,
# held-object z (add the held object's half-height and hang), slide out of the cabinet, z floor
# (the waypoint is at least this high; -1: none), timeout advances (1) instead of failing (0).
_NAN = float("nan")
_D = 0.07  # back-off along the pinch axis
_PHASES = {
    "idle": [(2, 0, 0, 0, _NAN, _NAN, 1, 0.0, 1.0, 1, 1, 0, 0, 0, 0, -1, 0)],
    "pick": [
        (2, 0, 0, 0, _NAN, _NAN, 1, FAST, 0.03, 0, 40, 0, 0, 0, 0, RISE_Z, 0),  # up, if low
        (0, 0, 0, APPROACH, _NAN, _NAN, 1, FAST, 0.012, 0, 80, 0, 0, 0, 0, -1, 0),  # above
        (0, 0, 0, GRASP_DZ, _NAN, _NAN, 1, SLOW, 0.004, 2, 60, 0, 0, 0, 0, -1, 0),  # descend
        (1, 0, 0, GRASP_DZ, _NAN, _NAN, -1, SLOW, 1.0, 8, 9, 0, 0, 0, 0, -1, 0),  # close
        (1, 0, 0, 0.10, _NAN, _NAN, -1, SLOW * 2, 0.01, 0, 60, 0, 1, 0, 0, -1, 0),  # lift clear
        (1, 0, 0, 0.0, LIFT_Z, _NAN, -1, FAST, 0.015, 0, 80, 0, 1, 0, 1, -1, 0),  # out and up
    ],
    "place": [
        (0, 0, 0, 0.0, LIFT_Z, _NAN, -1, FAST, 0.012, 0, 100, 0, 0, 0, 0, -1, 0),  # above
        (0, 0, 0, 0.04, _NAN, _NAN, -1, FAST * 0.6, 0.008, 0, 40, 0, 0, 1, 0, -1, 1),  # down (onto what's there)
        (0, 0, 0, PLACE_GAP, _NAN, _NAN, -1, SLOW, 0.004, 4, 30, 0, 0, 1, 0, -1, 1),  # last cm, settle
        (2, 0, 0, 0, _NAN, _NAN, RELEASE, SLOW, 1.0, 10, 11, 0, 0, 0, 0, -1, 0),  # open a little: a cage
        (2, 0, 0, 0.04, _NAN, _NAN, RELEASE, SLOW * 0.6, 0.01, 0, 30, 0, 0, 0, 0, -1, 0),  # up, slowly
        (2, 0, 0, 0.0, LIFT_Z, _NAN, 1, FAST, 0.02, 0, 60, 0, 0, 0, 0, -1, 0),  # retreat
    ],
    "open_drawer": [
        (0, -_D, 0, _D, _NAN, _NAN, HALF_OPEN, FAST, 0.01, 0, 100, 2, 0, 0, 0, -1, 0),  # behind the bar
        (0, 0, 0, 0, _NAN, _NAN, HALF_OPEN, SLOW, 0.004, 2, 60, 1, 0, 0, 0, -1, 0),  # onto it
        (1, 0, 0, 0, _NAN, _NAN, -1, SLOW, 1.0, 8, 9, 1, 1, 0, 0, -1, 0),  # pinch
        (0, 0, 0, 0, _NAN, HANDLE_X_CLOSED - DRAWER_OPEN_TO, -1, PULL, 0.006, 0, 100, 1, 0, 0, 0, -1, 0),  # pull
        (2, 0, 0, 0, _NAN, _NAN, HALF_OPEN, SLOW, 1.0, 5, 6, 1, 0, 0, 0, -1, 0),  # release
        (2, -_D, 0, _D, _NAN, _NAN, HALF_OPEN, FAST, 0.015, 0, 40, 1, 0, 0, 0, -1, 0),  # back off
    ],
    "close_drawer": [
        (0, -_D, 0, _D, _NAN, _NAN, HALF_OPEN, FAST, 0.01, 0, 100, 2, 0, 0, 0, -1, 0),
        (0, 0, 0, 0, _NAN, _NAN, HALF_OPEN, SLOW, 0.004, 2, 60, 1, 0, 0, 0, -1, 0),
        (1, 0, 0, 0, _NAN, _NAN, -1, SLOW, 1.0, 6, 7, 1, 0, 0, 0, -1, 0),  # pinch (pushing works without)
        (0, 0, 0, 0, _NAN, HANDLE_X_CLOSED + 0.008, -1, PULL, 0.006, 0, 100, 1, 0, 0, 0, -1, 0),  # push
        (2, 0, 0, 0, _NAN, _NAN, HALF_OPEN, SLOW, 1.0, 5, 6, 1, 0, 0, 0, -1, 0),
        (2, -_D, 0, _D, _NAN, _NAN, HALF_OPEN, FAST, 0.015, 0, 40, 1, 0, 0, 0, -1, 0),
    ],
}
PICK_CLOSE = 3  # index of the pick's closing phase
MAX_PHASES = max(len(v) for v in _PHASES.values())
N_PHASES = np.array([len(_PHASES[s]) for s in SKILLS], np.int32)
_TABLE = np.zeros((len(SKILLS), MAX_PHASES, 17), np.float32)
for _k, _s in enumerate(SKILLS):
    _TABLE[_k, :len(_PHASES[_s])] = _PHASES[_s]
_TABLE[..., 4:6] = np.where(np.isnan(_TABLE[..., 4:6]), -1e3, _TABLE[..., 4:6])  # -1e3: unused


def top_down(yaw):
    """[B, 3, 3] hand orientation pointing down, fingers closing along (cos yaw, sin yaw, 0)."""
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    z = jnp.zeros_like(c)
    x = jnp.stack([-s, c, z], -1)
    y = jnp.stack([c, s, z], -1)
    zz = jnp.stack([z, z, -jnp.ones_like(c)], -1)
    return jnp.stack([x, y, zz], -1)


def azimuth(pos):
    """[B] bearing of points [B, 3] from the arm's base (at the world origin) about z."""
    return jnp.arctan2(pos[:, 1], pos[:, 0])


def centred_yaw(pos):
    """[B] top-down yaw over pos at which joint 7 sits mid-range. With joints 3 and 5 near home
    the hand's yaw is azimuth - (q7 - HOME_Q7) (HOME's hand yaws 0 over azimuth 0), so joint 7
    stays centred only if the yaw follows the azimuth: a yaw fixed in the world runs it into its
    limit (+-2.9 rad) when the arm swings across the table."""
    return azimuth(pos) + HOME_Q7


def _wrap(a, period):
    return jnp.mod(a + period / 2, period) - period / 2


_R = 1 / math.sqrt(2)
DRAWER_ROT = np.array([[0.0, -_R, _R], [-1.0, 0.0, 0.0], [0.0, -_R, -_R]], np.float32)  # columns x, y, z


@struct.dataclass
class SkillState:
    """Per instance [B]: the running skill, its phase and steps in phase; anchor [B, 3] the target
    latched at the skill's start, origin [B, 3] the EE at the phase's start; yaw the grasp yaw;
    held_half / held_dz the held object's half-height and its centre below the EE site."""

    skill: jnp.ndarray
    phase: jnp.ndarray
    t: jnp.ndarray
    anchor: jnp.ndarray
    origin: jnp.ndarray
    yaw: jnp.ndarray
    held_half: jnp.ndarray
    held_dz: jnp.ndarray
    done: jnp.ndarray
    failed: jnp.ndarray


def skill_init(batch: int) -> SkillState:
    z = jnp.zeros((batch,), jnp.int32)
    return SkillState(skill=z, phase=z, t=z, anchor=jnp.zeros((batch, 3)), origin=jnp.zeros((batch, 3)),
                      yaw=jnp.zeros((batch,)), held_half=jnp.full((batch,), 0.03, jnp.float32), held_dz=jnp.zeros((batch,)),
                      done=jnp.zeros((batch,), bool), failed=jnp.zeros((batch,), bool))


def _cabinet_dist(xy):
    """[..., ] distance of points [..., 2] from the cabinet's footprint (0 inside)."""
    c, h = np.asarray(C.CABINET_POS[:2]), np.asarray(C.CABINET_HALF[:2])
    d = jnp.maximum(jnp.abs(xy - c) - h, 0.0)
    return jnp.linalg.norm(d, axis=-1)


def _over_cabinet(wp, state, ee_pos):
    """A carry at an absolute height whose path passes the cabinet goes over its top: the
    waypoint rises to CABINET_CLEAR_Z, and, from a start clear of the cabinet, the EE climbs in
    place before it moves (a held object swept at LIFT_Z hits the cabinet's top edge)."""
    s = jnp.linspace(0.0, 1.0, 9)[None, :, None]
    path = state.origin[:, None, :2] + s * (wp[:, None, :2] - state.origin[:, None, :2])
    near = jnp.min(_cabinet_dist(path), axis=1) < CABINET_MARGIN
    wp = wp.at[:, 2].set(jnp.where(near, jnp.maximum(wp[:, 2], CABINET_CLEAR_Z), wp[:, 2]))
    climb = near & (_cabinet_dist(state.origin[:, :2]) > CABINET_MARGIN) & (ee_pos[:, 2] < CABINET_CLEAR_Z - 0.03)
    return wp.at[:, :2].set(jnp.where(climb[:, None], state.origin[:, :2], wp[:, :2]))


def _waypoint(row, state, target, ee_pos):
    ref = row[:, 0:1]
    base = jnp.where(ref == 0, target, jnp.where(ref == 1, state.anchor, state.origin))
    wp = base + row[:, 1:4]
    wp = wp.at[:, 2].add(row[:, 13] * (state.held_half + state.held_dz))
    wp = wp.at[:, 2].set(jnp.where(row[:, 4] > -1e2, row[:, 4], wp[:, 2]))
    wp = wp.at[:, 0].set(jnp.where(row[:, 5] > -1e2, row[:, 5], wp[:, 0]))
    in_cab = (jnp.abs(state.anchor[:, 1] - C.CABINET_POS[1]) < C.CABINET_HALF[1]) & \
             (state.anchor[:, 0] > CABINET_FRONT_X - 0.12)
    out = (row[:, 14] > 0) & in_cab
    wp = wp.at[:, 0].set(jnp.where(out, jnp.minimum(wp[:, 0], CABINET_FRONT_X - OUT_OF_CABINET), wp[:, 0]))
    wp = jnp.where(row[:, 4:5] > -1e2, _over_cabinet(wp, state, ee_pos), wp)
    return wp.at[:, 2].max(row[:, 15])


N_FEATURES = len(SKILLS) + MAX_PHASES + 1 + 9 + 9 + 2 + 3 + 3 + 9


def features(state: SkillState, ee_pos, ee_rot, finger_width, subgoal, r_des):
    """What a learned motor head sees of a running skill [B, N_FEATURES]: the skill and phase
    (one-hot), time in phase, anchor / origin relative to the EE and the EE position, the hand's
    rotation, the grasp yaw, finger gap and the held object's size and hang, and the phase's
    subgoal: its waypoint relative to the EE and the hand orientation it asks for. The head
    still has to turn these into a bounded, well-timed motion and gripper command."""
    B = ee_pos.shape[0]
    return jnp.concatenate([
        jax.nn.one_hot(state.skill, len(SKILLS)), jax.nn.one_hot(state.phase, MAX_PHASES),
        (jnp.minimum(state.t, 40) / 40.0)[:, None], state.anchor - ee_pos, state.origin - ee_pos, ee_pos,
        ee_rot.reshape(B, 9), jnp.stack([jnp.cos(state.yaw), jnp.sin(state.yaw)], -1),
        jnp.stack([finger_width / 0.08, state.held_half / 0.04, 10.0 * state.held_dz], -1),
        10.0 * subgoal, r_des.reshape(B, 9)], -1)


def skill_step(state: SkillState, skill, target, start, ee_pos, ee_rot, finger_width, yaw=None,
               with_features: bool = False):
    """One control step of every instance's skill.

    skill [B] int32 (index in SKILLS; read where start is true), target [B, 3], start [B] bool
    (restart the skill from its first phase), ee_pos [B, 3], ee_rot [B, 3, 3], finger_width [B],
    yaw [B] (optional grasp yaw for a pick started now; default 0). Returns (state, action [B, 7],
    done [B], failed [B]); done and failed latch until the next start. ``with_features``: also
    the ``features`` the action was computed from (before this step's phase change)."""
    target = jnp.asarray(target, jnp.float32)
    B = target.shape[0]
    start = jnp.asarray(start, bool)
    yaw = jnp.zeros((B,), jnp.float32) if yaw is None else jnp.asarray(yaw, jnp.float32)
    new_skill = jnp.where(start, jnp.asarray(skill, jnp.int32), state.skill)
    # The fingers are symmetric: of yaw and yaw + pi take the one that leaves joint 7 nearer
    # mid-range over the target. From a drawer skill's pitched, twisted wrist (joints 3 and 5 far
    # from HOME, where centred_yaw does not hold) take the one nearest the hand's yaw turned by
    # the arm's swing: joint 7 then stays about where it is (mid-range after a drawer skill).
    now = jnp.arctan2(ee_rot[:, 1, 1], ee_rot[:, 0, 1]) + _wrap(azimuth(target) - azimuth(ee_pos), 2 * jnp.pi)
    centre = jnp.where(ee_rot[:, 2, 2] < -0.95, centred_yaw(target), now)
    yaw = centre + _wrap(yaw - centre, jnp.pi)
    # A place turns the held object with the arm's swing, so joint 7 holds still while carrying.
    carry_yaw = state.yaw + _wrap(azimuth(target) - azimuth(ee_pos), 2 * jnp.pi)
    yaw = jnp.where(new_skill == PICK, yaw, carry_yaw)
    state = state.replace(
        skill=new_skill, phase=jnp.where(start, 0, state.phase), t=jnp.where(start, 0, state.t),
        anchor=jnp.where(start[:, None], target, state.anchor),
        origin=jnp.where(start[:, None], ee_pos, state.origin),
        yaw=jnp.where(start & ((new_skill == PICK) | (new_skill == PLACE)), yaw, state.yaw),
        done=jnp.where(start, False, state.done), failed=jnp.where(start, False, state.failed))
    row = jnp.asarray(_TABLE)[state.skill, state.phase]  # [B, 17]
    wp = _waypoint(row, state, target, ee_pos)
    err = wp - ee_pos
    # Orientation 2 (a drawer approach): the wrist goes back to HOME's (joint 7 at HOME_Q7) until
    # near the waypoint, then pitches into the pinch, as it does from HOME; straight from a
    # top-down wrist far from HOME the turn ran joints 6 and 7 into their limits.
    rehome = (row[:, 11] == 2) & (jnp.linalg.norm(err, axis=-1) > REHOME_DIST)
    yaw_now = jnp.where(rehome, azimuth(ee_pos), state.yaw)
    r_des = jnp.where(((row[:, 11] > 0) & ~rehome)[:, None, None], jnp.asarray(DRAWER_ROT)[None], top_down(yaw_now))
    rot_err = arm.rotation_error(r_des, ee_rot)
    feats = features(state, ee_pos, ee_rot, finger_width, err, r_des) if with_features else None
    step = GAIN * err
    n = jnp.linalg.norm(step, axis=-1, keepdims=True)
    step = step * jnp.minimum(1.0, row[:, 7:8] / jnp.maximum(n, 1e-9))
    active = ~(state.done | state.failed) & (state.skill != IDLE)
    release = jnp.clip((state.held_half + RELEASE_GAP) / arm.GRIPPER_OPEN * 2 - 1, -1.0, 1.0)
    grip = jnp.where(row[:, 6] > 1.5, release, row[:, 6])[:, None]
    action = jnp.concatenate([step, ROT_GAIN * rot_err, grip], -1)
    hold = jnp.concatenate([jnp.zeros((B, 6)), grip], -1)
    action = jnp.where(active[:, None], action, hold)

    reached = (jnp.linalg.norm(err, axis=-1) < row[:, 8]) & (jnp.linalg.norm(rot_err, axis=-1) < ROT_TOL)
    t = state.t + 1
    finished = active & reached & (t >= row[:, 9])
    overrun = active & ~finished & (t >= row[:, 10])
    timeout = overrun & (row[:, 16] == 0)
    finished = finished | (overrun & (row[:, 16] > 0))
    slip = finished & (row[:, 12] > 0) & (finger_width < MIN_GRASP_WIDTH)
    # A pick's close phase fixes the held object's size and hang.
    grasped = finished & (state.skill == PICK) & (state.phase == PICK_CLOSE)
    held_half = jnp.where(grasped, 0.5 * finger_width, state.held_half)
    held_dz = jnp.where(grasped, ee_pos[:, 2] - state.anchor[:, 2], state.held_dz)
    last = state.phase + 1 >= jnp.asarray(N_PHASES)[state.skill]
    advance = finished & ~slip
    done = state.done | (advance & last)
    failed = state.failed | timeout | slip
    phase = jnp.where(advance & ~last, state.phase + 1, state.phase)
    new = SkillState(skill=state.skill, phase=phase, t=jnp.where(advance, 0, t),
                     anchor=state.anchor, origin=jnp.where(advance[:, None], ee_pos, state.origin),
                     yaw=state.yaw, held_half=held_half, held_dz=held_dz, done=done, failed=failed)
    if with_features:
        return new, action, done, failed, feats
    return new, action, done, failed
