"""Rollout throughput against the raw-physics ceiling, per backend, body and batch size.

    MENAGERIE_ROOT=$(realpath ../shared/menagerie) \
        python -m bench.throughput --backend mujoco --body go2 --batch 16 64 --out bench/results
    python -m bench.throughput --backend mjx --body go2 base --batch 1024 4096 --out $OUT   # on a GPU
    python -m bench.throughput --plot-only --out bench/results                               # replot

For each (backend, body, batch) it writes ``<device>_<backend>_<body>_B<batch>.json`` with:

- ceiling: raw physics of the same scene and batch (same per-instance models / layout fields),
  constant ctrl, no sensors / executor: env-steps/s = batch x physics steps / s.
- rollout: the real segment path (CSegment.run / MjxSegment.run) with the navila-procedural
  executor and the body's locomotion, queries encoded from real navila-lh instructions, counted in
  physics env-steps/s; ratio = rollout / ceiling.
- breakdown_per_segment: the segment's wall time split into its pieces (see bench/cpu.py and
  bench/mjx.py for how each is timed); engine: run_batch with the harness and the default
  reasoner in the loop, split per boundary (bench/engine_timing.py).
- breakdown_per_boundary: the unified split; keys ending in ``_derived`` are differences or
  estimates, all others are direct clock readings.

and, per (device, backend, body), ``throughput_<device>_<backend>_<body>.png``.
"""

from __future__ import annotations

import argparse
import gc
import json
import re
import sys
import traceback
from pathlib import Path

from bench.common import now, prepare_jax

TARGETS = {("mujoco", "go2", "cpu"): 0.70, ("mjx", None, "gpu"): 0.50}  # ratio floors (the issue)
MAX_OTHER_CORES = 0.5  # a CPU run with more cores busy elsewhere is marked unreliable


def slug(s: str) -> str:
    return re.sub(r"[^A-Za-z0-9]+", "-", s).strip("-").lower() or "device"


def unified(backend: str, seg: dict, engine: dict | None) -> dict:
    """One boundary = one segment + one harness step: the same keys for both backends."""
    b = seg
    if backend == "mujoco":
        out = {"physics_s": b["physics_s"],
               "executor_locomotion_s": b["executor_s"] + b["command_s"] + b["locomotion_s"],
               "of_which_host_jax_roundtrips_s_derived": b["host_transfers_s_derived"],
               "sensors_s": b["sensors_s"], "host_transfers_s": None, "host_other_s": b["host_other_s"]}
    else:
        out = {"physics_s": b["physics_s"], "executor_locomotion_s": b["executor_locomotion_s"],
               "sensors_s": b["sensors_s"], "host_transfers_s": b["host_transfers_s"],
               "fusion_residual_s_derived": b["fusion_residual_s_derived"],
               "host_glue_s_derived": b["host_glue_s_derived"]}
    if engine:
        pb = engine["per_boundary"]
        out.update({"harness_reasoner_s": pb["harness_reasoner_s"], "reasoner_s": pb["reasoner_s"],
                    "rgb_s": pb["rgb_s"], "engine_other_s_derived": pb["other_s_derived"]})
    return out


def target_for(backend, body, platform, batch):
    floor = TARGETS.get((backend, body, platform))
    if floor is None and backend == "mjx" and platform == "gpu" and batch == 4096:
        floor = TARGETS[("mjx", None, "gpu")]
    return floor


