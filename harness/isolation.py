"""Where a harness worker runs: inside bubblewrap when it can start, else the weaker fallback.

bwrap gives each worker its own PID, network (loopback only), IPC, UTS and mount namespaces. The
mount namespace's root holds, read-only, only the Python runtime without its site-packages, the
system libraries, numpy and msgpack in a private site dir, and the three harness modules the worker
runs; /tmp is a small private tmpfs; /proc shows the sandbox's own processes; /dev is minimal.

Run as root (CI), bwrap starts without a user namespace (so that the worker's uid is unprivileged on
the host, not root mapped to a name) keeping only CAP_SETUID/CAP_SETGID, and the worker drops, before
it loads any harness, to a uid of its own from a private range: per-user limits (RLIMIT_NPROC) and
signal permissions are then per candidate. Run as another user, bwrap makes a user namespace per
worker (uid 65534 inside, no capabilities, no nested user namespaces). A seccomp filter, compiled
with the host's libseccomp when there is one, refuses namespace, mount, ptrace, keyring, bpf and
io_uring calls. ``sandbox_mode()`` says which of the two isolation levels this process gets.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import errno
import functools
import importlib.util
import itertools
import os
import random
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

HARNESS_DIR = Path(__file__).resolve().parent
SITE = "/sandbox/site"
TMP_BYTES = 64 << 20
WORKER_UID_BASE = 0x60000000  # far above any real account; gid = uid
_uids = itertools.count(random.SystemRandom().randrange(0, 1 << 24))
_warned = False


class WeakSandboxError(ValueError):
    """Untrusted code was about to run without the bwrap sandbox."""


def _bwrap() -> str | None:
    return shutil.which("bwrap") or next((p for p in ("/usr/bin/bwrap", "/bin/bwrap") if os.access(p, os.X_OK)), None)


def worker_python() -> str:
    """The base interpreter (a venv's python is a symlink into it; its site dir is not wanted)."""
    exe = os.path.realpath(sys.executable)
    return exe if exe.startswith(os.path.realpath(sys.base_prefix) + os.sep) else sys.executable


def _packages() -> list[tuple[str, str]]:
    """(host path, sandbox path) of numpy, msgpack and their bundled libraries, read-only."""
    out = []
    for name in ("numpy", "msgpack"):
        spec = importlib.util.find_spec(name)
        if spec is None or not spec.submodule_search_locations:
            raise RuntimeError(f"{name} is not installed as a package")
        pkg = Path(list(spec.submodule_search_locations)[0]).resolve()
        out.append((str(pkg), f"{SITE}/{name}"))
        libs = pkg.parent / f"{name}.libs"  # auditwheel's vendored .so files, found via $ORIGIN/../
        if libs.is_dir():
            out.append((str(libs.resolve()), f"{SITE}/{name}.libs"))
    out += [(str(HARNESS_DIR / f), f"{SITE}/harness/{f}") for f in ("__init__.py", "api.py", "worker.py")]
    return out


@functools.lru_cache(maxsize=1)
def _plan() -> tuple[list[str], list[str]]:
    """The filesystem half of the bwrap command line (cached: it is the same for every worker)."""
    prefix = os.path.realpath(sys.base_prefix)
    binds, hide = [], []
    for d in ("/usr/lib", "/usr/lib64", "/usr/lib32"):
        if os.path.isdir(d) and not os.path.islink(d):
            binds.append((d, d))
    links = []
    for d in ("/lib", "/lib64", "/lib32"):
        if os.path.islink(d):
            links.append((os.readlink(d), d))
        elif os.path.isdir(d):
            binds.append((d, d))
    if prefix != "/usr":
        binds.append((prefix, prefix))
    exe = worker_python()
    if not any(exe.startswith(b + os.sep) for b, _ in binds):
        binds.append((exe, exe))
    base = sysconfig.get_paths(vars={"base": sys.base_prefix, "platbase": sys.base_exec_prefix})
    for paths in (sysconfig.get_paths(), base):  # site-packages (jax, openai, ...): a venv's and its base's
        for key in ("purelib", "platlib"):
            p = os.path.realpath(paths[key])
            if any(p.startswith(b + os.sep) for b, _ in binds) and os.path.isdir(p) and p not in hide:
                hide.append(p)
    binds += _packages()
    argv, dirs = [], set()
    for _, dst in binds:  # bwrap creates missing parents 0700: unreadable to the worker's uid
        parts = Path(dst).parent.parts
        for i in range(2, len(parts) + 1):
            d = str(Path(*parts[:i]))
            if d not in dirs and not any(d == b or d.startswith(b + os.sep) for _, b in binds if b != dst):
                dirs.add(d)
                argv += ["--perms", "0755", "--dir", d]
    for src, dst in binds:
        argv += ["--ro-bind", src, dst]
    for f in _privileged_files([b for b, _ in binds], skip=hide):  # setuid/setgid programs: /dev/null on them
        argv += ["--ro-bind", "/dev/null", f]
    for p in hide:  # an empty, read-only, size-capped tmpfs over it
        argv += ["--size", "4096", "--tmpfs", p, "--remount-ro", p]
    for target, link in links:
        argv += ["--symlink", target, link]
    argv += ["--proc", "/proc", "--dev", "/dev", "--perms", "1777", "--size", str(TMP_BYTES), "--tmpfs", "/tmp",
             "--chdir", "/tmp", "--remount-ro", "/"]
    return argv, [str(p) for p in hide]


def _privileged_files(roots: list[str], skip: list[str] = ()) -> list[str]:
    """setuid/setgid files under the bound folders (the worker could not gain privileges through
    them anyway, with no_new_privs, but need not see them either). Folders in ``skip`` are not
    walked: an empty tmpfs covers them in the sandbox (site-packages: half of the files scanned,
    seconds of every evaluator process's start on a busy host)."""
    dirs = [r for r in roots if os.path.isdir(r)]
    if not dirs or shutil.which("find") is None:
        return []
    prune = []
    for d in skip:  # -path takes a glob: its special characters quoted
        prune += ["-o" if prune else "(", "-path", "".join("\\" + c if c in "*?[]\\" else c for c in d)]
    prune += [")", "-prune", "-o"] if prune else []
    try:
        r = subprocess.run(["find", *dirs, "-xdev", *prune, "(", "-perm", "-4000", "-o", "-perm", "-2000", ")",
                            "-type", "f", "-print"], capture_output=True, text=True, timeout=60)
    except (OSError, subprocess.SubprocessError):
        return []
    return sorted(set(r.stdout.split("\n")) - {""})


# -- seccomp: a deny list on top of what the unprivileged uid already cannot do ---------------------

_DENY = ("unshare", "setns", "mount", "umount2", "pivot_root", "chroot", "ptrace", "process_vm_readv",
         "process_vm_writev", "keyctl", "add_key", "request_key", "bpf", "perf_event_open", "userfaultfd",
         "kexec_load", "kexec_file_load", "init_module", "finit_module", "delete_module", "open_by_handle_at",
         "name_to_handle_at", "fsopen", "fsmount", "fsconfig", "fspick", "move_mount", "open_tree",
         "mount_setattr", "io_uring_setup", "io_uring_enter", "io_uring_register", "pidfd_getfd", "swapon",
         "swapoff", "reboot", "syslog", "acct", "quotactl", "iopl", "ioperm", "vhangup")
_CLONE_NEW = (0x00020000, 0x02000000, 0x04000000, 0x08000000, 0x10000000, 0x20000000, 0x40000000, 0x00000080)
_TIOCSTI = 0x5412
_CLONE_THREAD = 0x00010000


class _ArgCmp(ctypes.Structure):
    _fields_ = [("arg", ctypes.c_uint), ("op", ctypes.c_int), ("a", ctypes.c_uint64), ("b", ctypes.c_uint64)]


@functools.lru_cache(maxsize=2)
def seccomp_program(no_fork: bool = False) -> bytes | None:
    """The compiled BPF filter for ``bwrap --seccomp``, or None without libseccomp. ``no_fork``
    also refuses every new process (threads stay allowed): the budget where no cgroup can be made."""
    name = ctypes.util.find_library("seccomp")
    if name is None:
        return None
    try:
        lib = ctypes.CDLL(name)
        lib.seccomp_init.restype = ctypes.c_void_p
        lib.seccomp_init.argtypes = [ctypes.c_uint32]
        lib.seccomp_rule_add_array.argtypes = [ctypes.c_void_p, ctypes.c_uint32, ctypes.c_int, ctypes.c_uint,
                                               ctypes.POINTER(_ArgCmp)]
        lib.seccomp_syscall_resolve_name.argtypes = [ctypes.c_char_p]
        lib.seccomp_export_bpf.argtypes = [ctypes.c_void_p, ctypes.c_int]
        lib.seccomp_release.argtypes = [ctypes.c_void_p]
    except (OSError, AttributeError):
        return None
    eperm, enosys = 0x00050000 | errno.EPERM, 0x00050000 | errno.ENOSYS
    ctx = lib.seccomp_init(0x7FFF0000)  # allow by default
    if not ctx:
        return None
    try:
        def rule(action, call, *cmps):
            nr = lib.seccomp_syscall_resolve_name(call.encode())
            if nr < 0:
                return  # not a syscall on this architecture
            arr = (_ArgCmp * max(1, len(cmps)))(*cmps)
            if lib.seccomp_rule_add_array(ctx, action, nr, len(cmps), arr) != 0:
                raise OSError(f"seccomp rule for {call}")

        for call in _DENY:
            rule(eperm, call)
        for flag in _CLONE_NEW:  # new namespaces (threads and plain forks stay allowed)
            rule(eperm, "clone", _ArgCmp(0, 7, flag, flag))
        if no_fork:
            rule(eperm, "fork")
            rule(eperm, "vfork")
            rule(eperm, "clone", _ArgCmp(0, 7, _CLONE_THREAD, 0))  # (flags & CLONE_THREAD) == 0
        rule(enosys, "clone3")  # its flags sit in memory BPF cannot read; glibc falls back to clone
        rule(eperm, "ioctl", _ArgCmp(1, 4, _TIOCSTI, 0))
        fd = os.memfd_create("seccomp")
        try:
            if lib.seccomp_export_bpf(ctx, fd) != 0:
                return None
            os.lseek(fd, 0, os.SEEK_SET)
            return os.read(fd, 1 << 20)
        finally:
            os.close(fd)
    except OSError:
        return None
    finally:
        lib.seccomp_release(ctx)


# -- the command line ------------------------------------------------------------------------------

class Launch:
    """One worker's bwrap command: argv, the fds it reads, and what the worker must do itself."""

    def __init__(self, worker_args: list[str], no_fork: bool = False):
        bwrap = _bwrap()
        if bwrap is None:
            raise FileNotFoundError("bwrap is not installed")
        fs, _ = _plan()
        self.fds: list[int] = []
        # --as-pid-1: the worker is the namespace's init (no bwrap process inside, so its command
        # line with the host's paths is not in /proc/1/cmdline; when the worker dies, all inside do)
        argv = [bwrap, "--unshare-pid", "--as-pid-1", "--unshare-net", "--unshare-ipc", "--unshare-uts", "--unshare-cgroup-try",
                "--die-with-parent", "--new-session", "--clearenv", "--setenv", "PYTHONPATH", SITE,
                "--setenv", "HOME", "/tmp", "--setenv", "LANG", "C.UTF-8", "--setenv", "PATH", "/usr/bin:/bin",
                "--setenv", "PYTHONDONTWRITEBYTECODE", "1", "--setenv", "PYTHONHASHSEED", "0"]
        drop: list[str] = []
        if os.geteuid() == 0:
            uid = WORKER_UID_BASE + next(_uids) % (1 << 24)
            # SETPCAP only so that the worker can empty its bounding set before it drops to the uid
            argv += ["--cap-drop", "ALL", "--cap-add", "CAP_SETUID", "--cap-add", "CAP_SETGID",
                     "--cap-add", "CAP_SETPCAP"]
            drop = ["--drop-uid", str(uid)]
        else:
            argv += ["--unshare-user", "--disable-userns", "--uid", "65534", "--gid", "65534"]
        program = seccomp_program(no_fork)
        if program is None and no_fork:
            raise RuntimeError("no cgroup budget can be made here and libseccomp is missing: "
                               "nothing would bound a worker's processes in total")
        if program is not None:
            fd = os.memfd_create("seccomp")
            os.write(fd, program)
            os.lseek(fd, 0, os.SEEK_SET)
            self.fds.append(fd)
            argv += ["--seccomp", str(fd)]
        self.argv = argv + fs + [worker_python(), "-s", "-m", "harness.worker", "--sandboxed", *drop, *worker_args]

    def close_fds(self) -> None:
        for fd in self.fds:
            os.close(fd)
        self.fds.clear()


@functools.lru_cache(maxsize=1)
def _probe() -> str | None:
    """None if a bwrap worker starts here; else why not (one line)."""
    try:
        launch = Launch(["--probe"])
    except (OSError, RuntimeError) as e:
        return str(e)
    try:
        r = subprocess.run(launch.argv, pass_fds=launch.fds, stdin=subprocess.DEVNULL, capture_output=True,
                           timeout=60, env={"PATH": os.defpath}, start_new_session=True)
    except (OSError, subprocess.SubprocessError) as e:
        return f"{type(e).__name__}: {e}"
    finally:
        launch.close_fds()
    if r.returncode != 0 or r.stdout.strip() != b"sandboxed":
        tail = (r.stderr or r.stdout).decode("utf-8", "replace").strip().splitlines()[-1:] or [f"exit {r.returncode}"]
        return tail[0][:300]
    return None


def sandbox_mode() -> str:
    """"bwrap" when harness workers run inside bubblewrap here, "weak" for the fallback."""
    return "weak" if _probe() else "bwrap"


def sandbox_info() -> dict:
    """What results.json should record about the isolation the harness code ran under."""
    why = _probe()
    info = {"mode": "weak" if why else "bwrap", "bwrap": _bwrap()}
    if why:
        info["reason"] = why
    else:
        info.update(seccomp=seccomp_program() is not None,
                    uid="per-worker" if os.geteuid() == 0 else "65534 in a user namespace",
                    namespaces=["pid", "net", "ipc", "uts", "mount"] + ([] if os.geteuid() == 0 else ["user"]))
    from harness.budget import detect
    plan = detect()
    info["budget"] = f"cgroup {plan['kind']} per candidate" if plan else "no second process (seccomp)"
    return info


def resolve(sandbox: str) -> str:
    """The mode a pool asked for as "auto" | "bwrap" | "weak" gets; one warning line on a fallback."""
    global _warned
    if sandbox not in ("auto", "bwrap", "weak"):
        raise ValueError(f"sandbox must be 'auto', 'bwrap' or 'weak', got {sandbox!r}")
    if sandbox == "weak":
        return "weak"
    why = _probe()
    if why is None:
        return "bwrap"
    if sandbox == "bwrap":
        raise WeakSandboxError(f"the bwrap sandbox cannot start here ({why}); install bubblewrap "
                               "(apt-get install -y bubblewrap)")
    if not _warned:
        _warned = True
        print(f"warning: harness workers run with weak isolation (bwrap unavailable: {why}); "
              "install bubblewrap to sandbox them", file=sys.stderr, flush=True)
    return "weak"


def require_strong_sandbox(allow_weak: bool = False) -> str:
    """Refuse to run code nobody reviewed without bwrap, unless the user accepted that."""
    why = _probe()
    if why is not None and not allow_weak:
        raise WeakSandboxError(f"--agents llm runs unreviewed harness code, and the bwrap sandbox cannot start "
                               f"here ({why}); install bubblewrap, or pass --allow-weak-sandbox to accept "
                               "the weaker isolation")
    return "weak" if why else "bwrap"
