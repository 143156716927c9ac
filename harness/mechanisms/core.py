# ==== composition of mechanism units (harness/mechanisms/core.py, inlined by adapt) ====
# A harness revision runs alone inside the sandbox, which holds only harness.api: so a structural
# edit copies this block and each unit's class into the revision file itself, renames the base
# harness's reset/step to _base_reset/_base_step, and lists the units in UNITS. The units see only
# what a harness receives: the observation, proprioception and executor feedback, the reasoner's
# replies, the base harness's Handoff and their own memory. None knows a suite, layout or object.
import dataclasses as _dcs

from harness.api import Handoff as _Handoff
from harness.api import ReasonerError as _ReasonerError

_HISTORY = 64  # boundaries of history kept for the units (a stall needs a few, not the episode)


@_dcs.dataclass
class _Composed:
    """m_t of a composed harness: the base harness's state, each unit's memory, the shared history."""

    base: object
    memory: dict
    trace: list  # per boundary: R, pose (numeric proprioception), view (coarse depth), stopped, status


class _Boundary:
    """What a unit reads at one decision boundary."""

    def __init__(self, obs, composed, reasoner):
        self.obs, self.R, self.composed, self.reasoner = obs, obs.request_id, composed, reasoner
        self.status = None  # the base harness's last goal_status reply at this boundary
        self.handoff = None  # the base harness's Handoff (set before the units' after())
        self.acted = set()  # units that changed a reasoner reply at this boundary

    @property
    def trace(self):
        return self.composed.trace

    def has(self, key):
        """Whether the harness receives this proprioception or executor-feedback key here."""
        return key in (self.obs.proprioception or {}) or key in (self.obs.executor_feedback or {})

    def stopped(self):
        return bool((self.obs.executor_feedback or {}).get("stopped"))

    def still(self, n, distance=0.05, view=0.05):
        """View and proprioception unchanged over the last n boundaries (a dead end)."""
        t = self.trace
        if n < 1 or len(t) <= n:
            return False
        a, b = t[-1 - n], t[-1]
        if len(a["pose"]) != len(b["pose"]):
            return False
        moved = max((abs(x - y) for x, y in zip(a["pose"], b["pose"])), default=0.0)
        seen = max((abs(x - y) for x, y in zip(a["view"], b["view"])), default=0.0)
        return moved < distance and seen < view

    def plan(self):
        """The base harness's plan, where its state keeps one (goals + index), else None."""
        s = self.composed.base
        return _Plan(s) if isinstance(getattr(s, "goals", None), list) and hasattr(s, "index") else None


class _Plan:
    """Plan edits on a base state that keeps goals/index/query (both initial harnesses do); the
    fields a goal change resets are reset where the state has them."""

    _RESET = {"confirmations": 0, "last_seen": -1, "mode": "execute", "recover_since": -1, "retries": 0,
              "stop_votes": 0}

    def __init__(self, s):
        self.s = s

    @property
    def goals(self):
        return self.s.goals

    @property
    def index(self):
        return self.s.index

    def last(self):
        return self.s.index >= len(self.s.goals) - 1

    def target(self):
        return str(self.s.goals[self.s.index].get("target", "unknown"))

    def instruction(self):
        return str(self.s.goals[self.s.index].get("instruction", ""))

    def _go(self, k):
        self.s.index = k
        for name, value in self._RESET.items():
            if hasattr(self.s, name):
                setattr(self.s, name, value)
        if hasattr(self.s, "query"):
            self.s.query = self.instruction()

    def advance(self, R):
        if hasattr(self.s, "checkpoints"):
            self.s.checkpoints.append(R)
        self._go(self.s.index + 1)

    def back(self):
        """To the goal of the last confirmed checkpoint (the previous goal)."""
        if hasattr(self.s, "checkpoints") and self.s.checkpoints:
            self.s.checkpoints.pop()
        self._go(max(0, self.s.index - 1))

    def replace_remaining(self, goals):
        self.s.goals = list(self.s.goals[: self.s.index]) + list(goals)
        self._go(self.s.index)


