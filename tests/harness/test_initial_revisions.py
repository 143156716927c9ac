"""The Initial Harnesses as a careful first design: the navigation reasoner is shown the approach
(recent frames), the table-top completion check covers earlier stages and rolls back to one undone."""

import importlib.util
import sys
from pathlib import Path

import numpy as np

from harness.api import Frame, Observation, Task

REVISIONS = Path(__file__).parents[2] / "harness" / "revisions"


def _load(name):
    spec = importlib.util.spec_from_file_location(f"revision_{name}", REVISIONS / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses look their module up
    spec.loader.exec_module(mod)
    return mod


class Script:
    """A reasoner whose answers come from a function of (kind, payload); it records every ask."""

    def __init__(self, answer):
        self.answer, self.asks = answer, []

    def ask(self, kind, **payload):
        self.asks.append((kind, payload))
        return self.answer(kind, payload)


def _obs(R, stopped=False):
    frame = Frame(R, float(R), np.zeros((2, 2, 3), np.uint8), np.zeros((2, 2), np.float32), np.zeros((2, 2), np.int16))
    return Observation(R, float(R), frame, {"stopped": stopped, "last_action": "", "actions": []},
                       {"odometry": [0.1 * R, 0.0, 0.0], "speed": 0.5})


GOALS = [{"instruction": f"do {k}", "completion": f"{k} done", "target": f"thing {k}"} for k in range(3)]


def test_navigation_reasoner_sees_checkpoints_the_recent_frames_and_the_latest():
    nav = _load("initial_nav")

    def answer(kind, payload):
        if kind == "plan":
            return {"goals": GOALS}
        R = payload["frames"][-1]
        return {"reached": R == 5, "visible": True, "direction": "ahead", "evidence": ""}
    rs = Script(answer)
    s = nav.reset(Task("i", "do 0, do 1, then do 2", "navila-lh"), rs)
    sent = {}
    for R in range(10):
        h = nav.step(s, _obs(R), rs)
        s = h.state
        sent[R] = rs.asks[-1][1]["frames"]
    assert sent[0] == [0] and sent[2] == [0, 1, 2] and sent[4] == [1, 2, 3, 4]
    assert s.checkpoints == [5] and s.index == 1
    assert sent[9] == [5, 6, 7, 8, 9]  # the checkpoint, the three before, the latest
    rs2 = Script(answer)
    s = nav.reset(Task("i", "x", "navila-lh", options={"compact_context": True}), rs2)
    for R in range(4):
        s = nav.step(s, _obs(R), rs2).state
    assert rs2.asks[-1][1]["frames"] == [3]
    rs3 = Script(answer)
    s = nav.reset(Task("i", "x", "navila-lh", options={"recent_frames": 0}), rs3)
    for R in range(4):
        s = nav.step(s, _obs(R), rs3).state
    assert rs3.asks[-1][1]["frames"] == [3]  # no checkpoints yet, no recent frames: the latest only


def test_navigation_stop_needs_the_completion_check_on_two_boundaries_in_a_row():
    nav = _load("initial_nav")
    complete = {0: False, 1: True, 2: False, 3: True, 4: True}

    def answer(kind, payload):
        if kind == "plan":
            return {"goals": GOALS[:1]}
        if kind == "task_status":
            return {"complete": complete[payload["frames"][-1]], "evidence": ""}
        return {"reached": True, "visible": True, "direction": "ahead", "evidence": ""}
    rs = Script(answer)
    s = nav.reset(Task("i", "do 0", "navila-lh"), rs)
    stops = []
    for R in range(5):
        h = nav.step(s, _obs(R), rs)
        s = h.state
        stops.append(h.stop)
    assert stops == [False, False, False, False, True]  # one pass (R1, R3) is not enough; R3 and R4 are
    s = nav.reset(Task("i", "do 0", "navila-lh", options={"confirm_stop": 1}), rs)
    assert nav.step(s, _obs(1), rs).stop


def test_table_top_completion_checks_earlier_stages_and_rolls_back_to_an_undone_one():
    arm = _load("initial_arm")
    undone = {"flag": True}

    def answer(kind, payload):
        if kind == "plan":
            return {"goals": GOALS}
        if kind == "task_status":
            return {"complete": not undone["flag"], "evidence": "ok" if not undone["flag"] else "0 undone"}
        g = payload["goal"]["instruction"]
        return {"reached": not (g == "do 0" and undone["flag"] and len(payload["frames"]) == 1 and payload["frames"][0] >= 2),
                "visible": True, "direction": "ahead", "evidence": ""}
    rs = Script(answer)
    s = arm.reset(Task("i", "do 0, do 1, then do 2", "arena-lh-l1"), rs)
    hs = []
    for R in range(3):
        h = arm.step(s, _obs(R), rs)
        s = h.state
        hs.append(h)
    assert [h.progress for h in hs[:2]] == ["advance", "advance"]
    last = hs[2]
    checked = [p["remaining"] for k, p in rs.asks if k == "task_status"][-1]
    assert [g["instruction"] for g in checked] == ["do 0", "do 1", "do 2"]  # every lasting stage
    assert last.progress == "rollback" and "rollback" in last.mechanisms and last.refresh and not last.stop
    assert s.index == 0 and s.mode == "recover" and last.query.endswith("do 0")
    undone["flag"] = False  # redone: through the stages again, then completion holds
    for R in range(3, 6):
        h = arm.step(s, _obs(R), rs)
        s = h.state
    assert h.stop and h.progress == "complete"


def test_table_top_rollbacks_are_bounded():
    arm = _load("initial_arm")

    def answer(kind, payload):
        if kind == "plan":
            return {"goals": GOALS[:2]}
        if kind == "task_status":
            return {"complete": False, "evidence": ""}
        undone_check = len(payload["frames"]) == 1 and payload["frames"][0] >= 1  # the rollback's look
        return {"reached": payload["goal"]["instruction"] != "do 0" or not undone_check,
                "visible": True, "direction": "ahead", "evidence": ""}
    rs = Script(answer)
    s = arm.reset(Task("i", "do 0, then do 1", "arena-lh-l1", options={"max_rollbacks": 2}), rs)
    progress = []
    for R in range(12):
        h = arm.step(s, _obs(R), rs)
        s = h.state
        progress.append(h.progress)
    assert progress.count("rollback") == 2 and not h.stop
