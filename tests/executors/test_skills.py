"""Scripted skills on real physics (C engine): a pick-and-place and a drawer open/close."""

import numpy as np
import pytest

from envs_mjx.panda import constants as C
from envs_mjx.panda import predicates as P
from envs_mjx.panda import suite
from envs_mjx.panda.batch import BatchConfig, PandaBatch
from executors import arena_expert as E
from executors import skills


@pytest.fixture(scope="module")
def step_fn():
    return E.make_step_fn()


def _batch(suite_name, iid):
    inst = next(i for i in suite.load(suite_name)["instances"] if i["id"] == iid)
    return PandaBatch(BatchConfig(width=8, height=6), [inst]), inst


def test_plan_covers_goal_kinds():
    l2 = {i["id"]: i for i in suite.load("arena-lh-l2")["instances"]}
    assert [s[0] for s in E.plan(l2["l2-005"])] == ["open_drawer", "pick", "place", "close_drawer", "pick", "place"]
    assert E.plan(l2["l2-002"])[:2] == [("pick", "mango", None), ("place", "mango", "table")]
    assert [s[0] for s in E.plan(l2["l2-000"])][-1] == "close_drawer"  # starts open: no open_drawer
    assert "open_drawer" not in [s[0] for s in E.plan(l2["l2-000"])]


def test_first_pick_and_place(step_fn):
    b, inst = _batch("arena-lh-l1", "l1-000")  # blue block into the box
    first = E.plan(inst)[:2]
    assert first == [("pick", "blue block", None), ("place", "blue block", "box")]
    r = E.run_expert(b, max_steps=250, plans=[first], step_fn=step_fn)
    assert r["plan_done"][0] and r["skill_failures"][0] == 0
    assert r["steps"][0] < 160  # about 7 s
    assert P.stages_now(r["final_qpos"], b.goals)[0, 0]
    b.close()


def test_drawer_open_then_close(step_fn):
    b, _ = _batch("arena-lh-l2", "l2-005")  # the drawer starts closed
    plans = [[("open_drawer", None, None), ("close_drawer", None, None)]]
    r = E.run_expert(b, max_steps=300, plans=plans, record=True, step_fn=step_fn)
    slide = P.drawer_slide(r["qpos"][:, 0])
    assert slide.max() >= C.OPEN_THRESHOLD + 0.04
    assert r["plan_done"][0] and slide[-1] <= C.CLOSED_THRESHOLD
    assert r["actions"].shape[1:] == (1, 7)
    b.close()


def test_grasp_on_nothing_fails():
    """Closing where there is nothing between the pads sets failed (the finger gap check)."""
    import jax.numpy as jnp
    from executors import arm
    st = skills.skill_init(1)
    st = st.replace(skill=jnp.array([skills.PICK]), phase=jnp.array([skills.PICK_CLOSE + 1]),
                    anchor=jnp.zeros((1, 3)))
    tgt = jnp.zeros((1, 3))
    ee = tgt.at[0, 2].set(0.10)  # at the lift waypoint: the phase finishes now
    rot = skills.top_down(jnp.zeros(1))
    st, _, done, failed = skills.skill_step(st, jnp.array([skills.PICK]), tgt, jnp.array([False]), ee, rot,
                                            jnp.array([0.001]))
    assert bool(failed[0]) and not bool(done[0])
    assert arm.finger_width(np.zeros((1, 9)))[0] == 0
