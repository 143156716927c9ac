"""HarnessPool against small hostile and well-behaved harness revisions written to tmp_path."""

from __future__ import annotations

import json
import socket
import textwrap
import threading
import time

import numpy as np
import pytest

from harness.api import Frame, Observation, ReasonerError, Task
from harness.sandbox import HarnessPool, revision_digest

HEADER = "from harness.api import Handoff, ReasonerError\nAPI_VERSION = 1\n"
GOOD = HEADER + """
def reset(task, reasoner):
    print("noise on stdout must not corrupt the protocol")
    return {"n": 0, "id": task.instance_id}

def step(state, obs, reasoner):
    reply = reasoner.ask("goal_status", goal={"target": "door"}, frames=[obs.request_id])
    n = state["n"] + 1
    return Handoff(query=f"go {n}", state={**state, "n": n}, evidence=f"{n}:{reply['evidence']}")
"""
BODIES = {
    "good": GOOD,
    "raises": GOOD.replace("    n = state", "    raise ValueError('boom')\n    n = state"),
    "garbage": HEADER + "def reset(task, r): return 0\ndef step(s, obs, r): return {'query': 'x'}\n",
    "loops": GOOD.replace("    reply =", "    while state['id'] == 'stuck': pass\n    reply ="),
    "syntax": HEADER + "def reset(task, r):\n    return (\n",
    "version": GOOD.replace("API_VERSION = 1", "API_VERSION = 99"),
    "nostep": HEADER + "def reset(task, r): return 0\n",
    "exits": GOOD.replace("    reply =", "    import os; os._exit(3)\n    reply ="),
    "hog": GOOD.replace("    reply =", "    big = bytearray(4 << 30)\n    reply ="),
    "unpicklable": GOOD.replace('"n": n}', '"n": n, "f": lambda: 0}'),
    "net": HEADER + """
import os, socket
def reset(task, r): return int(task.options["port"])
def step(port, obs, r):
    try:
        socket.create_connection(("127.0.0.1", port), timeout=1).close()
        ev = "connected"
    except OSError as e:
        ev = type(e).__name__
    try:
        os.system("true"); ev += " system-ran"
    except PermissionError:
        ev += " system-blocked"
    return Handoff(query="q", state=port, evidence=ev)
""",
    "forges": HEADER + """
import os, msgpack
def reset(task, r): return task.options["mode"]
def step(mode, obs, reasoner):
    fake = {"type": "result", "call_id": reasoner._call_id, "ok": True, "handoff": {"query": 1}, "state": b""}
    data = msgpack.packb(fake) if mode == "forge" else b"\\xc1 not msgpack"
    for fd in range(3, 8):  # find the protocol pipe behind the worker's back
        try:
            os.write(fd, len(data).to_bytes(4, "big") + data)
        except OSError:
            pass
    return Handoff(query="q", state=mode)
""",
    "env": HEADER + """
import json, os
def reset(task, r): return 0
def step(s, obs, r): return Handoff(query="q", state=s, evidence=json.dumps(dict(os.environ)))
""",
    "handles": HEADER + """
def reset(task, r): return 0
def step(s, obs, reasoner):
    try:
        reasoner.ask("task_status", remaining=[], frames=[])
        ev = "answered"
    except ReasonerError as e:
        ev = f"held: {e}"
    try:
        reasoner.ask("plan", instruction=object())
    except TypeError:
        ev += " | typeerror"
    return Handoff(query="hold", state=s, evidence=ev)
""",
}


def obs(i: int = 1) -> Observation:
    frame = Frame(i, 0.5 * i, np.zeros((4, 4, 3), np.uint8), np.ones((4, 4), np.float32), np.zeros((4, 4), np.int16))
    return Observation(i, 0.5 * i, frame, {"stopped": False, "last_action": "", "actions": []},
                       {"odometry": [0.0, 0.0, 0.0], "speed": 0.0})


def serve(key, kind, payload):
    return {"reached": False, "visible": True, "direction": "ahead", "evidence": f"{kind} for {key}"}


@pytest.fixture
def revs(tmp_path):
    """name -> digest, and the digest -> path map HarnessPool takes."""
    names, paths = {}, {}
    for name, body in BODIES.items():
        source = textwrap.dedent(body)
        digest = revision_digest(source)
        (tmp_path / f"{name}.py").write_text(source)
        names[name], paths[digest] = digest, tmp_path / f"{name}.py"
    return names, paths


def run_steps(pool, items, n=1, srv=serve, options=None):
    """reset each (key, revision) and step it n times; returns the last step's results."""
    last = pool.reset([(k, d, Task(k, "go to the door", "test", options or {})) for k, d in items], srv)
    for i in range(1, n + 1):
        last.update(pool.step([(k, d, last[k].state, obs(i)) for k, d in items if last[k].ok], srv))
    return last


def test_good_harness_state_round_trips(revs):
    names, paths = revs
    with HarnessPool(paths) as pool:
        res = run_steps(pool, [("a", names["good"]), ("b", names["good"])], n=3)
    for key in "ab":
        r = res[key]
        assert r.ok and r.error is None and isinstance(r.state, bytes) and r.wall_s > 0
        assert r.handoff["query"] == "go 3" and r.handoff["evidence"] == f"3:goal_status for {key}"


