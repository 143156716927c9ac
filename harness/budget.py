"""One resource budget per candidate for all of its processes: memory, process count and CPU time.

A harness worker may fork (``subprocess``, ``os.fork``), so per-process rlimits bound nothing in
total: four children each under ``RLIMIT_AS`` hold four times the memory. Where the host lets this
process create cgroups (root, or a delegated subtree) each worker starts inside a group of its own,
created under this process's own group (so whatever already bounds the evaluator bounds it too):

- cgroup v2 with ``memory`` and ``pids`` enabled for children: ``memory.max``, ``memory.swap.max``,
  ``pids.max``; CPU from ``cpu.stat``; ``cgroup.kill`` ends every member at once;
- cgroup v1 (hybrid hosts): the ``memory``, ``pids`` and ``cpuacct`` hierarchies, the same limits.

Where neither is possible ``detect()`` returns None and the sandbox falls back to a worker that may
not start a second process at all (isolation's seccomp ``no_fork``), so its rlimits are the total.
"""

from __future__ import annotations

import functools
import itertools
import os
import signal
import time
from pathlib import Path

_names = itertools.count()


def _mounts() -> list[tuple[str, str, set[str]]]:
    out = []
    with open("/proc/self/mounts") as f:
        for line in f:
            _, where, kind, opts, *_ = line.split()
            if kind in ("cgroup", "cgroup2"):
                out.append((kind, where, set(opts.split(","))))
    return out


def _own_paths() -> dict[str, str]:
    """controller (or "" for v2) -> this process's group path inside that hierarchy."""
    out = {}
    with open("/proc/self/cgroup") as f:
        for line in f:
            _, ctrls, path = line.rstrip("\n").split(":", 2)
            for c in (ctrls.split(",") if ctrls else [""]):
                out[c] = path
    return out


def _writable(d: str) -> bool:
    probe = os.path.join(d, f"adahvla-probe-{os.getpid()}-{next(_names)}")
    try:
        os.mkdir(probe)
    except OSError:
        return False
    os.rmdir(probe)
    return True


@functools.lru_cache(maxsize=1)
def detect() -> dict | None:
    """{"kind": "v2"|"v1", "dirs": {controller: base dir}} where per-candidate groups can be made."""
    try:
        mounts, own = _mounts(), _own_paths()
    except OSError:
        return None
    for kind, where, _ in mounts:
        if kind == "cgroup2":
            base = os.path.join(where, own.get("", "/").lstrip("/"))
            try:
                enabled = set(Path(base, "cgroup.subtree_control").read_text().split())
            except OSError:
                continue
            if {"memory", "pids"} <= enabled and _writable(base):
                return {"kind": "v2", "dirs": {"": base}}
    dirs = {}
    for ctrl in ("memory", "pids", "cpuacct"):
        for kind, where, opts in mounts:
            if kind == "cgroup" and ctrl in opts:
                base = os.path.join(where, own.get(ctrl, "/").lstrip("/"))
                if _writable(base):
                    dirs[ctrl] = base
                break
    return {"kind": "v1", "dirs": dirs} if set(dirs) == {"memory", "pids", "cpuacct"} else None


def _read(path: str) -> str:
    try:
        return Path(path).read_text()
    except OSError:
        return ""


def _field(text: str, key: str) -> int:
    for line in text.splitlines():
        k, _, v = line.partition(" ")
        if k == key:
            return int(v)
    return 0


class Group:
    """The cgroup(s) of one worker; ``procs`` are the files its first process writes its pid to."""

    def __init__(self, memory_bytes: int, pids_max: int, plan: dict | None = None):
        plan = plan or detect()
        if plan is None:
            raise OSError("no cgroup hierarchy is writable here")
        self.kind = plan["kind"]
        name = f"adahvla-{os.getpid()}-{next(_names)}"
        self.dirs = {c: os.path.join(b, name) for c, b in plan["dirs"].items()}
        made = []
        try:
            for d in self.dirs.values():
                os.mkdir(d)
                made.append(d)
            if self.kind == "v2":
                d = self.dirs[""]
                self._write(d, "memory.max", memory_bytes)
                self._write(d, "memory.swap.max", 0, optional=True)
                self._write(d, "pids.max", pids_max)
            else:
                m = self.dirs["memory"]
                self._write(m, "memory.limit_in_bytes", memory_bytes)
                self._write(m, "memory.memsw.limit_in_bytes", memory_bytes, optional=True)  # no swap either
                self._write(self.dirs["pids"], "pids.max", pids_max)
        except OSError:
            for d in made:
                os.rmdir(d)
            raise
        self.procs = [os.path.join(d, "cgroup.procs") for d in self.dirs.values()]

    @staticmethod
    def _write(d: str, name: str, value: int, optional: bool = False) -> None:
        try:
            Path(d, name).write_text(str(value))
        except OSError:
            if not optional:
                raise

    def cpu_s(self) -> float:
        """CPU seconds of every process that was ever in the group (exited ones included)."""
        if self.kind == "v2":
            return _field(_read(os.path.join(self.dirs[""], "cpu.stat")), "usage_usec") / 1e6
        text = _read(os.path.join(self.dirs["cpuacct"], "cpuacct.usage")).strip()
        return int(text) / 1e9 if text else 0.0

    def oom_kills(self) -> int:
        if self.kind == "v2":
            return _field(_read(os.path.join(self.dirs[""], "memory.events")), "oom_kill")
        return _field(_read(os.path.join(self.dirs["memory"], "memory.oom_control")), "oom_kill")

    def pids_refused(self) -> int:
        return _field(_read(os.path.join(self.dirs["" if self.kind == "v2" else "pids"], "pids.events")), "max")

    def members(self) -> list[int]:
        d = self.dirs["" if self.kind == "v2" else "pids"]
        return [int(p) for p in _read(os.path.join(d, "cgroup.procs")).split()]

    def kill(self) -> None:
        """SIGKILL every member (v2: atomically; v1: until the group is empty)."""
        if self.kind == "v2" and os.path.exists(os.path.join(self.dirs[""], "cgroup.kill")):
            self._write(self.dirs[""], "cgroup.kill", 1, optional=True)
        for _ in range(50):  # v1, or a v2 without cgroup.kill: a forking member may add more
            pids = self.members()
            if not pids:
                return
            for p in pids:
                try:
                    os.kill(p, signal.SIGKILL)
                except OSError:
                    pass
            time.sleep(0.01)

    def close(self) -> None:
        self.kill()
        for d in self.dirs.values():
            for _ in range(100):  # rmdir fails while the killed members are still being reaped
                try:
                    os.rmdir(d)
                    break
                except FileNotFoundError:
                    break
                except OSError:
                    time.sleep(0.01)


def join_command(group: Group | None, argv: list[str]) -> list[str]:
    """``argv`` started inside ``group``: a shell writes its own pid into the group, then execs it,
    so the worker's first instruction already runs inside its budget (no window to fork out)."""
    if group is None:
        return argv
    import shlex
    joins = " && ".join(f"echo $$ > {shlex.quote(p)}" for p in group.procs)
    return ["/bin/sh", "-c", f'{joins} && exec "$@"', "sh", *argv]
