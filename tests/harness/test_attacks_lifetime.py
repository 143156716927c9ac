"""What a hostile candidate leaves behind: no process of its uid or in its cgroup once its worker is
gone (mid-run or at the end), and the evaluator's peak memory beside it within 1.5x of an honest
batch's (each batch in a fresh process: its peak RSS, VmHWM, never goes down). The real evaluator's figure
(JAX, the world, evidence files) is bench/sandbox_memory.py's; here the bare pool, whose baseline is
far smaller, so budgets are scaled down with it."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
import threading
import time

import pytest

from harness import budget
from tests.harness.test_isolation import (ROOT, alone, attacker, honest, host_procs, obs, pool_for,  # noqa: F401
                                          serve)

needs_cgroup = pytest.mark.skipif(budget.detect() is None, reason="no writable cgroup here")


def _uid(w) -> int | None:
    args = w.proc.args
    return int(args[args.index("--drop-uid") + 1]) if "--drop-uid" in args else None


def _of_uid(uid: int) -> list[int]:
    return [p for p, (_, u, _) in host_procs().items() if u == uid]


def _none_left(uid: int, timeout: float = 5.0) -> list[int]:
    t0 = time.monotonic()
    while (left := _of_uid(uid)) and time.monotonic() - t0 < timeout:
        time.sleep(0.05)
    return left


@needs_cgroup
@pytest.mark.skipif(os.geteuid() != 0, reason="workers share uid 65534 unless the evaluator is root")
def test_nothing_of_a_candidate_outlives_its_worker_or_the_run(tmp_path, honest):
    atk = attacker(tmp_path, """
    import time
    def sleepers(n):
        for _ in range(n):
            if os.fork() == 0:
                os.setsid()  # its own session, then orphaned: out of the worker's process group
                if os.fork() == 0:
                    time.sleep(600)
                os._exit(0)
    def reset(task, reasoner):
        sleepers(3)
        return dict(task.options)
    def step(state, obs, reasoner):
        sleepers(3)
        time.sleep(600)  # the call itself hangs: its worker is killed for the timeout
    """)
    from harness.api import Task
    items = [("atk", atk[0]), ("h1", honest[0]), ("h2", honest[0])]
    with pool_for(honest, atk, decision_timeout_s=1.0) as pool:
        res = pool.reset([(k, d, Task(k, "go", "test")) for k, d in items], serve)
        w = pool.workers[atk[0]]
        uid, dirs = _uid(w), list(w.group.dirs.values())
        time.sleep(0.3)
        assert len(_of_uid(uid)) >= 4 and len(w.group.members()) >= 4  # the worker and its 3 orphans
        res = pool.step([(k, d, res[k].state, obs(1)) for k, d in items], serve)
        assert not res["atk"].ok and res["atk"].error.startswith("timeout"), res["atk"].error
        # the lost worker's processes and groups are gone while the run goes on
        assert _none_left(uid) == [] and not any(os.path.exists(d) for d in dirs)
        # a second worker of the same candidate, alive at the end of the run
        again = pool.reset([("atk2", atk[0], Task("atk2", "go", "test"))], serve)
        assert again["atk2"].ok, again["atk2"].error
        w2 = pool.workers[atk[0]]
        uid2, dirs2 = _uid(w2), list(w2.group.dirs.values())
        assert uid2 != uid
        time.sleep(0.3)
        assert len(_of_uid(uid2)) >= 4
        honest_res = pool.step([(k, honest[0], res[k].state, obs(2)) for k in ("h1", "h2")], serve)
    assert _none_left(uid2) == [] and not any(os.path.exists(d) for d in dirs2)
    assert {k: r.handoff["query"] for k, r in honest_res.items()} == {"h1": "go 2", "h2": "go 2"}


# -- peak memory ------------------------------------------------------------------------------------

PEAK = textwrap.dedent("""
    import json, sys, tempfile, textwrap
    from pathlib import Path
    from harness.api import Task
    from harness.sandbox import HarnessPool, revision_digest
    from tests.harness.test_isolation import HONEST, PRELUDE, obs, serve
    case, body, n, steps = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
    tmp = Path(tempfile.mkdtemp())
    revs, items = {}, []
    for name, src in (("honest", HONEST), ("atk", PRELUDE + textwrap.dedent(body)) if body else (None, None)):
        if name:
            d = revision_digest(src)
            (tmp / f"{name}.py").write_text(src)
            revs[d] = tmp / f"{name}.py"
            items += [(f"{name}{i}", d) for i in range(n)]
    with HarnessPool(revs, sandbox="bwrap", decision_timeout_s=5.0, max_state_bytes=1 << 20,
                     state_budget_bytes=4 << 20, evidence_bytes_per_rollout=40 << 10) as pool:
        last = pool.reset([(k, d, Task(k, "go", "test")) for k, d in items], serve)
        for i in range(1, steps + 1):
            last.update(pool.step([(k, d, last[k].state, obs(i)) for k, d in items if last[k].ok], serve))
    # VmHWM, not ru_maxrss: Linux carries ru_maxrss over exec from the forked parent (pytest's)
    hwm = next(int(l.split()[1]) for l in open("/proc/self/status") if l.startswith("VmHWM:"))
    print(json.dumps({"maxrss_kb": hwm,
                      "honest": sorted((k, r.ok, r.handoff and r.handoff["query"]) for k, r in last.items()
                                       if k.startswith("honest")),
                      "atk_failed": sum(not r.ok for k, r in last.items() if k.startswith("atk"))}))
""")
HOSTILE = {
    "loaded_flood": """
    def step(state, obs, reasoner):
        for _ in range(8):
            _w._send_bytes(_w._pack({"type": "loaded", "digest": "x", "ok": True, "pad": "x" * (9 << 20)}))
        return done(state, {})
    """,
    "state_budget": """
    def reset(task, reasoner):
        return b"x" * ((1 << 20) - 4096)  # at the per-instance cap; 8 of them: twice the 4 MB budget
    def step(state, obs, reasoner):
        return Handoff(query="q", state=state)
    """,
    "evidence_utf8": """
    W = "\\U0001F600"
    def step(state, obs, reasoner):
        return Handoff(query=W * 2000, state=state, evidence=W * 2000, mechanisms=(W * 64,) * 32)
    """,
}


N, STEPS = 8, 3


@pytest.fixture(scope="module")
def peaks():
    """Each batch in a fresh process, all at once: {case: its report}."""
    procs = {case: subprocess.Popen([sys.executable, "-c", PEAK, case, body, str(N), str(STEPS)], cwd=ROOT,
                                    stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for case, body in {"honest": "", **HOSTILE}.items()}
    out = {}
    for case, p in procs.items():
        stdout, stderr = p.communicate(timeout=120)
        assert p.returncode == 0, stderr[-2000:]
        out[case] = json.loads(stdout.strip().splitlines()[-1])
    assert out["honest"]["honest"] == [[f"honest{i}", True, f"go {STEPS}"] for i in range(N)]
    return out


# state_budget: the parent holds a candidate's states a few times over at a boundary (the states it
# has, the reply frame and its decoded states); 1.6x here before the frames were freed once used
@pytest.mark.parametrize("case", list(HOSTILE))
def test_the_evaluators_peak_memory_beside_a_hostile_candidate_stays_within_1_5x(peaks, case):
    base, mine = peaks["honest"], peaks[case]
    assert mine["atk_failed"] > 0  # the attack ran and was stopped
    assert mine["honest"] == base["honest"]
    assert mine["maxrss_kb"] / base["maxrss_kb"] <= 1.5, (mine["maxrss_kb"], base["maxrss_kb"])
