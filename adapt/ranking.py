"""From evidence to an order over the generated revision space (adapt.edit_space).

The analysis (adapt.analysis.observe) gives each failed rollout a signature; each signature
implicates harness mechanisms, each with the direction the failure points to (a plan that moved on
before its goal was reached: progress should act *less* readily). These are hypotheses, one per
(signature, mechanism), weighted by how many rollouts they would explain. An edit scores by the
hypotheses on the mechanisms it touches: + when its direction agrees (a swapped behaviour agrees
with "alternative"), - when it opposes, a little when its direction cannot be told from the code.
Ties go to smaller changes, then to the space's own order, so the ranking is deterministic.

Measured outcomes feed back: every child this restart already assessed (its adaptation-memory
record) moves the score of its mechanism and direction: up when supported, down when falsified, by
the rollouts it gained or lost on its gated instances (at least one), in the unit of the
hypotheses' weights (the failed rollouts they would explain), so a measured loss of 20 rollouts
outweighs a hypothesis that would explain 6; down a little when it never acted on a gated instance
(nothing there for it to fix). A direction whose children lost more than they gained is refuted:
the hypotheses that pointed to it no longer count for it (they were put to the test on the rollouts
they claimed to explain), so the next proposal takes another mechanism or direction instead of a
larger step of the same one.
"""

from __future__ import annotations

import ast
import re

# signature -> ((mechanism, direction, why), ...): the first is the primary explanation
IMPLICATES = {
    "premature_completion": (
        ("completion", "more", "the episode was declared complete short of the goal: the completion "
                               "check accepted too readily"),
        ("progress", "less", "the plan reached its last goal before the robot did")),
    "stage_skipped": (
        ("progress", "less", "a stage counted as done that never held: the plan advanced too readily"),
        ("completion", "more", "the completion check did not look at the skipped stage")),
    "stage_undone": (
        ("completion", "more", "an earlier stage was undone and the completion check did not notice"),
        ("recovery", "more", "nothing went back to the undone stage")),
    "lost_after_advance": (
        ("progress", "less", "after an advance the new target was never found: the advance came too early"),
        ("recovery", "more", "recovery did not bring the target back into view"),
        ("recovery", "alternative", "the correction did not bring the target back: another kind of correction")),
    "recover_thrash": (
        ("recovery", "less", "recovery started again and again without getting closer"),
        ("recovery", "alternative", "the same correction was issued again and again to no effect: "
                                    "another kind of correction is needed"),
        ("context", "changed", "execution and recovery alternate on what the VLA is shown")),
    "generic": (
        ("recovery", "more", "the episode ran out of time without a specific pattern: it gave up or never corrected"),
        ("progress", "more", "goals that were reached were not taken as reached"),
        ("context", "changed", "the reasoner or the VLA judged from the wrong frames")),
}
_OPPOSITE = {"more": "less", "less": "more"}


def hypotheses(observed: dict, memory=None, merged: bool = False) -> list[dict]:
    """Mechanism hypotheses from observed failures, strongest first.

    ``merged`` (the --merge-evidence-hypotheses ablation): observations and explanations in one
    list, so hypotheses lose their request-id evidence and their weights, and come in the order
    their signatures were first seen."""
    counts, refs = observed["signature_counts"], observed.get("refs", {})
    first = []
    for r in observed["rollouts"]:
        if r["signature"] and r["signature"] not in first:
            first.append(r["signature"])
    out = []
    for sig in first:
        for k, (mech, direction, why) in enumerate(IMPLICATES.get(sig, ())):
            weight = counts[sig] * (1.0 if k == 0 else 0.5)
            out.append({"signature": sig, "mechanism": mech, "direction": direction, "hypothesis": why,
                        "evidence": [] if merged else refs.get(sig, [])[:5], "rollouts": counts[sig],
                        "weight": 1.0 if merged else weight, "secondary": k > 0})
    if not merged:
        out.sort(key=lambda h: -h["weight"])
    return out


_CHANGE = re.compile(r"^\s*(\w+)\s*:\s*[\w.]+\s*=\s*([^#\s]+).*\(was ([^)]*)\)\s*$")
_VERDICT = {"supported": 1.0, "falsified": -1.0, "untested": -0.5}


def _measured(record: dict) -> float:
    """What an assessed child says about its direction, in rollouts: its targeted effect (gated
    instances), at least one either way; an untested child a little against."""
    v, effect = record.get("verdict"), record.get("targeted_effect") or 0
    if v == "supported":
        return max(1.0, float(effect))
    if v == "falsified":
        return min(-1.0, float(effect))
    return _VERDICT.get(v, 0.0)


def lessons(records: list[dict], params: dict) -> dict:
    """(mechanism, direction) -> summed measured effects of assessed children (``_measured``), read
    from their recorded edits: the parameter lines they changed; ``params`` is name -> edit_space.Param."""
    from adapt.edit_space import direction_of
    out = {}
    for r in records:
        for _, new in r.get("change") or []:
            for line in new.splitlines():
                m = _CHANGE.match(line)
                if not m or m.group(1) not in params:
                    continue
                try:
                    value, old = ast.literal_eval(m.group(2)), ast.literal_eval(m.group(3))
                except (ValueError, SyntaxError):
                    continue
                par = params[m.group(1)]
                key = (par.mechanism, direction_of(par, old, value))
                out[key] = out.get(key, 0.0) + _measured(r)
    return out


def score(edit, hyps: list[dict], memory=None, learned: dict | None = None) -> float:
    learned = learned or {}
    s = sum(learned.get(md, 0.0) for md in edit.direction)
    for mech, direction in edit.direction:
        # measured: the direction lost rollouts (one swapped behaviour failing refutes no other)
        refuted = learned.get((mech, direction), 0.0) < 0 and direction != "alternative"
        for h in hyps:
            if h["mechanism"] != mech:
                continue
            if direction == h["direction"] and direction != "changed":
                m = 0.0 if refuted else 1.0
            elif direction == _OPPOSITE.get(h["direction"]):
                m = -1.0
            else:
                m = 0.25
            s += h["weight"] * m
    s /= len(edit.direction)
    if memory is not None:
        s += sum(memory.support(edit.name, h["signature"]) for h in hyps[:1])
    return s


def rank(edits: list, hyps: list[dict], tried=frozenset(), memory=None, learned=None) -> list[tuple[float, object]]:
    """Untested edits, best first: (score, edit)."""
    scored = [(score(e, hyps, memory, learned), e.step, k, e) for k, e in enumerate(edits) if e.name not in tried]
    scored.sort(key=lambda t: (-t[0], t[1], t[2]))
    return [(s, e) for s, _, _, e in scored]


def best_hypothesis(edit, hyps: list[dict]) -> dict | None:
    """The hypothesis an edit is chosen for: the heaviest one on a mechanism it touches."""
    mechs = {m for m, _ in edit.direction}
    return next((h for h in hyps if h["mechanism"] in mechs), None)
