"""The C-engine backend (``mujoco``): ceiling, real segment, and a timed copy of CSegment.run.

All numbers are direct wall-clock measurements on the host unless a key says ``derived``. The
ceiling and the segment are measured in alternation (rep by rep) so that a noisy shared CPU hits
both alike; medians are reported.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import jax
import mujoco
import numpy as np

from bench.common import HostLoad, Setup, constant_ctrl, median, now
from envs_mjx.go2 import constants as C
from executors.base import COMMANDS

_FULL = mujoco.mjtState.mjSTATE_FULLPHYSICS


def ceiling_call(setup: Setup, state: np.ndarray, nstep: int) -> float:
    """Seconds of one CPhysics.step call of nstep physics steps with constant ctrl, from the
    rollout's current state (same models, same layouts, same state distribution)."""
    u = constant_ctrl(setup)
    t = now()
    setup.env.physics.step(state, u, nstep)
    return now() - t


def timed_segment(seg, carry, query, ctx, active):
    """A copy of CSegment.run with a clock around each piece (seconds per piece)."""
    from adahvla_jax.worlds.programs import first_tick_only
    env, phys = seg.env, seg.env.physics
    T = dict.fromkeys(("executor", "command", "locomotion", "physics", "sensors", "host_other"), 0.0)
    state, es, (sg, depth, gid) = carry
    actions, poses = [], []
    t0 = now()
    for t in range(C.TICKS_PER_DECISION):
        a = now()
        es, action, _ = seg._act(es, sg, depth, query, first_tick_only(ctx, t), seg.params, None, None, None)
        action = np.asarray(action)  # waits for the jitted act
        b = now()
        cmd = COMMANDS[np.asarray(action)] * active[:, None]  # numpy: no op-by-op dispatch
        c = now()
        T["executor"] += b - a
        T["command"] += c - b
        open_loop = getattr(seg.loco, "open_loop", False)  # as CSegment: one ctrl call a tick
        for _ in range(1 if open_loop else env.steps_per_tick):
            a = now()
            u = np.asarray(seg._ctrl(cmd, phys.qpos(state), phys.qvel(state)))
            b = now()
            state = phys.step(state, u, env.nsub * (env.steps_per_tick if open_loop else 1), active)
            c = now()
            T["locomotion"] += b - a
            T["physics"] += c - b
        a = now()
        sg, depth, gid = env.frames_host(state, active)
        b = now()
        actions.append(np.asarray(action))
        poses.append(np.asarray(env.pose2d(phys.qpos(state))))
        T["sensors"] += b - a
        T["host_other"] += now() - b
    a = now()
    np.isfinite(state).all(axis=1)
    np.stack(actions), np.stack(poses)
    T["host_other"] += now() - a
    T["total"] = now() - t0
    return (state, es, (sg, depth, gid)), T


def roundtrip_per_call(setup: Setup, n: int = 200) -> float:
    """A jitted identity on the ctrl call's arguments, numpy in and out: the host<->JAX round trip
    (dispatch + conversion) that every jitted call in the C loop pays."""
    f = jax.jit(lambda cmd, q, v: cmd)
    cmd = np.zeros((setup.batch, 2), np.float32)
    q = np.zeros((setup.batch, setup.env.model.nq))
    v = np.zeros((setup.batch, setup.env.model.nv))
    np.asarray(f(cmd, q, v))
    t = now()
    for _ in range(n):
        np.asarray(f(cmd, q, v))
    return (now() - t) / n


def variants(setup: Setup, state: np.ndarray) -> dict:
    """What-if timings (direct) for the suggestions in the report: per segment, same batch."""
    env, phys = setup.env, setup.env.physics
    B, nsub, spt = setup.batch, env.nsub, env.steps_per_tick
    u = constant_ctrl(setup)
    nsens = env.model.nsensordata
    out = {}

    def rollout(nstep, calls):
        ctl = np.ascontiguousarray(np.repeat(u[:, None, :], nstep, axis=1))
        st = np.empty((B, nstep, phys.nstate))
        sd = np.empty((B, nstep, nsens))
        s = np.ascontiguousarray(state)
        t = now()
        for _ in range(calls):
            phys._rollout.rollout(phys.models, phys._datas, s, ctl, skip_checks=True, nstep=nstep,
                                  state=st, sensordata=sd)
            s = np.ascontiguousarray(st[:, -1])
        return now() - t

    ticks = C.TICKS_PER_DECISION
    x, t = state, now()
    for _ in range(ticks * spt):
        x = phys.step(x, u, nsub)
    out["physics_as_now_s"] = now() - t  # CPhysics.step per control step (what CSegment does)
    out["physics_skip_checks_s"] = rollout(nsub, ticks * spt)  # preallocated, no Python checks
    out["physics_one_call_per_tick_s"] = rollout(nsub * spt, ticks)  # open-loop locomotion only
    out["sensors_as_now_s"] = _time(lambda: env.frames_host(state), ticks)
    pool = ThreadPoolExecutor(phys.nthread)
    datas = [mujoco.MjData(env.model) for _ in range(B)]
    out["sensors_threaded_s"] = _time(lambda: list(pool.map(lambda b: _cast_one(phys, datas[b], b, state[b]),
                                                            range(B))), ticks)
    pool.shutdown()
    return out