def run_one(backend: str, body: str, batch: int, args, device: dict) -> dict:
    from bench.common import HostLoad, make_setup
    t0, load = now(), HostLoad()
    rec = {"device": device, "backend": backend, "body": body, "batch": batch}
    setup = make_setup(backend, body, batch, jit_init=args.jit_init)
    rec["jit_init"] = bool(args.jit_init and backend == "mjx")
    rec["scene"] = setup.scene()
    rec["setup_s"] = now() - t0
    if backend == "mujoco":
        from bench import cpu
        res = cpu.measure(setup, reps=args.reps, nseg=args.nseg, ceiling_steps=args.ceiling_steps)
    else:
        from bench import mjx
        res = mjx.measure(setup, reps=args.reps, nseg=args.nseg)
        res["breakdown_per_segment"]["transfer_bytes"] = mjx.transfer_bytes(setup)
    setup.env.close()
    del setup
    gc.collect()
    rec.update(res)
    eng = None
    if args.engine_decisions > 0:
        from bench import engine_timing
        try:
            eng = engine_timing.measure(backend, body, batch, max_decisions=args.engine_decisions)
        except Exception as e:  # noqa: BLE001 - a failed engine run is recorded, not fatal
            eng = {"error": f"{type(e).__name__}: {e}", "traceback": traceback.format_exc()[-2000:]}
        rec["engine"] = eng
    ok_eng = eng if eng and "error" not in eng else None
    rec["breakdown_per_boundary"] = unified(backend, rec["breakdown_per_segment"], ok_eng)
    full, ceil = rec["rollout"]["steps_per_s"], rec["ceiling"]["steps_per_s"]
    floor = target_for(backend, body, device["platform"], batch)
    rec["summary"] = {
        "steps_per_s": full, "ceiling_steps_per_s": ceil, "ratio": full / ceil,
        "ratio_median_of_reps": rec.get("ratio_median_of_reps"), "ratio_cpu_time": rec.get("ratio_cpu_time"),
        "engine_steps_per_s": ok_eng["steps_per_s"] if ok_eng else None,
        "engine_ratio": ok_eng["steps_per_s"] / ceil if ok_eng and ok_eng["steps_per_s"] else None,
        "compile_s": {"ceiling": rec["ceiling"]["compile_s"], "segment_derived": rec["rollout"]["compile_s_derived"]},
        "run_s_per_segment": rec["rollout"]["segment_s"],
        "physics_steps_per_segment": rec["scene"]["physics_steps_per_segment"],
        "target_ratio": floor, "target_met": None if floor is None else full / ceil >= floor,
    }
    rec["bench_wall_s"] = now() - t0
    rec["host_load"] = load.read()
    busy = (rec["host_load"].get("other_cores") or 0.0) > MAX_OTHER_CORES and device["platform"] == "cpu"
    rec["summary"]["reliable"] = not busy
    if busy and floor is not None:  # wall-clock ratios on a CPU shared with other work mean little
        rec["summary"]["target_met"] = None
        rec["summary"]["target_note"] = (f"host busy with other work ({rec['host_load']['other_cores']} cores): "
                                         f"not judged; see ratio_cpu_time and rerun on a quiet host")
    return rec


