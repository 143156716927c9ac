"""Velocity tracking and falls of the Go2 policy under random NaVILA command sequences.

    python -m executors.locomotion.evaluate --backend mjx --episodes 1000 --out runs/go2_eval
    python -m executors.locomotion.evaluate --backend mujoco --episodes 100

Each episode starts at the home pose (random heading) and follows uniformly drawn NaVILA mid-level
actions, each held for its NaVILA duration (0.5 / 1 / 1.5 s) at its NaVILA command (0.5 m/s
forward, +-pi/6 rad/s turns, stop), for --seconds. Physics is the navigation world's Go2 model
(``envs_mjx.go2.world.build_model("go2")``, every slot parked, 0.002 s step, all contacts) through
the project's own backends (``envs_mjx.physics.MjxPhysics`` / ``CPhysics``), the policy running as
the rollout engine runs it: once per 20 ms control step.

Errors, per control step (20 ms) and per NaVILA tick (0.5 s means, the scale of one action):
``lin``: |vx - vx_cmd| (body frame), ``planar``: |(vx, vy) - (vx_cmd, 0)|, ``ang``:
|w_z - w_cmd|. A fall: trunk below 0.15 m, tilt past 60 degrees or non-finite physics; a fallen
episode's steps after the fall are left out of the errors. Writes eval_<backend>.json (with episode 0's trace)
and eval.png (every backend evaluated into --out) under --out.

Episodes run in batches of --chunk; each finished batch is kept under OUT/partial/ until the run ends,
so an interrupted run started again with the same settings goes on where it stopped.

The MJX rollout program is kept in JAX's persistent cache (``--jax-cache``, default
``~/.cache/adahvla-jax/xla`` as the other CLIs): a second run of the same chunk size loads it, and
its ``compile_s`` is then the load time (eval_<backend>.json names the cache used).
"""

from __future__ import annotations

import argparse
import json
import shutil
import time
from pathlib import Path

import numpy as np

TARGETS = {"lin": 0.1, "ang": 0.1, "fall_rate": 0.01}
FALL_HEIGHT, MIN_UP = 0.15, 0.5
KINDS = {"stop": (0,), "forward": (1, 2, 3), "turn": (4, 5, 6, 7, 8, 9)}


