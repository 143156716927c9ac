"""Train the Go2 joystick policy with brax PPO in MJX.

    python -m executors.locomotion.train --out runs/go2_locomotion [--time-budget-s 420] [--resume]
    python -m executors.locomotion.train --smoke          # tiny CPU config, well under 2 minutes
    python -m executors.locomotion.train --backend mujoco --out runs/go2_cpu   # a CPU host: C MuJoCo physics

Writes into --out: orbax checkpoints (brax's, at every progress point) under checkpoints/run<k>/,
the exported actor (params.msgpack + params.json, refreshed at every progress point, so a killed
run still leaves its latest policy), curve.json / curve.png and train_info.json (config, wall
time, steps/s, device). ``--resume`` restarts from the newest checkpoint of the last run (brax
restores the normaliser, policy and value parameters; the optimiser state starts fresh).

``--backend mujoco`` trains on the C engine instead of MJX (``envs_mjx.go2.joystick_cpu``: same
task, domain randomisation drawn on the host): about 7k env-steps/s on a 2-core CPU, MJX 2.4k.

``--time-budget-s`` stops training at the first progress point past the budget (counted from
the start of this process, compilation included); the run is then reported as stopped early.

Compiled programs are kept in JAX's persistent cache (``--jax-cache``, default
``~/.cache/adahvla-jax/xla`` as the other CLIs), so a second run of the same configuration (a
``--resume`` included) loads them instead of compiling again; train_info.json names the cache used.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import sys
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path


@dataclass(frozen=True)
class PPOConfig:
    num_timesteps: int = 300_000_000
    num_evals: int = 80  # progress / checkpoint points
    num_envs: int = 8192
    batch_size: int = 256
    num_minibatches: int = 32
    unroll_length: int = 20
    num_updates_per_batch: int = 4
    discounting: float = 0.97
    learning_rate: float = 3e-4
    entropy_cost: float = 1e-2
    clipping_epsilon: float = 0.2
    max_grad_norm: float = 1.0
    reward_scaling: float = 1.0
    episode_length: int = 1000
    policy_hidden: tuple = (128, 128, 128, 128)
    value_hidden: tuple = (256, 256, 256, 256, 256)
    seed: int = 0


SMOKE = PPOConfig(num_timesteps=320, num_evals=3, num_envs=8, batch_size=8, num_minibatches=2,
                  unroll_length=5, num_updates_per_batch=1, episode_length=40,
                  policy_hidden=(16, 16), value_hidden=(16, 16))


class TimeBudgetReached(Exception):
    pass


def _device_name() -> str:
    import jax
    d = jax.devices()[0]
    return f"{d.platform}:{getattr(d, 'device_kind', '')}"


def _latest_checkpoint(ckpt_root: Path) -> Path | None:
    runs = sorted((p for p in ckpt_root.glob("run*") if p.is_dir()), key=lambda p: int(p.name[3:] or 0))
    for run in reversed(runs):
        steps = sorted(p for p in run.iterdir() if p.is_dir() and p.name.isdigit())
        if steps:
            return steps[-1]
    return None


class Recorder:
    """progress_fn / policy_params_fn for brax: curve, console display, exports, time budget."""

    def __init__(self, out: Path, total: int, budget_s: float | None, t0: float, step_offset: int,
                 export, show_bar: bool = True):
        self.out, self.total, self.budget_s, self.t0 = out, total, budget_s, t0
        self.offset, self.export = step_offset, export
        self.curve: list[dict] = []
        self.last_point_t = t0
        self.epoch_s = 0.0
        self.sps: list[float] = []
        self.first_train_t = None
        self.steps = 0
        self.bar = None
        if show_bar:
            try:
                from tqdm import tqdm
                self.bar = tqdm(total=total, unit="step", unit_scale=True, dynamic_ncols=True, file=sys.stdout)
            except ImportError:
                pass

    def progress(self, step: int, metrics: dict) -> None:
        now = time.time()
        m = {k: float(v) for k, v in metrics.items() if getattr(v, "size", 1) == 1}
        if any(k.startswith("episode/") for k in m):  # brax's training-episode logger
            self.curve.append({"step": step + self.offset, "wall_s": now - self.t0, **m})
            return
        # A progress point: an epoch of training ended (params were exported just before).
        self.epoch_s, self.last_point_t = now - self.last_point_t, now
        if "training/sps" in m:
            self.sps.append(m["training/sps"])
        self.steps = step
        last = self.curve[-1] if self.curve else {}
        line = (f"step {step + self.offset:>11,d}  wall {now - self.t0:6.0f}s  "
                f"sps {m.get('training/sps', 0):8.0f}  reward {last.get('episode/sum_reward', float('nan')):7.3f}  "
                f"len {last.get('episode/length', float('nan')):6.1f}  "
                f"|dv| {last.get('episode/lin_vel_err_per_step', float('nan')):.3f}  "
                f"|dw| {last.get('episode/ang_vel_err_per_step', float('nan')):.3f}")
        if self.bar is not None:
            self.bar.n = min(step, self.total)
            self.bar.set_postfix_str(line.split("  ", 1)[1])
            self.bar.refresh()
            self.bar.write(line)
        else:
            print(line, flush=True)
        self.save_curve()
        if self.budget_s is not None and (now - self.t0) + self.epoch_s > self.budget_s:
            raise TimeBudgetReached(f"time budget {self.budget_s:.0f}s reached at step {step}")

    def params(self, step: int, make_policy, params) -> None:
        self.export(step + self.offset, params)

    def save_curve(self) -> None:
        (self.out / "curve.json").write_text(json.dumps(self.curve))

    def close(self):
        if self.bar is not None:
            self.bar.close()


def plot_curve(curve: list[dict], path: Path, title: str = "") -> bool:
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return False
    if not curve:
        return False
    steps = [c["step"] / 1e6 for c in curve]
    fig, ax = plt.subplots(1, 3, figsize=(13, 3.6))
    ax[0].plot(steps, [c.get("episode/sum_reward", float("nan")) for c in curve])
    ax[0].set(xlabel="env steps (M)", ylabel="episode reward", title="return")
    ax[1].plot(steps, [c.get("episode/length", float("nan")) for c in curve])
    ax[1].set(xlabel="env steps (M)", ylabel="episode length (steps)", title="length (1000 = no fall)")
    ax[2].plot(steps, [c.get("episode/lin_vel_err_per_step", float("nan")) for c in curve], label="|v - v_cmd| m/s")
    ax[2].plot(steps, [c.get("episode/ang_vel_err_per_step", float("nan")) for c in curve], label="|w - w_cmd| rad/s")
    ax[2].axhline(0.1, color="k", lw=0.8, ls="--")
    ax[2].set(xlabel="env steps (M)", ylabel="mean error (log)", yscale="log",
              title="tracking error (training, noisy; -- target 0.1)")
    ax[2].legend()
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


def train(ppo_cfg: PPOConfig, env_cfg, out: Path, resume: bool = False, budget_s: float | None = None,
          show_bar: bool = True, checkpoints: str = "orbax", backend: str = "mjx",
          jax_cache: str | None = None, cpu_models: int = 256) -> dict:
    t0 = time.time()
    from executors.locomotion import brax_compat  # before brax.training
    if checkpoints == "none":
        brax_compat.stub_orbax_if_missing()
    elif checkpoints != "orbax":
        raise ValueError(f"unknown checkpoints mode {checkpoints!r}; known: orbax, none")
    import jax
    from brax.training.agents.ppo import networks as ppo_networks
    from brax.training.agents.ppo import train as ppo

    from envs_mjx.go2.joystick import Go2Joystick, randomize
    from executors.locomotion.policy import from_brax, save_params

    out.mkdir(parents=True, exist_ok=True)
    ckpt_root = out / "checkpoints"
    restore, offset, prev = None, 0, {}
    if resume:
        if checkpoints != "orbax":
            raise ValueError("--resume needs --checkpoints orbax")
        restore = _latest_checkpoint(ckpt_root)
        if restore is None:
            raise FileNotFoundError(f"--resume: no checkpoint under {ckpt_root}")
        if (out / "train_info.json").exists():
            prev = json.loads((out / "train_info.json").read_text())
            offset = int(prev.get("total_env_steps", 0))
        print(f"resuming from {restore} (step offset {offset:,d})", flush=True)
    run_k = 1 + max((int(p.name[3:]) for p in ckpt_root.glob("run*") if p.name[3:].isdigit()), default=-1)

    if backend == "mjx":
        env = Go2Joystick(env_cfg)
        randomization = functools.partial(randomize, foot_geoms=tuple(int(g) for g in env.c.foot_geoms))
    elif backend == "mujoco":
        from envs_mjx.go2.joystick_cpu import Go2JoystickCPU
        env = Go2JoystickCPU(env_cfg, n_models=cpu_models, seed=ppo_cfg.seed)
        randomization = None  # randomised on the host
    else:
        raise ValueError(f"unknown physics backend {backend!r}; known: mjx, mujoco")
    c = env.c
    device = _device_name() + (" (C engine)" if backend == "mujoco" else "")
    meta_base = {
        "policy": "go2-ppo", "obs_layout": "envs_mjx.go2.joystick.OBS_BLOCKS (command, linvel, gyro, gravity, "
        "joint_pos - home, joint_vel); normalised by obs_mean/obs_std", "activation": "swish",
        "action": "tanh(loc); ctrl = clip(home_ctrl + action_scale * action, ctrl_lo, ctrl_hi), actuator order",
        "env": env_cfg.to_dict(), "ppo": asdict(ppo_cfg), "device": device, "physics": backend,
        "robot": {"home_qpos": c.home_qpos.tolist(), "home_ctrl": c.home_ctrl.tolist(),
                  "ctrl_lo": c.ctrl_lo.tolist(), "ctrl_hi": c.ctrl_hi.tolist()},
    }

    def export(step, params):
        arrays = from_brax(params[0], params[1])
        save_params(out / "params.msgpack", arrays, {**meta_base, "env_steps": step,
                                                     "wall_s_at_export": time.time() - t0})

    rec = Recorder(out, ppo_cfg.num_timesteps, budget_s, t0, offset, export, show_bar)
    network_factory = functools.partial(
        ppo_networks.make_ppo_networks, policy_hidden_layer_sizes=ppo_cfg.policy_hidden,
        value_hidden_layer_sizes=ppo_cfg.value_hidden, policy_obs_key="state", value_obs_key="privileged_state")
    stopped_early, ckpt_errors = False, []
    if checkpoints == "orbax":  # a checkpoint that fails to save is recorded, and training goes on
        from brax.training.agents.ppo import checkpoint as ppo_checkpoint
        brax_save = ppo_checkpoint.save

        def save_or_record(*a, **k):
            if ckpt_errors:
                return None
            try:
                return brax_save(*a, **k)
            except Exception as e:  # noqa: BLE001 - e.g. an orbax/flax version mismatch
                ckpt_errors.append(f"{type(e).__name__}: {e}")
                print(f"checkpoint save failed, continuing without checkpoints: {ckpt_errors[0]}", flush=True)
        ppo_checkpoint.save = save_or_record
    try:
        with brax_compat.without_evaluator():  # run_evals=False: brax's evaluator would compile for nothing
            ppo.train(
                environment=env, num_timesteps=ppo_cfg.num_timesteps, num_evals=ppo_cfg.num_evals,
                num_envs=ppo_cfg.num_envs, episode_length=ppo_cfg.episode_length, batch_size=ppo_cfg.batch_size,
                num_minibatches=ppo_cfg.num_minibatches, unroll_length=ppo_cfg.unroll_length,
                num_updates_per_batch=ppo_cfg.num_updates_per_batch, discounting=ppo_cfg.discounting,
                learning_rate=ppo_cfg.learning_rate, entropy_cost=ppo_cfg.entropy_cost,
                clipping_epsilon=ppo_cfg.clipping_epsilon, max_grad_norm=ppo_cfg.max_grad_norm,
                reward_scaling=ppo_cfg.reward_scaling, normalize_observations=True, seed=ppo_cfg.seed,
                network_factory=network_factory,
                randomization_fn=randomization,
                run_evals=False, log_training_metrics=True,
                progress_fn=rec.progress, policy_params_fn=rec.params,
                save_checkpoint_path=str((ckpt_root / f"run{run_k}").resolve()) if checkpoints == "orbax" else None,
                restore_checkpoint_path=str(restore.resolve()) if restore else None,
            )
    except TimeBudgetReached as e:
        stopped_early = True
        print(str(e), flush=True)
    finally:
        rec.close()
        if checkpoints == "orbax":
            ppo_checkpoint.save = brax_save
    wall = time.time() - t0
    rec.save_curve()
    steps_this_run = rec.steps
    info = {
        **{k: meta_base[k] for k in ("env", "ppo", "device", "physics")},
        "jax": jax.__version__, "jax_cache": jax_cache or None,
        "cpu_models": cpu_models if backend == "mujoco" else None,
        "checkpoints": checkpoints, "checkpoint_error": ckpt_errors[0] if ckpt_errors else None,
        "stopped_early_by_time_budget": stopped_early, "time_budget_s": budget_s,
        "env_steps_this_run": steps_this_run, "total_env_steps": offset + steps_this_run,
        "wall_s_this_run": wall, "wall_s_total": float(prev.get("wall_s_total", 0.0)) + wall,
        "train_sps_median": sorted(rec.sps)[len(rec.sps) // 2] if rec.sps else None,
        "overall_sps_this_run": steps_this_run / wall if wall else None,
        "resumed_from": str(restore) if restore else None,
        "final": rec.curve[-1] if rec.curve else None,
    }
    (out / "train_info.json").write_text(json.dumps(info, indent=2, default=str))
    plot_curve(rec.curve, out / "curve.png", f"Go2 joystick PPO on {device}: {offset + steps_this_run:,d} steps, "
                                             f"{info['wall_s_total']:.0f}s")
    print(json.dumps({k: info[k] for k in ("total_env_steps", "wall_s_this_run", "train_sps_median",
                                            "overall_sps_this_run", "device", "stopped_early_by_time_budget")}),
          flush=True)
    return info


def ship(run_dir: Path, dest: Path | None = None, note: str = "") -> dict:
    """Copy a run's exported actor into the package (params/go2_joystick.msgpack + .json), its
    sidecar extended with the run's training record."""
    from executors.locomotion.policy import DEFAULT_PARAMS, load_params, save_params
    dest = dest or DEFAULT_PARAMS
    params, meta = load_params(run_dir / "params.msgpack")
    info = json.loads((run_dir / "train_info.json").read_text()) if (run_dir / "train_info.json").exists() else {}
    keep = ("device", "physics", "jax", "total_env_steps", "wall_s_total", "wall_s_this_run", "train_sps_median",
            "overall_sps_this_run", "stopped_early_by_time_budget", "time_budget_s", "checkpoints", "checkpoint_error",
            "final")
    meta = {k: v for k, v in meta.items() if k not in ("params_file", "sha256")}
    meta["training"] = {**{k: info.get(k) for k in keep}, "note": note}
    return save_params(dest, params, meta)


