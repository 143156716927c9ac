"""Everything between two decision boundaries, for the whole batch.

A segment is TICKS_PER_DECISION executor ticks; each tick the executor reads the camera and picks
a mid-level action, and the locomotion layer turns its command into actuator controls at 50 Hz.

- ``mjx``: the whole segment (sensors, executor, locomotion, physics) is one jitted ``lax.scan``.
- ``mujoco``: the same pure-JAX executor and locomotion functions, jitted, around the C engine
  stepping the batch over threads.

Compiled programs are cached per (body, camera, executor, locomotion, backend, batch size); the
batched model, the segmentation table and the executor's weights are arguments, so neither another
batch of instances, another harness revision (which only changes query/context arrays) nor another
checkpoint of the same head recompiles (adahvla_jax.worlds.executor_io).

An executor with ``vision`` (interface v2) also gets, each tick, the head camera's lit RGB
(``CAMERAS``, adahvla_jax.worlds.vision) and the body's velocities as ``proprio``; ``POLICY_IO``
is what a v2 policy is given and returns here (executors.chunked).
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from adahvla_jax.worlds import vision as V
from adahvla_jax.worlds.executor_io import ActionSpec, bound, checked_act, executor_key, place_params
from adahvla_jax.worlds.programs import (TRACES, MjxPlacement, Programs, c_init, cached, first_tick_only,
                                        frame_and_init_programs, live_context)
from envs_mjx.go2 import constants as C
from envs_mjx.physics import sane
from executors.base import ACTIONS, COMMANDS, DURATION_TICKS, STOP, Frames, PolicyIO, command

ACTION = ActionSpec((), len(ACTIONS), "an index into executors.base.ACTIONS")
CAMERAS = {"image": lambda env, size: _render_cameras().go2_head(env.config.body, size)}
POLICY_IO = PolicyIO("navigation", tuple(CAMERAS), 3, len(ACTIONS), True, tuple(int(d) for d in DURATION_TICKS),
                     STOP, "one score per executors.base.ACTIONS in each chunk entry (the argmax runs for its "
                     "whole duration)")


def _render_cameras():
    from envs_mjx.render import cameras
    return cameras


def body_velocity(env, qpos, qvel):
    """[B, 3] the trunk's forward and leftward speed (m/s) and yaw rate (rad/s) in its own frame:
    what odometry / an IMU reports (a v2 policy's ``state``)."""
    if env.config.body == "base":  # planar joints: x, y, yaw; their velocities in the world frame
        c, s = jnp.cos(qpos[:, 2]), jnp.sin(qpos[:, 2])
        vx, vy = qvel[:, 0], qvel[:, 1]
        return jnp.stack([c * vx + s * vy, -s * vx + c * vy, qvel[:, 2]], -1).astype(jnp.float32)
    from envs_mjx.go2.proprio import base_state
    linvel, gyro, _ = base_state(qpos, qvel)
    return jnp.concatenate([linvel[:, :2], gyro[:, 2:3]], -1).astype(jnp.float32)


@dataclass
class Boundary:
    """What the host gets at a decision boundary (numpy): per-tick actions [T, B], poses after
    each tick [T, B, 3], the boundary frame, which instances are finite (physics and executor
    output) and which of them the executor's output failed."""

    actions: np.ndarray
    poses: np.ndarray
    segmentation: np.ndarray
    depth: np.ndarray
    gid: np.ndarray
    finite: np.ndarray
    executor_fault: np.ndarray


def _program_key(env, executor, loco):
    c = env.config
    return (c.backend, c.body, c.width, c.height, env.batch, env.nsub, env.steps_per_tick,
            *executor_key(executor), loco.name, V.vision_key(executor))


def _mjx_program(env, executor, loco):
    physics = env.physics  # used for its static parts only (camera, model axes)
    rends = V.renderers(env, executor, CAMERAS)

    def segment(model, seg_table, data, es, frame, query, ctx, active, params, looks):
        TRACES["count"] += 1

        def tick(carry, t):
            data, es, seg, depth = carry
            images = V.render_jax(rends, looks, data)
            state = None if images is None else body_velocity(env, data.qpos, data.qvel)
            es, action, fault = checked_act(executor, params, ACTION, es, Frames(seg, depth, state, images=images),
                                            query, first_tick_only(ctx, t), t)
            cmd = command(action) * active[:, None]

            def control(d, _):
                u = loco.ctrl(cmd, d.qpos, d.qvel)
                return physics.step(model, d, u, env.nsub), None
            data, _ = jax.lax.scan(control, data, None, length=env.steps_per_tick)
            seg, depth, gid = env.frames_jax(model, data, seg_table)
            return (data, es, seg, depth), (action, env.pose2d(data.qpos), gid, fault)

        seg0, depth0, _ = frame
        (data, es, seg, depth), (actions, poses, gids, faults) = jax.lax.scan(
            tick, (data, es, seg0, depth0), jnp.arange(C.TICKS_PER_DECISION))
        return data, es, (seg, depth, gids[-1]), actions, poses, (sane(data.qpos, data.qvel, jnp), faults.any(0))

    return Programs((jax.jit(segment, donate_argnums=(2, 3)), *frame_and_init_programs(env)), rends)


def _c_program(env, executor, loco):
    rends = V.renderers(env, executor, CAMERAS)

    def act(es, seg, depth, query, ctx, params, images, qpos, qvel):
        TRACES["count"] += 1
        state = None if images is None else body_velocity(env, qpos, qvel)
        return checked_act(executor, params, ACTION, es, Frames(seg, depth, state, images=images), query, ctx, 0)

    def ctrl(cmd, qpos, qvel):
        TRACES["count"] += 1
        return loco.ctrl(cmd, qpos, qvel)

    def reads(es, ctx, params):  # which instances' images the next act reads (all without reads_frames)
        TRACES["count"] += 1
        ex = bound(executor, params)
        return ex.reads_frames(es, ctx) if hasattr(ex, "reads_frames") else jnp.ones(ctx.refresh.shape, bool)
    return Programs((jax.jit(act), jax.jit(ctrl), jax.jit(reads), *V.host_programs(rends, TRACES).values()), rends)


class MjxSegment(MjxPlacement):
    def __init__(self, env, executor, loco):
        super().__init__(env, executor, loco, _mjx_program, _program_key)

    def run(self, carry, query, ctx, active):
        ctx = live_context(ctx, active)  # the executor infers for running instances only
        # inputs in one canonical placement every call (outputs may come back placed otherwise),
        # so the program compiles once; a no-op on one device
        data, es, frame, query, ctx, active = self._shard((*carry, query, ctx, jnp.asarray(active)))
        data, es, frame, actions, poses, (sane_, fault) = self._run(
            self.model, self.seg_table, data, es, frame, query, ctx, active, self.params, self.looks)
        actions, poses, seg, depth, gid, sane_, fault = (
            np.asarray(x) for x in jax.device_get((actions, poses, *frame, sane_, fault)))
        return (data, es, frame), Boundary(actions, poses, seg, depth, gid, sane_ & ~fault, fault)


class CSegment:
    def __init__(self, env, executor, loco):
        self.env, self.executor, self.loco = env, executor, loco
        progs = cached(_c_program, _program_key, env, executor, loco)
        (self._act, self._ctrl, self._reads), self._rends = progs[:3], progs.renderers
        self._render = dict(zip(self._rends, progs[3:]))  # the C engine's tracers, per camera
        self.params = place_params(executor)
        self.looks = V.looks(env, self._rends)

    def init(self, seed):
        return c_init(self.env, self.executor, seed)

    def run(self, carry, query, ctx, active):
        ctx = live_context(ctx, active)  # the executor infers for running instances only
        env, phys = self.env, self.env.physics
        state, es, (seg, depth, gid) = carry
        actions, poses, fault = [], [], np.zeros(env.batch, bool)
        for t in range(C.TICKS_PER_DECISION):
            images = None
            if self._rends:  # render what the executor reads this tick
                reads = np.asarray(active, bool) & np.asarray(self._reads(es, first_tick_only(ctx, t), self.params))
                images = V.render_c(self._rends, self._render, self.looks, phys, state, reads)
            q, v = (None, None) if images is None else (phys.qpos(state), phys.qvel(state))
            es, action, f = self._act(es, seg, depth, query, first_tick_only(ctx, t), self.params, images, q, v)
            fault |= np.asarray(f)
            cmd = COMMANDS[np.asarray(action)] * active[:, None]  # numpy: no op-by-op dispatch
            if getattr(self.loco, "open_loop", False):  # ctrl depends on the command only: one call a tick
                u = np.asarray(self._ctrl(cmd, phys.qpos(state), phys.qvel(state)))
                state = phys.step(state, u, env.nsub * env.steps_per_tick, active)
            else:
                for _ in range(env.steps_per_tick):
                    u = np.asarray(self._ctrl(cmd, phys.qpos(state), phys.qvel(state)))
                    state = phys.step(state, u, env.nsub, active)
            seg, depth, gid = env.frames_host(state, active)
            actions.append(np.asarray(action))
            poses.append(np.asarray(env.pose2d(phys.qpos(state))))
        finite = np.isfinite(state).all(axis=1) & sane(phys.qpos(state), phys.qvel(state)) & ~fault
        return (state, es, (seg, depth, gid)), Boundary(np.stack(actions), np.stack(poses), seg, depth,
                                                        gid, finite, fault)


def make_segment(env, executor, loco):
    return MjxSegment(env, executor, loco) if env.config.backend == "mjx" else CSegment(env, executor, loco)