def _cpu() -> float:
    import os
    t = os.times()
    return t.user + t.system


def _time(f, n):
    t = now()
    for _ in range(n):
        f()
    return now() - t


def _cast_one(phys, d, b, row):
    """CPhysics.cast for one instance on its own MjData (so instances can run on several threads;
    mj_multiRay releases the GIL)."""
    cam = phys.camera
    mujoco.mj_setState(phys.models[b], d, row, _FULL)
    mujoco.mj_kinematics(phys.models[b], d)
    r = d.xmat[cam.body].reshape(3, 3)
    vec = np.ascontiguousarray((cam.rays @ r.T).reshape(-1))
    g, dist = np.empty(len(cam.rays), np.int32), np.empty(len(cam.rays))
    mujoco.mj_multiRay(phys.models[b], d, d.xpos[cam.body] + r @ cam.offset, vec, phys._geomgroup, 1,
                       cam.body, g, dist, None, len(cam.rays), cam.range)
    return g, dist


def measure(setup: Setup, reps: int = 5, nseg: int = 2, ceiling_steps: int = 1000) -> dict:
    from adahvla_jax.worlds.navigation.segment import CSegment
    seg = CSegment(setup.env, setup.executor, setup.loco)
    t = now()
    carry = seg.init(setup.seeds())
    init_s = now() - t
    t = now()
    carry, _ = seg.run(carry, setup.query, setup.ctx_first, setup.active)  # jit compile + one segment
    first_s = now() - t
    steps = setup.batch * setup.steps_per_segment
    ceil, full, parts, whatif, load = [], [], [], [], HostLoad()
    cpu_c, cpu_s = [], []  # process CPU seconds (all threads) per ceiling call / per segment
    for _ in range(reps):  # interleaved, so a busy host hits ceiling and rollout alike
        tc = ts = 0.0
        for _ in range(nseg):
            c0 = _cpu()
            tc += ceiling_call(setup, carry[0], ceiling_steps)
            c1, t = _cpu(), now()
            carry, _ = seg.run(carry, setup.query, setup.ctx, setup.active)
            ts += now() - t
            cpu_c.append(c1 - c0)
            cpu_s.append(_cpu() - c1)
        ceil.append(setup.batch * ceiling_steps * nseg / tc)
        full.append(ts / nseg)
        carry, T = timed_segment(seg, carry, setup.query, setup.ctx, setup.active)
        parts.append(T)
        whatif.append(variants(setup, carry[0]))
    seg_s = median(full)
    ratios = [steps / f / c for f, c in zip(full, ceil)]
    br = {k: median([p[k] for p in parts]) for k in parts[0]}
    rt = roundtrip_per_call(setup)
    ncalls = C.TICKS_PER_DECISION * (setup.env.steps_per_tick + 1)
    ceiling = median(ceil)
    br_out = {f"{k}_s": v for k, v in br.items() if k != "total"}
    br_out.update({
        "instrumented_total_s": br["total"],
        "host_transfers_s_derived": rt * ncalls,  # share of executor + locomotion: round trips
        "jax_roundtrip_per_call_s": rt, "jax_calls_per_segment": ncalls,
        "physics_call_overhead_s_derived": br["physics"] - steps / ceiling,
        "physics_calls_per_segment": C.TICKS_PER_DECISION * setup.env.steps_per_tick,
    })
    return {
        "ceiling": {"steps_per_s": ceiling, "reps": ceil, "method": f"CPhysics.step, one call of "
                    f"{ceiling_steps} steps, constant ctrl, from the rollout's state", "compile_s": 0.0},
        "ratio_per_rep": ratios, "ratio_median_of_reps": median(ratios), "host_load": load.read(),
        # CPU seconds per physics step, ceiling over rollout: less sensitive to other load on the host
        # than wall time, blind to threads waiting on each other
        "ratio_cpu_time": (median(cpu_c) / (setup.batch * ceiling_steps)) / (median(cpu_s) / steps),
        "rollout": {"segment_s": seg_s, "steps_per_s": steps / seg_s, "reps_segment_s": full,
                    "segments_per_rep": nseg, "init_s": init_s, "first_segment_s": first_s,
                    "compile_s_derived": first_s - seg_s, "method": "CSegment.run"},
        "breakdown_per_segment": br_out,
        "variants_per_segment": {k: median([w[k] for w in whatif]) for k in whatif[0]},
    }
