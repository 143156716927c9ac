"""``perceiving``: the offline navigation reasoner that judges only from the frames it is sent.
A deterministic stand-in for a VLM, NOT a model.

It reads the frames the harness chose (segmentation, depth) and the proprioception the harness
received with each (odometry [x, y, yaw] relative to the start), plus the payload (instruction,
goal, remaining goals). It never sees a true pose, a goal position or the instance record, so it
needs ``truth=None`` and ``FrameView.pose=None`` (``privileged = False``).

How it judges (every threshold below is a named constant):

- detection: the goal's target ("blue doorway") is its semantic code's blob in a frame. A blob that
  is small, far, cut by the frame border or by a nearer thing, or (a landmark) seen edge-on is
  missed with a probability that grows with that difficulty (harness.reasoners.perception); a
  same-coloured thing of another class, or the same class in a look-alike colour, is taken for the
  target now and then, more often when the target itself is not seen.
- reached, landmark: the blob in the latest frame is "right in front": its nearest depth, read with
  noise that grows with range, within the class's usual stopping distance + REACH_SLACK_M.
- reached, doorway: passed through. Either an earlier supplied frame saw it near and centred and
  the odometry since then has carried the robot past the doorway's plane. One view cannot show a
  passage: ahead, however near, the doorway is not passed yet, and once passed it is out of view
  (so a harness that sends only the latest frame never gets a doorway confirmed).
- direction: from the target's bearing in the latest frame that shows it, carried to the latest
  pose by the odometry since; "unknown" if no supplied frame shows it.
- task_status: the final remaining goal reached in the latest frame and every earlier remaining
  goal shown reached by some supplied frame.

``skill`` (the CLI's ``--reasoner-skill``, 0..1, default 0.8) scales every perceptual error: at 1
it misjudges nothing that the frames show (but still cannot know what they do not show); at 0 a
hard view is misjudged with probability up to MISS_GAIN / CONFUSE_GAIN times its difficulty.
Every decision is keyed by a hash of a quantised summary of what is perceived (blob sizes,
positions, depths; odometry) plus the question, never a fresh coin: the same view gets the same
answer, so errors are correlated in time, and parent and child revisions that see the same view
are judged alike.
"""

from __future__ import annotations

import math

import numpy as np

from envs_mjx.go2 import constants as C
from harness.reasoners.base import FrameView
from harness.reasoners.oracle import OracleReasoner, _target_of
from harness.reasoners.perception import Blob, Perceiver, colour_similarity, difficulty, normal

FULL_PIXELS = 24  # a blob this large is not hard to see for its size
FAR_M = 8.0  # nearest depth at which range alone makes a blob as hard as it gets
OTHER_CLASS_SIMILARITY = 0.7  # a same-coloured landmark of another class
RANGE_NOISE = (0.05, 0.6)  # relative depth-reading SD = (1 - skill) * (a + b * near / FAR_M)
REACH_SLACK_M = 0.15  # "right in front": nearest depth within the class's stop distance + this
DOOR_NEAR_M = 2.5  # a doorway seen this near and CENTRED_DEG centred is a passage's start
DOOR_PAST_M = 0.1  # the body's centre carried this far beyond the doorway's plane (the camera 0.4 m): through it
DOOR_LATERAL_M = 1.0  # ... and no further than this to its side
CENTRED_DEG = 35.0
CAMERA_FORWARD_M = C.CAMERA_FORWARD  # the camera sits ahead of the odometry's origin
CAMERA_HEIGHT_M = C.CAMERA_HEIGHT  # ... and this high: a floor point's depth is its slant range
_PLANNER = OracleReasoner(error_rate=0.0)  # its plan parses the instruction text only


def _bearing(blob: Blob) -> float:
    """Horizontal angle of the blob's centroid, left positive (the camera's horizontal FOV)."""
    hf = math.tan(math.radians(C.CAMERA_HFOV_DEG) / 2)
    u = (blob.col + 0.5) / blob.width * 2 - 1
    return math.atan(-u * hf)


def _odometry(frame: FrameView):
    odo = frame.proprioception.get("odometry") if isinstance(frame.proprioception, dict) else None
    return None if odo is None else np.asarray(odo[:3], float)


def _code(target_text: str):
    tc = _target_of(target_text or "")
    return None if tc is None else C.semantic_code(*tc)


def _confusability(target: int, other: int) -> float:
    t, o = C.decode_code(target), C.decode_code(other)
    if t is None or o is None or t == o:
        return 0.0
    (tcls, tcol), (ocls, ocol) = t, o
    if (tcls == "doorway") != (ocls == "doorway"):
        return 0.0  # a doorway does not look like furniture
    if tcls == ocls:
        return colour_similarity(C.COLORS[tcol], C.COLORS[ocol])
    return OTHER_CLASS_SIMILARITY if tcol == ocol else 0.0


