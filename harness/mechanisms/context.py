"""Context and frame-selection units: which frames the reasoner judges from, and how often it is asked."""

from harness.mechanisms.core import _Unit


class AskAgainLatestOnly(_Unit):
    """A goal the reasoner finds not reached from the frames the harness chose is asked again with
    the latest frame alone: older frames can outvote what the robot sees now."""

    NAME, FAMILY = "context.ask_again_latest_only", "context"
    ADDRESSES = ('repeated_question',)
    PARAMS = {}

    def ask(self, mem, b, kind, payload, ask):
        reply = ask(kind, **payload)
        frames = list(payload.get("frames", []))
        if kind != "goal_status" or reply.get("reached") or len(frames) < 2:
            return reply
        again = ask(kind, **{**payload, "frames": frames[-1:]})
        if again.get("reached") != reply.get("reached") or again.get("visible") != reply.get("visible"):
            b.acted.add(self.NAME)
            return {**reply, "reached": bool(again.get("reached")),
                    "visible": bool(reply.get("visible") or again.get("visible"))}
        return reply


class AskAgainWider(_Unit):
    """A target the reasoner cannot see in the chosen frames is asked about again with the last
    ``extra`` boundaries' frames added: where it went out of view may still show where it lies."""

    NAME, FAMILY = "context.ask_again_wider", "context"
    ADDRESSES = ('lost_target', 'unseen_stop')
    PARAMS = {"extra": 4}

    def ask(self, mem, b, kind, payload, ask):
        reply = ask(kind, **payload)
        if kind != "goal_status" or reply.get("visible") or reply.get("reached"):
            return reply
        frames = list(payload.get("frames", []))
        known = [t["R"] for t in b.trace[:-1]][-self.extra:]
        wider = sorted(set(frames[:-1]) | set(known))[-11:] + frames[-1:]
        if wider == frames:
            return reply
        again = ask(kind, **{**payload, "frames": wider})
        if again.get("visible") and again.get("direction") != reply.get("direction"):
            b.acted.add(self.NAME)
            return {**reply, "direction": again.get("direction", "unknown")}
        return reply


class AgreementOverK(_Unit):
    """A goal counts as reached only when ``k`` asks over different frame selections (the chosen
    frames, the latest alone, the latest two) all say so: fewer false advances, more asks, and a
    goal whose passage only the approach frames show may never be confirmed."""

    NAME, FAMILY = "context.agreement_over_k", "context"
    ADDRESSES = ('premature_stop',)
    PARAMS = {"k": 2}

    def ask(self, mem, b, kind, payload, ask):
        reply = ask(kind, **payload)
        if kind != "goal_status" or not reply.get("reached"):
            return reply
        frames = list(payload.get("frames", []))
        for sel in ([frames[-1]], frames[-2:])[: max(0, self.k - 1)]:
            if sel == frames:
                continue
            if not ask(kind, **{**payload, "frames": sel}).get("reached"):
                b.acted.add(self.NAME)
                return {**reply, "reached": False}
        return reply


class OtherCamera(_Unit):
    """A goal not confirmed from the main camera is asked again from another camera (on an arm, the
    wrist view, which sees what the arm hides from the agent view). Needs a reasoner that serves
    ``camera`` in the payload; the world spec says whether one does."""

    NAME, FAMILY = "context.other_camera", "context"
    ADDRESSES = ('unseen_stop', 'lost_target')
    NEEDS = ("camera:wrist",)
    PARAMS = {"camera": "wrist"}

    def ask(self, mem, b, kind, payload, ask):
        reply = ask(kind, **payload)
        if kind != "goal_status" or reply.get("reached") or not self.ready(b):
            return reply
        again = ask(kind, **{**payload, "camera": self.camera})
        if again.get("reached"):
            b.acted.add(self.NAME)
            return {**reply, "reached": True, "visible": True}
        return reply
