"""What the bwrap sandbox costs a harness worker: start-up and per-decision round trip, bwrap vs weak.

    python -m bench.sandbox                        # bench/results/<cpu>_sandbox.json
    python -m bench.sandbox --eval --repeats 3     # also navila-lh test evaluations in each mode

Start-up is a fresh HarnessPool to the first reset result of the shipped initial navigation harness
(interpreter, numpy, the sandbox, loading the revision). A round trip is one ``step`` of a batch
through the pool with one reasoner ask per instance (the initial harness's pattern), served by a
trivial ``serve``; the two modes are measured interleaved, so host load hits both alike. ``--eval``
runs ``adahvla_jax.evaluate`` on the test split (120 rollouts at 3 repeats) ``--eval-rounds`` times per
mode, ABBA, every pool held to the mode, and reports the wall times.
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


def evaluation(mode: str, repeats: int, out: Path) -> dict:
    # The evaluator's own CLI, its harness workers held to this isolation mode.
    code = textwrap.dedent(f"""
        import sys
        from adahvla_jax import cli
        sys.exit(cli.main(["--suite", "navila-lh", "--split", "test", "--repeats", "{repeats}", "--sandbox", {mode!r},
                           "--no-progress", "--out", {str(out)!r}]))
    """)
    t = time.perf_counter()
    env = {**os.environ, "MENAGERIE_ROOT": os.environ.get("MENAGERIE_ROOT", str(ROOT.parent / "shared" / "menagerie"))}
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, env=env)
    wall = time.perf_counter() - t
    doc = json.loads((out / "results.json").read_text()) if (out / "results.json").exists() else {}
    return {"mode": mode, "wall_s": round(wall, 1), "rc": r.returncode, "n_rollouts": doc.get("n_rollouts"),
            "n_failed": doc.get("n_failed"), "success_rate": doc.get("success_rate"),
            "stderr_tail": r.stderr.strip().splitlines()[-2:]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--starts", type=int, default=8, help="fresh pools per mode")
    ap.add_argument("--steps", type=int, default=100, help="decisions per mode and batch")
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 16])
    ap.add_argument("--eval", action="store_true", help="also a navila-lh test evaluation per mode")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--eval-rounds", type=int, default=2, help="evaluations per mode, in ABBA order")
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "results")
    args = ap.parse_args(argv)
    from harness.sandbox import revision_digest, sandbox_info
    info = sandbox_info()
    if info["mode"] != "bwrap":
        print(f"error: the bwrap sandbox cannot start here ({info.get('reason')}); nothing to compare",
              file=sys.stderr)
        return 2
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
        evals = []
        if args.eval:  # ABBA order: neither mode always runs first (warm caches, drifting load)
            for i in range(args.eval_rounds):
                for m in (modes if i % 2 == 0 else modes[::-1]):
                    evals.append(evaluation(m, args.repeats, Path(tmp) / f"eval_{m}_{i}"))
    doc = {"what": "harness worker start-up and per-decision round trip, bwrap sandbox vs weak isolation",
           "sandbox": info, "device": device_info(), "host_load": load.read(),
           "startup_s": {m: {"median": median(v), "min": min(v), "all": [round(x, 4) for x in v]}
                         for m, v in starts.items()},
           "round_trip_s": {m: {str(b): {"median": median(v), "p90": float(np.percentile(v, 90)), "steps": len(v)}
                                for b, v in per.items()} for m, per in trips.items()},
           "startup_overhead_s": median(starts["bwrap"]) - median(starts["weak"]),
           "round_trip_overhead": {str(b): median(trips["bwrap"][b]) / median(trips["weak"][b]) - 1
                                   for b in args.batches}}
    if evals:
        ok = all(e["rc"] == 0 for e in evals)
        wall = {m: [e["wall_s"] for e in evals if e["mode"] == m] for m in modes}
        doc["evaluation"] = {"suite": "navila-lh", "split": "test", "repeats": args.repeats, "runs": evals,
                             "median_wall_s": {m: median(v) for m, v in wall.items()},
                             "overhead": median(wall["bwrap"]) / median(wall["weak"]) - 1 if ok else None}
    args.out.mkdir(parents=True, exist_ok=True)
    cpu = re.sub(r"[^a-z0-9]+", "-", doc["device"]["cpu_model"].lower()).strip("-")
    dest = args.out / f"{cpu}_sandbox.json"
    dest.write_text(json.dumps(doc, indent=1))
    print(json.dumps({k: doc[k] for k in ("startup_overhead_s", "round_trip_overhead", "host_load")}, indent=1))
    print(f"wrote {dest}")
    if evals and doc["evaluation"]["overhead"] is None:
        print(f"error: an evaluation failed: {[e['stderr_tail'] for e in evals if e['rc']]}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
