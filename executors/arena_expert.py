"""Oracle expert for the arena-lh suites: ground-truth targets, scripted skills, real physics.

``plan(instance)`` turns an instance's stage goals into a skill sequence; ``run_expert`` executes
it on a ``PandaBatch`` (either backend) with targets read from the true state (object centres,
place surfaces, the drawer's handle), up to 600 control steps, and scores the final state with
``predicates.success`` and the latched stage progress. It measures whether the skills work, and
its per-step actions / qpos are behaviour-cloning demonstrations (observation-free: render frames
from the qpos afterwards).

    python -m executors.arena_expert --suite arena-lh-l1 --split test [--backend mujoco] [--out r.json]

Measured (C engine, test split, 2-core CPU; docs/results.md): L1 92.5 % success (97.9 % of
stages), L2 (version 2) 95.0 % (95.6 %). Of its two L2 losses, one is a peach whose pick failed three
times, the other a cucumber lifted out of the drawer, whose plan ran to its end with the stages
undone.

Limits: a failed skill is retried from its pick (MAX_RETRIES times), then the instance stops; a
"take it out" goal without a destination puts the object on the nearest free table spot.
"""

from __future__ import annotations

import argparse
import json
import math
import time

import numpy as np

from envs_mjx.panda import constants as C
from envs_mjx.panda import predicates as P

MAX_RETRIES = 2
DRAWER_PLACE_DX = -0.03  # drawer drops land nearer its open front (clear of the cabinet top)
SETTLE_STEPS = 10


def plan(instance: dict) -> list[tuple]:
    """[(skill, subject object or None, place name or None)] achieving the stages in order."""
    steps, where = [], {}
    drawer_open = instance.get("drawer", 0.0) >= C.OPEN_THRESHOLD

    def ensure_open():
        nonlocal drawer_open
        if not drawer_open:
            steps.append(("open_drawer", None, None))
            drawer_open = True

    def move(obj, place):
        if place == "drawer":
            ensure_open()
        steps.extend([("pick", obj, None), ("place", obj, place)])
        where[obj] = place

    for stage in instance["stages"]:
        placed = set()
        for pred in stage["goal"]:
            if pred[0] == "Open":
                ensure_open()
            elif pred[0] == "Closed" and drawer_open:
                steps.append(("close_drawer", None, None))
                drawer_open = False
            elif pred[0] in ("On", "In") and where.get(pred[1]) != pred[2]:
                move(pred[1], pred[2])
                placed.add(pred[1])
        for pred in stage["goal"]:
            if pred[0] == "Not" and pred[1][1] not in placed and where.get(pred[1][1]) in (None, pred[1][2]):
                move(pred[1][1], "table")
    return steps


def _yaw(kind: str, quat) -> float:
    """Grasp yaw (fingers' closing direction) for an object slot of this kind at this pose."""
    w, x, y, z = quat
    if kind == "capsule":  # across the capsule's axis (its local z)
        ax = np.array([2 * (x * z + w * y), 2 * (y * z - w * x)])
        a = math.atan2(ax[1], ax[0]) + math.pi / 2
        period = math.pi
    elif kind == "box":
        a, period = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)), math.pi / 2
    else:
        return 0.0
    return (a + period / 2) % period - period / 2


def _free_spot(qpos_b, inst, avoid_xy):
    """A table spot away from objects, containers and the cabinet, nearest to avoid_xy's object."""
    objs = P.object_positions(qpos_b[None])[0, :, :2]
    best, best_d = None, 1e9
    for x in np.linspace(C.WORK_X[0] + 0.03, C.WORK_X[1] - 0.03, 12):
        for y in np.linspace(C.WORK_Y[0] + 0.03, C.WORK_Y[1] - 0.03, 16):
            if not C.REACH[0] + 0.05 <= math.hypot(x, y) <= C.REACH[1] - 0.06:
                continue
            if np.min(np.hypot(objs[:, 0] - x, objs[:, 1] - y)) < 0.09:
                continue
            if any(math.hypot(x - cx, y - cy) < 0.16 for cx, cy in inst["containers"].values()):
                continue
            d = math.hypot(x - avoid_xy[0], y - avoid_xy[1])
            if d < best_d:
                best, best_d = (x, y), d
    return np.array([*(best if best else (0.35, 0.30)), 0.0])


