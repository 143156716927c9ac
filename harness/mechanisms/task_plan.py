"""Task-plan units: how the instruction becomes goals, and when the remaining plan is rewritten."""

from harness.mechanisms.core import _ReasonerError, _Unit


class ReplanRemaining(_Unit):
    """Dead end on a goal (view and proprioception unchanged for ``stalled_boundaries``, goal
    unconfirmed): ask the reasoner to plan the remaining goals again from their instructions, and
    replace them (at most ``max_replans`` per episode)."""

    NAME, FAMILY, PLAN = "task_plan.replan_remaining", "task_plan", True
    ADDRESSES = ('stall',)
    PARAMS = {"stalled_boundaries": 6, "max_replans": 1}

    def after(self, mem, b, h):
        if not self.ready(b) or h.stop or h.progress != "hold" or mem.get("n", 0) >= self.max_replans:
            return h
        if (b.status or {}).get("reached") or not b.still(self.stalled_boundaries):
            return h
        plan = b.plan()
        rest = "; then ".join(str(g.get("instruction", "")) for g in plan.goals[plan.index:])
        try:
            goals = list(b.reasoner.ask("plan", instruction=rest)["goals"])
        except (_ReasonerError, KeyError, TypeError):
            return h
        mem["n"] = mem.get("n", 0) + 1
        if not goals or goals == list(plan.goals[plan.index:]):
            return h
        plan.replace_remaining(goals)
        return self.log(h, query=plan.instruction(), refresh=True, mode="execute", goal_index=plan.index)


class SkipStuckGoal(_Unit):
    """An intermediate goal unconfirmed after ``max_boundaries`` boundaries is given up and the plan
    moves on: later goals may still be reached (and the completion check still judges the end)."""

    NAME, FAMILY, PLAN = "task_plan.skip_stuck_goal", "task_plan", True
    ADDRESSES = ('stall',)
    PARAMS = {"max_boundaries": 25}

    def after(self, mem, b, h):
        if not self.ready(b) or h.stop:
            return h
        plan = b.plan()
        if mem.get("goal") != plan.index or h.progress != "hold":
            mem.update(goal=plan.index, since=b.R)
            return h
        if plan.last() or b.R - mem["since"] < self.max_boundaries:
            return h
        plan.advance(b.R)
        mem.update(goal=plan.index, since=b.R)
        return self.log(h, query=plan.instruction(), refresh=True, progress="advance", mode="execute",
                        goal_index=plan.index)


class LookAhead(_Unit):
    """The VLA is told the current goal and the next one ("<goal>, then <next goal>"), so it need not
    stop between them; a VLA that follows only the first clause is unaffected, one that takes the
    nearer target first is misled."""

    NAME, FAMILY, PLAN = "task_plan.look_ahead", "task_plan", True
    PARAMS = {}

    def after(self, mem, b, h):
        if not self.ready(b) or h.stop or h.mode != "execute" or b.plan().last():
            return h
        plan = b.plan()
        nxt = str(plan.goals[plan.index + 1].get("instruction", ""))
        if not nxt or h.query != plan.instruction():
            return h
        return self.log(h, query=f"{h.query}, then {nxt}"[:2000])
