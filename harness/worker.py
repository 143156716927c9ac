"""Sandboxed child process that runs one harness revision: ``python -m harness.worker``.

The parent (harness.sandbox) starts it inside bubblewrap (harness.isolation: ``--sandboxed``), or, where
bwrap cannot start, in a fresh temp dir with a stripped environment. Frames on stdin/stdout are a
4-byte big-endian length plus a payload: parent -> child is pickle (the child trusts its parent),
child -> parent is msgpack only, so the parent never unpickles anything a harness could have shaped,
and re-checks every field (harness.checks). Before any harness code loads, the worker drops to its
unprivileged uid (``--drop-uid``, when bwrap ran as root), makes sure it holds no capability, and sets
rlimits on processes, CPU time, file size, address space and open files; the audit hook is a last,
bypassable line. What contains a revision is the sandbox and the parent's time limit.
"""

from __future__ import annotations

import argparse
import itertools
import linecache
import os
import pickle
import sys
import threading
import time
import traceback
import types
from concurrent.futures import ThreadPoolExecutor

MAX_FRAME = 64 << 20
CLONE_NEWNET, CLONE_NEWUSER = 0x40000000, 0x10000000
_BLOCKED = {
    "subprocess.Popen", "os.system", "os.exec", "os.posix_spawn", "os.spawn", "os.fork", "os.forkpty",
    "os.kill", "os.killpg", "signal.pthread_kill", "ctypes.dlopen", "pty.spawn",
}

_send_lock = threading.Lock()
_proto_out = None  # the real stdout, kept private so harness prints cannot corrupt the protocol
_asks: dict[int, list] = {}  # ask_id -> [Event, reply message]
_ask_ids = itertools.count(1)
_modules: dict[str, types.ModuleType] = {}
_paths: dict[str, str] = {}


def _send_bytes(data: bytes) -> None:
    with _send_lock:
        _proto_out.write(len(data).to_bytes(4, "big") + data)
        _proto_out.flush()


def _pack(msg: dict) -> bytes:
    import msgpack
    return msgpack.packb(msg, use_bin_type=True)


def _describe(exc: BaseException, path: str | None) -> str:
    """``Type: message`` plus the traceback lines inside the harness file (the rest is our plumbing)."""
    frames = [f for f in traceback.extract_tb(exc.__traceback__) if f.filename == path][-4:]
    lines = [f"{type(exc).__name__}: {exc}"]
    lines += [f'  File "{f.filename}", line {f.lineno}, in {f.name}: {(f.line or "").strip()}' for f in frames]
    return "\n".join(lines)[:4000]


class _Reasoner:
    """What a harness sees as ``reasoner``: each ask is a round trip to the parent's serve()."""

    def __init__(self, call_id: int):
        self._call_id = call_id

    def ask(self, kind: str, **payload):
        from harness.api import ReasonerError
        if not isinstance(kind, str):
            raise TypeError(f"reasoner kind must be str, got {type(kind).__name__}")
        ask_id = next(_ask_ids)
        msg = {"type": "ask", "call_id": self._call_id, "ask_id": ask_id, "kind": kind, "payload": payload}
        try:
            data = _pack(msg)
        except (TypeError, ValueError, OverflowError) as e:
            raise TypeError(f"reasoner payload is not msgpack-serialisable: {e}") from None
        if len(data) > MAX_FRAME:
            raise TypeError("reasoner payload is too large")
        slot = [threading.Event(), None]
        _asks[ask_id] = slot
        try:
            _send_bytes(data)
            slot[0].wait()
        finally:
            _asks.pop(ask_id, None)
        reply = slot[1]
        if reply.get("ok"):
            return reply["reply"]
        raise ReasonerError(str(reply.get("error", "reasoner failed")))

    def __reduce__(self):
        # A proxy restored from state would point at a finished call and block forever.
        raise TypeError("the reasoner proxy cannot be stored in harness state")


def _load(msg: dict) -> dict:
    digest, path, source = msg["digest"], msg["path"], msg["source"]
    name = f"harness_rev_{digest[:12]}"
    try:
        code = compile(source, path, "exec", dont_inherit=True)
        module = types.ModuleType(name)
        module.__file__ = path
        sys.modules[name] = module  # pickle and dataclasses look classes up by module name
        linecache.cache[path] = (len(source), None, source.splitlines(True), path)
        exec(code, module.__dict__)
        from harness.api import API_VERSION
        version = getattr(module, "API_VERSION", None)
        if version != API_VERSION:
            raise ImportError(f"API_VERSION is {version!r}, this runtime speaks {API_VERSION}")
        for fn in ("reset", "step"):
            if not callable(getattr(module, fn, None)):
                raise ImportError(f"the revision defines no callable {fn}()")
    except BaseException as e:  # noqa: BLE001 - SystemExit from module code is a load error too
        sys.modules.pop(name, None)
        return {"type": "loaded", "digest": digest, "ok": False, "error": _describe(e, path)}
    _modules[digest], _paths[digest] = module, path
    return {"type": "loaded", "digest": digest, "ok": True}


