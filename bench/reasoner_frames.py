"""What a rendered boundary frame costs (adahvla_jax.worlds.boundary_frames): the reasoner's and the
evidence's lit RGB, drawn lazily from a boundary's kept state.

    python -m bench.reasoner_frames --suite navila-lh arena-lh-l1 --size 160x120 320x240        # CPU
    python -m bench.reasoner_frames --backend mjx --batch 64 --out $OUT                          # GPU

Per suite and size: the first call (compile + one frame) and seconds per frame when one frame is
asked at a time (a VLM's ask) and when every instance of the batch is drawn at one boundary (the
evidence). Writes bench/results/reasoner_frames_<device>_<backend>.json.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path


def measure(suite: str, backend: str, batch: int, sizes, reps: int) -> dict:
    import jax
    import numpy as np

    from adahvla_jax.config import EnvConfig, EvalConfig
    from adahvla_jax.engine import make_world
    from adahvla_jax.evaluate import build_run
    run = build_run(EvalConfig(env=EnvConfig(suite=suite, backend=backend), split="test", limit=batch))
    by_id = {i["id"]: i for i in run.suite["instances"]}
    insts = [by_id[i] for i in run.instance_ids()]
    insts = (insts * (-(-batch // len(insts))))[:batch]
    world = make_world(run.suite, run.config.env, insts, run.executor)
    world.init(jax.vmap(jax.random.PRNGKey)(np.arange(batch)))
    world.views(0, 0.0, np.arange(batch))
    frames, out, R = world.rendered, {}, 0
    for w, h in sizes:
        def fresh(rows):  # a boundary not drawn before (same state): nothing comes from the cache
            nonlocal R
            R += 1
            frames.keep(R, frames.qpos[0])
            t = time.perf_counter()
            frames.render([(b, R) for b in rows], (w, h))
            return time.perf_counter() - t
        first = fresh([0])
        one = [fresh([k % batch]) for k in range(reps)]
        fresh(range(batch))  # the batch's own programs compiled
        whole = [fresh(range(batch)) / batch for _ in range(max(1, reps // 4))]
        out[f"{w}x{h}"] = {"first_call_s": round(first, 3), "s_per_frame_one_at_a_time": round(min(one), 4),
                           "s_per_frame_one_at_a_time_median": round(float(np.median(one)), 4),
                           f"s_per_frame_batch_of_{batch}": round(min(whole), 4)}
        print(suite, backend, f"{w}x{h}", out[f"{w}x{h}"], flush=True)
    world.close()
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.reasoner_frames", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--suite", nargs="+", default=["navila-lh", "arena-lh-l1"])
    ap.add_argument("--backend", choices=("mujoco", "mjx"), default="mujoco")
    ap.add_argument("--batch", type=int, default=4)
    ap.add_argument("--size", nargs="+", default=["160x120", "320x240"])
    ap.add_argument("--reps", type=int, default=4)
    ap.add_argument("--out", type=Path, default=Path("bench/results"))
    args = ap.parse_args(argv)
    from envs_mjx.jax_setup import prepare_jax
    prepare_jax()
    import jax
    import os
    sizes = [tuple(int(v) for v in s.split("x")) for s in args.size]
    dev = jax.devices()[0]
    name = (dev.device_kind if dev.platform != "cpu" else "cpu").lower().replace(" ", "-")
    doc = {"device": dev.device_kind, "platform": dev.platform, "backend": args.backend, "batch": args.batch,
           "load_avg_1min": os.getloadavg()[0], "cpu_count": os.cpu_count(),
           "results": {s: measure(s, args.backend, args.batch, sizes, args.reps) for s in args.suite}}
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / f"reasoner_frames_{name}_{args.backend}.json"
    path.write_text(json.dumps(doc, indent=1))
    print(path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
