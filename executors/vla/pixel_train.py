"""Train a pixel VLA (executors.vla.pixels) by behaviour cloning plus DAgger on rendered rollouts.

    python -m executors.vla.train --world nav --out runs/pixels_nav          # collect, train, save
    python -m executors.vla.train --world arm --backend mjx --out runs/pixels_arm
    python -m executors.vla.train --world nav --ship runs/pixels_nav         # into the package

Demonstrations are rollouts of the real engine (adahvla_jax.engine.Batch: sandboxed harness
workers, the world's segment, its renderer) on instances the suite generators draw with seeds of
their own (``DEMO_SEEDS``), never a suite's instances; navigation draws only the adapt and dev
splits' layout families, so the test split's room graphs stay unseen. The harness is the Initial
Harness (a quarter of the instances: the Single VLA, which sends the whole instruction) with the
error-free oracle reasoner, so the queries are the ones a harness sends. The executor is
executors.vla.teacher.Teacher: the procedural expert (navigation: navila-procedural following its
clauses in order, no random turns; table top: arena-procedural's skills with every limit switched
off) labels every executor call with its action; the student sees the RGB, the state and the tokens.

Round 0 the expert drives every instance (behaviour cloning). Each ``--dagger`` round r after it,
the student of the round before drives a fraction 1 - 0.5**r of the instances and the expert only
labels the states it reaches; the samples join the data set and training goes on from the current
weights. The validation set is a tenth of the instances (every sample of theirs held out).

Losses: navigation, cross-entropy of the expert's action (the chunk's one entry); table top, the
mean squared error of the chunk's 5 actions in units of their limits. Images are shifted by up to
``--shift`` pixels (edge padding) while training.

Writes into --out: ``checkpoint/`` (orbax), ``meta.json`` (data, rounds with the student's success
on its own rollouts, losses, machine), ``curve.png``.
"""

from __future__ import annotations

import argparse
import json
import platform
import shutil
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

WORLDS = {"nav": "navigation", "arm": "tabletop"}
DEMO_SEEDS = {"navigation": 31000, "tabletop": 32000}  # first generator seed; never a suite's
SINGLE_SHARE = 4  # every SINGLE_SHARE-th instance runs the Single VLA harness


# ---- instances -------------------------------------------------------------------------------

def _nav_draw(seed: int, per_layout: int = 4) -> tuple[list, list]:
    """Layouts of the adapt and dev splits' families (never the test split's), drawn with this
    seed, and ``per_layout`` instances in each, as the suite generator makes them."""
    from envs_mjx.go2 import suite
    families = sorted(set(suite.FAMILIES["adapt"]) | set(suite.FAMILIES["dev"]))
    layouts = [suite.make_layout(f"s{seed}-{f}-{k}", f, seed + 10 * i + k) for i, f in enumerate(families)
               for k in range(2)]
    rng, insts, attempts = np.random.default_rng(seed), [], 0
    count = dict.fromkeys(range(len(layouts)), 0)
    while len(insts) < per_layout * len(layouts) and attempts < 20_000:
        k = attempts % len(layouts)  # a layout that rarely gives an instance holds up no other
        attempts += 1
        if count[k] >= per_layout:
            continue
        inst = suite.make_instance(layouts[k], rng, f"s{seed}-{len(insts):03d}")
        if inst is not None and all(inst["instruction"] != i["instruction"] for i in insts):
            insts.append(inst)
            count[k] += 1
    return layouts, insts


def _arm_draw(seed: int) -> list:
    from envs_mjx.panda import suite
    out = []
    for k, name in enumerate(("arena-lh-l1", "arena-lh-l2")):
        out += [{**i, "id": f"s{seed}-{name}-{i['id']}"} for i in suite.generate(name, seed=seed + k)["instances"]]
    return out


