"""Everything between two decision boundaries, for the whole batch.

A segment is TICKS_PER_DECISION executor ticks; each tick the executor reads the camera and picks
a mid-level action, and the locomotion layer turns its command into actuator controls at 50 Hz.

- ``mjx``: the whole segment (sensors, executor, locomotion, physics) is one jitted ``lax.scan``,
  compiled once per (suite, executor, backend, batch size); harness revisions only change the
  query/context arrays, so a new revision never recompiles.
- ``mujoco``: the same pure-JAX executor and locomotion functions, jitted, around the C engine
  stepping the batch over threads.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from envs_mjx.go2 import constants as C
from executors.base import Context, Frames, command


@dataclass
class Boundary:
    """What the host gets at a decision boundary (numpy): per-tick actions [T, B], poses after
    each tick [T, B, 3], the boundary frame, and which instances have finite physics."""

    actions: np.ndarray
    poses: np.ndarray
    segmentation: np.ndarray
    depth: np.ndarray
    gid: np.ndarray
    finite: np.ndarray


class TraceCounter:
    """Counts traces of the jitted segment: a new harness revision must never add one."""

    def __init__(self):
        self.count = 0


class MjxSegment:
    def __init__(self, env, executor, loco):
        self.env, self.executor, self.loco = env, executor, loco
        self.traces = TraceCounter()
        self.seg_table = jnp.asarray(env.seg_table, jnp.int16)
        self._run = jax.jit(self._segment, donate_argnums=(0, 1))
        self._frame = jax.jit(lambda d: env.frames_jax(d, self.seg_table))

    def init(self, seed):
        data = self.env.init()
        es = self.executor.init(self.env.batch, seed)
        return data, es, self._frame(data)

    def _segment(self, data, es, frame, query, ctx, active):
        self.traces.count += 1  # runs only while tracing
        env, executor, loco = self.env, self.executor, self.loco
        no_ctx = Context(refresh=jnp.zeros_like(ctx.refresh), new_query=jnp.zeros_like(ctx.new_query),
                         n_frames=ctx.n_frames)

        def tick(carry, t):
            data, es, seg, depth = carry
            c = jax.tree_util.tree_map(lambda a, b: jnp.where(t == 0, a, b), ctx, no_ctx)
            es, action = executor.act(es, Frames(seg, depth), query, c, t)
            cmd = command(action) * active[:, None]

            def control(d, _):
                u = loco.ctrl(cmd, env.physics.qpos(d), env.physics.qvel(d))
                return env.physics.step(d, u, env.nsub), None
            data, _ = jax.lax.scan(control, data, None, length=env.steps_per_tick)
            seg, depth, gid = env.frames_jax(data, self.seg_table)
            return (data, es, seg, depth), (action, env.pose2d(env.physics.qpos(data)), gid)

        seg0, depth0, _ = frame
        (data, es, seg, depth), (actions, poses, gids) = jax.lax.scan(
            tick, (data, es, seg0, depth0), jnp.arange(C.TICKS_PER_DECISION))
        finite = jnp.isfinite(data.qpos).all(axis=1) & jnp.isfinite(data.qvel).all(axis=1)
        return data, es, (seg, depth, gids[-1]), actions, poses, finite

    def run(self, carry, query, ctx, active):
        data, es, frame = carry
        data, es, frame, actions, poses, finite = self._run(data, es, frame, query, ctx, jnp.asarray(active))
        host = jax.device_get((actions, poses, frame, finite))
        actions, poses, (seg, depth, gid), finite = host
        return (data, es, frame), Boundary(np.asarray(actions), np.asarray(poses), np.asarray(seg),
                                           np.asarray(depth), np.asarray(gid), np.asarray(finite))


class CSegment:
    def __init__(self, env, executor, loco):
        self.env, self.executor, self.loco = env, executor, loco
        self.traces = TraceCounter()

        def act(es, seg, depth, query, ctx):
            self.traces.count += 1
            return executor.act(es, Frames(seg, depth), query, ctx)

        def ctrl(cmd, qpos, qvel):
            self.traces.count += 1
            return loco.ctrl(cmd, qpos, qvel)
        self._act = jax.jit(act)
        self._ctrl = jax.jit(ctrl)

    def init(self, seed):
        state = self.env.init()
        return state, self.executor.init(self.env.batch, seed), self.env.frames_host(state)

    def run(self, carry, query, ctx, active):
        env = self.env
        state, es, (seg, depth, gid) = carry
        actions, poses = [], []
        no_ctx = Context(refresh=jnp.zeros_like(ctx.refresh), new_query=jnp.zeros_like(ctx.new_query),
                         n_frames=ctx.n_frames)
        for t in range(C.TICKS_PER_DECISION):
            es, action = self._act(es, seg, depth, query, ctx if t == 0 else no_ctx)
            cmd = np.asarray(command(action)) * active[:, None]
            for _ in range(env.steps_per_tick):
                phys = env.physics
                u = np.asarray(self._ctrl(cmd, phys.qpos(state), phys.qvel(state)))
                state = phys.step(state, u, env.nsub, active)
            seg, depth, gid = env.frames_host(state, active)
            actions.append(np.asarray(action))
            poses.append(np.asarray(env.pose2d(env.physics.qpos(state))))
        qv = np.concatenate([env.physics.qpos(state), env.physics.qvel(state)], axis=1)
        finite = np.isfinite(qv).all(axis=1)
        return (state, es, (seg, depth, gid)), Boundary(np.stack(actions), np.stack(poses), seg, depth,
                                                        gid, finite)


def make_segment(env, executor, loco):
    return MjxSegment(env, executor, loco) if env.config.backend == "mjx" else CSegment(env, executor, loco)
