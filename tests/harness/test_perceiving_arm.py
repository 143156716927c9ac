import numpy as np

from envs_mjx.panda import constants as C
from harness.reasoners.base import FrameView
from harness.reasoners.perceiving_arm import PerceivingArmReasoner, _rays, goal_terms
from harness.reasoners.schema import validate_reply

H, W = 48, 64
BOWL = C.SEG_CONTAINER_BASE + C.CONTAINER_NAMES.index("bowl")
APPLE, EGG, RED_BLOCK = C.object_seg("apple"), C.object_seg("egg"), C.object_seg("red block")


def _render(boxes, proprio=None, R=0):
    """Ray-cast axis-aligned boxes (code, lo xyz, hi xyz) through the agent-view camera, over a table."""
    rays, origin = _rays(W, H)
    d = rays.reshape(-1, 3)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_table = np.where(d[:, 2] < 0, -origin[2] / d[:, 2], np.inf)
        depth = np.minimum(t_table, C.CAMERA_RANGE)
        seg = np.where(np.isfinite(t_table), C.SEG_TABLE, C.SEG_NONE).astype(np.int16)
        for code, lo, hi in boxes:
            t0, t1 = (np.asarray(lo) - origin) / d, (np.asarray(hi) - origin) / d
            near, far = np.minimum(t0, t1).max(1), np.maximum(t0, t1).min(1)
            hit = (near <= far) & (near > 0) & (near < depth)
            depth, seg = np.where(hit, near, depth), np.where(hit, code, seg).astype(np.int16)
    return FrameView(R, float(R), np.zeros((H, W, 3), np.uint8), depth.reshape(H, W).astype(np.float32),
                     seg.reshape(H, W), proprio or {"ee": [0.3, 0.0, 0.4], "gripper": 0.08})


def _bowl(x=0.6, y=-0.1):
    return [(BOWL, (x - 0.071, y - 0.071, 0.0), (x + 0.071, y + 0.071, 0.008)),  # floor
            (BOWL, (x - 0.071, y - 0.071, 0.0), (x - 0.065, y + 0.071, 0.043)),  # near wall
            (BOWL, (x + 0.065, y - 0.071, 0.0), (x + 0.071, y + 0.071, 0.043))]  # far wall


def _obj(code, x, y, z, half=0.03):
    return [(code, (x - half, y - half, z - half), (x + half, y + half, z + half))]


def _cabinet(slide):
    front = 0.48 - slide
    return [(C.SEG_CABINET, (0.47, -0.56, 0.115), (0.73, -0.28, 0.22)),
            (C.SEG_DRAWER, (front, -0.54, 0.0), (front + 0.24, -0.30, 0.02)),  # floor
            (C.SEG_DRAWER, (front, -0.54, 0.0), (front + 0.01, -0.30, 0.10))]  # front


def _goal(text, target):
    return {"instruction": text, "completion": "x", "target": target}


def _status(r, goal, frames):
    reply = validate_reply("goal_status", r.answer("goal_status", {"goal": goal}, frames, "inst/r0"))
    assert all(f.pose is None for f in frames)
    return reply


def test_terms_come_from_the_goal_text_alone():
    assert goal_terms(_goal("put the apple in the bowl", "apple")) == [["In", "apple", "bowl"]]
    assert goal_terms(_goal("put the orange on the yellow block", "orange")) == [["On", "orange", "yellow block"]]
    assert goal_terms(_goal("take the egg off the plate", "egg")) == [["Not", ["On", "egg", "plate"]]]
    assert goal_terms(_goal("open the drawer", "drawer")) == [["Open"]]


def test_object_in_the_bowl_is_seen_there_and_elsewhere_is_not():
    r = PerceivingArmReasoner(skill=1.0)
    goal = _goal("put the apple in the bowl", "apple")
    assert r.privileged is False
    inside = _status(r, goal, [_render(_bowl() + _obj(APPLE, 0.6, -0.1, 0.04))])
    assert inside["reached"] and inside["visible"]
    aside = _status(r, goal, [_render(_bowl() + _obj(APPLE, 0.4, 0.25, 0.03))])
    assert aside["visible"] and not aside["reached"]
    lifted = _status(r, goal, [_render(_bowl() + _obj(APPLE, 0.6, -0.1, 0.2))])
    assert not lifted["reached"]
    in_hand = _render(_bowl() + _obj(APPLE, 0.6, -0.1, 0.04), {"ee": [0.6, -0.1, 0.08], "gripper": 0.06})
    assert not _status(r, goal, [in_hand])["reached"]