def plot(out: Path) -> list[Path]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    groups: dict = {}
    for p in sorted(out.glob("*.json")):
        try:
            r = json.loads(p.read_text())
            key = (r["device"]["device_kind"], r["device"]["platform"], r["backend"], r["body"])
            groups.setdefault(key, []).append(r)
        except (KeyError, json.JSONDecodeError):
            continue
    written = []
    for (kind, platform, backend, body), rs in groups.items():
        rs = sorted((r for r in rs if "summary" in r), key=lambda r: r["batch"])
        if not rs:
            continue
        B = [r["batch"] for r in rs]
        fig, ax = plt.subplots(figsize=(6, 4))
        ax.plot(B, [r["summary"]["ceiling_steps_per_s"] for r in rs], "k--o", label="raw physics ceiling")
        ax.plot(B, [r["summary"]["steps_per_s"] for r in rs], "C0-o", label="full rollout (segment)")
        eng = [(r["batch"], r["summary"]["engine_steps_per_s"]) for r in rs if r["summary"].get("engine_steps_per_s")]
        if eng:
            ax.plot(*zip(*eng), "C1-s", label="engine (+ harness, reasoner)")
        for r in rs:
            ax.annotate(f"{r['summary']['ratio']:.0%}", (r["batch"], r["summary"]["steps_per_s"]),
                        textcoords="offset points", xytext=(4, -12), fontsize=8)
        ax.set_xscale("log", base=2)
        ax.set_yscale("log")
        ax.set_xlabel("batch (instances)")
        ax.set_ylabel("physics env-steps / s")
        name = rs[0]["device"].get("cpu_model", kind) if platform == "cpu" else kind
        ax.set_title(f"{backend} / {body} on {name} ({platform}, {rs[0]['device']['cpu_count']} CPUs)", fontsize=9)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
        fig.tight_layout()
        path = out / f"throughput_{slug(kind)}_{backend}_{body}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)
    return written


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m bench.throughput", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--backend", nargs="+", choices=("mujoco", "mjx"), default=["mujoco"])
    ap.add_argument("--body", nargs="+", choices=("base", "go2"), default=["go2"])
    ap.add_argument("--batch", nargs="+", type=int, default=[16, 64])
    ap.add_argument("--out", type=Path, default=Path("bench/results"))
    ap.add_argument("--reps", type=int, default=5, help="alternating repetitions (medians reported)")
    ap.add_argument("--nseg", type=int, default=2, help="segments per repetition")
    ap.add_argument("--ceiling-steps", type=int, default=1000, help="C ceiling: steps in one rollout call")
    ap.add_argument("--engine-decisions", type=int, default=4, help="decision boundaries of the engine run (0: skip)")
    ap.add_argument("--budget-s", type=float, default=0.0, help="skip configs started after this many seconds")
    ap.add_argument("--jit-init", action="store_true",
                    help="mjx: jit NavBatch.init for the benchmark's own batch (eager init takes minutes on a GPU)")
    ap.add_argument("--plot-only", action="store_true", help="only redraw the plots from --out/*.json")
    return ap


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    if args.plot_only:
        for p in plot(args.out):
            print(f"plot: {p}")
        return 0
    prepare_jax()
    from bench.common import device_info
    device = device_info()
    print(f"device: {device['device_kind']} ({device['platform']}), {device['cpu_count']} CPUs", flush=True)
    t0, rc = now(), 0
    for backend in args.backend:
        for body in args.body:
            for batch in sorted(args.batch):
                name = f"{slug(device['device_kind'])}_{backend}_{body}_B{batch}.json"
                if args.budget_s and now() - t0 > args.budget_s:
                    print(f"skipped {name}: time budget of {args.budget_s:.0f} s spent", flush=True)
                    continue
                try:
                    rec = run_one(backend, body, batch, args, device)
                except Exception as e:  # noqa: BLE001 - a failed config is data, the rest still run
                    rc = 1
                    rec = {"device": device, "backend": backend, "body": body, "batch": batch,
                           "error": f"{type(e).__name__}: {e}", "traceback": traceback.format_exc()[-3000:]}
                (args.out / name).write_text(json.dumps(rec, indent=1, default=float))
                s = rec.get("summary")
                if s:
                    eng = f", engine {s['engine_steps_per_s']:,.0f}" if s["engine_steps_per_s"] else ""
                    print(f"{backend:6s} {body:4s} B={batch:<5d} rollout {s['steps_per_s']:>11,.0f} steps/s, "
                          f"ceiling {s['ceiling_steps_per_s']:>11,.0f}, ratio {s['ratio']:.2f}{eng}"
                          f"{'' if s['target_met'] is None else ' target ' + ('met' if s['target_met'] else 'MISSED')}"
                          f"{'' if s['reliable'] else ' (host busy: unreliable)'}",
                          flush=True)
                else:
                    print(f"{backend} {body} B={batch}: {rec['error']}", flush=True)
    try:
        for p in plot(args.out):
            print(f"plot: {p}")
    except ImportError as e:
        print(f"no plot ({e}); replot elsewhere with --plot-only", file=sys.stderr)
    return rc


if __name__ == "__main__":
    sys.exit(main())
