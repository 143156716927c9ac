"""Everything between two decision boundaries of the Panda world, for the whole batch.

A segment is DECISION_STEPS control steps (20 Hz) in ticks of TICK_STEPS: at each tick the
agent-view camera is cast; at each control step the executor reads the tick's frame (told
whether it is new, so it looks at it once) and the
arm's joint positions and emits a 7-D action, ``executors.arm.ArmIK`` turns it into joint
targets, and physics holds them for ``nsub`` steps.

- ``mjx``: the whole segment is one jitted ``lax.scan`` (ticks) of ``lax.scan`` (control steps).
- ``mujoco``: jitted executor + IK calls per control step, on 64 rows each (``CHUNK``), around the
  C engine's threads.

Programs are cached like the navigation segment's (adahvla_jax.worlds.navigation.segment): another batch of
instances or another harness revision never recompiles.

An executor with ``vision`` (interface v2) also gets, at each tick, the agent view's and the wrist
camera's lit RGB (``CAMERAS``, adahvla_jax.worlds.vision) for the tick's control steps; ``POLICY_IO``
is what a v2 policy is given (images, the 9 joint positions) and returns (7-D actions) here.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from adahvla_jax.worlds import vision as V
from adahvla_jax.worlds.executor_io import ActionSpec, checked_act, executor_key, place_params
from adahvla_jax.worlds.programs import (TRACES, MjxPlacement, Programs, c_init, cached, first_tick_only,
                                        frame_and_init_programs, live_context)
from envs_mjx.panda import constants as C
from envs_mjx.physics import sane
from executors.base import Frames, PolicyIO

TICKS = C.DECISION_STEPS // C.TICK_STEPS
PROPRIO = 9  # 7 arm joints, 2 finger slides (the first qpos entries)
ACTION = ActionSpec((7,), 0, "end-effector delta (3 position, 3 rotation) and gripper, per instance")
CAMERAS = {"image": lambda env, size: _render_cameras().panda_agentview(size),
           "wrist_image": lambda env, size: _render_cameras().panda_wrist(size)}
POLICY_IO = PolicyIO("tabletop", tuple(CAMERAS), PROPRIO, 7, False,
                     what="per chunk entry the 7-D action (dx, dy, dz, drx, dry, drz, gripper) of one control step")


def _render_cameras():
    from envs_mjx.render import cameras
    return cameras


def running_skill(es):
    """[B] the executor's running skill (executors.skills.SKILLS); idle for one without skills (a policy)."""
    skill = getattr(es, "skill", None)
    return skill.skill if skill is not None else jnp.zeros(es.stopped.shape, jnp.int32)


@dataclass
class ArmBoundary:
    """Host copy at a boundary: the running skill per tick [T, B], end effector (x, y, z, finger
    gap) after each tick [T, B, 4], the boundary frame, qpos [B, nq], executor flags, finite [B]
    (physics and executor output) and executor_fault [B] (the executor's output failed)."""

    skills: np.ndarray
    poses: np.ndarray
    segmentation: np.ndarray
    depth: np.ndarray
    gid: np.ndarray
    qpos: np.ndarray
    stopped: np.ndarray
    failed: np.ndarray
    finite: np.ndarray
    executor_fault: np.ndarray


def _key(env, executor, ik):
    c = env.config
    return ("arm", c.backend, c.camera, c.width, c.height, env.batch, env.nsub, *executor_key(executor),
            ik.name, V.vision_key(executor))


def ee_pose(qpos):
    """[B, 4] end-effector position and finger gap from qpos."""
    from executors import arm
    pos, _ = arm.ee_pose(qpos[:, :PROPRIO])
    return jnp.concatenate([pos, arm.finger_width(qpos)[:, None]], -1)


def _mjx_program(env, executor, ik):
    physics = env.physics
    rends = V.renderers(env, executor, CAMERAS)

    def segment(model, seg_table, data, es, frame, query, ctx, active, params, looks):
        TRACES["count"] += 1

        def tick(carry, k):
            data, es, seg, depth = carry
            images = V.render_jax(rends, looks, data)

            def control(c, j):
                d, es = c
                es, action, fault = checked_act(executor, params, ACTION, es,
                                                Frames(seg, depth, d.qpos[:, :PROPRIO], j == 0, images), query,
                                                first_tick_only(ctx, k * C.TICK_STEPS + j), k)
                u = ik.ctrl(action, d.qpos, d.qvel)
                # finished instances step on (cheaper than masking): the host keeps their state
                # from the boundary at which they finished
                return (physics.step(model, d, u, env.nsub), es), fault
            (data, es), faults = jax.lax.scan(control, (data, es), jnp.arange(C.TICK_STEPS))
            seg, depth, gid = env.frames_jax(model, data, seg_table)
            return (data, es, seg, depth), (running_skill(es), ee_pose(data.qpos), gid, faults.any(0))

        seg0, depth0, _ = frame
        (data, es, seg, depth), (sk, poses, gids, faults) = jax.lax.scan(tick, (data, es, seg0, depth0),
                                                                         jnp.arange(TICKS))
        return data, es, (seg, depth, gids[-1]), sk, poses, (sane(data.qpos, data.qvel, jnp), faults.any(0))

    return Programs((jax.jit(segment, donate_argnums=(2, 3)), *frame_and_init_programs(env)), rends)


