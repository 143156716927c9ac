"""What the bwrap sandbox costs a harness worker: start-up and per-decision round trip, bwrap vs weak.

    python -m bench.sandbox                           # bench/results/<cpu>_sandbox.json
    python -m bench.sandbox --no-micro --eval         # <cpu>_sandbox_eval.json + .png
    python -m bench.sandbox --no-micro --memory       # <cpu>_sandbox_memory.json

Start-up is a fresh HarnessPool to the first reset result of the shipped initial navigation harness
(interpreter, numpy, the sandbox, loading the revision). A round trip is one ``step`` of a batch
through the pool with one reasoner ask per instance (the initial harness's pattern), served by a
trivial ``serve``; the two modes are measured interleaved, so host load hits both alike.

``--eval`` is the overhead figure: ``adahvla_jax.evaluate`` of the Initial Harness on the
navila-lh test split (40 instances x 3 draws = 120 rollouts, the default local processes), in this
process, once as a warm-up (compiles, starts the local processes), then ``--pairs`` times bwrap,
weak, alternated; each pair's wall ratio, their median, the host's load average around each run, and
whether every run's per-instance outcomes equal the warm-up's. ``--memory``: bench.sandbox_memory.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import numpy as np

from bench.common import ROOT, HostLoad, device_info, median

HARNESS = textwrap.dedent("""
    from harness.api import Handoff
    API_VERSION = 1
    def reset(task, reasoner):
        return {"n": 0}
    def step(state, obs, reasoner):
        reply = reasoner.ask("goal_status", goal={"target": "door"}, frames=[obs.request_id])
        return Handoff(query="go", state={"n": state["n"] + 1}, evidence=reply["evidence"])
