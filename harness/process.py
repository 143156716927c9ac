"""One harness worker process as the parent sees it: started (in bwrap and its budget), framed I/O
on threads, its stderr read into a capped buffer, killed with everything it started.

The worker's fds 1 and 2 are one pipe that a thread here reads: the first ``log_bytes`` are kept
(for crash reports), then the pipe is closed, so further writes fail in the worker (EPIPE) instead
of filling a host file or this process's memory. Frames from the worker are read only up to the
size its protocol state allows (``max_frame``, set by the pool before each message it expects).
"""

from __future__ import annotations

import os
import pickle
import queue
import signal
import subprocess
import tempfile
import threading
import time
from pathlib import Path

import msgpack

from harness import checks
from harness.budget import Group, detect, join_command
from harness.checks import worker_error
from harness.isolation import Launch

PROJECT_ROOT = Path(__file__).resolve().parent.parent


class WorkerProcess:
    def __init__(self, digest: str, path: str, source: str, pool, events: queue.Queue):
        self.digest, self.events = digest, events
        self.max_frame = checks.MAX_LOADED_BYTES
        self.sandboxed = pool.sandbox == "bwrap"
        self.log, self.log_cap = bytearray(), pool.log_bytes
        args = ["--memory-mb", str(pool.memory_mb), "--concurrency", str(pool.concurrency),
                "--cpu-s", str(pool.cpu_s), "--log-bytes", str(pool.log_bytes)]
        # one group per worker: every process it starts shares its memory, pids and CPU budget
        self.group = Group(pool.memory_mb << 20, pool.concurrency + 24) if detect() is not None else None
        self.tmp = None if self.sandboxed else tempfile.mkdtemp(prefix="harness_")  # the weak mode's cwd
        launch = None
        try:
            if self.sandboxed:
                launch = Launch(args, no_fork=self.group is None)  # bwrap sets the whole environment itself
                argv, env, fds, cwd = launch.argv, {"PATH": os.defpath}, launch.fds, "/"
            else:
                argv, fds, cwd = [pool.python, "-m", "harness.worker", *args], (), self.tmp
                env = {"PATH": os.environ.get("PATH", os.defpath), "PYTHONPATH": str(PROJECT_ROOT), "LANG": "C.UTF-8",
                       "HOME": self.tmp, "PYTHONDONTWRITEBYTECODE": "1", "PYTHONHASHSEED": "0"}
            self.proc = subprocess.Popen(join_command(self.group, argv), stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                         stderr=subprocess.PIPE, cwd=cwd, env=env, start_new_session=True,
                                         close_fds=True, pass_fds=fds)
        except BaseException:
            self._cleanup()
            raise
        finally:
            if launch is not None:
                launch.close_fds()
        self._out: queue.Queue = queue.Queue()
        # A writer thread so a child that stops reading can block only itself, never the event loop.
        threading.Thread(target=self._write, daemon=True).start()
        threading.Thread(target=self._read, daemon=True).start()
        threading.Thread(target=self._read_log, daemon=True).start()
        self.send({"type": "load", "digest": digest, "path": path, "source": source})

    def send(self, msg: dict) -> None:
        data = pickle.dumps(msg, protocol=pickle.HIGHEST_PROTOCOL)
        self._out.put((len(data).to_bytes(4, "big"), data))  # no copy of a frame that holds every state

    def _write(self) -> None:
        try:
            while (item := self._out.get()) is not None:
                for part in item:
                    self.proc.stdin.write(part)
                self.proc.stdin.flush()
                del item, part  # not held while waiting for the next message
        except (OSError, ValueError):
            pass  # the reader reports the death

    def _read(self) -> None:
        f = self.proc.stdout
        try:
            while len(head := f.read(4)) == 4:
                n = int.from_bytes(head, "big")
                if n > self.max_frame:
                    return self.events.put(("bad", self, f"frame of {n} bytes (at most {self.max_frame} now)",
                                            time.monotonic()))
                body = f.read(n)
                if len(body) < n:
                    break
                try:
                    msg = msgpack.unpackb(body, raw=False, strict_map_key=False)
                except Exception as e:
                    return self.events.put(("bad", self, f"undecodable frame ({e})", time.monotonic()))
                del body  # a reply frame holds every state: not kept while the next one is read
                self.events.put(("msg", self, (msg, n), time.monotonic()))
                del msg
        except (OSError, ValueError):
            pass
        self.events.put(("eof", self, None, time.monotonic()))

    def _read_log(self) -> None:
        f = self.proc.stderr
        try:
            while len(self.log) < self.log_cap and (chunk := f.read1(1 << 16)):
                self.log += chunk[:self.log_cap - len(self.log)]
        except (OSError, ValueError):
            pass
        try:
            f.close()  # over the cap: the worker's next write fails instead of blocking
        except OSError:
            pass

    def cpu_s(self) -> float | None:
        """CPU seconds of all its processes so far (None: no group; the fallback forbids children and
        RLIMIT_CPU bounds the one process)."""
        return self.group.cpu_s() if self.group is not None else None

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
        if self.group is not None and self.group.oom_kills():
            what += f", out of its memory budget ({self.memory_note()})"
        time.sleep(0.05)  # let the log thread take the last lines
        tail = bytes(self.log[-400:]).decode("utf-8", "replace").strip().splitlines()[-3:]
        return worker_error(f"worker crashed: {what}" + (" | " + " | ".join(tail) if tail else ""))

    def memory_note(self) -> str:
        return "cgroup OOM kill of one of its processes"

    def kill(self) -> None:
        self._out.put(None)
        try:
            os.killpg(self.proc.pid, signal.SIGKILL)  # its own session: takes any stray children too
        except OSError:
            pass
        if self.group is not None:
            self.group.kill()  # and whatever left the session: nothing of it outlives the worker
        self.proc.wait()
        for f in (self.proc.stdin, self.proc.stdout, self.proc.stderr):
            try:
                f.close()
            except OSError:
                pass
        self._cleanup()

    def _cleanup(self) -> None:
        if self.group is not None:
            self.group.close()
            self.group = None
        if self.tmp is not None:
            import shutil
            shutil.rmtree(self.tmp, ignore_errors=True)
            self.tmp = None