def _c_program(env, executor, ik):
    rends = V.renderers(env, executor, CAMERAS)

    def control(es, seg, depth, qpos, qvel, query, ctx, fresh, params, images):
        TRACES["count"] += 1
        es, action, fault = checked_act(executor, params, ACTION, es,
                                        Frames(seg, depth, qpos[:, :PROPRIO], fresh, images), query, ctx, 0)
        return es, ik.ctrl(action, qpos, qvel), fault

    def ee(qpos):
        TRACES["count"] += 1
        return ee_pose(qpos)
    return Programs((jax.jit(control), jax.jit(ee), *V.host_programs(rends, TRACES).values()), rends)


class MjxArmSegment(MjxPlacement):
    def __init__(self, env, executor, ik):
        super().__init__(env, executor, ik, _mjx_program, _key)

    def run(self, carry, query, ctx, active):
        ctx = live_context(ctx, active)  # the executor infers for running instances only
        data, es, frame, query, ctx, active = self._shard((*carry, query, ctx, jnp.asarray(active)))
        data, es, frame, sk, poses, (sane_, fault) = self._run(self.model, self.seg_table, data, es, frame, query,
                                                               ctx, active, self.params, self.looks)
        sk, poses, seg, depth, gid, qpos, stopped, failed, sane_, fault = (np.asarray(x) for x in jax.device_get(
            (sk, poses, *frame, data.qpos, es.stopped, es.failed, sane_, fault)))
        return (data, es, frame), ArmBoundary(sk, poses, seg, depth, gid, qpos, stopped, failed, sane_ & ~fault, fault)


class CArmSegment:
    def __init__(self, env, executor, ik):
        self.env, self.executor = env, executor
        progs = cached(_c_program, _key, env, executor, ik)
        (self._control, self._ee), self._rends = progs[:2], progs.renderers
        self._render = dict(zip(self._rends, progs[2:]))  # the C engine's tracers, per camera
        self.params = place_params(executor)
        self.looks = V.looks(env, self._rends)

    def init(self, seed):
        state, es, frame = c_init(self.env, self.executor, seed)
        return state, [_rows(es, s) for s in _chunks(self.env.batch)], frame  # the executor's state, by chunk

    def run(self, carry, query, ctx, active):
        ctx = live_context(ctx, active)  # the executor infers for running instances only
        env, phys = self.env, self.env.physics
        state, es, (seg, depth, gid) = carry
        chunks = _chunks(env.batch)
        queries = [_rows(query, s) for s in chunks]  # the segment's queries, by chunk
        skills, poses, fault = [], [], np.zeros(env.batch, bool)
        for k in range(TICKS):
            images = V.render_c(self._rends, self._render, self.looks, phys, state, active)
            for j in range(C.TICK_STEPS):
                qpos, qvel, step_ctx = phys.qpos(state), phys.qvel(state), first_tick_only(ctx, k * C.TICK_STEPS + j)
                out = [self._control(es[c], seg[s], depth[s], qpos[s], qvel[s], queries[c], _rows(step_ctx, s),
                                     np.bool_(j == 0), self.params, _rows(images, s)) for c, s in enumerate(chunks)]
                es = [o[0] for o in out]
                fault |= np.concatenate([np.asarray(o[2]) for o in out])
                state = phys.step(state, np.concatenate([np.asarray(o[1]) for o in out]), env.nsub, active)
            seg, depth, gid = env.frames_host(state, active)
            skills.append(np.concatenate([np.asarray(running_skill(e)) for e in es]))
            qpos = phys.qpos(state)
            poses.append(np.concatenate([np.asarray(self._ee(qpos[s])) for s in chunks]))
        qpos = np.array(phys.qpos(state))
        finite = np.isfinite(state).all(axis=1) & sane(phys.qpos(state), phys.qvel(state)) & ~fault
        stopped, failed = (np.concatenate([np.asarray(getattr(e, f)) for e in es]) for f in ("stopped", "failed"))
        return (state, es, (seg, depth, gid)), ArmBoundary(np.stack(skills), np.stack(poses), seg, depth, gid,
                                                           qpos, stopped, failed, finite, fault)


# Rows per executor call on the C engine. XLA's CPU kernels for the executor and the IK pick their
# tiling from the row count: the same instance came out otherwise in a batch of 256 than in one of
# 64 (5 of 64 table-top rollouts, one success flipped), so that a rollout's outcome depended on
# what shared its batch. Called in chunks of CHUNK rows, every row is computed by the same program.
CHUNK = 64


def _chunks(batch: int) -> list:
    return [slice(a, min(a + CHUNK, batch)) for a in range(0, batch, CHUNK)]


def _rows(tree, s):
    """Rows s of every array in a pytree (None stays None)."""
    return None if tree is None else jax.tree_util.tree_map(lambda x: x[s], tree)


def make_arm_segment(env, executor, ik):
    return MjxArmSegment(env, executor, ik) if env.config.backend == "mjx" else CArmSegment(env, executor, ik)