def command_sequences(episodes: int, ticks: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Mid-level actions per tick [E, ticks] and their (vx, yaw rate) commands [E, ticks, 2]."""
    from executors.base import COMMANDS, DURATION_TICKS
    rng = np.random.default_rng(seed)
    actions = np.zeros((episodes, ticks), np.int32)
    for e in range(episodes):
        t = 0
        while t < ticks:
            a = int(rng.integers(len(DURATION_TICKS)))
            actions[e, t:t + DURATION_TICKS[a]] = a
            t += DURATION_TICKS[a]
    return actions, COMMANDS[actions]


def _world(batch: int):
    from envs_mjx.go2 import constants as C
    from envs_mjx.go2 import world
    from envs_mjx.physics import Camera
    model, slots = world.build_model("go2")
    fields, _ = world.layout_arrays(model, slots, {"walls": [], "landmarks": [], "doorways": []})
    fields = {k: np.repeat(v[None], batch, 0) for k, v in fields.items()}
    camera = Camera(slots.trunk_body, world.CAMERA_OFFSET, world.camera_rays(2, 2), world.SCENE_GEOMGROUP,
                    C.CAMERA_RANGE)
    nsub = int(round(C.CONTROL_DT / model.opt.timestep))
    return model, fields, camera, nsub


def _starts(model, batch: int, seed: int) -> np.ndarray:
    """Home pose at the origin with a random heading per episode."""
    from envs_mjx.go2 import world
    yaw = np.random.default_rng(seed + 1).uniform(-np.pi, np.pi, batch)
    return np.stack([world.initial_qpos(model, "go2", (0.0, 0.0, y)) for y in yaw])


def _body_velocities(qpos, qvel, xp):
    """Body-frame (vx, vy, w_z), trunk height and up-vector z, with numpy or jax.numpy as xp."""
    q = qpos[..., 3:7]
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    vxw, vyw, vzw = qvel[..., 0], qvel[..., 1], qvel[..., 2]
    # R^T v with R from the unit quaternion (rows of R^T = columns of R).
    vx = (1 - 2 * (y * y + z * z)) * vxw + 2 * (x * y + w * z) * vyw + 2 * (x * z - w * y) * vzw
    vy = 2 * (x * y - w * z) * vxw + (1 - 2 * (x * x + z * z)) * vyw + 2 * (y * z + w * x) * vzw
    up = 1 - 2 * (x * x + y * y)
    return xp.stack([vx, vy, qvel[..., 5], qpos[..., 2], up], axis=-1)


class MjxRunner:
    """Per-step records [E, T, 5] (vx, vy, wz, z, up) on MJX, compiled once for ``batch`` episodes.
    The initial kinematics (``mjx.forward``) are part of that one program: run eagerly, op by op, they
    compiled some 1,900 small programs, over a minute on the 2-core CPU (the rollout takes 6-20 s)."""

    def __init__(self, policy, batch: int, nthread=None):
        import jax
        import jax.numpy as jnp
        from envs_mjx.physics import MjxPhysics
        self.model, fields, camera, nsub = _world(batch)
        self.phys, self.batch, self.nsub = MjxPhysics(self.model, fields, camera), batch, nsub

        def rollout(m, qpos0, cmds):
            d = self.phys.init(m, qpos0)

            def control(d, cmd):
                d = self.phys.step(m, d, policy.ctrl(cmd, d.qpos, d.qvel), nsub)
                return d, _body_velocities(d.qpos, d.qvel, jnp)
            _, rec = jax.lax.scan(control, d, jnp.swapaxes(cmds, 0, 1))
            return jnp.swapaxes(rec, 0, 1)
        self._fn, self._compiled = jax.jit(rollout), None

    def __call__(self, cmds_step: np.ndarray, seed: int) -> tuple[np.ndarray, dict]:
        import jax
        import jax.numpy as jnp
        E, T, _ = cmds_step.shape
        # a short last chunk is padded with copies of its last episode: one compiled shape
        cmds = jnp.asarray(np.concatenate([cmds_step, np.repeat(cmds_step[-1:], self.batch - E, 0)]))
        qpos0 = jnp.asarray(_starts(self.model, self.batch, seed), jnp.float32)
        timing = {"compile_s": 0.0}
        if self._compiled is None:
            t = time.time()
            self._compiled = self._fn.lower(self.phys.model, qpos0, cmds).compile()
            timing["compile_s"] = time.time() - t
        t = time.time()
        rec = np.asarray(jax.block_until_ready(self._compiled(self.phys.model, qpos0, cmds)))[:E]
        run_s = time.time() - t
        # physics steps as simulated, padding included: the rate is the engine's
        return rec, {**timing, "run_s": run_s, "policy_s": 0.0, "physics_steps": self.batch * T * self.nsub}


class CRunner:
    """The same on the C engine (``CPhysics``: mujoco.rollout over threads), the policy jitted; a fresh
    ``CPhysics`` per chunk, as it keeps one MjModel per episode (28 MB each for the Go2 world)."""

    def __init__(self, policy, batch: int, nthread: int | None = None):
        import jax
        self.ctrl, self.nthread = jax.jit(policy.ctrl), nthread

    def __call__(self, cmds_step: np.ndarray, seed: int) -> tuple[np.ndarray, dict]:
        from envs_mjx.physics import CPhysics
        E, T, _ = cmds_step.shape
        model, fields, camera, nsub = _world(E)
        phys = CPhysics(model, fields, camera, nthread=self.nthread)
        state = phys.init(_starts(model, E, seed))
        rec = np.zeros((E, T, 5))
        t_pol = 0.0
        t = time.time()
        for k in range(T):
            a = time.time()
            u = np.asarray(self.ctrl(cmds_step[:, k], phys.qpos(state).astype(np.float32),
                                     phys.qvel(state).astype(np.float32)))
            t_pol += time.time() - a
            state = phys.step(state, u, nsub)
            rec[:, k] = _body_velocities(phys.qpos(state), phys.qvel(state), np)
        run_s = time.time() - t
        phys.close()
        return rec, {"run_s": run_s, "policy_s": t_pol, "physics_steps": E * T * nsub, "nthread": phys.nthread}


RUNNERS = {"mjx": MjxRunner, "mujoco": CRunner}


def _mean(x: np.ndarray):
    return float(x.mean()) if x.size else None


def metrics(rec: np.ndarray, actions: np.ndarray, cmds_step: np.ndarray, steps_per_tick: int) -> dict:
    """Tracking errors and falls from per-step records."""
    E, T, _ = rec.shape
    finite = np.isfinite(rec).all(-1)
    bad = ~finite | (np.nan_to_num(rec[..., 3], nan=0.0) < FALL_HEIGHT) | (np.nan_to_num(rec[..., 4], nan=0.0) < MIN_UP)
    fallen = np.cumsum(bad, axis=1) > 0  # from the first bad step on
    ok = ~fallen
    rec = np.nan_to_num(rec)
    err = {"lin": np.abs(rec[..., 0] - cmds_step[..., 0]),
           "planar": np.hypot(rec[..., 0] - cmds_step[..., 0], rec[..., 1]),
           "ang": np.abs(rec[..., 2] - cmds_step[..., 1])}
    nt = T // steps_per_tick
    tick = lambda x: x[:, :nt * steps_per_tick].reshape(E, nt, steps_per_tick, *x.shape[2:]).mean(2)  # noqa: E731
    vt, ct = tick(rec[..., :3]), tick(cmds_step)
    ok_t = ok[:, :nt * steps_per_tick].reshape(E, nt, steps_per_tick).all(-1)
    err_t = {"lin": np.abs(vt[..., 0] - ct[..., 0]), "planar": np.hypot(vt[..., 0] - ct[..., 0], vt[..., 1]),
             "ang": np.abs(vt[..., 2] - ct[..., 1])}
    act_step = np.repeat(actions, steps_per_tick, axis=1)[:, :T]
    out = {"episodes": E, "steps_per_episode": T, "falls": int(fallen[:, -1].sum()),
           "fall_rate": float(fallen[:, -1].mean()), "per_step": {}, "per_tick": {}, "by_action_kind_per_tick": {}}
    for k in err:
        out["per_step"][k] = {"mean": float(err[k][ok].mean()), "p95": float(np.percentile(err[k][ok], 95))}
        out["per_tick"][k] = {"mean": float(err_t[k][ok_t].mean()), "p95": float(np.percentile(err_t[k][ok_t], 95))}
    act_tick = actions[:, :nt]
    for name, ids in KINDS.items():
        sel = np.isin(act_tick, ids) & ok_t
        out["by_action_kind_per_tick"][name] = {k: _mean(err_t[k][sel]) for k in err_t}
        sel_s = np.isin(act_step, ids) & ok
        out["by_action_kind_per_tick"][name].update({f"{k}_per_step": _mean(err[k][sel_s]) for k in err})
    out["targets"] = TARGETS
    out["pass"] = {
        "per_step": bool(out["per_step"]["lin"]["mean"] <= TARGETS["lin"] and out["per_step"]["ang"]["mean"] <= TARGETS["ang"]
                         and out["fall_rate"] < TARGETS["fall_rate"]),
        "per_tick": bool(out["per_tick"]["lin"]["mean"] <= TARGETS["lin"] and out["per_tick"]["ang"]["mean"] <= TARGETS["ang"]
                         and out["fall_rate"] < TARGETS["fall_rate"]),
    }
    return out


def evaluate(backend: str, episodes: int, seconds: float, seed: int, params: Path | None = None,
             nthread: int | None = None, chunk: int = 100, partial: Path | None = None,
             show_progress: bool = False) -> tuple[dict, np.ndarray, np.ndarray]:
    """Run ``episodes`` in chunks of ``chunk``. With ``partial`` (a folder), each finished chunk is kept
    there until the whole evaluation is done, and a rerun with the same settings skips the chunks kept."""
    import jax
    from tqdm import tqdm
    from envs_mjx.go2 import constants as C
    from executors.locomotion.policy import DEFAULT_PARAMS, Go2Policy
    if backend not in RUNNERS:
        raise ValueError(f"unknown backend {backend!r}; known: {', '.join(RUNNERS)}")
    policy = Go2Policy(params or DEFAULT_PARAMS)
    spt = int(round(C.TICK_S / C.CONTROL_DT))
    ticks = int(round(seconds / C.TICK_S))
    actions, cmds_tick = command_sequences(episodes, ticks, seed)
    cmds_step = np.repeat(cmds_tick, spt, axis=1).astype(np.float32)
    chunk = max(1, min(chunk, episodes))
    if partial is not None:
        partial = partial / f"{backend}-{policy.digest[:12]}-e{episodes}-s{seconds:g}-seed{seed}-c{chunk}"
        partial.mkdir(parents=True, exist_ok=True)
    runner, recs, timings, resumed = None, [], [], 0
    bar = tqdm(total=episodes, unit="episode", desc=f"go2 eval ({backend})", disable=not show_progress)
    for i in range(0, episodes, chunk):
        kept = partial / f"{i:06d}.npz" if partial is not None else None
        if kept is not None and kept.exists():
            z = np.load(kept)
            rec, timing = z["rec"], json.loads(str(z["timing"]))
            resumed += 1
        else:
            runner = runner or RUNNERS[backend](policy, chunk, nthread)
            rec, timing = runner(cmds_step[i:i + chunk], seed + i)
            if kept is not None:
                np.savez(kept.with_suffix(".tmp.npz"), rec=rec, timing=json.dumps(timing))
                kept.with_suffix(".tmp.npz").replace(kept)
        recs.append(rec)
        timings.append(timing)
        bar.update(len(rec))
    bar.close()
    if partial is not None:
        shutil.rmtree(partial)
        if not any(partial.parent.iterdir()):
            partial.parent.rmdir()
    rec = np.concatenate(recs)
    timing = {"device": "cpu (C engine)" if backend == "mujoco" else str(jax.devices()[0].device_kind),
              "chunk": chunk, "chunks_resumed": resumed,
              **{k: float(sum(t.get(k, 0.0) for t in timings))
                 for k in ("compile_s", "run_s", "policy_s", "physics_steps")}}
    if backend == "mujoco":
        timing["nthread"] = timings[0]["nthread"]
    timing["physics_steps_per_s"] = timing["physics_steps"] / (timing["run_s"] - timing["policy_s"])
    out = {"backend": backend, "seconds": seconds, "seed": seed, "policy": policy.name,
           "params_file": str(params or DEFAULT_PARAMS),
           "params_sha256": policy.digest, "policy_env_steps": policy.meta.get("env_steps"), **timing,
           **metrics(rec, actions, cmds_step, spt),
           "trace_episode0": {"vx": np.round(rec[0, :, 0], 4).tolist(), "wz": np.round(rec[0, :, 2], 4).tolist(),
                              "vx_cmd": cmds_step[0, :, 0].tolist(), "wz_cmd": cmds_step[0, :, 1].tolist()}}
    return out, rec, cmds_step


def plot(results: dict[str, dict], path: Path) -> bool:
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return False
    fig, ax = plt.subplots(1, 3, figsize=(14, 3.8))
    names = list(results)
    keys = [("per_step", "lin"), ("per_step", "ang"), ("per_tick", "lin"), ("per_tick", "ang")]
    w = 0.8 / max(len(names), 1)
    for i, b in enumerate(names):
        r = results[b]
        ax[0].bar(np.arange(len(keys)) + i * w, [r[s][k]["mean"] for s, k in keys], w,
                  label=f"{b} ({r['episodes']} ep, falls {100 * r['fall_rate']:.1f}%)")
    ax[0].axhline(0.1, color="k", ls="--", lw=0.8)
    ax[0].set_xticks(np.arange(len(keys)) + w * (len(names) - 1) / 2, [f"{k} {s}" for s, k in keys], fontsize=8)
    ax[0].set(title="mean tracking error (m/s | rad/s)")
    ax[0].legend(fontsize=8)
    for b, r in results.items():
        tr = r["trace_episode0"]
        t = np.arange(len(tr["vx"])) * 0.02
        ax[1].plot(t, tr["vx"], lw=0.8, label=f"vx {b}")
        ax[2].plot(t, tr["wz"], lw=0.8, label=f"w_z {b}")
    ax[1].plot(t, tr["vx_cmd"], "k", lw=1.2)
    ax[2].plot(t, tr["wz_cmd"], "k", lw=1.2)
    ax[1].set(title="episode 0: vx (m/s), command in black", xlabel="s")
    ax[2].set(title="episode 0: yaw rate (rad/s), command in black", xlabel="s")
    ax[1].legend(fontsize=8)
    ax[2].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


def main(argv=None) -> int:
    from envs_mjx.jax_setup import add_cache_option, compilation_cache, prepare_jax
    ap = argparse.ArgumentParser(prog="python -m executors.locomotion.evaluate", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--backend", choices=("mjx", "mujoco", "both"), default="both")
    ap.add_argument("--episodes", type=int, default=1000)
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--params", type=Path, default=None)
    ap.add_argument("--nthread", type=int, default=None)
    ap.add_argument("--chunk", type=int, default=100,
                    help="episodes per batch (memory: the C engine keeps one 28 MB model per episode)")
    ap.add_argument("--out", type=Path, default=Path("runs/go2_eval"))
    ap.add_argument("--no-progress", "--no-bar", dest="no_bar", action="store_true", help="no progress bars")
    ap.add_argument("--fresh", action="store_true",
                    help="ignore chunks kept under OUT/partial/ by an interrupted run with the same settings")
    add_cache_option(ap)
    args = ap.parse_args(argv)
    prepare_jax()
    compilation_cache(args.jax_cache)
    args.out.mkdir(parents=True, exist_ok=True)
    results = {}
    for b in (("mjx", "mujoco") if args.backend == "both" else (args.backend,)):
        partial = args.out / "partial"
        if args.fresh:
            shutil.rmtree(partial, ignore_errors=True)
        res, _, _ = evaluate(b, args.episodes, args.seconds, args.seed, args.params, args.nthread, args.chunk,
                             partial, show_progress=not args.no_bar)
        res["jax_cache"] = args.jax_cache or None
        results[b] = res
        (args.out / f"eval_{b}.json").write_text(json.dumps(res, indent=2))
        print(json.dumps({"backend": b, "episodes": res["episodes"], "fall_rate": res["fall_rate"],
                          "lin_step": res["per_step"]["lin"]["mean"], "ang_step": res["per_step"]["ang"]["mean"],
                          "lin_tick": res["per_tick"]["lin"]["mean"], "ang_tick": res["per_tick"]["ang"]["mean"],
                          "pass": res["pass"], "run_s": res["run_s"]}), flush=True)
    for f in args.out.glob("eval_*.json"):  # plot every backend evaluated into this folder
        b = f.stem[len("eval_"):]
        results.setdefault(b, json.loads(f.read_text()))
    plot(results, args.out / "eval.png")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