def _call(digest: str, kind: str, call: dict) -> dict:
    """One reset/step of a batch: its result entry (ok with state [and handoff], or the error)."""
    from harness import api
    call_id = call["call_id"]
    path = _paths.get(digest)
    try:
        module = _modules[digest]
        reasoner = _Reasoner(call_id)
        out = {}
        if kind == "reset":
            state = module.reset(call["task"], reasoner)
        else:
            handoff = api.check_handoff(module.step(pickle.loads(call["state"]), call["obs"], reasoner))
            state, out["handoff"] = handoff.state, api.handoff_record(handoff)
        try:
            out["state"] = pickle.dumps(state)
        except Exception as e:
            raise TypeError(f"harness state is not picklable: {type(e).__name__}: {e}") from e
        if len(out["state"]) > MAX_FRAME:
            raise MemoryError(f"harness state is {len(out['state'])} bytes; the limit is {MAX_FRAME}")
        return {"call_id": call_id, "ok": True, **out}
    except BaseException as e:  # noqa: BLE001 - whatever the harness raises fails only this call
        return {"call_id": call_id, "ok": False, "error": _describe(e, path)}


class _Batch:
    """All of this worker's calls at one boundary: run on the pool, answered in one "results"
    message (or, when the parent asks with "flush", what is done so far and what is still running)."""

    def __init__(self, msg: dict, pool: ThreadPoolExecutor):
        self.id, self.lock = msg["batch_id"], threading.Lock()
        self.todo = {c["call_id"]: c for c in msg["calls"]}  # not started
        self.running: dict[int, float] = {}  # call_id -> start (monotonic)
        self.done: list[dict] = []
        self.left = len(self.todo)
        for c in msg["calls"]:
            pool.submit(self._run, msg["digest"], msg["kind"], c)

    def _run(self, digest: str, kind: str, call: dict) -> None:
        with self.lock:
            if self.todo.pop(call["call_id"], None) is None:
                return
            self.running[call["call_id"]] = time.monotonic()
        entry = _call(digest, kind, call)
        with self.lock:
            self.running.pop(call["call_id"], None)
            self.done.append(entry)
            self.left -= 1
            if self.left == 0:
                self._send()

    def _send(self) -> None:
        now = time.monotonic()
        msg = {"type": "results", "batch_id": self.id, "results": self.done,
               "running": [[k, now - t] for k, t in self.running.items()], "pending": list(self.todo)}
        self.done = []
        _send_bytes(_pack(msg))

    def flush(self) -> None:
        with self.lock:
            if self.left:
                self._send()


def _audit(event: str, args) -> None:
    if event in _BLOCKED or event.startswith("socket."):
        raise PermissionError(f"sandbox: {event} is not allowed in a harness worker")


def _drop_network() -> None:
    try:
        import ctypes
        libc = ctypes.CDLL(None, use_errno=True)
        if libc.unshare(CLONE_NEWNET) != 0:
            libc.unshare(CLONE_NEWUSER | CLONE_NEWNET)  # unprivileged fallback; must be single-threaded
    except Exception:
        pass
    # Forget ctypes so a harness re-importing it hits the dlopen audit event.
    for name in [m for m in sys.modules if m == "ctypes" or m.startswith(("ctypes.", "_ctypes"))]:
        del sys.modules[name]


def _limit(which: int, value: int, grace: int = 0) -> None:
    import resource
    try:
        soft, hard = resource.getrlimit(which)
        value = value if hard == resource.RLIM_INFINITY else min(value, hard)
        resource.setrlimit(which, (value, value + grace if hard == resource.RLIM_INFINITY else min(value + grace, hard)))
    except (ValueError, OSError):
        pass


PR_CAPBSET_DROP, PR_SET_NO_NEW_PRIVS = 24, 38


