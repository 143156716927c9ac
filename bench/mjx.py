"""The MJX backend: ceiling, real MjxSegment.run, and separately jitted pieces of the segment.

Pieces (each its own jitted program at the same batch, timed with block_until_ready):
- physics: a fori_loop over the segment's control steps of ``MjxPhysics.step(nsub)`` with constant
  ctrl. This is also the raw-physics ceiling (same program, same per-instance model fields).
- sensors: one ``NavBatch.frames_jax`` (ray cast + segmentation), three per segment.
- executor + locomotion: the segment's three ``executor.act`` ticks with their locomotion ctrl
  calls, on frames fed as scan inputs (so XLA cannot hoist the feature extraction).
- transfers: ``jax.device_get`` of what MjxSegment.run fetches, after the device work is done.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from bench.common import Setup, constant_ctrl, median, now
from envs_mjx.go2 import constants as C
from executors.base import Frames, command


def _block(x):
    return jax.block_until_ready(x)


def _copy(tree):
    return jax.tree_util.tree_map(lambda a: jnp.array(a, copy=True), tree)


def _timed(f, reps):
    out = []
    for _ in range(reps):
        t = now()
        _block(f())
        out.append(now() - t)
    return out


def physics_program(setup: Setup):
    env, phys = setup.env, setup.env.physics
    n_ctrl = C.TICKS_PER_DECISION * env.steps_per_tick

    def run(model, data, u):
        return jax.lax.fori_loop(0, n_ctrl, lambda _, d: phys.step(model, d, u, env.nsub), data)
    return jax.jit(run, donate_argnums=(1,))


def executor_program(setup: Setup):
    env, executor, loco = setup.env, setup.executor, setup.loco
    from adahvla_jax.worlds.programs import first_tick_only

    def run(es, segs, depths, query, ctx, active, qpos, qvel):
        def tick(carry, x):
            es, qpos = carry
            t, sg, dp = x
            es, action = executor.act(es, Frames(sg, dp), query, first_tick_only(ctx, t), t)
            cmd = command(action) * active[:, None]

            def control(q, _):
                u = loco.ctrl(cmd, q, qvel)
                return q.at[:, 0].add(1e-9 * u[:, 0]), None  # a use of u, so the call stays
            qpos, _ = jax.lax.scan(control, qpos, None, length=env.steps_per_tick)
            return (es, qpos), action
        (es, qpos), actions = jax.lax.scan(tick, (es, qpos), (jnp.arange(C.TICKS_PER_DECISION), segs, depths))
        return es, qpos, actions
    return jax.jit(run)


def measure(setup: Setup, reps: int = 5, nseg: int = 3) -> dict:
    from adahvla_jax.worlds.navigation.segment import MjxSegment
    env, steps = setup.env, setup.batch * setup.steps_per_segment
    out = {}

    # -- the real segment path: init, first call (compile + run), steady state
    seg = MjxSegment(env, setup.executor, setup.loco)
    t = now()
    carry = seg.init(setup.seeds())
    _block(carry)
    init_s = now() - t
    data0 = _copy(carry[0])
    warm = []  # the first call compiles; so does the second, see "note"
    for ctx in (setup.ctx_first, setup.ctx):
        t = now()
        carry, _ = seg.run(carry, setup.query, ctx, setup.active)
        warm.append(now() - t)
    full = []
    for _ in range(reps):
        t = now()
        for _ in range(nseg):
            carry, _ = seg.run(carry, setup.query, setup.ctx, setup.active)
        full.append((now() - t) / nseg)
    seg_s = median(full)
    out["rollout"] = {"segment_s": seg_s, "steps_per_s": steps / seg_s, "reps_segment_s": full,
                      "segments_per_rep": nseg, "init_s": init_s, "first_segment_s": warm[0],
                      "second_segment_s": warm[1], "compile_s_derived": sum(warm) - 2 * seg_s,
                      "method": "MjxSegment.run (jit + device_get)",
                      "note": "second_segment_s well above segment_s means the segment compiled twice "
                              "(seen before commit 3f5018a: uncommitted init arrays vs committed outputs)"}

    # -- device program vs host transfer of one segment, through the same compiled program
    data, es, frame = carry
    place = getattr(seg, "_shard", lambda tree: jax.device_put(tree))  # MjxSegment.run's placement
    q, ctx, active = place((setup.query, setup.ctx, jnp.asarray(setup.active)))
    dev, xfer = [], []
    for _ in range(reps):
        t = now()
        data, es, frame = place((data, es, frame))
        data, es, frame, actions, poses, finite = _block(seg._run(seg.model, seg.seg_table, data, es, frame,
                                                                  q, ctx, active, seg.params))
        dev.append(now() - t)
        t = now()
        jax.device_get((actions, poses, frame, finite))
        xfer.append(now() - t)

    # -- the ceiling = the physics piece
    prog = physics_program(setup)
    u = jnp.asarray(constant_ctrl(setup), jnp.float32)
    t = now()
    compiled = prog.lower(seg.model, data0, u).compile()
    ceil_compile = now() - t
    d = [_copy(data0)]

    def phys_once():
        d[0] = compiled(seg.model, d[0], u)
        return d[0]
    phys_once()
    ceil = _timed(phys_once, reps)
    out["ceiling"] = {"steps_per_s": steps / median(ceil), "reps": [steps / x for x in ceil],
                      "compile_s": ceil_compile, "method": "jit(fori_loop of MjxPhysics.step(nsub)), "
                      "the segment's control steps, constant ctrl"}

    # -- sensors: one frames_jax call per tick
    frames = jax.jit(lambda m, st, dd: env.frames_jax(m, dd, st))
    t = now()
    frames_c = frames.lower(seg.model, seg.seg_table, data).compile()
    sens_compile = now() - t
    _block(frames_c(seg.model, seg.seg_table, data))
    sens = _timed(lambda: frames_c(seg.model, seg.seg_table, data), reps)

    # -- executor + locomotion for one segment's ticks
    ex = executor_program(setup)
    seg0, depth0, _ = frame
    segs = jnp.stack([seg0] * C.TICKS_PER_DECISION)
    depths = jnp.stack([depth0] * C.TICKS_PER_DECISION)
    args = (es, segs, depths, q, ctx, active, data.qpos, data.qvel)
    t = now()
    ex_c = ex.lower(*args).compile()
    ex_compile = now() - t
    _block(ex_c(*args))
    exe = _timed(lambda: ex_c(*args), reps)

    ticks = C.TICKS_PER_DECISION
    pieces = {"physics_s": median(ceil), "sensors_s": ticks * median(sens),
              "executor_locomotion_s": median(exe), "host_transfers_s": median(xfer)}
    out["breakdown_per_segment"] = {
        **pieces, "segment_device_s": median(dev), "sensors_per_call_s": median(sens),
        "fusion_residual_s_derived": median(dev) - pieces["physics_s"] - pieces["sensors_s"]
        - pieces["executor_locomotion_s"],
        "host_glue_s_derived": seg_s - median(dev) - median(xfer),
        "compile_s": {"physics": ceil_compile, "sensors": sens_compile, "executor_locomotion": ex_compile},
    }
    return out


def transfer_bytes(setup: Setup) -> int:
    """Bytes MjxSegment.run fetches per segment (actions, poses, frame, finite)."""
    B, n = setup.batch, len(setup.env.camera.rays)
    T = C.TICKS_PER_DECISION
    return int(B * (T * 4 + T * 3 * 4 + n * (2 + 4 + 4) + 1))

