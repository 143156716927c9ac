"""``perceiving`` for the table top: judges a stage from the agent-view frames it is sent.
A deterministic stand-in for a VLM, NOT a model.

It reads the supplied frames (segmentation, depth of the agent-view camera), the proprioception
the harness received with each (end effector xyz and finger gap) and the payload; never the
instance record, its stages or the true state (``privileged = False``).

What a goal asks is read from the words of the goal the harness sends ("put the apple in the
bowl" -> the apple in the bowl), as any reader would take them; the reasoner has no other
description of the task. Each is judged from what the latest frame shows:

- an object's position is its blob's pixels back-projected through the camera (depth along each
  pixel's ray, the camera's fixed pose and field of view), read with noise that grows with range
  and with how hard the blob is to see (small, cut by the arm or a container wall, far);
- In / On a container: the object's position inside the container's footprint (centred on the
  container's own blob, of the container's known inner size), low enough to rest in it, and not in
  the closed hand (proprioception: fingers closed on something next to the end effector);
- On another object: above it and over it; Not On: the object seen, and not on it;
- Open / Closed: how far the drawer's front stands out of the cabinet's front, both read from
  their blobs;
- an object the latest frame does not show is confirmed only where an earlier supplied frame showed
  it in / on its place and nothing shows it taken since (the place still in view, the hand not
  closed on anything; the drawer: shut since): hidden by the arm, a container's wall or the drawer.

A small or partly hidden blob is missed, and a look-alike (similar colour, similar shape) is taken
for it now and then, with probabilities that grow with difficulty and with ``1 - skill`` (see
harness.reasoners.perceiving; the same ``--reasoner-skill``). Decisions are keyed by quantised
summaries of what is seen, so the same view gets the same answer.
"""

from __future__ import annotations

import re
from functools import lru_cache

import numpy as np

from envs_mjx.panda import constants as C
from envs_mjx.panda import language
from harness.reasoners.base import FrameView
from harness.reasoners.oracle_arm import OracleArmReasoner
from harness.reasoners.perception import Blob, Perceiver, colour_similarity, difficulty, normal

FULL_PIXELS = 10  # an object blob this large is not hard to see for its size
FAR_M = 2.5
OTHER_SHAPE_SIMILARITY = 0.6  # a look-alike colour on a different shape
POS_NOISE = (0.004, 0.01)  # position SD (m) = (1 - skill) * (a + b * depth) * (1 + 2 * difficulty)
SLIDE_NOISE = 0.03  # drawer-slide SD (m) = (1 - skill) * this * (1 + 2 * difficulty)
REST_SLACK_M = 0.03  # resting in a container: its seen (upper) surface no higher than the rim + this
STACK_XY_M = 0.04  # on another object: within this of it, and STACK_DZ_M above it
STACK_DZ_M = 0.01
OPEN_LOOKS_M = C.OPEN_THRESHOLD  # what "open" and "closed" mean for this drawer
CLOSED_LOOKS_M = C.CLOSED_THRESHOLD
HOLD_WIDTH_M = (0.01, 0.075)  # finger gap of a hand closed on an object
HOLD_REACH_M = 0.08  # ... an object this near the end effector is in it
DRAWER_FRONT_OFFSET = C.DRAWER_INNER[0] + 0.01  # the drawer's front face from the cabinet's centre, shut
_PLANNER = OracleArmReasoner(error_rate=0.0)  # its plan parses the instruction text only
_OFF = re.compile(r"\boff (?:of )?the (" + "|".join(map(re.escape, C.OBJECT_VOCAB + language.PLACE_WORDS)) + r")\b")


@lru_cache(maxsize=8)
def _rays(width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """World-frame ray directions [H, W, 3] of the agent-view camera and its position."""
    import mujoco

    from envs_mjx.panda import world
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, world.look_quat(C.AGENTVIEW_POS, C.AGENTVIEW_TARGET))
    rays = world.camera_rays(width, height, C.AGENTVIEW_HFOV_DEG) @ rot.reshape(3, 3).T
    return rays.reshape(height, width, 3), np.asarray(C.AGENTVIEW_POS, float)


def goal_terms(goal: dict) -> list:
    """The predicate terms a goal's instruction asks for, from its words alone."""
    text = goal.get("instruction", "").strip().lower()
    c = language.parse_clause(text)
    if c.kind == "open":
        return [["Open"]]
    if c.kind == "close":
        return [["Closed"]]
    if c.kind != "place" or c.subject not in C.OBJECT_VOCAB:
        return []
    if c.place == language.TABLE:
        m = _OFF.search(text)
        return [["Not", ["On", c.subject, m.group(1)]]] if m else []
    if c.place not in C.OBJECT_VOCAB and c.place not in language.PLACE_WORDS:
        return []
    return [["On" if c.relation == "on" else "In", c.subject, c.place]]


