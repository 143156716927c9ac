"""Recovery units: what the harness does when execution deviates (a dead end, a lost target, a
missed grasp)."""

from harness.mechanisms.core import _Unit


class _Override(_Unit):
    """Shared by the viewpoint changes: while active, the VLA gets the unit's queries (one phase
    after another, each for its number of boundaries); then the base harness's query again, with a
    fresh buffer. Starts when view and proprioception have not changed for ``stalled_boundaries``
    boundaries on an unconfirmed goal; at most ``max_tries`` times per goal."""

    PLAN = True

    def phases(self, b):
        return []

    def after(self, mem, b, h):
        if not self.ready(b) or h.stop:
            return h
        plan = b.plan()
        if mem.get("goal") != plan.index or h.progress != "hold":
            mem.clear()
            mem["goal"] = plan.index
            return h
        if mem.get("left"):
            query, n = mem["left"][0]
            mem["left"] = ([(query, n - 1)] if n > 1 else []) + mem["left"][1:]
            if mem["left"]:
                return self.log(h, query=query, mode="recover")
            return self.log(h, refresh=True)  # the override ends: the base's query, a fresh buffer
        reached = bool((b.status or {}).get("reached"))
        if reached or mem.get("tries", 0) >= self.max_tries or not b.still(self.stalled_boundaries):
            return h
        mem["tries"] = mem.get("tries", 0) + 1
        mem["left"] = [(q, n) for q, n in self.phases(b) if n > 0] + [("", 1)]
        query, n = mem["left"][0]
        mem["left"] = ([(query, n - 1)] if n > 1 else []) + mem["left"][1:]
        return self.log(h, query=query, refresh=True, mode="recover")


class ScanInPlace(_Override):
    """Dead end: turn in place (``turn``) for ``scan_boundaries`` boundaries, naming no target, so a
    VLA that has stopped by what it takes for its target looks elsewhere; then resume."""

    NAME, FAMILY = "recovery.scan_in_place", "recovery"
    ADDRESSES = ('stall',)
    NEEDS = ("odometry",)  # a mobile base that turns in place
    PARAMS = {"stalled_boundaries": 3, "scan_boundaries": 2, "max_tries": 2, "turn": "turn left"}
    CHOICES = {"turn": ("turn left", "turn right", "turn around")}

    def phases(self, b):
        return [(self.turn, self.scan_boundaries)]


class StepBackAndLook(_Override):
    """Dead end: turn around (``back_boundaries``), then turn around again looking for the goal's
    target (``look_boundaries``): the robot leaves the spot where the view stopped changing and sees
    the target from further away; then resume."""

    NAME, FAMILY = "recovery.step_back_and_look", "recovery"
    ADDRESSES = ('stall', 'lost_target')
    NEEDS = ("odometry",)
    PARAMS = {"stalled_boundaries": 3, "back_boundaries": 2, "look_boundaries": 2, "max_tries": 1}

    def phases(self, b):
        target = b.plan().target()
        look = f"turn around and look for the {target}" if target != "unknown" else "turn around"
        return [("turn around", self.back_boundaries), (look, self.look_boundaries)]


class BacktrackToCheckpoint(_Unit):
    """The current goal's target has not been seen for ``lost_boundaries`` boundaries since the plan
    advanced to it: the advance was likely premature, so go back to the goal of the last confirmed
    checkpoint (at most ``max_backtracks`` times per episode)."""

    NAME, FAMILY, PLAN = "recovery.backtrack_to_checkpoint", "recovery", True
    ADDRESSES = ('lost_target',)
    PARAMS = {"lost_boundaries": 10, "max_backtracks": 2}

    def after(self, mem, b, h):
        if not self.ready(b) or h.stop:
            return h
        plan = b.plan()
        if mem.get("goal") != plan.index or h.progress != "hold":
            mem.update(goal=plan.index, since=b.R, seen=False)
            return h
        mem["seen"] = mem.get("seen") or bool((b.status or {}).get("visible"))
        if (mem["seen"] or plan.index == 0 or mem.get("backtracks", 0) >= self.max_backtracks
                or b.R - mem.get("since", b.R) < self.lost_boundaries):
            return h
        mem["backtracks"] = mem.get("backtracks", 0) + 1
        plan.back()
        mem.update(goal=plan.index, since=b.R, seen=False)
        return self.log(h, query=plan.instruction(), refresh=True, progress="rollback", mode="recover",
                        goal_index=plan.index)


class RetryAfterMissedGrasp(_Unit):
    """The gripper closed on nothing (proprioception: nearly closed and the executor not holding)
    while the stage is unconfirmed: re-issue the stage with a fresh buffer, so the skill starts
    again from a new look instead of carrying on empty-handed (``max_retries`` per stage)."""

    NAME, FAMILY, PLAN = "recovery.retry_after_missed_grasp", "recovery", True
    NEEDS = ("gripper", "holding")
    PARAMS = {"closed_width": 0.01, "max_retries": 2}

    def after(self, mem, b, h):
        if not self.ready(b) or h.stop or h.progress != "hold":
            return h
        plan = b.plan()
        if mem.get("goal") != plan.index:
            mem.update(goal=plan.index, retries=0, was_empty=False)
        empty = (float(b.obs.proprioception.get("gripper", 1.0)) < self.closed_width
                 and not b.obs.executor_feedback.get("holding"))
        fresh = empty and not mem.get("was_empty")
        mem["was_empty"] = empty
        if not fresh or (b.status or {}).get("reached") or mem["retries"] >= self.max_retries:
            return h
        mem["retries"] += 1
        return self.log(h, query=f"retry: {plan.instruction()}", refresh=True, mode="recover")


class KeepGoalQuery(_Unit):
    """No corrective queries: whatever the base harness's recovery would say, the VLA keeps the
    goal's own instruction (recovery off, as a behaviour one can insert and remove)."""

    NAME, FAMILY, PLAN = "recovery.keep_goal_query", "recovery", True
    PARAMS = {}

    def after(self, mem, b, h):
        if not self.ready(b) or h.stop or h.mode != "recover":
            return h
        q = b.plan().instruction()
        return h if h.query == q else self.log(h, query=q, mode="execute")
