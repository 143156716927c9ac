"""Initial Harness for long-horizon table-top manipulation: candidate 0 of every arena adaptation run.

A plain first design, not tuned on the test split. The same five mechanisms as the navigation
harness, each an editable policy with named parameters and each switchable off through
``Task.options`` (the runtime ablations):

- task plan      ("task_plan"):    the reasoner splits the instruction into ordered stages; the VLA
                                   gets one stage at a time. Off: the whole instruction.
- progress       (always on):      a stage advances only when the reasoner confirms it done.
- context        ("buffer_reset"): the VLA's visual memory is refreshed when its stage or mode
                                   changes; ("compact_context" on): the reasoner sees only the
                                   latest frame, no checkpoints.
- recovery       ("recover"):      when the VLA stops (done or failed) with the stage not done, a
                                   corrective retry of the stage is kept until it is done.
- completion     ("completion"):   the stop is declared only when the reasoner confirms every
                                   lasting stage (an "open" that a later "close" undoes is left
                                   out), earlier ones included, against the latest frame; an earlier
                                   stage found undone again is rolled back to (at most
                                   ``max_rollbacks`` times). Off: stop when the VLA stops on the
                                   last stage.

Why the completion check looks at earlier stages: on a table, a later motion can undo an earlier
placement (an arm that sweeps past knocks the peach off the plate), and the instruction asks for
the final state, not for each stage once. An engineer who writes a completion check before any
adaptation checks what the instruction asks for; checking only the last stage would be a
weakened design.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from harness.api import API_VERSION, Handoff, ReasonerError  # noqa: F401

API_VERSION = API_VERSION


@dataclass(frozen=True)
class Params:
    task_plan: bool = True
    buffer_reset: bool = True
    recover: bool = True
    completion: bool = True
    compact_context: bool = False
    vla_frames: int = 4
    confirm_boundaries: int = 1  # consecutive "reached" answers before a stage advances
    max_retries: int = 3  # corrective retries of one stage before moving on regardless
    checkpoints: int = 4  # stage-confirmation frames kept for the reasoner
    max_rollbacks: int = 3  # returns to an earlier stage found undone (then: keep checking)


@dataclass
class State:
    params: Params
    instruction: str
    goals: list = field(default_factory=list)
    index: int = 0
    mode: str = "execute"
    query: str = ""
    confirmations: int = 0
    retries: int = 0
    checkpoints: list = field(default_factory=list)
    check: list = field(default_factory=list)  # without a task plan: the stages completion checks
    rollbacks: int = 0


def reset(task, reasoner):
    params = Params(**{k: v for k, v in task.options.items() if k in Params.__dataclass_fields__})
    s = State(params=params, instruction=task.instruction)
    if params.task_plan:
        try:
            s.goals = list(reasoner.ask("plan", instruction=task.instruction)["goals"])
        except ReasonerError:
            s.goals = []
    if not params.task_plan or not s.goals:
        s.goals = [{"instruction": task.instruction, "completion": "the instruction is carried out",
                    "target": "unknown"}]
        if not params.task_plan:  # judged stage by stage all the same, for completion
            try:
                s.check = list(reasoner.ask("plan", instruction=task.instruction)["goals"])
            except ReasonerError:
                s.check = []
    s.query = s.goals[0]["instruction"]
    return s


def _frames(s: State, latest: int) -> list:
    if s.params.compact_context:
        return [latest]
    return [r for r in s.checkpoints[-s.params.checkpoints:] if r != latest] + [latest]


def _stage_query(s: State) -> str:
    text = s.goals[s.index]["instruction"]
    return text if s.mode == "execute" else f"retry {s.retries}: {text}"


def _lasting(goals: list) -> list:
    """Goals whose effect should still hold at the end: an "open ..." stage that a later "close ..."
    stage undoes is left out."""
    texts = [g["instruction"].lower() for g in goals]
    return [g for k, g in enumerate(goals)
            if not (texts[k].startswith("open") and any(t.startswith("close") for t in texts[k + 1:]))]


def _remaining(s: State) -> list:
    """What the completion check asks about: every stage whose effect should hold at the end."""
    return _lasting(s.check or s.goals)


def _first_undone(s: State, R: int, reasoner):
    """The first earlier lasting stage the reasoner no longer sees done (None if all look done)."""
    lasting = _lasting(s.goals)
    for k, g in enumerate(s.goals[:-1]):
        if g not in lasting:
            continue
        try:
            if not reasoner.ask("goal_status", goal=g, frames=[R])["reached"]:
                return k
        except ReasonerError:
            return None
    return None


def step(s: State, obs, reasoner):
    p = s.params
    R = obs.request_id
    fb = obs.executor_feedback
    stopped = bool(fb.get("stopped"))
    last = s.index == len(s.goals) - 1
    refresh, stop, progress, mechanisms, evidence = False, False, "hold", [], ""
    goal = s.goals[s.index]
    try:
        if p.task_plan:
            status = reasoner.ask("goal_status", goal=goal, frames=_frames(s, R))
        else:  # one goal, the whole instruction: done when every planned stage is
            verdict = reasoner.ask("task_status", remaining=_lasting(s.check or s.goals), frames=_frames(s, R))
            status = {"reached": verdict["complete"], "evidence": verdict["evidence"]}
    except ReasonerError as e:
        return Handoff(query=s.query, state=s, vla_frames=p.vla_frames, mode=s.mode, goal_index=s.index,
                       evidence=f"reasoner unavailable: {e}"[:300])
    evidence = status.get("evidence", "")
    s.confirmations = s.confirmations + 1 if status["reached"] else 0

    if s.confirmations >= p.confirm_boundaries:
        mechanisms.append("progress")
        if last:
            if p.completion:
                mechanisms.append("completion")
                try:
                    verdict = reasoner.ask("task_status", remaining=_remaining(s), frames=_frames(s, R))
                    stop = bool(verdict["complete"])
                    evidence = verdict["evidence"]
                except ReasonerError:
                    stop = False
                if not stop and p.task_plan and s.rollbacks < p.max_rollbacks:
                    back = _first_undone(s, R, reasoner)
                    if back is not None:
                        s.index, s.mode, s.retries, s.confirmations = back, "recover", 1, 0
                        s.rollbacks += 1
                        s.query, refresh, progress = _stage_query(s), True, "rollback"
                        mechanisms.append("rollback")
            else:
                stop = stopped
            if stop:
                progress = "complete"
        else:
            s.checkpoints.append(R)
            s.index += 1
            s.confirmations, s.mode, s.retries = 0, "execute", 0
            s.query = _stage_query(s)
            refresh = p.buffer_reset
            progress = "advance"
            mechanisms.append("buffer_reset" if refresh else "no_buffer_reset")
    elif p.recover and stopped:
        if s.retries < p.max_retries:
            s.mode, s.retries = "recover", s.retries + 1
            s.query = _stage_query(s)
            refresh = True  # a retry must not act on where things were before the failure
            mechanisms.append("recover")
        elif not last and p.task_plan:  # give the stage up: later ones may still be done
            s.index, s.mode, s.retries, s.confirmations = s.index + 1, "execute", 0, 0
            s.query, refresh, progress = _stage_query(s), p.buffer_reset, "advance"
            mechanisms.append("give_up")
    if not p.completion and not p.recover and stopped and last:
        stop, progress = True, "complete"
    return Handoff(query="" if stop else s.query, state=s, stop=stop, refresh=refresh, vla_frames=p.vla_frames,
                   progress=progress, mode=s.mode, goal_index=s.index, evidence=evidence[:300],
                   mechanisms=tuple(mechanisms))
