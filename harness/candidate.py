"""One candidate (harness revision) inside a HarnessPool: its worker, its open batch, its budgets.

The pool's event loop calls in here for everything that concerns one candidate, so a candidate's
failure, timeout or budget stop touches only its own calls (harness.sandbox has the overview).
"""

from __future__ import annotations

import math
import time
from collections import deque

import msgpack

from harness import checks
from harness.checks import redact, worker_error


class OpenBatch:
    """One "batch" message in flight: its outstanding calls and its clocks."""

    _ids = 0

    def __init__(self, calls: list, now: float, pool):
        OpenBatch._ids += 1
        self.id, self.sent = OpenBatch._ids, now
        self.calls = {c.call_id: c for c in calls}  # outstanding
        self.flushes = 0  # flushes sent and not yet answered
        self.flush_at = now + pool.timeout
        self.flush_sent = 0.0
        self.lanes = min(len(calls), pool.concurrency)  # calls that can run at once
        self.hard = now + (pool.timeout + pool.ask_budget) * math.ceil(len(calls) / pool.concurrency) + 5.0
        self.asking, self.ask_since, self.ask_wall = 0, 0.0, 0.0  # time with an ask being served
        self.ask_until = now  # when the last stretch of asking ended (none yet: the batch's start)
        self.ask_ids: set[int] = set()  # threads of one worker send their asks in any order

    def harness_wall(self, now: float) -> float:
        """Batch wall time with no ask of it being served: the candidate's own share."""
        return now - self.sent - self.ask_wall - (now - self.ask_since if self.asking else 0.0)


