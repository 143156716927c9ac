"""Completion units: when the harness declares the task done (z_t), the one irreversible decision."""

from harness.mechanisms.core import _ReasonerError, _Unit


class _AcceptVlaStop(_Unit):
    """Shared by the units that accept the VLA's stop: once ``evidence(b)`` has held at
    ``boundaries()`` consecutive boundaries where the base harness holds, advance an intermediate
    goal, declare on the last."""

    def after(self, mem, b, h):
        if not self.ready(b) or h.stop or h.progress != "hold" or not self.evidence(b):
            mem["n"] = 0
            return h
        mem["n"] = mem.get("n", 0) + 1
        if mem["n"] < self.boundaries():
            return h
        mem["n"], plan = 0, b.plan()
        if plan.last():
            return self.log(h, stop=True, query="", progress="complete")
        plan.advance(b.R)
        return self.log(h, query=plan.instruction(), refresh=True, progress="advance", mode="execute",
                        goal_index=plan.index)


class TrustVlaStop(_AcceptVlaStop):
    """Dead end on an unconfirmed goal: the VLA has stopped and view and proprioception have not
    changed for ``stalled_boundaries`` boundaries while the reasoner still does not confirm the goal.
    The VLA stops where its skill ends, which is evidence the reasoner cannot see (a target too
    close or beside the camera); accept it: advance an intermediate goal, declare on the last."""

    NAME, FAMILY, PLAN = "completion.trust_vla_stop", "completion", True
    ADDRESSES = ('stall', 'disagreement')
    PARAMS = {"stalled_boundaries": 8}

    def evidence(self, b):
        return b.stopped() and b.still(1) and not (b.status or {}).get("reached")

    def boundaries(self):
        return self.stalled_boundaries


class TrustVlaWhenUnseen(_AcceptVlaStop):
    """The VLA reports its skill done (stopped, not failed) while the reasoner cannot see the goal's
    target at all (hidden by the arm parked in front of it, or inside something): nothing seen
    speaks against the VLA, so after ``unseen_boundaries`` such boundaries its stop stands instead
    of another retry: advance an intermediate goal, declare on the last. A target seen and judged
    undone is left to the base harness."""

    NAME, FAMILY, PLAN = "completion.trust_vla_when_unseen", "completion", True
    ADDRESSES = ('unseen_stop',)
    NEEDS = ("failed",)
    PARAMS = {"unseen_boundaries": 1}

    def evidence(self, b):
        status = b.status or {}
        return (b.stopped() and not (b.obs.executor_feedback or {}).get("failed")
                and not status.get("reached") and status.get("visible") is False)

    def boundaries(self):
        return self.unseen_boundaries


class AgreeBeforeStop(_Unit):
    """A stop the base harness declares stands only if the reasoner also finds the task complete
    when shown the latest frame alone, a second view of the same question; otherwise hold."""

    NAME, FAMILY = "completion.agree_before_stop", "completion"
    ADDRESSES = ('premature_stop',)
    PARAMS = {}

    def after(self, mem, b, h):
        plan = b.plan()
        if not h.stop or plan is None:
            return h
        try:
            verdict = b.reasoner.ask("task_status", remaining=list(plan.goals[plan.index:]), frames=[b.R])
        except _ReasonerError:
            return h
        if verdict.get("complete"):
            return h
        q = getattr(b.composed.base, "query", "") or plan.instruction()
        return self.log(h, stop=False, query=q, progress="hold")


class KeepConfirmedWhenUnseen(_Unit):
    """The completion check found an earlier goal undone and the base harness rolled the plan back
    to it: the rollback stands only if the reasoner sees that goal's target now. A goal confirmed
    before whose target is out of view (behind the arm, put away) is no evidence that it came
    undone, so the task is declared complete instead of done again."""

    NAME, FAMILY, PLAN = "completion.keep_confirmed_when_unseen", "completion", True
    ADDRESSES = ('rolled_back',)
    PARAMS = {}

    def after(self, mem, b, h):
        if not self.ready(b) or h.progress != "rollback":
            return h
        plan = b.plan()
        try:
            reply = b.reasoner.ask("goal_status", goal=plan.goals[plan.index], frames=[b.R])
        except _ReasonerError:
            return h
        if reply.get("visible") or reply.get("reached"):
            return h
        return self.log(h, stop=True, query="", progress="complete")


class StopWhenVlaStops(_Unit):
    """On the last goal, declare the task done as soon as the VLA stops, without the reasoner:
    trusts the VLA completely (cheap; premature wherever the VLA stops short)."""

    NAME, FAMILY, PLAN = "completion.stop_when_vla_stops", "completion", True
    ADDRESSES = ('disagreement',)
    PARAMS = {}

    def after(self, mem, b, h):
        if self.ready(b) and not h.stop and b.plan().last() and b.stopped():
            return self.log(h, stop=True, query="", progress="complete")
        return h
