import math

import numpy as np
import pytest

from envs_mjx.go2 import constants as C
from harness.reasoners.base import FrameView
from harness.reasoners.perceiving import PerceivingReasoner
from harness.reasoners.schema import validate_reply

H, W = 30, 40
SOFA, CHAIR, DOOR = (C.semantic_code("sofa", "red"), C.semantic_code("chair", "red"),
                     C.semantic_code("doorway", "blue"))


def _goal(target):
    return {"instruction": f"walk to the {target}", "completion": "x", "target": target}


def _frame(R, blobs=(), odo=(0.0, 0.0, 0.0)):
    """blobs: (code, rows, cols, depth). Floor below the horizon, nothing above."""
    seg = np.full((H, W), C.SEG_NONE, np.int16)
    seg[H // 2:] = C.SEG_FLOOR
    depth = np.full((H, W), C.CAMERA_RANGE, np.float32)
    depth[H // 2:] = 3.0
    for code, (r0, r1), (c0, c1), d in blobs:
        seg[r0:r1, c0:c1] = code
        depth[r0:r1, c0:c1] = d
    return FrameView(R, 1.5 * R, np.zeros((H, W, 3), np.uint8), depth, seg,
                     {"odometry": list(odo), "speed": 0.0})


def _ask(r, kind, payload, frames):
    reply = r.answer(kind, payload, frames, "inst/r0")  # never given truth
    assert all(f.pose is None for f in frames)
    return validate_reply(kind, reply)


def test_it_is_not_privileged_and_plans_from_text():
    r = PerceivingReasoner()
    assert r.privileged is False
    plan = _ask(r, "plan", {"instruction": "Walk through the blue doorway, then stop by the red sofa."}, [])
    assert [g["target"] for g in plan["goals"]] == ["blue doorway", "red sofa"]


def test_near_landmark_is_reached_far_one_is_not():
    def rate(skill, frame):
        return np.mean([_ask(PerceivingReasoner(skill=skill, seed=s), "goal_status", {"goal": _goal("red sofa")},
                             [frame])["reached"] for s in range(50)])
    near = _frame(0, [(SOFA, (4, 26), (2, 38), 0.8)])
    reply = _ask(PerceivingReasoner(skill=1.0), "goal_status", {"goal": _goal("red sofa")}, [near])
    assert reply["reached"] and reply["visible"] and reply["direction"] == "ahead"
    assert rate(1.0, near) == 1.0 and rate(0.8, near) >= 0.9
    far = _frame(0, [(SOFA, (13, 15), (19, 21), 6.0)])
    assert rate(1.0, far) == 0.0 and rate(0.8, far) == 0.0
    approaching = _frame(0, [(SOFA, (8, 22), (6, 34), 1.6)])  # in view, not yet in front
    assert rate(1.0, approaching) == 0.0 and rate(0.5, approaching) < 0.2


def test_out_of_view_means_not_visible_and_direction_unknown():
    r = PerceivingReasoner(skill=1.0)
    out = _ask(r, "goal_status", {"goal": _goal("red sofa")}, [_frame(0, [(DOOR, (10, 20), (2, 8), 3.0)])])
    assert not out["visible"] and not out["reached"] and out["direction"] == "unknown"


def test_direction_follows_odometry_since_the_frame_that_showed_it():
    r = PerceivingReasoner(skill=1.0)
    seen = _frame(0, [(SOFA, (10, 20), (2, 10), 3.0)])  # to the left
    assert _ask(r, "goal_status", {"goal": _goal("red sofa")}, [seen])["direction"] == "left"
    turned = _frame(1, odo=(0.0, 0.0, math.pi / 2))  # turned left past it, sofa out of view
    reply = _ask(r, "goal_status", {"goal": _goal("red sofa")}, [seen, turned])
    assert not reply["visible"] and reply["direction"] == "right"


def test_occluded_and_small_targets_are_missed_more_at_low_skill():
    def miss_rate(skill, occluded):
        misses = 0
        for seed in range(200):
            r = PerceivingReasoner(skill=skill, seed=seed)
            blobs = [(SOFA, (12, 16), (18, 24), 4.0)]
            if occluded:  # a nearer wall covers most of it
                blobs = [(SOFA, (12, 16), (18, 24), 4.0), (C.SEG_WALL, (10, 18), (20, 30), 2.0)]
            misses += not _ask(r, "goal_status", {"goal": _goal("red sofa")}, [_frame(0, blobs)])["visible"]
        return misses / 200
    assert miss_rate(1.0, True) == 0.0
    assert miss_rate(0.3, True) > miss_rate(0.3, False) + 0.1
    assert miss_rate(0.3, False) > miss_rate(0.95, False)


def test_a_same_coloured_distractor_fools_it_at_low_skill_rarely_at_high():
    def fooled(skill):
        n = 0
        for seed in range(200):
            r = PerceivingReasoner(skill=skill, seed=seed)
            reply = _ask(r, "goal_status", {"goal": _goal("red sofa")}, [_frame(0, [(CHAIR, (8, 24), (10, 30), 0.7)])])
            n += reply["visible"]
        return n / 200
    low, high = fooled(0.2), fooled(0.97)
    assert low > 0.3 and high < 0.1 and fooled(1.0) == 0.0


def test_the_same_view_gets_the_same_answer():
    frames = [_frame(0, [(CHAIR, (8, 24), (10, 30), 1.1), (SOFA, (13, 15), (30, 33), 5.0)])]
    for seed in range(20):
        r = PerceivingReasoner(skill=0.3, seed=seed)
        a = _ask(r, "goal_status", {"goal": _goal("red sofa")}, frames)
        copy = [_frame(0, [(CHAIR, (8, 24), (10, 30), 1.1), (SOFA, (13, 15), (30, 33), 5.0)])]
        assert _ask(PerceivingReasoner(skill=0.3, seed=seed), "goal_status", {"goal": _goal("red sofa")}, copy) == a


def test_doorway_is_passed_only_with_motion_past_it():
    r = PerceivingReasoner(skill=1.0)
    door = _frame(0, [(DOOR, (14, 26), (12, 28), 1.5)])  # the mat's near edge above the frame's bottom
    goal = {"goal": _goal("blue doorway")}
    assert not _ask(r, "goal_status", goal, [door])["reached"]  # one view of it ahead: not through
    through = _frame(1, odo=(3.0, 0.1, 0.0))
    assert _ask(r, "goal_status", goal, [door, through])["reached"]
    short = _frame(1, odo=(1.0, 0.0, 0.0))
    assert not _ask(r, "goal_status", goal, [door, short])["reached"]
    aside = _frame(1, odo=(3.0, 2.5, 0.0))
    assert not _ask(r, "goal_status", goal, [door, aside])["reached"]
    assert not _ask(r, "goal_status", goal, [through])["reached"]  # no frame showed the doorway
    post = _frame(1, [(DOOR, (5, 25), (30, 34), 0.4)])  # one jamb right beside: at it, not through it
    assert not _ask(r, "goal_status", goal, [post])["reached"]
    at_mat = _frame(1, [(DOOR, (24, 30), (4, 36), 0.4)])  # its mat right ahead: not through yet
    assert not _ask(r, "goal_status", goal, [at_mat])["reached"]
    assert not _ask(r, "goal_status", goal, [at_mat, through])["reached"]  # its near edge unseen: no plane
    near = _frame(0, [(DOOR, (20, 28), (10, 30), 0.6)])  # 0.6 m slant range from 0.35 m up: 0.49 m along the floor
    assert _ask(r, "goal_status", goal, [near, _frame(1, odo=(1.25, 0.0, 0.0))])["reached"]
    assert not _ask(r, "goal_status", goal, [near, _frame(1, odo=(1.0, 0.0, 0.0))])["reached"]


def test_task_status_needs_a_frame_for_every_remaining_goal():
    r = PerceivingReasoner(skill=1.0)
    door = _frame(0, [(DOOR, (14, 26), (12, 28), 1.5)])  # the mat's near edge above the frame's bottom
    final = _frame(5, [(SOFA, (4, 26), (2, 38), 0.8)], odo=(4.0, 0.0, 0.0))
    plan = [_goal("blue doorway"), _goal("red sofa")]
    assert _ask(r, "task_status", {"remaining": plan}, [door, final])["complete"]
    assert not _ask(r, "task_status", {"remaining": plan}, [final])["complete"]
    assert _ask(r, "task_status", {"remaining": plan[-1:]}, [final])["complete"]


def test_bad_skill_is_refused():
    with pytest.raises(ValueError, match="reasoner-skill"):
        PerceivingReasoner(skill=1.5)


def _outline_by_pixel(seg, depth, code, occluders):
    """The blob's outline and cut counted neighbour by neighbour (what blobs() vectorises)."""
    H, W = seg.shape
    cut = outline = 0
    for r, c in zip(*np.nonzero(seg == code)):
        for dr, dc in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            r2, c2 = r + dr, c + dc
            if not (0 <= r2 < H and 0 <= c2 < W):
                cut, outline = cut + 1, outline + 1
            elif seg[r2, c2] != code:
                outline += 1
                cut += int(seg[r2, c2] >= occluders and depth[r2, c2] < depth[r, c] - np.float32(0.05))
    return cut, outline


def test_blobs_match_a_pixel_by_pixel_count():
    from harness.reasoners.perception import blobs
    rng = np.random.default_rng(3)
    for trial in range(40):
        H, W = ((30, 40), (7, 5), (1, 9))[trial % 3]
        seg = rng.integers(-1, 6, (H, W)).astype(np.int16)
        depth = np.round(rng.random((H, W)) * 6, 1).astype(np.float32)
        for code, b in blobs(seg, depth, 0, 2).items():
            cut, outline = _outline_by_pixel(seg, depth, code, 2)
            rows, cols = np.nonzero(seg == code)
            d = depth[seg == code]
            assert b.occlusion == cut / max(outline, 1)
            assert (b.pixels, b.row, b.col, b.rows, b.cols) == (len(rows), rows.mean(), cols.mean(),
                                                                (rows.min(), rows.max()), (cols.min(), cols.max()))
            assert (b.near, b.depth) == (d.min(), np.median(d))


def test_blobs_of_many_frames_at_once_are_each_frames_own():
    from harness.reasoners.perception import blobs, blobs_many
    rng = np.random.default_rng(5)
    seg = rng.integers(-1, 6, (9, 7, 5)).astype(np.int16)
    seg[4] = -1  # a frame with no blob among others
    depth = np.round(rng.random(seg.shape) * 6, 1).astype(np.float32)
    assert blobs_many(seg, depth, 0, 2) == [blobs(s, d, 0, 2) for s, d in zip(seg, depth)]
    assert blobs_many(seg, depth, 0, 2)[4] == {}


def test_prepared_frames_are_judged_as_unprepared_ones(monkeypatch):
    import harness.reasoners.perception as P
    frames = [_frame(R, [(SOFA, (4 + R, 26), (2, 38 - 3 * R), 0.8 + 0.4 * R), (CHAIR, (10, 14), (30, 33), 2.0)])
              for R in range(4)]
    asks = [("goal_status", {"goal": _goal("red sofa")}, frames[:k]) for k in range(1, 5)]
    plain = [_ask(PerceivingReasoner(skill=0.5, seed=2), *a) for a in asks]
    r = PerceivingReasoner(skill=0.5, seed=2)
    r.prepare(frames)
    monkeypatch.setattr(P, "blobs", lambda *a: pytest.fail("a prepared frame's blobs were found again"))
    assert [_ask(r, *a) for a in asks] == plain
