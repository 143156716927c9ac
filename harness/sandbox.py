"""Parent side of the harness sandbox: one worker process per revision, batched reset/step calls.

Harness revisions are untrusted generated code, so each runs in its own ``python -m harness.worker``
child inside bubblewrap (harness.isolation; the weaker fallback where bwrap cannot start), see there
and in the worker for the limits. Everything a child says is msgpack, validated again here field by
field (harness.checks) with its error text redacted of the parent's secrets; a revision that crashes,
hangs, lies or fails to load fails only its own calls, as an error Result. Workers see no output
folder: whatever is written to disk is written by the parent.
"""

from __future__ import annotations

import hashlib
import os
import pickle
import queue
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Hashable

import msgpack

from harness import checks
from harness.api import Observation, ReasonerError, Task
from harness.checks import redact, worker_error  # noqa: F401 - redact is part of this module's API
from harness.isolation import (Launch, WeakSandboxError, require_strong_sandbox, resolve,  # noqa: F401
                               sandbox_info, sandbox_mode)

PROJECT_ROOT = Path(__file__).resolve().parent.parent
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


class _Call:
    def __init__(self, key, digest, kind, body, label):
        self.key, self.digest, self.kind, self.body, self.label = key, digest, kind, body, label
        self.call_id = 0
        self.first = self.sent = self.paused = self.pause_start = 0.0
        self.asking = 0  # asks being served right now; harness time stands still meanwhile
        self.asks = 0  # asks made in this call

    def harness_s(self, now: float) -> float:
        return now - self.sent - self.paused - (now - self.pause_start if self.asking else 0.0)


class _Worker:
    def __init__(self, digest: str, path: str, source: str, pool: HarnessPool):
        self.digest, self.loaded, self.inflight = digest, False, {}
        self.load_deadline = time.monotonic() + pool.timeout + 10.0  # + interpreter start-up
        self.max_frame = pool.max_state_bytes + checks.FRAME_SLACK
        self.sandboxed = pool.sandbox == "bwrap"
        self.tmp = tempfile.mkdtemp(prefix="harness_")  # the log's folder, never visible to the worker
        args = ["--memory-mb", str(pool.memory_mb), "--concurrency", str(pool.concurrency),
                "--cpu-s", str(pool.cpu_s), "--log-bytes", str(pool.log_bytes)]
        self.log = open(os.path.join(self.tmp, "stderr.log"), "w+b")
        launch = None
        try:
            if pool.sandbox == "bwrap":
                launch = Launch(args)  # bwrap sets the worker's whole environment itself
                argv, env, fds = launch.argv, {"PATH": os.defpath}, launch.fds
            else:
                argv, fds = [pool.python, "-m", "harness.worker", *args], ()
                env = {"PATH": os.environ.get("PATH", os.defpath), "PYTHONPATH": str(PROJECT_ROOT), "LANG": "C.UTF-8",
                       "HOME": self.tmp, "PYTHONDONTWRITEBYTECODE": "1", "PYTHONHASHSEED": "0"}
            self.proc = subprocess.Popen(argv, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=self.log,
                                         cwd=self.tmp, env=env, start_new_session=True, close_fds=True, pass_fds=fds)
        except BaseException:
            self.log.close()
            shutil.rmtree(self.tmp, ignore_errors=True)
            raise
        finally:
            if launch is not None:
                launch.close_fds()
        self._out: queue.Queue = queue.Queue()
        self._events = pool._events
        # A writer thread so a child that stops reading can block only itself, never the event loop.
        threading.Thread(target=self._write, daemon=True).start()
        threading.Thread(target=self._read, daemon=True).start()
        self.send({"type": "load", "digest": digest, "path": path, "source": source})

    def send(self, msg: dict) -> None:
        data = pickle.dumps(msg, protocol=pickle.HIGHEST_PROTOCOL)
        self._out.put(len(data).to_bytes(4, "big") + data)

    def _write(self) -> None:
        try:
            while (data := self._out.get()) is not None:
                self.proc.stdin.write(data)
                self.proc.stdin.flush()
        except (OSError, ValueError):
            pass  # the reader reports the death

    def _read(self) -> None:
        f = self.proc.stdout
        try:
            while len(head := f.read(4)) == 4:
                n = int.from_bytes(head, "big")
                if n > self.max_frame:
                    return self._events.put(("bad", self, f"frame of {n} bytes", time.monotonic()))
                body = f.read(n)
                if len(body) < n:
                    break
                try:
                    msg = msgpack.unpackb(body, raw=False, strict_map_key=False)
                except Exception as e:
                    return self._events.put(("bad", self, f"undecodable frame ({e})", time.monotonic()))
                self._events.put(("msg", self, (msg, n), time.monotonic()))
        except (OSError, ValueError):
            pass
        self._events.put(("eof", self, None, time.monotonic()))

    def exit_reason(self) -> str:
        try:
            rc = self.proc.wait(timeout=2.0)
        except subprocess.TimeoutExpired:
            self.kill()
            return "worker closed its output and was killed"
        if self.sandboxed and rc > 128:  # bwrap exits 128 + n for a command killed by signal n
            rc = 128 - rc
        if rc < 0:
            try:
                what = f"killed by signal {signal.Signals(-rc).name}"
            except ValueError:
                what = f"killed by signal {-rc}"
        else:
            what = f"exit code {rc}"
        self.log.seek(0, os.SEEK_END)
        self.log.seek(max(0, self.log.tell() - 400))
        tail = self.log.read().decode("utf-8", "replace").strip().splitlines()[-3:]
        return worker_error(f"worker crashed: {what}" + (" | " + " | ".join(tail) if tail else ""))

    def kill(self) -> None:
        self._out.put(None)
        try:
            os.killpg(self.proc.pid, signal.SIGKILL)  # its own session: takes any stray children too
        except OSError:
            pass
        self.proc.wait()
        for f in (self.proc.stdin, self.proc.stdout, self.log):
            try:
                f.close()
            except OSError:
                pass
        shutil.rmtree(self.tmp, ignore_errors=True)


