"""Offline analysis agent: rollout evidence -> observed events, a failure signature, and testable
coordination hypotheses (mechanism, supporting evidence by request id, expected effect, observable
indicator, falsifier). Rule-based and deterministic; it reads only adaptation-split evidence.

Observed events are kept apart from explanations: ``events`` says what the logs show,
``hypotheses`` say why, each pointing back at the events' request ids.
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path

from adahvla_jax.evidence import read


def rollout_events(doc: dict) -> tuple[list[dict], str]:
    """Events of one rollout and its failure signature ('' when it succeeded)."""
    recs = [r for r in doc["records"] if "handoff" in r]
    events, last_advance, recovers_after = [], None, 0
    for r in recs:
        h = r["handoff"]
        if h["progress"] in ("advance", "rollback", "complete"):
            events.append({"R": r["R"], "event": f"progress {h['progress']} to goal {h['goal_index']}"})
            if h["progress"] == "advance":
                last_advance, recovers_after = r["R"], 0
        if "recover" in h["mechanisms"]:
            events.append({"R": r["R"], "event": f"recovery started: {h['query']!r}"})
            recovers_after += 1
        if h["stop"]:
            events.append({"R": r["R"], "event": "harness declared the task complete"})
    out = doc["outcome"]
    success = bool(out["metrics"].get("success"))
    m = out["metrics"]
    where = (f"{m['stages_done']} stages done" if "stages_done" in m
             else f"final distance {m.get('navigation_error', float('nan')):.2f} m")
    events.append({"R": recs[-1]["R"] if recs else 0,
                   "event": f"episode ended: {out['status']}, success={success}, {where}"})
    if success:
        return events, ""
    if out["status"] == "failed":
        return events, "harness_error"
    if out["metrics"].get("declared_complete"):
        reached, holds = m.get("stage_reached"), m.get("stage_holds")
        if reached and not all(reached[:-1]):  # the plan moved past a stage that never held
            return events, "stage_skipped"
        if reached and all(reached) and holds and holds[-1]:  # all done once, an earlier one undone since
            return events, "stage_undone"
        return events, "premature_completion"
    if last_advance is not None and recovers_after >= 3:
        return events, "lost_after_advance"
    if sum("recovery started" in e["event"] for e in events) >= 6:
        return events, "recover_thrash"
    return events, "generic"


def observe(evidence_dir: Path | str) -> dict:
    """What one candidate's adaptation rollouts show: events and a failure signature per rollout,
    signature counts, and the request ids that point at each signature."""
    per_rollout, counts, refs = [], Counter(), {}
    for f in sorted(Path(evidence_dir).glob("*.msgpack")):
        doc = read(f)
        events, sig = rollout_events(doc)
        per_rollout.append({"rollout": doc["key"], "signature": sig, "events": events})
        if sig:
            counts[sig] += 1
            key_events = [e["R"] for e in events if "progress" in e["event"] or "complete" in e["event"]]
            refs.setdefault(sig, []).append({"rollout": doc["key"], "request_ids": key_events[-3:]})
    dominant = counts.most_common(1)[0][0] if counts else ""
    return {"signature": dominant, "signature_counts": dict(counts), "refs": refs, "rollouts": per_rollout}


def analyse(evidence_dir: Path | str, tried: set[str] = frozenset(), memory=None) -> dict:
    """Analysis of one candidate's adaptation rollouts, with hypotheses from the catalogue."""
    from adapt.catalogue import CATALOGUE
    seen_ = observe(evidence_dir)
    dominant, counts, refs, per_rollout = (seen_["signature"], Counter(seen_["signature_counts"]), seen_["refs"],
                                           seen_["rollouts"])
    hypotheses = []
    for sig, n in counts.most_common():
        for rev in CATALOGUE:
            if sig not in (rev.signature, *rev.also) or rev.name in tried:
                continue
            prior = memory.support(rev.name, sig) if memory is not None else 0
            hypotheses.append({"revision": rev.name, "signature": sig, "mechanism": rev.mechanism,
                               "hypothesis": rev.hypothesis, "evidence": refs[sig][:5],
                               "expected_effect": rev.expected_effect, "indicator": rev.indicator,
                               "falsifier": rev.falsifier, "rollouts": n, "memory_support": prior,
                               "secondary": sig != rev.signature})
    for rev in CATALOGUE:  # generic ideas come last, when nothing specific is left
        if rev.signature == "generic" and rev.name not in tried and counts:
            hypotheses.append({"revision": rev.name, "signature": "generic", "mechanism": rev.mechanism,
                               "hypothesis": rev.hypothesis, "evidence": [], "rollouts": 0,
                               "expected_effect": rev.expected_effect, "indicator": rev.indicator,
                               "falsifier": rev.falsifier, "memory_support": 0, "secondary": False})
    # signatures by how many rollouts they explain; within one, revisions aimed at it before those
    # that also address it, then lessons from memory first
    hypotheses.sort(key=lambda h: (-h["rollouts"], h["secondary"], -h["memory_support"]))
    seen = set()  # a revision that addresses several signatures is proposed once, for the largest
    hypotheses = [h for h in hypotheses if not (h["revision"] in seen or seen.add(h["revision"]))]
    return {"signature": dominant, "signature_counts": dict(counts), "hypotheses": hypotheses,
            "rollouts": per_rollout}