class PerceivingReasoner(Perceiver):
    planner = _PLANNER
    _confusability = staticmethod(_confusability)
    codes = (C.SEG_OBJECT_BASE, C.SEG_WALL)

    def _goal_status(self, goal: dict, frames: list[FrameView]) -> dict:
        target = goal.get("target", "")
        code = _code(target)
        latest = frames[-1]
        if code is None:
            return {"reached": False, "visible": False, "direction": "unknown",
                    "evidence": f"R_{latest.request_id}: nothing in view matches {target!r}"}
        seen = self.detect(latest, code)
        reached = self.reached(code, frames, len(frames) - 1)
        direction = self.direction(code, frames)
        what = ("not in view" if seen is None else
                f"in view, about {self.range_m(seen, latest):.1f} m away"
                + ("" if seen.code == code else f" (a {' '.join(C.decode_code(seen.code)[::-1])} taken for it)"))
        return {"reached": bool(reached), "visible": seen is not None, "direction": direction,
                "evidence": f"R_{latest.request_id}: the {target} is {what}; "
                            f"{'it looks reached' if reached else 'not reached yet'}"}

    def _task_status(self, remaining: list, frames: list[FrameView]) -> dict:
        if not remaining:
            return {"complete": True, "evidence": "no goals remain"}
        latest = frames[-1]
        final = _code(remaining[-1].get("target", ""))
        done = final is not None and self.reached(final, frames, len(frames) - 1)
        missing = []
        for g in remaining[:-1]:  # earlier goals need some supplied frame that shows them done
            code = _code(g.get("target", ""))
            if code is None or not any(self.reached(code, frames, k) for k in range(len(frames))):
                missing.append(g.get("target", "?"))
        why = "the final goal looks reached" if done else "the final goal does not look reached"
        if missing:
            why += f"; no frame shows {', '.join(missing)} done"
        return {"complete": bool(done and not missing), "evidence": f"R_{latest.request_id}: {why}"}

    # ---- perception ----------------------------------------------------------------------------
    def _difficulty(self, blob: Blob) -> float:
        view = 0.0
        cls = C.decode_code(blob.code)[0]
        if cls in C.LANDMARK_CLASSES and blob.occlusion < 0.2:  # uncut: its width tells the viewpoint
            hf = math.tan(math.radians(C.CAMERA_HFOV_DEG) / 2)
            width = (blob.cols[1] - blob.cols[0] + 1) * blob.depth * 2 * hf / blob.width
            view = 1.0 - width / (2 * C.LANDMARK_CLASSES[cls][0][0])
        return difficulty(blob, FULL_PIXELS, FAR_M, view)


    def range_m(self, blob: Blob, frame: FrameView) -> float:
        """The blob's nearest depth as read by eye: noisier the further it is."""
        a, b = RANGE_NOISE
        sd = (1.0 - self.skill) * (a + b * blob.near / FAR_M)
        z = normal(self.seed, "range", blob.summary(), self._odo_key(frame))
        return max(0.0, blob.near * (1.0 + sd * z))

    def _odo_key(self, frame: FrameView):
        odo = _odometry(frame)
        return None if odo is None else (round(odo[0] / 0.25), round(odo[1] / 0.25), round(odo[2] / 0.2))

    # ---- judgements ------------------------------------------------------------------------------
    def reached(self, code: int, frames: list[FrameView], k: int) -> bool:
        """Whether frames[k] (with the frames before it) shows the goal of target ``code`` done."""
        frame = frames[k]
        seen = self.detect(frame, code)
        if C.decode_code(code)[0] != "doorway":
            if seen is None:
                return False
            stop = C.LANDMARK_CLASSES.get(C.decode_code(seen.code)[0], (None, 0.8))[1]
            return self.range_m(seen, frame) <= stop + REACH_SLACK_M
        now = _odometry(frame)
        if now is None:
            return False
        for earlier in frames[:k]:
            s = self.detect(earlier, code)
            then = _odometry(earlier)
            if s is None or then is None or abs(math.degrees(_bearing(s))) >= CENTRED_DEG:
                continue
            if s.rows[1] >= earlier.segmentation.shape[0] - 1:
                continue  # the mat runs out of the frame's bottom: its near edge, where we measure from, is unseen
            d = self.range_m(s, earlier)
            if d > DOOR_NEAR_M:
                continue
            # the nearest depth is the slant range to the mat's near edge on the floor; along the floor:
            d = math.sqrt(max(d * d - CAMERA_HEIGHT_M ** 2, 0.0))
            heading = then[2] + _bearing(s)
            u = np.array([math.cos(heading), math.sin(heading)])
            # the doorway's plane: past the mat's near edge (its half depth) from the camera
            plane = then[:2] + u * (CAMERA_FORWARD_M + d + C.MAT_HALF[1])
            rel = now[:2] - plane
            if rel @ u >= DOOR_PAST_M and abs(rel[0] * u[1] - rel[1] * u[0]) <= DOOR_LATERAL_M:
                return True
        return False

    def direction(self, code: int, frames: list[FrameView]) -> str:
        latest = frames[-1]
        for frame in reversed(frames):
            seen = self.detect(frame, code)
            if seen is None:
                continue
            b = _bearing(seen)
            then, now = _odometry(frame), _odometry(latest)
            if frame is not latest and then is not None and now is not None:
                d = CAMERA_FORWARD_M + self.range_m(seen, frame)
                xy = then[:2] + d * np.array([math.cos(then[2] + b), math.sin(then[2] + b)])
                b = math.atan2(xy[1] - now[1], xy[0] - now[0]) - now[2]
            b = (b + math.pi) % (2 * math.pi) - math.pi
            return ("ahead" if abs(b) < math.radians(30) else "behind" if abs(b) > math.radians(135)
                    else "left" if b > 0 else "right")
        return "unknown"
