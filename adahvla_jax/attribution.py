"""Attribution measured by the evaluator, not told by the revision.

A child scored with its parent as a *shadow*: at every boundary the parent harness revision is
stepped too, on the child's own observation (the same frames, the same reasoner at the same draw),
its state carried from its own previous decision. The parent is deterministic given what it
observes, so the first boundary where the two hand off another decision is where the child's
change first acted (u = 1 from there), and what differs there (the decision, and the asks the
reasoner got before it: kind, frames, payload) says which parts of the harness the change moved.
Asking otherwise while deciding alike leaves the child's world the parent's, so the shadow goes
on; a child that only ever asks otherwise acted where it first did. Before that boundary the
child's world is, draw for draw, the parent's own rollout. The
child's ``Handoff.mechanisms`` tags are kept beside it as explanation only: nothing here reads them
to decide anything.
"""

from __future__ import annotations

# the parts of a decision that reach the world (the VLA's query and context, the stop flag) ...
WORLD_FIELDS = ("query", "stop", "refresh", "vla_frames")
# ... and what the harness reports of its own progress: read only to name the family that moved
REPORTED_FIELDS = ("goal_index", "mode", "progress")
SHADOW = "#shadow"  # a shadow's call key: the child's key + this


def family(diff: dict, mode: str = "execute") -> str:
    """The mechanism family (harness.mechanisms.FAMILIES) whose output changed first: the stop
    flag is completion; the VLA's buffer or frame count is context; a new query with another goal
    is progress, with another mode (into or out of recovery) or while recovering recovery; a new
    query with neither is what both the task plan and recovery write ("task_plan+recovery": either
    hypothesis may claim it)."""
    if "stop" in diff:
        return "completion"
    if "query" not in diff:
        return "context"
    if "goal_index" in diff:
        return "progress"
    if "mode" in diff or mode == "recover":
        return "recovery"
    return "task_plan+recovery"


def families_list(moved: str | None) -> list:
    return moved.split("+") if moved else []


def families(moved: str | None) -> set:
    return set(families_list(moved))


def ask_family(parent: list, child: list) -> str:
    """The family of a difference in the asks of one boundary: another sequence of question kinds
    is the mechanism asking them (task_status: completion, goal_status: progress, plan: the task
    plan), except that asking a question both ask once more about other frames is another frame
    selection (context); the same questions about other frames are context; the same frames,
    another payload (another goal) progress."""
    kinds = lambda asks: [a[0] for a in asks]  # noqa: E731
    if kinds(parent) != kinds(child):
        extra = [k for k in dict.fromkeys(kinds(parent) + kinds(child)) if kinds(parent).count(k) != kinds(child).count(k)]
        frames = lambda asks: {tuple(a[1]) for a in asks if a[0] == extra[0]}  # noqa: E731
        if extra[0] in kinds(parent) and extra[0] in kinds(child) and frames(parent) != frames(child):
            return "context"
        return {"task_status": "completion", "goal_status": "progress", "plan": "task_plan"}.get(extra[0], "context")
    if [a[1] for a in parent] != [a[1] for a in child]:
        return "context"
    return "progress"


def hypothesis_families(hypothesis: dict | None) -> set:
    """The families a revision's hypothesis claims ("progress+recover" -> {progress, recovery})."""
    aliases = {"recover": "recovery", "buffer_reset": "context", "compact_context": "context", "plan": "task_plan"}
    name = (hypothesis or {}).get("mechanism") or str((hypothesis or {}).get("tag", "")).split(":")[0]
    return {aliases.get(p, p) for p in str(name).split("+") if p}


def recorded(doc: dict) -> dict:
    """A parent's own rollout on a draw, from its evidence (adahvla_jax.evidence.read), as a shadow
    (``Item.shadow_record``): {R: (handoff, asks)} of every boundary it decided, and "end": how it
    ended. Until the first boundary where a child decides otherwise its world is that rollout, so
    what the parent asked and decided there is what a shadow stepped on the child's observations
    would ask and decide (rollouts do not depend on what shares their batch): the shadow need not
    be stepped again."""
    out: dict = {"end": f"{doc['outcome']['status']}: {doc['outcome']['reason']}".rstrip(": "), "key": doc["key"]}
    for rec in doc["records"]:
        if "handoff" in rec:
            h = {k: rec["handoff"][k] for k in WORLD_FIELDS + REPORTED_FIELDS}
            out[rec["R"]] = (h, [(k, list(f), p) for k, f, p in rec.get("asks", [])])
    return out


def recorded_rollouts(folder, digest: str) -> dict:
    """{(instance id, seed, repeat): ``recorded``} of the rollouts of revision ``digest`` in a run
    folder's evidence (evidence written before asks were recorded gives none: its shadows are stepped)."""
    from pathlib import Path

    from adahvla_jax.evidence import derived
    out = {}
    for f in sorted((Path(folder) / "evidence").glob("*.msgpack")):
        theirs, draw, record = derived(f, _as_shadow)
        if theirs == digest and record is not None:
            out[draw] = record
    return out