""")


def _obs(i: int):
    from harness.api import Frame, Observation
    # The navigation world's frame size (64x48): the observation is pickled to the worker each step.
    frame = Frame(i, 0.5 * i, np.zeros((48, 64, 3), np.uint8), np.ones((48, 64), np.float32),
                  np.zeros((48, 64), np.int16))
    return Observation(i, 0.5 * i, frame, {"stopped": False, "last_action": "", "actions": []},
                       {"odometry": [0.0, 0.0, 0.0], "speed": 0.0})


def _serve(key, kind, payload):
    return {"reached": False, "visible": True, "direction": "ahead", "evidence": "e"}


def startup(mode: str, revisions: dict, digest: str) -> float:
    from harness.api import Task
    from harness.sandbox import HarnessPool
    t = time.perf_counter()
    with HarnessPool(revisions, sandbox=mode) as pool:
        r = pool.reset([("a", digest, Task("a", "go", "test"))], _serve)["a"]
        took = time.perf_counter() - t
    assert r.ok, r.error
    return took


def round_trips(mode: str, revisions: dict, digest: str, batch: int, steps: int) -> list[float]:
    from harness.api import Task
    from harness.sandbox import HarnessPool
    keys = [f"i{b}" for b in range(batch)]
    with HarnessPool(revisions, sandbox=mode) as pool:
        res = pool.reset([(k, digest, Task(k, "go", "test")) for k in keys], _serve)
        out = []
        for i in range(1, steps + 1):
            t = time.perf_counter()
            res = pool.step([(k, digest, res[k].state, _obs(i)) for k in keys], _serve)
            out.append(time.perf_counter() - t)
            assert all(r.ok for r in res.values()), [r.error for r in res.values() if not r.ok][:1]
    return out


def evaluation(mode: str, repeats: int, limit: int, out: Path) -> dict:
    """One navila-lh test-split evaluation of the Initial Harness in this process, its harness
    workers held to ``mode``; wall time, host load around it, and its per-instance outcomes."""
    from adahvla_jax.config import EnvConfig, EvalConfig, RolloutConfig
    from adahvla_jax.evaluate import evaluate
    cfg = EvalConfig(env=EnvConfig(suite="navila-lh"), split="test", limit=limit,
                     rollout=RolloutConfig(repeats=repeats, sandbox=mode))
    before, cpu0 = os.getloadavg(), cpu_tree_s()
    t = time.perf_counter()
    res = evaluate(cfg, out, show_progress=False)
    wall = time.perf_counter() - t
    return {"mode": mode, "wall_s": round(wall, 2), "cpu_s": round(cpu_tree_s() - cpu0, 2),
            "sandbox": res.get("sandbox"), "n_rollouts": res.get("n_rollouts"),
            "n_failed": res.get("n_failed"), "success_rate": res.get("success_rate"),
            "loadavg_before": [round(x, 2) for x in before], "loadavg_after": [round(x, 2) for x in os.getloadavg()],
            "timing_s": res.get("timing"), "per_instance": res.get("per_instance")}


HARNESS_PART = "harness (workers, reasoner)"  # engine.run_batch's clock around the pool's reset/step
CPU_NOTE = ("cpu_s: this process, its reaped children and its live local processes; a bwrap worker is the "
            "child of bwrap, which is killed first, so its own CPU is not counted: cpu_s is no comparison of the modes")


def cpu_tree_s() -> float:
    """CPU seconds of this process, its reaped children (harness workers) and its live children
    (the local processes, with their reaped workers): what a run costs, whatever else the host runs."""
    import multiprocessing
    import resource
    total = sum(getattr(resource.getrusage(w), f) for w in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)
                for f in ("ru_utime", "ru_stime"))
    for child in multiprocessing.active_children():
        try:
            fields = Path(f"/proc/{child.pid}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        total += sum(int(x) for x in fields[11:15]) / os.sysconf("SC_CLK_TCK")  # utime stime cutime cstime
    return total


def one_time_cost() -> dict:
    """What every evaluator process pays once before its first bwrap worker (the probe: the file
    plan with its setuid scan, and one sandboxed start), in a fresh process; the weak mode pays none."""
    code = ("import time; t = time.perf_counter(); from harness import isolation; i = time.perf_counter(); "
            "isolation._plan(); p = time.perf_counter(); isolation._probe(); e = time.perf_counter(); "
            "print(p - i, e - p, e - t)")
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    plan, start, total = (float(x) for x in r.stdout.split())
    return {"plan_s (setuid scan)": round(plan, 3), "probe_start_s": round(start, 3), "total_s": round(total, 3)}


def evaluations(pairs: int, repeats: int, limit: int, tmp: Path) -> dict:
    """A warm-up (compiles, spawns the local processes), then bwrap, weak, bwrap, weak, ...: each
    pair's ratio bwrap / weak, the median of those, and whether both modes scored alike instance
    for instance (the sandbox must change nothing but the time)."""
    warm = evaluation("bwrap", repeats, limit, tmp / "warmup")
    runs = [evaluation(m, repeats, limit, tmp / f"eval_{i}_{m}") for i in range(pairs) for m in ("bwrap", "weak")]
    ref = warm.pop("per_instance")
    same = [r.pop("per_instance") == ref for r in runs]
    ratios = [runs[2 * i]["wall_s"] / runs[2 * i + 1]["wall_s"] for i in range(pairs)]
    once = one_time_cost()
    weak_wall = median([r["wall_s"] for r in runs if r["mode"] == "weak"])
    # the only part of a run the sandbox can slow: worker start-up, round trips (and the reasoner's
    # serving, which does not depend on the mode); its difference per pair as a share of weak's wall
    harness = [(runs[2 * i]["timing_s"] or {}).get(HARNESS_PART, 0.0) - (runs[2 * i + 1]["timing_s"] or {}).get(
        HARNESS_PART, 0.0) for i in range(pairs)]
    harness_share = [h / runs[2 * i + 1]["wall_s"] for i, h in enumerate(harness)]
    ok = all(r["n_failed"] == 0 and r["n_rollouts"] for r in runs + [warm])
    return {"suite": "navila-lh", "split": "test", "harness": "initial", "repeats": repeats,
            "instances": limit or "all", "batch": warm["n_rollouts"], "order": "warm-up (bwrap), then bwrap, weak, ...",
            "warmup": warm, "runs": runs, "ratio_per_pair": [round(x, 4) for x in ratios],
            "median_ratio": median(ratios) if ok else None,
            "cpu_note": CPU_NOTE, "harness_part": HARNESS_PART,
            "harness_s_difference_per_pair": [round(x, 2) for x in harness],
            "harness_difference_share_of_wall_per_pair": [round(x, 4) for x in harness_share],
            "median_harness_difference_share": median(harness_share),
            # paid once per evaluator process (a CLI run: the main one and each local process, at once),
            # not in the runs above (the warm-up paid it); as a share of one weak run's wall time
            "one_time_per_process": once, "one_time_share_of_weak_wall": round(once["total_s"] / weak_wall, 4),
            "overhead": median(ratios) - 1 if ok else None, "target_overhead": 0.10,
            "target_met": (median(ratios) - 1 <= 0.10) if ok else None,
            "per_instance_identical": all(same), "per_instance_identical_per_run": same,
            "median_wall_s": {m: median([r["wall_s"] for r in runs if r["mode"] == m]) for m in ("bwrap", "weak")}}


def plot_evaluations(doc: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    ev = doc["evaluation"]
    runs = ev["runs"]
    fig, ax = plt.subplots(figsize=(7, 3.6))
    colors = {"bwrap": "tab:blue", "weak": "tab:orange"}
    for i, r in enumerate(runs):
        ax.bar(i, r["wall_s"], color=colors[r["mode"]], label=r["mode"] if i < 2 else None)
        ax.text(i, r["wall_s"], f"{r['wall_s']:.0f}s\nload {r['loadavg_before'][0]:.1f}", ha="center",
                va="bottom", fontsize=7)
    ax.set_xticks(range(len(runs)), [f"{r['mode']} {i // 2 + 1}" for i, r in enumerate(runs)], fontsize=8)
    ax.set_ylabel("wall time (s)")
    ratio = ev["median_ratio"]
    ax.set_title(f"navila-lh test, initial harness, {ev['batch']} rollouts: bwrap / weak median "
                 f"{ratio:.3f}" if ratio else "an evaluation failed", fontsize=9)
    ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--starts", type=int, default=8, help="fresh pools per mode")
    ap.add_argument("--steps", type=int, default=100, help="decisions per mode and batch")
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 16])
    ap.add_argument("--no-micro", action="store_true", help="skip start-up and round trips")
    ap.add_argument("--eval", action="store_true", help="navila-lh test evaluations, bwrap vs weak, alternated")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--limit", type=int, default=0, help="instances of the test split (0: all 40)")
    ap.add_argument("--pairs", type=int, default=3, help="(bwrap, weak) evaluation pairs after the warm-up")
    ap.add_argument("--memory", action="store_true", help="the evaluator's peak RSS, honest vs hostile batches")
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "results")
    args = ap.parse_args(argv)
    from harness.sandbox import sandbox_info
    info = sandbox_info()
    if info["mode"] != "bwrap":
        print(f"error: the bwrap sandbox cannot start here ({info.get('reason')}); nothing to compare",
              file=sys.stderr)
        return 2
    args.out.mkdir(parents=True, exist_ok=True)
    dev = device_info()
    cpu = re.sub(r"[^a-z0-9]+", "-", dev["cpu_model"].lower()).strip("-")
    rc = 0
    if not args.no_micro:
        doc = micro(args, info, dev)
        dest = args.out / f"{cpu}_sandbox.json"
        dest.write_text(json.dumps(doc, indent=1))
        print(json.dumps({k: doc[k] for k in ("startup_overhead_s", "round_trip_overhead", "host_load")}, indent=1))
        print(f"wrote {dest}")
    if args.eval:
        load = HostLoad()
        with tempfile.TemporaryDirectory() as tmp:
            ev = evaluations(args.pairs, args.repeats, args.limit, Path(tmp))
        doc = {"what": "wall time of a navila-lh test-split evaluation, bwrap sandbox vs the weak fallback",
               "sandbox": info, "device": dev, "loaded": True, "host_load": load.read(), "evaluation": ev}
        dest = args.out / f"{cpu}_sandbox_eval.json"
        dest.write_text(json.dumps(doc, indent=1))
        plot_evaluations(doc, dest.with_suffix(".png"))
        print(json.dumps({k: ev[k] for k in ("ratio_per_pair", "median_ratio", "overhead", "one_time_per_process",
                                             "harness_difference_share_of_wall_per_pair", "per_instance_identical",
                                             "median_wall_s")}, indent=1))
        print(f"wrote {dest} and {dest.with_suffix('.png').name}")
        if ev["median_ratio"] is None or not ev["per_instance_identical"]:
            print("error: an evaluation failed or the modes' outcomes differ", file=sys.stderr)
            rc = 1
    if args.memory:
        from bench.sandbox_memory import measure
        doc = {"what": "the evaluator's peak RSS (fresh process each) with an honest batch vs honest + hostile",
               "sandbox": info, "device": dev, "loaded": True, **measure()}
        dest = args.out / f"{cpu}_sandbox_memory.json"
        dest.write_text(json.dumps(doc, indent=1))
        print(json.dumps({k: doc[k] for k in ("ratios", "max_ratio", "target_met")}, indent=1))
        print(f"wrote {dest}")
        rc = rc or (0 if doc["target_met"] else 1)
    return rc


def micro(args, info: dict, dev: dict) -> dict:
    from harness.sandbox import revision_digest
    modes = ("bwrap", "weak")
    load = HostLoad()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "harness.py"
        path.write_text(HARNESS)
        digest = revision_digest(HARNESS)
        revisions = {digest: path}
        starts = {m: [] for m in modes}
        for _ in range(args.starts):  # interleaved
            for m in modes:
                starts[m].append(startup(m, revisions, digest))
        trips = {}
        for b in args.batches:
            for m in modes:
                trips.setdefault(m, {})[b] = round_trips(m, revisions, digest, b, args.steps)
    return {"what": "harness worker start-up and per-decision round trip, bwrap sandbox vs weak isolation",
            "sandbox": info, "device": dev, "host_load": load.read(),
            "startup_s": {m: {"median": median(v), "min": min(v), "all": [round(x, 4) for x in v]}
                          for m, v in starts.items()},
            "round_trip_s": {m: {str(b): {"median": median(v), "p90": float(np.percentile(v, 90)), "steps": len(v)}
                                 for b, v in per.items()} for m, per in trips.items()},
            "startup_overhead_s": median(starts["bwrap"]) - median(starts["weak"]),
            "round_trip_overhead": {str(b): median(trips["bwrap"][b]) / median(trips["weak"][b]) - 1
                                    for b in args.batches}}


if __name__ == "__main__":
    sys.exit(main())