def main(argv=None) -> int:
    from envs_mjx.jax_setup import add_cache_option, compilation_cache, prepare_jax
    ap = argparse.ArgumentParser(prog="python -m executors.locomotion.train", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("runs/go2_locomotion"))
    ap.add_argument("--smoke", action="store_true", help="tiny CPU config (tests)")
    ap.add_argument("--resume", action="store_true")
    ap.add_argument("--time-budget-s", type=float, default=None)
    ap.add_argument("--num-envs", type=int)
    ap.add_argument("--num-timesteps", type=int)
    ap.add_argument("--num-evals", type=int)
    ap.add_argument("--seed", type=int)
    ap.add_argument("--batch-size", type=int)
    ap.add_argument("--num-minibatches", type=int)
    ap.add_argument("--sim-dt", type=float, default=0.002)
    ap.add_argument("--contacts", choices=("floor", "all"), default="floor")
    ap.add_argument("--backend", choices=("mjx", "mujoco"), default="mjx",
                    help="physics: mjx (GPU hosts) or mujoco (the C engine, for CPU hosts)")
    ap.add_argument("--action-scale", type=float, help="joint-target offset (rad) per unit action (default: "
                    "JoystickConfig's 0.5; at 0.3 no forward gait was learned)")
    ap.add_argument("--unroll-length", type=int)
    ap.add_argument("--learning-rate", type=float)
    ap.add_argument("--cpu-models", type=int, default=None,
                    help="--backend mujoco: randomised models the environments draw from (default 256; --smoke 16)")
    ap.add_argument("--checkpoints", choices=("orbax", "none"), default="orbax",
                    help="none: no orbax checkpoints (where orbax-checkpoint is not installed)")
    ap.add_argument("--no-progress", "--no-bar", dest="no_bar", action="store_true", help="no progress bars")
    add_cache_option(ap)
    ap.add_argument("--ship", type=Path, metavar="RUN_DIR", help="copy RUN_DIR's policy into the package and exit")
    ap.add_argument("--note", default="", help="with --ship: a line for the training record")
    args = ap.parse_args(argv)
    if args.ship:
        print(json.dumps(ship(args.ship, note=args.note)["training"], indent=2))
        return 0
    if args.smoke:
        os.environ.setdefault("JAX_PLATFORMS", "cpu")
    prepare_jax()
    compilation_cache(args.jax_cache)
    from envs_mjx.go2.joystick import JoystickConfig
    ppo_cfg = SMOKE if args.smoke else PPOConfig()
    over = {k: v for k, v in (("num_envs", args.num_envs), ("num_timesteps", args.num_timesteps),
                              ("num_evals", args.num_evals), ("seed", args.seed),
                              ("batch_size", args.batch_size), ("num_minibatches", args.num_minibatches),
                              ("unroll_length", args.unroll_length), ("learning_rate", args.learning_rate))
            if v is not None}
    ppo_cfg = replace(ppo_cfg, **over)
    env_cfg = JoystickConfig(sim_dt=args.sim_dt, contacts=args.contacts)
    if args.action_scale is not None:
        env_cfg = replace(env_cfg, action_scale=args.action_scale)
    train(ppo_cfg, env_cfg, args.out, resume=args.resume, budget_s=args.time_budget_s, show_bar=not args.no_bar,
          checkpoints=args.checkpoints, backend=args.backend, jax_cache=args.jax_cache,
          cpu_models=args.cpu_models or (16 if args.smoke else 256))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
