"""The Panda world: builds on both engines, few contact pairs, every suite instance at rest."""

import gc

import numpy as np
import pytest

from envs_mjx.panda import constants as C
from envs_mjx.panda import predicates as P
from envs_mjx.panda import suite, world
from envs_mjx.panda.batch import BatchConfig, PandaBatch


def test_model_builds_on_both_engines():
    from mujoco import mjx
    m, s = world.build_model()
    assert (m.nq, m.nu) == (9 + 7 * C.N_OBJECTS + 1, 8)
    mx = mjx.put_model(m)
    assert mx.nq == m.nq and mx.ngeom == m.ngeom


def test_contact_pairs_are_few_and_never_robot_links():
    m, s = world.build_model()
    pairs = world.contact_pairs(m)
    assert len(pairs) < 200
    gripper = {m.geom(n).id for n in ("hand_capsule", "left_finger_pad", "right_finger_pad")}
    objects = set(s.object_geom)
    for a, b in pairs:  # every pair involves an object, or the gripper against table/drawer
        assert a in objects or b in objects or (gripper & {a, b}), (m.geom(a).name, m.geom(b).name)
    robot_bodies = set(range(m.body("link0").id, m.body("right_finger").id + 1))
    assert not [p for p in pairs if {m.geom_bodyid[p[0]], m.geom_bodyid[p[1]]} <= robot_bodies]


def _outside_the_pools() -> list:
    """Both suites' instances outside the 260-instance adaptation pools."""
    out = []
    for name in ("arena-lh-l1", "arena-lh-l2"):
        d = suite.load(name)
        in_pool = set(d["splits"]["adapt"])
        out += [i for i in d["instances"] if i["id"] not in in_pool]
    return out


@pytest.fixture(scope="module")
def everything():
    b = PandaBatch(BatchConfig(width=16, height=12), _outside_the_pools())
    yield b
    b.close()


def _rest(b) -> None:
    s = b.init()
    q0 = b.physics.qpos(s).copy()
    for _ in range(20):  # 1 s holding the home pose
        s = b.physics.step(s, b.home_ctrl, b.nsub)
    assert np.isfinite(s).all()
    q = b.physics.qpos(s)
    drift = np.linalg.norm(P.object_positions(q) - P.object_positions(q0), axis=-1)
    assert drift.max() < 0.01, "an object was placed overlapping something"
    assert not P.success(q, b.goals).any()


@pytest.mark.slow
def test_the_adaptation_pools_rest_and_start_unsolved():
    """A quarter of the 520 pool instances (every fourth of each pool's family-balanced order), 65
    to a batch: the generator's placement rules are the ones every instance checked here obeys, and
    the data file is the generator's output (test_panda_suite)."""
    pool = []
    for name in ("arena-lh-l1", "arena-lh-l2"):
        d = suite.load(name)
        by_id = {i["id"]: i for i in d["instances"]}
        pool += [by_id[i] for i in d["splits"]["adapt"][::4]]
    for k in range(0, len(pool), 65):
        b = PandaBatch(BatchConfig(width=16, height=12), pool[k:k + 65])
        try:
            _rest(b)
        finally:
            b.close()
            del b
            gc.collect()


def test_instances_rest_and_start_unsolved(everything):
    _rest(everything)


def test_instances_differ_through_fields(everything):
    b = everything
    pos = np.stack([m.body_pos[b.slots.container_body[0]] for m in b.physics.models])
    assert len({p.tobytes() for p in pos}) > 40
    sizes = np.stack([m.geom_size[b.slots.object_geom[0]] for m in b.physics.models])
    assert len({p.tobytes() for p in sizes}) > 1


def test_camera_sees_the_scene(everything):
    b = everything
    s = b.init()
    seg, depth, gid = b.frames_host(s)
    assert seg.shape == (b.batch, 12, 16) and depth.shape == seg.shape
    assert (seg == C.SEG_TABLE).any(axis=(1, 2)).all()
    assert (seg >= C.SEG_OBJECT_BASE).any(axis=(1, 2)).mean() > 0.9
    assert b.rgb(gid, depth).shape == (b.batch, 12, 16, 3)


def test_a_batch_runs_the_scene_it_is_given():
    import copy
    base, slots = world.build_model()
    variant = copy.deepcopy(base)
    variant.geom_condim[list(slots.object_geom)] = 6  # the shipped scene has 3
    insts = suite.load("arena-lh-l1")["instances"][:2]
    b = PandaBatch(BatchConfig(width=8, height=6), insts, scene=(variant, slots))
    try:
        assert b.model is variant
        for m in b.physics.models:  # what the C engine steps, instance by instance
            assert (m.geom_condim[list(slots.object_geom)] == 6).all()
    finally:
        b.close()
