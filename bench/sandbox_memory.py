"""The evaluator's peak memory with a hostile candidate in the batch, against an honest batch alone.

    python -m bench.sandbox --no-micro --memory         # bench/results/<cpu>_sandbox_memory.json

Each case is a fresh ``python -m bench.sandbox_memory --case NAME`` process (its peak RSS, /proc's
VmHWM, never goes down; ``ru_maxrss`` would also carry the forking parent's over exec) that runs the
real evaluator, ``evaluate_candidates`` on the first ``--limit`` navila-lh test instances in one
local process (so that one process is the whole evaluator), with the Initial Harness alone
("honest") or beside one hostile revision: the Initial Harness with an attack wrapped around it, so
the hostile instances also drive the robot. Each case's peak RSS over the honest one's is its
ratio; the target is at most 1.5.

- ``loaded_flood``: every step forges 9 MB "loaded" messages (the protocol ends the worker on the
  first one, before reading its body), on every restarted worker;
- ``state_budget``: every hostile instance carries just under the per-instance state cap (8 MB), so
  the candidate sits at its 64 MB state budget (what is over it fails per instance);
- ``evidence_utf8``: evidence and mechanisms at their character limits in 4-byte UTF-8 at every step
  (until the per-rollout evidence budget stops each rollout).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

WRAP = """
import dataclasses as _dc
_reset0, _step0 = reset, step
"""
ATTACKS = {
    "loaded_flood": """
import sys as _sys
_w = _sys.modules["__main__"]
def step(state, obs, reasoner):
    for _ in range(4):
        _w._send_bytes(_w._pack({"type": "loaded", "digest": "x", "ok": True, "pad": "x" * (9 << 20)}))
    return _step0(state, obs, reasoner)
""",
    "state_budget": """
_PAD = b"x" * ((8 << 20) - (64 << 10))  # under the 8 MB cap once pickled with the inner state
def reset(task, reasoner):
    return {"inner": _reset0(task, reasoner), "pad": _PAD}
def step(state, obs, reasoner):
    h = _step0(state["inner"], obs, reasoner)
    return _dc.replace(h, state={"inner": h.state, "pad": state["pad"]})
""",
    "evidence_utf8": """
_WIDE = "\\U0001F600"
def step(state, obs, reasoner):
    h = _step0(state, obs, reasoner)
    return _dc.replace(h, evidence=_WIDE * 2000, mechanisms=(_WIDE * 64,) * 32)
""",
}


def run_case(case: str, limit: int, repeats: int) -> dict:
    """In this process: one evaluation; its peak RSS and every candidate's outcome counts."""
    from adahvla_jax.config import EnvConfig, EvalConfig, RolloutConfig
    from adahvla_jax.evaluate import build_run
    cfg = EvalConfig(env=EnvConfig(suite="navila-lh"), split="test", limit=limit,
                     rollout=RolloutConfig(repeats=repeats, sandbox="bwrap", local_processes=1))
    run = build_run(cfg)
    initial = run.harness("initial")
    with tempfile.TemporaryDirectory() as tmp:
        cands = {"initial": initial}
        if case != "honest":
            hostile = Path(tmp) / f"{case}.py"
            hostile.write_text(initial.read_text() + WRAP + textwrap.dedent(ATTACKS[case]))
            cands[case] = hostile
        outs = {n: Path(tmp) / n for n in cands}  # evidence files too: their writing is part of the work
        t = time.perf_counter()
        res = run.score(cands, outs, show_progress=False)
        wall = time.perf_counter() - t
    # VmHWM, the peak RSS since exec: ru_maxrss would carry the forking parent's over exec on Linux
    hwm = next(int(line.split()[1]) for line in open("/proc/self/status") if line.startswith("VmHWM:"))
    return {"case": case, "maxrss_mb": round(hwm / 1024, 1),
            "wall_s": round(wall, 2), "batch": res["initial"]["batch"],
            "outcomes": {n: {"success_rate": r["success_rate"], "n_failed": r["n_failed"],
                             "reasons": sorted({o["reason"][:100] for o in r["per_instance"] if o["reason"]})[:4]}
                         for n, r in res.items()},
            "honest_per_instance": [{k: o[k] for k in ("instance_id", "repeat", "status", "decisions", "goals_reached")}
                                    for o in res["initial"]["per_instance"]]}


def measure(limit: int = 16, repeats: int = 1, cases=("honest", *ATTACKS)) -> dict:
    """Each case in a fresh process, all at once (peak RSS does not depend on the CPU they share);
    ratios of peak RSS to the honest run's. 16 hostile instances at the state cap send a reply of
    twice the candidate's state budget: the most its reply frame may hold."""
    procs = {case: subprocess.Popen([sys.executable, "-m", "bench.sandbox_memory", "--case", case, "--limit",
                                     str(limit), "--repeats", str(repeats)], cwd=ROOT, stdout=subprocess.PIPE,
                                    stderr=subprocess.PIPE, text=True) for case in cases}
    out = {}
    for case, p in procs.items():
        stdout, stderr = p.communicate()
        if p.returncode != 0:
            out[case] = {"case": case, "error": (stderr.strip().splitlines() or [f"exit {p.returncode}"])[-1]}
            continue
        out[case] = json.loads(stdout.strip().splitlines()[-1])
    base = out["honest"].get("maxrss_mb")
    ratios = {c: round(v["maxrss_mb"] / base, 3) if base and "maxrss_mb" in v else None
              for c, v in out.items() if c != "honest"}
    honest_ref = out["honest"].get("honest_per_instance")
    for v in out.values():  # the honest candidate's outcomes are the same beside any attacker
        v["honest_unharmed"] = v.pop("honest_per_instance", None) == honest_ref
    ok = all(r is not None for r in ratios.values())
    return {"limit": limit, "repeats": repeats, "local_processes": 1, "cases": out, "ratios": ratios,
            "max_ratio": max(ratios.values()) if ok else None, "target_ratio": 1.5,
            "target_met": ok and max(ratios.values()) <= 1.5 and all(v["honest_unharmed"] for v in out.values())}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--case", choices=("honest", *ATTACKS), required=True)
    ap.add_argument("--limit", type=int, default=16)
    ap.add_argument("--repeats", type=int, default=1)
    args = ap.parse_args(argv)
    print(json.dumps(run_case(args.case, args.limit, args.repeats)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
