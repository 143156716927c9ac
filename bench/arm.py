"""Panda table-top rollout throughput against its raw-physics ceiling, on either backend.

    MENAGERIE_ROOT=$(realpath ../shared/menagerie) python -m bench.arm --backend mujoco --batch 16 --out bench/results
    python -m bench.arm --backend mjx --batch 4096 --out $OUT          # on a GPU

- rollout: the real segment (``adahvla_jax.worlds.tabletop.segment``: arena-procedural-high, panda-diffik,
  the agent-view camera every tick, the scene with all its objects, containers and the drawer),
  queries encoded from the suite's real instructions; the first segment starts every skill.
- ceiling: raw physics of the same batch (same per-instance model fields), constant ctrl
  (the home pose), as many physics steps as a segment: jit(fori_loop(MjxPhysics.step)) on
  ``mjx``, one ``CPhysics.step`` call on ``mujoco``.

Env-steps are physics steps (batch x steps / s), as in the navigation benchmark; the JSON also
gives control steps/s (20 Hz VLA steps: physics steps / nsub). Writes
``<device>_<backend>_panda_B<batch>.json``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from bench.common import HostLoad, median, now, prepare_jax

TARGET_GPU_STEPS_PER_S = 1_000_000  # the floor at B=4096 on an H100/H200
CAMERA = (64, 48)  # the evaluator's table-top camera (adahvla_jax.evaluate.parse_camera)


def _block(x):
    import jax
    return jax.block_until_ready(x)


def measure(backend: str, batch: int, suite_name: str, reps: int) -> dict:
    import jax
    import jax.numpy as jnp

    from adahvla_jax import registry
    from adahvla_jax.worlds import load_suite
    from adahvla_jax.worlds.tabletop.segment import make_arm_segment
    from envs_mjx.panda import constants as C
    from envs_mjx.panda.batch import BatchConfig, PandaBatch
    from executors.arm import ArmIK
    from executors.base import Context
    from bench.common import device_info

    load = HostLoad()
    suite = load_suite(suite_name)
    pool = suite["instances"]
    insts = [pool[b % len(pool)] for b in range(batch)]
    t0 = now()
    from dataclasses import replace
    from executors.arena_procedural import LEVELS
    env = PandaBatch(BatchConfig(backend=backend, width=CAMERA[0], height=CAMERA[1]), insts)
    ex = registry.make_executor("arena-procedural-high", config=replace(LEVELS["high"], width=CAMERA[0],
                                                                        height=CAMERA[1]))
    seg = make_arm_segment(env, ex, ArmIK())
    keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.PRNGKey(0), i))(np.arange(batch, dtype=np.uint32))
    carry = seg.init(keys)
    setup_s = now() - t0
    enc = {}
    rows = [enc.setdefault(i["instruction"], ex.encode(i["instruction"])) for i in insts]
    query = {k: np.stack([r[k] for r in rows]) for k in rows[0]}
    nf = np.full(batch, 4, np.int32)
    first = Context(refresh=np.ones(batch, bool), new_query=np.ones(batch, bool), n_frames=nf)
    later = Context(refresh=np.zeros(batch, bool), new_query=np.zeros(batch, bool), n_frames=nf)
    active = np.ones(batch, bool)
    t = now()
    carry, _ = seg.run(carry, query, first, active)
    first_s = now() - t  # compile (mjx) + one segment
    times = []
    for _ in range(reps):
        t = now()
        carry, bd = seg.run(carry, query, later, active)
        times.append(now() - t)
    steps = C.DECISION_STEPS * env.nsub  # physics steps per segment
    rollout = batch * steps / median(times)

    # ceiling: same physics steps, constant ctrl, from the rollout's state
    ctrl = np.tile(env.home_ctrl[:1], (batch, 1))
    if backend == "mjx":
        phys = env.physics
        prog = jax.jit(lambda m, d, u: jax.lax.fori_loop(0, C.DECISION_STEPS, lambda _, dd: phys.step(m, dd, u, env.nsub), d))
        data = carry[0]
        u = seg._shard(jnp.asarray(ctrl, jnp.float32))
        t = now()
        data = _block(prog(seg.model, data, u))
        ceil_compile = now() - t
        ceil = []
        for _ in range(reps):
            t = now()
            data = _block(prog(seg.model, data, u))
            ceil.append(now() - t)
    else:
        state = carry[0]
        ceil_compile, ceil = 0.0, []
        for _ in range(reps):
            t = now()
            state = env.physics.step(state, ctrl, steps)
            ceil.append(now() - t)
    ceiling = batch * steps / median(ceil)
    env.close()
    info = device_info()
    rec = {"device": info, "backend": backend, "body": "panda", "suite": suite_name, "batch": batch,
           "scene": {"nq": env.model.nq, "nv": env.model.nv, "ngeom": env.model.ngeom, "nsub": env.nsub,
                     "physics_steps_per_segment": steps, "camera": [env.config.width, env.config.height],
                     "executor": ex.name},
           "setup_s": setup_s, "first_segment_s": first_s, "ceiling_compile_s": ceil_compile,
           "segment_s": times, "ceiling_s": ceil, "host_load": load.read(),
           "summary": {"steps_per_s": rollout, "ceiling_steps_per_s": ceiling, "ratio": rollout / ceiling,
                       "control_steps_per_s": rollout / env.nsub}}
    if backend == "mjx" and info.get("platform") == "gpu" and batch == 4096:
        rec["summary"].update(target_steps_per_s=TARGET_GPU_STEPS_PER_S,
                              target_met=rollout >= TARGET_GPU_STEPS_PER_S)
    return rec


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--backend", choices=("mjx", "mujoco"), default="mujoco")
    ap.add_argument("--batch", type=int, nargs="+", default=[16])
    ap.add_argument("--suite", default="arena-lh-l1")
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--out", type=Path, default=Path("bench/results"))
    args = ap.parse_args(argv)
    prepare_jax()
    args.out.mkdir(parents=True, exist_ok=True)
    from bench.throughput import slug
    for b in args.batch:
        rec = measure(args.backend, b, args.suite, args.reps)
        name = rec['device']['device_kind'] if rec['device']['platform'] == 'gpu' else rec['device']['cpu_model']
        path = args.out / f"{slug(name)}_{args.backend}_panda_B{b}.json"
        path.write_text(json.dumps(rec, indent=1))
        s = rec["summary"]
        print(json.dumps({"batch": b, "backend": args.backend, "steps_per_s": round(s["steps_per_s"]),
                          "ceiling": round(s["ceiling_steps_per_s"]), "ratio": round(s["ratio"], 3),
                          "first_segment_s": round(rec["first_segment_s"], 1), "file": str(path)}), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
