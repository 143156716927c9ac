"""Progress-monitoring units: when a goal counts as reached and the plan moves on."""

from harness.mechanisms.core import _Unit


class MovedSinceAdvance(_Unit):
    """An advance stands only if proprioception changed since the previous advance (at least
    ``min_boundaries`` boundaries): a reached verdict for the next goal at the very place the last
    one was confirmed is more likely the old view than progress. Otherwise the advance is undone."""

    NAME, FAMILY, PLAN = "progress.moved_since_advance", "progress", True
    ADDRESSES = ('premature_stop',)
    PARAMS = {"min_boundaries": 2}

    def after(self, mem, b, h):
        if not self.ready(b):
            return h
        last = mem.get("advanced", -10 ** 6)
        if h.progress != "advance":
            return h
        if b.R - last >= self.min_boundaries or not b.still(max(1, b.R - last)):
            mem["advanced"] = b.R
            return h
        plan = b.plan()
        plan.back()
        return self.log(h, query=plan.instruction(), progress="hold", goal_index=plan.index)


class AdvanceOnVlaStop(_Unit):
    """An intermediate goal whose target was seen on this goal counts as reached once the VLA has
    stopped with view and proprioception unchanged for ``stalled_boundaries`` boundaries."""

    NAME, FAMILY, PLAN = "progress.advance_on_vla_stop", "progress", True
    ADDRESSES = ('disagreement', 'stall')
    PARAMS = {"stalled_boundaries": 3}

    def after(self, mem, b, h):
        if not self.ready(b) or h.progress != "hold" or b.plan().last():
            mem.clear()
            return h
        plan = b.plan()
        if mem.get("goal") != plan.index:
            mem.clear()
            mem["goal"] = plan.index
        mem["seen"] = mem.get("seen", False) or bool((b.status or {}).get("visible"))
        mem["n"] = mem.get("n", 0) + 1 if (b.stopped() and b.still(1)) else 0
        if not mem["seen"] or mem["n"] < self.stalled_boundaries:
            return h
        plan.advance(b.R)
        mem.clear()
        return self.log(h, query=plan.instruction(), refresh=True, progress="advance", mode="execute",
                        goal_index=plan.index)


class ReuseRepeatedAnswer(_Unit):
    """The same goal_status question on an unchanged view gets the reply of the first ask again,
    without calling the reasoner (``after_repeats`` identical asks first): cheaper, and no new
    information is lost, since nothing the frames show has changed."""

    NAME, FAMILY = "progress.reuse_repeated_answer", "progress"
    ADDRESSES = ('repeated_question',)
    PARAMS = {"after_repeats": 2}

    def ask(self, mem, b, kind, payload, ask):
        if kind != "goal_status":
            return ask(kind, **payload)
        key = repr(payload.get("goal"))
        if mem.get("key") == key and b.still(1) and mem.get("n", 0) >= self.after_repeats:
            b.acted.add(self.NAME)
            return dict(mem["reply"])
        reply = ask(kind, **payload)
        same = mem.get("key") == key and b.still(1)
        mem.update(key=key, reply=dict(reply), n=mem.get("n", 0) + 1 if same else 1)
        return reply
