"""Shared set-up for the throughput benchmark: one batch of navila-lh instances on one backend.

Everything here mirrors what ``adahvla_jax.engine.run_batch`` builds (NavBatch, the navila-procedural
executor, the body's locomotion, queries from ``executor.encode`` of the instances' real
instructions), so the numbers measure the rollout path the evaluator runs.
"""

from __future__ import annotations

import os
import platform
import statistics
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent


from envs_mjx.jax_setup import prepare_jax  # noqa: E402,F401 - re-exported for bench modules


def now() -> float:
    return time.perf_counter()


def median(xs) -> float:
    return float(statistics.median(xs))


class HostLoad:
    """How busy the host was with other work while we measured: the whole machine's busy CPU time
    (/proc/stat) minus this process's own CPU time, over wall time, in cores. On a shared CPU this
    says how far a run's absolute numbers can be trusted (ratios are measured interleaved)."""

    def __init__(self):
        self.t, self.busy, self.own = now(), self._busy(), self._own()

    @staticmethod
    def _busy() -> float | None:
        try:
            f = [int(x) for x in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
        except (OSError, ValueError):
            return None
        return (sum(f[:8]) - f[3] - f[4]) / os.sysconf("SC_CLK_TCK")  # all but idle and iowait

    @staticmethod
    def _own() -> float:
        t = os.times()
        return t.user + t.system + t.children_user + t.children_system

    def read(self) -> dict:
        wall, busy = now() - self.t, self._busy()
        if busy is None or self.busy is None:
            return {"other_cores": None}
        other = (busy - self.busy) - (self._own() - self.own)
        return {"other_cores": round(max(other, 0.0) / wall, 3), "cpu_count": os.cpu_count(), "wall_s": round(wall, 2)}


def device_info() -> dict:
    import jax
    import mujoco
    d = jax.devices()[0]
    info = {"device_kind": d.device_kind, "platform": d.platform, "jax_devices": jax.device_count(),
            "cpu_count": os.cpu_count(), "cpu_model": _cpu_model(), "python": platform.python_version(),
            "jax": jax.__version__, "mujoco": mujoco.__version__, "git": _git_state()}
    return info


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def _git_state() -> dict:
    """Commit and dirty files: the tree changes under the benchmark, so say which one was measured."""
    def git(*a):
        try:
            return subprocess.run(["git", *a], cwd=ROOT, capture_output=True, text=True, timeout=10).stdout.rstrip()
        except (OSError, subprocess.SubprocessError):
            return ""
    return {"commit": git("rev-parse", "--short", "HEAD").strip(),
            "dirty": [ln[3:] for ln in git("status", "--short", "--untracked-files=no").splitlines()]}


@dataclass
class Setup:
    """One batch: env, executor, locomotion, fixed queries and contexts (numpy)."""

    backend: str
    body: str
    batch: int
    suite: dict
    instances: list
    env: object
    executor: object
    loco: object
    query: dict
    ctx_first: object  # new_query at the first segment (as the engine does at R_0)
    ctx: object
    active: np.ndarray

    @property
    def steps_per_segment(self) -> int:
        from envs_mjx.go2 import constants as C
        return C.TICKS_PER_DECISION * self.env.steps_per_tick * self.env.nsub

    def seeds(self):
        import jax
        return jax.random.split(jax.random.PRNGKey(0), self.batch)

    def scene(self) -> dict:
        m, e = self.env.model, self.env
        return {"nq": m.nq, "nv": m.nv, "nu": m.nu, "ngeom": m.ngeom, "timestep": m.opt.timestep,
                "nsub": e.nsub, "control_steps_per_tick": e.steps_per_tick,
                "physics_steps_per_segment": self.steps_per_segment,
                "camera": [e.config.width, e.config.height], "rays": len(e.camera.rays),
                "nthread": getattr(e.physics, "nthread", None)}


def make_setup(backend: str, body: str, batch: int, suite_name: str = "navila-lh", jit_init: bool = False) -> Setup:
    from adahvla_jax.config import EnvConfig, EvalConfig
    from adahvla_jax.evaluate import build_run
    from envs_mjx.go2.nav_env import BatchConfig, NavBatch
    from executors.base import Context
    from executors.locomotion import for_body

    # The evaluator's own resolution of the config: the same executor, camera and compile key.
    run = build_run(EvalConfig(env=EnvConfig(suite=suite_name, body=body, backend=backend)))
    suite, executor = run.suite, run.executor
    layouts = {lay["name"]: lay for lay in suite["layouts"]}
    pool = suite["instances"]
    instances = [pool[b % len(pool)] for b in range(batch)]
    c = run.config.env
    env = NavBatch(BatchConfig(body=body, backend=backend, width=c.width, height=c.height), instances, layouts)
    if jit_init and backend == "mjx":  # NavBatch.init runs mjx.forward eagerly: minutes on a GPU
        import jax
        env.physics.init = jax.jit(env.physics.init)
    loco = for_body(body, env.model)
    encoded = {}
    for inst in instances:
        if inst["instruction"] not in encoded:
            encoded[inst["instruction"]] = executor.encode(inst["instruction"])
    rows = [encoded[i["instruction"]] for i in instances]
    query = {k: np.stack([r[k] for r in rows]) for k in rows[0]}
    n_frames = np.full(batch, 4, np.int32)  # the initial harness's vla_frames
    ctx_first = Context(refresh=np.ones(batch, bool), new_query=np.ones(batch, bool), n_frames=n_frames)
    ctx = Context(refresh=np.zeros(batch, bool), new_query=np.zeros(batch, bool), n_frames=n_frames)
    return Setup(backend, body, batch, suite, instances, env, executor, loco, query, ctx_first, ctx,
                 np.ones(batch, bool))


def constant_ctrl(setup: Setup) -> np.ndarray:
    """The ceiling's constant controls [B, nu]: the locomotion's output for "stop" (the go2 stance,
    zero velocity for base), so the robot stays put: an upper bound on the rollout's physics."""
    from executors import base as X
    cmd = np.broadcast_to(X.COMMANDS[X.STOP], (setup.batch, 2))
    q0 = np.asarray(setup.env.qpos0, np.float32)
    return np.asarray(setup.loco.ctrl(cmd, q0, np.zeros((setup.batch, setup.env.model.nv), np.float32)),
                      np.float64)


def host_probe(times: int = 5) -> dict:
    """The host's speed: seconds of two fixed workloads, a pure-Python loop (the agents, harnesses,
    bookkeeping) and a numpy chain of 256 x 256 products (the array work), each the median and the
    fastest of ``times`` tries (a shared VM's speed moves within seconds too)."""
    py, arr = [], []
    for _ in range(times):
        t, s = time.perf_counter(), 0
        for i in range(1_000_000):
            s += i * i
        py.append(time.perf_counter() - t)
        a = np.random.default_rng(0).standard_normal((256, 256))
        t = time.perf_counter()
        for _ in range(100):
            a = np.tanh(a @ a / 256.0)
        arr.append(time.perf_counter() - t)
    return {"python_s": round(statistics.median(py), 4), "python_min_s": round(min(py), 4),
            "numpy_s": round(statistics.median(arr), 4), "numpy_min_s": round(min(arr), 4)}