def _code(name: str) -> int | None:
    if name == "drawer":
        return C.SEG_DRAWER
    if name in C.CONTAINER_NAMES:
        return C.SEG_CONTAINER_BASE + C.CONTAINER_NAMES.index(name)
    return C.object_seg(name) if name in C.OBJECT_VOCAB else None


def _look(code: int):
    """(rgb, shape) of an object code, as the catalogue shows it."""
    name = C.OBJECT_VOCAB[code - C.SEG_OBJECT_BASE]
    if name.endswith(" block"):
        return C.BLOCK_COLORS[name[:-len(" block")]], "box"
    return C.FRUIT[name][2], C.FRUIT[name][0]


def _confusability(target: int, other: int) -> float:
    if target == other or min(target, other) < C.SEG_OBJECT_BASE:
        return 0.0
    (ta, ts), (oa, os_) = _look(target), _look(other)
    return colour_similarity(ta, oa) * (1.0 if ts == os_ else OTHER_SHAPE_SIMILARITY)


class PerceivingArmReasoner(Perceiver):
    planner = _PLANNER
    _confusability = staticmethod(_confusability)
    codes = (C.SEG_CABINET, C.SEG_ROBOT)
    min_pixels = 1  # the agent view's objects are small

    def _goal_status(self, goal: dict, frames: list[FrameView]) -> dict:
        latest = frames[-1]
        code = _code(goal.get("target", ""))
        visible = code is not None and self.detect(latest, code) is not None
        terms = goal_terms(goal)
        reached, why = self.holds(terms, frames)
        return {"reached": bool(reached), "visible": bool(visible), "direction": "unknown",
                "evidence": f"R_{latest.request_id}: the {goal.get('target')} is "
                            f"{'in view' if visible else 'not in view'}; {why}"[:300]}

    def _task_status(self, remaining: list, frames: list[FrameView]) -> dict:
        if not remaining:
            return {"complete": True, "evidence": "no goals remain"}
        missing = []
        for g in remaining:
            ok, why = self.holds(goal_terms(g), frames)
            if not ok:
                missing.append(f"{g.get('instruction', '?')} ({why})")
        why = "every remaining goal looks done" if not missing else f"not yet: {'; '.join(missing)}"
        return {"complete": not missing, "evidence": f"R_{frames[-1].request_id}: {why}"[:300]}

    # ---- perception ----------------------------------------------------------------------------
    def _difficulty(self, blob: Blob) -> float:
        full = FULL_PIXELS if blob.code >= C.SEG_OBJECT_BASE else 4 * FULL_PIXELS
        return difficulty(blob, full, FAR_M)


    def _points(self, frame: FrameView, blob: Blob) -> np.ndarray:
        H, W = frame.segmentation.shape
        rays, origin = _rays(W, H)
        mask = frame.segmentation == blob.code
        return origin + np.asarray(frame.depth, float)[mask][:, None] * rays[mask]

    def position(self, frame: FrameView, blob: Blob) -> np.ndarray:
        """Where the blob's thing is, as read from its pixels (noisy)."""
        p = np.median(self._points(frame, blob), axis=0)
        a, b = POS_NOISE
        sd = (1.0 - self.skill) * (a + b * blob.depth) * (1.0 + 2.0 * self._difficulty(blob))
        return p + sd * np.array([normal(self.seed, "pos", k, blob.summary()) for k in range(3)])

    def _footprint(self, frame: FrameView, place: str):
        """(centre xy, inner half-extent, floor-top z, rim z) of a container or the drawer, or None."""
        blob = self.detect(frame, _code(place))
        if blob is None:
            return None
        pts = self._points(frame, blob)
        lo, hi = np.percentile(pts[:, :2], 5, axis=0), np.percentile(pts[:, :2], 95, axis=0)
        if place == "drawer":
            front = float(np.percentile(pts[:, 0], 2))
            ix, iy = C.DRAWER_INNER
            return (np.array([front + 0.01 + ix, (lo[1] + hi[1]) / 2]), (ix, iy), C.DRAWER_FLOOR_Z,
                    C.DRAWER_FLOOR_Z + C.DRAWER_WALL_H)
        inner, floor_t, wall_h, _, _ = C.CONTAINERS[place]
        rim = wall_h if wall_h > 0 else 0.04
        return (lo + hi) / 2, (inner, inner), floor_t, floor_t + rim

    def slide(self, frame: FrameView) -> float | None:
        """How far the drawer stands out of the cabinet (m), or None when either is not seen."""
        drawer, cabinet = self.detect(frame, C.SEG_DRAWER), self.detect(frame, C.SEG_CABINET)
        if drawer is None or cabinet is None:
            return None
        dx = float(np.percentile(self._points(frame, cabinet)[:, 0], 2))
        fx = float(np.percentile(self._points(frame, drawer)[:, 0], 2))
        # closed, the drawer's front sits 1 cm behind the cabinet's face
        q = dx - fx + (C.CABINET_HALF[0] - DRAWER_FRONT_OFFSET)
        sd = (1.0 - self.skill) * SLIDE_NOISE * (1.0 + 2.0 * self._difficulty(drawer))
        return q + sd * normal(self.seed, "slide", drawer.summary(), cabinet.summary())

    def _closed(self, frame: FrameView) -> bool:
        """The fingers closed on something (proprioception: their gap)."""
        p = frame.proprioception if isinstance(frame.proprioception, dict) else {}
        return "gripper" in p and HOLD_WIDTH_M[0] < float(p["gripper"]) < HOLD_WIDTH_M[1]

    def _held(self, frame: FrameView, xyz: np.ndarray) -> bool:
        p = frame.proprioception if isinstance(frame.proprioception, dict) else {}
        if "ee" not in p or not self._closed(frame):
            return False
        return float(np.linalg.norm(np.asarray(p["ee"], float) - xyz)) < HOLD_REACH_M

    # ---- judgements --------------------------------------------------------------------------------
    def holds(self, terms: list, frames: list[FrameView]) -> tuple[bool, str]:
        if not terms:
            return False, "the goal names nothing that can be checked"
        for term in terms:
            ok, why = self._term(term, frames)
            if not ok:
                return False, why
        return True, "it looks done"

    def _term(self, term: list, frames: list[FrameView]) -> tuple[bool, str]:
        latest = frames[-1]
        if term[0] == "Not":
            inner = term[1]
            if self.detect(latest, _code(inner[1])) is None:
                return False, f"the {inner[1]} is not in view"
            ok, _ = self._relation(inner, latest, frames[:-1])
            return (not ok), (f"the {inner[1]} is still {inner[0].lower()} the {inner[2]}" if ok else "it looks done")
        if term[0] in ("Open", "Closed"):
            q = self.slide(latest)
            if q is None:
                return False, "the drawer is not in view"
            ok = q >= OPEN_LOOKS_M if term[0] == "Open" else q <= CLOSED_LOOKS_M
            return ok, f"the drawer looks {'open' if q >= OPEN_LOOKS_M else 'shut' if q <= CLOSED_LOOKS_M else 'ajar'}"
        ok, why = self._relation(term, latest, frames[:-1])
        if ok or why != "unseen":
            return ok, why
        # hidden now (by the arm, a container's wall, a shut drawer): an earlier supplied frame showed
        # it there, and nothing shows it taken away since: the place is still seen where it was (the
        # drawer: shut) and the hand is not closed on anything
        place = term[2]
        if place == "drawer":
            q = self.slide(latest)
            still = q is not None and q <= CLOSED_LOOKS_M
        else:
            still = self.detect(latest, _code(place)) is not None and not self._closed(latest)
        if still:
            for frame in reversed(frames[:-1]):
                ok, _ = self._relation(term, frame, frames[:frames.index(frame)])
                if ok:
                    return True, f"R_{frame.request_id} showed it {term[0].lower()} the {place}; hidden now"
        return False, f"the {term[1]} is not in view"

    def _relation(self, term: list, frame: FrameView, earlier: list = ()) -> tuple[bool, str]:
        """In / On (subject, place) in one frame; why = "unseen" when the subject is not seen. An
        object to stack on that this frame does not show (hidden under what was put on it) is where
        the latest of the ``earlier`` frames that shows it saw it."""
        op, subject, place = term[0], term[1], term[2]
        blob = self.detect(frame, _code(subject))
        if blob is None:
            return False, "unseen"
        xyz = self.position(frame, blob)
        if self._held(frame, xyz):
            return False, f"the {subject} is still in the hand"
        if place in C.OBJECT_VOCAB:
            seen_in = next((f for f in [frame, *reversed(earlier)] if self.detect(f, _code(place)) is not None), None)
            if seen_in is None:
                return False, f"the {place} is not in view"
            u = self.position(seen_in, self.detect(seen_in, _code(place)))
            ok = np.linalg.norm(xyz[:2] - u[:2]) <= STACK_XY_M and xyz[2] >= u[2] + STACK_DZ_M
            return bool(ok), f"the {subject} {'is' if ok else 'is not'} on the {place}"
        fp = self._footprint(frame, place)
        if fp is None:
            return False, f"the {place} is not in view"
        centre, half, floor_z, rim_z = fp
        inside = abs(xyz[0] - centre[0]) <= half[0] and abs(xyz[1] - centre[1]) <= half[1]
        low = floor_z - 0.01 <= xyz[2] <= rim_z + REST_SLACK_M
        ok = bool(inside and low)
        where = "in" if op == "In" else "on"
        return ok, f"the {subject} {'is' if ok else 'is not'} {where} the {place}"