def _as_shadow(doc: dict) -> tuple:
    """A rollout's revision digest, draw and ``recorded`` (None where its asks were not recorded)."""
    return (doc.get("harness_digest"), (doc["instance"], doc["seed"], doc["repeat"]),
            recorded(doc) if doc.get("asks_recorded") else None)


class Shadows:
    """The shadow parents of a batch's shadowed items (``Item.shadow``: the parent's digest).
    ``bases`` ({child row: its base's call key}, adahvla_jax.follow): a child dormant on its
    parent's own rollout in the batch has that rollout's calls as its shadow's; one with an
    ``Item.shadow_record`` has the recorded rollout (``recorded``); the others get a shadow
    stepped for them (call key: the child's + SHADOW)."""

    def __init__(self, items, bases: dict | None = None):
        bases = bases or {}
        self.parent = {b: it.shadow for b, it in enumerate(items) if getattr(it, "shadow", None)}
        self.child = {b: items[b].key for b in self.parent}
        self.keys = {b: bases.get(b, items[b].key + SHADOW) for b in self.parent}
        self.record = {b: items[b].shadow_record for b in self.parent
                       if b not in bases and getattr(items[b], "shadow_record", None) is not None}
        self.own = {b: self.keys[b] for b in self.parent if b not in bases and b not in self.record}  # stepped here
        self.state: dict = {}
        self.live = set()
        self.divergence: dict = {}  # b -> the first divergence (or the shadow's own failure)
        self.asked: dict = {}  # b -> the first boundary where only the asks differed

    def resets(self, tasks: dict) -> list:
        """Reset calls for the shadows stepped here ({b: Task} of the children)."""
        return [(key, self.parent[b], tasks[b]) for b, key in self.own.items()]

    def on_reset(self, results: dict) -> None:
        self.live |= set(self.record)
        for b, key in self.keys.items():
            if b in self.record:
                continue
            r = results[key]
            if r.ok:
                self.state[b], _ = r.state, self.live.add(b)
            else:
                self.divergence[b] = {"R": 0, "shadow_failed": f"the parent's reset failed: {r.error}"}

    def steps(self, observations: dict) -> list:
        """Step calls for the live shadows stepped here ({b: the child's observation})."""
        return [(self.own[b], self.parent[b], self.state[b], obs) for b, obs in observations.items()
                if b in self.live and b in self.own]

    def compare(self, b: int, R: int, child: dict, results: dict, asks: dict) -> None:
        """The child's asks and handoff at R against its shadow's (``asks``: call key -> [(kind,
        frames, payload)] of this boundary); the first difference ends the shadow."""
        if b not in self.live:
            return
        mine = asks.get(self.child[b], [])
        if b in self.record:
            if R not in self.record[b]:
                self.live.discard(b)
                self.divergence[b] = {"R": R, "shadow_failed": f"the parent's own rollout decided nothing at R_{R} "
                                                               f"({self.record[b]['end']})"}
                return
            parent, theirs = self.record[b][R]
        else:
            r = results[self.keys[b]]
            if not r.ok:
                self.live.discard(b)
                self.divergence[b] = {"R": R, "shadow_failed": f"the parent failed on the child's observations: {r.error}"}
                return
            self.state[b] = r.state
            parent, theirs = r.handoff, asks.get(self.keys[b], [])
        world = {k: [parent[k], child[k]] for k in WORLD_FIELDS if parent[k] != child[k]}
        if not world and mine == theirs:
            return
        diff = {**world, **{k: [parent[k], child[k]] for k in REPORTED_FIELDS if parent[k] != child[k]}}
        moved = family(diff, child["mode"]) if world else ""
        if mine != theirs:  # the asks come first (what the decision was made from); where the
            # decision differs too, both parts moved at this boundary
            diff["asks"] = [[a[:2] for a in theirs], [a[:2] for a in mine]]
            moved = "+".join(dict.fromkeys(families_list(ask_family(theirs, mine)) + families_list(moved)))
        found = {"R": R, "diff": diff, "family": moved,
                 "child_tags": list(child.get("mechanisms", []))}  # explanation only
        if not world:  # other asks, the same decision: the child's world is still the parent's, so
            self.asked.setdefault(b, found)  # the shadow goes on; this counts only if nothing else differs
            return
        self.live.discard(b)
        self.divergence[b] = found

    def stop(self, b: int) -> None:
        """The child ended (stopped, failed, out of time): no later boundary to compare."""
        self.live.discard(b)

    def outcome(self, b: int) -> dict | None:
        """{"R", "diff", "family", "child_tags"} of the first divergence (the first boundary where
        the decisions differ; where they never do, the first where the asks did), {"R",
        "shadow_failed"}, or {} for a shadowed child that never diverged; None for an item without
        a shadow."""
        if b not in self.parent:
            return None
        return self.divergence.get(b) or self.asked.get(b, {})