def test_an_unseen_object_cannot_be_confirmed():
    r = PerceivingArmReasoner(skill=1.0)
    reply = _status(r, _goal("put the apple in the bowl", "apple"), [_render(_bowl())])
    assert not reply["visible"] and not reply["reached"] and reply["direction"] == "unknown"


def test_drawer_open_and_closed_from_its_front_against_the_cabinet():
    r = PerceivingArmReasoner(skill=1.0)
    opened, shut = _render(_cabinet(0.16)), _render(_cabinet(0.0))
    assert abs(r.slide(opened) - 0.16) < 0.01 and abs(r.slide(shut)) < 0.01
    assert _status(r, _goal("open the drawer", "drawer"), [opened])["reached"]
    assert not _status(r, _goal("open the drawer", "drawer"), [shut])["reached"]
    assert _status(r, _goal("close the drawer", "drawer"), [shut])["reached"]


def test_hidden_in_the_shut_drawer_needs_an_earlier_frame_that_showed_it():
    r = PerceivingArmReasoner(skill=1.0)
    put = _render(_cabinet(0.16) + _obj(EGG, 0.44, -0.42, 0.04, half=0.02), R=3)
    shut = _render(_cabinet(0.0), R=6)
    remaining = [_goal("put the egg in the drawer", "egg"), _goal("close the drawer", "drawer")]
    ask = lambda frames: r.answer("task_status", {"remaining": remaining}, frames, "k")["complete"]  # noqa: E731
    assert ask([put, shut]) and not ask([shut]) and not ask([put])


def test_hidden_in_the_bowl_now_needs_an_earlier_frame_that_showed_it_and_nothing_taking_it():
    r = PerceivingArmReasoner(skill=1.0)
    goal = _goal("put the apple in the bowl", "apple")
    put = _render(_bowl() + _obj(APPLE, 0.6, -0.1, 0.04), R=3)
    hidden = _render(_bowl(), R=6)  # the apple out of sight (the arm, the bowl's wall)
    assert _status(r, goal, [put, hidden])["reached"] and not _status(r, goal, [hidden])["reached"]
    gripping = _render(_bowl(), {"ee": [0.3, 0.0, 0.3], "gripper": 0.05}, R=6)  # the hand closed on something
    assert not _status(r, goal, [put, gripping])["reached"]
    bowl_gone = _render([], R=6)
    assert not _status(r, goal, [put, bowl_gone])["reached"]


def test_a_block_hidden_under_what_was_stacked_on_it_is_where_it_was_seen():
    r = PerceivingArmReasoner(skill=1.0)
    goal = _goal("put the apple on the red block", "apple")
    before = _render(_obj(RED_BLOCK, 0.55, 0.1, 0.02, half=0.02), R=1)
    on_top = _render(_obj(APPLE, 0.55, 0.1, 0.07), R=5)  # the block under the apple: not in view
    assert _status(r, goal, [before, on_top])["reached"] and not _status(r, goal, [on_top])["reached"]
    beside = _render(_obj(APPLE, 0.4, 0.25, 0.03), R=5)
    assert not _status(r, goal, [before, beside])["reached"]


def test_a_look_alike_fools_it_at_low_skill_rarely_at_high():
    frame = _render(_bowl() + _obj(RED_BLOCK, 0.6, -0.1, 0.04, half=0.022))  # no apple anywhere
    goal = _goal("put the apple in the bowl", "apple")

    def fooled(skill):
        return np.mean([_status(PerceivingArmReasoner(skill=skill, seed=s), goal, [frame])["visible"]
                        for s in range(200)])
    assert fooled(1.0) == 0.0 and fooled(0.97) < 0.1 and fooled(0.2) > 0.2
    # taken for the apple, the block in the bowl makes the stage look done
    assert any(_status(PerceivingArmReasoner(skill=0.2, seed=s), goal, [frame])["reached"] for s in range(50))


def test_the_same_view_gets_the_same_answer():
    goal = _goal("put the apple in the bowl", "apple")
    for s in range(20):
        a = _status(PerceivingArmReasoner(skill=0.3, seed=s), goal, [_render(_bowl() + _obj(APPLE, 0.66, -0.1, 0.04))])
        b = _status(PerceivingArmReasoner(skill=0.3, seed=s), goal, [_render(_bowl() + _obj(APPLE, 0.66, -0.1, 0.04))])
        assert a == b
