"""``oracle``: the offline, deterministic, PRIVILEGED reasoner, a ceiling, not a stand-in
for a VLM: the engine gives it the instance record and the true pose of every frame.

It answers from the frames the harness chose, the true robot pose at those frames and the goals of
the instance record: a target counts as visible only where it is in the frame's
segmentation, a goal as reached only when the robot is within the goal's radius (and, for a
landmark, sees it), and a direction is known only if some supplied frame showed the target.
Where a VLM would plausibly misjudge (the target in view and the robot within twice the goal's
radius) it answers wrongly with probability ``error_rate``, decided by a hash of the question, so
the same question always gets the same answer and runs are reproducible.
"""

from __future__ import annotations

import hashlib
import json
import math
import re

import numpy as np

from envs_mjx.go2 import constants as C
from envs_mjx.go2.language import parse_instruction
from harness.reasoners.base import FrameView

_QUERY = {"go_through": "go through the {t}", "walk_to": "walk to the {t}",
          "stop_by": "stop by the {t}", "find": "walk to the {t}"}
_COMPLETION = {"doorway": "the robot has passed through the {t} into the next room",
               "landmark": "the {t} is right in front of the robot"}


_TARGET = re.compile(rf"\b({'|'.join(C.COLOR_NAMES)})\s+({'|'.join(sorted(C.CLASSES, key=len, reverse=True))})\b")


def _target_of(text: str) -> tuple[str, str] | None:
    """The (class, colour) a goal's target text names, e.g. "the red sofa" -> ("sofa", "red")."""
    m = _TARGET.search(text.lower())
    return (m.group(2), m.group(1)) if m else None


class OracleReasoner:
    name = "oracle"
    privileged = True  # reads true poses and the instance record: ceilings only

    def __init__(self, error_rate: float = 0.2, seed: int = 0, min_pixels: int = 2):
        self.error_rate = error_rate
        self.seed = seed
        self.min_pixels = min_pixels

    def _flip(self, key: str, question: dict) -> bool:
        h = hashlib.sha256(f"{self.seed}|{key}|{json.dumps(question, sort_keys=True)}".encode()).digest()
        return int.from_bytes(h[:8], "big") / 2 ** 64 < self.error_rate

    def answer(self, kind: str, payload: dict, frames: list[FrameView], key: str,
               truth: dict | None = None) -> dict:
        if truth is None:
            raise ValueError(f"the {self.name} reasoner is privileged: it needs the instance record")
        if kind == "plan":
            return self._plan(payload["instruction"])
        if not frames:
            raise ValueError(f"{kind} needs at least one frame (payload 'frames': [R_i, ...])")
        if kind == "goal_status":
            return self._goal_status(payload["goal"], frames, truth, key)
        if kind == "task_status":
            return self._task_status(payload["remaining"], frames, truth, key)
        raise ValueError(f"unknown reasoner query {kind!r}")

    def _plan(self, instruction: str) -> dict:
        goals = []
        for c in parse_instruction(instruction):
            if not c.cls:
                continue
            t = c.target
            q = _QUERY.get(c.verb, "walk to the {t}").format(t=t)
            if c.turn:
                q = f"turn {c.turn} and {q}"
            kind = "doorway" if c.cls == "doorway" else "landmark"
            goals.append({"instruction": q, "completion": _COMPLETION[kind].format(t=t), "target": t})
        if not goals:
            goals = [{"instruction": instruction, "completion": "the instruction is carried out",
                      "target": "unknown"}]
        return {"goals": goals}

    def _resolve(self, target_text: str, truth: dict):
        """The world thing a plan's target names: (code, target xy, goal point, radius, room)."""
        tc = _target_of(target_text)
        if tc is None:
            return None
        for g in truth["instance"]["goals"]:
            if (g["cls"], g["color"]) == tc:
                return C.semantic_code(*tc), np.array(g["target"]), np.array(g["point"]), g["radius"], g.get("room")
        layout = truth["layout"]
        for lm in layout["landmarks"]:  # mentioned but not one of the instance's goals
            if (lm["cls"], lm["color"]) == tc:
                c = np.array(lm["center"])
                return C.semantic_code(*tc), c, c, 1.0, lm["room"]
        for d in layout["doorways"]:
            if ("doorway", d["color"]) == tc:
                c = np.array(d["center"])
                return C.semantic_code(*tc), c, c, 1.0, None
        return None

    def _visible(self, frame: FrameView, code: int) -> bool:
        return int((frame.segmentation == code).sum()) >= self.min_pixels

    def _reached(self, frame: FrameView, res) -> bool:
        code, target, point, radius, room = res
        xy = frame.pose[:2]
        if np.linalg.norm(xy - point) > radius:
            return False
        if (code - C.SEG_OBJECT_BASE) // 16 == C.CLASSES.index("doorway"):
            return True
        return self._visible(frame, code) or np.linalg.norm(xy - target) < 1.2

    def _goal_status(self, goal: dict, frames: list[FrameView], truth: dict, key: str) -> dict:
        latest = frames[-1]
        res = self._resolve(goal.get("target", ""), truth)
        if res is None:
            return {"reached": False, "visible": False, "direction": "unknown",
                    "evidence": f"nothing in view matches {goal.get('target')!r}"}
        code, target = res[0], res[1]
        visible = self._visible(latest, code)
        reached = self._reached(latest, res)
        # A VLM misjudges when the target is in view and nearly reached, not out of the blue.
        near = np.linalg.norm(latest.pose[:2] - res[2]) < 2.0 * res[3]
        if (visible or reached) and near and self._flip(key, {"k": "goal", "t": goal.get("target"),
                                                            "R": latest.request_id}):
            reached = not reached
        direction = "unknown"
        if any(self._visible(f, code) for f in frames):
            x, y, yaw = latest.pose
            b = (math.atan2(target[1] - y, target[0] - x) - yaw + math.pi) % (2 * math.pi) - math.pi
            direction = ("ahead" if abs(b) < math.radians(30) else "behind" if abs(b) > math.radians(135)
                         else "left" if b > 0 else "right")
        seen = "in view" if visible else "not in view"
        return {"reached": bool(reached), "visible": bool(visible), "direction": direction,
                "evidence": f"R_{latest.request_id}: the {goal.get('target')} is {seen}; "
                            f"{'it looks reached' if reached else 'not reached yet'}"}

    def _task_status(self, remaining: list, frames: list[FrameView], truth: dict, key: str) -> dict:
        if not remaining:
            return {"complete": True, "evidence": "no goals remain"}
        final = self._resolve(remaining[-1].get("target", ""), truth)
        latest = frames[-1]
        done = final is not None and self._reached(latest, final)
        missing = []
        for g in remaining[:-1]:  # earlier goals need a supplied frame that shows them done
            res = self._resolve(g.get("target", ""), truth)
            if res is None or not any(self._reached(f, res) for f in frames):
                missing.append(g.get("target", "?"))
        complete = done and not missing
        near = final is not None and np.linalg.norm(latest.pose[:2] - final[2]) < 2.0 * final[3]
        if near and self._flip(key, {"k": "task", "R": latest.request_id, "n": len(remaining)}):
            complete = not complete
        why = ("the final goal is reached" if done else "the final goal is not reached")
        if missing:
            why += f"; no frame shows {', '.join(missing)} done"
        return {"complete": bool(complete), "evidence": f"R_{latest.request_id}: {why}"}