def _drop_privileges(uid: int | None) -> None:
    """Empty the capability bounding set, forbid privilege gain (setuid binaries then run as the
    caller), become ``uid`` (if given) and verify that no capability is left; exit 70 if one is."""
    import ctypes
    libc = ctypes.CDLL(None, use_errno=True)
    if uid is not None:  # bwrap kept CAP_SETPCAP for this: the bounding set needs it to shrink
        last = int(open("/proc/sys/kernel/cap_last_cap").read())
        for cap in range(last + 1):
            libc.prctl(PR_CAPBSET_DROP, cap, 0, 0, 0)
    libc.prctl(PR_SET_NO_NEW_PRIVS, 1, 0, 0, 0)
    if uid is not None:
        os.setgroups([])
        os.setresgid(uid, uid, uid)
        os.setresuid(uid, uid, uid)  # clears the permitted and effective sets
        header = (ctypes.c_uint32 * 2)(0x20080522, 0)  # _LINUX_CAPABILITY_VERSION_3, this process
        if libc.capset(header, (ctypes.c_uint32 * 6)()) != 0:  # and the inheritable one
            print(f"sandbox: capset failed (errno {ctypes.get_errno()})", file=sys.stderr)
            os._exit(70)
    with open("/proc/self/status") as f:
        caps = {k: int(v, 16) for k, v in (line.split(":", 1) for line in f)
                if k in ("CapPrm", "CapEff", "CapAmb") or (uid is not None and k in ("CapBnd", "CapInh"))}
        f.seek(0)
        nnp = next((line.split()[1] for line in f if line.startswith("NoNewPrivs:")), "1")
    if any(caps.values()) or nnp != "1" or os.geteuid() == 0 or (uid is not None and os.getuid() != uid):
        print(f"sandbox: privileges remain after the drop (uid {os.getuid()}, {caps})", file=sys.stderr)
        os._exit(70)


def main() -> None:
    global _proto_out
    parser = argparse.ArgumentParser()
    parser.add_argument("--memory-mb", type=int, default=int(os.environ.get("HARNESS_MEMORY_MB", "2048")))
    parser.add_argument("--concurrency", type=int, default=1)
    parser.add_argument("--cpu-s", type=int, default=3600, help="CPU seconds for the worker's whole life")
    parser.add_argument("--log-bytes", type=int, default=8 << 20, help="largest file it may write (its log)")
    parser.add_argument("--sandboxed", action="store_true", help="inside bwrap: namespaces are already there")
    parser.add_argument("--drop-uid", type=int, default=None)
    parser.add_argument("--probe", action="store_true", help="check the sandbox, print 'sandboxed', exit")
    args = parser.parse_args()
    if args.sandboxed:
        _drop_privileges(args.drop_uid)
        os.environ.pop("PWD", None)  # bwrap's, after --chdir; the environment is otherwise the weak mode's

    # Keep BLAS from reserving per-core arenas before RLIMIT_AS; then restore the stripped env.
    blas = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
    os.environ.update({k: "1" for k in blas})
    import msgpack  # noqa: F401 - imported before limits and the audit hook
    import numpy  # noqa: F401
    import harness.api  # noqa: F401
    for k in blas:
        os.environ.pop(k, None)
    if args.probe:
        print("sandboxed" if args.sandboxed else "weak", flush=True)
        os._exit(0)

    proto_in = os.fdopen(os.dup(0), "rb")
    _proto_out = os.fdopen(os.dup(1), "wb")
    devnull = os.open(os.devnull, os.O_RDONLY)
    os.dup2(devnull, 0)
    os.dup2(2, 1)  # harness print() and C-level writes to fd 1 land in the log, not the protocol
    os.close(devnull)
    sys.stdout = sys.stderr

    import resource
    import signal
    if not args.sandboxed:
        _drop_network()
    _limit(resource.RLIMIT_AS, args.memory_mb << 20)
    _limit(resource.RLIMIT_NOFILE, 64)
    _limit(resource.RLIMIT_CORE, 0)
    _limit(resource.RLIMIT_FSIZE, max(args.log_bytes, 64 << 20))  # its files: /tmp (a capped tmpfs) only
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the cap fails (EFBIG) instead of killing
    _limit(resource.RLIMIT_CPU, args.cpu_s, grace=1)  # SIGXCPU names the cause; SIGKILL a second later
    if args.sandboxed:  # the uid (or user namespace) is this worker's alone, so the count is its own
        # Threads count too: the pool's, the main loop's and a few for the harness's own use.
        _limit(resource.RLIMIT_NPROC, args.concurrency + 16)
    pool = ThreadPoolExecutor(max_workers=max(1, args.concurrency))
    sys.addaudithook(_audit)

    batch = None
    while True:
        head = proto_in.read(4)
        if len(head) < 4:
            break
        body = proto_in.read(int.from_bytes(head, "big"))
        msg = pickle.loads(body)
        kind = msg.get("type")
        if kind == "load":
            _send_bytes(_pack(_load(msg)))
        elif kind == "batch":
            batch = _Batch(msg, pool)
        elif kind == "flush":
            if batch is not None and batch.id == msg.get("batch_id"):
                batch.flush()
        elif kind == "reply":
            slot = _asks.get(msg.get("ask_id"))
            if slot is not None:
                slot[1] = msg
                slot[0].set()
    os._exit(0)  # parent hung up: don't wait for harness threads that may never return


if __name__ == "__main__":
    main()
