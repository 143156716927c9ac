"""``oracle`` for the table top: the offline, deterministic, PRIVILEGED reasoner, a ceiling,
not a stand-in for a VLM: the engine gives it the instance record and the true state.

Like the navigation one (harness.reasoners.oracle) it answers from ground truth: a goal counts as
reached when the instance's stage predicates hold in the true state of the latest supplied frame, its target as visible when the frame's segmentation shows it. Where a VLM
would plausibly misjudge (the object in view and close to where it should be, the drawer near its
threshold) it answers wrongly with probability ``error_rate``, decided by a hash of the question.
"""

from __future__ import annotations

import numpy as np

from envs_mjx.panda import constants as C
from envs_mjx.panda import language
from envs_mjx.panda import predicates as P
from harness.reasoners.base import FrameView
from harness.reasoners.oracle import OracleReasoner

_COMPLETION = {"open": "the drawer is open", "close": "the drawer is closed",
               "in": "the {s} is in the {p}", "on": "the {s} is on the {p}", "off": "the {s} is off the {p}"}
NEAR = 0.12  # m: object this close to its place (xy) is where a VLM may misjudge


def goal_terms(goal: dict, instance: dict) -> list:
    """The predicate terms a planned goal stands for: the instance's stage of that text, else
    what the goal's instruction says (parsed)."""
    text = goal.get("instruction", "").strip().lower()
    for st in instance["stages"]:
        if st["text"].lower() == text:
            return st["goal"]
    c = language.parse_clause(text)
    if c.kind == "open":
        return [["Open"]]
    if c.kind == "close":
        return [["Closed"]]
    names = {o["name"] for o in instance["objects"]}
    if c.kind != "place" or c.subject not in names:
        return []
    if c.place == language.TABLE:
        return [["Not", ["On", c.subject, "plate"]]]  # "take it off": off whatever it was on
    if c.place not in names and c.place not in P.PLACES:
        return []
    return [["On" if c.relation == "on" else "In", c.subject, c.place]]


def holds(terms: list, instance: dict, qpos: np.ndarray) -> bool:
    if not terms:
        return False
    t = P.compile_goals({**instance, "goal": terms, "stages": []})
    return bool(P.success(np.asarray(qpos)[None], P.GoalTables.stack([t]))[0])


class OracleArmReasoner(OracleReasoner):
    name = "oracle"

    def _plan(self, instruction: str) -> dict:
        goals = []
        for c in language.parse(instruction):
            if c.kind == "unknown":
                continue
            target = "drawer" if c.kind in ("open", "close") else c.subject
            done = _COMPLETION[c.kind if c.kind != "place" else c.relation].format(s=c.subject, p=c.place)
            goals.append({"instruction": c.text, "completion": done, "target": target})
        if not goals:
            goals = [{"instruction": instruction, "completion": "the instruction is carried out", "target": "unknown"}]
        return {"goals": goals}

    def _code(self, target: str) -> int | None:
        if target == "drawer":
            return C.SEG_DRAWER
        return C.object_seg(target) if target in C.OBJECT_VOCAB else None

    def _visible(self, frame: FrameView, code) -> bool:
        return code is not None and int((frame.segmentation == code).sum()) >= 1

    def _ambiguous(self, terms: list, instance: dict, qpos: np.ndarray) -> bool:
        """Whether a VLM could plausibly get this one wrong from the frame."""
        slots = {o["name"]: k for k, o in enumerate(instance["objects"])}
        pos = P.object_positions(np.asarray(qpos)[None])[0]
        for term in terms:
            term = term[1] if term[0] == "Not" else term
            if term[0] in ("Open", "Closed"):
                q = float(P.drawer_slide(np.asarray(qpos)))
                if min(abs(q - C.OPEN_THRESHOLD), abs(q - C.CLOSED_THRESHOLD)) < 0.05:
                    return True
            elif term[1] in slots:
                place = term[2]
                if place in instance["containers"]:
                    xy = np.array(instance["containers"][place])
                elif place in slots:
                    xy = pos[slots[place], :2]
                else:  # the drawer: near its inside
                    xy = np.array([C.CABINET_POS[0] - float(P.drawer_slide(np.asarray(qpos))), C.CABINET_POS[1]])
                if np.linalg.norm(pos[slots[term[1]], :2] - xy) < NEAR:
                    return True
        return False

    def _goal_status(self, goal: dict, frames: list[FrameView], truth: dict, key: str) -> dict:
        latest, inst = frames[-1], truth["instance"]
        terms = goal_terms(goal, inst)
        code = self._code(goal.get("target", ""))
        visible = self._visible(latest, code)
        reached = holds(terms, inst, latest.pose)
        if terms and self._ambiguous(terms, inst, latest.pose) and self._flip(
                key, {"k": "goal", "g": goal.get("instruction"), "R": latest.request_id}):
            reached = not reached
        seen = "in view" if visible else "not in view"
        return {"reached": bool(reached), "visible": bool(visible), "direction": "unknown",
                "evidence": f"R_{latest.request_id}: the {goal.get('target')} is {seen}; "
                            f"{goal.get('completion', 'the goal')}: {'yes' if reached else 'not yet'}"}

    def _task_status(self, remaining: list, frames: list[FrameView], truth: dict, key: str) -> dict:
        if not remaining:
            return {"complete": True, "evidence": "no goals remain"}
        latest, inst = frames[-1], truth["instance"]
        missing = [g.get("instruction", "?") for g in remaining if not holds(goal_terms(g, inst), inst, latest.pose)]
        complete = not missing
        terms = [t for g in remaining for t in goal_terms(g, inst)]
        if terms and self._ambiguous(terms, inst, latest.pose) and self._flip(
                key, {"k": "task", "R": latest.request_id, "n": len(remaining)}):
            complete = not complete
        why = "every remaining goal holds" if not missing else f"not yet: {'; '.join(missing)}"
        return {"complete": bool(complete), "evidence": f"R_{latest.request_id}: {why}"[:300]}