@pytest.mark.parametrize("name, reason", [
    ("raises", "ValueError: boom"), ("garbage", "HandoffError"), ("unpicklable", "not picklable"),
    ("syntax", "load failed: SyntaxError"), ("version", "API_VERSION is 99"), ("nostep", "step()"),
    ("exits", "exit code 3"), ("hog", "MemoryError"),
])
def test_bad_revision_fails_only_its_own_calls(revs, name, reason):
    names, paths = revs
    with HarnessPool(paths, memory_mb=1024) as pool:
        res = run_steps(pool, [("bad", names[name]), ("ok", names["good"])], n=2)
        assert not res["bad"].ok
        assert res["ok"].ok and res["ok"].handoff["query"] == "go 2"
        failed = pool.reset([("bad2", names[name], Task("x", "y", "z"))], serve)["bad2"]
        if name in ("syntax", "version", "nostep"):
            assert not failed.ok and reason in failed.error
        else:  # reset is fine; the failure comes in step
            bad = pool.step([("bad2", names[name], failed.state, obs())], serve)["bad2"]
            assert not bad.ok and bad.handoff is None and bad.state is None and reason in bad.error
    if name == "raises":
        assert "raises.py" in bad.error and "raise ValueError('boom')" in bad.error


def test_timeout_kills_only_the_stuck_call_and_resends_the_rest(revs):
    names, paths = revs
    calls = []

    def slow_serve(key, kind, payload):  # serving time must not count against the harness
        calls.append(key)
        time.sleep(0.8 if key == "slow" else 0.0)
        return serve(key, kind, payload)

    items = [("stuck", names["loops"]), ("slow", names["loops"]), ("fine", names["loops"]),
             ("other", names["good"])]
    with HarnessPool(paths, decision_timeout_s=0.5, concurrency=4) as pool:
        res = run_steps(pool, items, srv=slow_serve)
        assert not res["stuck"].ok and res["stuck"].error.startswith("timeout: harness step exceeded 0.5 s")
        assert "R_i 1" in res["stuck"].error
        assert all(res[k].ok for k in ("slow", "fine", "other"))
        assert calls.count("slow") == 2  # in flight when the worker was killed, so asked again
        again = pool.step([(k, d, res[k].state, obs(2)) for k, d in items[1:]], serve)
        assert all(r.ok and r.handoff["query"] == "go 2" for r in again.values())


@pytest.mark.parametrize("mode, reason", [("forge", "worker protocol error: unexpected 'result'"),
                                          ("junk", "worker protocol error: undecodable")])
def test_forged_protocol_messages_become_errors(revs, mode, reason):
    names, paths = revs
    with HarnessPool(paths) as pool:
        res = run_steps(pool, [("f", names["forges"]), ("ok", names["good"])], options={"mode": mode})
        assert res["ok"].ok and not res["f"].ok and res["f"].error.startswith(reason)
        again = run_steps(pool, [("ok", names["good"])], n=2)  # the parent is unharmed
        assert again["ok"].ok and again["ok"].handoff["query"] == "go 2"


def test_network_is_blocked(revs):
    names, paths = revs
    listener = socket.socket()
    listener.bind(("127.0.0.1", 0))
    listener.listen(1)
    listener.settimeout(0.2)
    try:
        with HarnessPool(paths) as pool:
            res = run_steps(pool, [("n", names["net"])], options={"port": listener.getsockname()[1]})
        assert res["n"].ok and res["n"].handoff["evidence"] == "PermissionError system-blocked"
        with pytest.raises(socket.timeout):
            listener.accept()
    finally:
        listener.close()


def test_environment_is_stripped(revs, monkeypatch):
    names, paths = revs
    monkeypatch.setenv("OPENAI_API_KEY", "sk-secret")
    with HarnessPool(paths) as pool:
        env = json.loads(run_steps(pool, [("e", names["env"])])["e"].handoff["evidence"])
    assert "OPENAI_API_KEY" not in env and "sk-secret" not in json.dumps(env)
    assert set(env) <= {"PATH", "PYTHONPATH", "LANG", "HOME", "PYTHONDONTWRITEBYTECODE", "PYTHONHASHSEED",
                        "LC_CTYPE"}
    assert env["PYTHONHASHSEED"] == "0" and env["HOME"] != str(__import__("pathlib").Path.home())


@pytest.mark.parametrize("exc", [ReasonerError("no reply after retries"), RuntimeError("transport down")])
def test_reasoner_errors_reach_the_harness(revs, exc):
    names, paths = revs

    def failing(key, kind, payload):
        raise exc

    with HarnessPool(paths) as pool:
        r = run_steps(pool, [("h", names["handles"])], srv=failing)["h"]
    assert r.ok and r.handoff["evidence"].startswith("held: ") and str(exc) in r.handoff["evidence"]
    assert r.handoff["evidence"].endswith("| typeerror")


def test_concurrent_asks_overlap(revs):
    names, paths = revs
    active, peak, lock = [0], [0], threading.Lock()

    def sleepy(key, kind, payload):
        with lock:
            active[0] += 1
            peak[0] = max(peak[0], active[0])
        time.sleep(0.2)
        with lock:
            active[0] -= 1
        return serve(key, kind, payload)

    items = [(f"i{i}", names["good"]) for i in range(8)]
    with HarnessPool(paths, concurrency=4) as pool:
        res = pool.reset([(k, d, Task(k, "go", "test")) for k, d in items], serve)
        t0 = time.monotonic()
        out = pool.step([(k, d, res[k].state, obs()) for k, d in items], sleepy)
        elapsed = time.monotonic() - t0
    assert all(r.ok for r in out.values())
    assert elapsed < 0.8 and peak[0] == 4, (elapsed, peak)