def handle_pos(qpos):
    """[B, 3] centre of the drawer's handle bar from qpos [B, nq]."""
    from executors.skills import HANDLE_X_CLOSED
    q = P.drawer_slide(qpos)
    return np.stack([HANDLE_X_CLOSED - q, np.full_like(q, C.CABINET_POS[1]),
                     np.full_like(q, C.DRAWER_FLOOR_Z + C.DRAWER_WALL_H / 2)], -1)


def _target(step, qpos_b, inst, goals_b, table_spot):
    skill, obj, place = step
    slot = {o["name"]: k for k, o in enumerate(inst["objects"])}
    if skill == "pick":
        return P.object_positions(qpos_b[None])[0, slot[obj]]
    if skill == "place":
        if place == "table":
            return table_spot
        pl = P.places(qpos_b[None], goals_b)[0]
        idx = P.PLACES.index(place) if place in P.PLACES else len(P.PLACES) + slot[place]
        cx, cy, _, _, floor, _ = pl[idx]
        return np.array([cx + (DRAWER_PLACE_DX if place == "drawer" else 0.0), cy, floor])
    return handle_pos(qpos_b[None])[0]


def _goals_row(goals, b):
    return P.GoalTables(*(getattr(goals, f)[b:b + 1] for f in P.GoalTables.__dataclass_fields__))


def make_step_fn():
    """The jitted per-step function: skills then IK, (state, skill, target, start, yaw, qpos, qvel)
    -> (state, action [B, 7], ctrl [B, 8], done, failed)."""
    import jax
    from executors import arm, skills
    ik = arm.ArmIK()

    def step(state, skill, target, start, yaw, qpos, qvel):
        pos, rot = arm.ee_pose(qpos)
        state, action, done, failed = skills.skill_step(state, skill, target, start, pos, rot,
                                                        arm.finger_width(qpos), yaw)
        return state, action, ik.ctrl(action, qpos, qvel), done, failed
    return jax.jit(step)


