"""The offline revision agent's catalogue: source revisions aimed at the harness's mechanisms.

Each entry is a hypothesis template plus exact edits (old text -> new text, each applied exactly
once) to a harness file, and the mechanism tag the changed code logs when it acts, so the
assessment can measure whether it triggered (u) and where. Entries address failure signatures the
offline analysis agent detects; they compose (distinct anchors), so a lineage can stack them. The
catalogue serves both initial harnesses: an entry whose anchors a source lacks is never proposed
for it (the revision agent checks), so "arm-*" entries only meet the table-top harness.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Revision:
    name: str
    signature: str  # the failure signature it addresses
    mechanism: str  # the harness mechanism it changes
    tag: str  # the mechanism name the changed code logs when it acts
    hypothesis: str
    expected_effect: str
    indicator: str
    falsifier: str
    edits: tuple  # ((old, new), ...)
    also: tuple = ()  # further failure signatures it addresses, proposed after those aimed at them


CATALOGUE = (
    Revision(
        name="completion-needs-vla-stop",
        signature="premature_completion",
        mechanism="completion",
        tag="completion_deferred",
        hypothesis="The completion policy ends the episode on a single 'complete' verdict; near the "
                   "final landmark the reasoner sometimes says complete before the robot is there. "
                   "The VLA's own stop means it has reached what it is looking at.",
        expected_effect="fewer episodes declared complete short of the final goal; success up on "
                        "those instances, no change elsewhere",
        indicator="'completion_deferred' logged at a boundary where the parent stopped",
        falsifier="the deferred episodes still end short of the goal, or time out instead",
        edits=(('                    stop = bool(verdict["complete"])\n',
                '                    stop = bool(verdict["complete"]) and stopped\n'
                '                    if verdict["complete"] and not stopped:\n'
                '                        mechanisms.append("completion_deferred")\n'),)),
    Revision(
        name="progress-confirm-twice",
        signature="lost_after_advance",
        mechanism="progress",
        tag="progress_unconfirmed",
        hypothesis="The progress policy advances on one 'reached' verdict; a wrong verdict moves the "
                   "plan to a goal whose target cannot be seen yet, and the VLA searches in vain.",
        expected_effect="fewer premature advances; fewer timeouts after an advance",
        indicator="'progress_unconfirmed' logged where the parent advanced",
        falsifier="timeouts after an advance persist at the same rate",
        edits=(('    confirm_boundaries: int = 1  # consecutive "reached" answers before a goal advances\n',
                '    confirm_boundaries: int = 2  # consecutive "reached" answers before a goal advances\n'),
               ('    s.confirmations = s.confirmations + 1 if status["reached"] else 0\n',
                '    s.confirmations = s.confirmations + 1 if status["reached"] else 0\n'
                '    if status["reached"] and s.confirmations < p.confirm_boundaries:\n'
                '        mechanisms.append("progress_unconfirmed")\n'))),
    Revision(
        name="rollback-when-target-never-seen",
        signature="lost_after_advance",
        mechanism="recover",
        tag="rollback",
        hypothesis="After an advance whose new target is never seen, recovery keeps searching for it "
                   "forever; the earlier goal was probably not really done, so roll back to it.",
        expected_effect="episodes stuck after an advance resume the previous goal and finish",
        indicator="'rollback' logged after a long unseen stretch",
        falsifier="rolled-back episodes still time out",
        edits=(('    max_recover_boundaries: int = 6  # give up a corrective query after this many boundaries\n',
                '    max_recover_boundaries: int = 6  # give up a corrective query after this many boundaries\n'
                '    rollback_boundaries: int = 10  # unseen new target for this long: roll back\n'),
               ('        target = s.goals[s.index]["target"]\n',
                '        target = s.goals[s.index]["target"]\n'
                '        if (s.index > 0 and s.last_seen < 0 and s.checkpoints\n'
                '                and R - s.checkpoints[-1] >= p.rollback_boundaries):\n'
                '            s.checkpoints.pop()\n'
                '            s.index -= 1\n'
                '            s.confirmations, s.mode, s.recover_since = 0, "execute", -1\n'
                '            s.query = s.goals[s.index]["instruction"]\n'
                '            target = s.goals[s.index]["target"]\n'
                '            refresh, progress = True, "rollback"\n'
                '            mechanisms.append("rollback")\n'
                '            deviation = False\n'))),
    Revision(
        name="narrow-vla-context",
        signature="recover_thrash",
        mechanism="context",
        tag="context_narrow",
        hypothesis="Within a goal the VLA attends to 4 buffered frames and acts on stale views of its "
                   "target after it turns, so recovery and execution alternate.",
        expected_effect="fewer recover/recover_end cycles per episode",
        indicator="'context_narrow' logged at every boundary (the VLA attends to 2 frames)",
        falsifier="the number of recovery cycles does not drop",
        edits=(('    vla_frames: int = 4  # frames of the VLA\'s buffer it attends to\n',
                '    vla_frames: int = 2  # frames of the VLA\'s buffer it attends to\n'),
               ('    refresh, stop, progress, mechanisms = False, False, "hold", []\n',
                '    refresh, stop, progress, mechanisms = False, False, "hold", ["context_narrow"]\n'))),
    Revision(
        name="more-checkpoint-frames",
        signature="generic",
        mechanism="context",
        tag="context_checkpoints",
        hypothesis="The reasoner sees at most 4 checkpoint frames; with long plans the evidence that "
                   "earlier goals were done falls out of its context.",
        expected_effect="completion and goal checks on long plans see all goal checkpoints",
        indicator="'context_checkpoints' logged when more than 4 checkpoints are passed",
        falsifier="no change on plans with more than 4 goals",
        edits=(('    checkpoints: int = 4  # goal-confirmation frames kept for the reasoner\n',
                '    checkpoints: int = 8  # goal-confirmation frames kept for the reasoner\n'),
               ('    stopped = bool(obs.executor_feedback.get("stopped"))\n',
                '    stopped = bool(obs.executor_feedback.get("stopped"))\n'
                '    if len(s.checkpoints) > 4:\n'
                '        mechanisms.append("context_checkpoints")\n'))),
)




# Table-top harness (harness/revisions/initial_arm.py). "completion-needs-vla-stop" above applies
# to it too: its completion policy has the same line.
CATALOGUE += (
    Revision(
        name="arm-completion-confirm-twice",
        signature="premature_completion",
        mechanism="completion",
        tag="completion_unconfirmed",
        hypothesis="One 'complete' verdict ends the episode; while the last object is still over its "
                   "place the reasoner can judge it done too early, and a second look one boundary "
                   "later would catch it.",
        expected_effect="fewer episodes declared complete with a goal predicate false",
        indicator="'completion_unconfirmed' logged at a boundary where the parent stopped",
        falsifier="declared-but-unsuccessful episodes stay as frequent",
        edits=(('    check: list = field(default_factory=list)  # without a task plan: the stages completion checks\n',
                '    check: list = field(default_factory=list)  # without a task plan: the stages completion checks\n'
                '    completes: int = 0  # consecutive "complete" verdicts\n'),
               ('                    evidence = verdict["evidence"]\n',
                '                    evidence = verdict["evidence"]\n'
                '                    s.completes = s.completes + 1 if stop else 0\n'
                '                    if stop and s.completes < 2:\n'
                '                        stop = False\n'
                '                        mechanisms.append("completion_unconfirmed")\n'))),
    Revision(
        name="arm-completion-checks-earlier-stages",
        signature="stage_undone",
        mechanism="completion",
        tag="rollback",
        hypothesis="Completion checks only the last stage; an earlier placement that a later motion "
                   "undid (an object knocked off its place) goes unnoticed, and the episode is declared "
                   "done. Checking every lasting stage, and going back to the first one found undone, "
                   "would repair it.",
        expected_effect="fewer episodes declared complete with an earlier stage undone; more rollbacks",
        indicator="'rollback' logged where the parent declared completion",
        falsifier="declared-but-unsuccessful episodes persist, or rollbacks end in timeouts",
        edits=(("    return s.goals[s.index:] if s.params.task_plan else _lasting(s.check or s.goals)\n",
                "    return _lasting(s.check or s.goals)  # every lasting stage, not only the remaining one\n"),
               ("                except ReasonerError:\n                    stop = False\n",
                "                except ReasonerError:\n                    stop = False\n"
                "                if not stop and p.task_plan:\n"
                "                    for k, g in enumerate(s.goals[:-1]):\n"
                "                        if g not in _lasting(s.goals):\n"
                "                            continue\n"
                "                        try:\n"
                "                            undone = not reasoner.ask(\"goal_status\", goal=g, frames=[R])[\"reached\"]\n"
                "                        except ReasonerError:\n"
                "                            break\n"
                "                        if undone:\n"
                "                            s.index, s.mode, s.retries, s.confirmations = k, \"recover\", 1, 0\n"
                "                            s.query, refresh, progress = _stage_query(s), True, \"rollback\"\n"
                "                            mechanisms.append(\"rollback\")\n"
                "                            break\n")),
        also=("stage_skipped",)),
    Revision(
        name="arm-progress-confirm-twice",
        signature="stage_skipped",
        mechanism="progress",
        tag="progress_unconfirmed",
        hypothesis="A stage advances on one 'reached' verdict; a wrong verdict hands the VLA the next "
                   "stage with the last one undone, and neither the retries that follow nor the "
                   "completion check, which looks only at the stages left, can fix it.",
        expected_effect="fewer stages found undone at the end (rollbacks) and fewer retries after an advance",
        indicator="'progress_unconfirmed' logged where the parent advanced",
        falsifier="rollbacks and retries after advances persist",
        edits=(('    confirm_boundaries: int = 1  # consecutive "reached" answers before a stage advances\n',
                '    confirm_boundaries: int = 2  # consecutive "reached" answers before a stage advances\n'),
               ('    s.confirmations = s.confirmations + 1 if status["reached"] else 0\n',
                '    s.confirmations = s.confirmations + 1 if status["reached"] else 0\n'
                '    if status["reached"] and s.confirmations < p.confirm_boundaries:\n'
                '        mechanisms.append("progress_unconfirmed")\n'),
               ('    elif p.recover and stopped:\n',  # a stage waiting for its second look is no failure
                '    elif p.recover and stopped and not status["reached"]:\n')),
        also=("lost_after_advance",)),
    Revision(
        name="arm-retry-keeps-memory",
        signature="recover_thrash",
        mechanism="context",
        tag="retry_keep_memory",
        hypothesis="Every retry clears the VLA's visual memory; with the arm over the object the camera "
                   "cannot see it, so the VLA spends the retry looking for what it already knew.",
        expected_effect="retries start their skill sooner; fewer timeouts with many retries",
        indicator="'retry_keep_memory' logged at each retry",
        falsifier="retry counts and timeouts unchanged, or retries now aim at stale places",
        edits=(('            refresh = True  # a retry must not act on where things were before the failure\n',
                '            refresh = False  # keep what the VLA saw: the arm may hide the object now\n'
                '            mechanisms.append("retry_keep_memory")\n'),)),
    Revision(
        name="arm-more-retries",
        signature="recover_thrash",
        mechanism="recover",
        tag="retry_extra",
        hypothesis="After three retries a stage is given up; grasps that miss twice in a row then cost "
                   "the whole episode.",
        expected_effect="stages given up less often; success up where a fourth or fifth try lands",
        indicator="'retry_extra' logged on a fourth or later retry",
        falsifier="extra retries fail as well and only burn time",
        edits=(('    max_retries: int = 3  # corrective retries of one stage before moving on regardless\n',
                '    max_retries: int = 5  # corrective retries of one stage before moving on regardless\n'),
               ('            s.mode, s.retries = "recover", s.retries + 1\n',
                '            s.mode, s.retries = "recover", s.retries + 1\n'
                '            if s.retries > 3:\n'
                '                mechanisms.append("retry_extra")\n'))),
)

BY_NAME = {r.name: r for r in CATALOGUE}
