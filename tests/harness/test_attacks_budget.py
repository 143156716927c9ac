"""Attacks on the per-candidate budgets (memory, CPU and wall time of all its processes) and on the
evaluator's own work on worker input. Each asserts the attacker is stopped with a reason and the
honest instances of the same batch get exactly what they get alone."""

from __future__ import annotations

import time

import pytest

from envs_mjx.go2.language import MAX_INSTRUCTION, parse_instruction
from harness import budget
from harness.api import Task
from tests.harness.test_isolation import alone, assert_honest, attacker, batch, honest, obs, pool_for, serve  # noqa: F401

needs_cgroup = pytest.mark.skipif(budget.detect() is None, reason="no writable cgroup here")


@needs_cgroup
def test_forked_children_share_one_memory_budget(tmp_path, honest, alone):
    atk = attacker(tmp_path, """
    import time
    def step(state, obs, reasoner):
        kids = []
        for _ in range(4):  # each under its own RLIMIT_AS, together twice the budget
            pid = os.fork()
            if pid == 0:
                try:
                    hold = [bytearray(50 << 20) for _ in range(8)]  # 400 MB each, pages touched
                    time.sleep(5)
                finally:
                    os._exit(0)
            kids.append(pid)
        for p in kids:
            os.waitpid(p, 0)
        return done(state, {})
    """)
    with pool_for(honest, atk, memory_mb=800) as pool:
        res = batch(pool, atk[0], {}, honest[0], n=2)
        later = pool.reset([("atk2", atk[0], Task("x", "go", "test"))], serve)["atk2"]
    assert not res["atk"].ok and "memory budget of 800 MB" in res["atk"].error, res["atk"].error
    assert not later.ok and later.error == res["atk"].error  # stopped for the run
    assert_honest(res, alone)


@needs_cgroup
def test_cpu_of_spinning_children_counts(tmp_path, honest, alone):
    atk = attacker(tmp_path, """
    def step(state, obs, reasoner):
        for _ in range(2):
            if os.fork() == 0:
                while True:
                    pass
        return done(state, {})
    """)
    with pool_for(honest, atk, cpu_idle_s=0.2) as pool:
        res = batch(pool, atk[0], {}, honest[0], n=1)
        assert res["atk"].ok  # the call itself returned at once
        time.sleep(2.0)
        again = pool.step([(k, d, res[k].state, obs(2)) for k, d in (("atk", atk[0]), ("h1", honest[0]),
                                                                      ("h2", honest[0]))], serve)
    assert not again["atk"].ok and again["atk"].error.startswith("budget: ") and "CPU-s" in again["atk"].error
    assert {k: (again[k].ok, again[k].handoff) for k in ("h1", "h2")} == alone


def test_a_slow_candidate_gets_its_share_of_the_batch_only(tmp_path, honest, alone):
    atk = attacker(tmp_path, """
    import time
    def step(state, obs, reasoner):
        time.sleep(0.8)  # under the step limit, every time
        return done(state, {})
    """)
    with pool_for(honest, atk, decision_timeout_s=1.0, wall_burst_s=1.0, wall_share_s=0.2) as pool:
        t0 = time.monotonic()
        res = batch(pool, atk[0], {}, honest[0], n=6)
        took = time.monotonic() - t0
    assert not res["atk"].ok and res["atk"].error.startswith("budget: the candidate used"), res["atk"].error
    assert took < 3.0, took  # six boundaries at 0.8 s would be 4.8 s
    assert {k: res[k].handoff["query"] for k in ("h1", "h2")} == {"h1": "go 6", "h2": "go 6"}


def test_the_step_clock_runs_on_during_asks_beyond_their_budget(tmp_path, honest, alone):
    atk = attacker(tmp_path, """
    def step(state, obs, reasoner):
        reasoner.ask("plan", instruction="go")
        return done(state, {})
    """)

    def slow(key, kind, payload):
        if key == "atk":
            time.sleep(4.0)  # as a reasoner that takes seconds over the attacker's input would
        return serve(key, kind, payload)

    with pool_for(honest, atk, decision_timeout_s=1.0, ask_budget_s=0.5) as pool:
        t0 = time.monotonic()
        res = batch(pool, atk[0], {}, honest[0], n=1, srv=slow)
        took = time.monotonic() - t0
    assert not res["atk"].ok and res["atk"].error.startswith("timeout: harness step exceeded 1 s"), res["atk"].error
    assert took < 3.0, took
    assert {k: res[k].handoff["query"] for k in ("h1", "h2")} == {"h1": "go 1", "h2": "go 1"}


@pytest.mark.parametrize("text", ["leave the" + " " * 1980 + "through", "leave the " + " " * 1989 + "x",
                                  "go " + "\t " * 995 + "the", "leave the " * 200, "leave the " + "a " * 995])
def test_instruction_parsing_is_linear_on_hostile_queries(text):
    t0 = time.perf_counter()
    parse_instruction(text)
    assert time.perf_counter() - t0 < 0.2  # it took 5-7 s before (quadratic backtracking)


def test_instruction_parsing_caps_the_length_and_keeps_honest_queries():
    with pytest.raises(ValueError, match="characters; the limit is"):
        parse_instruction("go " * (MAX_INSTRUCTION // 3 + 1))
    c = parse_instruction("leave the dining room through the blue doorway,  then stop by the red sofa")
    assert [(x.verb, x.color, x.cls) for x in c] == [("go_through", "blue", "doorway"), ("stop_by", "red", "sofa")]