def demo_suite(world: str, n: int, workers: int) -> dict:
    """A suite dict of ``n`` demonstration instances (the generator's, with seeds of their own)."""
    from concurrent.futures import ProcessPoolExecutor
    from multiprocessing import get_context
    per = 16 if world == "navigation" else 130  # fewer than a draw gives: n is reached
    seeds = [DEMO_SEEDS[world] + 10 * k for k in range(-(-n // per))]
    draw = _nav_draw if world == "navigation" else _arm_draw
    with ProcessPoolExecutor(max(1, min(workers, len(seeds))), mp_context=get_context("spawn")) as pool:
        draws = list(pool.map(draw, seeds))
    if world == "navigation":
        from envs_mjx.go2 import suite as nav
        base = nav.load()
        layouts = [lay for d in draws for lay in d[0]]
        instances = [i for d in draws for i in d[1]][:n]
        return {**{k: base[k] for k in ("version", "max_sim_seconds", "max_decisions")}, "layouts": layouts,
                "instances": instances, "seeds": seeds, "name": "navila-lh-demonstrations", "world": world}
    from envs_mjx.panda import suite as arm
    base = arm.load_l1()
    return {**{k: v for k, v in base.items() if k not in ("instances", "splits")},
            "instances": [i for d in draws for i in d][:n], "seeds": seeds, "name": "arena-lh-demonstrations",
            "world": world}


# ---- the teacher -----------------------------------------------------------------------------

def build(world: str, env_config, student_params=None):
    """(Teacher, PixelPolicy) for the world at the env config's camera."""
    from adahvla_jax.worlds import get_world, load
    from executors.openpi import openpi_executor
    from executors.vla.pixels import SPECS, PixelPolicy
    from executors.vla.teacher import Teacher
    policy = PixelPolicy(SPECS[world], student_params)
    student = openpi_executor(policy, load(get_world(world).policy_io))
    w, h = env_config.width, env_config.height
    if world == "navigation":
        from envs_mjx.go2 import constants as C
        from executors.navila_procedural import NavilaConfig, NavilaProcedural
        expert = NavilaProcedural(NavilaConfig(width=w, height=h, noise=0.0, p_ordered=1.0))
        return Teacher(expert, student, C.TICKS_PER_DECISION, 1), policy
    from envs_mjx.panda import constants as C
    from executors.arena_procedural import LEVELS, ArenaProcedural
    cfg = replace(LEVELS["high"], level="demo", max_clauses=8, grasp_miss=0.0, grasp_miss_per_clause=0.0,
                  place_sigma=0.0, width=w, height=h)
    return Teacher(ArenaProcedural(cfg), student, C.DECISION_STEPS, C.TICK_STEPS), policy


def rollouts(world: str, suite: dict, teacher, drive: np.ndarray, env_config, seed: int, bar: bool):
    """Roll every instance out once; returns (samples, outcomes). ``drive`` [B]: the expert drives."""
    import jax
    import jax.numpy as jnp
    from tqdm import tqdm

    from adahvla_jax.config import HarnessConfig, RolloutConfig
    from adahvla_jax.engine import Batch, Item
    from adahvla_jax.worlds import get_world, load
    from executors.vla.teacher import drained
    from harness.sandbox import revision_digest
    w = get_world(world)
    paths = {h: str(w.harnesses[h]) for h in ("initial", "single-vla")}
    digest = {h: revision_digest(Path(p).read_text()) for h, p in paths.items()}
    revisions = {digest[h]: p for h, p in paths.items()}
    oracle = load(w.reasoners["oracle"])(HarnessConfig(reasoner_error=0.0), seed, None)
    items = [Item(i["id"], digest["single-vla" if b % SINGLE_SHARE == SINGLE_SHARE - 1 else "initial"], i, 0)
             for b, i in enumerate(suite["instances"])]
    batch = Batch(items, suite, env_config, teacher, revisions, oracle, RolloutConfig(repeats=1, seed=seed))
    B, K = len(items), teacher.student.policy.spec.horizon
    E = teacher.config.frame_every
    data, es, frame = batch.carry
    mask = np.concatenate([drive, np.ones(len(batch.active) - B, bool)])
    batch.carry = (data, es.replace(drive=jnp.asarray(mask)), frame)
    parts = {"images": {c: [] for c in teacher.vision.cameras}, "state": [], "tokens": [], "labels": [], "group": []}
    try:
        batch.reset(suite["version"])
        with tqdm(total=batch.max_decisions, desc="rollouts", unit="boundary", disable=not bar, file=sys.stderr) as pb:
            for R in range(batch.max_decisions):
                if not batch.decide(R):
                    break
                rows = np.flatnonzero(batch.active[:B])
                batch.advance(R)
                data, es, frame = batch.carry
                images, state, tokens, labels = jax.device_get((es.images, es.state, es.tokens, es.labels))
                for f in range(teacher.frames_per_segment):
                    for c in images:
                        parts["images"][c].append(np.asarray(images[c])[rows, f])
                    parts["state"].append(np.asarray(state)[rows, f])
                    parts["tokens"].append(np.asarray(tokens)[rows])
                    parts["labels"].append(np.asarray(labels)[rows, f * E: f * E + K])
                    parts["group"].append(rows)
                batch.carry = (data, drained(es), frame)
                pb.update(1)
                pb.set_postfix(running=int(batch.active[:B].sum()))
        outcomes = batch.finish()
    finally:
        batch.close()
    cat = np.concatenate
    samples = {"images": {c: cat(v) for c, v in parts["images"].items()}, "state": cat(parts["state"]),
               "tokens": cat(parts["tokens"]), "labels": cat(parts["labels"]), "group": cat(parts["group"])}
    return samples, outcomes


# ---- fitting ---------------------------------------------------------------------------------

def fit(policy, data: dict, val: np.ndarray, params, steps: int, batch: int, lr: float, shift: int, seed: int,
        log_every: int = 200, step0: int = 0):
    """Adam from ``params`` on the samples not in ``val``; returns (params, curve)."""
    import jax
    import jax.numpy as jnp
    import optax

    from executors.vla.pixels import ARM_SCALE
    spec = policy.spec
    cams = list(spec.cameras)
    dev = lambda m: {"images": [jnp.asarray(data["images"][c][m]) for c in cams],  # noqa: E731
                     "state": jnp.asarray(data["state"][m]), "tokens": jnp.asarray(data["tokens"][m]),
                     "labels": jnp.asarray(data["labels"][m])}
    train, held = dev(~val), dev(val if val.any() else ~val)
    n = int((~val).sum())
    scale = jnp.asarray(ARM_SCALE)

    def loss_fn(p, d, idx, key):
        ims = [d["images"][k][idx] for k in range(len(cams))]
        if key is not None and shift:
            ims = [_shift(im, jax.random.fold_in(key, k), shift) for k, im in enumerate(ims)]
        out = policy.raw(p, ims, d["state"][idx], d["tokens"][idx])
        y = d["labels"][idx]
        if spec.discrete:
            logp = jax.nn.log_softmax(out, -1)
            ce = -jnp.take_along_axis(logp, y[..., None], -1).mean()
            return ce, (jnp.argmax(out, -1) == y).mean()
        err = (out - y / scale) ** 2
        return err.mean(), err[..., -1].mean()

    opt = optax.chain(optax.clip_by_global_norm(1.0), optax.adamw(optax.warmup_cosine_decay_schedule(
        0.0, lr, min(500, steps // 10 + 1), steps), weight_decay=1e-4))
    ost = opt.init(params)

    @jax.jit  # the data are arguments, never constants of the program
    def update(p, o, key, d):
        k1, k2 = jax.random.split(key)
        idx = jax.random.randint(k1, (batch,), 0, n)
        (loss, aux), g = jax.value_and_grad(loss_fn, has_aux=True)(p, d, idx, k2)
        up, o = opt.update(g, o, p)
        return optax.apply_updates(p, up), o, loss, aux

    evaluate = jax.jit(lambda p, d, idx: loss_fn(p, d, idx, None))
    eval_idx = jnp.arange(min(int(held["state"].shape[0]), 4096))
    metric = "accuracy" if spec.discrete else "gripper_mse"
    curve, key = [], jax.random.PRNGKey(seed)
    for i in range(steps):
        key, sub = jax.random.split(key)
        params, ost, loss, aux = update(params, ost, sub, train)
        if i % log_every == 0 or i == steps - 1:
            vl, va = evaluate(params, held, eval_idx)
            curve.append({"step": step0 + i, "train": float(loss), f"train_{metric}": float(aux), "val": float(vl),
                          f"val_{metric}": float(va)})
    return params, curve


def _shift(images, key, k: int):
    """Each image moved by up to k pixels in x and y (edge padding)."""
    import jax
    import jax.numpy as jnp
    b, h, w, c = images.shape
    padded = jnp.pad(images, ((0, 0), (k, k), (k, k), (0, 0)), mode="edge")
    off = jax.random.randint(key, (b, 2), 0, 2 * k + 1)
    return jax.vmap(lambda im, o: jax.lax.dynamic_slice(im, (o[0], o[1], 0), (h, w, c)))(padded, off)


def plot(curve: list, rounds: list, path: Path, discrete: bool) -> None:
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return
    metric = "accuracy" if discrete else "gripper_mse"
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.2))
    x = [c["step"] for c in curve]
    axes[0].semilogy(x, [c["train"] for c in curve], label="train")
    axes[0].semilogy(x, [c["val"] for c in curve], label="validation (held-out instances)")
    axes[0].set(xlabel="Adam step", ylabel="cross-entropy" if discrete else "MSE (action / limit)")
    axes[1].plot(x, [c[f"val_{metric}"] for c in curve], label=f"validation {metric.replace('_', ' ')}")
    for r in rounds[1:]:
        for ax in axes:
            ax.axvline(r["first_step"], color="grey", lw=0.8, ls=":")
    axes[1].set(xlabel="Adam step (dotted: DAgger rounds)")
    for ax in axes:
        ax.legend(fontsize=8)
    fig.suptitle("pixel VLA: behaviour cloning + DAgger")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def ship(run: Path, world: str) -> Path:
    from executors.vla.pixels import PARAMS, SPECS
    from executors.vla.train import ship as copy_run
    return copy_run(run, PARAMS / SPECS[world].checkpoint)


def save(out: Path, params, meta: dict) -> None:
    import orbax.checkpoint as ocp
    out.mkdir(parents=True, exist_ok=True)
    ck = (out / "checkpoint").resolve()
    if ck.exists():
        shutil.rmtree(ck)
    saver = ocp.StandardCheckpointer()
    saver.save(ck, params)
    saver.wait_until_finished()
    (out / "meta.json").write_text(json.dumps(meta, indent=1))
    plot(meta["curve"], meta["rounds"], out / "curve.png", meta["spec"]["action_dim"] == 10)


def _success(outcomes, drive: np.ndarray) -> dict:
    ok = np.array([bool(o.metrics.get("success")) for o in outcomes])
    return {"expert_driven": float(ok[drive].mean()) if drive.any() else None,
            "student_driven": float(ok[~drive].mean()) if (~drive).any() else None,
            "expert_n": int(drive.sum()), "student_n": int((~drive).sum())}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m executors.vla.train --world nav|arm", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--world", choices=sorted(WORLDS), required=True)
    ap.add_argument("--out", type=Path, help="run folder (default runs/pixels_<world>)")
    ap.add_argument("--backend", choices=("mujoco", "mjx"), default="mujoco",
                    help="physics for the rollouts: mjx on an accelerator, the C engine on a CPU host")
    ap.add_argument("--instances", type=int, default=256, help="demonstration instances (one rollout each a round)")
    ap.add_argument("--dagger", type=int, default=2, help="DAgger rounds after behaviour cloning (0: none)")
    ap.add_argument("--steps", type=int, default=6000, help="Adam steps of behaviour cloning")
    ap.add_argument("--round-steps", type=int, default=3000, help="Adam steps after each DAgger round")
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--shift", type=int, default=3, help="pixels of random image shift while training (0: none)")
    ap.add_argument("--size", type=int, default=0, help="camera width = height (0: the shipped spec's)")
    ap.add_argument("--channels", type=int, default=0, help="first convolution's channels (0: the spec's 32)")
    ap.add_argument("--workers", type=int, default=0, help="processes drawing instances (0: one per core)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-progress", "--no-bar", dest="no_bar", action="store_true", help="no progress bars")
    ap.add_argument("--ship", type=Path, metavar="RUN_DIR", help="copy RUN_DIR's checkpoint into the package and exit")
    args = ap.parse_args(argv)
    world = WORLDS[args.world]
    if args.ship:
        print(f"shipped: {ship(args.ship, world)}")
        return 0
    import os

    from envs_mjx.jax_setup import prepare_jax
    prepare_jax()
    import jax

    from adahvla_jax.config import EnvConfig
    from adahvla_jax.worlds import get_world, with_camera
    from executors.vla import pixels
    if args.size or args.channels:
        spec = pixels.SPECS[world]
        pixels.SPECS[world] = replace(spec, size=(args.size,) * 2 if args.size else spec.size,
                                      channels=args.channels or spec.channels)
    out = args.out or Path(f"runs/pixels_{args.world}")
    t0 = time.perf_counter()
    w = get_world(world)
    suite = demo_suite(world, args.instances, args.workers or os.cpu_count() or 1)
    env_config = with_camera(EnvConfig(suite=next(iter(w.suites)), backend=args.backend), w)
    teacher, policy = build(world, env_config)
    B = len(suite["instances"])
    rng = np.random.default_rng(args.seed)
    val_groups = rng.choice(B, max(1, B // 10), replace=False)
    print(f"{B} demonstration instances drawn in {time.perf_counter() - t0:.0f} s; backend {args.backend} "
          f"on {jax.devices()[0].device_kind}", flush=True)
    data, rounds, curve, params = None, [], [], policy.params
    for r in range(args.dagger + 1):
        tr = time.perf_counter()
        drive = np.ones(B, bool) if r == 0 else rng.random(B) < 0.5 ** r
        teacher.params = params
        samples, outcomes = rollouts(world, suite, teacher, drive, env_config, args.seed + r, not args.no_bar)
        t_roll = time.perf_counter() - tr
        data = samples if data is None else {
            "images": {c: np.concatenate([data["images"][c], samples["images"][c]]) for c in data["images"]},
            **{k: np.concatenate([data[k], samples[k]]) for k in ("state", "tokens", "labels", "group")}}
        val = np.isin(data["group"], val_groups)
        steps = args.steps if r == 0 else args.round_steps
        tf = time.perf_counter()
        params, c = fit(policy, data, val, params, steps, args.batch, args.lr, args.shift, args.seed + r,
                        step0=curve[-1]["step"] + 1 if curve else 0)
        rounds.append({"round": r, "driver": "expert" if r == 0 else f"student on {(~drive).mean():.0%}",
                       "samples": int(len(samples["state"])), "samples_total": int(len(data["state"])),
                       "success": _success(outcomes, drive), "rollout_s": round(t_roll, 1),
                       "fit_s": round(time.perf_counter() - tf, 1), "first_step": c[0]["step"], "final": c[-1]})
        curve += c
        print(json.dumps({k: rounds[-1][k] for k in ("round", "samples_total", "success", "rollout_s", "fit_s",
                                                     "final")}), flush=True)
        meta = {"model": "PixelVLA", "spec": {"size": list(policy.spec.size), "horizon": policy.spec.horizon,
                                              "action_dim": policy.spec.action_dim, "cameras": list(policy.spec.cameras),
                                              "channels": policy.spec.channels},
                "demonstrations": {"instances": B, "generator_seeds": suite["seeds"],
                                   "val_instances": int(len(val_groups)), "reasoner": "oracle, error 0",
                                   "harnesses": f"initial; single-vla on every {SINGLE_SHARE}th instance",
                                   "backend": args.backend},
                "rounds": rounds, "training": {"batch": args.batch, "lr": args.lr, "shift": args.shift,
                                               "total_s": round(time.perf_counter() - t0, 1)},
                "machine": {"device": jax.devices()[0].device_kind,
                            "host": platform.processor() or platform.machine()}, "curve": curve}
        save(out, jax.device_get(params), meta)  # after every round: a run cut short keeps its last
    print(json.dumps({"out": str(out), "final": curve[-1], "total_s": meta["training"]["total_s"]}), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
