"""The offline table-top reasoner: plans are the stages, goals are judged on the state."""

import numpy as np

from envs_mjx.panda import constants as C
from envs_mjx.panda import suite, world
from harness.reasoners.base import FrameView
from harness.reasoners.oracle_arm import OracleArmReasoner, goal_terms, holds


def _qpos(inst):
    m, slots = world.build_model()
    return world.instance_arrays(m, slots, inst)[2], slots


def _frame(qpos, seg=None):
    seg = np.zeros((24, 32), np.int16) if seg is None else seg
    return FrameView(0, 0.0, np.zeros((24, 32, 3), np.uint8), np.ones((24, 32), np.float32), seg, {}, qpos)


def test_plan_is_the_stages_and_goal_terms_their_predicates():
    r = OracleArmReasoner(0.0)
    for name in suite.SUITES:
        for inst in suite.load(name)["instances"]:
            goals = r.answer("plan", {"instruction": inst["instruction"]}, [], "k", truth={"instance": inst})["goals"]
            assert [goal_terms(g, inst) for g in goals] == [s["goal"] for s in inst["stages"]]


def test_goal_and_task_status_follow_the_state():
    inst = suite.load("arena-lh-l1")["instances"][0]  # blue block into the box, then the cucumber
    r = OracleArmReasoner(0.0)
    truth = {"instance": inst}
    goals = r.answer("plan", {"instruction": inst["instruction"]}, [], "k", truth=truth)["goals"]
    q, slots = _qpos(inst)
    assert not holds(inst["goal"], inst, q)
    seg = np.zeros((24, 32), np.int16)
    seg[3, 4] = C.object_seg("blue block")
    st = r.answer("goal_status", {"goal": goals[0]}, [_frame(q, seg)], "k", truth=truth)
    assert st["visible"] and not st["reached"]
    box = inst["containers"]["box"]
    for name, z in (("blue block", C.BLOCK_HALF), ("cucumber", 0.02)):
        k = [o["name"] for o in inst["objects"]].index(name)
        a = slots.object_qadr[k]
        q[a:a + 3] = [box[0] + (0.03 if name == "cucumber" else -0.03), box[1], C.CONTAINERS["box"][1] + z + 0.002]
    assert r.answer("goal_status", {"goal": goals[0]}, [_frame(q)], "k", truth=truth)["reached"]
    assert r.answer("task_status", {"remaining": goals}, [_frame(q)], "k", truth=truth)["complete"]


def test_misjudges_only_where_it_is_ambiguous():
    inst = suite.load("arena-lh-l1")["instances"][0]
    truth = {"instance": inst}
    q, _ = _qpos(inst)  # nothing is near its place at the start: never misjudged
    r = OracleArmReasoner(1.0)
    goals = r.answer("plan", {"instruction": inst["instruction"]}, [], "k", truth=truth)["goals"]
    assert not any(r.answer("goal_status", {"goal": g}, [_frame(q)], f"k{i}", truth=truth)["reached"]
                   for i, g in enumerate(goals))
