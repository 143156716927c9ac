"""Attacks on the worker protocol, the byte budgets and what the sandbox shows a worker. Each asserts
the attack fails with a reason and the honest instances of the batch get what they get alone."""

from __future__ import annotations

import time

import pytest

from harness import isolation
from tests.harness.test_isolation import (alone, assert_honest, attacker, batch, honest, obs, pool_for,  # noqa: F401
                                          report, serve)

SEND = """
    def forge(msg):
        _w._send_bytes(_w._pack(msg))
"""


@pytest.mark.parametrize("forged, reason", [
    ('{"type": "loaded", "digest": "x", "ok": True, "pad": "x" * (9 << 20)}', "frame of"),
    ('{"type": "loaded", "digest": "x", "ok": True}', "unexpected 'loaded'"),
    ('{"type": "results", "batch_id": 1, "results": [], "running": [], "pending": [1]}', "reply to another batch"),
    ('{"type": "ask", "call_id": 10 ** 6, "ask_id": 1, "kind": "plan", "payload": {}}', "not running"),
    ('{"type": "ask", "call_id": 1, "ask_id": 1, "kind": "plan", "payload": {}, "x": 1}', "malformed ask"),
    ('{"type": "hello"}', "unexpected 'hello'"),
])
def test_each_message_only_in_its_state_with_its_exact_keys(tmp_path, honest, alone, forged, reason):
    atk = attacker(tmp_path, SEND + f"""
    def step(state, obs, reasoner):
        for _ in range(1000):  # a flood: the first one must end it
            forge({forged})
        return done(state, {{}})
    """)
    with pool_for(honest, atk) as pool:
        t0 = time.monotonic()
        res = batch(pool, atk[0], {}, honest[0], n=2)
        assert time.monotonic() - t0 < 10
    assert not res["atk"].ok and "worker protocol error" in res["atk"].error and reason in res["atk"].error, \
        res["atk"].error
    assert_honest(res, alone)


def test_a_partial_reply_nobody_asked_for_ends_the_worker(tmp_path, honest, alone):
    atk = attacker(tmp_path, SEND + """
    def step(state, obs, reasoner):
        forge({"type": "results", "batch_id": state["bid"], "results": [], "running": [[reasoner._call_id, 0.0]],
               "pending": []})
        return done(state, {})
    def reset(task, reasoner):
        return {"bid": 2}  # reset was batch 1 of this pool, this step is batch 2
    """)
    with pool_for(honest, atk) as pool:
        res = batch(pool, atk[0], {}, honest[0], n=1)
    assert not res["atk"].ok and "worker protocol error" in res["atk"].error, res["atk"].error
    assert {k: res[k].handoff["query"] for k in ("h1", "h2")} == {"h1": "go 1", "h2": "go 1"}


def test_evidence_bytes_are_counted_after_encoding(tmp_path, honest, alone):
    atk = attacker(tmp_path, """
    def step(state, obs, reasoner):
        wide = "\\U0001F600" * 2000  # 2000 characters, 8000 bytes
        return Handoff(query=wide, state=state, evidence=wide, mechanisms=("\\U0001F600" * 64,) * 32)
    """)
    with pool_for(honest, atk, evidence_bytes_per_rollout=40 << 10) as pool:
        first = batch(pool, atk[0], {}, honest[0], n=1)
        res = batch(pool, atk[0], {}, honest[0], n=2)
    assert first["atk"].ok  # 24 KB after one boundary (8 KB of characters would have passed twice)
    err = res["atk"].error
    assert not res["atk"].ok and err.startswith("budget: the rollout's handoffs reached") and "40960" in err, err
    assert_honest(res, alone)


def test_state_bytes_are_budgeted_per_candidate(tmp_path, honest, alone):
    atk = attacker(tmp_path, """
    def reset(task, reasoner):
        return "x" * (3 << 20)
    def step(state, obs, reasoner):
        return done(state, {})
    """)
    with pool_for(honest, atk, state_budget_bytes=8 << 20) as pool:
        from harness.api import Task
        res = pool.reset([(f"a{i}", atk[0], Task(f"a{i}", "go", "test")) for i in range(3)]
                         + [(k, honest[0], Task(k, "go", "test")) for k in ("h1", "h2")], serve)
        assert sum(res[f"a{i}"].ok for i in range(3)) == 2
        bad = next(r for k, r in res.items() if not r.ok)
        assert bad.error.startswith("budget: the candidate's states total"), bad.error
        again = pool.step([(k, honest[0], res[k].state, obs(1)) for k in ("h1", "h2")], serve)
    assert all(r.ok and r.handoff["query"] == "go 1" for r in again.values())


def test_the_worker_sees_no_capability_setuid_file_bwrap_command_line_or_host_log(tmp_path, honest, alone):
    atk = attacker(tmp_path, """
    import stat
    def step(state, obs, reasoner):
        status = dict(l.split(":", 1) for l in open("/proc/self/status").read().splitlines() if ":" in l)
        suid = []
        for root in ("/usr/lib", "/usr/lib64", "/usr/bin", "/usr/sbin"):
            for d, _, fs in os.walk(root):
                for f in fs:
                    try:
                        if os.stat(os.path.join(d, f)).st_mode & (stat.S_ISUID | stat.S_ISGID):
                            suid.append(os.path.join(d, f))
                    except OSError:
                        pass
        fds = {fd: stat.S_ISFIFO(os.fstat(fd).st_mode) for fd in (1, 2)}
        return done(state, {"bnd": status["CapBnd"].strip(), "inh": status["CapInh"].strip(),
                            "nnp": status["NoNewPrivs"].strip(), "suid": suid[:5],
                            "cmd1": open("/proc/1/cmdline", "rb").read().decode(errors="replace"),
                            "fifo": fds, "links": [os.readlink(f"/proc/self/fd/{fd}") for fd in (1, 2)]})
    """)
    with pool_for(honest, atk) as pool:
        res = batch(pool, atk[0], {}, honest[0], n=1)
    r = report(res["atk"])
    if isolation.os.geteuid() == 0:
        assert r["bnd"] == "0000000000000000" and r["inh"] == "0000000000000000", r
    assert r["nnp"] == "1" and r["suid"] == [], r
    assert "bwrap" not in r["cmd1"] and "--ro-bind" not in r["cmd1"] and "harness.worker" in r["cmd1"], r["cmd1"]
    assert r["fifo"] == {"1": True, "2": True} and all(x.startswith("pipe:") for x in r["links"]), r
    assert {k: res[k].handoff["query"] for k in ("h1", "h2")} == {"h1": "go 1", "h2": "go 1"}
