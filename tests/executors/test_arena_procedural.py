"""arena-procedural: what it understands, what it perceives, and its documented limits on physics."""

from dataclasses import replace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from adahvla_jax.worlds.tabletop.segment import make_arm_segment
from envs_mjx.panda import constants as C
from envs_mjx.panda import predicates as P
from envs_mjx.panda import suite
from envs_mjx.panda.batch import BatchConfig, PandaBatch
from executors.arena_procedural import LEVELS, SK, ArenaProcedural
from executors.arm import ArmIK
from executors.base import Context, Frames


def _inst(level, iid):
    return next(i for i in suite.load(level)["instances"] if i["id"] == iid)


def test_encode_follows_at_most_max_clauses():
    text = "Put the orange on the plate, put the egg in the drawer, then close the drawer."
    high, mid = ArenaProcedural(level="high"), ArenaProcedural(level="mid")
    h, m = high.encode(text), mid.encode(text)
    assert int(h["clauses"]) == int(m["clauses"]) == 3
    assert [tuple(o) for o in h["ops"][: h["n_ops"]]][::2] == [(SK["pick"], C.object_seg("orange"), 2),
                                                               (SK["pick"], C.object_seg("egg"), 2)]
    assert int(h["n_ops"]) == 4 and int(m["n_ops"]) == 2
    assert int(h["n_all"]) == int(m["n_all"]) == 5  # the whole program, for an all-clauses instance
    assert [tuple(o) for o in m["ops"][: m["n_all"]]] == [tuple(o) for o in h["ops"][: h["n_all"]]]
    assert int(high.encode("close the drawer, then dance")["n_all"]) == 1
    assert int(high.encode("close the drawer")["n_ops"]) == 1
    assert int(high.encode("dance")["n_ops"]) == 0
    with pytest.raises(ValueError, match="known: high, mid, low"):
        ArenaProcedural(level="best")


def test_all_clauses_is_drawn_per_instance_with_probability_p_all_clauses():
    keys = jax.random.split(jax.random.PRNGKey(5), 2000)
    for p in (0.0, 0.25, 1.0):
        ex = ArenaProcedural(replace(LEVELS["mid"], p_all_clauses=p))
        drawn = np.asarray(ex.init(2000, keys).all_clauses)
        assert abs(drawn.mean() - p) < 0.035, (p, drawn.mean())
    assert np.asarray(ArenaProcedural(level="high").init(4, keys[:4]).key).tolist() == np.asarray(keys[:4]).tolist()
    assert LEVELS["high"].p_all_clauses > LEVELS["mid"].p_all_clauses > LEVELS["low"].p_all_clauses > 0


def test_perceived_pick_targets_are_near_the_objects():
    insts = suite.load("arena-lh-l1")["instances"][:10]
    env = PandaBatch(BatchConfig(width=64, height=48), insts)  # the evaluator's table-top camera
    st = env.init()
    seg, depth, _ = env.frames_host(st)
    ex = ArenaProcedural(replace(LEVELS["high"], grasp_miss=0.0, grasp_miss_per_clause=0.0, width=64, height=48))
    s = ex.perceive(ex.init(len(insts), 0), Frames(jnp.asarray(seg), jnp.asarray(depth)), jnp.zeros(len(insts), bool))
    pos = P.object_positions(np.asarray(env.physics.qpos(st)))
    zeros = (jnp.zeros(len(insts)), jnp.zeros(len(insts)), jnp.zeros((len(insts), 2)))
    errs = []
    for k in range(C.N_OBJECTS):
        op = jnp.asarray([[SK["pick"], C.object_seg(i["objects"][k]["name"]), 2] for i in insts])
        target, visible, _ = ex._target(s, op, {"clauses": jnp.ones(len(insts))}, jnp.zeros((len(insts), 3)), zeros)
        assert bool(visible.all())
        errs.append(np.linalg.norm(np.asarray(target) - pos[:, k], axis=1))
    env.close()
    assert np.mean(errs) < 0.008 and np.max(errs) < 0.025, np.round(np.max(errs, 1), 3)


