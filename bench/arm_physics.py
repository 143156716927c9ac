"""What each part of the table-top physics costs on MJX: the raw ceiling of the Panda scene under
physics-budget variants, each with a check that the objects still rest where they were put.

    python -m bench.arm_physics --batch 4096 --out $OUT                  # on a GPU
    python -m bench.arm_physics --batch 16 --steps 20 --variants base condim6-iters5   # a quick CPU look

Every variant starts from the shipped scene (``envs_mjx.panda.world.build_model``) with the
suite's per-instance layouts, holds the home pose and steps ``--steps`` control steps of physics
(``nsub`` physics steps each). Reported per variant: physics steps/s (batch x steps / s, compile
apart), the contact and constraint-row counts MJX allocates, and the rest check: how far objects
moved (p95 / max over objects and instances, mm), and NaN instances. A variant changes only the
model handed to ``mjx.put_model``; ``no-box-box`` and ``no-contact`` are diagnostics (they drop
every box-box pair, or every contact: objects fall through the table), the rest are candidate
settings. Results are appended to the JSON after each variant, so a run that is cut short keeps
what it measured.

``--expert`` adds what a variant does to the tasks: the oracle expert (``executors.arena_expert``)
on all 50 instances of each level, on the C engine (which honours condim, damping and solver
iterations, and ignores MJX's pair and contact caps) or, with ``--expert-backend mjx``, on MJX
(which honours the caps too; slow on a CPU); ``--expert-only`` skips the MJX timing.
"""

from __future__ import annotations

import argparse
import copy
import json
from pathlib import Path

import mujoco
import numpy as np

from bench.common import median, now, prepare_jax
from envs_mjx.panda import constants as C


def _numeric(m: mujoco.MjModel, name: str, value: float) -> None:
    m.numeric_data[m.numeric_adr[m.numeric(name).id]] = value


def _object_condim(dim: int):
    def apply(m, slots):
        m.geom_condim[list(slots.object_geom)] = dim
    return apply


def _solver(iterations: int, ls: int):
    def apply(m, slots):
        m.opt.iterations, m.opt.ls_iterations = iterations, ls
    return apply


def _spin_damping(damping: float):
    def apply(m, slots):
        from envs_mjx.panda.world import set_spin_damping
        set_spin_damping(m, damping)
    return apply


def _no_box_box(m, slots):
    box = mujoco.mjtGeom.mjGEOM_BOX
    for g in range(m.ngeom):  # objects keep their pairs with everything that is not a box
        if m.geom_type[g] == box and g not in slots.object_geom:
            m.geom_conaffinity[g] &= ~C.BIT_OBJECT
    for g in slots.object_geom:
        if m.geom_type[g] == box:
            m.geom_contype[g] = 0


def _no_contact(m, slots):
    m.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT


def _cg(m, slots):
    m.opt.solver = mujoco.mjtSolver.mjSOL_CG


def _pairs8(m, slots):
    _numeric(m, "max_geom_pairs", 8)


def _contacts16(m, slots):
    _numeric(m, "max_contact_points", 16)


VARIANTS = {
    "base": [],
    # the earlier table-top scene: condim 6 (rolling friction), no damping, 5 iterations
    "condim6-iters5": [_object_condim(6), _spin_damping(0.0), _solver(5, 8)],
    "undamped": [_spin_damping(0.0)],  # condim 3 alone: released fruit rolls on
    "iters5": [_solver(5, 8)],
    "iters1": [_solver(1, 4)],
    "elliptic": [lambda m, s: setattr(m.opt, "cone", mujoco.mjtCone.mjCONE_ELLIPTIC)],
    "pairs8": [_pairs8],
    "contacts16": [_contacts16],
    "no-box-box": [_no_box_box],
    "no-contact": [_no_contact],
    "ls3": [_solver(3, 3)],
    "cg10": [_solver(10, 5), _cg],
    "condim6-pairs8-contacts16-iters3": [_object_condim(6), _spin_damping(0.0), _pairs8, _contacts16],
    "lean": [_pairs8, _contacts16],  # MJX's caps halved (MJX oracle L2 72 %, as with pairs8 alone)
}


def variant_scene(name: str):
    """(MjModel, Slots): the shipped table-top scene with variant ``name`` applied to a copy."""
    from envs_mjx.panda import world
    base, slots = world.build_model()
    m = copy.deepcopy(base)
    for tweak in VARIANTS[name]:
        tweak(m, slots)
    return m, slots


def expert_check(name: str, suites=("arena-lh-l1", "arena-lh-l2"), backend: str = "mujoco") -> dict:
    """The oracle expert's success and stage rates on every instance of each suite."""
    from envs_mjx.panda import suite
    from envs_mjx.panda.batch import BatchConfig, PandaBatch
    from executors.arena_expert import run_expert
    scene, out = variant_scene(name), {}
    for s in suites:
        t = now()
        batch = PandaBatch(BatchConfig(backend=backend, width=8, height=6), suite.load(s)["instances"], scene=scene)
        try:  # closed: C-engine thread pools left open stalled a later MJX run (XLA CPU)
            res = run_expert(batch)
        finally:
            batch.close()
        out[s] = {"success_rate": float(np.mean(res["success"])), "n": int(len(res["success"])),
                  "stage_rate": float(res["stages_done"].sum() / max(1, res["n_stages"].sum())),
                  "backend": backend, "wall_s": now() - t}
    return out


