"""A C-engine batch split over local processes: the whole rollout pipeline on every core.

On the C engine a batch's physics and camera rays run over threads, but each executor tick's JAX
call, the per-step Python around the engine and the harness round trips run on one core. So a
large batch is split into shares, one per process: the calling process rolls out the first share,
spawned worker processes (started once, reused by every later batch) the others, each with its
own harness workers and one engine thread per core it stands for. Each share is padded to a
multiple of 64 (engine.padding) and the outcomes come back in the items' order. The results are
those of one process, instance by instance: on navigation (the navila-lh test split; the fake
world in tests/adahvla_jax/test_local_pool.py) and on the table top since its executor runs on 64
rows at a time (256 arena-lh-l1 and 256 arena-lh-l2 adaptation rollouts; before, its outcomes
depended on the row count of the executor's program, and splitting changed that). By default
(``--local-processes 0``) only a world that declares ``split_exact`` (navigation) is split;
``--local-processes N`` forces it. The table top does not declare it: its physics already threads,
and 128 of its rollouts took 46 s split against 43 s in one process.

Not split: MJX batches (one device program), batches under two shares of MIN_SHARE items, and
batches whose reasoner logs LLM calls (a remote endpoint's client stays in one process).
"""

from __future__ import annotations

import multiprocessing as mp
import os
import pickle
import queue
import signal
import sys
import threading
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool

MIN_SHARE = 8  # items: smaller shares cost more in start-up than they save
MAX_PROCESSES = 8

_pool: ProcessPoolExecutor | None = None
_pool_size = 0
_progress: mp.Queue | None = None
_worker_progress = None  # in a worker: the queue its shares report boundaries to
_batches = 0  # split batches so far: tags their progress lines


def cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def shares(backend: str, n_items: int, requested: int, offline: bool) -> int:
    """How many processes a batch is split over: ``requested`` (0: one per core, at most
    MAX_PROCESSES), fewer where a share would hold under MIN_SHARE items; 1 where it is not split."""
    if backend != "mujoco" or not offline:
        return 1
    want = requested or min(cores(), MAX_PROCESSES)
    return max(1, min(want, n_items // MIN_SHARE))


def _init(progress: mp.Queue, cache_dir: str) -> None:
    global _worker_progress
    _worker_progress = progress
    threading.Thread(target=_exit_with_parent, args=(os.getppid(),), daemon=True).start()
    from envs_mjx.jax_setup import compilation_cache
    compilation_cache(cache_dir or None)


def _exit_with_parent(parent: int) -> None:
    """In a worker: leave when the process that started it has gone (killed, say), instead of
    rolling out the rest of a share that nobody will read."""
    import time
    while os.getppid() == parent:
        time.sleep(0.5)
    os._exit(1)


def _run_share(blob: bytes):
    """In a worker: one share of a batch (pickled by the caller); its outcomes."""
    from adahvla_jax.engine import run_batch
    from adahvla_jax.evidence import EvidenceLog
    from adahvla_jax.worlds import register_world
    token, world, items, suite, env_config, executor, revisions, reasoner, rollout, dirs = pickle.loads(blob)
    register_world(world)  # a world registered at run time in the caller (module:attr or a test's)
    evidence = EvidenceLog(dirs, items, getattr(rollout, "evidence", "frames")) if dirs else None
    return run_batch(items, suite, env_config, executor, revisions, reasoner, rollout, evidence,
                     lambda R, n: _worker_progress.put((token, R, n)))


def _warm() -> None:
    """In a worker at its start: import what its shares need (JAX, MuJoCo, the engine, the worlds)."""
    import adahvla_jax.engine, adahvla_jax.evidence, adahvla_jax.worlds  # noqa: E401, F401


def prestart(n: int) -> None:
    """Start the n - 1 local processes of batches that will be split n ways, and their imports,
    now, while the caller builds its run: the first split batch then does not wait for them."""
    if n > 1:
        pool, _ = _get_pool(n - 1)
        for _ in range(n - 1):
            _submit(pool, _warm)


def _submit(pool: ProcessPoolExecutor, fn, *args):
    """pool.submit, where a process it starts has SIGINT blocked from its first instruction: Ctrl-C
    is the calling run's to handle (it shuts the pool down), and a worker still importing would
    print a traceback of its own. The signal mask is per thread and survives exec."""
    if not hasattr(signal, "pthread_sigmask"):
        return pool.submit(fn, *args)
    old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        return pool.submit(fn, *args)
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def _get_pool(n: int) -> tuple[ProcessPoolExecutor, mp.Queue]:
    global _pool, _pool_size, _progress
    if _pool is None or _pool_size < n:
        if _pool is not None:
            _pool.shutdown(wait=True)
        import jax
        ctx = mp.get_context("spawn")  # never fork a process that runs JAX's threads
        _progress = ctx.Queue()
        _pool = ProcessPoolExecutor(n, mp_context=ctx, initializer=_init,
                                    initargs=(_progress, jax.config.jax_compilation_cache_dir or ""))
        _pool_size = n
    return _pool, _progress


def shutdown() -> None:
    global _pool, _pool_size
    if _pool is not None:
        _pool.shutdown(wait=False, cancel_futures=True)
    _pool, _pool_size = None, 0


def shares_of(items, n: int) -> list[list[int]]:
    """The items' indices in n shares: interleaved (the shares' lengths alike), a child that follows
    a base (adahvla_jax.follow) in its base's share."""
    index = {it.key: k for k, it in enumerate(items)}
    roots = [k for k, it in enumerate(items) if getattr(it, "base", None) not in index]
    share = {r: j % n for j, r in enumerate(roots)}
    parts: list[list[int]] = [[] for _ in range(n)]
    for k, it in enumerate(items):
        parts[share[index.get(getattr(it, "base", None), k)]].append(k)
    return parts


def run_split(n: int, world, items, suite, env_config, executor, revisions, reasoner, rollout,
              dirs, progress=None, timing: dict | None = None) -> tuple[list, int]:
    """``engine.run_batch`` over n processes (this one included): the outcomes in the items' order,
    and how many processes ran them (1 where the world or executor cannot be pickled).
    ``progress(R, n_active)`` sees the furthest boundary any share has reached and the live
    instances over all shares."""
    from dataclasses import replace

    from adahvla_jax.engine import run_batch
    from adahvla_jax.evidence import EvidenceLog
    global _batches
    threads = max(1, (env_config.nthread or cores()) // n)

    def here(idx, progress=None, timing=None, nthread=threads):  # a share rolled out in this process
        mine = [items[i] for i in idx]
        return run_batch(mine, suite, replace(env_config, nthread=nthread), executor, revisions, reasoner, rollout,
                         EvidenceLog([dirs[i] for i in idx], mine, getattr(rollout, "evidence", "frames")) if dirs else None, progress, timing)
    parts = shares_of(items, n)
    _batches += 1
    try:  # everything a share needs, or run unsplit (a world or executor that cannot travel)
        blobs = [pickle.dumps(((_batches, k), world, [items[i] for i in idx], suite, replace(env_config, nthread=threads),
                               executor, revisions, reasoner, rollout, [dirs[i] for i in idx] if dirs else None))
                 for k, idx in enumerate(parts)]
    except (pickle.PicklingError, TypeError, AttributeError):
        return here(range(len(items)), progress, timing, threads * n), 1
    pool, progress_q = _get_pool(n - 1)
    futures = [_submit(pool, _run_share, blob) for blob in blobs[1:]]
    live = {k: len(idx) for k, idx in enumerate(parts)}
    reached = {k: -1 for k in live}
    lock = threading.Lock()

    def report(k, R, n_active):
        with lock:
            reached[k], live[k] = R, n_active
            if progress is not None and R > max(v for j, v in reached.items() if j != k):
                progress(R, sum(live.values()))
    stop = threading.Event()

    def drain():
        while not stop.is_set():
            try:
                (batch, k), R, n_active = progress_q.get(timeout=0.2)
            except queue.Empty:
                continue
            if batch == _batches:  # not a late line of an earlier batch
                report(k, R, n_active)
    t = threading.Thread(target=drain, daemon=True)
    t.start()
    try:
        own_timing: dict = {}
        results = [here(parts[0], lambda R, n_active: report(0, R, n_active), own_timing)]
        for k, f in enumerate(futures, start=1):
            try:
                results.append(f.result())
            except Exception as e:  # noqa: BLE001 - a worker died (killed, out of memory) or could not
                # import what its share needs (a policy class of a script): the share runs here instead
                what = "died" if isinstance(e, BrokenProcessPool) else f"failed: {type(e).__name__}: {e}"
                print(f"warning: the local process of share {k} {what}; rolling its share out here", file=sys.stderr)
                if isinstance(e, BrokenProcessPool):
                    shutdown()
                results.append(here(parts[k]))
    finally:
        stop.set()
        t.join()
    out = [None] * len(items)
    for idx, outcomes in zip(parts, results):
        for i, o in zip(idx, outcomes):
            out[i] = o
    if timing is not None:  # this process's share; the others ran beside it
        timing.update(own_timing)
    return out, n
