import numpy as np

from envs_mjx.go2 import constants as C
from envs_mjx.go2 import suite
from harness.reasoners.base import FrameView
from harness.reasoners.oracle import OracleReasoner
from harness.reasoners.schema import validate_reply


def _truth():
    d = suite.load()
    inst = d["instances"][0]
    layout = next(lay for lay in d["layouts"] if lay["name"] == inst["layout"])
    return {"instance": inst, "layout": layout}


def _frame(R, xy, yaw, codes=()):
    seg = np.zeros((12, 16), np.int16)
    for k, code in enumerate(codes):
        seg[2:6, 2 * k:2 * k + 3] = code
    return FrameView(R, 1.5 * R, np.zeros((12, 16, 3), np.uint8), np.ones((12, 16)), seg, {}, np.array([*xy, yaw]))


def test_plan_follows_the_instruction_in_order():
    truth = _truth()
    plan = validate_reply("plan", OracleReasoner().answer("plan", {"instruction": truth["instance"]["instruction"]},
                                                            [], "k", truth=truth))
    targets = [g["target"] for g in plan["goals"]]
    assert targets == [f"{g['color']} {g['cls']}" for g in truth["instance"]["goals"]]


def test_goal_status_is_grounded_in_frames_and_position():
    truth = _truth()
    r = OracleReasoner(error_rate=0.0)
    g = truth["instance"]["goals"][-1]
    goal = {"instruction": "x", "completion": "y", "target": f"{g['color']} {g['cls']}"}
    code = C.semantic_code(g["cls"], g["color"])
    at = np.array(g["point"])
    far = at + np.array([30.0, 0.0])
    yes = r.answer("goal_status", {"goal": goal}, [_frame(0, at, 0.0, [code])], "k", truth=truth)
    assert yes["reached"] and yes["visible"]
    no = r.answer("goal_status", {"goal": goal}, [_frame(0, far, 0.0, [code])], "k", truth=truth)
    assert not no["reached"]
    unseen = r.answer("goal_status", {"goal": goal}, [_frame(0, far, 0.0)], "k", truth=truth)
    assert unseen["direction"] == "unknown" and not unseen["visible"]
    # a direction is known only when some supplied frame showed the target
    seen_before = r.answer("goal_status", {"goal": goal}, [_frame(0, far, 0.0, [code]), _frame(1, far, 0.0)], "k", truth=truth)
    assert seen_before["direction"] in ("left", "right", "behind", "ahead") and not seen_before["visible"]


def test_errors_are_deterministic_and_near_the_goal_only():
    truth = _truth()
    g = truth["instance"]["goals"][-1]
    goal = {"instruction": "x", "completion": "y", "target": f"{g['color']} {g['cls']}"}
    code = C.semantic_code(g["cls"], g["color"])
    r = OracleReasoner(error_rate=0.5, seed=3)
    near = np.array(g["point"])
    answers = [r.answer("goal_status", {"goal": goal}, [_frame(R, near, 0.0, [code])], "k", truth=truth)["reached"]
               for R in range(40)]
    again = [r.answer("goal_status", {"goal": goal}, [_frame(R, near, 0.0, [code])], "k", truth=truth)["reached"]
             for R in range(40)]
    assert answers == again and 5 < sum(answers) < 35
    far = near + np.array([40.0, 0.0])
    assert not any(r.answer("goal_status", {"goal": goal}, [_frame(R, far, 0.0)], "k", truth=truth)["reached"]
                   for R in range(40))


def test_task_status_needs_evidence_for_every_remaining_goal():
    truth = _truth()
    goals = truth["instance"]["goals"]
    r = OracleReasoner(error_rate=0.0)
    plan = [{"instruction": "x", "completion": "y", "target": f"{g['color']} {g['cls']}"} for g in goals]
    last = goals[-1]
    code = C.semantic_code(last["cls"], last["color"])
    final = _frame(9, np.array(last["point"]), 0.0, [code])
    assert r.answer("task_status", {"remaining": plan[-1:]}, [final], "k", truth=truth)["complete"]
    assert not r.answer("task_status", {"remaining": plan}, [final], "k", truth=truth)["complete"]