def measure(name: str, batch: int, steps: int, reps: int, suite_name: str) -> dict:
    import jax
    import jax.numpy as jnp
    from mujoco import mjx

    from adahvla_jax.worlds import load_suite
    from envs_mjx.panda import world
    from envs_mjx.panda.batch import make_camera
    from envs_mjx.physics import MjxPhysics

    base, _ = world.build_model()
    m, slots = variant_scene(name)
    pool = load_suite(suite_name)["instances"]
    per = [world.instance_arrays(base, slots, pool[b % len(pool)]) for b in range(batch)]
    fields = {k: np.stack([p[0][k] for p in per]) for k in world.LAYOUT_FIELDS}
    qpos0 = np.stack([p[2] for p in per])
    phys = MjxPhysics(m, fields, make_camera(slots, "agentview", 8, 6))
    nsub = max(1, round(C.CONTROL_DT / m.opt.timestep))
    data = jax.jit(phys.init)(phys.model, qpos0)
    u = jnp.asarray(np.tile(world.HOME_CTRL, (batch, 1)), jnp.float32)
    prog = jax.jit(lambda md, d: jax.lax.fori_loop(0, steps, lambda _, x: phys.step(md, x, u, nsub), d))
    t = now()
    out = jax.block_until_ready(prog(phys.model, data))
    compile_s = now() - t
    times = []
    for _ in range(reps):
        t = now()
        jax.block_until_ready(prog(phys.model, data))
        times.append(now() - t)
    adr = np.asarray(slots.object_qadr)[:, None] + np.arange(3)
    q0, q1 = qpos0[:, adr], np.asarray(out.qpos)[:, adr]
    moved = np.linalg.norm(q1 - q0, axis=-1) * 1000.0  # [B, objects] mm
    bad = ~np.isfinite(moved).all(axis=1)
    ok = moved[~bad]
    d0 = mjx.make_data(mjx.put_model(m))
    impl = getattr(d0, "_impl", d0)
    return {"variant": name, "batch": batch, "control_steps": steps, "physics_steps": steps * nsub,
            "steps_per_s": batch * steps * nsub / median(times), "compile_s": compile_s, "run_s": times,
            "ncon": int(impl.contact.dist.shape[0]), "nefc": int(impl.efc_J.shape[0]),
            "iterations": int(m.opt.iterations), "ls_iterations": int(m.opt.ls_iterations),
            "cone": "elliptic" if m.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC else "pyramidal",
            "rest_moved_mm": {"p95": float(np.percentile(ok, 95)) if ok.size else None,
                              "max": float(ok.max()) if ok.size else None},
            "nan_instances": int(bad.sum())}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batch", type=int, default=4096)
    ap.add_argument("--steps", type=int, default=40, help="control steps held per timed run (20 Hz)")
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--suite", default="arena-lh-l2")
    ap.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS), metavar="NAME",
                    help=f"of: {', '.join(VARIANTS)}")
    ap.add_argument("--out", type=Path, default=Path("bench/results"))
    ap.add_argument("--expert", action="store_true", help="also the oracle expert's success per variant (on --expert-backend)")
    ap.add_argument("--expert-only", action="store_true", help="only the oracle expert's success, no MJX timing")
    ap.add_argument("--expert-backend", choices=("mujoco", "mjx"), default="mujoco",
                    help="physics the oracle expert runs on (mjx honours the MJX-only pair and contact caps)")
    args = ap.parse_args(argv)
    prepare_jax()
    from bench.common import device_info
    from bench.throughput import slug
    info = device_info()
    name = info["device_kind"] if info["platform"] == "gpu" else info["cpu_model"]
    args.out.mkdir(parents=True, exist_ok=True)
    tag = "" if args.expert_backend == "mujoco" else f"_{args.expert_backend}"
    path = args.out / (f"{slug(name)}_panda_physics_expert{tag}.json" if args.expert_only
                       else f"{slug(name)}_mjx_panda_physics_B{args.batch}.json")
    rec = {"device": info, "suite": args.suite, "batch": args.batch, "variants": []}
    for v in args.variants:
        r = {"variant": v} if args.expert_only else measure(v, args.batch, args.steps, args.reps, args.suite)
        if args.expert or args.expert_only:
            r["expert"] = expert_check(v, backend=args.expert_backend)
        rec["variants"].append(r)
        path.write_text(json.dumps(rec, indent=1))
        print(json.dumps({k: r[k] for k in ("variant", "steps_per_s", "compile_s", "ncon", "nefc",
                                              "rest_moved_mm", "nan_instances", "expert") if k in r}), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