class _Asker:
    """The reasoner as the base harness sees it: each unit may wrap its asks, in UNITS order."""

    def __init__(self, reasoner, b, units, memory):
        self.reasoner, self.b, self.units, self.memory = reasoner, b, units, memory

    def ask(self, kind, **payload):
        def call(k, i):
            if i == len(self.units):
                return lambda kind_, **pl: self.reasoner.ask(kind_, **pl)
            u = self.units[i]
            return lambda kind_, **pl: u.ask(self.memory[u.NAME], self.b, kind_, pl, call(k, i + 1))
        reply = call(kind, 0)(kind, **payload)
        if kind == "goal_status":
            self.b.status = reply
        return reply


def _view(frame):
    """A 4x4 grid of mean depth: enough to tell a view that changed from one that did not."""
    d = getattr(frame, "depth", None)
    try:
        h, w = d.shape[:2]
        return [float(d[i * h // 4:(i + 1) * h // 4, j * w // 4:(j + 1) * w // 4].mean())
                for i in range(4) for j in range(4)]
    except (AttributeError, ValueError, TypeError):
        return []


def _pose(obs):
    out = []
    for k in sorted(obs.proprioception or {}):
        v = obs.proprioception[k]
        if k == "speed":
            continue
        if isinstance(v, (int, float)):
            out.append(float(v))
        elif isinstance(v, (list, tuple)):
            out.extend(float(x) for x in v if isinstance(x, (int, float)))
    return out


def reset(task, reasoner):
    base = _base_reset(task, reasoner)  # noqa: F821 (the base harness's, renamed by the edit)
    return _Composed(base=base, memory={u.NAME: {} for u in UNITS}, trace=[])  # noqa: F821


def step(c, obs, reasoner):
    units = tuple(UNITS)  # noqa: F821
    for u in units:
        c.memory.setdefault(u.NAME, {})
    c.trace.append({"R": obs.request_id, "pose": _pose(obs), "view": _view(obs.frame),
                    "stopped": bool((obs.executor_feedback or {}).get("stopped"))})
    del c.trace[:-_HISTORY]
    b = _Boundary(obs, c, reasoner)
    h = _base_step(c.base, obs, _Asker(reasoner, b, units, c.memory))  # noqa: F821
    c.base = h.state
    b.handoff = h
    for u in units:
        h = u.after(c.memory[u.NAME], b, h)
        b.handoff = h
    c.trace[-1]["goal_index"], c.trace[-1]["status"] = h.goal_index, b.status
    return _dcs.replace(h, state=c)


class _Unit:
    """Base of every unit: by default it changes nothing. ``log`` adds the unit's name to the
    Handoff's mechanisms, at the boundaries where it changed a decision (its tag)."""

    NAME = "unit"
    FAMILY = ""
    NEEDS = ()  # proprioception / executor-feedback keys it reads; without them it stays inert
    PLAN = False  # whether it edits the base harness's plan
    ADDRESSES = ()  # the failure patterns (adapt.analysis) it is written for; documentation for the revision agent

    def __init__(self, **params):
        for k, v in params.items():
            setattr(self, k, v)

    def ready(self, b):
        return all(b.has(k) for k in self.NEEDS) and (not self.PLAN or b.plan() is not None)

    def ask(self, mem, b, kind, payload, ask):
        return ask(kind, **payload)

    def after(self, mem, b, h):
        return self.log(h) if self.NAME in b.acted else h

    def log(self, h, **changes):
        tags = tuple(h.mechanisms) + ((self.NAME,) if self.NAME not in h.mechanisms else ())
        return _dcs.replace(h, mechanisms=tags, **changes)


class _Removed(_Unit):
    """A unit taken out by an edit, kept as a probe only: it runs on copies and logs
    'removed:<name>' where it would have changed the decision; it changes nothing."""

    def __init__(self, unit):
        self.unit, self.NAME = unit, "removed:" + unit.NAME

    def after(self, mem, b, h):
        import copy
        shadow = copy.deepcopy(b.composed)  # the removed unit acts on a copy of the base state
        sb = _Boundary(b.obs, shadow, None)
        sb.status, sb.handoff = b.status, _dcs.replace(h, state=shadow.base, mechanisms=())
        out = self.unit.after(mem.setdefault("m", {}), sb, sb.handoff)
        if self.unit.NAME in out.mechanisms:
            return _dcs.replace(h, mechanisms=tuple(h.mechanisms) + (self.NAME[:64],))
        return h
# ==== end of the composition block ====