class Candidate:
    def __init__(self, digest: str):
        self.digest, self.queue = digest, deque()
        self.worker, self.loaded, self.load_deadline = None, False, 0.0
        self.batch: OpenBatch | None = None
        self.stopped: str | None = None
        self.boundaries, self.calls, self.wall_used, self.cpu_credit = 0, 0, 0.0, 0.0
        self.next_poll = 0.0
        self.cpu_prior, self.starts = 0.0, 0  # CPU of its earlier workers; workers started
        self.state_bytes: dict = {}  # instance key -> bytes of its latest state
        self.evidence: dict = {}  # instance key -> handoff bytes so far (msgpack-encoded)
        self.evidence_total = 0

    # -- budgets --------------------------------------------------------------------------------

    def boundary(self, pool) -> None:
        self.boundaries += 1
        self.calls += len(self.queue)  # its instances at this boundary: a larger share of the batch
        self.check(pool, time.monotonic())

    def wall_allowance(self, pool) -> float:
        """``wall_burst`` + ``wall_share`` per boundary + ``timeout / 64`` per instance-decision: a
        candidate with more instances in the batch gets a larger share (an honest harness needs a
        few ms per decision; a loaded host several times that)."""
        return pool.wall_burst + pool.wall_share * self.boundaries + pool.timeout / 64 * self.calls

    def over_budget(self, pool, now: float) -> str | None:
        used = self.wall_used + (self.batch.harness_wall(now) if self.batch else 0.0)
        allow = self.wall_allowance(pool)
        if used > allow:
            return (f"budget: the candidate used {used:.1f} s of harness wall time over {self.boundaries} "
                    f"boundaries ({self.calls} decisions); its share is {allow:.1f} s ({pool.wall_burst:g} s + "
                    f"{pool.wall_share:g} s per boundary + {pool.timeout / 64:g} s per decision)")
        w = self.worker
        if w is None or w.group is None or now < self.next_poll:
            return None
        self.next_poll = now + 0.05  # the group's counters are files: read them at most 20 times a second
        if w.group.oom_kills():
            return f"budget: the candidate's processes went over its memory budget of {pool.memory_mb} MB"
        if w.group.pids_refused():
            return "budget: the candidate's processes reached its process limit"
        cpu = self.cpu_prior + (w.cpu_s() or 0.0) if w.group is not None else None
        cpu_allow = pool.cpu_idle + self.cpu_credit + (self.batch.harness_wall(now) * self.batch.lanes
                                                         if self.batch else 0.0)
        cpu_allow += STARTUP_CPU_S * self.starts
        if cpu is not None and cpu > cpu_allow:
            return (f"budget: the candidate's processes used {cpu:.1f} CPU-s; its budget so far is "
                    f"{cpu_allow:.1f} (what its calls could use, plus {pool.cpu_idle:g} s idle)")
        return None

    def check(self, pool, now: float) -> None:
        if self.worker is None:
            return
        if not self.loaded:
            if now > self.load_deadline:
                self.stop(pool, f"load failed: timeout after {pool.timeout + 10.0:g} s")
            return
        why = self.over_budget(pool, now)
        if why:
            return self.stop(pool, why)
        b = self.batch
        if b is None:
            return
        if now > b.hard or (b.flushes and now > b.flush_sent + FLUSH_GRACE_S):
            return self.stop_batch(pool, f"timeout: the worker stopped answering ({pool.timeout:g} s per call)")
        if not b.flushes and now >= b.flush_at:
            b.flushes, b.flush_sent = 1, now
            self.worker.send({"type": "flush", "batch_id": b.id})

    def next_deadline(self, pool, now: float) -> float | None:
        if self.worker is None:
            return None
        if not self.loaded:
            return self.load_deadline
        b = self.batch
        if b is None:
            return None
        ds = [b.hard, b.flush_sent + FLUSH_GRACE_S if b.flushes else b.flush_at]
        if not b.asking:  # when its wall share runs out
            ds.append(now + self.wall_allowance(pool) - self.wall_used - b.harness_wall(now))
        return min(ds)

    # -- stopping ---------------------------------------------------------------------------------

    def drop_worker(self) -> None:
        if self.worker is not None:
            self.cpu_prior += self.worker.cpu_s() or 0.0  # its group goes; what it used still counts
            self.worker.kill()
        self.worker, self.loaded, self.batch = None, False, None

    def stop(self, pool, reason: str) -> None:
        """The candidate is done for this run: every call it has now or gets later fails with ``reason``."""
        self.stopped = reason
        for c in (self.batch.calls.values() if self.batch else ()):
            pool.finish(c, False, error=reason)
        while self.queue:
            pool.finish(self.queue.popleft(), False, error=reason)
        self.drop_worker()

    def stop_batch(self, pool, reason: str) -> None:
        """The worker is lost (not the candidate): its outstanding calls fail, the worker restarts."""
        for c in (self.batch.calls.values() if self.batch else ()):
            pool.finish(c, False, error=reason)
        self.close_batch(time.monotonic())
        self.drop_worker()

    def crash(self, pool, reason: str) -> None:
        if not self.loaded:
            return self.stop(pool, f"load failed: {reason}")
        self.stop_batch(pool, reason)

    def close_batch(self, now: float) -> None:
        b = self.batch
        if b is not None:
            wall = b.harness_wall(now)
            self.wall_used += wall
            self.cpu_credit += wall * b.lanes
            self.batch = None

    # -- messages ---------------------------------------------------------------------------------

    def ask(self, pool, msg: dict, n: int, t: float) -> None:
        b = self.batch
        c = b.calls.get(msg.get("call_id"))
        bad = checks.check_ask(msg) or (None if c is not None else "an ask for a call that is not running") \
            or (f"ask of {n} bytes; the limit is {checks.MAX_ASK_BYTES}" if n > checks.MAX_ASK_BYTES else None) \
            or ("an ask id used before" if msg["ask_id"] in b.ask_ids else None) \
            or ("a second ask while one is being served" if c.ask_start is not None else None) \
            or (f"more than {checks.MAX_ASKS} asks in one call" if c.asks >= checks.MAX_ASKS else None)
        if bad:
            return self.crash(pool, f"worker protocol error: {bad}" + (f" ({c.label})" if c else ""))
        b.ask_ids.add(msg["ask_id"])
        c.asks += 1
        c.ask_start = t
        if not b.asking:  # an ask read while the loop was still serving another counts from then on
            b.ask_since = max(t, b.ask_until)
        b.asking += 1
        pool.serve_async(self, self.worker, c, msg["ask_id"], msg["kind"], msg["payload"])

    def served(self, pool, c, reply: dict) -> None:
        b = self.batch
        if b is None or b.calls.get(c.call_id) is not c or c.ask_start is None:
            return  # the call ended (timeout, budget) while the reasoner was answering
        now = time.monotonic()
        c.ask_s += now - c.ask_start
        c.ask_start = None
        b.asking -= 1
        if not b.asking:
            b.ask_wall += now - b.ask_since
            b.ask_until = now
        self.worker.send(reply)

    def results(self, pool, msg: dict) -> None:
        b = self.batch
        bad = checks.check_results(msg, set(b.calls), b.flushes > 0) if msg.get("batch_id") == b.id \
            else "a reply to another batch"
        if bad:
            return self.crash(pool, f"worker protocol error: {bad}")
        b.flushes = 0
        for e in msg["results"]:
            self._result(pool, b.calls.pop(e["call_id"]), e)
        now = time.monotonic()
        if not msg["running"] and not msg["pending"]:
            return self.close_batch(now)
        # an answer to a flush: which calls are over their time (asks count beyond their budget)
        late = []
        for call_id, elapsed in msg["running"]:
            c = b.calls[call_id]
            asked = c.ask_s + (now - c.ask_start if c.ask_start is not None else 0.0)
            if elapsed - min(asked, pool.ask_budget) > pool.timeout:
                late.append(c)
        if not late:
            b.flush_at = now + max(0.1, pool.timeout / 4)
            return
        for c in late:
            pool.finish(c, False, error=f"timeout: harness {c.kind} exceeded {pool.timeout:g} s ({c.label})")
            del b.calls[c.call_id]
        # innocent calls of the killed worker go first to its replacement, in their old order
        others = sorted(b.calls.values(), key=lambda c: c.call_id)
        b.calls = {}
        self.close_batch(now)
        self.drop_worker()
        self.queue.extendleft(reversed(others))

    def _result(self, pool, c, e: dict) -> None:
        if e["ok"] is False:
            bad = checks.check_error_entry(e)
            return pool.finish(c, False, error="invalid result from worker" if bad else worker_error(e["error"]))
        body = {k: v for k, v in e.items() if k != "call_id"}
        bad = checks.check_result({"type": "result", "call_id": e["call_id"], **body}, c.kind, pool.max_state_bytes)
        if bad is not None:
            return pool.finish(c, False, error=f"invalid result from worker: {bad}")
        self.state_bytes[c.key] = len(e["state"])
        total = sum(self.state_bytes.values())
        if total > pool.state_budget:
            self.state_bytes.pop(c.key)
            return pool.finish(c, False, error=f"budget: the candidate's states total {total} bytes; "
                                               f"its budget is {pool.state_budget}")
        h = e.get("handoff")
        if h is not None:
            size = len(msgpack.packb(h, use_bin_type=True))  # bytes, as the evidence file will hold them
            mine = self.evidence.get(c.key, 0) + size
            if mine > pool.evidence_rollout:
                return pool.finish(c, False, error=f"budget: the rollout's handoffs reached {mine} bytes of "
                                                   f"evidence; the budget per rollout is {pool.evidence_rollout}")
            if self.evidence_total + size > pool.evidence_run:
                return pool.finish(c, False, error=f"budget: the candidate's handoffs reached "
                                                   f"{self.evidence_total + size} bytes of evidence in this run; "
                                                   f"its budget is {pool.evidence_run}")
            self.evidence[c.key], self.evidence_total = mine, self.evidence_total + size
            if pool._secrets:  # none can reach a worker; this keeps one out of results anyway
                h.update(query=redact(h["query"], pool._secrets), evidence=redact(h["evidence"], pool._secrets))
        pool.finish(c, True, h, e["state"])


FLUSH_GRACE_S = 1.0  # a worker that does not answer a flush by then is wedged
STARTUP_CPU_S = 0.5  # a worker's interpreter start-up and load, counted in its group too
