"""Initial Harness for long-horizon navigation: candidate 0 of every adaptation run.

A plain first design, not tuned on the test split. Five mechanisms, each an editable policy with
named parameters and each switchable off through ``Task.options`` (the runtime ablations):

- task plan      ("task_plan"):    the reasoner splits the instruction into ordered goals; the VLA
                                   is given one goal at a time. Off: the whole instruction.
- progress       (always on):      a goal advances only when the reasoner confirms it reached.
- context        ("buffer_reset"): the VLA's visual buffer is refreshed when its goal or mode changes;
                                   the reasoner sees the frames where earlier goals were confirmed
                                   (checkpoints), the ``recent_frames`` boundaries before this one
                                   and the latest frame;
                 ("compact_context" on): the reasoner sees only the latest frame.
- recovery       ("recover"):      when the VLA stops short, stalls or loses its target, a corrective
                                   query is kept until the target is back in view.
                 ("recover_query"): what the corrective query says: "look_for" turns toward where
                                   the reasoner last placed the target (right when it cannot tell)
                                   and names the target; "explore" only turns, naming nothing, so
                                   a VLA that takes the target for near and in view moves all the same.
                 ("resume_query"): what the VLA is told when a correction ends: "clause", the goal's
                                   instruction as planned; "skill", the same without the clause's
                                   leading turn ("turn around and ..."), which was meant for the
                                   heading at the goal's start, not for the heading the correction left.
- completion     ("completion"):   the stop is declared only when the reasoner confirms the final
                                   goal against the remaining goals on ``confirm_stop`` consecutive
                                   boundaries. Off: stop when the VLA stops on the last goal.

Why the stop is confirmed on two boundaries while a goal advances on one: an advance that was
premature still leaves the later goals and the completion check to catch it, but the stop ends the
episode and nothing can take it back; a reasoner judging from one frame errs now and then (a
target at the edge of its stopping distance while the robot is still moving), so the one
irreversible decision gets a second look, one boundary later.

``ALTERNATIVES`` lists, for each parameter that picks a behaviour rather than a number, the
behaviours it may take (the first is this harness's); the revision space swaps among them.

Why the reasoner gets the recent frames: whether a goal is reached is not always visible in one
frame. A doorway passage is the clearest case: ahead of it, however near, the robot has not passed
it yet; once through, the doorway is behind the camera. Only frames of the approach together with
the motion since (odometry) show a passage, so a judge of "went through the blue doorway" must be
shown the approach. At 0.5 m/s and a boundary every 1.5 s, three boundaries cover the last ~2 m,
about the approach from where a doorway fills the view to its plane and a little beyond;
checkpoints alone (frames where earlier goals were confirmed) never show it. Twelve frames at most reach the reasoner per
question, so checkpoints (4) + recent (3) + latest stay well inside that.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

from harness.api import API_VERSION, Handoff, ReasonerError  # noqa: F401

API_VERSION = API_VERSION

ALTERNATIVES = {
    "recover_query": ("look_for", "explore"),
    "resume_query": ("clause", "skill"),
}
_LEADING_TURN = re.compile(r"^\s*turn\s+(?:left|right|around)\s*,?\s*(?:and\s+)?(?:then\s+)?", re.I)


@dataclass(frozen=True)
class Params:
    task_plan: bool = True
    buffer_reset: bool = True
    recover: bool = True
    completion: bool = True
    compact_context: bool = False
    vla_frames: int = 4  # frames of the VLA's buffer it attends to
    confirm_boundaries: int = 1  # consecutive "reached" answers before a goal advances
    confirm_stop: int = 2  # consecutive boundaries the completion check must pass before the stop
    stall_boundaries: int = 2  # boundaries without motion that count as a stall
    stall_distance: float = 0.10  # metres
    lost_boundaries: int = 3  # boundaries without the target in view that count as lost
    max_recover_boundaries: int = 6  # give up a corrective query after this many boundaries
    checkpoints: int = 4  # goal-confirmation frames kept for the reasoner
    recent_frames: int = 3  # boundaries before the latest whose frames the reasoner also sees
    recover_query: str = "look_for"  # the corrective query (ALTERNATIVES)
    resume_query: str = "clause"  # the query when a correction ends (ALTERNATIVES)


@dataclass
class State:
    params: Params
    instruction: str
    goals: list = field(default_factory=list)
    index: int = 0
    mode: str = "execute"
    query: str = ""
    confirmations: int = 0
    checkpoints: list = field(default_factory=list)  # R_i at which each goal was confirmed
    last_seen: int = -1  # R_i of the last boundary with the current target in view
    positions: list = field(default_factory=list)
    recover_since: int = -1
    stop_votes: int = 0  # consecutive boundaries the completion check has passed
    seen: list = field(default_factory=list)  # R_i of the boundaries so far (the recent frames)


def reset(task, reasoner):
    params = Params(**{k: v for k, v in task.options.items() if k in Params.__dataclass_fields__})
    state = State(params=params, instruction=task.instruction)
    if params.task_plan:
        try:
            state.goals = list(reasoner.ask("plan", instruction=task.instruction)["goals"])
        except ReasonerError:
            state.goals = []
    if not state.goals:  # no plan: the whole instruction is one goal, judged by its last target
        state.goals = [{"instruction": task.instruction, "completion": "the instruction is carried out",
                        "target": _last_target(reasoner, task.instruction)}]
    state.query = state.goals[0]["instruction"] if params.task_plan else task.instruction
    return state


def _last_target(reasoner, instruction):
    try:
        goals = reasoner.ask("plan", instruction=instruction)["goals"]
        return goals[-1]["target"]
    except (ReasonerError, KeyError, IndexError):
        return "unknown"


def _reasoner_frames(s: State, latest: int) -> list:
    if s.params.compact_context:
        return [latest]
    p = s.params
    recent = s.seen[-p.recent_frames - 1:-1] if p.recent_frames > 0 else []
    earlier = set(s.checkpoints[-p.checkpoints:] if p.checkpoints > 0 else []) | set(recent)
    return sorted(r for r in earlier if r < latest) + [latest]


def _resumed(s: State) -> str:
    """The query when a correction ends."""
    if not s.params.task_plan:
        return s.instruction
    text = s.goals[s.index]["instruction"]
    if s.params.resume_query == "skill":
        text = _LEADING_TURN.sub("", text, count=1) or text
    return text


def _stalled(s: State) -> bool:
    n = s.params.stall_boundaries
    if len(s.positions) <= n:
        return False
    (x0, y0), (x1, y1) = s.positions[-1 - n], s.positions[-1]
    return ((x1 - x0) ** 2 + (y1 - y0) ** 2) ** 0.5 < s.params.stall_distance


def step(s: State, obs, reasoner):
    p = s.params
    R = obs.request_id
    s.positions.append(tuple(obs.proprioception["odometry"][:2]))
    s.seen.append(R)
    goal = s.goals[s.index]
    last = s.index == len(s.goals) - 1
    refresh, stop, progress, mechanisms = False, False, "hold", []
    try:
        status = reasoner.ask("goal_status", goal=goal, frames=_reasoner_frames(s, R))
    except ReasonerError as e:  # no answer: keep the current query
        return Handoff(query=s.query, state=s, vla_frames=p.vla_frames, mode=s.mode,
                       goal_index=s.index, evidence=f"reasoner unavailable: {e}"[:300])
    if status["visible"]:
        s.last_seen = R
    s.confirmations = s.confirmations + 1 if status["reached"] else 0
    stopped = bool(obs.executor_feedback.get("stopped"))

    if not (last and s.confirmations >= p.confirm_boundaries):
        s.stop_votes = 0
    if s.confirmations >= p.confirm_boundaries:
        mechanisms.append("progress")
        if last:
            if p.completion:
                mechanisms.append("completion")
                remaining = s.goals[s.index:] if p.task_plan else s.goals
                try:
                    verdict = reasoner.ask("task_status", remaining=remaining,
                                           frames=_reasoner_frames(s, R))
                    s.stop_votes = s.stop_votes + 1 if verdict["complete"] else 0
                except ReasonerError:
                    s.stop_votes = 0
                stop = s.stop_votes >= p.confirm_stop
            else:
                stop = stopped
            progress = "complete" if stop else "hold"
        elif p.task_plan:
            s.checkpoints.append(R)
            s.index += 1
            s.confirmations, s.last_seen, s.mode, s.recover_since = 0, -1, "execute", -1
            s.query = s.goals[s.index]["instruction"]
            refresh = p.buffer_reset
            progress = "advance"
            mechanisms.append("buffer_reset" if refresh else "no_buffer_reset")
    elif p.recover:
        lost = s.last_seen >= 0 and R - s.last_seen >= p.lost_boundaries
        deviation = (stopped and not status["reached"]) or _stalled(s) or lost
        target = s.goals[s.index]["target"]
        if s.mode == "recover":
            if status["visible"] or R - s.recover_since >= p.max_recover_boundaries:
                s.mode, s.recover_since = "execute", -1
                s.query = _resumed(s)
                refresh = p.buffer_reset
                mechanisms.append("recover_end")
        elif deviation:
            s.mode, s.recover_since = "recover", R
            turn = {"left": "turn left and ", "right": "turn right and ",
                    "behind": "turn around and "}.get(status["direction"], "turn right and ")
            if p.recover_query == "look_for" and target != "unknown":
                s.query = f"{turn}look for the {target}"
            else:  # a turn alone: the VLA is sent no target to approach or stop by
                s.query = turn.removesuffix(" and ") if target != "unknown" else "turn around"
            refresh = True  # a corrective query must not be read against stale frames
            mechanisms.append("recover")
    if not p.completion and not p.task_plan and stopped:
        stop, progress = True, "complete"
    if not p.task_plan and s.mode == "execute":
        s.query = s.instruction
    return Handoff(query="" if stop else s.query, state=s, stop=stop, refresh=refresh,
                   vla_frames=p.vla_frames, progress=progress, mode=s.mode, goal_index=s.index,
                   evidence=status.get("evidence", "")[:300], mechanisms=tuple(mechanisms))
