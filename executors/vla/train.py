"""Train the tiny VLA head by behaviour cloning on procedural demonstrations.

    python -m executors.vla.train --out runs/tiny_vla            # collect, train, write the checkpoint
    python -m executors.vla.train --ship runs/tiny_vla            # copy a run's checkpoint into the package
    python -m executors.vla.train --world nav|arm ...             # the pixel VLAs: executors.vla.pixel_train

Demonstrations: arena-procedural at the "high" level with every limit switched off (all clauses,
no missed grasps, exact placement) runs whole instructions on the C engine, on instances drawn by
the suite generator with seeds of its own (``DEMO_SEEDS``), never the suites' instances. Every
control step where a skill drives the arm gives one (skill features, action) pair. The network
(executors.vla.model) is fitted to them with Adam on the mean squared error of actions in units
of their limits; a tenth of the instances is held out for validation.

Then ``--dagger`` rounds (DAgger): the network itself drives the same instances, the scripted
skill labels every state it visits with the action it would have taken, the pairs join the data
set and the network is fitted again. Plain behaviour cloning only sees the scripted motions' own
states, so a learned head that drifts a few millimetres off them in the last centimetres of a
grasp meets states it never saw; the rounds put those states in the data.

Writes into --out: ``checkpoint/`` (orbax), ``meta.json`` (data, rounds, training, losses),
``curve.png``.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

DEMO_SEEDS = {"arena-lh-l1": 12027, "arena-lh-l2": 13027}
CAMERA = (64, 48)


def collect(instances: list[dict], steps: int, show_bar: bool = True, learner: tuple | None = None):
    """(features [N, F], scripted actions [N, 7], instance index [N], fraction of each instruction's
    skills done [B]) from one batch of rollouts: the scripted skills drive, or ``learner`` =
    (params, hidden) does and the scripted skills only label."""
    import jax
    import jax.numpy as jnp
    from tqdm import tqdm

    from envs_mjx.panda import constants as C
    from envs_mjx.panda.batch import BatchConfig, PandaBatch
    from executors.arena_procedural import LEVELS, ArenaProcedural
    from executors.arm import ArmIK
    from executors.base import Context, Frames

    cfg = replace(LEVELS["high"], level="demo", max_clauses=8, grasp_miss=0.0, grasp_miss_per_clause=0.0,
                  place_sigma=0.0, width=CAMERA[0], height=CAMERA[1])
    if learner is None:
        ex = ArenaProcedural(cfg)
    else:
        from executors.vla.head import TinyVLAExecutor
        ex = TinyVLAExecutor(learner[0], {"hidden": list(learner[1]), "digest": "dagger-round"}, cfg)
    ik = ArmIK()
    B = len(instances)
    env = PandaBatch(BatchConfig(width=CAMERA[0], height=CAMERA[1]), instances)
    phys = env.physics
    rows = [ex.encode(i["instruction"]) for i in instances]
    query = {k: jnp.asarray(np.stack([r[k] for r in rows])) for k in rows[0]}

    @jax.jit
    def step(es, seg, depth, qpos, qvel, first, fresh):
        ctx = Context(refresh=jnp.full(B, first), new_query=jnp.full(B, first), n_frames=jnp.full(B, 4, jnp.int32))
        es, action, feats, driving, scripted = ex.act_features(es, Frames(seg, depth, qpos[:, :9], fresh), query, ctx)
        return es, ik.ctrl(action, qpos, qvel), scripted, feats, driving

    state = env.init()
    es = ex.init(B, 0)
    seg, depth, _ = env.frames_host(state)
    feats, acts, idx = [], [], []
    desc = "demonstrations" if learner is None else "DAgger rollouts"
    for t in tqdm(range(steps), desc=desc, unit="step", disable=not show_bar, file=sys.stderr):
        if t % C.TICK_STEPS == 0 and t:
            seg, depth, _ = env.frames_host(state)
        es, u, a, f, d = step(es, seg, depth, phys.qpos(state), phys.qvel(state), t == 0, t % C.TICK_STEPS == 0)
        d = np.asarray(d)
        feats.append(np.asarray(f)[d])
        acts.append(np.asarray(a)[d])
        idx.append(np.flatnonzero(d))
        state = phys.step(state, np.asarray(u), env.nsub)
    env.close()
    done = np.asarray(es.op) / np.maximum(np.asarray(query["n_ops"]), 1)
    return np.concatenate(feats), np.concatenate(acts), np.concatenate(idx), np.minimum(done, 1.0)


def fit(x, y, groups, hidden=(256, 256), steps=4000, batch=2048, lr=2e-3, seed=0, log_every=100):
    """Adam on the MSE of actions in units of their limits; returns (params, curve, val split)."""
    import jax
    import jax.numpy as jnp
    import optax

    from executors.vla.model import ACTION_SCALE, TinyVLA
    rng = np.random.default_rng(seed)
    ids = np.unique(groups)
    n_val = max(1, len(ids) // 10) if len(ids) >= 2 else 0  # one instance: nothing to hold out
    val_ids = rng.choice(ids, n_val, replace=False)
    val = np.isin(groups, val_ids)
    mean, std = x[~val].mean(0), x[~val].std(0) + 1e-3
    norm = lambda a: (a - mean) / std  # noqa: E731
    xt, yt = jnp.asarray(norm(x[~val])), jnp.asarray(y[~val] / np.asarray(ACTION_SCALE))
    xv, yv = (jnp.asarray(norm(x[val])), jnp.asarray(y[val] / np.asarray(ACTION_SCALE))) if n_val else (xt, yt)
    module = TinyVLA(tuple(hidden))
    net = module.init(jax.random.PRNGKey(seed), xt[:1])["params"]
    sched = optax.cosine_decay_schedule(lr, steps)
    opt = optax.adam(sched)
    ost = opt.init(net)

    def loss_fn(p, xb, yb):
        return jnp.mean((module.apply({"params": p}, xb) - yb) ** 2)

    @jax.jit
    def update(p, o, key):
        k = jax.random.randint(key, (batch,), 0, xt.shape[0])
        loss, g = jax.value_and_grad(loss_fn)(p, xt[k], yt[k])
        up, o = opt.update(g, o, p)
        return optax.apply_updates(p, up), o, loss

    val_loss = jax.jit(loss_fn)
    curve, key = [], jax.random.PRNGKey(seed + 1)
    for i in range(steps):
        key, sub = jax.random.split(key)
        net, ost, loss = update(net, ost, sub)
        if i % log_every == 0 or i == steps - 1:
            curve.append({"step": i, "train": float(loss), "val": float(val_loss(net, xv, yv))})
    params = {"net": net, "mean": jnp.asarray(mean, jnp.float32), "std": jnp.asarray(std, jnp.float32)}
    return params, curve, {"val_instances": int(len(val_ids)), "train_samples": int((~val).sum()),
                           "val_samples": int(val.sum())}


def plot(curve, path: Path) -> None:
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return
    fig, ax = plt.subplots(figsize=(5, 3.2))
    ax.semilogy([c["step"] for c in curve], [c["train"] for c in curve], label="train")
    ax.semilogy([c["step"] for c in curve], [c["val"] for c in curve], label="validation (held-out instances)")
    ax.set(xlabel="Adam step", ylabel="MSE (action / limit)", title="tiny VLA head: behaviour cloning")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def ship(run: Path, dest: Path | None = None) -> Path:
    """Copy a run's checkpoint, meta.json and curve.png into the package (default: the tiny VLA's)."""
    from executors.vla.head import SHIPPED
    dest = dest or SHIPPED
    if not (run / "checkpoint").exists():
        raise SystemExit(f"{run} holds no checkpoint/ (train first)")
    if dest.exists():
        shutil.rmtree(dest)
    dest.mkdir(parents=True)
    # orbax's commit_success.txt records the machine's absolute path; restoring does not need it
    shutil.copytree(run / "checkpoint", dest / "checkpoint", ignore=shutil.ignore_patterns("commit_success.txt"))
    for f in ("meta.json", "curve.png"):
        if (run / f).exists():
            shutil.copy(run / f, dest / f)
    return dest


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if any(a == "--world" or a.startswith("--world=") for a in argv):  # the pixel VLAs
        from executors.vla import pixel_train
        return pixel_train.main(argv)
    ap = argparse.ArgumentParser(prog="python -m executors.vla.train", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("runs/tiny_vla"))
    ap.add_argument("--instances", type=int, default=50, help="demonstration instances per level (<= 50)")
    ap.add_argument("--demo-steps", type=int, default=600, help="control steps per demonstration")
    ap.add_argument("--steps", type=int, default=8000, help="Adam steps")
    ap.add_argument("--hidden", type=int, nargs="+", default=[256, 256])
    ap.add_argument("--dagger", type=int, default=2, help="DAgger rounds after behaviour cloning (0: none)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-progress", "--no-bar", dest="no_bar", action="store_true", help="no progress bars")
    ap.add_argument("--ship", type=Path, metavar="RUN_DIR", help="copy RUN_DIR's checkpoint into the package and exit")
    args = ap.parse_args(argv)
    if args.ship:
        print(f"shipped: {ship(args.ship)}")
        return 0
    from envs_mjx.jax_setup import prepare_jax
    prepare_jax()
    import orbax.checkpoint as ocp

    from envs_mjx.panda import suite
    t0 = time.perf_counter()
    instances = []
    for name, seed in DEMO_SEEDS.items():
        instances += suite.generate(name, seed=seed)["instances"][: args.instances]
    hidden = tuple(args.hidden)
    x, y, g, done = collect(instances, args.demo_steps, show_bar=not args.no_bar)
    t_collect = time.perf_counter() - t0
    print(f"{len(x)} (features, action) pairs from {len(instances)} demonstrations in {t_collect:.0f} s", flush=True)
    params, curve, split = fit(x, y, g, hidden, args.steps, seed=args.seed)
    rounds = [{"round": 0, "driver": "scripted", "pairs": int(len(x)), "skills_done": float(done.mean()),
               "final": curve[-1]}]
    for r in range(1, args.dagger + 1):
        xr, yr, gr, done = collect(instances, args.demo_steps, show_bar=not args.no_bar, learner=(params, hidden))
        x, y, g = np.concatenate([x, xr]), np.concatenate([y, yr]), np.concatenate([g, gr])
        print(f"DAgger round {r}: the head did {done.mean():.1%} of the skills; {len(xr)} new pairs, "
              f"{len(x)} in all", flush=True)
        params, curve, split = fit(x, y, g, hidden, args.steps, seed=args.seed)
        rounds.append({"round": r, "driver": "learned head of the round before", "pairs": int(len(xr)),
                       "skills_done_by_previous_head": float(done.mean()), "final": curve[-1]})
    args.out.mkdir(parents=True, exist_ok=True)
    ck = (args.out / "checkpoint").resolve()
    if ck.exists():
        shutil.rmtree(ck)
    saver = ocp.StandardCheckpointer()
    saver.save(ck, params)
    saver.wait_until_finished()
    meta = {"model": "TinyVLA", "hidden": list(args.hidden), "features": int(x.shape[1]),
            "demonstrations": {"instances": len(instances), "seeds": DEMO_SEEDS,
                               "generator_versions": {n: suite.version(n) for n in DEMO_SEEDS},
                               "control_steps": args.demo_steps,
                               "pairs": int(len(x)), **split},
            "dagger_rounds": rounds,
            "training": {"adam_steps": args.steps, "final": curve[-1], "collect_s": round(t_collect, 1),
                         "total_s": round(time.perf_counter() - t0, 1)}, "curve": curve}
    (args.out / "meta.json").write_text(json.dumps(meta, indent=1))
    plot(curve, args.out / "curve.png")
    print(json.dumps({"final": curve[-1], "out": str(args.out)}), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