def test_perception_matches_per_object_means_and_looks_once_at_a_frame():
    insts = suite.load("arena-lh-l2")["instances"][:3]
    env = PandaBatch(BatchConfig(width=32, height=24), insts)
    seg, depth, _ = env.frames_host(env.init())
    env.close()
    ex = ArenaProcedural(replace(LEVELS["high"], width=32, height=24))
    fr = Frames(jnp.asarray(seg), jnp.asarray(depth))
    s0 = ex.init(len(insts), 0)
    s = ex.perceive(s0, fr, jnp.zeros(len(insts), bool))
    pts = np.asarray(ex._cam) + np.asarray(depth).reshape(len(insts), -1, 1) * np.asarray(ex._rays)
    flat = np.asarray(seg).reshape(len(insts), -1)
    for b in range(len(insts)):
        for code in np.unique(flat[b][flat[b] >= 0]):
            m = flat[b] == code
            np.testing.assert_allclose(np.asarray(s.centroid[b, code]), pts[b, m].mean(0), atol=1e-4)
            np.testing.assert_allclose(float(s.top[b, code]), pts[b, m, 2].max(), atol=1e-5)
            assert bool(s.seen[b, code])
    assert int(np.asarray(s.seen).sum()) == sum(len(np.unique(f[f >= 0])) for f in flat)
    # a frame flagged as seen before is not looked at again; a fresh one is
    look = jax.jit(lambda st, f: ex._look(st, f, jnp.zeros(len(insts), bool)))
    same = look(s0, fr.replace(fresh=jnp.asarray(False)))
    assert not bool(np.asarray(same.seen).any())
    again = look(s0, fr.replace(fresh=jnp.asarray(True)))
    np.testing.assert_array_equal(np.asarray(again.seen), np.asarray(s.seen))


def _run(inst, executor, text, decisions):
    """Roll one instance with a fixed query on the C engine: (qpos, stopped, failed) at the end."""
    env = PandaBatch(BatchConfig(), [inst])
    seg = make_arm_segment(env, executor, ArmIK())
    carry = seg.init(jax.random.split(jax.random.PRNGKey(0), 1))
    query = {k: v[None] for k, v in executor.encode(text).items()}
    for r in range(decisions):
        ctx = Context(refresh=np.array([r == 0]), new_query=np.array([r == 0]), n_frames=np.array([4], np.int32))
        carry, bd = seg.run(carry, query, ctx, np.ones(1, bool))
        if bd.stopped[0]:
            break
    env.close()
    return bd


def test_one_local_instruction_gets_done_and_it_stops():
    inst = _inst("arena-lh-l1", "l1-000")  # the blue block into the box, then the cucumber
    ex = ArenaProcedural(replace(LEVELS["high"], grasp_miss=0.0, grasp_miss_per_clause=0.0, place_sigma=0.0))
    bd = _run(inst, ex, inst["stages"][0]["text"], 12)
    tables = P.GoalTables.stack([P.compile_goals(inst)])
    assert bd.stopped[0] and not bd.failed[0]
    assert P.stages_now(bd.qpos, tables)[0, 0]


@pytest.mark.slow
def test_one_clause_unless_the_instance_follows_all_clauses():
    inst = _inst("arena-lh-l1", "l1-000")
    exact = dict(grasp_miss=0.0, grasp_miss_per_clause=0.0, place_sigma=0.0)
    one = _run(inst, ArenaProcedural(replace(LEVELS["mid"], p_all_clauses=0.0, **exact)), inst["instruction"], 12)
    tables = P.GoalTables.stack([P.compile_goals(inst)])
    assert one.stopped[0] and not one.failed[0]  # it stopped as if done, after the first clause
    assert P.stages_now(one.qpos, tables)[0].tolist()[:2] == [True, False]
    every = _run(inst, ArenaProcedural(replace(LEVELS["mid"], p_all_clauses=1.0, **exact)), inst["instruction"], 24)
    assert P.stages_now(every.qpos, tables)[0, 1]  # it went on to the second clause


def test_a_missed_grasp_fails_and_it_does_not_retry():
    inst = _inst("arena-lh-l1", "l1-000")
    ex = ArenaProcedural(replace(LEVELS["high"], grasp_miss=1.0, miss_offset=0.06))
    bd = _run(inst, ex, inst["stages"][0]["text"], 8)
    assert bd.stopped[0] and bd.failed[0]
    assert bd.skills[-1, 0] == SK["pick"]


def test_what_it_cannot_see_it_cannot_fetch():
    inst = next(i for i in suite.load("arena-lh-l2")["instances"]
                if "out of the drawer" in i["instruction"] and i["drawer"] == 0.0)
    ex = ArenaProcedural(level="high")
    bd = _run(inst, ex, inst["stages"][1]["text"], 6)  # the drawer is still closed
    assert bd.stopped[0] and bd.failed[0]
    assert bd.skills[-1, 0] == SK["idle"]  # it never started the pick
