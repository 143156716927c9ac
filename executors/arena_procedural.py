"""``arena-procedural-{high,mid,low}``: stand-ins for table-top VLAs of three strengths. NOT learned.

Each sees only its agent-view frames (segmentation and depth, as a perfect detector would label
them), its arm's joint positions and its instruction; never object poses. It reads the instruction
with ``envs_mjx.panda.language`` into a short program of skills (pick, place, open / close the
drawer) and runs them with the scripted skills of ``executors.skills``, emitting the 7-D action
(end-effector delta + gripper) at 20 Hz that ``executors.arm.ArmIK`` turns into joint targets.

Perception: every call it back-projects the frame's pixels to 3-D points (the agent-view camera is
fixed) and keeps, per semantic code, the centroid and top of the points it last saw: its visual
memory. ``Context.refresh`` clears that memory; without a refresh it acts on where things were
when it last saw them.

Its limits are deliberate (what makes coordination matter); ``LEVELS`` sets them per strength:

1. Follows at most ``max_clauses`` clauses of an instruction, then stops as if done; except on an
   instance where (probability ``p_all_clauses``, drawn once per instance from its PRNG key at
   ``init``) it carries the whole instruction, every clause in order (up to MAX_OPS skills), as a
   strong VLA would: high 0.5, mid 0.25, low 0.1, in the order of the levels' other strengths.
   ``p_all_clauses=0`` is the old behaviour exactly; grasp misses still grow with the clauses.
2. Grasps miss: with chance ``grasp_miss`` (+ ``grasp_miss_per_clause`` for each further clause in
   its query: long instructions make it worse) it aims ``miss_offset`` off the object; the physics
   decides what happens then. After a failed grasp it stops; it never retries on its own.
3. Places imprecisely: Gaussian noise of ``place_sigma`` metres on where it puts things down.
4. Has no notion of preconditions: told to put something in a closed drawer, it tries.
5. Cannot find what it cannot see: an object it has not seen (in a closed drawer, occluded) makes
   it wait ``search_steps`` control steps and then stop with a failure.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from envs_mjx.panda import constants as C
from envs_mjx.panda import language, world
from executors import arm, skills
from executors.base import Context, Frames

MAX_OPS = 8
N_CODES = C.SEG_OBJECT_BASE + len(C.OBJECT_VOCAB)
PLACE_CONTAINER, PLACE_DRAWER, PLACE_OBJECT, PLACE_TABLE = range(4)
SK = {name: k for k, name in enumerate(skills.SKILLS)}
DRAWER_FROM_HANDLE = 0.11 + 0.01 + 0.035  # handle bar to the drawer floor's centre, along +x
LOOK_POS, LOOK_STEP = (0.20, 0.40, 0.50), 0.015  # where it moves the arm to look past it (m), m per step
VIEW_BIAS = 0.5  # visible-surface centroid to object centre, in object half-heights (measured)


@dataclass(frozen=True)
class ArenaConfig:
    level: str = "high"
    max_clauses: int = 2
    grasp_miss: float = 0.03
    grasp_miss_per_clause: float = 0.05
    place_sigma: float = 0.006  # m
    miss_offset: float = 0.035  # m
    search_steps: int = 40  # control steps waiting for an unseen target (2 s)
    width: int = 32
    height: int = 24
    p_all_clauses: float = 0.5  # per instance: follows every clause, not only max_clauses


LEVELS = {
    "high": ArenaConfig("high", 2, 0.03, 0.05, 0.006, p_all_clauses=0.5),
    "mid": ArenaConfig("mid", 1, 0.08, 0.08, 0.010, p_all_clauses=0.25),
    "low": ArenaConfig("low", 1, 0.18, 0.10, 0.016, p_all_clauses=0.1),
}
ALL_CLAUSES_STREAM = 0x0A  # fold_in tag of the per-instance draw of `all_clauses`


@struct.dataclass
class ArenaState:
    skill: skills.SkillState
    op: jnp.ndarray  # [B] index of the running op in the query's program
    started: jnp.ndarray  # [B] the op's skill has been started
    stopped: jnp.ndarray  # [B]
    failed: jnp.ndarray  # [B]
    wait: jnp.ndarray  # [B] control steps spent waiting to see the op's target
    target: jnp.ndarray  # [B, 3] the running skill's target, fixed when it started
    seen: jnp.ndarray  # [B, N_CODES] visual memory: code seen since the last refresh
    centroid: jnp.ndarray  # [B, N_CODES, 3]
    top: jnp.ndarray  # [B, N_CODES] highest point's z
    axis: jnp.ndarray  # [B, N_CODES] angle of the points' principal axis in the table plane
    key: jnp.ndarray  # [B, 2]
    all_clauses: jnp.ndarray  # [B] bool: this instance follows every clause (drawn at init)


def _half_height_table() -> np.ndarray:
    """Resting half-height of each object code (what the stand-in knows of its catalogue)."""
    h = np.zeros(N_CODES, np.float32)
    for name in C.OBJECT_VOCAB:
        size, _ = world.object_look(name)
        h[C.object_seg(name)] = size[0]  # sphere radius, lying capsule radius, block half
    return h


def _elongated_table() -> np.ndarray:
    e = np.zeros(N_CODES, bool)
    for name in C.OBJECT_VOCAB:
        if name in C.FRUIT and C.FRUIT[name][0] == "capsule":
            e[C.object_seg(name)] = True
    return e


def _container_floor_table() -> np.ndarray:
    z = np.zeros(N_CODES, np.float32)
    for k, name in enumerate(C.CONTAINER_NAMES):
        z[C.SEG_CONTAINER_BASE + k] = C.CONTAINERS[name][1]
    return z


class ArenaProcedural:
    """``name`` carries the level: compiled programs are cached by name and config."""

    world = "tabletop"

    def __init__(self, config: ArenaConfig | None = None, level: str | None = None):
        if config is None:
            if level not in LEVELS:
                raise ValueError(f"unknown arena-procedural level {level!r}; known: {', '.join(LEVELS)}")
            config = LEVELS[level]
        self.config = config
        self.name = f"arena-procedural-{config.level}"
        rot = np.zeros(9)
        import mujoco
        mujoco.mju_quat2Mat(rot, world.look_quat(C.AGENTVIEW_POS, C.AGENTVIEW_TARGET))
        rays = world.camera_rays(config.width, config.height, C.AGENTVIEW_HFOV_DEG) @ rot.reshape(3, 3).T
        self._cam = jnp.asarray(C.AGENTVIEW_POS, jnp.float32)
        self._rays = jnp.asarray(rays, jnp.float32)  # [HW, 3] world directions
        self._half = jnp.asarray(_half_height_table())
        self._floor = jnp.asarray(_container_floor_table())
        self._elongated = jnp.asarray(_elongated_table())

    # ---- host side --------------------------------------------------------------------------
    def encode(self, text: str) -> dict[str, np.ndarray]:
        """ops [MAX_OPS, 3] (skill, code, place kind) of every clause it understands, n_ops (those of
        the first max_clauses clauses), n_all (all of them), clauses (in the whole text)."""
        clauses = language.parse(text)
        ops, n_ops = [], None
        for k, c in enumerate(clauses):
            if k == self.config.max_clauses:
                n_ops = len(ops)
            if c.kind == "open":
                ops.append((SK["open_drawer"], C.SEG_HANDLE, PLACE_DRAWER))
            elif c.kind == "close":
                ops.append((SK["close_drawer"], C.SEG_HANDLE, PLACE_DRAWER))
            elif c.kind == "place":
                ops.append((SK["pick"], C.object_seg(c.subject), PLACE_OBJECT))
                ops.append((SK["place"], *_place_code(c.place)))
            else:
                break  # it does not understand the rest
        if n_ops is None:  # it stopped understanding before max_clauses
            n_ops = len(ops)
        arr = np.zeros((MAX_OPS, 3), np.int32)
        ops = ops[:MAX_OPS]
        if ops:
            arr[: len(ops)] = ops
        return {"ops": arr, "n_ops": np.int32(min(n_ops, MAX_OPS)), "n_all": np.int32(len(ops)),
                "clauses": np.int32(len(clauses))}

    def init(self, batch: int, seed) -> ArenaState:
        keys = seed if getattr(seed, "ndim", 0) == 2 else jax.random.split(jax.random.PRNGKey(seed), batch)
        z = jnp.zeros(batch, jnp.int32)
        f = jnp.zeros(batch, bool)
        keys = jnp.asarray(keys)
        # its own stream (fold_in), so the per-step draws from `key` are those of p_all_clauses=0
        u = jax.vmap(lambda k: jax.random.uniform(jax.random.fold_in(k, ALL_CLAUSES_STREAM)))(keys)
        state = ArenaState(skills.skill_init(batch), z, f, jnp.ones(batch, bool), f, z, jnp.zeros((batch, 3)),
                          jnp.zeros((batch, N_CODES), bool), jnp.zeros((batch, N_CODES, 3)),
                          jnp.zeros((batch, N_CODES)), jnp.zeros((batch, N_CODES)), keys,
                          u < self.config.p_all_clauses)
        # one buffer per field: the MJX segment donates its state, and a buffer may be donated once
        return jax.tree_util.tree_map(lambda a: jnp.array(a, dtype=a.dtype, copy=True), state)

    # ---- pure JAX ---------------------------------------------------------------------------
    def perceive(self, s: ArenaState, frames: Frames, refresh) -> ArenaState:
        """Back-project the frame: per semantic code its pixel count, centroid, top and principal
        axis in the table plane (one pass of segment sums over the pixels)."""
        seg = frames.segmentation.reshape(frames.segmentation.shape[0], -1)
        pts = self._cam + frames.depth.reshape(seg.shape)[..., None] * self._rays  # [B, HW, 3]
        code, w = jnp.clip(seg, 0, N_CODES - 1), (seg >= 0).astype(pts.dtype)
        x, y, z = pts[..., 0], pts[..., 1], pts[..., 2]
        vals = w[..., None] * jnp.stack([jnp.ones_like(x), x, y, z, x * x, y * y, x * y], -1)
        sums = jax.vmap(lambda v, c: jax.ops.segment_sum(v, c, N_CODES))(vals, code)  # [B, N_CODES, 7]
        n = sums[..., 0]
        mean = sums[..., 1:] / jnp.maximum(n, 1)[..., None]
        cen, m2 = mean[..., :3], mean[..., 3:]
        top = jax.vmap(lambda v, c: jax.ops.segment_max(v, c, N_CODES))(jnp.where(seg >= 0, z, -1.0), code)
        top = jnp.maximum(top, -1.0)
        cxx, cyy = m2[..., 0] - cen[..., 0] ** 2, m2[..., 1] - cen[..., 1] ** 2
        cxy = m2[..., 2] - cen[..., 0] * cen[..., 1]
        axis = 0.5 * jnp.arctan2(2 * cxy, cxx - cyy)  # principal axis of the points in the table plane
        vis = n > 0
        seen = jnp.where(refresh[:, None], False, s.seen)
        return s.replace(seen=seen | vis, centroid=jnp.where(vis[..., None], cen, s.centroid),
                         top=jnp.where(vis, top, s.top), axis=jnp.where(vis, axis, s.axis))

    def _look(self, s: ArenaState, frames: Frames, refresh) -> ArenaState:
        """perceive a new frame; a frame seen at the step before changes nothing (perceive is
        idempotent on it), so it is skipped."""
        if frames.fresh is None:
            return self.perceive(s, frames, refresh)
        return jax.lax.cond(frames.fresh, lambda st: self.perceive(st, frames, refresh), lambda st: st, s)

    def _target(self, s: ArenaState, op, query, ee_pos, draws):
        skill, code, kind = op[:, 0], op[:, 1], op[:, 2]
        take = lambda a: jnp.take_along_axis(a, code[:, None], axis=1)[:, 0]  # noqa: E731
        cen = jnp.take_along_axis(s.centroid, code[:, None, None], axis=1)[:, 0]
        top, seen, half = take(s.top), take(s.seen), self._half[code]
        u_miss, ang, noise = draws
        # pick: the object's centre, aimed off by miss_offset when this grasp misses
        cfg = self.config
        extra = jnp.maximum(query["clauses"] - 1, 0).astype(jnp.float32)
        p_miss = cfg.grasp_miss + cfg.grasp_miss_per_clause * extra
        miss = u_miss < p_miss
        off = cfg.miss_offset * jnp.stack([jnp.cos(ang), jnp.sin(ang), jnp.zeros_like(ang)], -1)
        # the points it sees lie on the side facing the camera: push the centre back by VIEW_BIAS * size
        away = cen[:, :2] - self._cam[:2]
        away = away / jnp.maximum(jnp.linalg.norm(away, axis=-1, keepdims=True), 1e-6)
        centre = cen[:, :2] + VIEW_BIAS * half[:, None] * away
        pick = jnp.stack([centre[:, 0], centre[:, 1], top - half], -1) + jnp.where(miss[:, None], off, 0.0)
        # place: the surface the object goes onto
        surf = jnp.where(kind == PLACE_CONTAINER, self._floor[code],
                         jnp.where(kind == PLACE_DRAWER, C.DRAWER_FLOOR_Z, top))
        drawer_xy = cen[:, :2] + jnp.array([DRAWER_FROM_HANDLE, 0.0])
        xy = jnp.where((kind == PLACE_DRAWER)[:, None], drawer_xy, cen[:, :2])
        side = jnp.where(ee_pos[:, 1] > 0.1, -0.15, 0.15)  # off a place: set it down beside
        xy = jnp.where((kind == PLACE_TABLE)[:, None], ee_pos[:, :2] + jnp.stack([0 * side, side], -1), xy)
        surf = jnp.where(kind == PLACE_TABLE, 0.0, surf)
        place = jnp.concatenate([xy + cfg.place_sigma * noise, surf[:, None]], -1)
        target = jnp.where((skill == SK["pick"])[:, None], pick,
                           jnp.where((skill == SK["place"])[:, None], place, cen))
        visible = seen | (kind == PLACE_TABLE)
        # grasp across an elongated object's long axis (capsules); squares and spheres: as they come
        yaw = jnp.where(self._elongated[code], take(s.axis) + math.pi / 2, 0.0)
        return target, visible, (yaw + math.pi / 2) % math.pi - math.pi / 2

    def act(self, s: ArenaState, frames: Frames, query: dict, ctx: Context, t=0):
        s, action, _, _, _ = self.act_features(s, frames, query, ctx)
        return s, action

    def motor(self, feats, action):
        """The action of a running skill from its features: here the scripted one. A learned head
        (executors.vla) overrides this."""
        return action

    def act_features(self, s: ArenaState, frames: Frames, query: dict, ctx: Context):
        """act, plus the skill features [B, F], where a skill drove the action [B] and the
        scripted skill's own action [B, 7] (the behaviour-cloning record of executors.vla.train:
        where ``motor`` is a learned head, the scripted action labels the states it visits)."""
        restart = ctx.new_query
        s = s.replace(op=jnp.where(restart, 0, s.op), started=s.started & ~restart,
                      stopped=s.stopped & ~restart, failed=s.failed & ~restart, wait=jnp.where(restart, 0, s.wait))
        s = self._look(s, frames, ctx.refresh)
        key, draws = jax.vmap(_draws)(s.key)
        ee_pos, ee_rot = arm.ee_pose(frames.proprio)
        width = arm.finger_width(frames.proprio)
        n_ops = jnp.where(s.all_clauses, query["n_all"], query["n_ops"])
        running = ~s.stopped & (s.op < n_ops)
        op = jnp.take_along_axis(query["ops"], jnp.clip(s.op, 0, MAX_OPS - 1)[:, None, None], axis=1)[:, 0]
        target, visible, yaw = self._target(s, op, query, ee_pos, draws)
        start = running & ~s.started & visible
        waiting = running & ~s.started & ~visible
        wait = jnp.where(waiting, s.wait + 1, 0)
        lost = waiting & (wait >= self.config.search_steps)
        skill_id = jnp.where(running & (s.started | start), op[:, 0], SK["idle"])
        target = jnp.where(start[:, None], target, s.target)
        sk, action, done, failed, feats = skills.skill_step(s.skill, skill_id, target, start, ee_pos, ee_rot,
                                                            width, yaw, with_features=True)
        driving = running & (s.started | start) & ~s.skill.done & ~s.skill.failed | (start & running)
        scripted = action
        action = jnp.where(driving[:, None], self.motor(feats, action), action)
        # looking for a target it has not seen: lift the arm out of the camera's way
        look = jnp.clip(jnp.asarray(LOOK_POS) - ee_pos, -LOOK_STEP, LOOK_STEP)
        grip = jnp.where(op[:, 0] == SK["place"], -1.0, 1.0)
        look_action = jnp.concatenate([look, jnp.zeros_like(look), grip[:, None]], -1)
        action = jnp.where(waiting[:, None], look_action, action)
        started = s.started | start
        next_op = running & started & done & ~failed
        op_idx = jnp.where(next_op, s.op + 1, s.op)
        finished = running & (op_idx >= n_ops)
        fail = (running & started & failed) | lost
        stopped = s.stopped | finished | fail | (s.op >= n_ops)
        return (s.replace(skill=sk, op=op_idx, started=started & ~next_op, stopped=stopped,
                          failed=s.failed | fail, wait=wait, target=target, key=key), action, feats, driving,
                scripted)


def _draws(key):
    """One instance's random draws for a step: (next key, (u_miss, miss angle, place noise [2]))."""
    key, k1, k2, k3 = jax.random.split(key, 4)
    return key, (jax.random.uniform(k1), jax.random.uniform(k2, minval=-math.pi, maxval=math.pi),
                 jax.random.normal(k3, (2,)))


def _place_code(place: str) -> tuple[int, int]:
    if place in C.CONTAINER_NAMES:
        return C.SEG_CONTAINER_BASE + C.CONTAINER_NAMES.index(place), PLACE_CONTAINER
    if place == "drawer":
        return C.SEG_HANDLE, PLACE_DRAWER
    if place == language.TABLE:
        return 0, PLACE_TABLE
    return C.object_seg(place), PLACE_OBJECT


# The registry's factories: the world's executor config (its camera) when given.
def high(config: ArenaConfig | None = None) -> ArenaProcedural:
    return ArenaProcedural(config, level="high")


def mid(config: ArenaConfig | None = None) -> ArenaProcedural:
    return ArenaProcedural(config, level="mid")


def low(config: ArenaConfig | None = None) -> ArenaProcedural:
    return ArenaProcedural(config, level="low")