def run_expert(batch, max_steps: int = C.MAX_STEPS, record: bool = False, step_fn=None, plans=None) -> dict:
    """Run the expert on every instance of a PandaBatch; per instance: success, stages done,
    steps used, skill failures; with record, actions [T, B, 7] and qpos [T + 1, B, nq] too.
    ``plans`` (one skill list per instance) replaces ``plan(instance)``."""
    import jax.numpy as jnp
    from executors import skills
    insts, B = batch.instances, batch.batch
    plans = [plan(i) for i in insts] if plans is None else plans
    kinds = [k for _, k in C.OBJECT_SLOTS]
    step_fn = step_fn or make_step_fn()
    phys = batch.physics
    mjx = batch.config.backend == "mjx"
    if mjx:  # one compiled program per physics call (the caller's jit of this loop is Python)
        import jax
        mstep = jax.jit(phys.step, static_argnums=(3,))
        state_p = jax.jit(phys.init)(phys.model, batch.qpos0)
    else:
        state_p = phys.init(batch.qpos0)
    host = lambda x: np.asarray(x, np.float64)  # noqa: E731
    qpos = host(phys.qpos(state_p))
    ss = skills.skill_init(B)
    ptr, retries, failures = np.zeros(B, int), np.zeros(B, int), np.zeros(B, int)
    start = np.ones(B, bool)
    stopped = np.array([len(p) == 0 for p in plans])
    finished_at = np.full(B, -1)
    spots = np.zeros((B, 3))
    stage_done = np.zeros((B, P.MAX_STAGES), bool)
    actions, traj = [], [qpos] if record else None
    skill_ids = np.zeros(B, np.int32)
    yaw = np.zeros(B, np.float32)
    log = [[] for _ in range(B)]  # (step, skill, phase) of every skill failure
    t = 0
    for t in range(max_steps):
        targets = np.zeros((B, 3), np.float32)
        for b in range(B):
            if stopped[b]:
                skill_ids[b] = skills.IDLE
                continue
            st = plans[b][ptr[b]]
            if start[b]:
                skill_ids[b] = skills.SKILLS.index(st[0])
                if st[0] == "pick":
                    k = [o["name"] for o in insts[b]["objects"]].index(st[1])
                    a = batch.slots.object_qadr[k]
                    yaw[b] = _yaw(kinds[k], qpos[b, a + 3:a + 7])
                if st[0] == "place" and st[2] == "table":
                    k = [o["name"] for o in insts[b]["objects"]].index(st[1])
                    spots[b] = _free_spot(qpos[b], insts[b], P.object_positions(qpos[b][None])[0, k])
            targets[b] = _target(st, qpos[b], insts[b], _goals_row(batch.goals, b), spots[b])
        start_now = start & ~stopped
        ss, action, ctrl, done, failed = step_fn(ss, jnp.asarray(skill_ids), jnp.asarray(targets),
                                                 jnp.asarray(start_now | stopped), jnp.asarray(yaw),
                                                 jnp.asarray(qpos, jnp.float32), jnp.asarray(host(phys.qvel(state_p)), jnp.float32))
        start[:] = False
        state_p = mstep(phys.model, state_p, ctrl, batch.nsub) if mjx else phys.step(state_p, np.asarray(ctrl), batch.nsub)
        qpos = host(phys.qpos(state_p))
        if record:
            actions.append(np.asarray(action))
            traj.append(qpos)
        stage_done = P.advance_stages(stage_done, P.stages_now(qpos, batch.goals), batch.goals)
        done, failed, phase = np.asarray(done), np.asarray(failed), np.asarray(ss.phase)
        for b in np.flatnonzero(~stopped & (done | failed)):
            if failed[b]:
                failures[b] += 1
                log[b].append((t, plans[b][ptr[b]][0], int(phase[b])))
                retries[b] += 1
                if retries[b] > MAX_RETRIES:
                    stopped[b] = True
                    continue
                if plans[b][ptr[b]][0] == "place":
                    ptr[b] -= 1  # pick it up again
            else:
                ptr[b] += 1
                retries[b] = 0
            if ptr[b] >= len(plans[b]):
                stopped[b] = True
                finished_at[b] = t + 1
            else:
                start[b] = True
        if stopped.all() and t + 1 >= finished_at.max() + SETTLE_STEPS:
            break
    ok = P.success(qpos, batch.goals)
    out = {"success": ok, "stages_done": stage_done.sum(1), "n_stages": batch.goals.stage_used.sum(1),
           "steps": np.where(finished_at > 0, finished_at, t + 1), "skill_failures": failures, "failure_log": log,
           "plan_done": finished_at > 0, "final_qpos": qpos}
    if record:
        out["actions"] = np.stack(actions)
        out["qpos"] = np.stack(traj)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--suite", default="arena-lh-l1")
    ap.add_argument("--split", default="test", help="test | adapt | dev | all")
    ap.add_argument("--backend", default="mujoco")
    ap.add_argument("--limit", type=int, default=0, help="first N instances only")
    ap.add_argument("--out", default="")
    args = ap.parse_args(argv)
    from envs_mjx.jax_setup import prepare_jax
    prepare_jax()
    from envs_mjx.panda import suite
    from envs_mjx.panda.batch import BatchConfig, PandaBatch
    data = suite.load(args.suite)
    ids = set(data["splits"][args.split]) if args.split != "all" else None
    insts = [i for i in data["instances"] if ids is None or i["id"] in ids]
    insts = insts[:args.limit] if args.limit else insts
    batch = PandaBatch(BatchConfig(backend=args.backend, width=8, height=6), insts)
    t0 = time.perf_counter()
    res = run_expert(batch)
    wall = time.perf_counter() - t0
    rows = [{"id": i["id"], "success": bool(res["success"][b]), "stages_done": int(res["stages_done"][b]),
             "n_stages": int(res["n_stages"][b]), "steps": int(res["steps"][b]),
             "skill_failures": int(res["skill_failures"][b]), "failure_log": res["failure_log"][b],
             "plan": plan(i)} for b, i in enumerate(insts)]
    summary = {"suite": args.suite, "split": args.split, "backend": args.backend, "n": len(insts),
               "success_rate": float(np.mean(res["success"])),
               "stage_rate": float(res["stages_done"].sum() / max(1, res["n_stages"].sum())),
               "wall_s": round(wall, 1), "instances": rows}
    print(f"{args.suite}/{args.split} on {args.backend}: success {summary['success_rate']:.1%} "
          f"({int(np.sum(res['success']))}/{len(insts)}), stages {summary['stage_rate']:.1%}, {wall:.0f} s")
    if args.out:
        with open(args.out, "w") as f:
            json.dump(summary, f, indent=1)
    return summary


if __name__ == "__main__":
    main()
