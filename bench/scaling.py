"""Multi-device scaling of the mjx backend: full-rollout throughput at 1, 2, 4, (8) devices with a
fixed batch per device, and efficiency = throughput_n / (n x throughput_1).

    python -m bench.scaling --per-device 4096 --devices 1 2 4 8 --out bench/results    # GPUs
    python -m bench.scaling --cpu --per-device 8 --devices 1 2 4 --out /tmp/scaling     # forced host devices

Each device count runs in its own process (the visible device count is fixed when JAX starts:
CUDA_VISIBLE_DEVICES on GPUs, --xla_force_host_platform_device_count on a CPU); the batch is
sharded by adahvla_jax.sharding exactly as the evaluator does it.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

CHILD = r"""
import json, sys, time
import jax, numpy as np
from bench.common import make_setup, device_info
from adahvla_jax.worlds.navigation.segment import MjxSegment
batch, reps = int(sys.argv[1]), int(sys.argv[2])
setup = make_setup("mjx", sys.argv[3], batch)
seg = MjxSegment(setup.env, setup.executor, setup.loco)
t = time.perf_counter()
carry = seg.init(setup.seeds())
carry, _ = seg.run(carry, setup.query, setup.ctx_first, setup.active)  # compile + first segment
compile_s = time.perf_counter() - t
times = []
for _ in range(reps):
    t = time.perf_counter()
    carry, _ = seg.run(carry, setup.query, setup.ctx, setup.active)
    times.append(time.perf_counter() - t)
sec = float(np.median(times))
print(json.dumps({"devices": len(jax.local_devices()), "sharded": seg.mesh is not None, "batch": batch,
                  "compile_s": compile_s, "segment_s": sec, "steps_per_s": batch * setup.steps_per_segment / sec,
                  "device": device_info()}))
"""


def run_one(n: int, per_device: int, body: str, reps: int, cpu: bool) -> dict:
    env = dict(os.environ)
    root = str(Path(__file__).resolve().parents[1])
    env["PYTHONPATH"] = root + os.pathsep + env.get("PYTHONPATH", "")
    if cpu:
        env["XLA_FLAGS"] = f"--xla_cpu_use_fusion_emitters=false --xla_force_host_platform_device_count={n}"
        env["JAX_PLATFORMS"] = "cpu"
    else:
        env["CUDA_VISIBLE_DEVICES"] = ",".join(str(k) for k in range(n))
    p = subprocess.run([sys.executable, "-c", CHILD, str(n * per_device), str(reps), body], env=env,
                       capture_output=True, text=True)
    if p.returncode != 0:
        raise RuntimeError(f"{n} devices failed:\n{p.stderr[-3000:]}")
    return json.loads(p.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--devices", type=int, nargs="+", default=[1, 2, 4])
    ap.add_argument("--per-device", type=int, default=4096)
    ap.add_argument("--body", default="go2")
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--cpu", action="store_true", help="forced host devices (a smoke run of the code path)")
    ap.add_argument("--out", type=Path, default=Path("bench/results"))
    args = ap.parse_args(argv)
    rows = [run_one(n, args.per_device, args.body, args.reps, args.cpu) for n in args.devices]
    base = next((r for r in rows if r["devices"] == 1), rows[0])
    for r in rows:
        r["efficiency"] = r["steps_per_s"] / (r["devices"] / base["devices"] * base["steps_per_s"])
        print(f"{r['devices']} device(s) B={r['batch']}: {r['steps_per_s']:,.0f} steps/s, "
              f"efficiency {r['efficiency']:.2f}, sharded={r['sharded']}")
    args.out.mkdir(parents=True, exist_ok=True)
    kind = rows[0]["device"].get("device_kind", "device").replace(" ", "-").lower()
    path = args.out / f"scaling_{kind}_{args.body}_per{args.per_device}.json"
    path.write_text(json.dumps({"per_device_batch": args.per_device, "body": args.body, "runs": rows}, indent=1))
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        fig, ax = plt.subplots(figsize=(5, 3.2))
        n = [r["devices"] for r in rows]
        ax.plot(n, [r["steps_per_s"] for r in rows], "o-", label="measured")
        ax.plot(n, [k * base["steps_per_s"] for k in n], "--", color="0.5", label="linear")
        ax.set_xlabel("devices")
        ax.set_ylabel("env-steps/s")
        ax.set_title(f"mjx {args.body}, {args.per_device} instances per device", fontsize=9)
        ax.legend()
        fig.tight_layout()
        fig.savefig(path.with_suffix(".png"), dpi=120)
    except Exception as e:  # noqa: BLE001 - the JSON is the result; the plot is a convenience
        print(f"warning: plot failed: {e}", file=sys.stderr)
    print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
