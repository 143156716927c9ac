"""Parent side of the harness sandbox: one worker process per revision, one message per worker per
boundary for all of its instances, and one budget per candidate.

Harness revisions are untrusted generated code, so each runs in its own ``python -m harness.worker``
child inside bubblewrap (harness.isolation; the weaker fallback where bwrap cannot start) and its own
cgroup (harness.budget). At each boundary the pool sends every worker one "batch" of all its calls
and takes one "results" reply; the reply, asks and "loaded" are accepted only in the protocol state
where they belong, with exact keys and sizes (harness.checks), and anything else ends that worker.
A revision that crashes, hangs, lies or fails to load fails only its own calls, as an error Result.

A candidate (one revision) has, for its whole run: a wall-clock share of the batch (``wall_burst_s``
plus ``wall_share_s`` per boundary; time while the pool serves its asks is the reasoner's, bounded
per call by ``ask_budget_s``), a CPU budget for all its processes (what its lanes could use while it
has calls, plus ``cpu_idle_s``), memory and process limits for all its processes, and byte budgets for
its state (per instance and in total) and its handoffs (evidence per rollout and per run). Over any
of them the candidate is stopped: its worker is killed and its remaining instances fail with the
reason; its siblings never wait on it.
"""

from __future__ import annotations

import hashlib
import queue
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Hashable

from harness import checks
from harness.api import Observation, Task
from harness.candidate import Candidate, OpenBatch
from harness.checks import redact, worker_error  # noqa: F401 - redact is part of this module's API
from harness.isolation import (WeakSandboxError, require_strong_sandbox, resolve,  # noqa: F401
                               sandbox_info, sandbox_mode)
from harness.process import WorkerProcess

__all__ = ["HarnessPool", "Result", "WeakSandboxError", "redact", "require_strong_sandbox", "revision_digest",
           "sandbox_info", "sandbox_mode"]
Serve = Callable[[Hashable, str, dict], dict]


def revision_digest(source: str) -> str:
    return hashlib.sha256(source.encode("utf-8")).hexdigest()


@dataclass(frozen=True)
class Result:
    """Outcome of one reset/step. ok -> handoff (step only) and state bytes; else error says why."""

    ok: bool
    handoff: dict | None
    state: bytes | None
    error: str | None
    wall_s: float  # first dispatch to result, including reasoner serving and any re-send


class Call:
    def __init__(self, key, digest, kind, body, label):
        self.key, self.digest, self.kind, self.body, self.label = key, digest, kind, body, label
        self.call_id, self.first = 0, 0.0
        self.ask_s, self.ask_start, self.asks = 0.0, None, 0  # time in asks (served by the pool)


