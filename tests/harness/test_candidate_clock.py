"""A candidate's harness wall time (harness.candidate): time while the pool serves its asks is the
reasoner's, counted once however the pool's event loop lags behind the worker's messages."""

from types import SimpleNamespace

import harness.candidate as hc
from harness.candidate import Candidate, OpenBatch
from harness.sandbox import Call


class _Worker:
    def send(self, msg):
        pass


def _ask(call_id, ask_id):
    return {"type": "ask", "call_id": call_id, "ask_id": ask_id, "kind": "goal_status", "payload": {}}


def test_an_ask_read_while_another_was_served_is_not_counted_twice(monkeypatch):
    clock = SimpleNamespace(now=0.0)
    monkeypatch.setattr(hc.time, "monotonic", lambda: clock.now)
    pool = SimpleNamespace(timeout=10.0, ask_budget=5.0, concurrency=8, serve_async=lambda *a: None)
    a, b = Call("a", "d", "step", {}, "a"), Call("b", "d", "step", {}, "b")
    a.call_id, b.call_id = 1, 2
    cand = Candidate("d")
    cand.worker, batch = _Worker(), OpenBatch([a, b], 0.0, pool)
    cand.batch = batch
    cand.ask(pool, _ask(1, 1), 10, t=1.0)  # lane a asks at 1 s
    clock.now = 5.0  # the loop, lagging, hands a its reply at 5 s ...
    cand.served(pool, a, {"type": "reply"})
    cand.ask(pool, _ask(2, 2), 10, t=2.0)  # ... and only then handles b's ask, read at 2 s
    clock.now = 6.0
    cand.served(pool, b, {"type": "reply"})
    # asks were being served from 1 s to 6 s: 5 s of the 6 are the reasoner's, 1 s the harness's
    assert batch.ask_wall == 5.0 and batch.harness_wall(6.0) == 1.0