class HarnessPool:
    """Workers for the given revisions (digest -> file), started on first use, one per revision.

    ``sandbox``: "auto" (bwrap where it starts, else the weak fallback with one warning line),
    "bwrap" (raise WeakSandboxError where it cannot start) or "weak"; ``self.sandbox`` is what it got.
    ``cpu_s`` caps each worker's CPU time over its life, ``log_bytes`` its log, ``max_state_bytes``
    one instance's pickled state; ``python`` is the weak mode's interpreter (bwrap runs the base one).
    """

    def __init__(self, revisions: dict[str, str | Path], *, decision_timeout_s: float = 10.0,
                 memory_mb: int = 2048, concurrency: int = 1, python: str = sys.executable,
                 sandbox: str = "auto", cpu_s: int = 3600, log_bytes: int = 8 << 20,
                 max_state_bytes: int = checks.MAX_STATE_BYTES):
        self.sandbox = resolve(sandbox)
        self.revisions = {d: str(p) for d, p in revisions.items()}
        self.timeout, self.memory_mb = float(decision_timeout_s), int(memory_mb)
        self.concurrency, self.python = max(1, int(concurrency)), python
        self.cpu_s, self.log_bytes, self.max_state_bytes = int(cpu_s), int(log_bytes), int(max_state_bytes)
        self._secrets = checks.secret_values()
        self._workers: dict[str, _Worker] = {}
        self._load_errors: dict[str, str] = {}  # deterministic failures: never retried
        self._events: queue.Queue = queue.Queue()
        self._serve_pool = ThreadPoolExecutor(max_workers=min(32, max(4, self.concurrency * len(revisions))))
        self._lock = threading.Lock()
        self._next_id = 0

    def reset(self, items: list[tuple[Hashable, str, Task]], serve: Serve) -> dict[Hashable, Result]:
        return self._run([_Call(k, d, "reset", {"task": t}, f"instance {k}") for k, d, t in items], serve)

    def step(self, items: list[tuple[Hashable, str, bytes, Observation]], serve: Serve) -> dict[Hashable, Result]:
        return self._run([_Call(k, d, "step", {"state": s, "obs": o}, f"R_i {o.request_id}, instance {k}")
                          for k, d, s, o in items], serve)

    def close(self) -> None:
        for w in self._workers.values():
            w.kill()
        self._workers.clear()
        self._serve_pool.shutdown(wait=False, cancel_futures=True)

    def __enter__(self) -> HarnessPool:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- the event loop of one batch -----------------------------------------------------------

    def _run(self, calls: list[_Call], serve: Serve) -> dict[Hashable, Result]:
        if len({c.key for c in calls}) != len(calls):
            raise ValueError("instance keys in one batch must be unique")
        with self._lock:
            self._results: dict[Hashable, Result] = {}
            self._pending: dict[str, deque[_Call]] = {}
            for c in calls:
                self._pending.setdefault(c.digest, deque()).append(c)
            self._serve = serve
            while len(self._results) < len(calls):
                self._dispatch()
                now = time.monotonic()
                deadlines = [w.load_deadline for w in self._workers.values() if not w.loaded]
                deadlines += [c.sent + c.paused + self.timeout for w in self._workers.values()
                              for c in w.inflight.values() if not c.asking]
                wait = max(0.005, min(deadlines) - now) if deadlines else 0.5
                try:
                    self._handle(*self._events.get(timeout=wait))
                except queue.Empty:
                    pass
                self._check_deadlines(time.monotonic())
            return {c.key: self._results[c.key] for c in calls}

    def _finish(self, c: _Call, ok: bool, handoff=None, state=None, error=None) -> None:
        wall = time.monotonic() - c.first if c.first else 0.0
        self._results[c.key] = Result(ok, handoff, state, error, wall)

    def _fail_digest(self, digest: str, error: str) -> None:
        w = self._workers.pop(digest, None)
        for c in list(w.inflight.values()) if w else []:
            self._finish(c, False, error=error)
        for c in self._pending.pop(digest, ()):
            self._finish(c, False, error=error)
        if w:
            w.kill()

    def _dispatch(self) -> None:
        for digest, pending in list(self._pending.items()):
            if not pending:
                continue
            if digest not in self._workers and digest not in self._load_errors:
                self._start(digest)
            if digest in self._load_errors:
                self._fail_digest(digest, self._load_errors[digest])
                continue
            w = self._workers[digest]
            while w.loaded and pending and len(w.inflight) < self.concurrency:
                c = pending.popleft()
                self._next_id += 1
                c.call_id, c.sent, c.paused, c.asking, c.asks = self._next_id, time.monotonic(), 0.0, 0, 0
                c.first = c.first or c.sent
                w.inflight[c.call_id] = c
                w.send({"type": c.kind, "call_id": c.call_id, "instance_key": c.key, "digest": digest, **c.body})

    def _start(self, digest: str) -> None:
        path = self.revisions.get(digest)
        try:
            if path is None:
                raise LookupError("unknown harness revision")
            source = Path(path).read_text(encoding="utf-8")
            if revision_digest(source) != digest:
                raise ValueError(f"{path} no longer matches its digest")
            self._workers[digest] = _Worker(digest, path, source, self)
        except (OSError, ValueError, LookupError, subprocess.SubprocessError) as e:
            self._load_errors[digest] = f"load failed: {type(e).__name__}: {e}"

    def _crash(self, w: _Worker, reason: str) -> None:
        if not w.loaded:
            return self._fail_digest(w.digest, f"load failed: {reason}")
        self._workers.pop(w.digest, None)
        for c in w.inflight.values():
            self._finish(c, False, error=reason)
        w.kill()

    def _check_deadlines(self, now: float) -> None:
        for w in list(self._workers.values()):
            if not w.loaded and now > w.load_deadline:
                self._fail_digest(w.digest, f"load failed: timeout after {self.timeout + 10.0:g} s")
                continue
            late = [c for c in w.inflight.values() if not c.asking and c.harness_s(now) > self.timeout]
            if not late:
                continue
            for c in late:
                self._finish(c, False, error=f"timeout: harness {c.kind} exceeded {self.timeout:g} s ({c.label})")
            # Innocent calls of the killed worker go first to its replacement, in their old order.
            others = [c for c in w.inflight.values() if c not in late]
            self._pending.setdefault(w.digest, deque()).extendleft(reversed(others))
            self._workers.pop(w.digest)
            w.kill()

    def _handle(self, what: str, w: _Worker, data: Any, t: float) -> None:
        if self._workers.get(w.digest) is not w:
            return  # a worker we already killed
        if what == "eof":
            return self._crash(w, w.exit_reason())
        if what == "bad":
            return self._crash(w, f"worker protocol error: {data}")
        if what == "msg":
            data, n = data
        if what == "served":
            c, msg = data
            if w.inflight.get(c.call_id) is c:
                w.send(msg)
                c.asking -= 1
                if not c.asking:
                    c.paused += time.monotonic() - c.pause_start
            return
        kind = data.get("type") if isinstance(data, dict) else None
        if kind == "loaded" and data.get("digest") == w.digest and isinstance(data.get("ok"), bool):
            if data["ok"]:
                w.loaded = True
            else:
                self._load_errors[w.digest] = worker_error(f"load failed: {data.get('error')}")
                self._fail_digest(w.digest, self._load_errors[w.digest])
            return
        c = w.inflight.get(data.get("call_id")) if kind in ("ask", "result") else None
        if c is None:
            return self._crash(w, worker_error(f"worker protocol error: unexpected message {str(data)[:200]}"))
        if kind == "ask":
            c.asks += 1
            bad = checks.check_ask(data) or (f"ask of {n} bytes; the limit is {checks.MAX_ASK_BYTES}"
                                             if n > checks.MAX_ASK_BYTES else None) \
                or (f"more than {checks.MAX_ASKS} asks in one call" if c.asks > checks.MAX_ASKS else None)
            if bad:
                return self._crash(w, f"worker protocol error: {bad} ({c.label})")
            if not c.asking:
                c.pause_start = t
            c.asking += 1
            self._serve_pool.submit(self._serve_one, self._serve, w, c, data["ask_id"], data["kind"], data["payload"])
            return
        del w.inflight[c.call_id]
        if data.get("ok") is True:
            bad = checks.check_result(data, c.kind, self.max_state_bytes)
            if bad is None:
                h = data.get("handoff")
                if h is not None and self._secrets:  # none can reach a worker; this keeps one out of results anyway
                    h.update(query=redact(h["query"], self._secrets), evidence=redact(h["evidence"], self._secrets))
                return self._finish(c, True, h, data["state"])
            return self._finish(c, False, error=f"invalid result from worker: {bad}")
        if data.get("ok") is False and type(data.get("error")) is str \
                and set(data) == {"type", "call_id", "ok", "error"}:
            return self._finish(c, False, error=worker_error(data["error"]))
        self._finish(c, False, error="invalid result from worker")

    def _serve_one(self, serve: Serve, w: _Worker, c: _Call, ask_id: int, kind: str, payload: dict) -> None:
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