class HarnessPool:
    """Workers for the given revisions (digest -> file), started on first use, one per revision.

    ``sandbox``: "auto" (bwrap where it starts, else the weak fallback with one warning line),
    "bwrap" (raise WeakSandboxError where it cannot start) or "weak"; ``self.sandbox`` is what it got.
    ``decision_timeout_s`` is one call's harness time (asks beyond ``ask_budget_s`` count in it);
    ``cpu_s`` caps each worker process's CPU over its life (RLIMIT_CPU), ``log_bytes`` what is kept of
    its output, ``max_state_bytes`` one instance's pickled state; the other budgets are per candidate
    (see the module docstring). ``python`` is the weak mode's interpreter (bwrap runs the base one).
    """

    def __init__(self, revisions: dict[str, str | Path], *, decision_timeout_s: float = 10.0,
                 memory_mb: int = 2048, concurrency: int = 1, python: str = sys.executable,
                 sandbox: str = "auto", cpu_s: int = 3600, log_bytes: int = 1 << 20,
                 max_state_bytes: int = checks.MAX_STATE_BYTES, state_budget_bytes: int = 64 << 20,
                 ask_budget_s: float | None = None, wall_burst_s: float | None = None,
                 wall_share_s: float | None = None, cpu_idle_s: float = 2.0,
                 evidence_bytes_per_rollout: int = 256 << 10, evidence_bytes_per_run: int = 16 << 20):
        self.sandbox = resolve(sandbox)
        self.revisions = {d: str(p) for d, p in revisions.items()}
        self.timeout, self.memory_mb = float(decision_timeout_s), int(memory_mb)
        self.concurrency, self.python = max(1, int(concurrency)), python
        self.cpu_s, self.log_bytes, self.max_state_bytes = int(cpu_s), int(log_bytes), int(max_state_bytes)
        self.state_budget = int(state_budget_bytes)
        self.ask_budget = 6 * self.timeout if ask_budget_s is None else float(ask_budget_s)
        self.wall_burst = self.timeout if wall_burst_s is None else float(wall_burst_s)
        self.wall_share = self.timeout / 4 if wall_share_s is None else float(wall_share_s)
        self.cpu_idle = float(cpu_idle_s)
        self.evidence_rollout, self.evidence_run = int(evidence_bytes_per_rollout), int(evidence_bytes_per_run)
        self._secrets = checks.secret_values()
        self._cands: dict[str, Candidate] = {}
        self._events: queue.Queue = queue.Queue()
        self._serve_pool = ThreadPoolExecutor(max_workers=min(32, max(4, self.concurrency * len(revisions))))
        self._lock = threading.Lock()
        self._next_id = 0

    def reset(self, items: list[tuple[Hashable, str, Task]], serve: Serve) -> dict[Hashable, Result]:
        return self._run([Call(k, d, "reset", {"task": t}, f"instance {k}") for k, d, t in items], serve)

    def step(self, items: list[tuple[Hashable, str, bytes, Observation]], serve: Serve) -> dict[Hashable, Result]:
        return self._run([Call(k, d, "step", {"state": s, "obs": o}, f"R_i {o.request_id}, instance {k}")
                          for k, d, s, o in items], serve)

    @property
    def workers(self) -> dict:
        """digest -> the running WorkerProcess (for tests and benches)."""
        return {d: c.worker for d, c in self._cands.items() if c.worker is not None}

    def stopped(self, digest: str) -> str | None:
        """Why this candidate was stopped (a budget, a load failure), or None."""
        c = self._cands.get(digest)
        return c.stopped if c else None

    def charge(self, digest: str, seconds: float) -> None:
        """Count evaluator work done on a candidate's output (e.g. encoding its queries) in its wall
        share: over the share, it is stopped at its next boundary like any other overrun."""
        c = self._cands.get(digest)
        if c is not None:
            c.wall_used += seconds

    def close(self) -> None:
        for c in self._cands.values():
            c.drop_worker()
        self._serve_pool.shutdown(wait=False, cancel_futures=True)

    def __enter__(self) -> HarnessPool:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- the event loop of one boundary ---------------------------------------------------------

    def _run(self, calls: list[Call], serve: Serve) -> dict[Hashable, Result]:
        if len({c.key for c in calls}) != len(calls):
            raise ValueError("instance keys in one batch must be unique")
        with self._lock:
            self._results: dict[Hashable, Result] = {}
            self._serve = serve
            for c in calls:
                self._cand(c.digest).queue.append(c)
            for cand in self._cands.values():
                if cand.queue:
                    cand.boundary(self)  # this boundary's share of the budgets
            while len(self._results) < len(calls):
                self._dispatch()
                now = time.monotonic()
                deadlines = [d for cand in self._cands.values() if (d := cand.next_deadline(self, now)) is not None]
                wait = min(0.25, max(0.002, min(deadlines) - now)) if deadlines else 0.25
                try:
                    self._handle(*self._events.get(timeout=wait))
                except queue.Empty:
                    pass
                now = time.monotonic()
                for cand in list(self._cands.values()):
                    cand.check(self, now)
            for cand in self._cands.values():
                cand.queue.clear()
            return {c.key: self._results[c.key] for c in calls}

    def _cand(self, digest: str) -> Candidate:
        if digest not in self._cands:
            self._cands[digest] = Candidate(digest)
        return self._cands[digest]

    def finish(self, c: Call, ok: bool, handoff=None, state=None, error=None) -> None:
        wall = time.monotonic() - c.first if c.first else 0.0
        self._results[c.key] = Result(ok, handoff, state, error, wall)

    def _dispatch(self) -> None:
        for cand in self._cands.values():
            if not cand.queue or cand.batch is not None:
                continue
            if cand.stopped:
                while cand.queue:
                    self.finish(cand.queue.popleft(), False, error=cand.stopped)
                continue
            if cand.worker is None:
                self._start(cand)
                continue
            if cand.loaded:
                self._send_batch(cand)

    def _start(self, cand: Candidate) -> None:
        path = self.revisions.get(cand.digest)
        try:
            if path is None:
                raise LookupError("unknown harness revision")
            source = Path(path).read_text(encoding="utf-8")
            if revision_digest(source) != cand.digest:
                raise ValueError(f"{path} no longer matches its digest")
            cand.worker = WorkerProcess(cand.digest, path, source, self, self._events)
            cand.starts += 1
            cand.loaded, cand.load_deadline = False, time.monotonic() + self.timeout + 10.0  # + start-up
        except (OSError, ValueError, LookupError, RuntimeError, subprocess.SubprocessError) as e:
            cand.stop(self, f"load failed: {type(e).__name__}: {e}")

    def _send_batch(self, cand: Candidate) -> None:
        now = time.monotonic()
        calls = list(cand.queue)
        cand.queue.clear()
        for c in calls:
            self._next_id += 1
            c.call_id, c.ask_s, c.ask_start, c.asks = self._next_id, 0.0, None, 0
            c.first = c.first or now
        b = cand.batch = OpenBatch(calls, now, self)
        # the one reply holds every state: its frame may be as large as the state budgets allow
        per = self.max_state_bytes + checks.RESULT_SLACK
        # (twice the candidate's state budget: what is over it fails per instance, as data)
        reply = min(len(calls) * per, 2 * self.state_budget + len(calls) * checks.RESULT_SLACK) + 4096
        cand.worker.max_frame = max(reply, checks.MAX_ASK_BYTES + 4096)
        cand.worker.send({"type": "batch", "batch_id": b.id, "kind": calls[0].kind, "digest": cand.digest,
                          "calls": [{"call_id": c.call_id, "instance_key": c.key, **c.body} for c in calls]})

    def _handle(self, what: str, w: WorkerProcess, data, t: float) -> None:
        cand = self._cands.get(w.digest)
        if cand is None or cand.worker is not w:
            return  # a worker we already killed
        if what == "eof":
            return cand.crash(self, w.exit_reason())
        if what == "bad":
            return cand.crash(self, f"worker protocol error: {data}")
        if what == "served":
            return cand.served(self, *data)
        msg, n = data
        if not cand.loaded:
            bad = checks.check_loaded(msg, cand.digest)
            if bad:
                return cand.crash(self, worker_error(f"worker protocol error: {bad}"))
            if msg["ok"]:
                cand.loaded = True
                cand.worker.max_frame = 0  # nothing is expected until a batch is sent
                return
            return cand.stop(self, worker_error(f"load failed: {msg['error']}"))
        kind = msg.get("type") if isinstance(msg, dict) else None
        if cand.batch is None or kind not in ("ask", "results"):
            return cand.crash(self, worker_error(f"worker protocol error: unexpected {str(kind)[:40]!r} message"))
        if kind == "ask":
            return cand.ask(self, msg, n, t)
        return cand.results(self, msg)

    def serve_async(self, cand: Candidate, w: WorkerProcess, c: Call, ask_id: int, kind: str, payload: dict) -> None:
        self._serve_pool.submit(self._serve_one, self._serve, w, c, ask_id, kind, payload)

    def _serve_one(self, serve: Serve, w: WorkerProcess, c: Call, ask_id: int, kind: str, payload: dict) -> None:
        from harness.api import ReasonerError
        try:
            reply = serve(c.key, kind, payload)
            if not isinstance(reply, dict):
                raise ReasonerError(f"reasoner returned {type(reply).__name__}, not dict")
            msg = {"type": "reply", "ask_id": ask_id, "ok": True, "reply": reply}
        except ReasonerError as e:
            msg = {"type": "reply", "ask_id": ask_id, "ok": False, "error": str(e) or "reasoner failed"}
        except Exception as e:  # any serve failure reaches the harness as a ReasonerError
            msg = {"type": "reply", "ask_id": ask_id, "ok": False, "error": f"{type(e).__name__}: {e}"}
        self._events.put(("served", w, (c, msg), time.monotonic()))

